"""An RL researcher's first hour, from the docs alone (issue 35 §3): an SB3 model is scored in its own modes or
refused, its recorded env is checked, the tools default to the recommended ``-v1`` ids and write nothing into
``results/`` unasked, a raw vector env given to SB3 fails at once naming the bridge, and the cleanrl-style script
saves an agent the evaluator scores."""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
import warnings
import zipfile

import gymnasium as gym
import numpy as np
import pytest
from scripting import ROOT, assert_clean_error, run_script
from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from baselines import RandomAgent, save_sb3
from baselines.agents import env_metadata
from baselines.registry import load_sb3, resolve_agent
from interferometer_gym.envs.config import EnvConfig
from interferometer_gym.envs.variants import make_variant
from interferometer_gym.evaluation import evaluate, load_results
from interferometer_gym.integrations.sb3 import GymnasiumVecEnv

MODES = {"observation": "log", "action": "relative"}
SMALL = {"n_probes": 10, "n_particles": 32}
TINY = ["--n-truths", "2", "--repetitions", "2", "--n-probes", "10", "--no-progress"]


def tiny_ppo(vec_env) -> PPO:
    model = PPO("MlpPolicy", vec_env, n_steps=20, batch_size=40, n_epochs=1, seed=0, device="cpu")
    model.set_logger(Logger(None, []))  # SB3's default logger leaves an empty SB3-<date> folder in the temp dir
    return model.learn(total_timesteps=40)


def native(num_envs: int = 2, **kwargs):
    return gym.make_vec("FourArm-v1", num_envs=num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode="SameStep", **SMALL, **MODES, **kwargs)


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory):
    """A tiny SB3 PPO trained through the bridge and saved by the documented helper, and the same model's zip
    saved by SB3 alone (no metadata)."""
    run = tmp_path_factory.mktemp("runs") / "my-ppo"
    model = tiny_ppo(VecMonitor(GymnasiumVecEnv(native())))
    path = save_sb3(model, run / "model.zip", seed=0)
    model.save(run.parent / "bare.zip")
    return model, path


def test_save_sb3_records_the_training_env_and_the_evaluator_runs_the_model_in_its_modes(saved_model):
    model, path = saved_model
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["env_id"] == "FourArm-v1" and meta["observation"] == "log" and meta["action"] == "relative"
    assert meta["sb3_class"] == "PPO" and meta["seed"] == 0 and meta["n_probes"] == 10
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the recorded env is the evaluated one: nothing to warn about
        agent = resolve_agent(str(path), "FourArm-v1", {}, {"n_particles": 32}, n_probes=10)
    scored = evaluate(agent, "FourArm-v1", {"n_particles": 32}, n_truths=2, repetitions=2, n_probes=10)
    by_hand = evaluate(model, "FourArm-v1", {"n_particles": 32, **MODES}, n_truths=2, repetitions=2, n_probes=10)
    assert scored["curves"]["strict_mean"] == by_hand["curves"]["strict_mean"]
    assert scored["variant"]["env_kwargs"]["observation"] == "log"  # the modes it acted in are on record
    with pytest.raises(FileExistsError, match=r"model\.zip"):
        save_sb3(model, path)  # never replaced without overwrite


def test_an_sb3_model_without_metadata_is_refused_unless_its_modes_are_given(saved_model, tmp_path):
    bare = saved_model[1].parent.parent / "bare.zip"
    with pytest.raises(ValueError, match=r"observation and action mode .*bare.json is missing.*save_sb3"):
        resolve_agent(str(bare), "FourArm-v1", {}, {}, n_probes=10)
    resolve_agent(str(bare), "FourArm-v1", {}, dict(MODES), n_probes=10)  # the user said which modes
    result = run_script("evaluate.py", "--agent", bare, *TINY, "--out", tmp_path / "x.json")
    assert_clean_error(result, "bare.json is missing")
    assert not (tmp_path / "x.json").exists()


@pytest.mark.slow  # several fresh interpreters: runs in CI's slow step (.ci/run)
def test_evaluate_script_scores_a_saved_model_with_no_flag_and_warns_on_another_version(saved_model, tmp_path):
    path = saved_model[1]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--agent", str(path),
                             "--env-kwargs", '{"n_particles": 32}', *TINY], cwd=tmp_path, env=env,
                            capture_output=True, text=True, check=False, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Warning" not in result.stderr, result.stderr[-3000:]  # no warning of the package's on the v1 path
    # the default results file goes into the current folder, named as reduced; nothing is written to results/
    written = tmp_path / "fourarmv1_likelihood_ideal_myppo_core_reduced.json"
    assert load_results(written)["agent"]["name"] == "my-ppo" and not (tmp_path / "results").exists()
    other = run_script("evaluate.py", "--agent", path, "--env", "FourArm-v0", "--env-kwargs", '{"n_particles": 32}',
                       *TINY, "--out", tmp_path / "v0.json")
    assert other.returncode == 0, other.stderr[-3000:]
    assert "env_id: made for 'FourArm-v1', env has 'FourArm-v0'" in other.stderr


def test_evaluate_script_names_a_damaged_zip_and_an_unwritable_output(tmp_path):
    damaged = tmp_path / "damaged.zip"
    with zipfile.ZipFile(damaged, "w") as archive:  # SB3's data entry, but no policy
        archive.writestr("data", json.dumps({"clip_range": 0.2}))
    with pytest.raises(ValueError, match=f"cannot load {damaged} as an SB3 PPO model"):
        load_sb3(damaged)
    result = run_script("evaluate.py", "--agent", damaged, "--env-kwargs", json.dumps(MODES), *TINY,
                        "--out", tmp_path / "x.json")
    assert_clean_error(result, f"{damaged}")
    if os.path.isdir("/proc"):  # a folder no file can be created in, even by root
        result = run_script("evaluate.py", "--agent", "random", *TINY, "--out", "/proc/results.json")
        assert_clean_error(result, r"cannot write /proc/results\.json: ")
        assert ".tmp" not in result.stderr


def test_a_raw_vector_env_given_to_sb3_fails_at_once_naming_the_bridge():
    for wrapper in (VecMonitor, VecNormalize):
        with pytest.raises(TypeError, match=r"not a stable-baselines3 VecEnv: wrap it in .*GymnasiumVecEnv"):
            wrapper(native())
    VecNormalize(VecMonitor(GymnasiumVecEnv(native()))).reset()  # through the bridge it works


def test_vec_normalize_statistics_are_saved_and_applied(tmp_path):
    venv = VecNormalize(VecMonitor(GymnasiumVecEnv(native())), norm_reward=False)
    model = tiny_ppo(venv)
    path = save_sb3(model, tmp_path / "normed.zip")
    assert path.with_suffix(".vecnormalize.pkl").is_file()
    agent = load_sb3(path)
    assert agent.metadata["vec_normalize"] == "normed.vecnormalize.pkl"
    obs = native().reset(seed=3)[0]
    expected, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    np.testing.assert_array_equal(agent.predict(obs)[0], expected)


@pytest.mark.parametrize("observation", ["raw", "log", "log_clock"])
def test_random_agent_takes_any_observation_layout(observation):
    env = gym.make("FourArm-v1", observation=observation, **SMALL)
    agent = RandomAgent(env.action_space, seed=0)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs)
    assert action.shape == (3,) and env.action_space.contains(action)
    with pytest.raises(ValueError, match="expects observations of shape"):
        RandomAgent(env.action_space, obs_dim=obs.size + 1).predict(obs)  # a given length is checked


def test_make_variant_defaults_are_the_env_configs():
    defaults = EnvConfig.defaults("MZ")
    for name, parameter in inspect.signature(make_variant).parameters.items():
        if name in defaults and name != "phase_range":  # None there: the family's default range
            assert parameter.default == defaults[name], name


def test_the_scripts_default_to_the_recommended_v1_ids():
    for script in ("train.py", "evaluate.py", "ppo_cleanrl.py"):
        help_text = " ".join(run_script(script, "--help").stdout.split())
        assert "default: FourArm-v1" in help_text, script
    help_text = " ".join(run_script("ppo_cleanrl.py", "--help").stdout.split())
    assert "(default: 998400)" in help_text and "(default: 0.0003)" in help_text  # every default shown


def test_ppo_cleanrl_refuses_bad_arguments_in_one_line(tmp_path):
    for args, match in ((["--num-envs", "0"], "--num-envs: must be an integer >= 1"),
                        (["--learning-rate", "nan"], "--learning-rate: must be a finite number > 0"),
                        (["--gamma", "2"], "--gamma"), (["--num-minibatches", "10000"], "--num-minibatches")):
        assert_clean_error(run_script("ppo_cleanrl.py", *args, "--out", tmp_path / "a.npz"), match)


@pytest.mark.slow  # a short training and three evaluations: runs in CI's slow step (.ci/run)
def test_ppo_cleanrl_saves_an_agent_the_evaluator_scores(tmp_path):
    out = tmp_path / "cleanrl" / "agent.npz"
    result = run_script("ppo_cleanrl.py", "--total-timesteps", "80", "--num-envs", "4", "--n-probes", "10",
                        "--n-particles", "32", "--num-minibatches", "2", "--update-epochs", "1", "--eval-truths", "2",
                        "--eval-repetitions", "2", "--out", out)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "random feedback: strict mean" in result.stdout and "sampled: strict mean" in result.stdout
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["env_id"] == "FourArm-v1" and meta["env_kwargs"]["truth_margin"] == 0.3
    scored = run_script("evaluate.py", "--agent", out, "--env-kwargs", '{"n_particles": 32}', *TINY,
                        "--out", tmp_path / "scored.json")
    assert scored.returncode == 0, scored.stderr[-3000:]
    assert "Warning" not in scored.stderr
    assert load_results(tmp_path / "scored.json")["variant"]["env_kwargs"]["observation"] == "log"


def test_quickstart_refuses_to_replace_its_plot_without_overwrite(tmp_path):
    out = tmp_path / "quickstart.png"
    out.write_bytes(b"mine")
    assert_clean_error(run_script("quickstart.py", "--out", out), "--overwrite")
    assert out.read_bytes() == b"mine"


def test_saved_metadata_of_a_raw_env_round_trips():
    """``env_metadata`` of the env under SB3's wrappers is what save_sb3 records (the bridge's Gymnasium env)."""
    from baselines.registry import sb3_training_env

    envs = native()
    assert sb3_training_env(VecNormalize(VecMonitor(GymnasiumVecEnv(envs)))) is envs
    assert env_metadata(sb3_training_env(VecMonitor(GymnasiumVecEnv(envs))))["env_id"] == "FourArm-v1"
