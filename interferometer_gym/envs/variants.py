"""Env variants: one place that turns env kwargs into (device, likelihood proxy, particles).

An env is a device + a belief + a reward. Everything that differs between configurations lives in
a :class:`Variant`, built by :func:`make_variant` from the kwargs of ``MZ-v0`` / ``FourArm-v0``.
New update variants register a builder in :data:`UPDATE_BUILDERS`; new named devices in
:data:`DEVICE_BUILDERS`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..calibration import CalibrationData
from ..devices import CHIP_SEED, Device, IdealDevice, RecordedDevice, make_chip
from ..likelihoods import LikelihoodProxy, ModelLikelihood
from ..physics import FourArmInterferometer, InterferometerModel, MachZehnder

__all__ = ["DEVICE_BUILDERS", "FAMILIES", "UPDATE_BUILDERS", "Family", "Variant", "make_variant"]


@dataclass(frozen=True)
class Family:
    """What is fixed for a device family: phases, outcomes, estimation box, control range, bound."""

    name: str
    n_phases: int
    n_outcomes: int
    low: np.ndarray
    high: np.ndarray
    control_low: np.ndarray
    control_high: np.ndarray
    bound: float  # Tr F_Q^-1: the bound on the summed variances is bound / N

    def ideal_model(self, visibility: float = 1.0) -> InterferometerModel:
        return MachZehnder(visibility) if self.name == "MZ" else FourArmInterferometer()


def _family(name: str, k: int, d: int, low, high, clow, chigh, bound) -> Family:
    return Family(name, k, d, np.full(k, low), np.full(k, high), np.full(k, clow), np.full(k, chigh), bound)


#: Families by (name, phase range). MZ: "full" = [0, 2 pi) needs feedback; "half" = [0, pi] does not.
FAMILIES: dict[tuple[str, str], Family] = {
    ("FourArm", "half"): _family("FourArm", 3, 10, 0.0, np.pi, -np.pi, 0.0, 2.5),
    ("MZ", "full"): _family("MZ", 1, 2, 0.0, 2 * np.pi, -np.pi, np.pi, 1.0),
    ("MZ", "half"): _family("MZ", 1, 2, 0.0, np.pi, -np.pi, np.pi, 1.0),
}


@dataclass
class Variant:
    """A fully built env configuration."""

    family: Family
    update: str
    device_name: str
    device: Device
    proxy: LikelihoodProxy
    n_particles: int
    fixed_particles: np.ndarray | None  # (M, k) fixed grid, or None for particles drawn from the prior
    resample: bool
    info: dict[str, Any] = field(default_factory=dict)
    #: For updates whose proxy has no Fisher information (the grid tables): builds the smooth model
    #: agents should use instead, on first use (e.g. the surrogate trained on the same calibration data).
    fisher_source: Callable[[], Any] | None = None

    def fisher_information(self, theta: np.ndarray) -> np.ndarray:
        """Classical Fisher information ``(..., k, k)`` at ``theta`` for agents (e.g. Fisher-greedy).

        The proxy's own where it has one (model, surrogate); otherwise that of :attr:`fisher_source`.
        """
        model = getattr(self, "_fisher_model", None)
        if model is None:
            model = self.proxy if self.fisher_source is None else self.fisher_source()
            if not callable(getattr(model, "fisher_information", None)):
                raise TypeError(f"update={self.update!r} offers no Fisher information ({model!r} has none)")
            self._fisher_model = model
        return model.fisher_information(theta)


def _check_choice(kind: str, value: Any, valid: list[str]) -> None:
    if not isinstance(value, str) or value not in valid:
        raise ValueError(f"unknown {kind} {value!r}; valid: {valid}")


def build_ideal_device(family: Family, visibility: float) -> Device:
    return IdealDevice(family.ideal_model(visibility))


def build_imperfect_device(family: Family, visibility: float) -> Device:
    """The project's published imperfect chip, ``make_chip(CHIP_SEED, family)``.

    It has its own visibility; ``visibility`` stays the ideal model's (the mismatched likelihood update).
    """
    return make_chip(CHIP_SEED, family=family.name)


#: Named devices: name -> builder(family, visibility) -> Device.
DEVICE_BUILDERS: dict[str, Callable[..., Device]] = {"ideal": build_ideal_device, "imperfect": build_imperfect_device}


def resolve_device(family: Family, device: Any, visibility: float) -> tuple[str, Device]:
    """``device`` is a name from :data:`DEVICE_BUILDERS`, a :class:`Device` object, or :class:`CalibrationData`
    (outcomes from its frequencies at the nearest grid point: a :class:`RecordedDevice`)."""
    if isinstance(device, CalibrationData):
        if device.family != family.name:
            raise ValueError(f"calibration data of family {device.family!r} cannot drive a {family.name} env")
        device = RecordedDevice(device)
    if isinstance(device, Device):
        if device.n_phases != family.n_phases or device.n_outcomes != family.n_outcomes:
            raise ValueError(
                f"device {device!r} has {device.n_phases} phases and {device.n_outcomes} outcomes; "
                f"{family.name} needs {family.n_phases} and {family.n_outcomes}"
            )
        return getattr(device, "name", type(device).__name__), device
    _check_choice("device", device, sorted(DEVICE_BUILDERS))
    return device, DEVICE_BUILDERS[device](family, visibility)


def grid_points_per_axis(n_particles: int, k: int) -> int:
    per_axis = round(n_particles ** (1.0 / k))
    if per_axis**k != n_particles:
        raise ValueError(f"a fixed grid needs n_particles = n ** {k}; got {n_particles}")
    return per_axis


def particle_layout(family: Family, particles: str, n_particles: int,
                    resample: bool | None) -> tuple[int, np.ndarray | None, bool]:
    """``(n_particles, fixed grid or None, resample)`` of a proxy that can be read anywhere in the box.

    ``particles="random"``: drawn from the prior at reset, Liu-West resampling by default;
    ``"grid"``: a fixed grid of cell centres, no resampling by default.
    """
    from ..beliefs import grid_particles

    _check_choice("particles", particles, ["grid", "random"])
    if not isinstance(n_particles, (int, np.integer)) or n_particles < 2:
        raise ValueError(f"n_particles must be an integer >= 2, got {n_particles!r}")
    fixed = None
    if particles == "grid":
        fixed = grid_particles(family.low, family.high, grid_points_per_axis(int(n_particles), family.n_phases))
    resample = (particles == "random") if resample is None else bool(resample)
    return int(n_particles), fixed, resample


def build_likelihood_update(family: Family, device: Device, visibility: float, particles: str, n_particles: int,
                            resample: bool | None, **options: Any) -> Variant:
    """``update="likelihood"``: the ideal model's likelihood (mismatched when the device is not ideal)."""
    if options:
        raise ValueError(f"update='likelihood' takes no options, got {sorted(options)}")
    n_particles, fixed, resample = particle_layout(family, particles, n_particles, resample)
    proxy = ModelLikelihood(family.ideal_model(visibility))
    return Variant(family, "likelihood", "", device, proxy, n_particles, fixed, resample)


#: Update variants: name -> builder(family, device, visibility, particles, n_particles, resample, **options).
UPDATE_BUILDERS: dict[str, Callable[..., Variant]] = {"likelihood": build_likelihood_update}

# Learned updates (interferometer_gym.learned): "learned" (the paper's NN posterior), "frequency"
# (the paper's "approx"), "surrogate" (a smooth network P(d | theta)) and "device" (the device's own
# likelihood, an oracle reference for simulated devices).
from ..learned import builders as _learned  # (at the end: the builders import this module lazily)

UPDATE_BUILDERS.update({
    "learned": _learned.build_learned_update,
    "frequency": _learned.build_frequency_update,
    "surrogate": _learned.build_surrogate_update,
    "device": _learned.build_device_update,
})


def make_variant(
    family_name: str,
    phase_range: str = "half",
    update: str = "likelihood",
    device: Any = "ideal",
    n_particles: int = 1000,
    particles: str = "random",
    resample: bool | None = None,
    visibility: float = 1.0,
    update_options: dict[str, Any] | None = None,
) -> Variant:
    """Build the variant named by the env kwargs (see the env cards for their meaning)."""
    ranges = sorted(r for f, r in FAMILIES if f == family_name)
    _check_choice("phase_range", phase_range, ranges)
    family = FAMILIES[(family_name, phase_range)]
    _check_choice("update", update, sorted(UPDATE_BUILDERS))
    device_name, device_obj = resolve_device(family, device, visibility)
    variant = UPDATE_BUILDERS[update](
        family, device_obj, visibility=visibility, particles=particles, n_particles=n_particles,
        resample=resample, **(update_options or {}),
    )
    variant.device_name = device_name
    return variant
