"""Native particle filter: exact Bayes against brute force, fallback, Liu-West resampling, kernels."""

from __future__ import annotations

import copy

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from interferometer_gym.beliefs import ParticleFilter, grid_particles, uniform_particles
from interferometer_gym.envs.variants import FAMILIES
from interferometer_gym.likelihoods import LikelihoodProxy, ModelLikelihood
from interferometer_gym.physics import FourArmInterferometer, InterferometerModel, MachZehnder


def box_of(model: InterferometerModel) -> tuple[np.ndarray, np.ndarray]:
    family = FAMILIES[("MZ", "full")] if model.n_phases == 1 else FAMILIES[("FourArm", "half")]
    return family.low, family.high


def brute_force_posterior(model: InterferometerModel, particles: np.ndarray, controls: np.ndarray,
                          outcomes: np.ndarray) -> np.ndarray:
    """Normalised ``prod_t P(d_t | phi_m + c_t)`` for one row: particles (M, k), controls (T, k), outcomes (T,)."""
    probs = model.probabilities(particles[None, :, :] + controls[:, None, :])  # (T, M, D)
    log_like = np.log(probs[np.arange(len(outcomes)), :, outcomes]).sum(axis=0)
    weights = np.exp(log_like - log_like.max())
    return weights / weights.sum()


def weighted_moments(weights: np.ndarray, particles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = weights @ particles
    centred = particles - mean
    return mean, np.einsum("m,mi,mj->ij", weights, centred, centred)


@pytest.mark.parametrize("n_envs", [1, 3])
def test_posterior_equals_brute_force(ideal_model, draw_observations, n_envs):
    """Rows with different particles, truths, controls and outcomes; row 1 restarts half way (B > 1)."""
    rng = np.random.default_rng(n_envs)
    low, high = box_of(ideal_model)
    per_axis = 64 if ideal_model.n_phases == 1 else 8
    grid = grid_particles(low, high, per_axis)
    particles = np.stack([grid] + [uniform_particles(rng, low, high, len(grid)) for _ in range(n_envs - 1)])
    truths = uniform_particles(rng, low, high, n_envs)
    controls, outcomes = draw_observations(ideal_model, truths, 30, rng)
    pf = ParticleFilter(ModelLikelihood(ideal_model), low, high, n_envs, len(grid), resample=False)
    pf.reset(range(n_envs), particles)
    restart = 12
    for t in range(len(outcomes)):
        if n_envs > 1 and t == restart:
            particles[1] = uniform_particles(rng, low, high, len(grid))
            pf.reset([1], particles[1:2])
        fallback = pf.update(controls[t], outcomes[t])
        assert not fallback.any()
    for b in range(n_envs):
        first = restart if (n_envs > 1 and b == 1) else 0
        expected = brute_force_posterior(ideal_model, particles[b], controls[first:, b], outcomes[first:, b])
        np.testing.assert_allclose(pf.weights[b], expected, rtol=1e-9, atol=1e-15)
        mean, cov = weighted_moments(expected, particles[b])
        np.testing.assert_allclose(pf.mean[b], mean, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(pf.covariance[b], cov, rtol=1e-9, atol=1e-12)
        assert pf.ess[b] == pytest.approx(1.0 / np.sum(expected**2), rel=1e-9)
    np.testing.assert_allclose(np.exp(pf.log_weights), pf.weights, rtol=1e-13)


class TableProxy(LikelihoodProxy):
    """A test proxy that ignores ``theta``: the likelihood of outcome ``d`` at particle ``m`` is ``table[d, m]``."""

    n_phases = 1

    def __init__(self, table: np.ndarray):
        self.table = np.asarray(table, dtype=float)
        self.n_outcomes = self.table.shape[0]

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.table[outcomes], theta.shape[:2]).copy()


def expected_updates(likelihoods: list[np.ndarray], n_particles: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """The documented rule, row by row: multiply and renormalise, or ignore an outcome that kills every weight."""
    weights = np.full((likelihoods[0].shape[0], n_particles), 1.0 / n_particles)
    flags = []
    for like in likelihoods:
        new = weights * like
        total = new.sum(axis=1)
        vanish = ~(total > 0) | ~np.isfinite(total)
        weights = np.where(vanish[:, None], weights, new / np.where(vanish, 1.0, total)[:, None])
        flags.append(vanish)
    return weights, flags


def check_weights_valid(pf: ParticleFilter) -> None:
    assert np.all(np.isfinite(pf.weights)) and np.all(pf.weights >= 0)
    np.testing.assert_allclose(pf.weights.sum(axis=1), 1.0, atol=1e-12)
    assert np.all(np.isfinite(pf.mean)) and np.all(np.isfinite(pf.covariance))
    assert np.all((pf.ess >= 1 - 1e-9) & (pf.ess <= pf.n_particles * (1 + 1e-9)))


@settings(max_examples=40, deadline=None)
@given(
    table=st.lists(st.lists(st.sampled_from([0.0, 0.0, 0.25, 1.0]), min_size=5, max_size=5), min_size=3, max_size=3),
    outcomes=st.lists(st.tuples(st.integers(0, 2), st.integers(0, 2)), min_size=1, max_size=12),
)
def test_zero_likelihoods_never_give_nan_and_flag_exactly_the_vanishing_rows(table, outcomes):
    proxy = TableProxy(np.array(table))
    pf = ParticleFilter(proxy, [0.0], [1.0], n_envs=2, n_particles=5, resample=False)
    pf.reset([0, 1], np.linspace(0.1, 0.9, 5)[None, :, None].repeat(2, axis=0))
    likelihoods = [proxy.table[list(pair)] for pair in outcomes]
    expected, expected_flags = expected_updates(likelihoods, 5)
    for pair, flags in zip(outcomes, expected_flags, strict=True):
        fallback = pf.update(np.zeros((2, 1)), np.array(pair))
        np.testing.assert_array_equal(fallback, flags)
        check_weights_valid(pf)
    np.testing.assert_allclose(pf.weights, expected, rtol=1e-12)
    with np.errstate(divide="ignore"):
        np.testing.assert_array_equal(pf.log_weights, np.log(pf.weights))
    assert np.all(np.isneginf(pf.log_weights) == (pf.weights == 0))


@settings(max_examples=40, deadline=None)
@given(steps=st.lists(st.tuples(st.sampled_from([0.0, np.pi / 2, np.pi, -np.pi / 2]), st.integers(0, 1)),
                      min_size=1, max_size=15))
def test_impossible_mz_outcomes_never_give_nan(steps):
    """V = 1 with particles at 0 and pi, where one outcome has probability exactly 0."""
    model = MachZehnder(1.0)
    proxy = ModelLikelihood(model)
    particles = np.array([[[0.0], [np.pi]], [[0.0], [0.0]]])  # row 1: both particles at 0
    pf = ParticleFilter(proxy, [0.0], [2 * np.pi], n_envs=2, n_particles=2, resample=False)
    pf.reset([0, 1], particles)
    prepared = proxy.prepare(particles)
    likelihoods, flags = [], []
    for control, outcome in steps:
        controls, outs = np.full((2, 1), control), np.full(2, outcome)
        likelihoods.append(proxy.evaluate(prepared, controls, outs))
        flags.append(pf.update(controls, outs))
        check_weights_valid(pf)
    expected, expected_flags = expected_updates(likelihoods, 2)
    np.testing.assert_array_equal(flags, expected_flags)
    np.testing.assert_allclose(pf.weights, expected, rtol=1e-12)


def test_fallback_examples():
    """Deterministic cases: an impossible outcome at every particle, a NaN likelihood, inactive rows."""
    pf = ParticleFilter(ModelLikelihood(MachZehnder(1.0)), [0.0], [2 * np.pi], n_envs=2, n_particles=2, resample=False)
    pf.reset([0, 1], np.array([[[0.0], [0.0]], [[0.0], [np.pi]]]))
    # outcome 1 at theta = 0 is impossible: row 0 ignores it, row 1 keeps only the particle at pi
    fallback = pf.update(np.zeros((2, 1)), np.array([1, 1]))
    np.testing.assert_array_equal(fallback, [True, False])
    np.testing.assert_array_equal(pf.weights, [[0.5, 0.5], [0.0, 1.0]])
    # the outcome ruled out by every remaining particle of row 1
    fallback = pf.update(np.zeros((2, 1)), np.array([0, 0]))
    np.testing.assert_array_equal(fallback, [False, True])
    np.testing.assert_array_equal(pf.weights, [[0.5, 0.5], [0.0, 1.0]])
    # inactive rows are untouched and never flagged
    fallback = pf.update(np.zeros((2, 1)), np.array([1, 1]), active=np.array([False, True]))
    np.testing.assert_array_equal(fallback, [False, False])

    nan_proxy = TableProxy(np.array([[0.5, np.nan]]))
    pf = ParticleFilter(nan_proxy, [0.0], [1.0], n_envs=1, n_particles=2, resample=False)
    pf.reset([0], np.array([[[0.2], [0.8]]]))
    assert pf.update(np.zeros((1, 1)), np.array([0]))[0]
    np.testing.assert_array_equal(pf.weights, [[0.5, 0.5]])


@pytest.mark.parametrize("model", [MachZehnder(1.0), FourArmInterferometer()], ids=repr)
def test_liu_west_keeps_particles_in_box_and_mean_within_noise(model, draw_observations):
    """Each resampling is compared with a copy of the filter that skipped it (same weights before)."""
    n_envs, n_particles = 4, 1000
    rng = np.random.default_rng(17)
    low, high = box_of(model)
    truths = np.concatenate([np.full((1, model.n_phases), 0.05), uniform_particles(rng, low, high, n_envs - 1)])
    controls, outcomes = draw_observations(model, truths, 60, rng)
    pf = ParticleFilter(ModelLikelihood(model), low, high, n_envs, n_particles, resample=True)
    pf.reset(range(n_envs), np.stack([uniform_particles(rng, low, high, n_particles) for _ in range(n_envs)]))
    rngs = [np.random.default_rng(100 + b) for b in range(n_envs)]
    z_scores = []
    for t in range(len(outcomes)):
        before = copy.deepcopy(pf)
        before.resample = False
        before.update(controls[t], outcomes[t])
        pf.update(controls[t], outcomes[t], rngs)
        assert np.all((pf.particles >= low) & (pf.particles <= high))
        resampled = before.ess < pf.resample_threshold * n_particles
        np.testing.assert_array_equal(pf.weights[resampled], 1.0 / n_particles)
        np.testing.assert_array_equal(pf.weights[~resampled], before.weights[~resampled])
        for b in np.flatnonzero(resampled):
            # the resampled mean is a sample mean of M draws from the posterior: standard error sqrt(var / M)
            sigma = np.sqrt(np.diag(before.covariance[b]) / n_particles)
            z_scores.append((pf.mean[b] - before.mean[b]) / sigma)
    assert len(z_scores) >= 2 * n_envs  # resampling did happen, repeatedly
    assert np.max(np.abs(z_scores)) < 5.0


@pytest.mark.parametrize("model", [MachZehnder(1.0), MachZehnder(0.6), FourArmInterferometer()], ids=repr)
@pytest.mark.parametrize("n_envs,n_particles", [(3, 50), (2, 10000)])  # serial and threaded kernels
def test_compiled_kernel_equals_numpy(model, n_envs, n_particles):
    rng = np.random.default_rng(n_particles)
    proxy = ModelLikelihood(model)
    assert proxy.compiled
    particles = rng.uniform(0.0, np.pi, (n_envs, n_particles, model.n_phases))
    prepared = proxy.prepare(particles)
    for _ in range(3):
        controls = rng.uniform(-np.pi, np.pi, (n_envs, model.n_phases))
        outcomes = rng.integers(0, model.n_outcomes, n_envs)
        expected = proxy(particles + controls[:, None, :], outcomes)
        np.testing.assert_allclose(proxy.evaluate(prepared, controls, outcomes), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("model", [MachZehnder(), FourArmInterferometer()], ids=repr)
def test_compiled_kernel_rejects_bad_outcomes_and_shapes(model):
    """The kernels index without bounds checks, so evaluate() must refuse what would read past its tables."""
    proxy = ModelLikelihood(model)
    prepared = proxy.prepare(np.zeros((2, 5, model.n_phases)))
    controls = np.zeros((2, model.n_phases))
    with pytest.raises(ValueError, match="outcomes must lie"):
        proxy.evaluate(prepared, controls, np.array([0, model.n_outcomes]))
    with pytest.raises(ValueError, match="outcomes must lie"):
        proxy.evaluate(prepared, controls, np.array([-1, 0]))
    with pytest.raises(ValueError, match="controls must have shape"):
        proxy.evaluate(prepared, np.zeros((3, model.n_phases)), np.array([0, 1]))


@numba.njit
def _numba_eigh(covariances, values, vectors):  # pragma: no cover
    for r in range(covariances.shape[0]):
        values[r], vectors[r] = np.linalg.eigh(covariances[r])


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_compiled_liu_west_roots_are_numpys():
    """Liu-West's covariance root runs compiled (beliefs._covariance_root): numba's np.linalg.eigh (its LAPACK)
    gives NumPy's eigenvalues and eigenvectors bit for bit, singular covariances included. (The draws are
    NumPy's own: the generator's methods, called from Python.)"""
    rng = np.random.default_rng(3)
    factors = rng.normal(size=(3000, 3, 3)) * 10.0 ** rng.uniform(-8, 0, (3000, 1, 1))
    factors[:1000, :, 2] = 0.0  # rank 2
    factors[1000:1500, :, 1:] = 0.0  # rank 1
    covariances = factors @ np.swapaxes(factors, 1, 2)
    values, vectors = np.empty((3000, 3)), np.empty((3000, 3, 3))
    _numba_eigh(covariances, values, vectors)
    expected_values, expected_vectors = np.linalg.eigh(covariances)
    np.testing.assert_array_equal(values, expected_values)
    np.testing.assert_array_equal(vectors, expected_vectors)


@pytest.mark.parametrize("resample", ["liu_west", "soft_liu_west"])
def test_a_resampled_rows_preparation_waits_for_the_next_update_and_is_then_fresh(resample):
    """After a resampling the moved rows are marked, not prepared; the next update prepares exactly them, so it
    evaluates what a fresh preparation of the moved cloud gives, and rows that did not move keep theirs."""
    model = FourArmInterferometer()
    pf = ParticleFilter(ModelLikelihood(model), *box_of(model), n_envs=3, n_particles=300, resample=resample)
    rng = np.random.default_rng(4)
    pf.reset(np.arange(3), uniform_particles(rng, *box_of(model), 900).reshape(3, 300, 3))
    assert not pf._stale.any()
    rngs = [np.random.default_rng(b) for b in range(3)]
    moved = False
    for _ in range(30):
        before = [array.copy() for array in pf._prepared]
        pf.update(rng.uniform(-np.pi, 0.0, (3, 3)), rng.integers(0, model.n_outcomes, 3), rngs)
        if pf._stale.any():
            moved = True
            for whole, then in zip(pf._prepared, before, strict=True):  # not prepared yet
                np.testing.assert_array_equal(whole, then)
            stale = pf._stale.copy()
            fresh = pf.proxy.prepare(pf.particles)
            for whole, new in zip(pf.prepared, fresh, strict=True):  # prepared on demand, as a fresh cloud's
                np.testing.assert_array_equal(whole, new)
            assert not pf._stale.any() and stale.sum() >= 1
    assert moved, "no resampling happened: the check would be empty"


def test_update_checks_what_it_is_not_told_is_checked():
    """The env engine passes checked=True (its controls and its device's outcomes); anyone else is checked."""
    model = FourArmInterferometer()
    pf = ParticleFilter(ModelLikelihood(model), *box_of(model), n_envs=2, n_particles=5, resample=False)
    with pytest.raises(ValueError, match="outcomes must lie"):
        pf.update(np.zeros((2, 3)), np.array([0, model.n_outcomes]))
    with pytest.raises(ValueError, match="controls must have shape"):
        pf.update(np.zeros((3, 3)), np.array([0, 1]))


# -- the robust resampler (soft systematic Liu-West) and the log evidence ---------------------------------
def test_soft_resampling_draws_ancestors_systematically_from_q_and_keeps_w_over_q():
    """With ``a = 1`` the move is the identity, so the particles are their ancestors: those of systematic
    resampling from ``q = w / 2 + 1 / (2 M)`` with the row's first uniform, weighted ``w / q`` (normalised)."""
    model, n_particles = MachZehnder(0.9), 200
    rng = np.random.default_rng(3)
    particles = uniform_particles(rng, [0.0], [2 * np.pi], n_particles)
    pf = ParticleFilter(ModelLikelihood(model), [0.0], [2 * np.pi], 1, n_particles, resample="soft_liu_west",
                        liu_west_a=1.0, resample_threshold=1.0)  # resample at every update
    pf.reset([0], particles[None])
    for step, (control, outcome) in enumerate([(0.3, 0), (-1.2, 1), (2.0, 0), (0.7, 0)]):
        before = copy.deepcopy(pf)
        before.resample = None
        before.update(np.array([[control]]), np.array([outcome]))
        pf.update(np.array([[control]]), np.array([outcome]), [np.random.default_rng(100 + step)])
        w = before.weights[0]
        q = 0.5 * w / w.sum() + 0.5 / n_particles
        points = (np.arange(n_particles) + np.random.default_rng(100 + step).random()) / n_particles
        ancestors = np.minimum(np.searchsorted(np.cumsum(q), points, side="right"), n_particles - 1)
        kept = w[ancestors] / q[ancestors]
        np.testing.assert_array_equal(pf.particles[0], before.particles[0][ancestors])
        np.testing.assert_allclose(pf.weights[0], kept / kept.sum(), rtol=1e-12)
        assert len(np.unique(ancestors)) > n_particles / 2  # soft: many more survivors than multinomial would keep


@pytest.mark.parametrize("resample", ["soft_liu_west", "liu_west"])
def test_resampling_filter_keeps_the_exact_grid_posterior(resample, draw_observations):
    """MZ (V = 0.9) on [0, pi], 60 random probes: the resampling 1000-particle filter's posterior mean and
    variance match the exact posterior on a 4096-point grid (the kept weights of the soft draw are what keep
    it: uniform weights after drawing from q would leave half the prior's spread in the cloud)."""
    model, n_envs, n_particles = MachZehnder(0.9), 4, 1000
    low, high = np.array([0.0]), np.array([np.pi])
    rng = np.random.default_rng(8)
    truths = 0.5 + 2.0 * rng.random((n_envs, 1))
    controls, outcomes = draw_observations(model, truths, 60, rng)
    pf = ParticleFilter(ModelLikelihood(model), low, high, n_envs, n_particles, resample=resample)
    pf.reset(range(n_envs), np.stack([uniform_particles(rng, low, high, n_particles) for _ in range(n_envs)]))
    rngs = [np.random.default_rng(50 + b) for b in range(n_envs)]
    resampled = 0
    for t in range(len(outcomes)):
        positions = pf.particles.copy()
        pf.update(controls[t], outcomes[t], rngs)
        resampled += int(np.any(pf.particles != positions, axis=(1, 2)).sum())  # only a resampling moves particles
    assert resampled >= 2 * n_envs
    grid = grid_particles(low, high, 4096)
    for b in range(n_envs):
        exact_mean, exact_cov = weighted_moments(brute_force_posterior(model, grid, controls[:, b], outcomes[:, b]),
                                                 grid)
        sd = np.sqrt(exact_cov[0, 0])
        assert abs(pf.mean[b, 0] - exact_mean[0]) < 0.15 * sd
        assert 0.75 < pf.covariance[b, 0, 0] / exact_cov[0, 0] < 1.33


def test_log_evidence_is_the_log_normaliser_and_sums_to_the_marginal_likelihood(draw_observations):
    """Fixed particles (no resampling): each step's log evidence is ``log sum_m w_m P(d | x_m + c)`` with the
    weights before the step, and their sum the log of the prior-averaged likelihood of the whole history."""
    model = FourArmInterferometer()
    low, high = box_of(model)
    rng = np.random.default_rng(4)
    particles = uniform_particles(rng, low, high, 7)
    controls, outcomes = draw_observations(model, uniform_particles(rng, low, high, 1), 12, rng)
    pf = ParticleFilter(ModelLikelihood(model), low, high, 1, 7, resample=False)
    pf.reset([0], particles[None])
    np.testing.assert_array_equal(pf.log_evidence, [0.0])  # no data yet
    steps = []
    for c, d in zip(controls, outcomes, strict=True):
        weights = pf.weights[0].copy()
        pf.update(c, d)
        normaliser = weights @ model.probabilities(particles + c[0])[:, d[0]]
        np.testing.assert_allclose(pf.log_evidence[0], np.log(normaliser), rtol=1e-12)
        steps.append(pf.log_evidence[0])
    likelihoods = np.prod(model.probabilities(particles[None] + controls[:, 0, None])[np.arange(12), :, outcomes[:, 0]],
                          axis=0)
    np.testing.assert_allclose(np.sum(steps), np.log(likelihoods.mean()), rtol=1e-10)


def test_a_fallback_row_reports_minus_infinite_log_evidence():
    pf = ParticleFilter(ModelLikelihood(MachZehnder(1.0)), [0.0], [2 * np.pi], n_envs=2, n_particles=2, resample=False)
    pf.reset([0, 1], np.array([[[0.0], [2 * np.pi]], [[1.0], [2.0]]]))
    fallback = pf.update(np.zeros((2, 1)), np.array([1, 1]))  # outcome 1 at theta = 0 is impossible (V = 1)
    assert fallback.tolist() == [True, False]
    assert pf.log_evidence[0] == -np.inf and np.isfinite(pf.log_evidence[1])


@pytest.mark.parametrize("value, error", [("soft", ValueError), ("False", ValueError), (1, TypeError),
                                          (0.5, TypeError)])
def test_bad_resampler_names_the_argument(value, error):
    with pytest.raises(error, match="resample"):
        ParticleFilter(ModelLikelihood(MachZehnder()), [0.0], [1.0], 1, 4, resample=value)
