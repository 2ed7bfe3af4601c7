"""Compiled fast paths against their references: the chips' likelihoods, outcome sampling, the surrogate table,
the four-arm Fisher information."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import interferometer_gym  # noqa: F401  (registers the envs)
from interferometer_gym.devices import CHIP_SEED, DeviceLikelihood, IdealDevice, ImperfectChip, make_chip
from interferometer_gym.learned.builders import load_shipped_data, load_shipped_surrogate
from interferometer_gym.learned.surrogate import total_variation
from interferometer_gym.learned.surrogate_table import TabulatedSurrogate
from interferometer_gym.likelihoods import ModelLikelihood
from interferometer_gym.physics import FourArmInterferometer, InterferometerModel

PI = np.pi


def chips() -> list[ImperfectChip]:
    """The published chip, other seeds, and knobs at the ends of their ranges."""
    return [make_chip(CHIP_SEED), make_chip(7), make_chip(8, indistinguishability=0.0, bunched_efficiency=0.05),
            make_chip(9, indistinguishability=1.0, bunched_efficiency=1.0),
            make_chip(10, etas=np.array([[0.02, 0.9, 0.5, 0.3], [0.7, 0.99, 0.1, 0.5]]))]


def gathered(probs: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
    """``probs[b, m, outcomes[b]]``."""
    return np.take_along_axis(probs, outcomes[:, None, None], axis=-1)[..., 0]


# -- four-arm Fisher information -----------------------------------------------------------------
def test_fourarm_fisher_kernel_equals_the_numpy_reference():
    model = FourArmInterferometer()
    rng = np.random.default_rng(4)
    # a batch of envs x candidates (not a multiple of the kernel's block), far outside one period too, and
    # settings where the information is singular or outcomes have probability 0 (theta = 0, theta_3 = theta_1 + theta_2)
    theta = rng.uniform(-3 * PI, 3 * PI, (7, 131, 3))
    theta[0, :3] = [[0.0, 0.0, 0.0], [0.4, 0.7, 1.1], [1e-7, 2e-7, 3e-7]]
    fisher = ModelLikelihood(model).fisher_information(theta)
    reference = InterferometerModel.fisher_information(model, theta)  # the NumPy formula
    assert fisher.shape == (7, 131, 3, 3)
    np.testing.assert_allclose(fisher, reference, atol=1e-12, rtol=1e-12)
    np.testing.assert_array_equal(fisher, np.swapaxes(fisher, -1, -2))
    assert ModelLikelihood(model).fisher_information(np.zeros(3)).shape == (3, 3)


# -- imperfect chips ------------------------------------------------------------------------------
@pytest.mark.parametrize("chip", chips(), ids=repr)
def test_chip_probabilities_equal_the_unitary_computation(chip):
    theta = np.random.default_rng(1).uniform(-3 * PI, 3 * PI, (4000, 3))  # far outside one period too
    np.testing.assert_allclose(chip.probabilities(theta), chip._probabilities_unitary(theta), atol=1e-12, rtol=0)
    assert chip.probabilities(theta.reshape(40, 100, 3)).shape == (40, 100, 10)


@pytest.mark.parametrize("chip", [*chips(), make_chip(CHIP_SEED, family="MZ"), make_chip(3, family="MZ")], ids=repr)
def test_device_likelihood_kernels_equal_the_reference(chip):
    rng = np.random.default_rng(2)
    k = chip.n_phases
    particles = rng.uniform(0.0, PI, (6, 300, k))
    controls, outcomes = rng.uniform(-PI, 0.0, (6, k)), rng.integers(0, chip.n_outcomes, 6)
    proxy = DeviceLikelihood(chip)
    reference = getattr(chip, "_probabilities_unitary", chip.probabilities)
    expected = gathered(reference(particles + controls[:, None, :]), outcomes)
    prepared = proxy.prepare(particles)
    np.testing.assert_allclose(proxy.evaluate(prepared, controls, outcomes), expected, atol=1e-12, rtol=0)
    # rows refreshed after a move read the new particles; the others keep theirs
    moved = particles.copy()
    moved[[1, 4]] = rng.uniform(0.0, PI, (2, 300, k))
    prepared = proxy.prepare_rows(prepared, moved, np.array([1, 4]))
    np.testing.assert_allclose(proxy.evaluate(prepared, controls, outcomes),
                               gathered(reference(moved + controls[:, None, :]), outcomes), atol=1e-12, rtol=0)
    np.testing.assert_allclose(proxy(moved + controls[:, None, :], outcomes),
                               gathered(reference(moved + controls[:, None, :]), outcomes), atol=1e-12, rtol=0)


def test_ideal_device_likelihood_uses_the_model_kernels():
    device = IdealDevice(FourArmInterferometer())
    rng = np.random.default_rng(3)
    particles, controls, outcomes = rng.uniform(0, PI, (3, 200, 3)), rng.uniform(-PI, 0, (3, 3)), np.array([0, 4, 9])
    proxy = DeviceLikelihood(device)
    np.testing.assert_allclose(proxy.evaluate(proxy.prepare(particles), controls, outcomes),
                               gathered(device.probabilities(particles + controls[:, None, :]), outcomes), atol=1e-12)


def test_device_likelihood_kernels_refuse_bad_input():
    proxy = DeviceLikelihood(make_chip(CHIP_SEED))
    prepared = proxy.prepare(np.zeros((2, 5, 3)))
    with pytest.raises(ValueError, match="outcomes must lie in"):
        proxy.evaluate(prepared, np.zeros((2, 3)), np.array([0, 10]))
    with pytest.raises(ValueError, match="controls must have shape"):
        proxy.evaluate(prepared, np.zeros((3, 3)), np.array([0, 1]))
    with pytest.raises(ValueError, match="one value per phase"):
        make_chip(CHIP_SEED).probabilities(np.zeros((4, 2)))


# -- outcome sampling -----------------------------------------------------------------------------
def numpy_sample(probs: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """The NumPy formulation that ``Device.sample`` replaced (the draws must stay the same)."""
    cdf = np.cumsum(probs, axis=-1)
    outcomes = (cdf <= (uniforms * cdf[:, -1])[:, None]).sum(axis=-1)
    return np.minimum(outcomes, probs.shape[-1] - 1)


class _TableDevice(ImperfectChip):
    """A chip whose probabilities are a given table (rows with zeros and ties included)."""

    def __init__(self, table: np.ndarray):
        super().__init__()
        self.table = table

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        return self.table


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 40), st.integers(0, 2**32 - 1), st.floats(0.0, 0.9))
def test_sampling_draws_what_the_numpy_formulation_draws(rows, seed, zero_share):
    rng = np.random.default_rng(seed)
    table = rng.random((rows, 10)) * (rng.random((rows, 10)) >= zero_share)
    table[:, rng.integers(0, 10)] += 1e-3  # every row can happen
    seeds = rng.integers(0, 2**32, rows)
    outcomes = _TableDevice(table).sample(np.zeros((rows, 3)), [np.random.default_rng(s) for s in seeds])
    uniforms = np.array([np.random.default_rng(s).random() for s in seeds])
    np.testing.assert_array_equal(outcomes, numpy_sample(table, uniforms))


def test_sampling_follows_the_probabilities():
    chip = make_chip(CHIP_SEED)
    theta = np.tile([[0.3, -1.0, 2.0]], (20000, 1))
    rngs = [np.random.default_rng(s) for s in range(20000)]
    frequencies = np.bincount(chip.sample(theta, rngs), minlength=10) / 20000
    np.testing.assert_allclose(frequencies, chip.probabilities(theta[0]), atol=0.012)


# -- the surrogate table --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def table() -> TabulatedSurrogate:
    return TabulatedSurrogate(load_shipped_surrogate("fourarm-imperfect"), points_per_axis=24)


def test_table_equals_the_network_on_its_grid_and_is_a_probability_everywhere(table):
    grid = table.grid.settings()[::97]
    np.testing.assert_allclose(table.probabilities(grid), table.surrogate.probabilities(grid), atol=1e-12, rtol=0)
    theta = np.random.default_rng(4).uniform(-3 * PI, 3 * PI, (5000, 3))
    probs = table.probabilities(theta)
    assert probs.min() >= 0.0
    np.testing.assert_allclose(probs.sum(axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(table.probabilities(theta + 2 * PI * np.array([1, -2, 3])), probs, atol=1e-12)


def test_table_interpolates_linearly_between_grid_points(table):
    a, step = table.grid.settings()[1234], table.grid.step
    b = a + np.array([step, 0.0, 0.0])
    mid = table.probabilities((a + b) / 2)
    np.testing.assert_allclose(mid, (table.surrogate.probabilities(a) + table.surrogate.probabilities(b)) / 2,
                               atol=1e-12)


def test_table_kernels_equal_its_probabilities(table):
    rng = np.random.default_rng(5)
    particles, controls, outcomes = rng.uniform(0, PI, (5, 400, 3)), rng.uniform(-PI, 0, (5, 3)), rng.integers(0, 10, 5)
    expected = gathered(table.probabilities(particles + controls[:, None, :]), outcomes)
    np.testing.assert_allclose(table.evaluate(table.prepare(particles), controls, outcomes), expected, atol=1e-12)
    np.testing.assert_allclose(table(particles + controls[:, None, :], outcomes), expected, atol=1e-12)
    with pytest.raises(ValueError, match="outcomes must lie in"):
        table.evaluate(particles, controls, np.full(5, 10))
    with pytest.raises(ValueError, match="controls must have shape"):
        table.evaluate(particles, controls[:4], outcomes)


def test_default_table_keeps_the_surrogate_accuracy():
    """Mean TV to the true likelihood as scripts/learned_report.py measures it, within 0.002 of the network's."""
    surrogate = load_shipped_surrogate("fourarm-imperfect")
    grid, chip = load_shipped_data("fourarm-imperfect").grid, make_chip(CHIP_SEED)
    theta = grid.low + (grid.high - grid.low) * np.random.default_rng(106 + 20_000).random((20000, 3))
    truth = chip.probabilities(theta)
    network_tv = total_variation(surrogate.probabilities(theta), truth).mean()
    table_tv = total_variation(TabulatedSurrogate(surrogate).probabilities(theta), truth).mean()
    assert table_tv < network_tv + 0.002


def test_table_fisher_information_interpolates_the_networks(table):
    grid = table.grid.settings()[::331]
    np.testing.assert_allclose(table.fisher_information(grid), table.surrogate.fisher_information(grid),
                               atol=1e-10, rtol=1e-10)
    theta = np.random.default_rng(6).uniform(-PI, PI, (300, 3))
    fisher = table.fisher_information(theta)
    np.testing.assert_array_equal(fisher, np.swapaxes(fisher, -1, -2))
    assert np.linalg.eigvalsh(fisher).min() > -1e-9


@pytest.mark.parametrize(("env_id", "kwargs", "proxy"), [
    ("interferometer_gym:FourArm-v0", {}, "TabulatedSurrogate"),
    ("interferometer_gym:MZ-v0", {"phase_range": "full"}, "TabulatedSurrogate"),
    ("interferometer_gym:MZ-v0", {"phase_range": "half"}, "SurrogateLikelihood"),  # a non-periodic grid
    ("interferometer_gym:FourArm-v0", {"update_options": {"evaluation": "network"}}, "SurrogateLikelihood"),
])
def test_surrogate_reads_its_table_by_default_where_the_grid_is_periodic(env_id, kwargs, proxy):
    env = gym.make(env_id, update="surrogate", n_particles=50, **kwargs)
    assert type(env.unwrapped.variant.proxy).__name__ == proxy
    env.reset(seed=0)
    env.step(env.action_space.sample())


def test_a_table_is_refused_by_name_on_a_non_periodic_grid():
    with pytest.raises(ValueError, match="periodic"):
        gym.make("interferometer_gym:MZ-v0", update="surrogate", phase_range="half",
                 update_options={"evaluation": "table"})


def test_table_refuses_what_it_cannot_tabulate():
    with pytest.raises(ValueError, match="periodic"):
        TabulatedSurrogate(load_shipped_surrogate("mz-half-ideal"))
    with pytest.raises(ValueError, match="points_per_axis"):
        TabulatedSurrogate(load_shipped_surrogate("mz-full-ideal"), points_per_axis=1)
    with pytest.raises(TypeError, match="SurrogateLikelihood"):
        TabulatedSurrogate(object())


def test_surrogate_env_takes_the_table_evaluation():
    env = gym.make("interferometer_gym:MZ-v0", update="surrogate", update_options={"evaluation": "table"},
                   n_particles=200)
    env.reset(seed=0)
    obs, *_ = env.step(np.zeros(1, dtype=np.float32))
    assert np.all(np.isfinite(obs))
    assert isinstance(env.unwrapped.engine.variant.proxy, TabulatedSurrogate)
    with pytest.raises(ValueError, match="unknown surrogate evaluation"):
        gym.make("interferometer_gym:MZ-v0", update="surrogate", update_options={"evaluation": "spline"})


@pytest.mark.parametrize("kwargs", [
    {"update": "surrogate", "device": "imperfect", "update_options": {"evaluation": "table"}},
    {"update": "device", "device": "imperfect"},
], ids=["surrogate-table", "device-oracle"])
def test_fast_variants_step_the_vector_env_as_the_single_envs(kwargs):
    n_envs, n_steps = 3, 14  # past the end of the episode: autoreset
    vec = gym.make_vec("interferometer_gym:FourArm-v0", num_envs=n_envs, vectorization_mode="vector_entry_point",
                       n_probes=10, n_particles=300, **kwargs)
    actions = np.random.default_rng(0).uniform(-1, 1, (n_steps, n_envs, 3)).astype(np.float32)
    vec_obs = [vec.reset(seed=10)[0]] + [vec.step(a)[0] for a in actions]
    for i in range(n_envs):
        env = gym.make("interferometer_gym:FourArm-v0", n_probes=10, n_particles=300, **kwargs)
        single_obs, done = [env.reset(seed=10 + i)[0]], False
        for a in actions:
            if done:  # the vector env resets this row on this step
                single_obs.append(env.reset()[0])
                done = False
            else:
                obs, _, done, _, _ = env.step(a[i])
                single_obs.append(obs)
        np.testing.assert_array_equal(np.array(vec_obs)[:, i], np.array(single_obs))
