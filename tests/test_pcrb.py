"""The posterior Cramer-Rao bound of a random walk (interferometer_gym/pcrb.py, docs/design.md §18): its steady
state against the closed form and the recursion's limit, the recursion against a brute-force scalar loop, and its
monotonicity in the drift and the information."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from interferometer_gym.families import FAMILY_SPECS
from interferometer_gym.pcrb import (
    box_information,
    pcrb_recursion,
    pcrb_steady_state,
    qfi_recursion,
    qfi_steady_state,
    scalar_steady_state,
    walk_covariance,
)

informations = st.floats(0.05, 20.0)
variances = st.floats(1e-5, 1.0)


def brute_force_bound(fisher: float, variance: float, n_probes: int, prior: float = 0.0) -> list[float]:
    """The scalar recursion written out as the paper gives it, ``J <- 1 / (1 / J + q) + F`` (``J_0 = 0``: the first
    step is ``J_1 = F``)."""
    info, bounds = prior, []
    for _ in range(n_probes):
        info = fisher if info == 0.0 else 1.0 / (1.0 / info + variance) + fisher
        bounds.append(1.0 / info)
    return bounds


def test_the_scalar_closed_form_is_the_fixed_point():
    fisher, variance = 1.0, 0.05**2
    info = scalar_steady_state(fisher, variance)
    assert info == pytest.approx(1.0 / (1.0 / info + variance) + fisher, rel=1e-14)
    steady = pcrb_steady_state(fisher, variance)
    assert steady.bound == pytest.approx(1.0 / info, rel=1e-14)
    assert steady.predicted == pytest.approx(1.0 / info + variance, rel=1e-14)
    assert steady.information.shape == (1, 1)


@settings(deadline=None, max_examples=30)
@given(informations, st.floats(1e-3, 1.0))
def test_the_recursion_tends_to_the_closed_form(fisher, variance):
    steady = pcrb_steady_state(fisher, variance)
    # the recursion contracts by about 1 / (1 + q J) per probe: enough probes to reach 1e-10
    n = int(40 / math.log1p(variance * steady.information[0, 0])) + 10
    curve = pcrb_recursion(fisher, variance, n)
    assert curve.bound[-1] == pytest.approx(steady.bound, rel=1e-9)


@given(informations, variances, st.sampled_from([0.0, 0.3, 5.0]))
def test_the_recursion_equals_a_brute_force_scalar_loop(fisher, variance, prior):
    curve = pcrb_recursion(fisher, variance, 50, prior_information=None if prior == 0.0 else prior)
    np.testing.assert_allclose(curve.bound, brute_force_bound(fisher, variance, 50, prior), rtol=1e-12)
    np.testing.assert_allclose(curve.predicted, curve.bound + variance, rtol=1e-14)
    assert curve.information.shape == (50, 1, 1)


def test_a_diagonal_matrix_is_the_sum_of_its_phases():
    fisher, variances = np.array([0.5, 1.0, 3.0]), np.array([1e-3, 4e-2, 2.5e-3])
    steady = pcrb_steady_state(np.diag(fisher), np.diag(variances))  # the Riccati path (k > 1)
    per_phase = [pcrb_steady_state(f, q) for f, q in zip(fisher, variances, strict=True)]
    assert steady.bound == pytest.approx(sum(s.bound for s in per_phase), rel=1e-10)
    np.testing.assert_allclose(np.diag(steady.information), [s.information[0, 0] for s in per_phase], rtol=1e-10)
    curve = pcrb_recursion(np.diag(fisher), np.diag(variances), 30, prior_information=np.diag([0.1, 0.2, 0.3]))
    scalars = [pcrb_recursion(f, q, 30, prior_information=j).bound
               for f, q, j in zip(fisher, variances, [0.1, 0.2, 0.3], strict=True)]
    np.testing.assert_allclose(curve.bound, np.sum(scalars, axis=0), rtol=1e-12)


def test_a_correlated_matrix_steady_state_is_the_recursions_limit():
    fisher = np.array([[2.0, 0.3, 0.1], [0.3, 1.5, 0.2], [0.1, 0.2, 1.0]])
    walk_cov = np.array([[1e-3, 2e-4, 0.0], [2e-4, 2e-3, 1e-4], [0.0, 1e-4, 5e-4]])
    steady = pcrb_steady_state(fisher, walk_cov)
    curve = pcrb_recursion(fisher, walk_cov, 6000)
    assert curve.bound[-1] == pytest.approx(steady.bound, rel=1e-10)
    np.testing.assert_allclose(curve.information[-1], steady.information, rtol=1e-9)


@given(informations, variances, st.floats(1.01, 10.0))
def test_more_drift_raises_the_bound_and_more_information_lowers_it(fisher, variance, factor):
    base = pcrb_steady_state(fisher, variance).bound
    assert pcrb_steady_state(fisher, variance * factor).bound > base
    assert pcrb_steady_state(fisher * factor, variance).bound < base
    curve = pcrb_recursion(fisher, variance, 20).bound
    assert np.all(pcrb_recursion(fisher, variance * factor, 20).bound[1:] > curve[1:])  # J_1 = F for both
    assert np.all(pcrb_recursion(fisher * factor, variance, 20).bound < curve)


@given(informations)
def test_without_drift_the_information_grows_as_n_f(fisher):
    curve = pcrb_recursion(fisher, 0.0, 200, prior_information=0.5)
    np.testing.assert_allclose(curve.information[:, 0, 0], 0.5 + fisher * np.arange(1, 201), rtol=1e-12)
    tiny = pcrb_recursion(fisher, 1e-14, 200).information[:, 0, 0]  # q -> 0: the static growth
    np.testing.assert_allclose(tiny, fisher * np.arange(1, 201), rtol=1e-6)


def test_the_small_drift_limit_is_drift_over_root_f():
    """For ``q F << 1`` the steady-state bound is ``sqrt(q / F)``: the MSE of tracking scales as the drift."""
    for fisher in (0.5, 1.0, 4.0):
        assert pcrb_steady_state(fisher, 1e-8).bound == pytest.approx(math.sqrt(1e-8 / fisher), rel=1e-3)


def test_the_qfi_bounds_of_the_families():
    mz = FAMILY_SPECS["MZ"].at("full")
    steady = qfi_steady_state(mz, 0.05)  # MZ's quantum Fisher information per photon is 1
    assert steady.bound == pytest.approx(1.0 / scalar_steady_state(1.0, 0.05**2), rel=1e-14)
    four_arm = FAMILY_SPECS["FourArm"].at("half")
    qfi = four_arm.ideal_model().quantum_fisher_information()
    static = qfi_recursion(four_arm, 0.0, 400).bound  # Tr (J_0 + n F)^-1, which tends to bound / n
    assert static[-1] == pytest.approx(np.trace(np.linalg.inv(box_information(four_arm) + 400 * qfi)), rel=1e-12)
    assert static[-1] == pytest.approx(four_arm.bound / 400, rel=1e-2)
    np.testing.assert_allclose(box_information(four_arm), np.eye(3) * 12 / math.pi**2)
    per_phase = qfi_steady_state(four_arm, [0.01, 0.02, 0.03])
    assert per_phase.bound > qfi_steady_state(four_arm, 0.01).bound
    np.testing.assert_allclose(walk_covariance([0.01, 0.02, 0.03], 3), np.diag([1e-4, 4e-4, 9e-4]))


@pytest.mark.parametrize("fisher, walk_cov, message", [
    (np.array([[1.0, 0.5], [0.0, 1.0]]), np.eye(2) * 1e-3, "symmetric"),
    (np.array([[1.0, 2.0], [2.0, 1.0]]), np.eye(2) * 1e-3, "positive"),
    (-1.0, 1e-3, "positive"),
    (np.ones(3), 1e-3, "square"),
    (np.eye(2), np.eye(3), r"shape \(2, 2\)"),
    (np.eye(2) * np.nan, np.eye(2), "finite"),
    (1.0, -1e-3, "positive semidefinite"),
    (1.0, math.nan, "finite"),
    ("1", 1e-3, "real numbers"),
])
def test_bad_input_is_refused(fisher, walk_cov, message):
    with pytest.raises((ValueError, TypeError), match=message):
        pcrb_recursion(fisher, walk_cov, 5)
    with pytest.raises((ValueError, TypeError), match=message):
        pcrb_steady_state(fisher, walk_cov)


def test_what_has_no_steady_state_is_refused():
    with pytest.raises(ValueError, match="walk_cov must be positive definite"):
        pcrb_steady_state(np.eye(2), np.diag([1e-3, 0.0]))  # a phase that does not drift
    with pytest.raises(ValueError, match="fisher must be positive definite"):
        pcrb_steady_state(np.diag([1.0, 0.0]), np.eye(2) * 1e-3)  # one that no probe measures
    assert math.isinf(pcrb_recursion(np.diag([1.0, 0.0]), np.eye(2) * 1e-3, 3).bound[-1])
    with pytest.raises(ValueError, match="n_probes"):
        pcrb_recursion(1.0, 1e-3, 0)
    with pytest.raises(ValueError, match="prior_information must have shape"):
        pcrb_recursion(np.eye(2), np.eye(2) * 1e-3, 3, prior_information=np.eye(3))
    with pytest.raises(ValueError, match="drift must be >= 0"):
        qfi_steady_state(FAMILY_SPECS["MZ"].at("full"), -0.1)
    with pytest.raises(ValueError, match="one per phase"):
        qfi_steady_state(FAMILY_SPECS["FourArm"].at("half"), [0.1, 0.2])
