"""Baselines: the agent interface, every agent through SB3's evaluate_policy, save/load, training, errors."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scripting import assert_clean_error, run_script
from stable_baselines3.common.evaluation import evaluate_policy

import interferometer_gym  # noqa: F401
from baselines import (
    Agent,
    CEMAgent,
    CEMConfig,
    FisherGreedyAgent,
    PPOConfig,
    RandomAgent,
    ZeroAgent,
    load_agent,
    make_agent,
    train_cem,
    train_ppo,
)
from baselines.cem import MLPPolicy
from baselines.greedy import expected_variance, observation_moments
from interferometer_gym.families import EVALUATION_SEED

SMALL = {"n_probes": 10, "n_particles": 200}


@pytest.fixture(scope="module")
def fourarm():
    return gym.make("FourArm-v0", **SMALL)


@pytest.fixture(scope="module")
def cem_agent():
    return train_cem("FourArm-v0", SMALL, CEMConfig(population=20, episodes=2, iterations=2), seed=0)


@pytest.fixture(scope="module")
def ppo_agent():
    config = PPOConfig(num_envs=4, n_steps=10, batch_size=20, total_timesteps=200)
    return train_ppo("FourArm-v0", SMALL, config, seed=0)


def all_agents(env, cem_agent, ppo_agent):
    return {"random": RandomAgent(env.action_space, seed=0), "zero": ZeroAgent(env),
            "fisher_greedy": FisherGreedyAgent(env, n_candidates=16), "cem": cem_agent, "ppo": ppo_agent}


def test_every_agent_runs_through_sb3_evaluate_policy(fourarm, cem_agent, ppo_agent):
    for name, agent in all_agents(fourarm, cem_agent, ppo_agent).items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # no Monitor wrapper: fine for this env
            returns, lengths = evaluate_policy(agent, fourarm, n_eval_episodes=2, return_episode_rewards=True)
        assert lengths == [SMALL["n_probes"]] * 2, name
        assert all(np.isfinite(returns)), name


def test_predict_single_and_batch_shapes(fourarm, cem_agent, ppo_agent):
    obs, _ = fourarm.reset(seed=0)
    for name, agent in all_agents(fourarm, cem_agent, ppo_agent).items():
        action, state = agent.predict(obs)
        assert action.shape == (3,) and action.dtype == np.float32 and state is None, name
        batch, _ = agent.predict(np.stack([obs] * 4))
        assert batch.shape == (4, 3) and np.all(np.abs(batch) <= 1.0), name
        if agent.obs_dim is None:  # random feedback reads no observation: any layout (test_first_hour.py)
            assert agent.predict(np.zeros(7))[0].shape == (3,), name
            continue
        with pytest.raises(ValueError, match="observations of shape"):
            agent.predict(np.zeros(7))


def test_zero_agent_sets_zero_control():
    for env_id, kwargs in (("FourArm-v0", SMALL), ("MZ-v0", {"n_probes": 3, "phase_range": "half"})):
        env = gym.make(env_id, **kwargs)
        obs, _ = env.reset(seed=1)
        _, _, _, _, info = env.step(ZeroAgent(env).predict(obs)[0])
        np.testing.assert_allclose(info["control"], 0.0, atol=1e-12)


def test_save_load_round_trip_gives_identical_actions(tmp_path, fourarm, cem_agent, ppo_agent):
    obs = np.stack([fourarm.reset(seed=s)[0] for s in range(5)])
    for name, agent in all_agents(fourarm, cem_agent, ppo_agent).items():
        path = agent.save(tmp_path / name)
        loaded = Agent.load(path)
        assert type(loaded) is type(agent) and loaded.metadata == json.loads(json.dumps(agent.metadata)), name
        # stochastic agents continue the same random stream after loading
        np.testing.assert_array_equal(loaded.predict(obs)[0], agent.predict(obs)[0], err_msg=name)
        with pytest.raises(FileExistsError, match="overwrite=True"):
            agent.save(path)


def test_metadata_names_the_env_variant(cem_agent, ppo_agent):
    for agent in (cem_agent, ppo_agent):
        meta = agent.metadata
        assert (meta["env_id"], meta["update"], meta["device"], meta["phase_range"]) == \
            ("FourArm-v0", "likelihood", "ideal", "half")
        assert meta["seed"] == 0 and meta["budget"]["env_steps"] > 0 and meta["package_version"]
    assert cem_agent.metadata["budget"]["env_steps"] == 2 * 20 * 2 * SMALL["n_probes"]


def test_cem_policy_is_the_paper_network():
    policy = MLPPolicy(obs_dim=10, action_dim=3)
    assert policy.n_params == 10 * 16 + 16 + 16 * 3 + 3
    params = np.random.default_rng(0).normal(0, 5, (2, policy.n_params))
    obs = np.random.default_rng(1).uniform(0, 1, (2, 4, 10))
    w1, b1, w2, b2 = policy.unpack(params)
    manual = 2 / (1 + np.exp(-(np.maximum(obs[0] @ w1[0] + b1[0], 0) @ w2[0] + b2[0]))) - 1
    np.testing.assert_allclose(policy.actions(params, obs)[0], manual)


def test_agents_on_retired_private_inputs_are_refused_naming_them(cem_agent, ppo_agent):
    for agent in (cem_agent, ppo_agent):
        for key, value in (("features", "log_cov_clock"), ("action_map", "relative")):
            with pytest.raises(ValueError, match=f"retired private inputs {{'{key}': '{value}'}}.*observation="):
                type(agent).from_arrays({**agent.metadata, key: value}, agent.arrays())
        # agents saved before the retirement record the public values: they load and act as they are
        legacy, plain = (type(agent).from_arrays({**agent.metadata, **extra}, agent.arrays())
                         for extra in ({"features": "raw", "action_map": "absolute"}, {}))
        obs = np.full((2, agent.obs_dim), 0.1)
        np.testing.assert_array_equal(legacy.predict(obs)[0], plain.predict(obs)[0])


def test_ppo_agent_samples_from_its_own_generator(ppo_agent, fourarm):
    obs = np.stack([fourarm.reset(seed=s)[0] for s in range(4)])
    assert ppo_agent.stochastic and ppo_agent.metadata["stochastic"]
    first, _ = ppo_agent.predict(obs, deterministic=True)
    second, _ = ppo_agent.predict(obs, deterministic=True)
    assert not np.array_equal(first, second)  # a stochastic policy samples even when asked for the mode
    mean_agent = type(ppo_agent)(ppo_agent.policy, ppo_agent.metadata, stochastic=False)
    np.testing.assert_array_equal(mean_agent.predict(obs)[0], mean_agent.predict(obs)[0])


def vector_mean_return(agent, kwargs, n_envs=200, seed=5000):
    env = gym.make_vec("FourArm-v0", num_envs=n_envs, vectorization_mode="vector_entry_point", **kwargs)
    obs, _ = env.reset(seed=seed)
    total = np.zeros(n_envs)
    for _ in range(kwargs["n_probes"]):
        obs, rewards, *_ = env.step(agent.predict(obs)[0])
        total += rewards
    return total.mean()


def test_a_few_cem_iterations_beat_random_feedback():
    # Two probes: short enough for a few iterations; random feedback is a strong baseline on
    # longer episodes (diverse controls resolve the bimodal posteriors), see docs/agents.md.
    kwargs = {"n_probes": 2, "n_particles": 200}
    agent = train_cem("FourArm-v0", kwargs, CEMConfig(population=30, episodes=40, iterations=10), seed=1)
    random_return = vector_mean_return(RandomAgent(gym.spaces.Box(-1, 1, (3,)), seed=0), kwargs, n_envs=400)
    assert vector_mean_return(agent, kwargs, n_envs=400) > 1.05 * random_return


def test_cem_training_is_reproducible(cem_agent):
    config = CEMConfig(population=20, episodes=2, iterations=2)
    again = train_cem("FourArm-v0", SMALL, config, seed=0)
    np.testing.assert_array_equal(again.params, cem_agent.params)
    other = train_cem("FourArm-v0", SMALL, config, seed=1)
    assert not np.array_equal(other.params, cem_agent.params)


def test_ppo_training_is_reproducible(ppo_agent):
    config = PPOConfig(num_envs=4, n_steps=10, batch_size=20, total_timesteps=200)
    again = train_ppo("FourArm-v0", SMALL, config, seed=0)
    weights = {k: v for k, v in ppo_agent.arrays().items() if k.startswith("policy.")}
    assert weights
    for key, value in weights.items():
        np.testing.assert_array_equal(again.arrays()[key], value, err_msg=key)


def test_ppo_training_restores_torch_threads_and_leaves_no_temp_folder(tmp_path, monkeypatch):
    """Training sets torch's thread count for its own work only, and without ``log_dir`` SB3 writes nothing
    (its default logger made an empty ``SB3-<date>`` folder in the temp directory for every run)."""
    import tempfile

    import torch

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        train_ppo("FourArm-v0", SMALL, PPOConfig(num_envs=2, n_steps=10, batch_size=20, total_timesteps=20), seed=0)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert list(tmp_path.iterdir()) == []


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 3))
def test_expected_variance_equals_the_inverse_formula(seed, k):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(k, k)), rng.normal(size=(k, k))
    cov, fisher = a @ a.T + 0.1 * np.eye(k), b @ b.T
    direct = np.trace(np.linalg.inv(np.linalg.inv(cov) + fisher))
    np.testing.assert_allclose(expected_variance(cov, fisher), direct, rtol=1e-8)


def test_fisher_greedy_picks_the_best_candidate(fourarm):
    env = gym.make("FourArm-v0", **SMALL)
    obs, _ = env.reset(seed=3)
    for _ in range(3):
        obs, *_ = env.step(env.action_space.sample())
    agent = FisherGreedyAgent(env, n_candidates=32, seed=4)
    twin = np.random.default_rng(4).uniform(-1, 1, (1, 32, 3))  # the candidates the agent draws
    action, _ = agent.predict(obs)
    estimate, cov = observation_moments(obs[None].astype(float), 3)
    proxy = env.unwrapped.variant.proxy
    controls = -np.pi + (twin + 1) * 0.5 * np.pi
    scores = expected_variance(cov[:, None], proxy.fisher_information(estimate[:, None] + controls))[0]
    np.testing.assert_allclose(action, twin[0, np.argmin(scores)], rtol=1e-6)


def test_bad_arguments_give_clear_errors(tmp_path, cem_agent):
    with pytest.raises(ValueError, match="unknown agent 'dqn'"):
        load_agent("dqn", "FourArm-v0")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_agent(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="needs an env id"):
        load_agent("cem")
    with pytest.raises(ValueError, match="unknown env id"):
        load_agent("cem", "CartPole-v1")
    path = cem_agent.save(tmp_path / "cem")
    with pytest.raises(ValueError, match="env_id: made for 'FourArm-v0', env has 'MZ-v0'"):
        load_agent(path, "MZ-v0")
    with pytest.raises(ValueError, match="update: made for 'likelihood', env has 'frequency'"):
        load_agent(path, "FourArm-v0", update="frequency")
    with pytest.raises(ValueError, match="env_id: made for 'FourArm-v0', env has 'MZ-v0'"):
        Agent.load(path, env=gym.make("MZ-v0"))
    with pytest.raises(ValueError, match="unknown agent"):
        make_agent("dqn", gym.make("MZ-v0"))
    with pytest.raises(TypeError, match="interferometer_gym env"):
        ZeroAgent(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="training seed"):
        train_cem("FourArm-v0", SMALL, CEMConfig(iterations=1), seed=EVALUATION_SEED)
    with pytest.raises(ValueError, match="elite"):
        train_cem("FourArm-v0", SMALL, CEMConfig(population=10), seed=0)


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_train_script_quick_run(tmp_path):
    out = tmp_path / "run"
    result = run_script("train.py", "--agent", "cem", "--quick", "--seed", "3", "--out", out)
    assert result.returncode == 0, result.stderr[-3000:]
    path = out / "agent.npz"
    assert f"saved {path}" in result.stdout and (out / "config.json").is_file()
    config = json.loads((out / "config.json").read_text())
    assert config["args"]["seed"] == 3 and config["env_kwargs"]["update"] == "likelihood"
    rows = (out / "log.csv").read_text().splitlines()
    assert rows[0].startswith("iteration,") and len(rows) == 1 + config["agent_config"]["iterations"]
    assert isinstance(load_agent(path, "FourArm-v0"), CEMAgent)
    assert sorted(p.name for p in out.iterdir() if p.is_file()) == [  # every file in place, no temporary one left
        "agent.json", "agent.npz", "checkpoint.json", "checkpoint.npz", "config.json", "log.csv"]
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    # the folder holds a run: no silent overwrite; nor of a folder with only a config and a log in it
    assert_clean_error(run_script("train.py", "--agent", "cem", "--quick", "--out", out), "--overwrite")
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "config.json").write_text("mine")
    assert_clean_error(run_script("train.py", "--agent", "cem", "--quick", "--out", partial), "config.json exists")
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert [p.name for p in partial.iterdir()] == ["config.json"] and (partial / "config.json").read_text() == "mine"
    for args, match in ((["--seed", str(EVALUATION_SEED)], "--seed"), (["--budget", "-5"], "--budget"),
                        (["--population", "0"], "--population")):
        assert_clean_error(run_script("train.py", "--agent", "cem", "--quick", "--out", tmp_path / "x", *args), match)
    assert_clean_error(run_script("train.py", "--agent", "sac", "--out", tmp_path / "x"), "invalid choice")
    assert not (tmp_path / "x").exists()


def test_shipped_pretrained_agents_load_by_name_and_act():
    from baselines.registry import PRETRAINED_DIR, list_pretrained, pretrained_path

    shipped = list_pretrained()
    assert "cem-MZ-v0-likelihood-ideal-full" in shipped
    for stem in shipped:
        meta = json.loads((PRETRAINED_DIR / f"{stem}.json").read_text())
        agent = load_agent(meta["agent"], meta["env_id"], update=meta["update"], device=meta["device"],
                           phase_range=meta["phase_range"])
        assert pretrained_path(meta["agent"], meta["env_id"], update=meta["update"], device=meta["device"],
                               phase_range=meta["phase_range"]).stem == stem
        assert meta["seed"] < EVALUATION_SEED and meta["budget"]["env_steps"] > 0
        action, _ = agent.predict(np.zeros((2, agent.obs_dim), dtype=np.float32) + 0.1)
        assert action.shape == (2, agent.action_dim)
    assert isinstance(load_agent("cem", "MZ-v0"), CEMAgent)  # MZ's default phase range is "full"


# -- the public modes: the env's observation=, action=, reward= and truth_margin= -----------------------
PUBLIC = {**SMALL, "observation": "log_clock", "action": "relative", "truth_margin": 0.3}


def test_cem_on_relative_actions_starts_at_minus_the_estimate():
    """CEM's mu_0 = 0 gives u = 0 (sigmoid 1/2): on the env's ``action="relative"`` the control is ``-estimate``."""
    env = gym.make("FourArm-v0", **PUBLIC)
    policy = MLPPolicy(16, 3)
    obs, _ = env.reset(seed=4)
    for _ in range(3):
        estimate = env.unwrapped.engine.belief.mean[0].copy()
        action = policy.actions(np.zeros((1, policy.n_params)), obs[None, None])[0, 0]
        np.testing.assert_array_equal(action, 0.0)
        obs, _, _, _, info = env.step(action.astype(np.float32))
        np.testing.assert_array_equal(info["control"], -estimate)


def test_cem_and_ppo_train_on_env_kwargs_alone_and_record_them(tmp_path, fourarm):
    cem = train_cem("FourArm-v0", PUBLIC, CEMConfig(population=20, episodes=2, iterations=2), seed=0)
    assert cem.obs_dim == 16 and cem.metadata["env_kwargs"] == PUBLIC
    assert (cem.metadata["observation"], cem.metadata["action"]) == ("log_clock", "relative")
    config = PPOConfig(num_envs=4, n_steps=10, batch_size=20, total_timesteps=200, use_sde=True, log_std_init=-1.0)
    agent = train_ppo("FourArm-v0", {**PUBLIC, "reward": "log_trace"}, config, seed=0)
    assert agent.metadata["use_sde"] and agent.metadata["reward"] == "log_trace" and agent.obs_dim == 16
    loaded = load_agent(agent.save(tmp_path / "ppo"), "FourArm-v0")
    env = gym.make("FourArm-v0", **PUBLIC)
    obs = np.stack([env.reset(seed=s)[0] for s in range(3)])
    np.testing.assert_array_equal(loaded.predict(obs)[0], agent.predict(obs)[0])
    mean_agent = type(agent)(agent.policy, agent.metadata, stochastic=False)
    u = mean_agent.policy.get_distribution(torch.as_tensor(obs)).distribution.mean.detach().numpy()
    np.testing.assert_allclose(mean_agent.predict(obs)[0], np.clip(u, -1, 1), rtol=1e-6)


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_validate_agents_script_compares_agents_on_training_range_episodes(tmp_path, cem_agent):
    path = str(cem_agent.save(tmp_path / "cem"))
    runs = [run_script("validate_agents.py", "FourArm-v0", path, "--truths", "3", "--repetitions", "2")
            for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr[-3000:]
    results, again = (json.loads(r.stdout[r.stdout.index("{"):]) for r in runs)
    assert results == again and len(results[path]) == 1  # N = 10, the last probe of SMALL's episodes
    assert all(np.isfinite(v) and v > 0 for v in results[path])
    # validation must not touch the evaluation seeds
    assert_clean_error(run_script("validate_agents.py", "FourArm-v0", path, "--seed", str(EVALUATION_SEED - 1)),
                       "evaluation seeds")
    # the report on own truths: the validation line unchanged, one more line with its SE and median
    report = run_script("validate_agents.py", "FourArm-v0", path, "--truths", "3", "--repetitions", "2",
                        "--report-own", f"5:{EVALUATION_SEED}")
    assert report.returncode == 0, report.stderr[-3000:]
    reported = json.loads(report.stdout[report.stdout.index("{"):])
    assert reported[path] == results[path] and len(reported[f"{path} @ own 5"]) == 1
    assert "median" in report.stdout
    random = run_script("validate_agents.py", "FourArm-v0", "random", "--truths", "3", "--repetitions", "2")
    assert random.returncode == 0 and json.loads(random.stdout[random.stdout.index("{"):])["random"][0] > 0
    assert_clean_error(run_script("validate_agents.py", "FourArm-v0", path, "--report-own", "5:10"),
                       "evaluation seed >=")


def test_load_agent_names_the_sb3_loader_for_a_zip(tmp_path, cem_agent):
    """``load_agent("x.zip")`` used to say that x.npz was missing."""
    message = r"x\.zip is a \.zip, which is how stable-baselines3 saves a model; .* baselines\.registry\.load_sb3\("
    with pytest.raises(ValueError, match=message):
        load_agent("x.zip")
    with pytest.raises(ValueError, match=message):
        load_agent(tmp_path / "x.zip", "FourArm-v0")
    path = cem_agent.save(tmp_path / "x")  # even beside a saved x.npz, a .zip is not that agent
    with pytest.raises(ValueError, match=message):
        Agent.load(path.with_suffix(".zip"))
    assert isinstance(load_agent(path.with_suffix(".json")), CEMAgent)  # the metadata file names the agent too


@pytest.mark.parametrize("use_sde", [False, True])
def test_ppo_network_gives_the_float32_actions_of_a_float64_torch_copy(use_sde):
    """``GaussianNetwork`` (compiled float64) against SB3's float64 policy: the same float32 means and stds."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    from baselines.ppo import GaussianNetwork

    torch.manual_seed(0)
    obs_space = gym.spaces.Box(-np.inf, np.inf, (10,), dtype=np.float32)
    policy = ActorCriticPolicy(obs_space, gym.spaces.Box(-1.0, 1.0, (3,), dtype=np.float32), lambda _: 0.0,
                               net_arch=[64, 64], use_sde=use_sde, log_std_init=-1.0)
    with torch.no_grad():
        policy.log_std.add_(torch.randn_like(policy.log_std) * 0.3)
    copy = type(policy)(**policy._get_constructor_parameters()).double()
    copy.load_state_dict(policy.state_dict())
    inputs = np.random.default_rng(1).normal(size=(5000, 10))
    with torch.no_grad():
        latent = copy.mlp_extractor.forward_actor(torch.as_tensor(inputs))
        dist = copy._get_action_dist_from_latent(latent).distribution
        mean, std = dist.mean.numpy(), dist.stddev.numpy()
    got_mean, got_std = GaussianNetwork(policy)(inputs)
    np.testing.assert_allclose(got_mean, mean, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(got_mean.astype(np.float32), mean.astype(np.float32))
    np.testing.assert_array_equal(got_std.astype(np.float32), std.astype(np.float32))


def test_v1_ids_load_the_agents_trained_on_v0():
    """Until agents trained on v1 are shipped, a v1 id loads the v0 one (same spaces, physics and kwargs)."""
    from baselines.registry import pretrained_path

    assert pretrained_path("cem", "FourArm-v1") == pretrained_path("cem", "FourArm-v0")
    for name in ("cem", "ppo"):
        agent = load_agent(name, "interferometer_gym:FourArm-v1")
        assert agent.metadata["env_id"] == "FourArm-v0"
    env = gym.make("interferometer_gym:FourArm-v1")
    assert type(make_agent("bayes_risk", env)).__name__ == "BayesRiskAgent"
    with pytest.raises(ValueError, match="unknown env id 'FourArm-v2'"):
        load_agent("cem", "FourArm-v2")
