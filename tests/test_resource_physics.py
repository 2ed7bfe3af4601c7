"""The resource families' physics, limits and exact posteriors (docs/design.md §17)."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from interferometer_gym.circular import TWO_PI
from interferometer_gym.resource_families import (
    RAMSEY_PRESETS,
    MultiPassModel,
    RamseyModel,
    fisher_rate,
    heisenberg_limit,
    standard_quantum_limit,
)
from interferometer_gym.resource_posterior import MOMENT_LANES, NEGLIGIBLE_WEIGHT, FourierPosterior, GridPosterior

unit = st.floats(0.05, 1.0)


@given(st.floats(0, TWO_PI), st.integers(1, 64), st.floats(-np.pi, np.pi), unit, unit)
def test_multipass_probabilities_against_the_formula_and_sum_to_one(phi, k, c, v, t):
    p = MultiPassModel(visibility=v, transmission=t).probabilities(phi, k, c)
    survive = t**k
    expected = [survive * (1 + v * math.cos(k * phi + c)) / 2, survive * (1 - v * math.cos(k * phi + c)) / 2,
                1 - survive]
    assert np.allclose(p, expected, atol=1e-14)
    assert abs(p.sum() - 1) < 1e-14 and np.all(p >= -1e-15)


@given(st.floats(0, 1), st.floats(0.01, 500), st.floats(-np.pi, np.pi), st.floats(0.1, 100), st.sampled_from(
    ["exponential", "gaussian"]))
def test_ramsey_probabilities_against_the_formula_and_sum_to_one(omega, t, c, t2, decay):
    p = RamseyModel(T2=t2, decay=decay).probabilities(omega, t, c)
    beta = {"exponential": 1, "gaussian": 2}[decay]
    p0 = (1 + math.exp(-((t / t2) ** beta)) * math.cos(omega * t + c)) / 2
    assert np.allclose(p, [p0, 1 - p0], atol=1e-14)
    assert np.allclose(RamseyModel().probabilities(omega, t, c)[0], (1 + math.cos(omega * t + c)) / 2, atol=1e-14)


def test_a_lost_photon_carries_no_information():
    model = MultiPassModel(transmission=0.8)
    phis = np.linspace(0, TWO_PI, 50)
    lost = model.probabilities(phis, 7, 0.3)[:, 2]
    assert np.ptp(lost) == 0.0 and abs(lost[0] - (1 - 0.8**7)) < 1e-15
    # the posterior after a lost photon is the prior (the moments do not move)
    post = FourierPosterior(1, 16)
    post.reset(np.array([0]))
    a, b = model.fringe(np.array([7.0]))
    post.update(np.array([0]), np.array([7]), np.array([0.3]), a[:, 2], b[:, 2])
    assert np.array_equal(post.coef[0], np.eye(1, 17, 0, dtype=complex)[0])


def test_fisher_information_against_finite_differences_and_its_best():
    model = MultiPassModel(visibility=0.9, transmission=0.95)
    phi, k, c, h = 1.1, 5, 0.2, 1e-6
    p = lambda x: model.probabilities(x, k, c)  # noqa: E731
    dp = (p(phi + h) - p(phi - h)) / (2 * h)
    fisher = np.sum(np.where(p(phi) > 0, dp**2 / p(phi), 0.0))
    assert abs(model.fisher_information(phi, k, c) - fisher) < 1e-6 * fisher
    # best over c: T^k k^2 V^2 (at cos x = 0)
    assert abs(model.best_fisher(k) - 0.95**k * k**2 * 0.81) < 1e-12
    cs = np.linspace(-np.pi, np.pi, 20001)
    assert abs(model.fisher_information(phi, k, cs).max() - model.best_fisher(k)) < 1e-6


def test_the_bounds_against_their_closed_forms():
    t2 = 10.0
    # exponential dephasing on a time budget: Var >= 2e / (T2 T)  <=>  rate = T2 / (2e)
    rate, t_best = fisher_rate(RamseyModel(T2=t2), lambda t: t, 1e-3, 1e4, integer=False)
    assert abs(rate - t2 / (2 * math.e)) < 1e-9 * rate and abs(t_best - t2 / 2) < 1e-4
    # on a shot budget: Var >= e^2 / (N T2^2)  <=>  rate = T2^2 / e^2
    rate, t_best = fisher_rate(RamseyModel(T2=t2), lambda t: np.ones_like(t), 1e-3, 1e4, integer=False)
    assert abs(rate - t2**2 / math.e**2) < 1e-9 * rate and abs(t_best - t2) < 1e-4
    # gaussian dephasing on a time budget: max t exp(-2 t^2 / T2^2) at t = T2 / 2: rate = T2 / (2 sqrt(e))
    rate, _ = fisher_rate(RamseyModel(T2=t2, decay="gaussian"), lambda t: t, 1e-3, 1e4, integer=False)
    assert abs(rate - t2 / (2 * math.sqrt(math.e))) < 1e-9 * rate
    # no dephasing: the longest time wins; lossless passes: the most passes
    assert fisher_rate(RamseyModel(), lambda t: t, 0.1, 64.0, integer=False) == pytest.approx((64.0, 64.0))
    assert fisher_rate(MultiPassModel(), lambda k: k, 1, 100, integer=True) == (100.0, 100.0)
    # loss T per pass: k T^k peaks at k = -1 / ln T
    rate, k_best = fisher_rate(MultiPassModel(transmission=0.9), lambda k: k, 1, 100, integer=True)
    k_star = -1 / math.log(0.9)  # 9.49: the best whole number of passes is one of its neighbours
    assert k_best in (math.floor(k_star), math.ceil(k_star))
    assert rate == pytest.approx(max(k * 0.9**k for k in (math.floor(k_star), math.ceil(k_star))), rel=1e-14)
    assert heisenberg_limit(1024) == math.pi / 1024 and standard_quantum_limit(1024) == 1 / 32


def test_ramsey_presets_are_the_published_grid():
    assert len(RAMSEY_PRESETS) == 18
    assert RAMSEY_PRESETS["time-2560-invT2-0.1"] == {"resource": "time", "budget": 2560.0, "T2": 10.0}
    assert RAMSEY_PRESETS["shots-24-invT2-0"]["T2"] == math.inf


def _brute_posterior(phis, probes, model):
    """The posterior on a fine grid, by multiplying the likelihoods (independent of the moment recursion)."""
    log_w = np.zeros(phis.size)
    with np.errstate(divide="ignore"):  # a zero of the likelihood is a zero of the posterior
        for k, c, d in probes:
            log_w += np.log(model.probabilities(phis, k, c)[:, d])
    w = np.exp(log_w - log_w.max())
    return w / w.sum()


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 40), st.floats(-np.pi, np.pi), st.integers(0, 1)), min_size=1, max_size=12),
       st.floats(0.5, 1.0))
def test_fourier_posterior_equals_the_exact_posterior(probes, visibility):
    model = MultiPassModel(visibility=visibility)
    degree = sum(k for k, _, _ in probes)
    post = FourierPosterior(1, degree + 8)
    post.reset(np.array([0]))
    for k, c, d in probes:
        a, b = model.fringe(np.array([float(k)]))
        post.update(np.array([0]), np.array([k]), np.array([c]), a[:, d], b[:, d])
    # an even grid of N > degree + m points integrates e^{i m phi} times a polynomial of degree `degree` exactly
    phis = TWO_PI * np.arange(4 * degree + 16) / (4 * degree + 16)
    w = _brute_posterior(phis, probes, model)
    for m in (1, 2, 3):
        assert abs(post.moment(m)[0] - np.sum(w * np.exp(1j * m * phis))) < 1e-9
    est_grid = np.angle(np.sum(w * np.exp(1j * phis))) % TWO_PI
    if abs(post.moment(1)[0]) > 1e-6:
        assert abs(np.angle(np.exp(1j * (post.estimate()[0] - est_grid)))) < 1e-6
    # the density read back from the moments is the same posterior
    grid, density = post.density(0, 4 * degree + 16)
    assert np.allclose(density * TWO_PI / grid.size, w, atol=1e-9)


def test_grid_posterior_against_a_four_times_finer_grid():
    model = RamseyModel(T2=50.0)
    rng = np.random.default_rng(3)
    times, phases = rng.uniform(1, 200, 20), rng.uniform(-3, 3, 20)
    probes = [(t, c, int(rng.integers(2))) for t, c in zip(times, phases, strict=True)]
    estimates = []
    for n in (4096, 16384):
        post = GridPosterior(1, n, 0.0, 1.0)
        for t, c, d in probes:
            a, b = model.fringe(np.array([t]))
            post.update(np.array([0]), np.array([t]), np.array([c]), a[:, d], b[:, d])
        estimates.append((post.mean.copy(), post.variance.copy()))
    (m1, v1), (m2, v2) = estimates
    assert abs(m1[0] - m2[0]) < 1e-6 and abs(v1[0] - v2[0]) < 1e-6 * max(v2[0], 1e-6)


@numba.njit
def _moments_one_multiplier_at_a_time(weights, points, multipliers, mean, moments):  # pragma: no cover
    """The ladder's moments as they were computed before the lanes: one multiplier's phasor turned over the span at a
    time (the reference of the test below)."""
    n = weights.shape[1]
    for row in range(weights.shape[0]):
        lo, hi = 0, n - 1
        while lo < hi and weights[row, lo] < NEGLIGIBLE_WEIGHT:
            lo += 1
        while hi > lo and weights[row, hi] < NEGLIGIBLE_WEIGHT:
            hi -= 1
        for q in range(multipliers.shape[0]):
            z = np.exp(1j * multipliers[q] * (points[lo] - mean[row]))
            turn = np.exp(1j * multipliers[q] * (points[1] - points[0])) if n > 1 else 1.0 + 0.0j
            total = 0.0j
            for j in range(lo, hi + 1):
                total += weights[row, j] * z
                z *= turn
            moments[row, q] = total


@pytest.mark.parametrize("n_multipliers", [1, 12, 16, 21])
def test_the_grid_moments_lanes_equal_one_multiplier_at_a_time(n_multipliers):
    """The moments of several multipliers turned side by side (``MOMENT_LANES`` at a time) are the phasor recurrence
    one multiplier at a time, over spans trimmed at negligible ends, and the exact sum ``sum_j w_j e^{i r (x_j -
    mean)}``. The two recurrences agree within the rounding a 1024-step recurrence gathers (bit for bit when both
    compile in one process; a clean checkout's cold compile put them 7 ulps apart), far below any change of formula."""
    rng = np.random.default_rng(11)
    post = GridPosterior(5, 1024, 0.0, 1.0)
    for t, c in zip(rng.uniform(1, 100, 12), rng.uniform(-3, 3, 12), strict=True):
        post.update(np.arange(5), np.full(5, t), np.full(5, c), np.full(5, 0.5), np.full(5, 0.45))
    post.weights[3, :300] = 0.0  # a trimmed span
    multipliers = 100.0 / 2.0 ** np.arange(n_multipliers)[::-1] * rng.uniform(0.5, 1.0)
    expected = np.empty((5, n_multipliers), dtype=np.complex128)
    _moments_one_multiplier_at_a_time(post.weights, post.points, multipliers, post.mean, expected)
    moments = post.moments(multipliers)
    np.testing.assert_allclose(moments, expected, rtol=0, atol=64 * np.finfo(float).eps)
    exact = np.einsum("bj,bjq->bq", post.weights,
                      np.exp(1j * multipliers * (post.points[None, :, None] - post.mean[:, None, None])))
    np.testing.assert_allclose(moments, exact, rtol=0, atol=1e-12)
    assert MOMENT_LANES >= 12  # a ladder of at most 12 is one pass
