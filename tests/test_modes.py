"""The ``reward=``, ``observation=`` and ``truth_margin=`` env kwargs: both env checkers, what each reward
telescopes to, the ``"log"`` and ``"log_clock"`` observations' layout and bounds (also under adversarial actions
and collapsed posteriors), where the truths are drawn, clear errors for bad names, and env cards that list every
mode.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from interferometer_gym.envs import FourArmEnv, InterferometerEnv, MZEnv
from interferometer_gym.envs.engine import CLOCK_PERIODS, LOG_FLOOR, OBSERVATIONS, REWARDS, TRUTH_REWARDS
from interferometer_gym.physics import MachZehnder

#: One configuration per registered id (the user model's box is not symmetric, so widths differ per phase).
IDS = [
    ("MZ-v0", {}),
    ("FourArm-v0", {"n_particles": 300}),
    ("Interferometer-v0", {"model": MachZehnder(0.9), "low": 0.5, "high": 2.5}),
]
ID_NAMES = [env_id for env_id, _ in IDS]
SHORT = 10


def make(case, **extra) -> gym.Env:
    env_id, kwargs = case
    return gym.make(env_id, **{**kwargs, **extra})


@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("reward", sorted(REWARDS))
@pytest.mark.parametrize("case", IDS, ids=ID_NAMES)
def test_every_mode_passes_both_env_checkers_without_warnings(case, reward, observation):
    env = make(case, reward=reward, observation=observation).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env)
        sb3_check_env(env, warn=True)


def measures(engine) -> dict[str, float]:
    """Row 0's ``Tr Cov`` and ``Qloss`` now."""
    return {"trace": float(np.trace(engine.belief.covariance[0])), "qloss": float(engine.qloss()[0])}


#: What the return of each reward telescopes to, from the first and last measures (floors apply).
def expected_return(reward: str, first: dict, last: dict, floor: float) -> float:
    def log(x: float) -> float:
        return np.log(max(x, floor))

    return {
        "trace": first["trace"] - last["trace"],
        "log_trace": log(first["trace"]) - log(last["trace"]),
        "log_qloss": log(first["qloss"]) - log(last["qloss"]),
        "log_posterior_mse": log(first["qloss"] + first["trace"]) - log(last["qloss"] + last["trace"]),
    }[reward]


@pytest.mark.parametrize("reward", sorted(name for name, r in REWARDS.items() if not r.per_probe))
@pytest.mark.parametrize("case", IDS, ids=ID_NAMES)
def test_each_reward_telescopes_to_the_drop_of_its_measure(case, reward):
    """(The per-probe loss, ``"tracking"``, does not telescope: tests/test_drift.py checks it.)"""
    env = make(case, reward=reward, n_probes=SHORT)
    engine = env.unwrapped.engine
    env.reset(seed=3)
    first = measures(engine)
    rng = np.random.default_rng(4)
    total, terminated = 0.0, False
    while not terminated:
        _, r, terminated, _, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        total += r
    assert total == pytest.approx(expected_return(reward, first, measures(engine), engine.loss_floor), abs=1e-9)


def test_trace_reward_is_the_default_and_the_loss_floor_is_the_documented_one():
    env = gym.make("FourArm-v0")
    assert env.unwrapped.engine.reward == "trace" and env.unwrapped.engine.observation == "raw"
    assert env.unwrapped.engine.loss_floor == pytest.approx(3 * (LOG_FLOOR * np.pi) ** 2)
    assert set(TRUTH_REWARDS) <= set(REWARDS) and "trace" not in TRUTH_REWARDS and "log_trace" not in TRUTH_REWARDS


def test_truth_rewards_read_the_truth_and_the_others_do_not():
    """The same belief measured against two truths: only the measures of the truth rewards change."""
    env = gym.make("FourArm-v0", n_probes=SHORT)
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    engine = env.unwrapped.engine
    for reward, entry in REWARDS.items():
        engine.true_phase[0] = [0.5, 1.0, 1.5]
        first = entry.measure(engine)
        engine.true_phase[0] = [2.5, 2.0, 1.5]
        assert (entry.measure(engine) != first).all() == (reward in TRUTH_REWARDS), reward


@pytest.mark.parametrize("observation", ["log", "log_clock"])
@pytest.mark.parametrize("case", IDS, ids=ID_NAMES)
def test_log_observation_layout_matches_the_belief(case, observation):
    env = make(case, observation=observation, n_probes=SHORT)
    belief = env.unwrapped.engine.belief
    family = env.unwrapped.variant.family
    k = family.n_phases
    i, j = np.triu_indices(k, 1)
    env.reset(seed=6)
    rng = np.random.default_rng(5)
    for step in range(1, SHORT + 1):
        obs, _, _, _, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        clock = 2 * len(CLOCK_PERIODS) if observation == "log_clock" else 0
        assert obs.dtype == np.float32 and obs.shape == (k + 1 + k * (k + 1) // 2 + clock,)
        assert env.observation_space.contains(obs)
        cov = belief.covariance[0]
        std = np.sqrt(np.diag(cov))
        np.testing.assert_allclose(obs[:k], belief.mean[0], rtol=1e-6, atol=1e-6)
        assert obs[k] == np.float32(step / SHORT)
        np.testing.assert_allclose(obs[k + 1:2 * k + 1], np.log(std), rtol=1e-6)
        np.testing.assert_allclose(obs[2 * k + 1:obs.size - clock], cov[i, j] / (std[i] * std[j]), atol=1e-6)
        if clock:  # cos, then sin, of 2 pi m / P for the probe index m = probes used
            angle = 2 * np.pi * step / np.array(CLOCK_PERIODS)
            np.testing.assert_allclose(obs[-clock:], np.concatenate([np.cos(angle), np.sin(angle)]), atol=1e-7)


def test_log_observation_space_bounds_are_the_documented_ones():
    env = gym.make("Interferometer-v0", model=MachZehnder(), low=[0.0], high=[2.0], observation="log")
    np.testing.assert_allclose(env.observation_space.low, [0.0, 0.0, np.log(LOG_FLOOR * 2.0)], rtol=1e-6)
    np.testing.assert_allclose(env.observation_space.high, [2.0, 1.0, np.log(1.0)], atol=1e-7)
    four = gym.make("FourArm-v0", observation="log").observation_space
    np.testing.assert_array_equal(four.low[7:], -1.0)
    np.testing.assert_array_equal(four.high[7:], 1.0)
    clock = gym.make("FourArm-v0", observation="log_clock").observation_space  # "log", then the clock in [-1, 1]
    np.testing.assert_array_equal(clock.low[:10], four.low)
    np.testing.assert_array_equal(clock.high[:10], four.high)
    assert clock.shape == (16,) and (clock.low[10:] == -1.0).all() and (clock.high[10:] == 1.0).all()


def test_a_collapsed_posterior_sits_at_the_floor_inside_the_space():
    """An ideal MZ on a two-point grid (pi/4, 3 pi/4) probed at c = pi/4: outcome 0 has probability 0 at
    3 pi/4 (theta = pi), so the first outcome 0 collapses the posterior onto pi/4, variance exactly 0."""
    env = gym.make("MZ-v0", phase_range="half", particles="grid", n_particles=2, observation="log",
                   reward="log_trace", n_probes=30)
    env.reset(seed=1, options={"true_phase": [np.pi / 4]})
    for _ in range(30):
        obs, reward, _, _, info = env.step(np.array([0.25], dtype=np.float32))  # c = pi/4
        assert env.observation_space.contains(obs) and np.isfinite(reward)
    engine = env.unwrapped.engine
    assert engine.belief.covariance[0, 0, 0] == 0.0 and info["estimate"][0] == pytest.approx(np.pi / 4)
    assert obs[2] == env.observation_space.low[2]  # the log std floor, log(1e-6 pi)


ADVERSARIAL_ACTIONS = st.lists(st.lists(st.sampled_from([-1.0, -0.999, 0.0, 0.5, 1.0]), min_size=3, max_size=3),
                               min_size=1, max_size=40)


@settings(max_examples=25, deadline=None)
@given(actions=ADVERSARIAL_ACTIONS, seed=st.integers(0, 2**16), grid=st.booleans())
def test_log_observation_stays_inside_its_space_under_adversarial_actions(actions, seed, grid):
    """Extreme and repeated controls, small particle clouds (random or a fixed grid without resampling)."""
    kwargs = {"particles": "grid", "n_particles": 27, "resample": False} if grid else {"n_particles": 20}
    env = FourArmEnv(observation="log", reward="log_posterior_mse", n_probes=len(actions), **kwargs)
    obs, _ = env.reset(seed=seed)
    assert env.observation_space.contains(obs)
    for action in actions:
        obs, reward, _, _, _ = env.step(np.asarray(action, dtype=np.float32))
        assert env.observation_space.contains(obs), obs
        assert np.isfinite(reward)


@pytest.mark.parametrize("cls", [MZEnv, FourArmEnv])
@pytest.mark.parametrize(("kwarg", "value", "listed"), [
    ("reward", "log_cov", "'log_posterior_mse', 'log_qloss', 'log_trace', 'trace'"),
    ("reward", None, "'log_posterior_mse', 'log_qloss', 'log_trace', 'trace'"),
    ("observation", "normalized", "'log', 'log_clock', 'raw'"),
    ("observation", 3, "'log', 'log_clock', 'raw'"),
])
def test_bad_mode_lists_the_valid_ones(cls, kwarg, value, listed):
    with pytest.raises(ValueError, match=f"unknown {kwarg} {value!r}; valid: \\[{listed}"):
        cls(**{kwarg: value})
    with pytest.raises(ValueError, match=f"unknown {kwarg}"):
        gym.make_vec(cls.__name__.replace("Env", "-v0"), num_envs=2, vectorization_mode="vector_entry_point",
                     **{kwarg: value})


@pytest.mark.parametrize("cls", [MZEnv, FourArmEnv, InterferometerEnv])
def test_env_cards_list_every_mode(cls):
    doc = cls.__doc__
    rewards = doc.split("## Rewards", 1)[1].split("##", 1)[0]
    for reward in REWARDS:
        assert f'``"{reward}"``' in rewards
    assert rewards.count("Reads the truth") == len(TRUTH_REWARDS)
    assert "simulation only" in rewards
    observation = doc.split("## Observation Space", 1)[1].split("##", 1)[0]
    for name in OBSERVATIONS:
        assert f'``"{name}"``' in observation
    arguments = doc.split("## Arguments", 1)[1]
    assert "``reward``" in arguments and "``observation``" in arguments


@pytest.mark.parametrize("case", IDS, ids=ID_NAMES)
def test_truth_margin_scales_the_same_draw_into_the_shrunk_box(case):
    """The truth is the same uniform draw, mapped onto the box less the margin; the prior stays the whole box."""
    margin = 0.3
    plain, shrunk = make(case, n_probes=2), make(case, n_probes=2, truth_margin=margin)
    family = plain.unwrapped.variant.family
    width = family.high - family.low
    for seed in range(20):
        truth = plain.reset(seed=seed)[1]["true_phase"]
        inside = shrunk.reset(seed=seed)[1]["true_phase"]
        assert np.all(inside >= family.low + margin) and np.all(inside <= family.high - margin)
        np.testing.assert_allclose((inside - family.low - margin) / (width - 2 * margin),
                                   (truth - family.low) / width, rtol=1e-12)
        np.testing.assert_array_equal(shrunk.unwrapped.engine.belief.mean, plain.unwrapped.engine.belief.mean)
    fixed = family.low + 0.01  # the reset option is not bound by the margin
    assert np.array_equal(shrunk.reset(seed=0, options={"true_phase": fixed})[1]["true_phase"], fixed)


@pytest.mark.parametrize("margin, error, match", [(-0.1, ValueError, ">= 0.0"), (True, TypeError, "bool"),
                                                  ("0.3", TypeError, "str"), (2.0, ValueError, "leaves no room")])
def test_bad_truth_margins_are_refused_naming_the_kwarg(margin, error, match):
    with pytest.raises(error, match=match) as raised:
        gym.make("FourArm-v0", truth_margin=margin)
    assert "truth_margin" in str(raised.value)
