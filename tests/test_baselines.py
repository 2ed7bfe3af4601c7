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
    make_sb3_vec_env,
    train_cem,
    train_ppo,
)
from baselines.cem import MLPPolicy, anchor_weights, training_truths
from baselines.features import (
    ANCHOR_MARGIN,
    RELATIVE_CAP,
    RELATIVE_SCALE,
    feature_dim,
    policy_features,
    relative_actions,
)
from baselines.greedy import expected_variance, observation_moments
from interferometer_gym.envs.variants import FAMILIES
from interferometer_gym.families import EVALUATION_SEED

SMALL = {"n_probes": 10, "n_particles": 200}


@pytest.fixture(scope="module")
def fourarm():
    return gym.make("FourArm-v0", **SMALL)


@pytest.fixture(scope="module")
def cem_agent():
    return train_cem("FourArm-v0", SMALL, CEMConfig(population=20, episodes=2, iterations=2, features="log_cov"),
                     seed=0)


@pytest.fixture(scope="module")
def ppo_agent():
    config = PPOConfig(num_envs=4, n_steps=10, batch_size=20, total_timesteps=200, features="log_cov")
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


def test_log_cov_features_are_log_variances_and_correlations():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(3, 3))
    cov = a @ a.T
    iu = np.triu_indices(3)
    obs = np.concatenate([[1.0, 2.0, 3.0, 0.4], cov[iu]])
    features = policy_features(obs[None], 3, "log_cov")[0]
    corr = cov / np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
    expected = np.where(iu[0] == iu[1], np.log10(np.diag(cov))[iu[0]], corr[iu])
    np.testing.assert_allclose(features, np.concatenate([obs[:4], expected]))
    np.testing.assert_array_equal(policy_features(obs, 3, "raw"), obs)
    clock = policy_features(obs[None], 3, "log_cov_clock", n_probes=10)[0]  # probe index 4
    np.testing.assert_allclose(clock[:10], features)
    np.testing.assert_allclose(clock[10:], [1, 1, -1, 0, 0, 0], atol=1e-12)  # cos, sin of 2 pi 4 / (2, 4, 8)
    with pytest.raises(ValueError, match="unknown features"):
        MLPPolicy(10, 3, features="whitened")


def test_anchor_features_give_the_action_of_minus_the_estimate():
    obs = np.concatenate([[0.5, 1.5, 3.0, 0.4], np.eye(3)[np.triu_indices(3)]])
    features = policy_features(obs[None], 3, "log_cov_clock_anchor", n_probes=10)[0]
    np.testing.assert_allclose(features[:16], policy_features(obs[None], 3, "log_cov_clock", n_probes=10)[0])
    assert features.size == feature_dim(10, "log_cov_clock_anchor") == 19
    assert feature_dim(3, "log_cov_clock_anchor") == 10
    action = 2 / (1 + np.exp(-features[16:])) - 1  # the network's output map, 2 sigmoid - 1
    controls = (action - 1) * np.pi / 2  # FourArm's affine action -> control map onto [-pi, 0]
    np.testing.assert_allclose(controls, -np.clip(obs[:3], ANCHOR_MARGIN, np.pi - ANCHOR_MARGIN))


def test_anchor_init_starts_cem_at_minus_the_estimate():
    policy = MLPPolicy(10, 3, features="log_cov_clock_anchor", n_probes=10)
    obs = np.random.default_rng(3).uniform(0.2, 2.9, (1, 5, 10))
    controls = (policy.actions(anchor_weights(policy)[None], obs)[0] - 1) * np.pi / 2
    np.testing.assert_allclose(controls, -obs[0, :, :3])
    with pytest.raises(ValueError, match="needs features='log_cov_clock_anchor'"):
        CEMConfig(init="anchor", features="log_cov_clock").validate()
    with pytest.raises(ValueError, match="unknown CEM init"):
        CEMConfig(init="ones").validate()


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
    config = CEMConfig(population=20, episodes=2, iterations=2, features="log_cov")
    again = train_cem("FourArm-v0", SMALL, config, seed=0)
    np.testing.assert_array_equal(again.params, cem_agent.params)
    other = train_cem("FourArm-v0", SMALL, config, seed=1)
    assert not np.array_equal(other.params, cem_agent.params)


def test_ppo_training_is_reproducible(ppo_agent):
    config = PPOConfig(num_envs=4, n_steps=10, batch_size=20, total_timesteps=200, features="log_cov")
    again = train_ppo("FourArm-v0", SMALL, config, seed=0)
    weights = {k: v for k, v in ppo_agent.arrays().items() if k.startswith("policy.")}
    assert weights
    for key, value in weights.items():
        np.testing.assert_array_equal(again.arrays()[key], value, err_msg=key)


def test_sb3_adapter_resets_in_the_same_step_and_matches_the_native_env():
    n, probes = 3, 4
    adapter = make_sb3_vec_env("FourArm-v0", n, n_probes=probes, n_particles=100)
    native = gym.make_vec("FourArm-v0", num_envs=n, vectorization_mode="vector_entry_point",
                          n_probes=probes, n_particles=100)
    adapter.seed(7)
    np.testing.assert_array_equal(adapter.reset(), native.reset(seed=7)[0])
    rng = np.random.default_rng(0)
    for t in range(probes):
        actions = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
        obs, rewards, dones, infos = adapter.step(actions)
        native_obs, native_rewards, terminated, _, _ = native.step(actions)
        np.testing.assert_array_equal(rewards, native_rewards.astype(np.float32))
        np.testing.assert_array_equal(dones, terminated)
        if t < probes - 1:
            np.testing.assert_array_equal(obs, native_obs)
    for b in range(n):  # finished: the terminal observation is the native one, the new episode has begun
        np.testing.assert_array_equal(infos[b]["terminal_observation"], native_obs[b])
    assert np.all(obs[:, 3] == 0.0)  # probes used / n_probes of the fresh episodes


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


# -- relative actions, training truths, the adapter's reward ------------------------------------------
FOURARM = FAMILIES[("FourArm", "half")]


def observation(estimate, variances, probes_used, n_probes=10):
    """A FourArm observation with a diagonal covariance."""
    cov = np.diag(variances)[np.triu_indices(3)]
    return np.concatenate([estimate, [probes_used / n_probes], cov])[None]


def controls_of(actions, family=FOURARM):
    return family.control_low + (actions + 1) * 0.5 * (family.control_high - family.control_low)


def test_relative_actions_offset_minus_the_estimate_in_posterior_stds_with_alternating_sign():
    est, var = np.array([0.4, 1.5, 2.7]), np.array([0.01, 0.04, 0.0025])
    for probes_used, sign in ((0, 1.0), (1, -1.0), (6, 1.0)):
        obs = observation(est, var, probes_used)
        np.testing.assert_allclose(controls_of(relative_actions(obs, np.zeros((1, 3)), FOURARM, 10))[0], -est)
        u = np.array([[0.5, -0.25, 1.0]])
        expected = -est + sign * RELATIVE_SCALE * np.sqrt(var) * u[0]
        np.testing.assert_allclose(controls_of(relative_actions(obs, u, FOURARM, 10))[0], expected)
    wide = observation(est, [1.0, 1.0, 1.0], 0)  # 4 std = 4 rad: capped at RELATIVE_CAP
    np.testing.assert_allclose(controls_of(relative_actions(wide, np.array([[1.0, -1.0, 0.0]]), FOURARM, 10))[0],
                               np.clip(-est + [RELATIVE_CAP, -RELATIVE_CAP, 0.0], -np.pi, 0.0))
    mz = FAMILIES[("MZ", "full")]  # a control range of the whole circle: -estimate is wrapped onto it
    obs = np.array([[5.0, 0.0, 1e-4]])
    np.testing.assert_allclose(controls_of(relative_actions(obs, np.zeros((1, 1)), mz, 10), mz)[0], [2 * np.pi - 5.0])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, np.pi), min_size=3, max_size=3), st.lists(st.floats(0.0, 3.0), min_size=3, max_size=3),
       st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3), st.integers(0, 10))
def test_relative_actions_stay_in_the_action_box(estimate, variances, u, probes_used):
    actions = relative_actions(observation(estimate, variances, probes_used), np.array([u]), FOURARM, 10)
    assert np.all(np.abs(actions) <= 1.0)


def test_relative_cem_starts_at_minus_the_estimate():
    policy = MLPPolicy(10, 3, features="log_cov_clock", n_probes=10, action_map="relative", family=FOURARM)
    obs = observation([0.3, 1.0, 2.5], [0.1, 0.2, 0.3], 4)[None]
    actions = policy.actions(np.zeros((1, policy.n_params)), obs)  # mu_0 = 0: sigmoid 1/2, u = 0
    np.testing.assert_allclose(controls_of(actions[0, 0]), [-0.3, -1.0, -2.5])
    with pytest.raises(ValueError, match="needs the env's family"):
        MLPPolicy(10, 3, action_map="relative")
    with pytest.raises(ValueError, match="unknown action map"):
        CEMConfig(action_map="polar").validate()
    with pytest.raises(ValueError, match="is for absolute actions"):
        CEMConfig(init="anchor", features="log_cov_clock_anchor", action_map="relative").validate()


def test_training_truths_stay_inside_the_margin():
    rng = np.random.default_rng(0)
    assert training_truths(FOURARM, rng, 5, 0.0) is None  # the prior
    truths = training_truths(FOURARM, rng, 500, 0.3)
    assert truths.shape == (500, 3) and truths.min() >= 0.3 and truths.max() <= np.pi - 0.3
    for bad in (-0.1, np.pi / 2, "0.3", True):
        with pytest.raises((TypeError, ValueError), match="truth_margin"):  # TypeError: not a number
            CEMConfig(truth_margin=bad).validate()


def test_sb3_adapter_draws_truths_in_the_margin_maps_relative_actions_and_pays_log_cov():
    n, probes = 4, 3
    adapter = make_sb3_vec_env("FourArm-v0", n, action_map="relative", truth_margin=0.5, reward="log_cov",
                               n_probes=probes, n_particles=100)
    adapter.seed(11)
    adapter.reset()
    engine = adapter.env.engine
    rng = np.random.default_rng(1)
    for _ in range(2 * probes):  # two episodes per row: the autoreset draws inside the margin too
        assert np.all((engine.true_phase >= 0.5) & (engine.true_phase <= np.pi - 0.5))
        before = engine.observations().astype(np.float64)
        u = rng.uniform(-1, 1, (n, 3))
        expected_actions = relative_actions(before, u, FOURARM, probes)
        trace_before = np.trace(engine.belief.covariance, axis1=1, axis2=2)
        adapter.step_async(u)
        np.testing.assert_array_equal(adapter._actions, expected_actions)
        _, rewards, dones, _ = adapter.step_wait()
        for b in np.flatnonzero(~dones):  # finished rows have already started their next episode
            trace_after = np.trace(engine.belief.covariance[b])
            np.testing.assert_allclose(rewards[b], np.log(trace_before[b]) - np.log(trace_after), rtol=1e-5)
    with pytest.raises(ValueError, match="unknown reward"):
        make_sb3_vec_env("FourArm-v0", 1, reward="qloss", n_probes=2, n_particles=10)


def test_relative_ppo_with_state_dependent_exploration_round_trips(tmp_path, fourarm):
    config = PPOConfig(num_envs=4, n_steps=10, batch_size=20, total_timesteps=200, features="log_cov_clock",
                       action_map="relative", reward="log_cov", truth_margin=0.3, use_sde=True, log_std_init=-1.0)
    agent = train_ppo("FourArm-v0", SMALL, config, seed=0)
    assert agent.metadata["use_sde"] and agent.metadata["action_map"] == "relative"
    loaded = load_agent(agent.save(tmp_path / "ppo"), "FourArm-v0")
    obs = np.stack([fourarm.reset(seed=s)[0] for s in range(3)])
    np.testing.assert_array_equal(loaded.predict(obs)[0], agent.predict(obs)[0])
    mean_agent = type(agent)(agent.policy, agent.metadata, stochastic=False)
    u = mean_agent.policy.get_distribution(torch.as_tensor(
        policy_features(obs, 3, "log_cov_clock", 10), dtype=torch.float32)).distribution.mean.detach().numpy()
    np.testing.assert_allclose(mean_agent.predict(obs)[0], relative_actions(obs.astype(float), np.clip(u, -1, 1),
                                                                         FOURARM, 10), rtol=1e-6)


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
