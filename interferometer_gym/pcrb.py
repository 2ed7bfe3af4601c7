"""The posterior Cramer-Rao bound of a random walk: the limit of tracking a drifting phase (docs/design.md §18).

For phases that take a Gaussian random walk of covariance ``Q`` per probe, and probes of Fisher information ``F``
each, the Bayesian information after probe ``n`` obeys (Tichavsky, Muravchik, Nehorai, IEEE TSP 46, 1386 (1998))

    J_{n+1} = (J_n^-1 + Q)^-1 + F,

and every estimator's summed mean squared error after that probe's update is at least ``Tr J_{n+1}^-1``. Against
the truth after its next step of the walk (what an env's ``info["qloss"]`` measures when the truth moves after the
update) the bound is ``Tr (J^-1 + Q)``, the predicted one. With ``F`` the per-probe quantum Fisher information it is
the bound of the task; with a policy's own average classical Fisher information per probe it is what that
policy's probes allow.

The recursion is the Kalman filter's in information form (the walk is linear and Gaussian); it is a bound on the
line. On a circle the wrapped error is at most the unwrapped one, and in a box that reflects the truth the edges
give a little information the line does not: both matter only while the error is comparable with the box.

``pcrb_recursion`` and ``pcrb_steady_state`` take any ``F`` and ``Q``; ``qfi_recursion`` and ``qfi_steady_state``
the ideal model's quantum Fisher information of a family and an env's ``drift``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from .drift import check_drift
from .families import Family
from .physics import check_quantum_fisher_information
from .validation import check_array, check_positive_int

__all__ = ["PCRBCurve", "PCRBSteadyState", "box_information", "check_information", "pcrb_recursion",
           "pcrb_steady_state", "qfi_recursion", "qfi_steady_state", "scalar_recursion", "scalar_steady_state",
           "walk_covariance"]

#: A matrix is taken as symmetric when it is within this fraction of its largest entry of its transpose.
SYMMETRY_TOLERANCE = 1e-9
#: ... and as positive semidefinite when its smallest eigenvalue is above minus this fraction of its largest.
PSD_TOLERANCE = 1e-12
#: The steady state's fixed point must hold within this fraction of ``|J|`` (a check on the Riccati solver).
FIXED_POINT_TOLERANCE = 1e-8


@dataclass(frozen=True)
class PCRBCurve:
    """The bound after each probe ``n = 1..n_probes`` (index ``n - 1``): ``bound`` is ``Tr J_n^-1`` (after the
    probe's update), ``predicted`` is ``Tr (J_n^-1 + Q)`` (against the truth after its next step), ``information``
    the matrices ``J_n``, shape ``(n_probes, k, k)``."""

    bound: np.ndarray
    predicted: np.ndarray
    information: np.ndarray


@dataclass(frozen=True)
class PCRBSteadyState:
    """The fixed point ``J = (J^-1 + Q)^-1 + F``: ``bound = Tr J^-1``, ``predicted = Tr (J^-1 + Q)``,
    ``information = J`` (shape ``(k, k)``)."""

    bound: float
    predicted: float
    information: np.ndarray


def check_information(name: str, value: Any, k: int | None = None, definite: bool = False) -> np.ndarray:
    """``value`` (a number for one phase, or a ``(k, k)`` matrix) as a float64 ``(k, k)`` array, checked to be
    finite, symmetric and positive semidefinite (``definite``: positive definite); ``ValueError`` or ``TypeError``
    naming ``name`` otherwise."""
    arr = check_array(name, value, finite=False)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1] or arr.shape[0] == 0:
        raise ValueError(f"{name} must be a number or a square (k, k) matrix, got shape {arr.shape}")
    if k is not None and arr.shape != (k, k):
        raise ValueError(f"{name} must have shape ({k}, {k}) (one row and column per phase), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite, got NaN or infinite values: {arr.tolist()}")
    scale = float(np.abs(arr).max())
    if np.abs(arr - arr.T).max() > SYMMETRY_TOLERANCE * scale:
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()}")
    arr = (arr + arr.T) / 2
    eigenvalues = np.linalg.eigvalsh(arr)
    if definite and not eigenvalues[0] > PSD_TOLERANCE * eigenvalues[-1]:
        raise ValueError(f"{name} must be positive definite, got eigenvalues {eigenvalues.tolist()}")
    if eigenvalues[0] < -PSD_TOLERANCE * scale:
        raise ValueError(f"{name} must be positive semidefinite, got eigenvalues {eigenvalues.tolist()}")
    return arr


def walk_covariance(drift: Any, n_phases: int) -> np.ndarray:
    """``Q = diag(drift^2)``, shape ``(n_phases, n_phases)``, of an env's ``drift`` (a number or one per phase,
    checked as the env checks it: :func:`~interferometer_gym.drift.check_drift`)."""
    return np.diag(check_drift("drift", drift, n_phases) ** 2)


def _trace_inverse(matrix: np.ndarray) -> float:
    """``Tr matrix^-1`` of a symmetric positive semidefinite matrix; ``inf`` where it is singular."""
    eigenvalues = np.linalg.eigvalsh(matrix)
    if not eigenvalues[0] > PSD_TOLERANCE * max(eigenvalues[-1], 0.0):
        return math.inf
    return float(np.sum(1.0 / eigenvalues))


def pcrb_recursion(fisher: Any, walk_cov: Any, n_probes: int, prior_information: Any = None) -> PCRBCurve:
    """The bound after each of ``n_probes`` probes of Fisher information ``fisher`` (``(k, k)``, or a number for
    one phase) with the walk's covariance ``walk_cov`` (``Q``, ``(k, k)``, per probe) between them, from
    ``J_0 = prior_information`` (``(k, k)``; None: ``0``, no prior information, so ``J_1 = F``; see
    :func:`box_information` for a uniform prior's stand-in).

    ``(J^-1 + Q)^-1`` is computed as ``(I + J Q)^-1 J``, which needs neither ``J`` nor ``Q`` invertible; a bound
    whose ``J_n`` is singular (``F`` singular and no prior information in some direction) is ``inf``."""
    fisher = check_information("fisher", fisher)
    k = fisher.shape[0]
    walk_cov = check_information("walk_cov", walk_cov, k)
    n_probes = check_positive_int("n_probes", n_probes)
    info = np.zeros((k, k)) if prior_information is None else check_information("prior_information",
                                                                               prior_information, k)
    identity = np.eye(k)
    matrices = np.empty((n_probes, k, k))
    for n in range(n_probes):
        info = np.linalg.solve(identity + info @ walk_cov, info) + fisher
        info = (info + info.T) / 2
        matrices[n] = info
    bound = np.array([_trace_inverse(m) for m in matrices])
    return PCRBCurve(bound=bound, predicted=bound + np.trace(walk_cov), information=matrices)


def scalar_steady_state(fisher: float, variance: float) -> float:
    """The steady-state information of one phase, ``J = (F + sqrt(F^2 + 4 F / q)) / 2``: the positive root of
    ``q J^2 - q F J - F = 0``, the fixed point ``J = (1 / J + q)^-1 + F``, for ``F > 0`` and ``q > 0``."""
    if not (fisher > 0 and variance > 0 and math.isfinite(fisher) and math.isfinite(variance)):
        raise ValueError(f"the closed form needs F > 0 and q > 0, both finite; got F = {fisher!r}, q = {variance!r}")
    return (fisher + math.sqrt(fisher * fisher + 4.0 * fisher / variance)) / 2.0


def scalar_recursion(fisher: float, variances: np.ndarray) -> np.ndarray:
    """The recursion of one phase over walks of varying variance (a lab's probes, irregular in time):
    ``J_1 = F``, ``J_{n+1} = 1 / (1 / J_n + q_n) + F`` for the variances ``q_n`` of the intervals between probes
    (``len(variances) + 1`` probes); the bound on the MSE at probe ``n`` is ``1 / J_n`` (no prior information)."""
    out = np.empty(len(variances) + 1)
    out[0] = fisher
    for n, step in enumerate(variances):
        out[n + 1] = 1.0 / (1.0 / out[n] + step) + fisher
    return out


def pcrb_steady_state(fisher: Any, walk_cov: Any) -> PCRBSteadyState:
    """The fixed point of :func:`pcrb_recursion` (it does not depend on ``J_0``), for ``F`` and ``Q`` positive
    definite: with a direction that does not drift (``Q`` singular) the bound falls to 0 forever, and with one
    that no probe measures (``F`` singular) it grows without end; neither has a steady state.

    One phase: the closed form (:func:`scalar_steady_state`). Several: the predicted covariance
    ``M = J^-1 + Q`` solves the discrete algebraic Riccati equation ``M = (M^-1 + F)^-1 + Q``
    (``scipy.linalg.solve_discrete_are`` with ``A = I``, ``B = F^(1/2)``, ``R = I``); the fixed point of ``J`` is
    checked on the result."""
    fisher = check_information("fisher", fisher, definite=True)
    k = fisher.shape[0]
    walk_cov = check_information("walk_cov", walk_cov, k)
    if not np.linalg.eigvalsh(walk_cov)[0] > PSD_TOLERANCE * np.abs(walk_cov).max():
        raise ValueError(f"walk_cov must be positive definite for a steady state (every phase drifts), got "
                         f"{walk_cov.tolist()}: where nothing drifts the bound keeps falling as 1/n; use "
                         f"pcrb_recursion")
    if k == 1:
        info = np.array([[scalar_steady_state(float(fisher[0, 0]), float(walk_cov[0, 0]))]])
    else:
        eigenvalues, vectors = np.linalg.eigh(fisher)
        root = (vectors * np.sqrt(eigenvalues)) @ vectors.T
        predicted_cov = scipy.linalg.solve_discrete_are(np.eye(k), root, walk_cov, np.eye(k))
        predicted_cov = (predicted_cov + predicted_cov.T) / 2
        info = np.linalg.inv(predicted_cov) + fisher
        info = (info + info.T) / 2
        step = np.linalg.solve(np.eye(k) + info @ walk_cov, info) + fisher
        if np.abs(step - info).max() > FIXED_POINT_TOLERANCE * np.abs(info).max():
            raise RuntimeError(f"the Riccati solution is no fixed point of the recursion (F = {fisher.tolist()}, "
                               f"Q = {walk_cov.tolist()}); iterate pcrb_recursion instead")
    bound = _trace_inverse(info)
    return PCRBSteadyState(bound=bound, predicted=bound + float(np.trace(walk_cov)), information=info)


def box_information(family: Family) -> np.ndarray:
    """``diag(12 / width^2)``: the information of a Gaussian prior with a uniform prior's variance on each axis of
    the family's box (on MZ's circle, ``pi^2 / 3``, the wrapped variance of the uniform). A uniform prior has no
    Fisher information (its density jumps at the edges); this is the usual stand-in for ``J_0``, which only
    shapes the first probes of the curve (the steady state does not depend on it)."""
    return np.diag(12.0 / (family.high - family.low) ** 2)


def _quantum_fisher(family: Family) -> np.ndarray:
    return check_quantum_fisher_information(family.ideal_model())


def qfi_steady_state(family: Family, drift: Any) -> PCRBSteadyState:
    """The task's bound in the steady state: :func:`pcrb_steady_state` with ``F`` the family's per-probe quantum
    Fisher information (its ideal model's, as ``Family.bound``) and ``Q = diag(drift^2)``."""
    return pcrb_steady_state(_quantum_fisher(family), walk_covariance(drift, family.n_phases))


def qfi_recursion(family: Family, drift: Any, n_probes: int) -> PCRBCurve:
    """The task's bound after each probe: :func:`pcrb_recursion` with the family's quantum Fisher information,
    ``Q = diag(drift^2)`` and ``J_0`` the box's (:func:`box_information`). ``drift = 0`` gives the static
    bound ``Tr (J_0 + n F)^-1``, which falls as ``Family.bound / n``."""
    return pcrb_recursion(_quantum_fisher(family), walk_covariance(drift, family.n_phases), n_probes,
                          box_information(family))
