"""The resource envs ``MultiPassMZ-v0`` and ``Ramsey-v0`` (docs/design.md §17): Gymnasium's and SB3's checkers,
vector == single, pickling, seeded determinism, budget accounting, circular symmetry and clear errors."""

from __future__ import annotations

import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from test_vector_parity import assert_identical

import interferometer_gym
from interferometer_gym.circular import TWO_PI
from interferometer_gym.envs.resource_config import ResourceConfig
from interferometer_gym.envs.resource_engine import ResourceEngine

CASES = [
    ("MultiPassMZ-v0", {}),
    ("MultiPassMZ-v0", {"budget": 64, "max_passes": 16, "transmission": 0.9, "visibility": 0.95}),
    ("Ramsey-v0", {}),
    ("Ramsey-v0", {"T2": 10.0, "budget": 200.0, "overhead": 1.0, "t_max": 50.0}),
    ("Ramsey-v0", {"T2": 10.0, "resource": "shots", "budget": 24, "decay": "gaussian", "t_max": 64.0}),
    ("MultiPassMZ-v0", {"budget": 100, "action": "relative"}),
    ("Ramsey-v0", {"T2": 10.0, "t_max": 100.0, "action": "relative"}),
]
IDS = [f"{env_id}-{i}" for i, (env_id, _) in enumerate(CASES)]


def test_registered_ids():
    assert interferometer_gym.RESOURCE_ENV_IDS == ("MultiPassMZ-v0", "Ramsey-v0")
    for env_id in interferometer_gym.RESOURCE_ENV_IDS:
        assert env_id in gym.registry


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_checkers_without_warnings(case):
    env_id, kwargs = case
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(gym.make(env_id, **kwargs).unwrapped)
        sb3_check_env(gym.make(env_id, **kwargs), warn=True)


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_a_config_kwargs_build_the_same_env_again(case):
    """``config.kwargs()`` (every kwarg, defaults filled in) is a valid set of kwargs of the same config: a count
    budget stays an int (it was 1024.0, which the count's integer check refuses)."""
    env_id, kwargs = case
    config = gym.make(env_id, **kwargs).unwrapped.config
    again = gym.make(env_id, **config.kwargs()).unwrapped.config
    assert again == config
    assert type(config.budget) is (float if config.resource == "time" else int)


def _episode(env, seed, actions_seed=0):
    rng = np.random.default_rng(actions_seed)
    out = [env.reset(seed=seed)]
    while True:
        out.append(env.step(rng.uniform(-1, 1, 2).astype(np.float32)))
        if out[-1][2]:
            return out


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_budget_is_spent_exactly_and_never_exceeded(case):
    env_id, kwargs = case
    env = gym.make(env_id, **kwargs)
    budget = env.unwrapped.engine.budget
    for seed in range(3):
        steps = _episode(env, seed, seed)
        used = [s[-1]["resource_used"] for s in steps]
        assert all(u <= budget for u in used) and np.all(np.diff(used) > 0)
        last = steps[-1][-1]
        overhead = kwargs.get("overhead", 0.0)
        assert last["resource_left"] <= overhead and last["resource_left"] >= 0.0
        if overhead == 0.0:
            assert last["resource_used"] == budget
        assert sum(s[-1]["capped"] for s in steps[1:]) <= 1  # only the last probe may be cut to what is left
        with pytest.raises(RuntimeError, match="reset"):
            env.step(env.action_space.sample())


def test_capped_probe_spends_what_is_left_and_info_says_so():
    env = gym.make("MultiPassMZ-v0", budget=10, max_passes=8)
    env.reset(seed=0)
    *_, info = env.step(np.array([1.0, 0.0], dtype=np.float32))  # 8 passes
    assert info["multiplier"] == 8 and not info["capped"] and info["resource_left"] == 2
    _, _, terminated, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))  # asks 8, 2 are left
    assert terminated and info["capped"] and info["multiplier"] == 2 and info["resource_used"] == 10


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_seeded_determinism_and_pickling(case):
    env_id, kwargs = case
    a, b = gym.make(env_id, **kwargs), gym.make(env_id, **kwargs)
    assert_identical(tuple(_episode(a, 5)), tuple(_episode(b, 5)))
    env = gym.make(env_id, **kwargs)
    env.reset(seed=1)
    env.step(np.array([0.3, -0.2], dtype=np.float32))
    twin = pickle.loads(pickle.dumps(env))
    action = np.array([0.5, 0.1], dtype=np.float32)
    assert_identical(env.step(action), twin.step(action))


def _script(envs, n_steps, seed):
    rng = np.random.default_rng(seed)
    record = [envs.reset(seed=seed)]
    finished = np.zeros(envs.num_envs, dtype=bool)
    for t in range(n_steps):
        if t == 2:
            mask = np.array([True, False, True])
            record.append(envs.reset(seed=[seed + 10, seed + 11, None],
                                     options={"reset_mask": mask, "true_phase": np.array([0.4])}))
            finished &= ~mask
        if envs.metadata["autoreset_mode"] == AutoresetMode.DISABLED and finished.any():
            record.append(envs.reset(options={"reset_mask": finished.copy()}))
        step = envs.step(rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32))
        finished = np.asarray(step[2])
        record.append(step)
    return record


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("case", [("MultiPassMZ-v0", {"budget": 40, "max_passes": 16}),
                                  ("Ramsey-v0", {"budget": 60.0, "t_max": 30.0, "T2": 20.0})], ids=["mp", "ramsey"])
def test_native_vector_env_equals_sync_vector_env(case, mode):
    env_id, kwargs = case
    native = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs)
    sync = gym.make_vec(env_id, num_envs=3, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode},
                        **kwargs)
    assert native.single_observation_space == sync.single_observation_space
    for t, (mine, theirs) in enumerate(zip(_script(native, 20, 3), _script(sync, 20, 3), strict=True)):
        assert_identical(mine, theirs, f"call {t}")


def test_rotating_truth_and_controls_together_leaves_every_loss_unchanged():
    config = ResourceConfig.of("MultiPassMZ", budget=60, max_passes=16)
    rng = np.random.default_rng(0)
    ks = rng.integers(1, 17, 30).astype(float)
    cs = rng.uniform(-np.pi, np.pi, 30)
    losses = []
    for shift in (0.0, 1.234, -2.5):
        engine = ResourceEngine(config, 1)
        gen = np.random.default_rng(9)
        engine.reset_rows([0], [gen], [np.array([(2.0 + shift) % TWO_PI])])
        record = []
        for k, c in zip(ks, cs, strict=True):
            if k > engine.resource_left[0]:  # a capped probe would use fewer passes than the rotation assumes
                break
            engine.step(np.array([[k, c - k * shift]]), [gen], validated=True)
            record.append((engine.squared_error()[0], engine.holevo_variance()[0], engine.last_outcome[0]))
        losses.append(np.array(record))
    for other in losses[1:]:
        assert np.array_equal(other[:, 2], losses[0][:, 2])  # the same outcomes
        defined = np.isfinite(losses[0][:, 1])  # while E e^{i phi} = 0 the circular mean is undefined (0 by convention)
        assert defined.sum() > 5 and np.array_equal(np.isfinite(other[:, 1]), defined)
        assert np.allclose(other[defined, :2], losses[0][defined, :2], rtol=1e-9, atol=1e-12)


def test_estimate_is_the_circular_mean_across_the_ends_of_the_box():
    env = gym.make("MultiPassMZ-v0", budget=200, max_passes=1)
    env.reset(seed=0, options={"true_phase": np.array([0.01])})
    for i in range(199):  # k = 1, c = 0 and pi / 2 in turn: cos and sin of phi
        *_, info = env.step(np.array([-1.0, 0.5 * (i % 2)], dtype=np.float32))
    assert info["squared_error"] < 0.05  # the Euclidean mean of a posterior across 0 / 2 pi would be near pi
    assert math.isclose(info["squared_error"], ((info["estimate"][0] - 0.01 + np.pi) % TWO_PI - np.pi) ** 2)


@pytest.mark.parametrize("env_id, kwargs, match", [
    ("MultiPassMZ-v0", {"budget": 0}, "budget"),
    ("MultiPassMZ-v0", {"budget": -3}, "budget"),
    ("MultiPassMZ-v0", {"budget": 10.5}, "budget"),
    ("MultiPassMZ-v0", {"max_passes": 0}, "max_passes"),
    ("MultiPassMZ-v0", {"transmission": 0.0}, "transmission"),
    ("MultiPassMZ-v0", {"transmission": 1.5}, "transmission"),
    ("MultiPassMZ-v0", {"visibility": float("nan")}, "visibility"),
    ("MultiPassMZ-v0", {"T2": 1.0}, "T2"),
    ("Ramsey-v0", {"T2": 0.0}, "T2"),
    ("Ramsey-v0", {"T2": -1.0}, "T2"),
    ("Ramsey-v0", {"T2": float("nan")}, "T2"),
    ("Ramsey-v0", {"budget": float("inf")}, "budget"),
    ("Ramsey-v0", {"resource": "passes"}, "resource"),
    ("Ramsey-v0", {"t_min": 5.0, "t_max": 2.0}, "t_min"),
    ("Ramsey-v0", {"resource": "shots", "budget": 24, "overhead": 1.0}, "overhead"),
    ("Ramsey-v0", {"decay": "linear"}, "decay"),
    ("Ramsey-v0", {"omega_range": (1.0, 0.0)}, "omega_range"),
    ("Ramsey-v0", {"max_passes": 3}, "max_passes"),
    ("Ramsey-v0", {"action": "steepest"}, "action"),
])
def test_bad_kwargs_are_refused_by_name(env_id, kwargs, match):
    with pytest.raises((TypeError, ValueError), match=match):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize("action, error", [
    (np.array([np.nan, 0.0]), ValueError), (np.array([0.0, 1.5]), ValueError), (np.array([0.0]), ValueError),
    (np.array([[0.0, 0.0]]), ValueError), (["a", "b"], TypeError), (np.array([True, False]), TypeError),
])
def test_bad_actions_are_refused_and_change_nothing(action, error):
    env, twin = gym.make("Ramsey-v0", T2=10.0), gym.make("Ramsey-v0", T2=10.0)
    env.reset(seed=3)
    twin.reset(seed=3)
    with pytest.raises(error, match="action"):
        env.step(action)
    ok = np.array([0.2, 0.2], dtype=np.float32)
    assert_identical(env.step(ok), twin.step(ok))


def test_truth_outside_the_prior_box_is_refused():
    env = gym.make("MultiPassMZ-v0")
    with pytest.raises(ValueError, match="outside"):
        env.reset(options={"true_phase": np.array([TWO_PI])})
    env = gym.make("Ramsey-v0", omega_range=(0.0, 2.0))
    env.reset(options={"true_phase": np.array([2.0])})
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"true_phase": np.array([0.1, 0.2])})


def test_limits_are_computed_per_task():
    env = gym.make("Ramsey-v0", T2=10.0, t_max=1000.0).unwrapped
    limits = env.limits(1024.0)
    assert limits["heisenberg"] == math.pi / 1024 and limits["sql"] == 1 / 32
    assert math.isclose(limits["fisher_rate"] ** 2, 2 * math.e / (10.0 * 1024.0), rel_tol=1e-9)
    env = gym.make("MultiPassMZ-v0").unwrapped
    assert env.limits(1024)["heisenberg"] == math.pi / 1024


def test_relative_action_probes_the_steepest_point_at_the_estimate():
    env = gym.make("Ramsey-v0", T2=10.0, t_max=100.0, action="relative")
    env.reset(seed=2)
    for a0 in (-0.5, 0.0, 0.4):
        estimate = env.unwrapped.engine.estimate()[0]
        *_, info = env.step(np.array([a0, 0.0], dtype=np.float32))
        t = info["multiplier"]
        assert abs(np.angle(np.exp(1j * (info["control"] - (np.pi / 2 - t * estimate))))) < 1e-12
    engine = env.unwrapped.engine
    controls = engine.controls_from_actions(engine.actions_of([3.3], [-1.0]))
    assert math.isclose(controls[0, 0], 3.3) and abs(np.angle(np.exp(1j * (controls[0, 1] + 1.0)))) < 1e-12


def test_action_map_round_trips():
    engine = gym.make("MultiPassMZ-v0", max_passes=100).unwrapped.engine
    for k in (1, 2, 7, 50, 100):
        assert engine.controls_from_actions(engine.actions_of([k], [0.3]))[0, 0] == k
    engine = gym.make("Ramsey-v0").unwrapped.engine
    controls = engine.controls_from_actions(engine.actions_of([3.3], [-1.0]))
    assert math.isclose(controls[0, 0], 3.3) and math.isclose(controls[0, 1], -1.0)
