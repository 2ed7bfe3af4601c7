"""The family table: every fact about a device family in one record.

A *family* is a physical model with what the project fixes around it: its env id, the phase ranges
(estimation boxes) it is offered on and the default one, the control range, and the evaluation
truth ranges. :data:`FAMILY_SPECS` holds one :class:`FamilySpec` per shipped family; registration,
the env variants, the evaluator, the devices, the learned updates, the QInfer adapter and the
baselines all read it. A :class:`Family` is one family at one phase range: what an env is built on.
:func:`custom_family` builds one for any user model (``Interferometer-v0``).

This module imports only NumPy and :mod:`interferometer_gym.physics`, so every other module may use it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from .physics import FourArmInterferometer, InterferometerModel, MachZehnder, check_model_probabilities
from .validation import check_array, check_float, check_int, check_labels

__all__ = ["CORE_MARGIN", "CUSTOM_RANGE", "ENV_ID_PREFIX", "ENV_VERSIONS", "EVALUATION_SEED", "FAMILIES",
           "FAMILY_SPECS", "GENERAL_VERSIONS", "TRACKING_TASKS", "EnvVersion", "Family", "FamilySpec", "PhaseRange",
           "TrackingTask", "bare_env_id", "bound_of", "check_model", "custom_family", "env_class_name", "env_version",
           "family_of_env", "family_spec", "tracking_task", "unversioned_id", "versioned_id", "versions_of"]

#: The seed boundary: evaluation episodes are seeded from here upwards, training stays below it.
EVALUATION_SEED = 10**6
#: The ``core`` evaluation protocol keeps its truths this far (rad) inside the estimation box.
CORE_MARGIN = 0.3
#: Phase-range name of a :func:`custom_family` (a user model's box).
CUSTOM_RANGE = "custom"
#: Significant digits kept of ``Tr F_Q^-1``: rounding noise of the inverse goes, exact rational bounds stay exact.
BOUND_DIGITS = 12


def check_model(model: Any) -> InterferometerModel:
    """Return ``model`` if it is a usable :class:`InterferometerModel`, else raise naming the problem."""
    if not isinstance(model, InterferometerModel):
        raise TypeError(f"model must be an instance of a subclass of interferometer_gym.physics.InterferometerModel, "
                        f"got {type(model).__name__}")
    name = getattr(model, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"{type(model).__name__}.name must be a non-empty string, got {name!r}")
    for attr, minimum in (("n_phases", 1), ("n_outcomes", 2)):
        check_int(f"{type(model).__name__}.{attr}", getattr(model, attr, None), low=minimum)
    check_labels(f"{type(model).__name__}.outcome_labels", getattr(model, "outcome_labels", None), model.n_outcomes,
                 "n_outcomes")
    return model


def bound_of(model: InterferometerModel) -> float:
    """``Tr F_Q^-1`` of ``model`` rounded to :data:`BOUND_DIGITS` significant digits (FourArm: exactly 2.5).

    Raises ``NotImplementedError`` naming the missing method when the model has no quantum Fisher information,
    ``ValueError`` naming ``quantum_fisher_information`` when the matrix is not a real, finite, symmetric, positive
    definite ``(k, k)`` array (:func:`~interferometer_gym.physics.check_quantum_fisher_information`).
    """
    if not model.implements("quantum_fisher_information"):
        raise NotImplementedError(f"{type(model).__name__} does not implement quantum_fisher_information(), so it "
                                  f"has no bound Tr F_Q^-1; implement it to get env.bound and the evaluation metrics")
    return float(f"{model.qcrb():.{BOUND_DIGITS}g}")


@dataclass(frozen=True)
class EnvVersion:
    """What an env version changes (docs/design.md §6.2): the ids of one family at its versions have the same
    spaces, physics and kwargs; a version differs only in these defaults (a change of behaviour is a new version).
    A family lists the versions it is offered at (``FamilySpec.versions``): a version that changes nothing for a
    family (v2 for a family without a periodic box) is not registered for it."""

    #: The resampler ``resample=None`` picks for particles drawn from the prior (``interferometer_gym.beliefs``).
    resample: str
    #: The particles ``particles=None`` picks for the calibration-grid table updates (``update="learned"``,
    #: ``"frequency"``): ``"calibration"``, the grid's points (fixed), or ``"random"``, a cloud that moves.
    table_particles: str
    #: Circular statistics on a box that is one period of the phase (``Family.high_excluded``, docs/design.md §16):
    #: the estimate is the posterior's circular mean, the loss the wrapped squared error, the spread the mean
    #: squared wrapped distance to that mean, and the Liu-West move wraps. A box that is no circle is unchanged.
    circular: bool = False
    #: What ``particles=None`` means for the updates that draw particles (``update="likelihood"``, ``"surrogate"``,
    #: ``"device"``) on a box where :attr:`circular` statistics apply: ``"grid"``, the exact posterior of one phase
    #: (an even grid of ``N`` points gives its circular moments exactly after up to ``N - 2`` probes of a Mach-Zehnder,
    #: docs/design.md §16), or ``"random"``.
    circle_particles: str = "random"


#: The env versions by number. v0: the paper's reproduction, frozen bit for bit (multinomial Liu-West; the table
#: updates on the calibration grid's points); v1: the robust filter (soft systematic Liu-West, docs/design.md
#: §5.2), which the table updates' cloud uses too: it moves, reading the table between grid points; v2: circular
#: statistics on a periodic box, where the filter is the exact grid posterior by default (docs/design.md §16).
ENV_VERSIONS: dict[int, EnvVersion] = {
    0: EnvVersion(resample="liu_west", table_particles="calibration"),
    1: EnvVersion(resample="soft_liu_west", table_particles="random"),
    2: EnvVersion(resample="soft_liu_west", table_particles="random", circular=True, circle_particles="grid"),
}
#: The versions of the general env (``Interferometer-v*``, a user model, whose box is never a circle: no v2).
GENERAL_VERSIONS = (0, 1)


def versions_of(name: str) -> tuple[int, ...]:
    """The env versions of ``name``: a shipped family's (``FamilySpec.versions``), else the general env's
    (:data:`GENERAL_VERSIONS`)."""
    spec = FAMILY_SPECS.get(name)
    return GENERAL_VERSIONS if spec is None else spec.versions


def versioned_id(name: str, version: int) -> str:
    """The env id of ``name`` (``"FourArm"``, ``"Interferometer"``) at ``version``: ``"FourArm-v1"``; ``ValueError``
    for a version that does not exist, or that ``name`` is not offered at (:func:`versions_of`)."""
    if isinstance(version, bool) or version not in ENV_VERSIONS:
        raise ValueError(f"unknown env version {version!r}; valid: {sorted(ENV_VERSIONS)}")
    if version not in versions_of(name):
        raise ValueError(f"{name} has no env version {version} (its versions: {list(versions_of(name))}; v2 changes "
                         f"only a box that is one period of the phase, MZ's full range)")
    return f"{name}-v{version}"


def env_class_name(name: str, version: int) -> str:
    """The single-env class of ``name`` at ``version`` in ``interferometer_gym.envs``: ``FourArmEnv`` (v0),
    ``FourArmV1Env``, ``InterferometerV1Env`` (the vector class ends in ``VectorEnv`` instead)."""
    versioned_id(name, version)  # a known version
    return f"{name}{'' if version == 0 else f'V{version}'}Env"


def unversioned_id(env_id: str) -> str:
    """An env id without its prefix and version: ``"interferometer_gym:FourArm-v1"`` -> ``"FourArm"`` (the versions of
    an id share spaces, physics and kwargs, so an agent of one acts on every other); ``env_id`` itself
    (bare) when it names no known version."""
    bare = bare_env_id(env_id)
    name, sep, version = bare.rpartition("-v")
    return name if name and sep and version.isdigit() and int(version) in ENV_VERSIONS else bare


def env_version(env_id: str) -> int:
    """The version number of an env id (``"FourArm-v1"`` -> 1; a ``"interferometer_gym:"`` prefix is allowed)."""
    bare = bare_env_id(env_id)
    if unversioned_id(bare) == bare:
        raise ValueError(f"env id {env_id!r} names no version of {sorted(ENV_VERSIONS)} (ids end in -v0, -v1, ...)")
    return int(bare.rpartition("-v")[2])


@dataclass(frozen=True)
class PhaseRange:
    """One estimation box ``[low, high]^k`` a family is offered on, and how its evaluation truths are drawn.

    Core truths are uniform in ``[low + CORE_MARGIN, high - CORE_MARGIN]``; paper truths in
    ``paper_truths = (low, high, interval)`` (``"[)"`` or ``"(]"``, see ``evaluation.TruthSet``).
    ``streams`` are the generator streams of the core and paper truth sets. ``high_excluded``: the box is one
    period of the phase, ``[low, low + 2 pi)``, whose upper end is the same phase as its lower one (a truth there
    is refused).
    """

    low: float
    high: float
    paper_truths: tuple[float, float, str]
    streams: tuple[int, int]
    high_excluded: bool = False


@dataclass(frozen=True, eq=False)
class Family:
    """One family at one phase range: what an env is built on (model, box, control range, bound).

    ``low``/``high`` bound the estimation box, ``control_low``/``control_high`` the control phases
    (actions in ``[-1, 1]`` map affinely onto them); all are arrays of length ``n_phases``. ``high_excluded``:
    the box is ``[low, high)``, one period of the phase (the MZ's full range), else ``[low, high]``. Two
    families are equal when they have the same name, range, model factory, box and control range
    (:meth:`FamilySpec.at` builds a new, equal object on every call).
    """

    name: str
    phase_range: str
    env_id: str
    model_factory: Callable[..., InterferometerModel] = field(repr=False)
    low: np.ndarray
    high: np.ndarray
    control_low: np.ndarray
    control_high: np.ndarray
    n_phases: int
    n_outcomes: int
    outcome_labels: tuple[str, ...]
    high_excluded: bool = False

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Family):
            return NotImplemented
        return ((self.name, self.phase_range, self.model_factory)
                == (other.name, other.phase_range, other.model_factory)
                and all(np.array_equal(getattr(self, f), getattr(other, f))
                        for f in ("low", "high", "control_low", "control_high")))

    def __hash__(self) -> int:
        return hash((self.name, self.phase_range))

    def ideal_model(self, visibility: float = 1.0) -> InterferometerModel:
        """The family's model; ``visibility`` != 1 is passed on to factories that take it (the MZ)."""
        return self.model_factory() if visibility == 1.0 else self.model_factory(visibility=visibility)

    def truth_box(self, margin: float, name: str = "truth_margin") -> tuple[np.ndarray, np.ndarray]:
        """The box shrunk by ``margin`` on every side, ``(low, high)``: where truths drawn inside a margin lie
        (the envs' ``truth_margin=``, ``interferometer_gym.evaluation.draw_truths``); ``ValueError`` naming
        ``name`` for a negative margin or one that leaves no room."""
        margin = check_float(name, margin, low=0.0)
        low, high = self.low + margin, self.high - margin
        if not np.all(low < high):
            raise ValueError(f"{name} {margin} leaves no room in the box [{self.low}, {self.high}]")
        return low, high

    def circular(self, version: int) -> bool:
        """Whether circular statistics apply to this family at env ``version``: its box is one period of the phase
        (:attr:`high_excluded`, a property of the family) and the version turns them on
        (:attr:`EnvVersion.circular`; docs/design.md §16): the one rule, which ``make_variant`` records as
        ``Variant.circular`` for the filter, the engine and the evaluator."""
        return bool(self.high_excluded) and ENV_VERSIONS[version].circular

    @cached_property
    def bound(self) -> float:
        """``Tr F_Q^-1`` of the ideal model: the bound on the summed variances after N probes is ``bound / N``."""
        return bound_of(self.ideal_model())


@dataclass(frozen=True)
class FamilySpec:
    """The table record of a shipped family: env id, model, phase ranges, control range."""

    name: str
    env_id: str
    model_factory: Callable[..., InterferometerModel]
    phase_ranges: Mapping[str, PhaseRange]
    default_range: str
    control_low: float
    control_high: float
    #: The env versions the family is offered at (:data:`ENV_VERSIONS`), oldest first: a version that changes
    #: nothing for the family is left out (v2, circular statistics, only for a family with a periodic box).
    versions: tuple[int, ...] = (0, 1)

    @property
    def env_ids(self) -> tuple[str, ...]:
        """The family's env id at each of its versions: ``("FourArm-v0", "FourArm-v1")``."""
        return tuple(versioned_id(self.name, version) for version in self.versions)

    def at(self, phase_range: str | None = None) -> Family:
        """The family at ``phase_range`` (``None``: the default range)."""
        phase_range = self.default_range if phase_range is None else phase_range
        if not isinstance(phase_range, str) or phase_range not in self.phase_ranges:
            raise ValueError(f"unknown phase_range {phase_range!r} for {self.name}; valid: {sorted(self.phase_ranges)}")
        box, model = self.phase_ranges[phase_range], self.model_factory()
        k = model.n_phases
        return Family(self.name, phase_range, self.env_id, self.model_factory, np.full(k, box.low),
                      np.full(k, box.high), np.full(k, self.control_low), np.full(k, self.control_high), k,
                      model.n_outcomes, tuple(model.outcome_labels), box.high_excluded)


_PI = np.pi
#: The shipped families. MZ: "full" = [0, 2 pi) needs feedback; "half" = [0, pi] does not.
FAMILY_SPECS: dict[str, FamilySpec] = {
    spec.name: spec
    for spec in (
        FamilySpec("MZ", "MZ-v0", MachZehnder,
                   {"half": PhaseRange(0.0, _PI, (0.0, _PI, "(]"), (2, 3)),
                    # the paper's Fig. 2c range: the core margin
                    "full": PhaseRange(0.0, 2 * _PI, (CORE_MARGIN, 2 * _PI - CORE_MARGIN, "[)"), (4, 5),
                                       high_excluded=True)},
                   "full", -_PI, _PI, versions=(0, 1, 2)),
        FamilySpec("FourArm", "FourArm-v0", FourArmInterferometer,
                   {"half": PhaseRange(0.0, _PI, (0.0, _PI, "(]"), (0, 1))}, "half", -_PI, 0.0),
    )
}

#: Every shipped family at every phase range, by ``(name, phase_range)``.
FAMILIES: dict[tuple[str, str], Family] = {
    (spec.name, r): spec.at(r) for spec in FAMILY_SPECS.values() for r in sorted(spec.phase_ranges)
}


def family_spec(name: str) -> FamilySpec:
    """The table record of family ``name``, or ``ValueError`` listing the families."""
    if name not in FAMILY_SPECS:
        raise ValueError(f"unknown family {name!r}; valid: {sorted(FAMILY_SPECS)}")
    return FAMILY_SPECS[name]


#: The module part of the ids ``gymnasium.make`` takes for the registered envs (``"interferometer_gym:FourArm-v0"``).
ENV_ID_PREFIX = "interferometer_gym:"


def bare_env_id(env_id: str) -> str:
    """``env_id`` without the :data:`ENV_ID_PREFIX` that ``gymnasium.make`` also accepts (what agents' metadata
    and results record)."""
    return env_id.removeprefix(ENV_ID_PREFIX)


def family_of_env(env_id: str) -> FamilySpec:
    """The table record of a shipped env id at any version (``"MZ-v0"``, ``"FourArm-v1"``; a tracking task's id, the
    family it runs on: ``"MZTrack-v0"`` -> MZ; a ``"interferometer_gym:"`` prefix is allowed)."""
    bare = bare_env_id(env_id)
    task = tracking_task(bare)
    if task is not None:
        return FAMILY_SPECS[task.family]
    for spec in FAMILY_SPECS.values():
        if bare in spec.env_ids:
            return spec
    valid = sorted([*(i for s in FAMILY_SPECS.values() for i in s.env_ids),
                    *(t.env_id for t in TRACKING_TASKS.values())])
    raise ValueError(f"unknown env id {env_id!r}; valid: {valid}")


@dataclass(frozen=True)
class TrackingTask:
    """A registered tracking task (docs/design.md §18): a shipped ``family`` at one of its env ``version`` s whose
    truth drifts by ``drift`` per probe, in episodes of ``n_probes``; the tracking loss is the mean squared error of
    the estimate against the moving truth over the probes after ``burn_in``. Its id is ``name-v0``; its env kwargs
    and their checks are the family's, with these defaults."""

    name: str
    family: str
    version: int
    n_probes: int
    drift: float
    burn_in: int

    @property
    def env_id(self) -> str:
        """``"MZTrack-v0"``."""
        return f"{self.name}-v0"

    def defaults(self) -> dict[str, Any]:
        """The env kwargs whose defaults the task changes."""
        return {"n_probes": self.n_probes, "drift": self.drift}


#: The tracking tasks: drifting truths on the shipped families (docs/design.md §18). ``MZTrack`` runs on ``MZ-v2``
#: (the full range's circle, the exact grid posterior), ``FourArmTrack`` on ``FourArm-v1`` (the robust filter).
TRACKING_TASKS: dict[str, TrackingTask] = {
    task.name: task for task in (
        TrackingTask("MZTrack", "MZ", 2, n_probes=1000, drift=0.03, burn_in=200),
        TrackingTask("FourArmTrack", "FourArm", 1, n_probes=1000, drift=0.02, burn_in=200),
    )
}


def tracking_task(env_id: str) -> TrackingTask | None:
    """The tracking task of ``env_id`` (with or without prefix, at v0, its one version), or None for any other id."""
    bare = bare_env_id(env_id)
    name, _, version = bare.rpartition("-v")
    task = TRACKING_TASKS.get(name)
    return task if task is not None and version == "0" else None


def _per_phase(name: str, value: Any, k: int) -> np.ndarray:
    arr = check_array(name, value)  # real numbers, finite
    if arr.ndim == 0:
        arr = np.full(k, float(arr))
    if arr.shape != (k,):
        raise ValueError(f"{name} must be a number or an array of shape ({k},) (one per phase), got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class _GivenModel:
    """The model factory of a :func:`custom_family`: returns the user's model instance (picklable, unlike a lambda)."""

    model: InterferometerModel

    def __call__(self) -> InterferometerModel:
        return self.model


def custom_family(model: InterferometerModel, low: Any, high: Any, control_low: Any, control_high: Any,
                  env_id: str = "Interferometer-v0") -> Family:
    """A :class:`Family` for any user model: estimation box ``[low, high]``,
    controls in ``[control_low, control_high]``.

    Scalars broadcast to every phase; arrays have one entry per phase; each ``low < high``.
    """
    model = check_model(model)
    k = int(model.n_phases)
    box = {name: _per_phase(name, value, k) for name, value in
           (("low", low), ("high", high), ("control_low", control_low), ("control_high", control_high))}
    for lo, hi in (("low", "high"), ("control_low", "control_high")):
        if not np.all(box[lo] < box[hi]):
            raise ValueError(f"{lo} must be below {hi} on every phase, got {lo}={box[lo]}, {hi}={box[hi]}")
    centre = 0.5 * (box["low"] + box["high"])[None]  # one call at the box centre, shape (1, k); every later call
    check_model_probabilities(model, model.probabilities(centre), centre)  # is checked where it enters too
    return Family(model.name, CUSTOM_RANGE, env_id, _GivenModel(model), box["low"], box["high"], box["control_low"],
                  box["control_high"], k, int(model.n_outcomes), tuple(model.outcome_labels))
