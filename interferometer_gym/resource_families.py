"""Resource families: tasks where each probe also chooses how much resource it spends (docs/design.md §17).

A *resource model* gives ``P(d | phi, r, c)``: the outcome probabilities of one probe that spends the resource ``r``
(passes of a photon through the phase, or a qubit's evolution time) at control phase ``c``. Its phase multiplier
``r`` sets how fast the fringe turns with the parameter (``k phi`` or ``omega t``), which is what makes Heisenberg
scaling possible and aliasing the danger. :data:`RESOURCE_FAMILY_SPECS` is the family table of these tasks, one
:class:`ResourceFamilySpec` per family, read by the env, its exact grid posterior, the agents and the evaluator.

The limits are computed here, never typed in (:func:`heisenberg_limit`, :func:`standard_quantum_limit` and
:func:`fisher_rate` of a model, the best Fisher information per unit resource, whose inverse is the
asymptotic bound with loss or dephasing).

A user's own device is a subclass of :class:`ResourceModel` (:func:`check_resource_model` checks what it declares,
:func:`checked_fringe` what its :meth:`~ResourceModel.fringe` returns, wherever its numbers enter).

This module imports only NumPy, SciPy and the package's leaves (``validation``, ``circular``, ``physics``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from .circular import TWO_PI
from .physics import PROBABILITY_NEGATIVE_TOLERANCE, PROBABILITY_SUM_TOLERANCE
from .validation import check_bool, check_float, check_int, check_labels

__all__ = ["DECAYS", "RAMSEY_PRESETS", "RESOURCES", "RESOURCE_FAMILY_SPECS", "MultiPassModel", "RamseyModel",
           "ResourceFamilySpec", "ResourceModel", "check_resource_model", "checked_fringe", "heisenberg_limit",
           "is_shipped", "resource_family_spec", "standard_quantum_limit"]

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
    """``P(d | phi, r, c)`` of a probe spending resource ``r`` at control phase ``c`` (docs/design.md §17): subclass
    it to make your own device an env (``gymnasium.make("interferometer_gym:Interferometer-v1", model=...)``).

    A model implements :meth:`fringe` and declares, as class attributes (or instance attributes or properties where
    they depend on its settings; :func:`check_resource_model` checks them):

    - ``outcome_labels``: one distinct non-empty name per outcome, at least two;
    - ``lost``: the index of the outcome that carries no information about the parameter (a lost photon), or None;
    - ``resources``: what a budget may count, its default first, from :data:`RESOURCES`: ``"passes"`` (each probe
      costs its multiplier, a whole number), ``"time"`` (its multiplier plus the env's ``overhead``; a real
      multiplier) or ``"shots"`` (1 whatever its multiplier);
    - ``integer``: the multiplier is a whole number (rounded from the action);
    - ``circular``: the parameter is a phase on the circle ``[low, low + 2 pi)`` (its exact posterior is the Fourier
      series, its estimate the circular mean; it needs whole multipliers and a ``"passes"`` budget), else it lies in
      the box ``[low, high]`` (an exact grid posterior);
    - ``low``, ``high``: the prior box (uniform);
    - ``r_min``, ``r_max``: the multipliers the action maps to (a probe asking for more than is left of the budget
      is cut to what is left, so :meth:`fringe` must hold for every ``r`` in ``(0, r_max]``).

    The fringe's coefficients carry the physics (dephasing, loss): ``P(d | x) = a_d(r) + b_d(r) cos x`` with
    ``x = r phi + c``.
    """

    outcome_labels: tuple[str, ...]
    lost: int | None = None
    resources: tuple[str, ...] = ()
    integer: bool = False
    circular: bool = False
    low: float
    high: float
    r_min: float
    r_max: float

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
        """The most Fisher information a probe at resource ``r`` gives, over the control phase: for a shipped family's
        fringe (symmetric: the best phase is ``cos x = 0``) ``r^2 V(r)^2 s(r)`` with the survival ``s`` and the fringe
        visibility ``V``; for a user's, the larger of that and the maximum over ``x`` of ``r^2 sum_d b_d^2 sin^2 x /
        (a_d + b_d cos x)`` (:func:`_best_over_phase`: an asymmetric fringe, a read-out error, may peak elsewhere)."""
        r = np.asarray(r, dtype=np.float64)
        a, b = self.fringe(r)
        informative = np.ones(self.n_outcomes, dtype=bool)
        if self.lost is not None:
            informative[self.lost] = False
        # at cos x = 0 every informative P_d = a_d, and (dP_d/dphi)^2 = b_d^2 r^2
        with np.errstate(divide="ignore", invalid="ignore"):
            terms = np.where(a > 0, b * b / np.where(a > 0, a, 1.0), 0.0)
        at_quadrature = r * r * terms[..., informative].sum(axis=-1)
        if is_shipped(self):
            return at_quadrature
        flat = _best_over_phase(a.reshape(-1, self.n_outcomes), b.reshape(-1, self.n_outcomes))
        return np.maximum(at_quadrature, r * r * flat.reshape(r.shape))


def _phase_fisher(a: np.ndarray, b: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``sum_d b_d^2 sin^2 x / (a_d + b_d cos x)`` (the Fisher information over ``r^2``) for rows ``a``, ``b`` of shape
    ``(n, D)`` at phases ``x`` of shape ``(n, K)``; an outcome of probability 0 adds nothing."""
    p = a[:, None, :] + b[:, None, :] * np.cos(x)[..., None]
    numerator = b[:, None, :] ** 2 * (np.sin(x) ** 2)[..., None]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(p > 0, numerator / np.where(p > 0, p, 1.0), 0.0).sum(axis=-1)


def _best_over_phase(a: np.ndarray, b: np.ndarray, n_phases: int = 257, chunk: int = 2048) -> np.ndarray:
    """The maximum over ``x`` of :func:`_phase_fisher` per row: on ``n_phases`` phases in ``(0, pi)`` (the
    information is even in ``x``), refined by one parabolic step through the best one and its neighbours."""
    h = np.pi / (n_phases + 1)
    grid = h * np.arange(1, n_phases + 1)
    best = np.empty(a.shape[0])
    for start in range(0, a.shape[0], chunk):
        rows = slice(start, start + chunk)
        values = _phase_fisher(a[rows], b[rows], np.broadcast_to(grid, (a[rows].shape[0], n_phases)))
        i = np.clip(np.argmax(values, axis=1), 1, n_phases - 2)
        left, mid, right = (np.take_along_axis(values, (i + k)[:, None], axis=1)[:, 0] for k in (-1, 0, 1))
        curvature = left - 2.0 * mid + right
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(curvature < 0, 0.5 * (left - right) / curvature, 0.0)
        vertex = grid[i] + h * np.clip(step, -1.0, 1.0)
        refined = _phase_fisher(a[rows], b[rows], vertex[:, None])[:, 0]
        best[rows] = np.maximum(values.max(axis=1), refined)
    return best


@dataclass(frozen=True)
class MultiPassModel(ResourceModel):
    """A photon sent ``k`` times through the phase (Higgins et al., Nature 450, 393 (2007)) with control ``c``:
    ``P(0) = T^k (1 + V cos(k phi + c)) / 2``, ``P(1) = T^k (1 - V cos(k phi + c)) / 2`` and the photon lost with
    ``P(lost) = 1 - T^k`` (``T`` = ``transmission`` per pass, ``V`` = ``visibility``)."""

    visibility: float = 1.0
    transmission: float = 1.0
    max_passes: int = 1024

    outcome_labels = ("0", "1", "lost")
    lost = 2
    resources = ("passes",)
    integer = circular = True
    low, high, r_min = 0.0, TWO_PI, 1.0

    @property
    def r_max(self) -> float:  # whatever the budget, so that one policy acts at every budget (a probe is capped)
        return float(self.max_passes)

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
    (``beta`` from :data:`DECAYS`; ``T2 = inf``: no dephasing), ``omega`` in ``omega_range``, ``t`` from ``t_min`` to
    ``t_max``."""

    T2: float = math.inf
    decay: str = "exponential"
    omega_range: tuple[float, float] = (0.0, 1.0)
    t_min: float = 1.0
    t_max: float = 100.0

    outcome_labels = ("0", "1")
    resources = ("time", "shots")

    @property
    def low(self) -> float:
        return self.omega_range[0]

    @property
    def high(self) -> float:
        return self.omega_range[1]

    @property
    def r_min(self) -> float:
        return self.t_min

    @property
    def r_max(self) -> float:
        return self.t_max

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
    """The family-table record of a resource task (docs/design.md §17): its ``name`` (the env id's), its
    ``model_class`` (a :class:`ResourceModel`, which declares the prior box or circle, the resources, whether the
    multiplier is whole), the env kwargs that build its model (``model_kwargs``, the model's fields of the same
    names: :meth:`build`) and its ``default_budget``. A user model takes the same path
    (``Interferometer-v1``, ``model=``): the env reads everything from the model."""

    name: str
    model_class: type[ResourceModel]
    model_kwargs: tuple[str, ...]
    default_budget: float

    @property
    def env_id(self) -> str:
        return f"{self.name}-v0"

    def build(self, kwargs: dict[str, Any]) -> ResourceModel:
        """The family's model with the physics kwargs ``model_kwargs`` taken from the env kwargs ``kwargs``."""
        return self.model_class(**{name: kwargs[name] for name in self.model_kwargs})


#: The resource families. MultiPassMZ: a phase on the full circle, probed by photons that pass it k times;
#: Ramsey: a qubit's frequency omega in [0, 1) (kwarg ``omega_range``), probed by evolution times t.
RESOURCE_FAMILY_SPECS: dict[str, ResourceFamilySpec] = {
    spec.name: spec
    for spec in (
        ResourceFamilySpec("MultiPassMZ", MultiPassModel, ("visibility", "transmission", "max_passes"), 1024),
        ResourceFamilySpec("Ramsey", RamseyModel, ("T2", "decay", "omega_range", "t_min", "t_max"), 1024.0),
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


#: The most multipliers a whole-multiplier model may offer (``r_max``), as ``max_passes`` of MultiPassMZ.
MAX_WHOLE_MULTIPLIER = 2**20


def is_shipped(model: ResourceModel) -> bool:
    """Whether ``model`` is exactly a shipped family's model (not a subclass): trusted, its numbers unchecked."""
    return any(type(model) is spec.model_class for spec in RESOURCE_FAMILY_SPECS.values())


def check_resource_model(model: Any) -> ResourceModel:
    """``model`` when it is a usable :class:`ResourceModel`, else ``TypeError`` / ``ValueError`` naming the class
    attribute (or the method) and what works: its declarations (see :class:`ResourceModel`) and its fringe at the
    multipliers it offers (:func:`checked_fringe`: every integer from ``r_min`` to ``r_max``, at most 4097 of them,
    or 257 log-spaced ones from ``r_min / 1000`` (a probe cut to what is left of the budget)). A shipped family's
    model is trusted."""
    if not isinstance(model, ResourceModel):
        raise TypeError(f"model must be an instance of a subclass of interferometer_gym.resource_families."
                        f"ResourceModel, got {type(model).__name__}")
    if is_shipped(model):
        return model
    name = type(model).__name__
    labels = check_labels(f"{name}.outcome_labels", getattr(model, "outcome_labels", None))
    if len(labels) < 2:
        raise ValueError(f"{name}.outcome_labels must name at least two outcomes, got {labels!r}")
    if model.lost is not None:
        check_int(f"{name}.lost", model.lost, low=0, high=len(labels) - 1)
    resources = model.resources
    if not (isinstance(resources, tuple) and resources and set(resources) <= set(RESOURCES)
            and len(set(resources)) == len(resources)):
        raise ValueError(f"{name}.resources must declare what a probe spends: a tuple of distinct names from "
                         f"{RESOURCES}, the default first (e.g. resources = (\"time\", \"shots\")), got {resources!r}")
    integer, circular = (check_bool(f"{name}.{attr}", getattr(model, attr)) for attr in ("integer", "circular"))
    if "passes" in resources and not integer:
        raise ValueError(f"{name} spends 'passes', which are whole: it needs integer = True")
    if "time" in resources and integer:
        raise ValueError(f"{name} spends 'time', a real multiplier (a probe cut to what is left takes what is left): "
                         f"it needs integer = False")
    low, high, r_min, r_max = (check_float(f"{name}.{attr}", getattr(model, attr, None), **bounds) for attr, bounds in
                               (("low", {}), ("high", {}), ("r_min", {"low": 0.0, "low_open": True}),
                                ("r_max", {"low": 0.0, "low_open": True})))
    if not low < high:
        raise ValueError(f"{name}: the prior box needs low < high, got low={low}, high={high}")
    if circular and not (integer and resources == ("passes",) and math.isclose(high - low, TWO_PI, abs_tol=1e-12)):
        raise ValueError(f"{name}.circular = True needs a phase on one period, high = low + 2 pi, whole multipliers "
                         f"(integer = True) and resources = ('passes',) (the exact Fourier posterior's degree is the "
                         f"passes spent); got low={low}, high={high}, integer={integer}, resources={resources}")
    if not r_min <= r_max:
        raise ValueError(f"{name}: the multipliers need r_min <= r_max, got r_min={r_min}, r_max={r_max}")
    if integer:
        if not (r_min.is_integer() and r_max.is_integer() and r_min >= 1 and r_max <= MAX_WHOLE_MULTIPLIER):
            raise ValueError(f"{name}: whole multipliers (integer = True) need whole numbers 1 <= r_min <= r_max <= "
                             f"{MAX_WHOLE_MULTIPLIER}, got r_min={r_min}, r_max={r_max}")
        rs = (np.arange(r_min, r_max + 1.0) if r_max - r_min <= 4096
              else np.unique(np.rint(np.geomspace(r_min, r_max, 257))))
    else:
        rs = np.geomspace(r_min / 1000.0, r_max, 257)
    checked_fringe(model, rs)
    return model


def checked_fringe(model: ResourceModel, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``model.fringe(r)`` (``r`` of shape ``(n,)``), checked for a user model: ``a`` and ``b`` real arrays of shape
    ``(n, n_outcomes)``, finite, the probabilities ``a_d +- b_d`` within ``[0, 1]`` (down to ``-1e-12``, rounding)
    and summing to 1 at every ``x`` (``sum a = 1``, ``sum b = 0``, within ``1e-6``), the lost outcome's ``b`` 0;
    else ``ValueError`` naming the class, ``fringe`` and the first bad ``r``. A shipped family's model is trusted."""
    a, b = model.fringe(r)
    if is_shipped(model):
        return a, b
    where = f"{type(model).__name__}.fringe"
    shape = (r.shape[0], model.n_outcomes)
    for what, value in (("a", a), ("b", b)):
        if not (isinstance(value, np.ndarray) and value.shape == shape and value.dtype.kind in "fiu"):
            raise ValueError(f"{where} must return (a, b), real arrays of shape (len(r), n_outcomes) = {shape}; got "
                             f"{what} = {type(value).__name__} of shape {getattr(value, 'shape', None)}")
    tol, sum_tol = PROBABILITY_NEGATIVE_TOLERANCE, PROBABILITY_SUM_TOLERANCE
    size = np.abs(b)
    low, high = a - size, a + size  # the probabilities' range over x (NaN compares False: refused below)
    if (low.min() >= -tol and high.max() <= 1.0 + tol and np.abs(a.sum(axis=1) - 1.0).max() <= sum_tol
            and np.abs(b.sum(axis=1)).max() <= sum_tol and (model.lost is None or not b[:, model.lost].any())):
        return a, b  # the usual case, in few array passes; otherwise find the first bad r and say what is wrong
    problems = {
        "NaN or infinite values": ~(np.isfinite(a) & np.isfinite(b)).all(axis=1),
        "a probability a_d +- b_d outside [0, 1]": ((low < -tol) | (high > 1 + tol)).any(axis=1),
        "probabilities that do not sum to 1 (sum a != 1 or sum b != 0)":
            (np.abs(a.sum(axis=1) - 1.0) > sum_tol) | (np.abs(b.sum(axis=1)) > sum_tol),
    }
    if model.lost is not None:
        problems["a lost outcome that depends on the phase (b_lost != 0)"] = b[:, model.lost] != 0.0
    for problem, bad in problems.items():
        if bad.any():
            first = int(np.argmax(bad))
            raise ValueError(f"{where} returned {problem} at r = {float(r[first])!r} (a = {a[first].tolist()}, b = "
                             f"{b[first].tolist()})")
    raise ValueError(f"{where} returned values that are not probabilities (a = {a.tolist()}, b = {b.tolist()})")


def resource_family_spec(name: str) -> ResourceFamilySpec:
    """The table record of resource family ``name``, or ``ValueError`` listing them."""
    if name not in RESOURCE_FAMILY_SPECS:
        raise ValueError(f"unknown resource family {name!r}; valid: {sorted(RESOURCE_FAMILY_SPECS)}")
    return RESOURCE_FAMILY_SPECS[name]
