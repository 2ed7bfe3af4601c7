"""Drift (docs/design.md §18): the walk of the truth and of the belief, the tracking tasks, clear errors."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import ndtr

import interferometer_gym
from interferometer_gym.drift import (
    BeliefWalk,
    _half_kernel,
    _pairwise_sum,
    check_drift,
    diffuse_grid,
    diffuse_rows,
    grid_kernel,
    reflect_into,
    walk,
)
from interferometer_gym.families import TRACKING_TASKS

TWO_PI = 2 * np.pi


def test_check_drift_takes_a_number_or_one_per_phase():
    np.testing.assert_array_equal(check_drift("drift", 0.1, 3), [0.1, 0.1, 0.1])
    np.testing.assert_array_equal(check_drift("drift", [0.1, 0.0], 2), [0.1, 0.0])
    for bad, error, words in [(-0.1, ValueError, ">= 0"), (float("nan"), ValueError, "finite"),
                              ([0.1, 0.2], ValueError, "shape (3,)"), ("x", TypeError, "drift"),
                              (True, TypeError, "drift")]:
        with pytest.raises(error, match="drift") as caught:
            check_drift("drift", bad, 3)
        assert words in str(caught.value)


def test_the_walk_has_the_stated_increments_and_boundaries():
    rng = np.random.default_rng(3)
    n, std = 200_000, np.array([0.05, 0.2])
    x = np.full((n, 2), [1.0, 2.0])
    normals = rng.standard_normal((n, 2))
    walk(x, std, normals, np.zeros(2), np.full(2, 10.0), False)  # far from the edges: plain increments
    increments = x - [1.0, 2.0]
    np.testing.assert_allclose(increments.var(axis=0), std**2, rtol=0.02)
    assert np.all(np.abs(increments.mean(axis=0)) < 4 * std / np.sqrt(n))
    # a circle wraps, a box reflects (a mirror at each edge)
    x = np.array([[TWO_PI - 0.1], [0.05]])
    walk(x, np.array([1.0]), np.array([[0.3], [-0.2]]), np.zeros(1), np.full(1, TWO_PI), True)
    np.testing.assert_allclose(x[:, 0], [0.2, TWO_PI - 0.15])
    x = np.array([[1e-17]])  # a step a hair below 0 stays in [0, 2 pi): (-tiny) % 2 pi rounds to 2 pi itself
    walk(x, np.array([1.0]), np.array([[-2e-17]]), np.zeros(1), np.full(1, TWO_PI), True)
    assert 0.0 <= x[0, 0] < TWO_PI
    x = np.array([[np.pi - 0.1], [0.05]])
    walk(x, np.array([1.0]), np.array([[0.3], [-0.2]]), np.zeros(1), np.full(1, np.pi), False)
    np.testing.assert_allclose(x[:, 0], [np.pi - 0.2, 0.15])


@settings(max_examples=50, deadline=None)
@given(st.floats(-50, 50), st.floats(0.1, 5))
def test_reflection_stays_in_the_box_and_is_a_mirror(x, width):
    y = reflect_into(x, 0.0, width)
    assert 0.0 <= y <= width
    assert np.isclose(reflect_into(-x, 0.0, width), reflect_into(x, 0.0, width))  # mirror about the low edge
    assert np.isclose(reflect_into(x + 2 * width, 0.0, width), y)  # period 2 width


@settings(max_examples=30, deadline=None)
@given(st.floats(1e-4, 0.5), st.integers(16, 400))
def test_the_grid_kernel_is_a_distribution_with_the_walk_s_variance(std, n_cells):
    spacing = TWO_PI / n_cells
    offsets, probs = grid_kernel(std, spacing)
    assert np.isclose(probs.sum(), 1.0) and np.all(probs >= 0)
    np.testing.assert_allclose(probs, probs[::-1])  # symmetric
    # against the definition by quadrature: a position uniform in the cell (u, midpoints), then the step
    n_u = int(max(4000, 50 * spacing / std))  # midpoints finer than the step
    u = (np.arange(n_u) + 0.5) / n_u * spacing
    direct = [np.mean(ndtr(((d + 1) * spacing - u) / std) - ndtr((d * spacing - u) / std)) for d in offsets]
    np.testing.assert_allclose(probs, direct, rtol=0, atol=1e-6)  # the quadrature's error
    if std > spacing:  # then about the walk's variance and the cell's (a uniform difference: spacing^2 / 6)
        np.testing.assert_allclose((offsets**2 * probs).sum() * spacing**2, std**2 + spacing**2 / 6, rtol=1e-3)


def test_the_compiled_sum_is_numpy_s_bit_for_bit():
    """``_pairwise_sum`` (what the compiled kernel normalises by) against ``ndarray.sum`` on every length through
    several of NumPy's pairwise splits, at an offset too, with magnitudes that make the order of additions matter."""
    rng = np.random.default_rng(8)
    for n in [*range(0, 300), 511, 1000, 4099]:
        a = rng.random(n + 3) * 10.0 ** rng.integers(-20, 20, n + 3)
        assert _pairwise_sum(a, 3, n) == a[3:].sum(), n


def _numpy_grid_kernel(std: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """The kernel as NumPy built it before it was compiled (the reference of the test below)."""
    if not std > 0:
        return np.zeros(1, dtype=np.int64), np.ones(1)
    reach = int(np.ceil(9 * std / spacing)) + 1
    half = np.empty(reach + 1)
    _half_kernel(std, spacing, half)
    probs, offsets = np.concatenate([half[:0:-1], half]), np.arange(-reach, reach + 1)
    keep = probs > 1e-17 * probs.sum()
    return offsets[keep].astype(np.int64), probs[keep] / probs[keep].sum()


@pytest.mark.parametrize("spacing", [1 / 1024, 0.37, TWO_PI / 128])
def test_the_compiled_grid_kernel_equals_numpy_s_bit_for_bit(spacing):
    for std in [0.0, 1e-9, 0.3 * spacing, spacing, 2.7 * spacing, 40 * spacing, 3e-4, 3e-3]:
        offsets, probs = grid_kernel(std, spacing)
        expected_offsets, expected_probs = _numpy_grid_kernel(std, spacing)
        np.testing.assert_array_equal(offsets, expected_offsets)
        np.testing.assert_array_equal(probs, expected_probs)


@pytest.mark.parametrize("circular", [False, True], ids=["box", "circle"])
@pytest.mark.parametrize("n", [3, 9, 64, 1024])
def test_diffuse_rows_equals_diffuse_grid_with_each_row_s_kernel_bit_for_bit(circular, n):
    """A step of its own per row (the resource families' probes), in one call: the same sums as ``diffuse_grid`` with
    that row's ``grid_kernel``, on grids narrower and wider than the kernels, with zero weights and a row left out."""
    rng = np.random.default_rng(n)
    weights = rng.random((4, n)) ** 6
    weights[:, rng.random(n) < 0.2] = 0.0
    weights[:, 0] += 1e-3  # no row all zero
    weights /= weights.sum(axis=1, keepdims=True)
    rows, stds = np.array([0, 1, 3]), np.array([0.4, 3.0, 25.0]) / n
    expected = weights.copy()
    for row, std in zip(rows, stds, strict=True):
        offsets, probs = grid_kernel(std, 1.0 / n)
        diffuse_grid(expected, np.array([row]), (n,), offsets[None], probs[None], circular, np.zeros(n))
    diffuse_rows(weights, rows, stds, 1.0 / n, circular, np.zeros(n))
    np.testing.assert_array_equal(weights, expected)


def test_the_circle_s_fft_convolution_equals_the_direct_one():
    rng = np.random.default_rng(0)
    weights = rng.random((3, 128)) ** 8
    weights /= weights.sum(axis=1, keepdims=True)
    walker = BeliefWalk(0.2, [0.0], [TWO_PI], True, grid_shape=(128,))
    direct = weights.copy()
    offsets, probs = grid_kernel(0.2, TWO_PI / 128)
    diffuse_grid(direct, np.arange(3), (128,), offsets[None], probs[None], True, np.empty(128))
    walker.convolve(weights, np.arange(3))
    np.testing.assert_allclose(weights, direct, rtol=0, atol=1e-15)


def test_a_box_grid_conserves_mass_and_spreads():
    weights = np.zeros((1, 64))
    weights[0, 0] = 1.0  # at the box's edge: the walk reflects, nothing is lost
    BeliefWalk(0.3, [0.0], [np.pi], False, grid_shape=(64,)).convolve(weights, np.array([0]))
    assert np.isclose(weights.sum(), 1.0) and weights[0, 0] < 1.0 and weights[0, 1] > 0


def exact_tracking_posterior(controls, outcomes, drift, n_grid=4096):
    """An independent exact filter of MZ's full range: a fine grid, the Bayes update, then the walk as a wrapped
    Gaussian applied by its Fourier coefficients ``exp(-m^2 s^2 / 2)``; returns the circular mean after each probe."""
    phi = (np.arange(n_grid) + 0.5) * TWO_PI / n_grid
    damping = np.exp(-0.5 * (np.fft.rfftfreq(n_grid, 1.0 / n_grid) * drift) ** 2)
    w = np.full(n_grid, 1.0 / n_grid)
    means = []
    for c, d in zip(controls, outcomes, strict=True):
        p0 = 0.5 * (1 + np.cos(phi + c))
        w = w * (p0 if d == 0 else 1 - p0)
        w = np.maximum(np.fft.irfft(np.fft.rfft(w) * damping, n_grid), 0.0)
        w /= w.sum()
        means.append(np.angle(np.sum(w * np.exp(1j * phi))) % TWO_PI)
    return np.array(means)


def test_mztrack_s_filter_equals_an_exact_posterior_of_the_moving_phase():
    env = gym.make("MZTrack-v0", n_probes=400)
    _, info = env.reset(seed=5)
    rng = np.random.default_rng(1)
    controls, outcomes, estimates = [], [], []
    for _ in range(400):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        controls.append(info["control"][0])
        outcomes.append(info["outcome"])
        estimates.append(info["estimate"][0])
    drift = TRACKING_TASKS["MZTrack"].drift
    exact = exact_tracking_posterior(controls, outcomes, drift)
    error = np.abs((np.array(estimates) - exact + np.pi) % TWO_PI - np.pi)
    # the env's 1000-cell grid against a 4096-point one: the cell kernel adds spacing^2 / 6 to each step's variance
    assert np.quantile(error, 0.99) < 2e-3 and error.max() < 1e-2


def tracking_loss(env_id, seed, n_envs=16, **kwargs):
    env = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **kwargs)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    losses = []
    for _ in range(env.unwrapped.n_probes if hasattr(env.unwrapped, "n_probes") else 1000):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        losses.append(info["qloss"])
    return np.array(losses)


@pytest.mark.parametrize("env_id", ["MZTrack-v0", "FourArmTrack-v0"])
def test_a_static_filter_loses_lock_where_the_tracking_filter_keeps_it(env_id):
    """Mismatched drift as documented: filter_drift=0 is the static filter, overconfident on a drifting truth."""
    burn_in = TRACKING_TASKS[env_id.removesuffix("-v0")].burn_in
    tracked = tracking_loss(env_id, 2, n_probes=600)[burn_in:].mean()
    static = tracking_loss(env_id, 2, n_probes=600, filter_drift=0)[burn_in:].mean()
    assert static > 2 * tracked


def test_drift_zero_draws_nothing_and_changes_nothing():
    runs = []
    for kwargs in ({}, {"drift": 0.0}, {"drift": 0, "filter_drift": 0.0}):
        env = gym.make("FourArm-v1", **kwargs)
        env.reset(seed=4)
        steps = [env.step(a)[4]["estimate"] for a in np.linspace(-1, 1, 30)[:, None].repeat(3, 1).astype(np.float32)]
        runs.append((np.array(steps), env.unwrapped.np_random.bit_generator.state))
    for steps, state in runs[1:]:
        np.testing.assert_array_equal(steps, runs[0][0])
        assert state == runs[0][1]


def test_the_truth_follows_the_walk_with_the_task_s_drift():
    env = gym.make("MZTrack-v0", n_probes=1000, truth_margin=3.0)  # start far from 0 = 2 pi: no wrap in 1000 probes
    _, info = env.reset(seed=0)
    truths = [info["true_phase"][0]]
    for _ in range(1000):
        truths.append(env.step(np.zeros(1, dtype=np.float32))[4]["true_phase"][0])
    steps = np.diff(np.unwrap(truths))
    assert abs(steps.std() / TRACKING_TASKS["MZTrack"].drift - 1) < 0.1


def test_tracking_reward_is_minus_the_tracking_loss():
    env = gym.make("FourArmTrack-v0", reward="tracking", n_probes=20)
    env.reset(seed=0)
    for _ in range(5):
        _, reward, _, _, info = env.step(env.action_space.sample())
        assert reward == -info["qloss"]


@pytest.mark.parametrize("kwargs, words", [
    ({"drift": -0.1}, ">= 0"), ({"drift": float("nan")}, "finite"), ({"filter_drift": [0.1, 0.2]}, "shape (3,)"),
    ({"drift": [[0.1]]}, "drift"), ({"drift": [0.1, 0.1]}, "shape (3,)"),
])
def test_bad_drift_is_refused_naming_it(kwargs, words):
    with pytest.raises(ValueError, match="drift") as caught:
        gym.make("FourArmTrack-v0", **kwargs)
    assert words in str(caught.value)


def test_a_filter_of_fixed_calibration_points_cannot_follow_a_walk():
    with pytest.raises(ValueError, match="filter_drift needs a belief that can follow a walk"):
        gym.make("FourArm-v0", update="learned", drift=0.01)
    gym.make("FourArm-v0", update="learned", drift=0.01, filter_drift=0.0)  # a static filter of them is allowed


def test_a_failed_step_on_a_drifting_env_changes_nothing():
    env = gym.make("MZTrack-v0", n_probes=50)
    env.reset(seed=0)
    env.step(np.zeros(1, dtype=np.float32))
    engine = env.unwrapped.engine
    before = (engine.true_phase.copy(), engine.belief.weights.copy(), env.unwrapped.np_random.bit_generator.state)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan], dtype=np.float32))
    np.testing.assert_array_equal(engine.true_phase, before[0])
    np.testing.assert_array_equal(engine.belief.weights, before[1])
    assert env.unwrapped.np_random.bit_generator.state == before[2]


def test_the_tracking_ids_are_their_tasks():
    for task in TRACKING_TASKS.values():
        env = gym.make(task.env_id)
        config = env.unwrapped.config
        assert (config.env_id, config.kind, config.version, config.n_probes) == (task.env_id, task.family,
                                                                                 task.version, task.n_probes)
        np.testing.assert_array_equal(env.unwrapped.engine.drift, task.drift)
        assert interferometer_gym.envs.config.env_config_of_id(task.env_id) == config
        assert config.to_dict() == {"env_id": task.env_id, "env_kwargs": {}}


@pytest.mark.parametrize("env_id", sorted(interferometer_gym.TRACKING_ENV_IDS))
def test_every_simple_agent_acts_on_a_tracking_task_unchanged(env_id):
    """The greedy and Bayesian agents read the belief (the diffused one), so they act on a drifting truth as they
    are; the shipped learned ones were trained there."""
    from baselines import load_agent, make_agent
    from baselines.catalog import PROBE, agent_names

    env = gym.make(env_id, n_probes=6)
    for name in agent_names(trained=False, serves=PROBE):
        agent = make_agent(name, env, 0)
        obs, _ = env.reset(seed=1)
        for _ in range(3):
            action, _ = agent.predict(obs, deterministic=True)
            obs, _, _, _, info = env.step(action)
        assert np.isfinite(info["qloss"])
    for name in ("cem", "ppo"):
        agent = load_agent(name, env_id)
        acting = {key: agent.metadata[key] for key in ("observation", "action")}
        env = gym.make(env_id, n_probes=6, **acting)
        obs, _ = env.reset(seed=1)
        action, _ = agent.predict(obs, deterministic=True)
        assert env.action_space.contains(action)
