"""Physics: probabilities, symmetry, an independent permanent formula, Fisher information, bounds."""

from __future__ import annotations

import itertools
from math import factorial

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import minimize

from interferometer_gym.physics import (
    FOURARM_OUTCOME_PAIRS,
    FourArmInterferometer,
    InterferometerModel,
    MachZehnder,
    fourarm_unitary,
)

FOURARM = FourArmInterferometer()
angles = st.floats(-4 * np.pi, 4 * np.pi, allow_nan=False)


def settings_batch(k: int):
    return arrays(float, st.tuples(st.integers(1, 6), st.just(k)), elements=angles)


# --- probabilities -------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(theta=settings_batch(1), visibility=st.floats(0.0, 1.0))
def test_mz_probabilities_are_a_distribution(theta, visibility):
    probs = MachZehnder(visibility).probabilities(theta)
    assert probs.shape == (theta.shape[0], 2)
    assert np.all((probs >= 0) & (probs <= 1))
    np.testing.assert_allclose(probs.sum(axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(probs[:, 0], (1 + visibility * np.cos(theta[:, 0])) / 2, atol=1e-15)


@settings(max_examples=60, deadline=None)
@given(theta=settings_batch(3))
def test_fourarm_probabilities_are_a_distribution(theta):
    probs = FOURARM.probabilities(theta)
    assert probs.shape == (theta.shape[0], 10)
    assert np.all((probs >= 0) & (probs <= 1 + 1e-12))
    np.testing.assert_allclose(probs.sum(axis=-1), 1.0, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(theta=settings_batch(3), shift=st.sampled_from([0.0, 2 * np.pi, -2 * np.pi]))
def test_fourarm_exact_symmetry(theta, shift):
    """P(d | phi1, phi2, phi3) = P(d | phi1 + pi, phi2, phi3 + pi) (docs/design.md §3.2)."""
    twin = theta + np.array([np.pi + shift, 0.0, np.pi])
    np.testing.assert_allclose(FOURARM.probabilities(twin), FOURARM.probabilities(theta), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(theta=settings_batch(3))
def test_fourarm_reflection_symmetry(theta):
    """P(d | theta) = P(d | -theta): with control c, phi and -phi - 2c are indistinguishable (env card)."""
    np.testing.assert_allclose(FOURARM.probabilities(-theta), FOURARM.probabilities(theta), atol=1e-12)


def permanent(matrix: np.ndarray) -> complex:
    """Permanent by its definition: a sum over all permutations."""
    n = matrix.shape[0]
    return sum(np.prod([matrix[i, p[i]] for i in range(n)]) for p in itertools.permutations(range(n)))


def independent_unitary(theta: np.ndarray) -> np.ndarray:
    """``Q diag(exp(i (0, theta))) Q`` with ``Q[j, m] = B[j // 2, m // 2] B[j % 2, m % 2]`` written out."""
    b = np.array([[1.0, 1.0j], [1.0j, 1.0]]) / np.sqrt(2.0)
    q = np.array([[b[j // 2, m // 2] * b[j % 2, m % 2] for m in range(4)] for j in range(4)])
    return q @ np.diag(np.exp(1j * np.concatenate([[0.0], theta]))) @ q


def test_fourarm_agrees_with_permanent_formula():
    """Boson sampling: P(n_out) = |Perm(U[rows of n_out, input modes 2, 3])|^2 / prod(n_out!)."""
    rng = np.random.default_rng(11)
    for theta in rng.uniform(-np.pi, np.pi, (25, 3)):
        u = independent_unitary(theta)
        np.testing.assert_allclose(fourarm_unitary(theta), u, atol=1e-14)
        np.testing.assert_allclose(u @ u.conj().T, np.eye(4), atol=1e-14)
        expected = []
        for pair in FOURARM_OUTCOME_PAIRS:  # output modes (k, l)
            occupation = np.bincount(pair, minlength=4)
            sub = u[np.ix_(pair, [2, 3])]
            expected.append(abs(permanent(sub)) ** 2 / np.prod([factorial(n) for n in occupation]))
        np.testing.assert_allclose(FOURARM.probabilities(theta), expected, atol=1e-14)


def test_likelihood_picks_one_outcome_per_row(ideal_model):
    rng = np.random.default_rng(3)
    theta = rng.uniform(-np.pi, np.pi, (4, 7, ideal_model.n_phases))
    outcomes = rng.integers(0, ideal_model.n_outcomes, (4, 7))
    probs = ideal_model.probabilities(theta)
    expected = np.array([[probs[i, j, outcomes[i, j]] for j in range(7)] for i in range(4)])
    np.testing.assert_array_equal(ideal_model.likelihood(theta, outcomes), expected)
    # One outcome per batch row, broadcast over the particles of that row.
    np.testing.assert_array_equal(ideal_model.likelihood(theta, outcomes[:, :1]),
                                  probs[np.arange(4), :, outcomes[:, 0]])


# --- bad input -----------------------------------------------------------------------------------


def test_bad_input_raises_naming_the_problem(ideal_model):
    k = ideal_model.n_phases
    with pytest.raises(ValueError, match=rf"shape \(\.\.\., {k}\)"):
        ideal_model.probabilities(np.zeros((5, k + 1)))
    with pytest.raises(ValueError, match=rf"shape \(\.\.\., {k}\)"):
        ideal_model.probabilities(0.3)
    theta = np.zeros((2, k))
    theta[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        ideal_model.probabilities(theta)
    with pytest.raises(ValueError, match="NaN"):
        ideal_model.fisher_information(np.full(k, np.inf))
    for outcome in (-1, ideal_model.n_outcomes):
        with pytest.raises(ValueError, match=rf"outcomes must lie in 0\.\.{ideal_model.n_outcomes - 1}"):
            ideal_model.likelihood(np.zeros((1, k)), np.array([outcome]))
    with pytest.raises(ValueError, match="outcomes must be integers"):
        ideal_model.likelihood(np.zeros((1, k)), np.array([0.5]))


def test_bad_visibility_raises():
    for visibility in (-0.1, 1.5, np.nan):
        with pytest.raises(ValueError, match="visibility"):
            MachZehnder(visibility)


# --- derivatives and Fisher information ----------------------------------------------------------


def central_differences(model: InterferometerModel, theta: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """``dP_d / dtheta_m`` by central differences, shape ``(..., D, k)``."""
    columns = []
    for m in range(model.n_phases):
        step = np.zeros(model.n_phases)
        step[m] = h
        columns.append((model.probabilities(theta + step) - model.probabilities(theta - step)) / (2 * h))
    return np.stack(columns, axis=-1)


@pytest.mark.parametrize("model", [MachZehnder(1.0), MachZehnder(0.7), FOURARM], ids=repr)
def test_gradients_and_fisher_equal_finite_differences(model):
    rng = np.random.default_rng(5)
    theta = rng.uniform(-np.pi, np.pi, (50, model.n_phases))
    grads = central_differences(model, theta)
    np.testing.assert_allclose(model.probability_gradients(theta), grads, atol=1e-8)
    probs = model.probabilities(theta)
    fisher = np.einsum("bdm,bdn,bd->bmn", grads, grads, 1.0 / probs)
    np.testing.assert_allclose(model.fisher_information(theta), fisher, rtol=1e-6, atol=1e-7)


def test_mz_fisher_closed_form():
    theta = np.linspace(-2 * np.pi, 2 * np.pi, 101)[:, None]  # includes theta = 0, +-pi where V = 1 is 0/0
    np.testing.assert_allclose(MachZehnder(1.0).fisher_information(theta), 1.0, atol=1e-12)
    for v in (0.0, 0.5, 0.9, 0.99):
        model = MachZehnder(v)
        closed = v**2 * np.sin(theta[:, 0]) ** 2 / (1 - v**2 * np.cos(theta[:, 0]) ** 2)
        np.testing.assert_allclose(model.fisher_information(theta)[:, 0, 0], closed, atol=1e-12)
        # and the generic sum over outcomes of (dP/dtheta)^2 / P
        np.testing.assert_allclose(InterferometerModel.fisher_information(model, theta),
                                   model.fisher_information(theta), atol=1e-12)


# --- quantum and classical bounds ----------------------------------------------------------------


def test_quantum_fisher_and_qcrb():
    np.testing.assert_allclose(FOURARM.quantum_fisher_information(), [[2, -1, 0], [-1, 2, -1], [0, -1, 2]], atol=1e-12)
    assert FOURARM.qcrb() == pytest.approx(2.5, abs=1e-12)
    assert MachZehnder().qcrb() == pytest.approx(1.0)


def trace_inverse_fisher(theta: np.ndarray) -> float:
    """``Tr F_C(theta)^-1``, infinite where ``F_C`` is (numerically) singular."""
    evals = np.linalg.eigvalsh(FOURARM.fisher_information(np.asarray(theta)))
    return float(np.sum(1.0 / evals)) if evals.min() > 1e-9 * evals.max() else np.inf


def test_classical_fisher_saturates_qcrb():
    """min over theta of Tr F_C^-1 is the QCRB 2.5 (never below it), found by random search and optimiser."""
    rng = np.random.default_rng(7)
    candidates = rng.uniform(-np.pi, np.pi, (20000, 3))
    values = [trace_inverse_fisher(t) for t in candidates[:: 1000]]
    fisher = FOURARM.fisher_information(candidates)
    evals = np.linalg.eigvalsh(fisher)
    random_values = np.where(evals.min(-1) > 1e-9 * evals.max(-1), np.sum(1.0 / evals, axis=-1), np.inf)
    starts = np.concatenate([rng.uniform(-np.pi, np.pi, (6, 3)), candidates[np.argsort(random_values)[:2]]])
    for start in starts:
        result = minimize(trace_inverse_fisher, start, method="Nelder-Mead",
                          options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 3000})
        values.append(result.fun)
    best = min(min(values), random_values.min())
    assert best == pytest.approx(2.5, rel=0.01)
    assert min(random_values.min(), min(values)) >= 2.5 * (1 - 1e-7)  # the QCRB cannot be beaten


def test_mean_fisher_of_random_settings():
    """Tr (E_theta F_C)^-1 = 4.13 +- 0.05 over uniform theta: the asymptote of random feedback."""
    theta = np.random.default_rng(2024).uniform(-np.pi, np.pi, (60000, 3))
    mean_fisher = FOURARM.fisher_information(theta).mean(axis=0)
    assert np.trace(np.linalg.inv(mean_fisher)) == pytest.approx(4.13, abs=0.05)


@settings(max_examples=50, deadline=None)
@given(theta12=arrays(float, 2, elements=st.floats(-np.pi, np.pi)), delta=st.floats(0.05, 1.0))
def test_fourarm_fisher_is_singular_where_theta3_is_theta1_plus_theta2(theta12, delta):
    """F_C is singular on the surface theta_3 = theta_1 + theta_2, which holds the optimum theta -> 0:
    probing exactly at -estimate stalls, and a good probe sits slightly off the surface."""
    on = np.array([*theta12, theta12.sum()])
    evals = np.linalg.eigvalsh(FOURARM.fisher_information(on))
    assert evals[0] <= 1e-9 * evals[-1]
    off = np.linalg.eigvalsh(FOURARM.fisher_information(delta * np.ones(3)))  # off the surface by -delta
    assert off[0] > 1e-3 * off[-1]


def test_optional_model_methods_are_reported_by_implements():
    from interferometer_gym.physics import InterferometerModel

    class ProbabilitiesOnly(InterferometerModel):
        name, n_phases, n_outcomes, outcome_labels = "P", 1, 2, ("0", "1")

        def probabilities(self, theta):
            return MachZehnder().probabilities(theta)

    model = ProbabilitiesOnly()
    assert not model.implements("probability_gradients") and not model.implements("quantum_fisher_information")
    assert MachZehnder().implements("quantum_fisher_information")
    assert FourArmInterferometer().implements("probability_gradients")
    with pytest.raises(NotImplementedError, match="probability_gradients"):
        model.fisher_information(np.zeros((1, 1)))
    with pytest.raises(NotImplementedError, match="quantum_fisher_information"):
        model.qcrb()
    with pytest.raises(ValueError, match="not an optional method"):
        model.implements("probabilities")
