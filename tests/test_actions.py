"""The ``action=`` env kwarg: both env checkers, the relative map against its formula, the default unchanged,
and clear errors for bad names."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from interferometer_gym.envs import FourArmEnv, FourArmVectorEnv
from interferometer_gym.envs.actions import ACTIONS, RELATIVE_CAP, RELATIVE_SCALE, relative_controls
from interferometer_gym.families import FAMILIES
from interferometer_gym.physics import MachZehnder

IDS = [
    ("MZ-v0", {}),
    ("MZ-v0", {"phase_range": "half"}),
    ("FourArm-v0", {"n_particles": 300}),
    ("Interferometer-v0", {"model": MachZehnder(0.9), "low": 0.5, "high": 2.5}),
]


@pytest.mark.parametrize("observation", ["raw", "log"])
@pytest.mark.parametrize("case", IDS, ids=[f"{i}-{kw.get('phase_range', '')}" for i, kw in IDS])
def test_relative_actions_pass_both_env_checkers_without_warnings(case, observation):
    env_id, kwargs = case
    env = gym.make(env_id, action="relative", observation=observation, **kwargs).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env)
        sb3_check_env(env, warn=True)


def reference_controls(estimate, std, m, u, low, high):
    """The documented map, one phase at a time in plain Python."""
    out = []
    for e, s, x, lo, hi in zip(estimate, std, u, low, high, strict=True):
        offset = (1 if m % 2 == 0 else -1) * min(max(RELATIVE_SCALE * s * x, -RELATIVE_CAP), RELATIVE_CAP)
        c = -e + offset
        if hi - lo >= 2 * np.pi - 1e-9:
            c = lo + (c - lo) % (2 * np.pi)
        out.append(min(max(c, lo), hi))
    return np.array(out)


@settings(max_examples=200, deadline=None)
@given(family=st.sampled_from([("FourArm", "half"), ("MZ", "full"), ("MZ", "half")]),
       m=st.integers(0, 200), data=st.data())
def test_relative_controls_follow_the_documented_formula(family, m, data):
    fam = FAMILIES[family]
    k = fam.n_phases
    unit = st.floats(-1, 1, allow_nan=False)
    estimate = np.array([data.draw(st.floats(lo, hi)) for lo, hi in zip(fam.low, fam.high, strict=True)])
    std = np.array(data.draw(st.lists(st.floats(0, 2), min_size=k, max_size=k)))
    u = np.array(data.draw(st.lists(unit, min_size=k, max_size=k)))
    got = relative_controls(estimate, std, np.array([m]), u, fam.control_low, fam.control_high)
    # the compiled map does the formula's float64 operations: exactly its numbers
    np.testing.assert_array_equal(got, reference_controls(estimate, std, m, u, fam.control_low, fam.control_high))
    assert np.all(got >= fam.control_low) and np.all(got <= fam.control_high)


def test_zero_relative_action_probes_at_minus_the_estimate_and_the_default_is_absolute():
    env = FourArmEnv(n_probes=3, n_particles=200, action="relative")
    env.reset(seed=0)
    estimate = env.engine.belief.mean[0].copy()
    _, _, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    np.testing.assert_array_equal(info["control"], -estimate)
    default = FourArmEnv(n_probes=3, n_particles=200)
    assert default.engine.action == "absolute"
    default.reset(seed=0)
    np.testing.assert_array_equal(default.step(np.ones(3, dtype=np.float32))[4]["control"], np.zeros(3))


def test_relative_actions_still_refuse_bad_actions_and_bad_names():
    env = FourArmEnv(n_probes=3, n_particles=200, action="relative")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        env.step(np.full(3, 1.5, dtype=np.float32))
    for cls in (FourArmEnv, FourArmVectorEnv):
        with pytest.raises(ValueError, match=r"unknown action 'offset'; valid: \['absolute', 'relative'\]"):
            cls(action="offset")
    assert ACTIONS == ("absolute", "relative")


@pytest.mark.parametrize("env_id", ["FourArm-v0", "MZ-v0", "Interferometer-v0"])
def test_env_cards_describe_the_action_modes(env_id):
    cls = gym.spec(env_id).entry_point.split(":")[1]
    doc = getattr(__import__("interferometer_gym.envs", fromlist=[cls]), cls).__doc__
    assert "{actions}" not in doc
    for needle in ('``action`` (``"absolute"``)', '``"relative"``', "(-1)^m clip(4 std u, +-1 rad)"):
        assert needle in doc
