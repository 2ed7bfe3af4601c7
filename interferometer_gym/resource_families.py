"""Resource families: tasks where each probe also chooses how much resource it spends (docs/design.md §17).

A *resource model* gives ``P(d | phi, r, c)``: the outcome probabilities of one probe that spends the resource ``r``
(passes of a photon through the phase, or a qubit's evolution time) at control phase ``c``. Its phase multiplier
``r`` sets how fast the fringe turns with the parameter (``k phi`` or ``omega t``), which is what makes Heisenberg
scaling possible and aliasing the danger. :data:`RESOURCE_FAMILY_SPECS` is the family table of these tasks, one
:class:`ResourceFamilySpec` per family, read by the env, its exact grid posterior, the agents and the evaluator.

The limits are computed here, never typed in (:func:`heisenberg_limit`, :func:`standard_quantum_limit` and a
model's :meth:`ResourceModel.fisher_rate`, the best Fisher information per unit resource, whose inverse is the
asymptotic bound with loss or dephasing).

This module imports only NumPy, SciPy and the package's leaves (``validation``, ``circular``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from .circular import TWO_PI

__all__ = ["DECAYS", "RAMSEY_PRESETS", "RESOURCES", "RESOURCE_FAMILY_SPECS", "MultiPassModel", "RamseyModel",
           "ResourceFamilySpec", "ResourceModel", "heisenberg_limit", "resource_family_spec",
           "standard_quantum_limit"]

#: The resources a probe can spend: a photon's passes through the phase, a qubit's evolution time (plus the
#: per-shot overhead), or one shot whatever its time.
RESOURCES = ("passes", "time", "shots")
#: The dephasing laws of a Ramsey qubit, by name: the exponent ``beta`` of ``exp(-(t / T2)^beta)``.
DECAYS = {"exponential": 1.0, "gaussian": 2.0}


def heisenberg_limit(total_resource: Any) -> np.ndarray:
    """The pi-corrected Heisenberg limit on the RMSE, ``pi / N_total`` (Gorecki, Demkowicz-Dobrzanski, Wiseman,
    Berry, PRL 124, 030501 (2020)): the least error of a phase on the full circle after ``N_total`` passes (or a
    frequency after a total evolution time ``N_total``), asymptotically, with no loss and no dephasing."""
    return math.pi / np.asarray(total_resource, dtype=np.float64)


def standard_quantum_limit(total_resource: Any) -> np.ndarray:
    """The standard quantum limit on the RMSE, ``1 / sqrt(N_total)``: ``N_total`` independent single passes."""
    return 1.0 / np.sqrt(np.asarray(total_resource, dtype=np.float64))


class ResourceModel(ABC):
    """``P(d | phi, r, c)`` of a probe spending resource ``r`` at control phase ``c`` (docs/design.md §17).

    ``outcome_labels`` name the outcomes; ``lost`` is the index of the outcome that carries no information about
    the parameter (a lost photon), or None. :meth:`visibility_of` is the fringe visibility at resource ``r``
    (dephasing, loss): ``P(d | x) = a_d(r) + b_d(r) cos x`` with ``x = r phi + c``.
    """

    outcome_labels: tuple[str, ...]
    lost: int | None = None

    @property
    def n_outcomes(self) -> int:
        return len(self.outcome_labels)

    @abstractmethod
    def fringe(self, r: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(a, b)`` of shape ``r.shape + (n_outcomes,)``: ``P(d | phi, r, c) = a_d + b_d cos(r phi + c)``."""

    def probabilities(self, phi: Any, r: Any, c: Any) -> np.ndarray:
        """``P(d | phi, r, c)`` for broadcast ``phi``, ``r``, ``c``; shape ``broadcast + (n_outcomes,)``."""
        phi, r, c = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (phi, r, c)))
        a, b = self.fringe(r)
        return a + b * np.cos(r * phi + c)[..., None]

    def fisher_information(self, phi: Any, r: Any, c: Any) -> np.ndarray:
        """The classical Fisher information about the parameter of one probe, ``sum_d (dP_d/dphi)^2 / P_d``."""
        phi, r, c = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (phi, r, c)))
        a, b = self.fringe(r)
        x = (r * phi + c)[..., None]
        p = a + b * np.cos(x)
        dp = -b * r[..., None] * np.sin(x)
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = np.where(p > 0, dp * dp / np.where(p > 0, p, 1.0), 0.0)
        return terms.sum(axis=-1)

    def best_fisher(self, r: Any) -> np.ndarray:
        """The most Fisher information a probe at resource ``r`` gives, over the control phase: ``r^2 V(r)^2 s(r)``
        with the survival ``s`` and the fringe visibility ``V`` (at ``cos x = 0``)."""
        r = np.asarray(r, dtype=np.float64)
        a, b = self.fringe(r)
        informative = np.ones(self.n_outcomes, dtype=bool)
        if self.lost is not None:
            informative[self.lost] = False
        # at cos x = 0 every informative P_d = a_d, and (dP_d/dphi)^2 = b_d^2 r^2
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = np.where(a > 0, b * b / np.where(a > 0, a, 1.0), 0.0)
        return r * r * terms[..., informative].sum(axis=-1)


@dataclass(frozen=True)
class MultiPassModel(ResourceModel):
    """A photon sent ``k`` times through the phase (Higgins et al., Nature 450, 393 (2007)) with control ``c``:
    ``P(0) = T^k (1 + V cos(k phi + c)) / 2``, ``P(1) = T^k (1 - V cos(k phi + c)) / 2`` and the photon lost with
    ``P(lost) = 1 - T^k`` (``T`` = ``transmission`` per pass, ``V`` = ``visibility``)."""

    visibility: float = 1.0
    transmission: float = 1.0

    outcome_labels = ("0", "1", "lost")
    lost = 2

    def fringe(self, r: Any) -> tuple[np.ndarray, np.ndarray]:
        r = np.asarray(r, dtype=np.float64)
        survive = self.transmission ** r
        half = 0.5 * survive[..., None]
        a = np.concatenate([half, half, (1.0 - survive)[..., None]], axis=-1)
        b = np.concatenate([half * self.visibility, -half * self.visibility, np.zeros_like(half)], axis=-1)
        return a, b


@dataclass(frozen=True)
class RamseyModel(ResourceModel):
    """A Ramsey sequence of a dephasing qubit: ``P(0 | omega, t, c) = (1 + exp(-(t / T2)^beta) cos(omega t + c)) / 2``
    (``beta`` from :data:`DECAYS`; ``T2 = inf``: no dephasing)."""

    T2: float = math.inf
    decay: str = "exponential"

    outcome_labels = ("0", "1")

    def fringe(self, r: Any) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(r, dtype=np.float64)
        contrast = np.ones_like(t) if math.isinf(self.T2) else np.exp(-((t / self.T2) ** DECAYS[self.decay]))
        a = np.full((*t.shape, 2), 0.5)
        b = np.stack([0.5 * contrast, -0.5 * contrast], axis=-1)
        return a, b


def fisher_rate(model: ResourceModel, cost: Any, r_min: float, r_max: float, integer: bool) -> tuple[float, float]:
    """The best Fisher information per unit resource, ``max_r best_fisher(r) / cost(r)`` over ``[r_min, r_max]``
    (integers there if ``integer``), and the ``r`` that reaches it. ``1 / (N_total rate)`` is the asymptotic bound on
    the variance after spending ``N_total`` (the Cramer-Rao bound of the best repeated probe).

    ``cost(r)`` gives each probe's resource. Integers are searched exhaustively; a continuous ``r`` by a log-spaced
    scan refined by bounded Brent minimisation (the rate is unimodal in ``r`` for the shipped models).
    """
    def rate(r: Any) -> np.ndarray:
        return model.best_fisher(r) / cost(np.asarray(r, dtype=np.float64))

    if integer:
        rs = np.arange(int(r_min), int(r_max) + 1, dtype=np.float64)
        values = rate(rs)
        best = int(np.argmax(values))
        return float(values[best]), float(rs[best])
    rs = np.geomspace(r_min, r_max, 2001)
    values = rate(rs)
    best = int(np.argmax(values))
    lo, hi = rs[max(best - 1, 0)], rs[min(best + 1, rs.size - 1)]
    found = minimize_scalar(lambda r: -float(rate(r)), bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-12 * hi})
    if -found.fun > values[best]:
        return float(-found.fun), float(found.x)
    return float(values[best]), float(rs[best])


@dataclass(frozen=True)
class ResourceFamilySpec:
    """The family-table record of a resource task (docs/design.md §17).

    ``low``/``high``: the parameter's prior box (uniform); ``circular``: the box is one period of the phase, so the
    estimate is the circular mean and the loss the wrapped squared error (docs/design.md §16); ``resources``: the
    resources a probe can spend in this family (its default first); ``integer``: the resource is counted in whole
    units (passes). ``multiplier_name`` is what the action's first coordinate sets (``"passes"``, ``"time"``).
    """

    name: str
    model_class: type
    low: float
    high: float
    circular: bool
    resources: tuple[str, ...]
    integer: bool
    multiplier_name: str
    default_budget: float

    @property
    def env_id(self) -> str:
        return f"{self.name}-v0"


#: The resource families. MultiPassMZ: a phase on the full circle, probed by photons that pass it k times;
#: Ramsey: a qubit's frequency omega in [0, 1) (kwarg ``omega_range``), probed by evolution times t.
RESOURCE_FAMILY_SPECS: dict[str, ResourceFamilySpec] = {
    spec.name: spec
    for spec in (
        ResourceFamilySpec("MultiPassMZ", MultiPassModel, 0.0, TWO_PI, True, ("passes",), True, "passes", 1024),
        ResourceFamilySpec("Ramsey", RamseyModel, 0.0, 1.0, False, ("time", "shots"), False, "time", 1024.0),
    )
}

#: The Ramsey protocol presets of the NV-centre examples of qsensoropt (arXiv:2312.16985, examples/nv_center_dc.py)
#: and Fiderer, Schuff, Braun (PRX Quantum 2, 020303 (2021)), so that numbers compare with theirs: ``1/T2`` in
#: {0, 0.01, 0.1} and a budget of 24 / 128 / 512 shots or a total evolution time of 128 / 1024 / 2560.
RAMSEY_PRESETS: dict[str, dict[str, Any]] = {
    f"{resource}-{budget:g}-invT2-{inv:g}": {"resource": resource, "budget": float(budget),
                                            "T2": math.inf if inv == 0 else 1.0 / inv}
    for resource, budgets in (("shots", (24, 128, 512)), ("time", (128, 1024, 2560)))
    for budget in budgets for inv in (0.0, 0.01, 0.1)
}


def resource_family_spec(name: str) -> ResourceFamilySpec:
    """The table record of resource family ``name``, or ``ValueError`` listing them."""
    if name not in RESOURCE_FAMILY_SPECS:
        raise ValueError(f"unknown resource family {name!r}; valid: {sorted(RESOURCE_FAMILY_SPECS)}")
    return RESOURCE_FAMILY_SPECS[name]
