"""Learned updates: table lookup, NN posterior, frequencies, surrogate and their env variants."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import interferometer_gym  # registers the envs; its data folder holds the shipped networks
from interferometer_gym.calibration import CalibrationData, GridSpec, collect, regular_grid
from interferometer_gym.devices import IdealDevice, make_chip
from interferometer_gym.learned import (
    NNPosterior,
    SurrogateLikelihood,
    TableLikelihood,
    exact_posterior,
    frequency_table,
    grid_points_in_box,
    total_variation,
)
from interferometer_gym.physics import FourArmInterferometer, MachZehnder


def _collect(model_or_device, points: int, low: float, high: float, periodic: bool, reps: int, seed: int):
    device = model_or_device if hasattr(model_or_device, "sample") else IdealDevice(model_or_device)
    settings_ = regular_grid(points, low, high, device.n_phases, endpoint=not periodic)
    return collect(device, settings_, reps, np.random.default_rng(seed), progress=False, metadata={"seed": seed})


@pytest.fixture(scope="module")
def mz_data() -> CalibrationData:
    """An ideal MZ grid on [0, 2 pi), 24 points, high statistics."""
    return _collect(MachZehnder(), 24, 0.0, 2 * np.pi, True, 20000, 1)


@pytest.fixture(scope="module")
def mz_posterior(mz_data) -> NNPosterior:
    return NNPosterior.train(mz_data, seed=3, epochs=10, learning_rate=5e-3, progress=False)


# -- table lookup ---------------------------------------------------------------------------------
def _random_table(grid: GridSpec, n_outcomes: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random((n_outcomes, grid.n_points))


@pytest.mark.parametrize("periodic", [True, False])
def test_nearest_lookup_equals_direct_grid_lookup(periodic):
    grid = GridSpec(3, 7, -np.pi, np.pi, True) if periodic else GridSpec(3, 7, 0.0, np.pi, False)
    table = _random_table(grid, 10, 0)
    proxy = TableLikelihood(table, grid)
    rng = np.random.default_rng(1)
    theta = rng.uniform(-3 * np.pi, 3 * np.pi, (4, 300, 3))  # far outside: wraps (periodic) or clamps
    outcomes = rng.integers(0, 10, 4)
    expected = table[outcomes[:, None], grid.nearest_index(theta)]
    np.testing.assert_array_equal(proxy(theta, outcomes), expected)
    # The filter's path: particles prepared once, control added per probe.
    particles = grid_points_in_box(grid, np.zeros(3), np.full(3, np.pi))
    particles = np.broadcast_to(particles, (4, *particles.shape))
    controls = rng.uniform(-np.pi, 0.0, (4, 3))
    np.testing.assert_array_equal(proxy.evaluate(proxy.prepare(particles), controls, outcomes),
                                  table[outcomes[:, None], grid.nearest_index(particles + controls[:, None])])


def test_linear_lookup_interpolates_and_wraps():
    grid = GridSpec(1, 8, 0.0, 2 * np.pi, True)
    table = np.stack([np.arange(8.0), 10.0 - np.arange(8.0)])
    proxy = TableLikelihood(table, grid, "linear")
    step = grid.step
    theta = np.array([[[0.0], [2.5 * step], [7.5 * step], [-0.5 * step], [2 * np.pi + 3 * step]]])
    np.testing.assert_allclose(proxy(theta, np.array([0]))[0], [0.0, 2.5, 3.5, 3.5, 3.0])
    # 2-D: bilinear weights on a random table, against a direct formula.
    grid2 = GridSpec(2, 5, -np.pi, np.pi, True)
    table2 = _random_table(grid2, 3, 2)
    point = np.array([np.pi - 0.3 * grid2.step, -np.pi + 0.6 * grid2.step])  # straddles the wrap on axis 0
    u = (point - grid2.low) / grid2.step
    i0, f = np.floor(u).astype(int), u - np.floor(u)
    value = 0.0
    for a in (0, 1):
        for b in (0, 1):
            w = (f[0] if a else 1 - f[0]) * (f[1] if b else 1 - f[1])
            value += w * table2[1, ((i0[0] + a) % 5) * 5 + (i0[1] + b) % 5]
    got = TableLikelihood(table2, grid2, "linear")(point[None, None], np.array([1]))
    np.testing.assert_allclose(got[0, 0], value)


def test_linear_lookup_clamps_on_a_non_periodic_grid():
    grid = GridSpec(1, 5, 0.0, np.pi, False)
    proxy = TableLikelihood(np.stack([np.arange(5.0), np.arange(5.0)]), grid, "linear")
    theta = np.array([[[-1.0], [0.0], [np.pi / 8], [np.pi], [4.0]]])
    np.testing.assert_allclose(proxy(theta, np.array([1]))[0], [0.0, 0.0, 0.5, 4.0, 4.0])


def test_grid_points_in_box_follow_the_paper():
    grid = GridSpec(3, 20, -np.pi, np.pi, True)
    points = grid_points_in_box(grid, np.zeros(3), np.full(3, np.pi))
    assert points.shape == (1000, 3)
    np.testing.assert_allclose(np.unique(points[:, 0]), np.pi * np.arange(1, 11) / 10)
    assert grid_points_in_box(GridSpec(1, 100, 0.0, np.pi, False), [0.0], [np.pi]).shape == (100, 1)


def test_table_errors():
    grid = GridSpec(1, 4, 0.0, 2 * np.pi, True)
    with pytest.raises(ValueError, match="shape"):
        TableLikelihood(np.ones((2, 5)), grid)
    with pytest.raises(ValueError, match="interpolation"):
        TableLikelihood(np.ones((2, 4)), grid, "cubic")
    with pytest.raises(ValueError, match="non-negative"):
        TableLikelihood(-np.ones((2, 4)), grid)
    with pytest.raises(ValueError, match="outcomes"):
        TableLikelihood(np.ones((2, 4)), grid)(np.zeros((1, 3, 1)), np.array([2]))


# -- frequencies ----------------------------------------------------------------------------------
@settings(max_examples=30, deadline=None)
@given(st.lists(st.lists(st.integers(0, 5), min_size=3, max_size=3), min_size=1, max_size=6),
       st.floats(1e-3, 10.0))
def test_smoothed_frequencies_never_zero_a_particle(rows, alpha):
    counts = np.array(rows)
    counts[:, 0] += 1  # every setting was probed at least once

    class Counts:
        pass

    data = Counts()
    data.counts = counts
    smoothed = frequency_table(data, alpha)
    assert np.all(smoothed > 0)
    np.testing.assert_allclose(smoothed.sum(axis=0), 1.0)
    raw = frequency_table(data, 0.0)
    assert np.array_equal(raw == 0, counts.T == 0)


def test_frequency_smoothing_errors(mz_data):
    with pytest.raises(ValueError, match="smoothing"):
        frequency_table(mz_data, -1.0)
    with pytest.raises(TypeError, match="smoothing"):
        frequency_table(mz_data, "a lot")


# -- NN posterior ---------------------------------------------------------------------------------
def test_nn_posterior_is_close_to_the_exact_posterior(mz_data, mz_posterior):
    exact = exact_posterior(IdealDevice(MachZehnder()).probabilities(mz_data.settings))
    assert np.max(total_variation(mz_posterior.posterior(), exact)) < 0.03


def test_prior_is_close_to_uniform_on_a_uniform_grid(mz_posterior):
    assert np.allclose(mz_posterior.prior * mz_posterior.grid.n_points, 1.0, atol=0.12)
    assert np.isclose(mz_posterior.prior.sum(), 1.0)


def test_nn_table_is_proportional_to_the_likelihood(mz_data, mz_posterior):
    # Nolan et al.: P_NN(theta | d) / p(theta) = P(d | theta) / P(d), a constant factor per outcome.
    table = mz_posterior.likelihood_table()
    like = IdealDevice(MachZehnder()).probabilities(mz_data.settings).T
    ratio = table / like.clip(1e-3)
    big = like > 0.2
    for d in range(2):
        assert np.std(ratio[d, big[d]]) / np.mean(ratio[d, big[d]]) < 0.05


def test_nn_save_load_round_trip(tmp_path, mz_posterior):
    path = mz_posterior.save(tmp_path / "nn.npz")
    loaded = NNPosterior.load(path)
    np.testing.assert_array_equal(loaded.posterior(), mz_posterior.posterior())
    np.testing.assert_array_equal(loaded.prior, mz_posterior.prior)
    assert loaded.metadata == mz_posterior.metadata and loaded.grid == mz_posterior.grid
    assert loaded.metadata["seed"] == 3 and len(loaded.metadata["training"]["epoch_loss"]) == 10
    with pytest.raises(FileExistsError, match="overwrite"):
        mz_posterior.save(path)
    mz_posterior.save(path, overwrite=True)
    (tmp_path / "bad.npz").write_bytes(b"not a file")
    with pytest.raises((ValueError, OSError)):
        NNPosterior.load(tmp_path / "bad.npz")


def test_nn_training_is_reproducible():
    data = _collect(MachZehnder(), 10, 0.0, np.pi, False, 30, 2)
    first = NNPosterior.train(data, seed=5, epochs=2, progress=False)
    second = NNPosterior.train(data, seed=5, epochs=2, progress=False)
    np.testing.assert_array_equal(first.posterior(), second.posterior())
    with pytest.raises(ValueError, match="epochs"):
        NNPosterior.train(data, epochs=0, progress=False)


# -- surrogate ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def mz_surrogate(mz_data) -> SurrogateLikelihood:
    return SurrogateLikelihood.train(mz_data, seed=0, hidden=(16,), steps=400, progress=False)


def test_surrogate_fits_the_likelihood(mz_surrogate):
    theta = np.random.default_rng(0).uniform(0, 2 * np.pi, (500, 1))
    tv = total_variation(mz_surrogate.probabilities(theta), MachZehnder().probabilities(theta))
    assert tv.mean() < 0.02


def test_surrogate_gradients_and_fisher(tmp_path):
    data = _collect(FourArmInterferometer(), 5, -np.pi, np.pi, True, 50, 4)
    surrogate = SurrogateLikelihood.train(data, hidden=(8, 8), steps=5, progress=False)
    theta = np.random.default_rng(1).uniform(-np.pi, np.pi, (6, 3))
    grads = surrogate.probability_gradients(theta)
    eps = 1e-6
    numeric = np.stack([(surrogate.probabilities(theta + eps * e) - surrogate.probabilities(theta - eps * e))
                        / (2 * eps) for e in np.eye(3)], axis=-1)
    np.testing.assert_allclose(grads, numeric, atol=1e-7)
    fisher = surrogate.fisher_information(theta)
    assert fisher.shape == (6, 3, 3) and np.all(np.linalg.eigvalsh(fisher) > -1e-12)
    outcomes = np.array([0, 3])
    batch = theta.reshape(2, 3, 3)
    np.testing.assert_allclose(surrogate(batch, outcomes),
                               surrogate.probabilities(batch)[np.arange(2)[:, None], np.arange(3), outcomes[:, None]],
                               rtol=1e-5)
    loaded = SurrogateLikelihood.load(surrogate.save(tmp_path / "s.npz"))
    np.testing.assert_array_equal(loaded.probabilities(theta), surrogate.probabilities(theta))


# -- env variants ---------------------------------------------------------------------------------
VARIANTS = [
    ("MZ-v0", {"update": "learned"}),
    ("MZ-v0", {"update": "learned", "phase_range": "half"}),
    ("MZ-v0", {"update": "frequency", "update_options": {"smoothing": 1.0}}),
    ("MZ-v0", {"update": "surrogate", "device": "imperfect"}),
    ("FourArm-v0", {"update": "learned"}),
    ("FourArm-v0", {"update": "learned", "device": "imperfect", "update_options": {"interpolation": "linear"}}),
    ("FourArm-v0", {"update": "frequency", "device": "imperfect"}),
    ("FourArm-v0", {"update": "surrogate", "n_particles": 200}),
    ("FourArm-v0", {"update": "device", "device": "imperfect", "n_particles": 200}),
]


@pytest.mark.parametrize("env_id,kwargs", VARIANTS)
def test_learned_variants_pass_the_env_checkers(env_id, kwargs):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, n_probes=5, **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)


@pytest.mark.parametrize("env_id,kwargs", [VARIANTS[0], VARIANTS[3], VARIANTS[5]])
def test_learned_variants_are_deterministic_and_vector_equals_single(env_id, kwargs):
    n_envs, n_steps = 3, 12
    vec = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", n_probes=n_steps, **kwargs)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (n_steps, *vec.action_space.shape)).astype(np.float32)
    obs, _ = vec.reset(seed=10)
    vec_obs = [obs]
    for a in actions:
        vec_obs.append(vec.step(a)[0])
    for i in range(n_envs):
        runs = []
        for _ in range(2):
            env = gym.make(env_id, n_probes=n_steps, **kwargs)
            obs, _ = env.reset(seed=10 + i)
            seq = [obs]
            for a in actions:
                seq.append(env.step(a[i])[0])
            runs.append(np.array(seq))
        np.testing.assert_array_equal(runs[0], runs[1])
        np.testing.assert_array_equal(runs[0], np.array(vec_obs)[:, i])


def test_short_learned_run_converges():
    env = gym.make_vec("FourArm-v0", num_envs=8, vectorization_mode="vector_entry_point", update="learned", n_probes=60)
    truths = np.random.default_rng(0).uniform(0.3, np.pi - 0.3, (8, 3))
    env.reset(seed=0, options={"true_phase": truths})
    rng = np.random.default_rng(1)
    qloss = []
    for _ in range(60):
        qloss.append(env.step(rng.uniform(-1, 1, (8, 3)))[4]["qloss"])
    qloss = np.array(qloss)
    assert qloss[-10:].mean() < 0.3 * qloss[:5].mean()
    assert qloss[-1].mean() < 0.2


def test_fixed_grid_particles_of_the_learned_variants():
    variant = gym.make("FourArm-v0", update="learned").unwrapped.variant
    assert variant.n_particles == 1000 and not variant.resample
    assert variant.fixed_particles.min() > 0 and np.isclose(variant.fixed_particles.max(), np.pi)
    assert gym.make("MZ-v0", update="frequency", phase_range="half").unwrapped.variant.n_particles == 100
    assert gym.make("MZ-v0", update="surrogate").unwrapped.variant.resample


def test_recorded_device_trains_the_update_on_its_data():
    data = _collect(MachZehnder(), 16, 0.0, 2 * np.pi, True, 500, 7)
    variant = gym.make("MZ-v0", update="frequency", device=data).unwrapped.variant
    assert variant.info["source"] == "the recorded device's data"
    np.testing.assert_allclose(variant.proxy.table, data.frequencies.T)
    assert variant.n_particles == 16


def test_bad_update_options_raise_clear_errors(mz_posterior):
    with pytest.raises(ValueError, match="unknown update_options"):
        gym.make("MZ-v0", update="learned", update_options={"posteriour": mz_posterior})
    with pytest.raises(ValueError, match="interpolation"):
        gym.make("MZ-v0", update="learned", update_options={"interpolation": "cubic"})
    with pytest.raises(TypeError, match="NNPosterior"):
        gym.make("MZ-v0", update="learned", update_options={"posterior": "model.npz"})
    with pytest.raises(ValueError, match="family"):
        gym.make("FourArm-v0", update="learned", update_options={"posterior": mz_posterior})
    with pytest.raises(ValueError, match="resample"):
        gym.make("MZ-v0", update="frequency", resample=True)
    with pytest.raises(ValueError, match="smoothing"):
        gym.make("MZ-v0", update="frequency", update_options={"smoothing": -0.5})
    with pytest.raises(ValueError, match="no shipped calibration data"):
        gym.make("FourArm-v0", update="learned", device=make_chip(7))
    with pytest.raises(ValueError, match="does not cover"):
        half = NNPosterior.train(_collect(MachZehnder(), 10, 0.0, np.pi, False, 20, 0), epochs=1, batches_per_epoch=4,
                                  progress=False)
        gym.make("MZ-v0", update="learned", phase_range="full", update_options={"posterior": half})


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_calibrate_script_quick(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "scripts" / "calibrate.py"
    result = subprocess.run([sys.executable, str(script), "--device", "imperfect", "--family", "MZ", "--quick",
                             "--out", str(tmp_path)], capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    assert "held-out" in result.stdout and "mean TV to the true likelihood" in result.stdout
    name = "mz-full-imperfect"
    data = CalibrationData.load(tmp_path / f"{name}.calibration.npz")
    posterior = NNPosterior.load(tmp_path / f"{name}.nn.npz")
    surrogate = SurrogateLikelihood.load(tmp_path / f"{name}.surrogate.npz")
    env = gym.make("MZ-v0", update="learned", device=data, update_options={"posterior": posterior})
    env.reset(seed=0)
    env.step(env.action_space.sample())
    gym.make("MZ-v0", update="surrogate", update_options={"surrogate": surrogate})
    again = subprocess.run([sys.executable, str(script), "--device", "imperfect", "--family", "MZ", "--quick",
                            "--out", str(tmp_path)], capture_output=True, text=True, timeout=120, check=False)
    assert again.returncode != 0 and "overwrite" in again.stderr
    # lab data as CSV, with a CSV held-out recording
    csv = data.to_csv(tmp_path / "lab.csv")
    lab = subprocess.run([sys.executable, str(script), "--data", str(csv), "--held-out", str(csv), "--family", "MZ",
                          "--no-surrogate", "--out", str(tmp_path / "lab")],  # --quick is --device's alone
                         capture_output=True, text=True, timeout=120, check=False)
    assert lab.returncode == 0, lab.stderr
    assert "held-out" in lab.stdout and (tmp_path / "lab" / "lab.nn.npz").exists()


@pytest.mark.slow
def test_learned_report_quick(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parent.parent / "scripts" / "learned_report.py"
    result = subprocess.run([sys.executable, str(script), "--quick", "--out", str(tmp_path)], capture_output=True,
                            text=True, timeout=600, check=False)
    assert result.returncode == 0, result.stderr
    page = (tmp_path / "learned-updates.md").read_text()
    assert "## Targets" in page and (tmp_path / "figures" / "learned-updates.png").is_file()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 12), on_points=st.booleans())
def test_the_unrolled_three_phase_linear_read_is_the_generic_one_bit_for_bit(seed, n, on_points):
    """v1's table updates read a moving cloud by the unrolled kernels (one outcome's row; every outcome at once):
    the same corners, weights and sums as the generic multilinear read, so the same numbers, anywhere (several
    periods away, on and between grid points)."""
    from interferometer_gym.learned.table import _linear_outcomes3_periodic, _linear_row, _linear_row3_periodic

    rng = np.random.default_rng(seed)
    table = rng.random((4, n**3))
    pos = rng.uniform(-3 * n, 3 * n, (200, 3))
    pos = np.round(pos) if on_points else pos
    shift = rng.uniform(-n, n, 3)
    generic, unrolled = np.empty(200), np.empty(200)
    _linear_row(pos, shift, table[0], n, True, generic)
    _linear_row3_periodic(pos, shift, table[0], n, unrolled)
    assert np.array_equal(generic, unrolled)
    every_outcome = np.empty((4, 200))  # the Bayes-design agents' candidates: one lookup for all outcomes
    _linear_outcomes3_periodic(pos, shift, np.ascontiguousarray(table.T), n, every_outcome)
    for d in range(4):
        _linear_row(pos, shift, table[d], n, True, generic)
        assert np.array_equal(generic, every_outcome[d])


# -- fixed-order dense layers ---------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(rows=st.integers(0, 5), inputs=st.integers(1, 9), outputs=st.integers(1, 12), seed=st.integers(0, 2**16),
       float32=st.booleans())
def test_dense_sums_each_output_in_input_order(rows, inputs, outputs, seed, float32):
    """``dense`` is ``sum_i x_i w_ij`` accumulated for i = 0, 1, ... and then ``+ b``, bit for bit, in the
    inputs' precision."""
    from interferometer_gym.learned.dense import dense

    dtype = np.float32 if float32 else np.float64
    rng = np.random.default_rng(seed)
    x, w, b = (rng.normal(size=shape).astype(dtype) for shape in ((2, rows, inputs), (inputs, outputs), (outputs,)))
    expected = np.zeros((2, rows, outputs), dtype)
    for i in range(inputs):
        expected = expected + x[..., i, None] * w[i]
    expected = expected + b
    got = dense(x, w, b)
    assert got.dtype == dtype
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(dense(x, w), dense(x, w, np.zeros(outputs, dtype)))  # no bias adds nothing


def test_dense_refuses_mismatched_shapes():
    from interferometer_gym.learned.dense import dense

    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 3\)"):
        dense(np.ones((2, 4)), np.ones((3, 5)))
    with pytest.raises(ValueError, match=r"bias must have shape \(5,\)"):
        dense(np.ones((2, 3)), np.ones((3, 5)), np.ones(4))
    with pytest.raises(ValueError, match="weights must have shape"):
        dense(np.ones((2, 3)), np.ones(3))


_THREAD_PROBE = """
import hashlib, sys
import numpy as np
from interferometer_gym.learned import NNPosterior, SurrogateLikelihood
nn_path, surrogate_path = sys.argv[1:3]
theta = np.random.default_rng(0).uniform(-3, 3, (3000, 3))
surrogate = SurrogateLikelihood.load(surrogate_path)
parts = [NNPosterior.load(nn_path).likelihood_table(), surrogate.probabilities(theta),
         surrogate(theta, np.zeros(len(theta), int)), surrogate.probability_gradients(theta[:500])]
print(hashlib.sha256(b"".join(np.ascontiguousarray(p).tobytes() for p in parts)).hexdigest())
"""


@pytest.mark.parametrize("device", ["ideal", "imperfect"])
def test_shipped_networks_give_the_same_numbers_under_any_blas_thread_count(device):
    """The FourArm NN table and the surrogate's outputs, run through BLAS, changed with ``OPENBLAS_NUM_THREADS``
    (docs/design.md §4); through the fixed-order dense layer they are the same bits under 1, 2 and 4 threads."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    data = Path(interferometer_gym.__file__).parent / "data" / "learned"
    paths = [str(data / f"fourarm-{device}.{kind}.npz") for kind in ("nn", "surrogate")]
    digests = set()
    for threads in ("1", "2", "4"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        result = subprocess.run([sys.executable, "-c", _THREAD_PROBE, *paths], capture_output=True, text=True,
                                env=env, check=False, timeout=300)
        assert result.returncode == 0, result.stderr[-2000:]
        digests.add(result.stdout.strip())
    assert len(digests) == 1, digests
