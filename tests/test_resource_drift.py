"""Drift on the resource families (docs/design.md §17, §18): ``drift=0`` equals the runs recorded before drift, the
walk's statistics, wrapping and reflection, the exact diffusion of both posteriors, vector == single, pickling,
the static filter's loss of lock and clear errors.

``tests/fixtures/resource_rollouts.npz`` was recorded on main before drift existed, by running this file as a script:
``python tests/test_resource_drift.py [--overwrite]`` (compared as ``tests/test_bit_identity.py`` compares its own).
"""

from __future__ import annotations

import argparse
import copy
import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from test_bit_identity import assert_recorded
from test_resource_envs import _script
from test_vector_parity import assert_identical

import interferometer_gym  # noqa: F401  (registers the ids)
from interferometer_gym.circular import TWO_PI, wrap
from interferometer_gym.drift import diffuse_grid, grid_kernel, reflect_into
from interferometer_gym.envs.resource_config import ResourceConfig
from interferometer_gym.envs.resource_engine import ResourceEngine
from interferometer_gym.resource_posterior import FourierPosterior

FIXTURE = Path(__file__).parent / "fixtures" / "resource_rollouts.npz"
#: How far a float may lie from the recording, in ulps of the array's largest value. The rewards (drops of the log of
#: a posterior's spread, with cancellation) came out up to about 50 ulps apart on one machine between one process and
#: another after the whole suite had filled numba's on-disk cache (the compiled kernels' rounding depended on which
#: calls compiled them); a drift, of any size, moves them by many orders of magnitude more.
RECORDED_ULPS = 256
#: (label, env id, kwargs, steps): seeded rollouts under random actions, crossing episode ends.
ROLLOUT_CASES: list[tuple[str, str, dict[str, Any], int]] = [
    ("multipass", "MultiPassMZ-v0", {"budget": 64, "max_passes": 16, "transmission": 0.9}, 40),
    ("ramsey_time", "Ramsey-v0", {"budget": 120.0, "t_max": 30.0, "T2": 20.0, "overhead": 0.5}, 40),
    ("ramsey_shots", "Ramsey-v0", {"resource": "shots", "budget": 12, "t_max": 64.0}, 40),
]
INFO_KEYS = ("true_phase", "estimate", "squared_error", "holevo_variance", "outcome", "resource_used", "multiplier")
NUM_ENVS = 3


def rollout(env_id: str, kwargs: dict[str, Any], steps: int, vector: bool) -> dict[str, np.ndarray]:
    """Observations, rewards, terminations and info entries of a seeded run (the vector env autoresets)."""
    env = (gym.make_vec(env_id, num_envs=NUM_ENVS, vectorization_mode="vector_entry_point", **kwargs) if vector
           else gym.make(env_id, **kwargs))
    rng = np.random.default_rng(5)
    out: dict[str, list] = {"obs": [], "reward": [], "terminated": [], **{k: [] for k in INFO_KEYS}}
    obs, _ = env.reset(seed=17)
    out["obs"].append(obs)
    for _ in range(steps):
        obs, reward, terminated, _, info = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        out["obs"].append(obs)
        out["reward"].append(reward)
        out["terminated"].append(terminated)
        for k in INFO_KEYS:
            out[k].append(info[k])
        if not vector and terminated:
            obs, _ = env.reset()
            out["obs"].append(obs)
    return {k: np.asarray(v) for k, v in out.items()}


# -- drift=0 --
@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return dict(data)


@pytest.mark.parametrize("zero", [{}, {"drift": 0.0}, {"drift": [0.0], "filter_drift": 0.0}],
                         ids=["no kwarg", "drift=0", "both 0"])
@pytest.mark.parametrize("mode", ["single", "vector"])
@pytest.mark.parametrize("case", ROLLOUT_CASES, ids=[c[0] for c in ROLLOUT_CASES])
def test_no_drift_equals_the_runs_recorded_before_drift(recorded, case, mode, zero):
    """Within :data:`RECORDED_ULPS` of the recording, and bit for bit the run without the kwargs in this process."""
    label, env_id, kwargs, steps = case
    run = rollout(env_id, {**kwargs, **zero}, steps, mode == "vector")
    if zero:
        assert_identical(run, rollout(env_id, kwargs, steps, mode == "vector"))
    for key, value in run.items():
        desired = recorded[f"{label}/{mode}/{key}"]
        if desired.dtype.kind != "f":
            assert_recorded(value, desired, False, f"{label} {mode} {key}")
            continue
        with np.errstate(invalid="ignore"):  # inf - inf: the uniform prior's Holevo variance, recorded as inf
            np.testing.assert_array_equal(np.isinf(value), np.isinf(desired))
            finite = np.isfinite(desired)
            scale = float(np.abs(desired[finite]).max(initial=0.0)) or 1.0
            error = float(np.abs(np.asarray(value, dtype=np.float64)[finite] - desired[finite]).max(initial=0.0))
        ulps = error / (np.finfo(desired.dtype).eps * scale)
        assert ulps <= RECORDED_ULPS, f"{label} {mode} {key}: {ulps:.1f} ulps (> {RECORDED_ULPS}) of {scale}"


# -- the walk of the truth --
def _engine(kind: str, n_rows: int, seed: int = 0, **kwargs: Any) -> tuple[ResourceEngine, list]:
    engine = ResourceEngine(ResourceConfig.of(kind, **kwargs), n_rows)
    rngs = [np.random.default_rng([seed, b]) for b in range(n_rows)]
    engine.reset_rows(range(n_rows), rngs, [None] * n_rows)
    return engine, rngs


WALK_CASES = [("MultiPassMZ", {"budget": 400, "max_passes": 8, "drift": 0.03}),
              ("Ramsey", {"budget": 400.0, "t_max": 30.0, "overhead": 0.5, "drift": 2e-3}),
              ("Ramsey", {"resource": "shots", "budget": 40, "t_max": 30.0, "drift": 4e-3})]


@pytest.mark.parametrize("case", WALK_CASES, ids=["passes", "time", "shots"])
def test_the_walk_moves_the_truth_by_drift_squared_per_unit_resource(case):
    kind, kwargs = case
    n_rows = 200
    engine, rngs = _engine(kind, n_rows, **kwargs)
    if kind == "Ramsey":  # away from the box's edges, where the walk reflects
        engine.reset_rows(range(n_rows), rngs, [np.array([0.5])] * n_rows)
    actions = np.random.default_rng(1)
    scaled = []
    for _ in range(12):
        before, used = engine.true_phase[:, 0].copy(), engine.resource_used.copy()
        engine.step(actions.uniform(-1, 1, (n_rows, 2)), rngs)
        spent = engine.resource_used - used
        assert np.all(spent > 0) and np.all(spent == (1.0 if kwargs.get("resource") == "shots" else spent))
        scaled.append(wrap(engine.true_phase[:, 0] - before) / np.sqrt(spent))
    scaled = np.concatenate(scaled)  # N(0, drift^2) each, independent
    ratio = scaled.var() / kwargs["drift"] ** 2
    # 2400 draws: the ratio's standard error is sqrt(2 / 2400) = 0.029; a walk per probe, not per unit resource,
    # is off by a factor of the mean resource (>= 2 here, but 1 for shots: there the per-shot drift is checked)
    assert abs(ratio - 1.0) < 0.1, ratio
    assert abs(scaled.mean()) < 4 * kwargs["drift"] / np.sqrt(scaled.size)


@pytest.mark.parametrize("kind", ["MultiPassMZ", "Ramsey"])
def test_the_walk_wraps_on_the_circle_and_reflects_in_the_box(kind):
    """A walk large against the box, reproduced from copies of the rows' generators: the outcome's uniform, then the
    walk's normal; wrapped into [0, 2 pi), or reflected into [low, high]."""
    n_rows = 64
    kwargs = {"budget": 100, "max_passes": 4} if kind == "MultiPassMZ" else {"omega_range": (0.2, 0.7), "t_max": 5.0}
    engine, rngs = _engine(kind, n_rows, drift=1.5, filter_drift=0.0, **kwargs)  # the truth alone
    actions = np.random.default_rng(2)
    crossed = 0
    for _ in range(5):
        copies = [copy.deepcopy(rng) for rng in rngs]
        before, used = engine.true_phase[:, 0].copy(), engine.resource_used.copy()
        engine.step(actions.uniform(-1, 1, (n_rows, 2)), rngs)
        normals = np.array([(c.random(), c.standard_normal())[1] for c in copies])
        free = before + 1.5 * normals * np.sqrt(engine.resource_used - used)
        low, high = engine.low, engine.high
        crossed += int(np.sum((free < low) | (free > high)))
        expected = low + np.mod(free - low, TWO_PI) if kind == "MultiPassMZ" else reflect_into(free, low, high)
        np.testing.assert_allclose(engine.true_phase[:, 0], expected, rtol=0, atol=1e-12)
        inside = engine.true_phase[:, 0] < high if kind == "MultiPassMZ" else engine.true_phase[:, 0] <= high
        assert np.all((engine.true_phase[:, 0] >= low) & inside)
    assert crossed > 50  # the edges were tested


# -- the walk of the belief --
def _wrapped_gaussian(x: np.ndarray, std: float) -> np.ndarray:
    return sum(np.exp(-0.5 * ((x + TWO_PI * j) / std) ** 2) for j in range(-6, 7)) / (std * np.sqrt(TWO_PI))


def test_fourier_diffusion_equals_a_brute_force_convolution_of_the_density():
    posterior = FourierPosterior(1, 64)
    posterior.reset(np.array([0]))
    rng = np.random.default_rng(3)
    for k in (1, 2, 4, 8, 3):  # degree 18
        a, b = np.array([0.5]), np.array([0.5 if rng.random() < 0.5 else -0.5])
        posterior.update(np.array([0]), np.array([k]), rng.uniform(-np.pi, np.pi, 1), a, b)
    n_points, std = 256, 0.3
    phases, before = posterior.density(0, n_points)
    # p'(phi_i) = sum_j p(phi_j) g(phi_i - phi_j) 2 pi / n: exact for these band-limited densities (to exp(-n^2 s^2/2))
    convolved = (before[None, :] * _wrapped_gaussian(phases[:, None] - phases[None, :], std)).sum(1) * TWO_PI / n_points
    posterior.diffuse(np.array([0]), np.array([std]))
    _, after = posterior.density(0, n_points)
    assert np.max(np.abs(after - convolved)) < 1e-9
    assert np.max(np.abs(after - before)) > 1e-2  # it did diffuse


def test_the_engine_diffuses_the_circle_by_filter_drift_per_unit_resource():
    """One probe of k passes: the moments of the diffusing filter are the static one's times exp(-n^2 f^2 k / 2)."""
    static, rngs = _engine("MultiPassMZ", 2, budget=64, max_passes=16)
    diffusing, twins = _engine("MultiPassMZ", 2, budget=64, max_passes=16, filter_drift=0.05)
    action = np.array([[0.5, 0.2], [-0.4, 0.7]])
    static.step(action, rngs)
    diffusing.step(action, twins)
    k = static.multiplier[:, None]
    n = np.arange(65)[None, :]
    expected = static.posterior.coef * np.exp(-0.5 * n**2 * 0.05**2 * k)
    np.testing.assert_allclose(diffusing.posterior.coef, expected, rtol=1e-12, atol=1e-300)
    np.testing.assert_array_equal(static.true_phase, diffusing.true_phase)  # drift=0: the truth stays


def test_the_grid_diffusion_agrees_with_a_finer_grid():
    """Ramsey with drift on the default grid and on grids 4 and 8 times finer, the same data: their posterior means
    and variances agree (the cell-integrated kernel of a finer grid is nearer the continuous walk)."""
    kwargs = {"budget": 300.0, "t_max": 20.0, "T2": 50.0, "drift": 1e-3}
    runs = []
    for n_grid in (1024, 4096, 8192):
        engine, rngs = _engine("Ramsey", 4, seed=4, n_grid=n_grid, **kwargs)
        actions = np.random.default_rng(5)
        means, variances = [], []
        while not engine.finished().any():
            engine.step(actions.uniform(-1, 1, (4, 2)), rngs)
            means.append(engine.posterior.mean.copy())
            variances.append(engine.posterior.variance.copy())
        runs.append((np.array(means), np.array(variances)))
    (mean, var), (_, var4), (mean8, var8) = runs
    assert np.max(np.abs(mean - mean8) / np.sqrt(var8)) < 0.01
    assert np.max(np.abs(var / var8 - 1)) < 0.01
    assert np.max(np.abs(var4 / var8 - 1)) < np.max(np.abs(var / var8 - 1)) / 4  # converging


@pytest.mark.parametrize("circular", [False, True], ids=["box", "circle"])
def test_diffuse_grid_equals_the_plain_fold_of_every_tap(circular):
    """``drift.diffuse_grid`` (which skips the fold away from the edges) against the same sums written plainly:
    every tap folded (reflected or wrapped), in the same order, so equal bit for bit; on grids smaller and larger
    than the kernel, over two axes."""
    rng = np.random.default_rng(6)
    shape = (6, 40)
    weights = rng.random((3, 240))
    weights[:, ::5] = 0.0
    weights /= weights.sum(axis=1, keepdims=True)
    kernels = [grid_kernel(1.7, 1.0), grid_kernel(0.4, 1.0)]
    width = max(k[0].size for k in kernels)
    offsets, probs = np.zeros((2, width), dtype=np.int64), np.zeros((2, width))
    for a, (o, p) in enumerate(kernels):
        offsets[a, :o.size], probs[a, :p.size] = o, p
    expected = weights.copy()
    for b in (0, 2):
        grid = expected[b].reshape(shape)
        for a, n in enumerate(shape):
            moved = np.zeros_like(grid)
            for index in np.ndindex(*shape):
                for o, p in zip(offsets[a], probs[a], strict=True):
                    if p == 0.0 or grid[index] == 0.0:
                        continue
                    y = index[a] + o
                    target = list(index)
                    target[a] = y % n if circular else (y % (2 * n) if y % (2 * n) < n else 2 * n - 1 - y % (2 * n))
                    moved[tuple(target)] += grid[index] * p
            grid = moved / np.cumsum(moved.ravel())[-1]  # summed in order, as the kernel does
        expected[b] = grid.ravel()
    diffuse_grid(weights, np.array([0, 2]), shape, offsets, probs, circular, np.zeros(240))
    np.testing.assert_array_equal(weights, expected)


# -- the env contract with drift --
DRIFT_CASES = [("MultiPassMZ-v0", {"budget": 40, "max_passes": 16, "drift": 0.05}),
               ("Ramsey-v0", {"budget": 60.0, "t_max": 30.0, "T2": 20.0, "drift": 3e-3, "filter_drift": 2e-3}),
               ("Ramsey-v0", {"resource": "shots", "budget": 10, "t_max": 30.0, "drift": 0.01})]
DRIFT_IDS = ["multipass", "ramsey-mismatch", "ramsey-shots"]


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("case", DRIFT_CASES, ids=DRIFT_IDS)
def test_vector_equals_single_with_drift(case, mode):
    env_id, kwargs = case
    native = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs)
    sync = gym.make_vec(env_id, num_envs=3, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode},
                        **kwargs)
    for t, (mine, theirs) in enumerate(zip(_script(native, 20, 3), _script(sync, 20, 3), strict=True)):
        assert_identical(mine, theirs, f"call {t}")


@pytest.mark.parametrize("case", DRIFT_CASES, ids=DRIFT_IDS)
def test_seeded_determinism_and_pickling_with_drift(case):
    env_id, kwargs = case
    runs = [rollout(env_id, kwargs, 25, vector) for vector in (False, False, True, True)]
    assert_identical(runs[0], runs[1])
    assert_identical(runs[2], runs[3])
    still = rollout(env_id, {k: v for k, v in kwargs.items() if "drift" not in k}, 25, False)
    assert not np.array_equal(runs[0]["true_phase"], still["true_phase"])  # the truth moved
    env = gym.make(env_id, **kwargs)
    env.reset(seed=1)
    env.step(np.array([0.3, -0.2], dtype=np.float32))
    twin = pickle.loads(pickle.dumps(env))
    for action in ([0.5, 0.1], [-0.2, 0.9], [0.9, -0.4]):
        action = np.array(action, dtype=np.float32)
        assert_identical(env.step(action), twin.step(action))


@pytest.mark.parametrize("case", [("MultiPassMZ-v0", {"budget": 600, "max_passes": 4, "drift": 0.02,
                                                     "visibility": 0.98}, -1.0),  # k = 1
                                  ("Ramsey-v0", {"budget": 3000.0, "t_max": 20.0, "drift": 5e-3}, 0.0744)],  # t = 5
                         ids=["multipass", "ramsey"])
def test_a_static_filter_tracks_worse_than_the_matched_filter(case):
    """A long episode of one fixed probe at the fringe's steepest point at the estimate, the same seeds (so the same
    uniforms and the same walk of the truth): the static filter (filter_drift=0) grows overconfident and lags."""
    env_id, kwargs, a0 = case
    errors = {}
    for label, extra in (("matched", {}), ("static", {"filter_drift": 0.0})):
        env = gym.make_vec(env_id, num_envs=8, vectorization_mode="vector_entry_point", action="relative",
                           autoreset_mode=AutoresetMode.DISABLED, **kwargs, **extra)
        env.reset(seed=11)
        action = np.tile(np.array([a0, 0.0], dtype=np.float32), (8, 1))
        per_probe, truths = [], []
        while True:
            *_, terminated, _, info = env.step(action)
            per_probe.append(info["squared_error"])
            truths.append(info["true_phase"][:, 0])
            if terminated.any():
                assert terminated.all()
                break
        errors[label] = np.array(per_probe)[len(per_probe) // 4:].mean(axis=0)  # after a burn-in, per row
        errors[f"{label} truths"] = np.array(truths)
    np.testing.assert_array_equal(errors["matched truths"], errors["static truths"])  # paired
    assert np.sum(errors["static"] > errors["matched"]) >= 6, errors
    assert errors["static"].mean() > 3 * errors["matched"].mean(), errors


# -- bad input --
@pytest.mark.parametrize("name", ["drift", "filter_drift"])
@pytest.mark.parametrize("value,error,match", [(-0.1, ValueError, ">= 0"), (float("nan"), ValueError, "finite"),
                                               ([0.1, 0.2], ValueError, "shape"), ([[0.1]], ValueError, "shape"),
                                               ("0.1", TypeError, "real numbers")],
                         ids=["negative", "nan", "two", "matrix", "string"])
@pytest.mark.parametrize("env_id", ["MultiPassMZ-v0", "Ramsey-v0"])
def test_a_bad_drift_is_refused_by_name(env_id, name, value, error, match):
    with pytest.raises(error, match=f"{name} .*{match}|{name} must"):
        gym.make(env_id, **{name: value})
    with pytest.raises(error, match=name):
        ResourceConfig.of(env_id.removesuffix("-v0"), **{name: value})
    assert ResourceConfig.of(env_id.removesuffix("-v0")).drift == 0.0  # nothing remembered


def test_drift_is_in_the_signature_and_the_card():
    from interferometer_gym.envs.resource_envs import MultiPassMZEnv, RamseyVectorEnv

    for cls in (MultiPassMZEnv, RamseyVectorEnv):
        import inspect

        params = inspect.signature(cls).parameters
        assert params["drift"].default == 0.0 and params["filter_drift"].default is None
        assert "per unit resource" in cls.__doc__ and "``filter_drift`` (None)" in cls.__doc__


def record() -> dict[str, np.ndarray]:
    return {f"{label}/{mode}/{key}": value for label, env_id, kwargs, steps in ROLLOUT_CASES
            for mode in ("single", "vector")
            for key, value in rollout(env_id, kwargs, steps, mode == "vector").items()}


def main() -> None:
    from interferometer_gym.files import save_npz

    parser = argparse.ArgumentParser(description="Record the drift-less resource rollouts (before a change).")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args()
    save_npz(FIXTURE, record(), args.overwrite, compressed=True)
    print(f"wrote {FIXTURE}")


if __name__ == "__main__":
    main()
