"""Outside agents in ``scripts/evaluate.py`` and ``baselines.registry.resolve_agent``: an SB3 ``.zip``
(class detected or named), ``module:callable``, results named after the run folder, the warning when an
agent's metadata names another env, and reduced-protocol entries ranked in their own leaderboard table."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from scripting import ROOT, assert_clean_error, run_script
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger

from baselines import registry
from baselines.agents import env_metadata
from interferometer_gym.analysis.leaderboard import build, is_reduced
from interferometer_gym.evaluation import load_results

TINY = ["--n-truths", "2", "--repetitions", "2", "--n-probes", "10", "--no-progress"]
MODES = {"observation": "log", "action": "relative"}
ENV_KWARGS = json.dumps({"n_particles": 32, **MODES})


@pytest.fixture(scope="module")
def sb3_run(tmp_path_factory):
    """A run folder with a tiny SB3 PPO model (a few hundred steps) and its metadata beside it."""
    run = tmp_path_factory.mktemp("runs") / "ppo-tiny"
    run.mkdir()
    vec_env = make_vec_env(lambda: gym.make("FourArm-v1", n_probes=10, n_particles=32, **MODES), n_envs=2, seed=0)
    model = PPO("MlpPolicy", vec_env, n_steps=50, batch_size=50, n_epochs=1, seed=0, device="cpu")
    model.set_logger(Logger(None, []))  # SB3's default logger leaves an empty SB3-<date> folder in the temp dir
    model.learn(total_timesteps=200)
    model.save(run / "model.zip")
    (run / "model.json").write_text(json.dumps(env_metadata(vec_env.envs[0], seed=0)))
    return run


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_evaluate_script_takes_an_sb3_zip_named_after_its_run_folder(sb3_run, tmp_path):
    out = tmp_path / "entry.json"
    result = run_script("evaluate.py", "--agent", sb3_run / "model.zip", "--env-kwargs", ENV_KWARGS, *TINY,
                        "--out", out)
    assert result.returncode == 0, result.stderr[-3000:]
    results = load_results(out)
    assert results["agent"]["name"] == "ppo-tiny"
    meta = results["agent"]["metadata"]
    assert meta["sb3_class"] == "PPO" and meta["observation"] == "log" and meta["action"] == "relative"
    assert "UserWarning" not in result.stderr  # the metadata matches the evaluated env (n_probes 10)
    # the class may be named; a wrong one is SB3's own error, a bad name a clean one
    named = run_script("evaluate.py", "--agent", sb3_run / "model.zip", "--sb3-class", "PPO", "--name", "mine",
                       "--env-kwargs", ENV_KWARGS, *TINY, "--out", tmp_path / "named.json")
    assert named.returncode == 0, named.stderr[-3000:]
    assert load_results(tmp_path / "named.json")["agent"]["name"] == "mine"


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_the_warning_fires_when_the_metadata_names_another_env(sb3_run, tmp_path):
    result = run_script("evaluate.py", "--agent", sb3_run / "model.zip", "--env-kwargs", ENV_KWARGS,
                        "--n-truths", "2", "--repetitions", "2", "--n-probes", "5", "--no-progress",
                        "--out", tmp_path / "x.json")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "UserWarning" in result.stderr and "n_probes: made for 10, env has 5" in result.stderr
    with pytest.warns(UserWarning, match=r"observation: made for 'log', env has 'raw'; action: made for 'relative', "
                                         r"env has 'absolute'"):
        registry.resolve_agent(str(sb3_run / "model.zip"), "FourArm-v1", {"update": "likelihood"},
                               {"observation": "raw", "action": "absolute"}, n_probes=10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        registry.resolve_agent(str(sb3_run / "model.zip"), "FourArm-v1", {}, MODES, n_probes=10)
        registry.resolve_agent(str(sb3_run / "model.zip"), "FourArm-v1", {}, {}, n_probes=10)  # its modes are used


def test_mismatch_warning_compares_variant_probes_and_modes():
    meta = {"env_id": "FourArm-v0", "update": "likelihood", "device": "ideal", "phase_range": "half",
            "n_probes": 100, "observation": "raw", "action": "absolute", "reward": "log_trace"}
    assert registry.mismatch_warning(meta, "FourArm-v0", {"reward": "log_trace"}, 100) is None
    message = registry.mismatch_warning(meta, "interferometer_gym:FourArm-v0", {"device": "imperfect"}, 30)
    assert "device: made for 'ideal', env has 'imperfect'" in message
    assert "n_probes: made for 100, env has 30" in message
    assert "reward" not in message  # the evaluation reads the Qloss, not the reward (docs/protocol.md)
    assert registry.mismatch_warning({}, "MZ-v0", {}, 100) is None  # nothing recorded, nothing compared


def test_sb3_class_is_detected_from_the_model_data(tmp_path):
    env = gym.make("MZ-v0", n_probes=5, n_particles=20)
    SAC("MlpPolicy", env, learning_starts=10, buffer_size=100, seed=0, device="cpu").save(tmp_path / "sac.zip")
    assert registry.sb3_class_of(tmp_path / "sac.zip") == "SAC"
    agent = registry.load_sb3(tmp_path / "sac.zip")
    obs, _ = env.reset(seed=1)
    action, _ = agent.predict(obs[None])
    assert action.shape == (1, 1) and np.all(np.abs(action) <= 1)
    (tmp_path / "bad.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="not a stable-baselines3 model"):
        registry.sb3_class_of(tmp_path / "bad.zip")
    with pytest.raises(ValueError, match="unknown SB3 class 'DQN'"):
        registry.load_sb3(tmp_path / "sac.zip", "DQN")
    with pytest.raises(FileNotFoundError, match="no SB3 model"):
        registry.load_sb3(tmp_path / "missing.zip")


AGENT_MODULE = '''
import numpy as np


class Steady:
    """Always the action +1 (control 0 on FourArm); says it was made for 10-probe episodes."""

    metadata = {"env_id": "FourArm-v1", "n_probes": 10}

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.ones((len(obs), 3), dtype=np.float32), state


def make():
    return Steady()


def no_predict():
    return object()
'''


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_evaluate_script_takes_module_callable(tmp_path):
    (tmp_path / "outside_agents.py").write_text(AGENT_MODULE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(tmp_path)])}

    def evaluate(*args):
        return subprocess.run([sys.executable, "scripts/evaluate.py", *map(str, args)], cwd=ROOT, env=env,
                              capture_output=True, text=True, check=False, timeout=600)

    result = evaluate("--agent", "outside_agents:make", "--env-kwargs", '{"n_particles": 32}', *TINY,
                      "--out", tmp_path / "steady.json")
    assert result.returncode == 0, result.stderr[-3000:]
    results = load_results(tmp_path / "steady.json")
    assert results["agent"]["name"] == "make" and results["agent"]["metadata"]["n_probes"] == 10
    assert "UserWarning" not in result.stderr
    assert_clean_error(evaluate("--agent", "outside_agents:no_predict", *TINY, "--out", tmp_path / "y.json"),
                       "returned a object, which has no predict method")
    assert_clean_error(evaluate("--agent", "outside_agents:missing", *TINY, "--out", tmp_path / "z.json"),
                       "cannot load agent 'outside_agents:missing'")


def test_agent_label_names_files_after_their_run_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert registry.agent_label("random") == "random"
    assert registry.agent_label("runs/ppo-7/model.zip") == "ppo-7"
    assert registry.agent_label("runs/cem-a/agent.npz") == "cem-a"
    assert registry.agent_label("model.zip") == "model"
    assert registry.agent_label("pkg.mod:make_agent") == "make_agent"
    assert registry.agent_label(registry.PRETRAINED_DIR / "cem-MZ-v0-likelihood-ideal-full.npz") == \
        "cem-MZ-v0-likelihood-ideal-full"


def test_reduced_entries_are_ranked_in_their_own_table(tmp_path):
    fixtures = ROOT / "tests" / "fixtures"
    results = tmp_path / "results"
    results.mkdir()
    full = json.loads((fixtures / "fourarm_zero.json").read_text())
    full.update(n_truths=100, repetitions=30)  # the core protocol's sizes: a full entry
    reduced = json.loads((fixtures / "fourarm_half.json").read_text())
    assert not is_reduced(full) and is_reduced(reduced)
    (results / "full.json").write_text(json.dumps(full))
    (results / "reduced.json").write_text(json.dumps(reduced))
    text, _ = build(results, tmp_path / "lb.md", tmp_path / "lb.png")
    section = text.split("## FourArm-v0")[1]
    before, after = section.split("Reduced protocol")
    assert "full.json" in before and "reduced.json" not in before
    assert "reduced.json" in after and "| 1 |" in after.split("reduced.json")[0]  # ranked 1 in its own table


def test_sampled_outside_agents_sample_whatever_the_caller_asks(sb3_run):
    obs = gym.make("FourArm-v1", n_probes=10, n_particles=32, **MODES).reset(seed=0)[0][None].repeat(64, axis=0)
    mean = registry.load_sb3(sb3_run / "model.zip")
    sampled = registry.load_sb3(sb3_run / "model.zip", deterministic=False)
    assert np.all(mean.predict(obs, deterministic=False)[0] == mean.predict(obs)[0])  # rows: the same mean
    actions = sampled.predict(obs, deterministic=True)[0]
    assert len(np.unique(actions[:, 0])) > 1 and np.all(np.abs(actions) <= 1)
