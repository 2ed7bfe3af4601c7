"""Devices: where outcomes come from (docs/design.md §2).

A device turns settings ``theta = phi + c`` into outcome probabilities and samples outcomes with
generators passed in (one per batch row, so a batch of envs draws exactly what the single envs
would). Estimators never look inside a device: they see outcomes, or a calibration grid.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .chip_kernels import FourArmChipLikelihood, MZChipLikelihood
from .drift import check_drift, walk
from .families import family_spec
from .likelihoods import LikelihoodProxy, ModelLikelihood, inverse_cdf, probabilities_at_candidates, row_uniforms
from .physics import FOURARM_OUTCOME_PAIRS, FourArmInterferometer, InterferometerModel, MachZehnder, as_settings
from .validation import check_array, check_non_negative_int

__all__ = [
    "CHIPS",
    "CHIP_SEED",
    "CompiledDevice",
    "Device",
    "DeviceLikelihood",
    "DriftingChip",
    "IdealDevice",
    "ImperfectChip",
    "ImperfectMZ",
    "coupler",
    "make_chip",
    "quarter_unitary",
]


class Device(ABC):
    """Base class: subclasses set ``family``, ``n_phases``, ``n_outcomes`` and implement :meth:`probabilities`;
    :meth:`sample` draws from them."""

    name: str = "device"
    family: str
    n_phases: int
    n_outcomes: int

    @abstractmethod
    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        """Outcome probabilities at settings ``theta`` (shape ``(..., k)``), shape ``(..., n_outcomes)``."""

    def sample(self, theta: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """One outcome per row of ``theta`` (shape ``(B, k)``), row ``b`` drawn with ``rngs[b]``.

        Inverse-CDF sampling with one uniform number per row.
        """
        theta = as_settings(theta, self.n_phases)
        if theta.ndim != 2 or theta.shape[0] != len(rngs):
            raise ValueError(f"theta must have shape ({len(rngs)}, {self.n_phases}), got {theta.shape}")
        return self.draw(theta, rngs)

    def draw(self, theta: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """:meth:`sample` without checking ``theta``: the env engine's hot path, whose settings ``(B, k)``
        (float64) come from truths and controls checked at the env's boundary.
        """
        probs = self.probabilities(theta)
        return inverse_cdf(probs, row_uniforms(rngs))


class CompiledDevice(Device):
    """A device whose probabilities are those of its compiled likelihood ``self.likelihood`` (the shipped
    devices): :meth:`draw` is then one compiled call for the probabilities and the inverse CDF, the
    likelihood's ``draw``. A subclass that overrides :meth:`probabilities` draws from its own
    (docs/design.md §6.1)."""

    likelihood: Any

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        return self.likelihood.probabilities(theta)

    def draw(self, theta: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        if type(self).probabilities is not CompiledDevice.probabilities:
            return super().draw(theta, rngs)
        return self.likelihood.draw(theta, row_uniforms(rngs))


class IdealDevice(CompiledDevice):
    """A device that behaves exactly like a physical model (``device="ideal"``)."""

    def __init__(self, model: InterferometerModel):
        self.model = model
        self.family = model.name
        self.name = "ideal"
        self.n_phases = model.n_phases
        self.n_outcomes = model.n_outcomes
        self.likelihood = ModelLikelihood(model)  # the model's probabilities, compiled where available

    def __repr__(self) -> str:
        return f"IdealDevice({self.model!r})"


class DeviceLikelihood(LikelihoodProxy):
    """The true likelihood of any device, as a proxy (a device's own probabilities, read exactly).

    Devices with a compiled likelihood (``device.likelihood``: the ideal device and the imperfect
    chips) lend it its ``prepare``/``evaluate`` kernels; any other device is read through
    ``device.probabilities``.
    """

    def __init__(self, device: Device):
        self.device = device
        self.n_phases = device.n_phases
        self.n_outcomes = device.n_outcomes
        self._compiled: LikelihoodProxy | None = getattr(device, "likelihood", None)

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        probs = self.device.probabilities(theta)
        idx = np.broadcast_to(np.asarray(outcomes, dtype=np.int64)[:, None, None], (*probs.shape[:-1], 1))
        return np.take_along_axis(probs, idx, axis=-1)[..., 0]

    def outcome_probabilities(self, particles: np.ndarray, controls: np.ndarray,
                              out: np.ndarray | None = None) -> np.ndarray:
        """All outcomes in one call of the device's probabilities (the default would call it once per outcome)."""
        return probabilities_at_candidates(self.device.probabilities, particles, controls, self.n_phases, out)

    def prepare(self, particles: np.ndarray) -> Any:
        return super().prepare(particles) if self._compiled is None else self._compiled.prepare(particles)

    def prepare_rows(self, prepared: Any, particles: np.ndarray, rows: np.ndarray) -> Any:
        if self._compiled is None:
            return super().prepare_rows(prepared, particles, rows)
        return self._compiled.prepare_rows(prepared, particles, rows)

    def evaluate(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        if self._compiled is None:
            return super().evaluate(prepared, controls, outcomes)
        return self._compiled.evaluate(prepared, controls, outcomes)

    def evaluate_into(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray, out: np.ndarray) -> np.ndarray:
        if self._compiled is None:
            return super().evaluate_into(prepared, controls, outcomes, out)
        return self._compiled.evaluate_into(prepared, controls, outcomes, out)


# -- imperfect chips (docs/design.md §3.4): stand-ins for real hardware ------------------------------

#: Seed of the project's one published imperfect chip (``device="imperfect"``).
CHIP_SEED = 2024


def coupler(eta: float) -> np.ndarray:
    """2x2 directional coupler, splitting ratio ``eta``:
    ``[[sqrt(eta), i sqrt(1-eta)], [i sqrt(1-eta), sqrt(eta)]]``."""
    t, r = np.sqrt(eta), np.sqrt(1.0 - eta)
    return np.array([[t, 1j * r], [1j * r, t]])


def quarter_unitary(etas: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """A 4x4 quarter built as ``B (x) B`` is: two layers of 2x2 couplers, phase offsets in between.

    Mode ``j = 2a + b``. Layer 1 (``I (x) B``) couples modes (0,1) and (2,3) with ``etas[0]``, ``etas[1]``;
    then ``diag(exp(i offsets))``; layer 2 (``B (x) I``) couples (0,2) and (1,3) with ``etas[2]``, ``etas[3]``.
    With ``etas = 0.5`` and ``offsets = 0`` this is exactly :func:`physics.balanced_quarter`.
    """
    first, second = np.zeros((4, 4), complex), np.zeros((4, 4), complex)
    for layer, pairs, layer_etas in ((first, ((0, 1), (2, 3)), etas[:2]), (second, ((0, 2), (1, 3)), etas[2:])):
        for pair, eta in zip(pairs, layer_etas, strict=False):
            layer[np.ix_(pair, pair)] = coupler(eta)
    return second @ np.diag(np.exp(1j * np.asarray(offsets, float))) @ first


def _check_range(name: str, value: np.ndarray, low: float, high: float, closed_low: bool = False) -> np.ndarray:
    value = np.asarray(value, dtype=float)
    above_low = value >= low if closed_low else value > low
    if not np.all(np.isfinite(value)) or not np.all(above_low & (value <= high)):
        bracket = "[" if closed_low else "("
        raise ValueError(f"{name} must lie in {bracket}{low}, {high}], got {value}")
    return value


def _check_shape(name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    value = np.asarray(value, dtype=float)
    if value.shape != shape or not np.all(np.isfinite(value)):
        raise ValueError(f"{name} must be a finite array of shape {shape}, got {value!r}")
    return value


class DriftingChip(CompiledDevice):
    """A simulated chip whose true phases can drift (docs/design.md §18; the lab's stand-in for a chip that wanders
    with temperature): ``drift`` is the standard deviation (radians) of a Gaussian random walk of its phases per
    probe, ``drift_per_second`` per square root of a second of ``clock`` (default ``time.time``, the clock of the
    lab log's timestamps) between probes; each a number or one per phase, ``>= 0`` (``drift.check_drift``).

    A drifting chip holds its own true phases, as a real one does: :meth:`set_phases` sets them (in the family's
    box at ``phase_range``), :meth:`probe` sends one probe at ``controls`` and returns the outcome. At each probe the
    phases first take the step of the time since the last probe (or since :meth:`set_phases`), the outcome is drawn
    at those phases (:attr:`probed_phases`) plus the controls, then they take the step of the probe; on the MZ's
    circle a step wraps, in a box it reflects at the edges (``drift.walk``). Everything is drawn from the
    generator the probe draws its outcome with: the per-second normals, the outcome's uniform, the per-probe
    normals, in this order. A clock that did not move (or moved back) gives no per-second step.

    Without drift (both 0, the default) the chip is the static device it always was, bit for bit; a drifting one
    refuses :meth:`draw` (settings ``phi + c`` from a truth held outside: an env's truth drifts by the env's
    ``drift=``, not the device's)."""

    drift: np.ndarray
    drift_per_second: np.ndarray

    def _init_drift(self, drift: Any, drift_per_second: Any, clock: Callable[[], float]) -> None:
        self.drift = check_drift("drift", drift, self.n_phases)
        self.drift_per_second = check_drift("drift_per_second", drift_per_second, self.n_phases)
        if not callable(clock):
            raise TypeError(f"clock must be a callable returning seconds (e.g. time.time), got {clock!r}")
        self.clock = clock
        #: The phases of the last probe's draw (None before the first).
        self.probed_phases: np.ndarray | None = None
        self._phases: np.ndarray | None = None  # (1, k), the walk's layout
        self._box: tuple[np.ndarray, np.ndarray, bool] | None = None
        self._last_time = 0.0

    @property
    def drifting(self) -> bool:
        """Whether the phases move (a drift per probe or per second that is not 0)."""
        return bool(self.drift.any() or self.drift_per_second.any())

    @property
    def phases(self) -> np.ndarray | None:
        """The chip's true phases now (after the last probe's step), shape ``(k,)``; None before :meth:`set_phases`."""
        return None if self._phases is None else self._phases[0].copy()

    def _drift_params(self) -> dict:
        return {"drift": self.drift.tolist(), "drift_per_second": self.drift_per_second.tolist()} \
            if self.drifting else {}

    def draw(self, theta: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        if self.drifting:
            raise TypeError(f"{self!r} drifts: it holds its own true phases, so probe it with set_phases(phases) and "
                            f"probe(controls, rng); an env's truth drifts with the env's drift= kwarg, a device of "
                            f"an env must not drift (give drift=0)")
        return super().draw(theta, rngs)

    def set_phases(self, phases: Any, phase_range: str | None = None) -> None:
        """Set the chip's true phases (shape ``(k,)``, in the family's box at ``phase_range``, its upper end left
        out on a circle) and start its clock; ``ValueError`` naming the box otherwise, nothing changed."""
        family = family_spec(self.family).at(phase_range)
        arr = check_array("phases", phases)
        if arr.shape != (self.n_phases,):
            raise ValueError(f"phases must have shape ({self.n_phases},), got {arr.shape}")
        above = arr >= family.high if family.high_excluded else arr > family.high
        if np.any((arr < family.low) | above):
            raise ValueError(f"phases {arr} lie outside the box [{family.low}, {family.high}"
                             f"{')' if family.high_excluded else ']'} of {self.family} at {family.phase_range!r}")
        self._phases, self.probed_phases = arr.astype(np.float64).reshape(1, -1), None
        self._box = (family.low, family.high, bool(family.high_excluded))
        self._last_time = float(self.clock())

    def probe(self, controls: Any, rng: np.random.Generator) -> int:
        """One outcome at the chip's phases plus ``controls`` (shape ``(k,)``), drawn with ``rng``, the phases
        walking as the class docstring says."""
        if self._phases is None:
            raise RuntimeError("set the chip's true phases first: set_phases(phases)")
        controls = check_array("controls", controls)
        if controls.shape != (self.n_phases,):
            raise ValueError(f"controls must have shape ({self.n_phases},), got {controls.shape}")
        low, high, circular = self._box
        if self.drift_per_second.any():
            now = float(self.clock())
            elapsed, self._last_time = now - self._last_time, now
            if elapsed > 0:
                walk(self._phases, self.drift_per_second * math.sqrt(elapsed),
                     rng.standard_normal(self._phases.shape), low, high, circular)
        self.probed_phases = self._phases[0].copy()
        outcome = int(super().draw(self._phases + controls, [rng])[0])
        if self.drift.any():
            walk(self._phases, self.drift, rng.standard_normal(self._phases.shape), low, high, circular)
        return outcome


class ImperfectChip(DriftingChip):
    """A four-arm chip whose true likelihood differs from the ideal model (docs/design.md §3.4).

    ``U(theta) = Q2 diag(exp(i (0, theta_eff))) Q1`` with each quarter from :func:`quarter_unitary`
    and ``theta_eff = crosstalk @ theta + arm_offsets``. The settings ``theta = phi + c`` are all set
    by the same heaters, so heater crosstalk mixes the whole ``theta``. Knobs (ideal values in brackets):

    - ``etas`` (2, 4) [0.5]: splitting ratio of each coupler, quarter by quarter (layer 1 then layer 2);
    - ``quarter_offsets`` (2, 4) [0]: static phases between the two coupler layers of each quarter;
    - ``arm_offsets`` (3,) [0]: static phases of arms 1-3 (arm 0 is the reference);
    - ``indistinguishability`` x [1]: ``P = x P_bosonic + (1 - x) P_distinguishable``, the second adding
      the probabilities of two independent photons (unordered pair);
    - ``crosstalk`` (3, 3) [identity]: ``M = I + small off-diagonal``;
    - ``bunched_efficiency`` [1]: probability that a bunched event ``k == l`` is detected (threshold
      detectors with probabilistic photon-number resolution: 0.5); probabilities are renormalised over
      detected events;
    - ``drift`` [0], ``drift_per_second`` [0], ``clock``: the walk of the chip's true phases (:class:`DriftingChip`).
    """

    family = FourArmInterferometer.name
    n_phases = 3
    n_outcomes = 10
    outcome_labels = FourArmInterferometer.outcome_labels

    def __init__(self, etas: np.ndarray | None = None, quarter_offsets: np.ndarray | None = None,
                 arm_offsets: np.ndarray | None = None, indistinguishability: float = 1.0,
                 crosstalk: np.ndarray | None = None, bunched_efficiency: float = 1.0, seed: int | None = None,
                 name: str = "imperfect", drift: Any = 0.0, drift_per_second: Any = 0.0,
                 clock: Callable[[], float] = time.time):
        """Knobs left None take their ideal values."""
        etas = np.full((2, 4), 0.5) if etas is None else etas
        self.etas = _check_range("etas", _check_shape("etas", etas, (2, 4)), 0.0, 1.0).copy()
        self.quarter_offsets = _check_shape("quarter_offsets", np.zeros((2, 4)) if quarter_offsets is None
                                            else quarter_offsets, (2, 4)).copy()
        self.arm_offsets = _check_shape("arm_offsets", np.zeros(3) if arm_offsets is None else arm_offsets, (3,)).copy()
        self.indistinguishability = float(_check_range("indistinguishability", indistinguishability, 0.0, 1.0, True))
        self.crosstalk = _check_shape("crosstalk", np.eye(3) if crosstalk is None else crosstalk, (3, 3)).copy()
        self.bunched_efficiency = float(_check_range("bunched_efficiency", bunched_efficiency, 0.0, 1.0))
        self.seed, self.name = seed, name
        self._init_drift(drift, drift_per_second, clock)
        self.quarters = [quarter_unitary(self.etas[q], self.quarter_offsets[q]) for q in range(2)]
        pairs = np.array(FOURARM_OUTCOME_PAIRS)
        self._first_mode, self._second_mode = pairs[:, 0], pairs[:, 1]
        self._bunched = self._first_mode == self._second_mode
        #: The compiled likelihood (chip_kernels): the chip's probabilities and the update="device" kernels.
        self.likelihood = FourArmChipLikelihood(self.crosstalk, self.arm_offsets, *self.quarters,
                                                self.indistinguishability, self.bunched_efficiency)

    @property
    def params(self) -> dict:
        """The knobs, JSON-serialisable (the estimator never sees them)."""
        return {
            "family": self.family, "seed": self.seed, "etas": self.etas.tolist(),
            "quarter_offsets": self.quarter_offsets.tolist(), "arm_offsets": self.arm_offsets.tolist(),
            "indistinguishability": self.indistinguishability, "crosstalk": self.crosstalk.tolist(),
            "bunched_efficiency": self.bunched_efficiency, **self._drift_params(),
        }

    def _probabilities_unitary(self, theta: np.ndarray) -> np.ndarray:
        """The reference computation through the columns of ``U(theta)``
        (what the compiled kernel is tested against)."""
        theta = as_settings(theta, 3)
        effective = theta @ self.crosstalk.T + self.arm_offsets
        phasors = np.exp(1j * np.concatenate([np.zeros((*theta.shape[:-1], 1)), effective], axis=-1))
        first, second = self.quarters
        # Output amplitudes of a photon entering mode 2 and of one entering mode 3: columns of U.
        u2 = (phasors * first[:, 2]) @ second.T
        u3 = (phasors * first[:, 3]) @ second.T
        k, m = self._first_mode, self._second_mode  # outcome d is the output pair (k, m)
        symmetry = np.where(self._bunched, 0.5, 1.0)
        amp = u2[..., k] * u3[..., m] + u3[..., k] * u2[..., m]
        bosonic = np.abs(amp) ** 2 * symmetry
        w2, w3 = np.abs(u2) ** 2, np.abs(u3) ** 2
        distinguishable = (w2[..., k] * w3[..., m] + w3[..., k] * w2[..., m]) * symmetry
        x = self.indistinguishability
        probs = x * bosonic + (1.0 - x) * distinguishable
        probs = probs * np.where(self._bunched, self.bunched_efficiency, 1.0)
        return probs / probs.sum(axis=-1, keepdims=True)

    def __repr__(self) -> str:
        return f"ImperfectChip(seed={self.seed})" if self.seed is not None else "ImperfectChip(custom knobs)"


class ImperfectMZ(DriftingChip):
    """A Mach-Zehnder chip: ``P(0 | theta) = (1 + V cos(gain theta + offset)) / 2`` (ideal V = 1, gain 1, offset 0).

    ``gain`` is a heater calibration error (the one-phase analogue of crosstalk). ``drift``, ``drift_per_second``,
    ``clock``: the walk of the chip's true phase (:class:`DriftingChip`), wrapped on the circle.
    """

    family = MachZehnder.name
    n_phases = 1
    n_outcomes = 2
    outcome_labels = MachZehnder.outcome_labels

    def __init__(self, visibility: float = 1.0, phase_offset: float = 0.0, control_gain: float = 1.0,
                 seed: int | None = None, name: str = "imperfect", drift: Any = 0.0, drift_per_second: Any = 0.0,
                 clock: Callable[[], float] = time.time):
        self.visibility = float(_check_range("visibility", visibility, 0.0, 1.0, True))
        self.phase_offset = float(_check_shape("phase_offset", phase_offset, ()))
        self.control_gain = float(_check_shape("control_gain", control_gain, ()))
        self.seed, self.name = seed, name
        self._init_drift(drift, drift_per_second, clock)
        #: The compiled likelihood (chip_kernels): the chip's probabilities and the update="device" kernels.
        self.likelihood = MZChipLikelihood(self.visibility, self.control_gain, self.phase_offset)

    @property
    def params(self) -> dict:
        """The knobs, JSON-serialisable."""
        return {"family": self.family, "seed": self.seed, "visibility": self.visibility,
                "phase_offset": self.phase_offset, "control_gain": self.control_gain, **self._drift_params()}

    def __repr__(self) -> str:
        return f"ImperfectMZ(seed={self.seed})" if self.seed is not None else "ImperfectMZ(custom knobs)"


def _draw_fourarm_knobs(rng: np.random.Generator) -> dict:
    off_diagonal = rng.normal(0.0, 0.03, (3, 3))
    np.fill_diagonal(off_diagonal, 0.0)
    return {
        "etas": 0.5 + rng.normal(0.0, 0.03, (2, 4)),
        "quarter_offsets": rng.normal(0.0, 0.1, (2, 4)),
        "arm_offsets": rng.normal(0.0, 0.1, 3),
        "indistinguishability": rng.uniform(0.9, 0.97),
        "crosstalk": np.eye(3) + off_diagonal,
        "bunched_efficiency": 0.5,
    }


def _draw_mz_knobs(rng: np.random.Generator) -> dict:
    return {
        "visibility": rng.uniform(0.9, 0.97),
        "phase_offset": rng.normal(0.0, 0.1),
        "control_gain": 1.0 + rng.normal(0.0, 0.03),
    }


#: The simulated imperfect chip of each family that has one: family name -> (knob drawer, chip class).
CHIPS = {ImperfectChip.family: (_draw_fourarm_knobs, ImperfectChip), ImperfectMZ.family: (_draw_mz_knobs, ImperfectMZ)}


def make_chip(seed: int, family: str = ImperfectChip.family, *, drift: Any = 0.0, drift_per_second: Any = 0.0,
              clock: Callable[[], float] = time.time, **overrides) -> ImperfectChip | ImperfectMZ:
    """An imperfect chip with every knob drawn reproducibly from ``np.random.default_rng(seed)``.

    FourArm: ``etas ~ 0.5 + N(0, 0.03)`` (8 couplers), ``quarter_offsets ~ N(0, 0.1)`` (2 x 4),
    ``arm_offsets ~ N(0, 0.1)`` (3), ``indistinguishability ~ U(0.9, 0.97)``, ``crosstalk = I + N(0, 0.03)``
    off the diagonal, ``bunched_efficiency = 0.5``. MZ: ``visibility ~ U(0.9, 0.97)``,
    ``phase_offset ~ N(0, 0.1)``, ``control_gain ~ 1 + N(0, 0.03)``. All knobs are drawn in this
    order whatever the overrides, so ``overrides`` (knob name -> value) change only the knobs named.
    ``drift``, ``drift_per_second`` and ``clock`` (drawn from nothing) make the chip's true phases walk
    (:class:`DriftingChip`); 0, the default, keeps the chip static, bit for bit as without them.
    """
    check_non_negative_int("seed", seed)
    family_spec(family)  # an unknown family name is an error naming the families
    if family not in CHIPS:
        raise ValueError(f"family {family!r} has no simulated imperfect chip; chips exist for {sorted(CHIPS)}")
    draw, chip_class = CHIPS[family]
    knobs = draw(np.random.default_rng(seed))
    unknown = sorted(set(overrides) - set(knobs))
    if unknown:
        raise ValueError(f"unknown {family} chip knobs {unknown}; valid: {sorted(knobs)}")
    return chip_class(**{**knobs, **overrides}, seed=int(seed), drift=drift, drift_per_second=drift_per_second,
                      clock=clock)
