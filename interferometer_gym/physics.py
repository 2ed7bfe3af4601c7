"""Pure, vectorised physics of the two interferometers (docs/design.md §3).

Every function takes device settings ``theta = phi + c`` of shape ``(..., k)`` (k phases) and is
free of state and randomness. Outcome probabilities come in the outcome order of docs/design.md §3.

- :class:`MachZehnder`: one phase, outcomes ``d in {0, 1}``, ``P(0|theta) = (1 + V cos theta) / 2``.
- :class:`FourArmInterferometer`: three phases, two photons in modes 2 and 3, ten outcomes
  (unordered output pairs ``k <= m`` in lexicographic order).

A user's model subclasses :class:`InterferometerModel`; what its methods return is checked where it enters the
package (:func:`check_model_probabilities`, :func:`check_model_gradients`, :func:`check_model_likelihood`,
:func:`check_model_fisher`, :func:`check_quantum_fisher_information`; docs/design.md §9), with a ``ValueError``
naming the class and method.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from functools import cached_property
from typing import Any

import numpy as np

__all__ = [
    "FOURARM_OUTCOME_PAIRS",
    "PROBABILITY_NEGATIVE_TOLERANCE",
    "PROBABILITY_SUM_TOLERANCE",
    "QFI_RCOND",
    "QFI_SYMMETRY_TOLERANCE",
    "FourArmInterferometer",
    "InterferometerModel",
    "MachZehnder",
    "balanced_quarter",
    "check_model_fisher",
    "check_model_gradients",
    "check_model_likelihood",
    "check_model_probabilities",
    "check_quantum_fisher_information",
    "first_bad_row",
    "fisher_from_gradients",
    "fourarm_unitary",
    "model_output_array",
]

#: Outcomes with ``P_d <= FISHER_EPS`` are left out of the classical Fisher information (their contribution
#: vanishes in the limit for these smooth models).
FISHER_EPS = 1e-12

#: A model's quantum Fisher information must be symmetric within this fraction of its largest entry...
QFI_SYMMETRY_TOLERANCE = 1e-9
#: ... and positive definite: its smallest eigenvalue above this fraction of its largest (else it is singular to
#: rounding, and the bound ``Tr F_Q^-1`` is infinite or meaningless).
QFI_RCOND = 1e-12

#: Output mode pairs ``(k, l)``, ``k <= l``, in outcome order ``d = 0..9``.
FOURARM_OUTCOME_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (k, m) for k in range(4) for m in range(k, 4)
)
#: Mode pairs ``(j, j')``, ``j <= j'``, of the ten phasor products ``e_j e_j'`` (``e_0 = 1``).
FOURARM_PHASOR_PAIRS: tuple[tuple[int, int], ...] = FOURARM_OUTCOME_PAIRS
_PAIR_FIRST, _PAIR_SECOND = (np.array(modes) for modes in zip(*FOURARM_PHASOR_PAIRS, strict=True))


def as_settings(theta: np.ndarray, n_phases: int, name: str = "theta") -> np.ndarray:
    """Return ``theta`` as a float array of shape ``(..., n_phases)``, or raise ``ValueError``."""
    theta = np.asarray(theta, dtype=float)
    if theta.ndim == 0 or theta.shape[-1] != n_phases:
        raise ValueError(
            f"{name} must have shape (..., {n_phases}) (one value per phase), got shape {theta.shape}"
        )
    if not np.isfinite(theta).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return theta


#: A user model's outcome probabilities must sum to 1 within this (absolute) tolerance at every setting...
PROBABILITY_SUM_TOLERANCE = 1e-6
#: ... and be at least ``-PROBABILITY_NEGATIVE_TOLERANCE``: rounding just below 0, which is read as 0.
PROBABILITY_NEGATIVE_TOLERANCE = 1e-12


def first_bad_row(probs: np.ndarray, sum_tolerance: float, negative_tolerance: float) -> int:
    """The first row of ``probs`` (``(R, D)``) with a value below ``-negative_tolerance`` (or NaN) or a sum off 1 by
    more than ``sum_tolerance`` (or not finite); -1 when every row is good, -2 when every row is good but some value
    lies below 0 (within the tolerance)."""
    with np.errstate(over="ignore"):  # huge finite values sum to inf, which is read as "not 1"
        sums = probs.sum(axis=1)
    good = (probs >= -negative_tolerance).all(axis=1) & (np.abs(sums - 1.0) <= sum_tolerance)
    if not good.all():
        return int(np.argmin(good))
    return -2 if (probs < 0.0).any() else -1


def model_output_array(method: str, value: object) -> np.ndarray:
    """What a model's method ``method`` (``"MyModel.probabilities"``) returned, as a float64 array of real numbers.

    ``None``, ragged nesting, bools, complex numbers, strings and objects raise ``ValueError`` naming ``method``
    (a model's numbers are checked where they enter: docs/design.md §9).
    """
    if value is None:
        raise ValueError(f"{method} returned None; it must return an array of numbers")
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError) as err:
        raise ValueError(f"{method} returned {type(value).__name__} that is not a rectangular array of numbers "
                         f"({err})") from None
    if arr.dtype.kind not in "iuf":
        kinds = {"b": "bools", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "objects"}
        raise ValueError(f"{method} must return real numbers, got {kinds.get(arr.dtype.kind, arr.dtype)} "
                         f"(dtype {arr.dtype})")
    return arr.astype(np.float64, copy=False)


def _setting_text(theta: np.ndarray, row: int, n_rows: int) -> str:
    setting = np.reshape(theta, (-1, np.shape(theta)[-1]))[row] if np.ndim(theta) else theta
    where = f" (setting {row} of {n_rows})" if n_rows > 1 else ""
    return f"theta = {np.asarray(setting).tolist()}{where}"


def check_model_probabilities(model: InterferometerModel, probs: Any, theta: np.ndarray, method: str = "probabilities",
                              find_bad_row: Callable[[np.ndarray, float, float], int] | None = None) -> np.ndarray:
    """What ``model.probabilities(theta)`` returned, checked where it enters the package: real numbers of shape
    ``theta.shape[:-1] + (n_outcomes,)``, finite, at least ``-PROBABILITY_NEGATIVE_TOLERANCE`` (values below 0
    are then read as 0) and summing to 1 within :data:`PROBABILITY_SUM_TOLERANCE` at every setting; else
    ``ValueError`` naming the class and method and the first bad setting. Returns a float64 array.

    ``find_bad_row(rows (R, D), sum_tolerance, negative_tolerance)`` finds the first bad row (-1: none, -2: none
    but some value below 0), :func:`first_bad_row` by default; ``likelihoods.check_model_probabilities`` passes
    a compiled one (the env's hot path).
    """
    name = f"{type(model).__name__}.{method}"
    if type(probs) is not np.ndarray or probs.dtype != np.float64:
        probs = model_output_array(name, probs)
    shape = (*np.shape(theta)[:-1], model.n_outcomes)
    if probs.shape != shape:
        raise ValueError(f"{name} returned shape {probs.shape} for settings theta of shape {np.shape(theta)}; it must "
                         f"return shape (..., n_outcomes) = {shape}")
    if probs.size == 0:
        return probs
    flat = probs.reshape(-1, model.n_outcomes)
    row = (find_bad_row or first_bad_row)(flat, PROBABILITY_SUM_TOLERANCE, PROBABILITY_NEGATIVE_TOLERANCE)
    if row == -2:
        return np.maximum(probs, 0.0)
    if row >= 0:
        values, where = flat[row], _setting_text(theta, row, flat.shape[0])
        if not np.isfinite(values).all():
            problem = "NaN or infinite values"
        elif values.min() < -PROBABILITY_NEGATIVE_TOLERANCE:
            problem = f"a negative probability ({values.min():.6g})"
        else:
            with np.errstate(over="ignore"):  # huge finite values sum to inf: said as such
                total = values.sum()
            problem = f"probabilities summing to {total:.12g}, not 1 (tolerance {PROBABILITY_SUM_TOLERANCE:g})"
        raise ValueError(f"{name} returned {problem} at {where}: {values.tolist()}; outcome probabilities must be "
                         f"finite, >= 0 and sum to 1 at every setting")
    return probs


def check_model_likelihood(model: InterferometerModel, values: Any, theta: np.ndarray) -> np.ndarray:
    """What a model's own ``likelihood(theta, outcomes)`` returned: real, shape ``theta.shape[:-1]``, finite and in
    ``[0, 1]`` (within the tolerances of :func:`check_model_probabilities`); else ``ValueError`` naming it."""
    name = f"{type(model).__name__}.likelihood"
    values = model_output_array(name, values)
    shape = np.shape(theta)[:-1]
    if values.shape != shape:
        raise ValueError(f"{name} returned shape {values.shape} for settings theta of shape {np.shape(theta)}; it "
                         f"must return shape {shape} (one probability per setting)")
    low, high = -PROBABILITY_NEGATIVE_TOLERANCE, 1.0 + PROBABILITY_SUM_TOLERANCE
    bad = ~((values >= low) & (values <= high))  # NaN is bad
    if bad.any():
        row = int(np.argmax(bad.ravel()))
        where = _setting_text(theta, row, values.size)
        raise ValueError(f"{name} returned {float(values.ravel()[row])!r} at {where}; a likelihood must be a finite "
                         f"probability in [0, 1]")
    return np.maximum(values, 0.0) if values.size and values.min() < 0 else values


def check_model_gradients(model: InterferometerModel, grads: Any, theta: np.ndarray) -> np.ndarray:
    """What ``model.probability_gradients(theta)`` returned: real, shape ``theta.shape[:-1] + (n_outcomes,
    n_phases)``, finite; else ``ValueError`` naming the method."""
    name = f"{type(model).__name__}.probability_gradients"
    grads = model_output_array(name, grads)
    shape = (*np.shape(theta)[:-1], model.n_outcomes, model.n_phases)
    if grads.shape != shape:
        raise ValueError(f"{name} returned shape {grads.shape} for settings theta of shape {np.shape(theta)}; it must "
                         f"return shape (..., n_outcomes, n_phases) = {shape}")
    if not np.isfinite(grads).all():
        row = int(np.argmax(~np.isfinite(grads.reshape(-1, model.n_outcomes * model.n_phases)).all(axis=1)))
        raise ValueError(f"{name} returned NaN or infinite values at "
                         f"{_setting_text(theta, row, grads.size // (model.n_outcomes * model.n_phases))}")
    return grads


def check_model_fisher(model: InterferometerModel, fisher: Any, theta: np.ndarray) -> np.ndarray:
    """What a model's own ``fisher_information(theta)`` returned: real, shape ``theta.shape[:-1] + (k, k)``,
    finite; else ``ValueError`` naming the method."""
    name = f"{type(model).__name__}.fisher_information"
    fisher = model_output_array(name, fisher)
    k = model.n_phases
    shape = (*np.shape(theta)[:-1], k, k)
    if fisher.shape != shape:
        raise ValueError(f"{name} returned shape {fisher.shape} for settings theta of shape {np.shape(theta)}; it must "
                         f"return shape (..., n_phases, n_phases) = {shape}")
    if not np.isfinite(fisher).all():
        raise ValueError(f"{name} returned NaN or infinite values")
    return fisher



def check_quantum_fisher_information(model: InterferometerModel) -> np.ndarray:
    """``model.quantum_fisher_information()``, checked: real, shape ``(k, k)``, finite, symmetric (within
    :data:`QFI_SYMMETRY_TOLERANCE` of its largest entry) and positive definite (smallest eigenvalue above
    :data:`QFI_RCOND` times the largest); else ``ValueError`` naming the method."""
    method = f"{type(model).__name__}.quantum_fisher_information"
    qfi = model_output_array(method, model.quantum_fisher_information())
    k = model.n_phases
    if qfi.shape != (k, k):
        raise ValueError(f"{method} returned shape {qfi.shape}; a model with n_phases = {k} needs shape ({k}, {k})")
    if not np.isfinite(qfi).all():
        raise ValueError(f"{method} returned NaN or infinite values: {qfi.tolist()}")
    if np.abs(qfi - qfi.T).max() > QFI_SYMMETRY_TOLERANCE * np.abs(qfi).max():
        raise ValueError(f"{method} returned a matrix that is not symmetric: {qfi.tolist()}")
    eigenvalues = np.linalg.eigvalsh(qfi)
    if not eigenvalues[0] > QFI_RCOND * eigenvalues[-1]:
        raise ValueError(f"{method} returned a matrix that is not positive definite (eigenvalues "
                         f"{eigenvalues.tolist()}): singular, or negative in some direction, so some combination "
                         f"of the phases carries no information and the bound Tr F_Q^-1 is not finite")
    return qfi


def fisher_from_gradients(probs: np.ndarray, grads: np.ndarray, eps: float = FISHER_EPS) -> np.ndarray:
    """``F_mn = sum_d dP_d/dtheta_m dP_d/dtheta_n / P_d`` from ``probs`` ``(..., D)`` and ``grads`` ``(..., D, k)``;
    outcomes with ``P_d <= eps`` are left out."""
    inv = np.where(probs > eps, 1.0 / np.maximum(probs, eps), 0.0)
    return np.einsum("...dm,...dn,...d->...mn", grads, grads, inv)


class InterferometerModel(ABC):
    """Base of every physical model: outcome probabilities, and optionally gradients and the QFI.

    A subclass sets the class attributes ``name``, ``n_phases``, ``n_outcomes`` and ``outcome_labels``
    (one per outcome) and implements :meth:`probabilities`. Implementing :meth:`probability_gradients`
    as well gives the classical Fisher information (Fisher-greedy agents); implementing
    :meth:`quantum_fisher_information` gives the bound ``Tr F_Q^-1`` (:meth:`qcrb`, ``env.bound`` and
    the evaluation metrics). :meth:`implements` says which of the optional methods a model has.
    """

    name: str
    n_phases: int
    n_outcomes: int
    outcome_labels: tuple[str, ...]

    @abstractmethod
    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        """Outcome probabilities ``P(d | theta)``, shape ``(..., n_outcomes)``."""

    def probability_gradients(self, theta: np.ndarray) -> np.ndarray:
        """Analytic ``dP(d | theta) / dtheta_m``, shape ``(..., n_outcomes, n_phases)`` (optional)."""
        raise NotImplementedError(f"{type(self).__name__} does not implement probability_gradients(), so it has no "
                                  f"classical Fisher information (needed e.g. by Fisher-greedy feedback)")

    def quantum_fisher_information(self) -> np.ndarray:
        """Quantum Fisher information matrix of one probe, shape ``(n_phases, n_phases)`` (optional)."""
        raise NotImplementedError(f"{type(self).__name__} does not implement quantum_fisher_information(), so it "
                                  f"has no bound Tr F_Q^-1")

    def implements(self, method: str) -> bool:
        """Whether the model overrides the optional ``method`` (``"probability_gradients"`` or
        ``"quantum_fisher_information"``)."""
        if method not in ("probability_gradients", "quantum_fisher_information"):
            raise ValueError(f"{method!r} is not an optional method of InterferometerModel")
        return getattr(type(self), method) is not getattr(InterferometerModel, method)

    def likelihood(self, theta: np.ndarray, outcome: np.ndarray) -> np.ndarray:
        """``P(outcome | theta)`` for one outcome per batch row.

        ``theta`` has shape ``(..., k)``; ``outcome`` is an integer array broadcastable to
        ``theta.shape[:-1]``. Returns an array of the broadcast shape.
        """
        probs = self.probabilities(theta)
        outcome = self.check_outcomes(outcome)
        outcome = np.broadcast_to(outcome, probs.shape[:-1])
        return np.take_along_axis(probs, outcome[..., None], axis=-1)[..., 0]

    def check_outcomes(self, outcome: np.ndarray) -> np.ndarray:
        """Return ``outcome`` as an integer array, or raise ``ValueError`` naming the problem."""
        arr = np.asarray(outcome)
        if arr.dtype.kind not in "iu":
            if arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr)):
                arr = arr.astype(np.int64)
            else:
                raise ValueError(f"outcomes must be integers in 0..{self.n_outcomes - 1}, got {outcome!r}")
        if np.any(arr < 0) or np.any(arr >= self.n_outcomes):
            raise ValueError(f"outcomes must lie in 0..{self.n_outcomes - 1}, got {outcome!r}")
        return arr.astype(np.int64)

    def fisher_information(self, theta: np.ndarray, eps: float = FISHER_EPS) -> np.ndarray:
        """Classical Fisher information ``F_C(theta)`` of one probe, shape ``(..., k, k)``.

        ``F_mn = sum_d dP_d/dtheta_m dP_d/dtheta_n / P_d``; outcomes with ``P_d <= eps`` are left out
        (:data:`FISHER_EPS`). The compiled four-arm version is ``ModelLikelihood.fisher_information``.
        """
        return fisher_from_gradients(self.probabilities(theta), self.probability_gradients(theta), eps)

    def qcrb(self) -> float:
        """Quantum Cramér-Rao bound per probe: ``Tr F_Q^-1`` (the bound on the summed variances is this / N).

        The matrix is checked first (:func:`check_quantum_fisher_information`): a wrong shape, NaN, an asymmetric
        or a singular matrix raises ``ValueError`` naming ``quantum_fisher_information``.
        """
        return float(np.trace(np.linalg.inv(check_quantum_fisher_information(self))))

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class MachZehnder(InterferometerModel):
    """Mach-Zehnder interferometer with visibility ``V``: ``P(0|theta) = (1 + V cos theta) / 2``.

    The single-photon probe has quantum Fisher information 1 (shot-noise limit ``1/N``); for
    ``V = 1`` the classical Fisher information is 1 at every ``theta``.
    """

    name = "MZ"
    n_phases = 1
    n_outcomes = 2
    outcome_labels = ("0", "1")

    def __init__(self, visibility: float = 1.0):
        visibility = float(visibility)
        if not 0.0 <= visibility <= 1.0 or not np.isfinite(visibility):
            raise ValueError(f"visibility must lie in [0, 1], got {visibility}")
        self.visibility = visibility

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        theta = as_settings(theta, 1)[..., 0]
        p0 = 0.5 * (1.0 + self.visibility * np.cos(theta))
        return np.stack([p0, 1.0 - p0], axis=-1)

    def probability_gradients(self, theta: np.ndarray) -> np.ndarray:
        theta = as_settings(theta, 1)[..., 0]
        dp0 = -0.5 * self.visibility * np.sin(theta)
        return np.stack([dp0, -dp0], axis=-1)[..., None]

    def fisher_information(self, theta: np.ndarray, eps: float = FISHER_EPS) -> np.ndarray:
        # Closed form V^2 sin^2 / (1 - V^2 cos^2); at V = 1 and sin = 0 it is 0/0 with limit 1.
        theta = as_settings(theta, 1)[..., 0]
        v2 = self.visibility**2
        num = v2 * np.sin(theta) ** 2
        den = 1.0 - v2 * np.cos(theta) ** 2
        safe = den > eps
        fisher = np.where(safe, num / np.where(safe, den, 1.0), v2)
        return fisher[..., None, None]

    def quantum_fisher_information(self) -> np.ndarray:
        return np.ones((1, 1))

    def __repr__(self) -> str:
        return f"MachZehnder(visibility={self.visibility})"


def balanced_quarter() -> np.ndarray:
    """The ideal 4x4 balanced splitter ``Q = B (x) B``, ``B = [[1, i], [i, 1]] / sqrt(2)``."""
    b = np.array([[1.0, 1.0j], [1.0j, 1.0]]) / np.sqrt(2.0)
    return np.kron(b, b)


def fourarm_unitary(theta: np.ndarray) -> np.ndarray:
    """``U(theta) = Q diag(exp(i (0, theta_1, theta_2, theta_3))) Q``, shape ``(..., 4, 4)``."""
    theta = as_settings(theta, 3)
    phases = np.concatenate([np.zeros((*theta.shape[:-1], 1)), theta], axis=-1)
    q = balanced_quarter()
    return np.einsum("kj,...j,jm->...km", q, np.exp(1j * phases), q)


class FourArmInterferometer(InterferometerModel):
    """Ideal four-arm interferometer seeded with two indistinguishable photons in modes 2 and 3.

    ``P(k, m | theta) = |U[k,2] U[m,3] + U[k,3] U[m,2]|^2 / (1 + [k == m])``. The amplitude is a fixed
    linear combination of the ten phasor products ``e_j e_j'`` (``e_0 = 1``, ``e_j = exp(i theta_j)``):
    ``A_d = sum_p C[d, p] E_p`` with ``C`` in :attr:`amplitude_coefficients` (the factor
    ``1 / sqrt(1 + [k == m])`` folded in), so an outcome costs three phasors and a few flops.

    ``F_C(theta)`` is singular on the surface ``theta_3 = theta_1 + theta_2``, which holds ``theta = 0``
    where ``Tr F_C^-1`` approaches the QCRB 2.5: the best probes sit just off that surface.
    """

    name = "FourArm"
    n_phases = 3
    n_outcomes = 10
    outcome_labels = tuple(f"({k},{m})" for k, m in FOURARM_OUTCOME_PAIRS)

    @cached_property
    def amplitude_coefficients(self) -> np.ndarray:
        """``C[d, p]``, complex, shape ``(10, 10)``: outcome ``d``, phasor pair ``p``."""
        q = balanced_quarter()
        coef = np.zeros((10, 10), dtype=complex)
        for d, (k, m) in enumerate(FOURARM_OUTCOME_PAIRS):
            for p, (j, jp) in enumerate(FOURARM_PHASOR_PAIRS):
                terms = [(j, jp)] if j == jp else [(j, jp), (jp, j)]
                for a, b in terms:
                    coef[d, p] += q[k, a] * q[a, 2] * q[m, b] * q[b, 3]
                    coef[d, p] += q[k, a] * q[a, 3] * q[m, b] * q[b, 2]
            coef[d] /= np.sqrt(2.0) if k == m else 1.0
        return coef

    @cached_property
    def phasor_pair_counts(self) -> np.ndarray:
        """``n[p, m]``: how often phase ``m`` (1..3) appears in pair ``p`` (``dE_p/dtheta_m = i n E_p``)."""
        counts = np.zeros((10, 3))
        for p, pair in enumerate(FOURARM_PHASOR_PAIRS):
            for j in pair:
                if j > 0:
                    counts[p, j - 1] += 1
        return counts

    def _phasor_products(self, theta: np.ndarray) -> np.ndarray:
        theta = as_settings(theta, 3)
        e = np.concatenate([np.ones((*theta.shape[:-1], 1)), np.exp(1j * theta)], axis=-1)
        # one gather per factor instead of ten slices: the same products, less overhead per call
        return e[..., _PAIR_FIRST] * e[..., _PAIR_SECOND]

    def amplitudes(self, theta: np.ndarray) -> np.ndarray:
        """Complex outcome amplitudes ``A_d(theta)`` with ``P_d = |A_d|^2``, shape ``(..., 10)``."""
        return self._phasor_products(theta) @ self.amplitude_coefficients.T

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        amp = self.amplitudes(theta)
        return amp.real**2 + amp.imag**2

    def probability_gradients(self, theta: np.ndarray) -> np.ndarray:
        prods = self._phasor_products(theta)
        amp = prods @ self.amplitude_coefficients.T
        # dA_d/dtheta_m = i sum_p C[d,p] n[p,m] E_p
        damp = 1j * np.einsum("dp,pm,...p->...dm", self.amplitude_coefficients, self.phasor_pair_counts, prods)
        return 2.0 * np.real(np.conj(amp)[..., None] * damp)

    def probe_state(self) -> np.ndarray:
        """Two-photon probe after the first quarter in the Fock basis ``|j j'>``, ``j <= j'`` (10 amplitudes)."""
        q = balanced_quarter()
        state = np.array(
            [
                (q[j, 2] * q[jp, 3] + q[jp, 2] * q[j, 3]) if j != jp else np.sqrt(2.0) * q[j, 2] * q[j, 3]
                for j, jp in FOURARM_PHASOR_PAIRS
            ]
        )
        return state

    def quantum_fisher_information(self) -> np.ndarray:
        # Pure state, commuting generators n_1..n_3: F_Q = 4 Cov(n_a, n_b).
        state = self.probe_state()
        pops = np.abs(state) ** 2
        occupation = np.array(
            [[sum(1 for j in pair if j == mode) for mode in (1, 2, 3)] for pair in FOURARM_PHASOR_PAIRS], float
        )
        mean = pops @ occupation
        second = np.einsum("s,sa,sb->ab", pops, occupation, occupation)
        return 4.0 * (second - np.outer(mean, mean))
