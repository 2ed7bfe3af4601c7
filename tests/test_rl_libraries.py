"""docs/rl-libraries.md run end to end on a small budget, the cleanrl-style PPO script, and
``scripts/train.py``'s presets, torch threads, SB3 logs and public-interface PPO path."""

from __future__ import annotations

import csv
import importlib.util
import json
import re
import sys

import pytest
from scripting import ROOT, assert_clean_error, run_script

from baselines.ppo import PPOConfig, train_ppo
from interferometer_gym.evaluation import load_results

PAGE = ROOT / "docs" / "rl-libraries.md"
PYTHON_BLOCK = re.compile(r"```python\n(.*?)```", re.DOTALL)
#: The page's budget lines and what the test runs instead.
SMALL = {"N_PROBES = 100": "N_PROBES = 10", "BUDGET = 200_000": "BUDGET = 2_000",
         'EVAL = {"n_truths": 20, "repetitions": 5}': 'EVAL = {"n_truths": 2, "repetitions": 2}'}


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_the_docs_page_runs_end_to_end_on_a_small_budget():
    code = "\n".join(PYTHON_BLOCK.findall(PAGE.read_text()))
    for line, small in SMALL.items():
        assert code.count(line) == 1, f"the page must set {line!r} once"
        code = code.replace(line, small)
    namespace: dict = {}
    exec(compile(code, str(PAGE), "exec"), namespace)  # the page's own code
    scores = namespace["scores"]
    assert set(scores) == {"ppo (mean action)", "ppo (sampled)", "ppo native (sampled)", "sac", "random"}
    assert all(0 < s < 1e4 for s in scores.values())
    log_dir = namespace["LOG_DIR"] / "ppo"
    with (log_dir / "progress.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows and {"rollout/ep_rew_mean", "rollout/qloss_over_bound", "time/fps"} <= set(rows[0])
    assert all(float(r["rollout/qloss_over_bound"]) > 0 for r in rows if r["rollout/qloss_over_bound"])
    assert (log_dir / "model.zip").is_file()
    assert namespace["ppo_native"].num_timesteps >= 2_000


def test_the_page_is_linked_from_the_readme_and_the_index():
    for page in ("README.md", "docs/index.md"):
        assert "rl-libraries.md" in (ROOT / page).read_text(), page


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_cleanrl_script_learns_logs_and_scores(tmp_path):
    log = tmp_path / "log.csv"
    result = run_script("ppo_cleanrl.py", "--total-timesteps", "800", "--num-envs", "4", "--n-probes", "10",
                        "--n-particles", "100", "--eval-truths", "2", "--eval-repetitions", "2", "--log-csv", log,
                        "--out", tmp_path / "agent.npz")
    assert result.returncode == 0, result.stderr[-3000:]
    with log.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 20 and {"return_mean", "qloss_over_bound", "steps_per_s"} <= set(rows[0])
    assert "mean action: strict mean N Qloss / bound" in result.stdout and "sampled:" in result.stdout
    again = run_script("ppo_cleanrl.py", "--total-timesteps", "800", "--num-envs", "4", "--n-probes", "10",
                       "--n-particles", "100", "--eval-truths", "0", "--log-csv", tmp_path / "again.csv", "--out", "")
    assert again.returncode == 0, again.stderr[-3000:]
    with (tmp_path / "again.csv").open() as f:  # seeded: the same run twice
        assert [r["return_mean"] for r in csv.DictReader(f)] == [r["return_mean"] for r in rows]


def load_train_script():
    spec = importlib.util.spec_from_file_location("train_script", ROOT / "scripts" / "train.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is built
    spec.loader.exec_module(module)
    return module


def test_presets_fill_defaults_and_the_command_line_wins():
    train = load_train_script()
    args = train.parse_args(["--agent", "ppo", "--preset", "public", "--out", "x", "--num-envs", "8"])
    assert (args.vec_env, args.use_sde, args.budget) == ("make_vec", True, 5_000_000)
    assert json.loads(args.env_kwargs) == {"reward": "log_trace", "observation": "log", "action": "relative",
                                           "truth_margin": 0.3}  # the shipped PPO is the public recipe
    assert args.num_envs == 8 and args.torch_threads == 1
    public = train.parse_args(["--agent", "ppo", "--preset", "public", "--out", "x", "--quick"])
    assert public.vec_env == "make_vec" and json.loads(public.env_kwargs)["action"] == "relative"
    assert public.budget == train.QUICK["budget"]  # --quick's sizes win over the preset's
    default_value = train.parse_args(["--agent", "ppo", "--preset", "public", "--out", "x", "--budget",
                                      str(train.Args(agent="ppo", out="x").budget)])
    assert default_value.budget == train.Args(agent="ppo", out="x").budget  # given, though it is the default
    cem = train.parse_args(["--agent", "cem", "--preset", "public", "--out", "x"])
    assert (cem.episodes, cem.budget) == (48, 14_400_000)
    assert json.loads(cem.env_kwargs) == {"observation": "log_clock", "action": "relative", "truth_margin": 0.3}


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_train_script_public_path_records_command_modes_and_sb3_scalars(tmp_path):
    out = tmp_path / "ppo-public"
    result = run_script("train.py", "--agent", "ppo", "--preset", "public", "--quick", "--num-envs", "4",
                        "--env-kwargs", '{"reward": "log_trace", "observation": "log", "action": "relative", '
                                        '"n_particles": 100}', "--out", out)
    assert result.returncode == 0, result.stderr[-3000:]
    meta = json.loads((out / "agent.json").read_text())
    assert meta["command"].startswith("python scripts/train.py --agent ppo --preset public --quick")
    assert (meta["observation"], meta["action"], meta["reward"], meta["config"]["vec_env"]) == (
        "log", "relative", "log_trace", "make_vec")
    with (out / "sb3" / "progress.csv").open() as f:
        header = next(csv.reader(f))
    assert {"rollout/ep_rew_mean", "rollout/qloss_over_bound", "train/loss"} <= set(header)
    assert json.loads((out / "config.json").read_text())["args"]["torch_threads"] == 1
    # the saved agent is scored in its modes without a warning, and warned about in others
    kwargs = '{"observation": "log", "action": "relative", "reward": "log_trace", "n_particles": 50}'
    tiny = ["--n-truths", "2", "--repetitions", "2", "--n-probes", "10", "--no-progress"]
    ok = run_script("evaluate.py", "--agent", out / "agent.npz", "--env-kwargs", kwargs, *tiny,
                    "--out", tmp_path / "ok.json")
    assert ok.returncode == 0 and "UserWarning" not in ok.stderr, ok.stderr[-3000:]
    assert load_results(tmp_path / "ok.json")["agent"]["name"] == "ppo-public"
    for retired in ("--features", "--action-map", "--truth-margin", "--reward"):  # one way: the env's kwargs
        assert_clean_error(run_script("train.py", "--agent", "ppo", retired, "x", "--quick", "--out", tmp_path / "d"),
                           "unrecognized arguments")


def test_ppo_refuses_an_unknown_vec_env():
    for retired in ("subproc", "adapter"):
        with pytest.raises(ValueError, match="unknown vec_env"):
            train_ppo("FourArm-v0", {"n_probes": 5}, PPOConfig(vec_env=retired), seed=0)
