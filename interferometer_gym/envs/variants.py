"""Env variants: one place that turns env kwargs into (device, likelihood proxy, particles).

An env is a device + a belief + a reward. Everything that differs between configurations lives in
a :class:`~interferometer_gym.variant.Variant`, built by :func:`make_variant` from a
:class:`~interferometer_gym.families.Family` (a preset's, from the family table, or a user model's
for ``Interferometer-v0``) and the env kwargs.
New update variants register a builder in :data:`UPDATE_BUILDERS`; new named devices in
:data:`DEVICE_BUILDERS`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from ..calibration import CalibrationData, RecordedDevice
from ..devices import CHIP_SEED, Device, IdealDevice, make_chip
from ..families import FAMILIES, Family, family_spec
from ..learned import builders as _learned
from ..likelihoods import ModelLikelihood
from ..variant import Variant, check_choice, particle_layout

__all__ = ["DEVICE_BUILDERS", "FAMILIES", "UPDATE_BUILDERS", "Family", "Variant", "make_variant"]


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
    check_choice("device", device, sorted(DEVICE_BUILDERS))
    return device, DEVICE_BUILDERS[device](family, visibility)


def build_likelihood_update(family: Family, device: Device, visibility: float, particles: str, n_particles: int,
                            resample: bool | None, **options: Any) -> Variant:
    """``update="likelihood"``: the ideal model's likelihood (mismatched when the device is not ideal)."""
    if options:
        raise ValueError(f"update='likelihood' takes no options, got {sorted(options)}")
    n_particles, fixed, resample = particle_layout(family, particles, n_particles, resample)
    proxy = ModelLikelihood(family.ideal_model(visibility))
    return Variant(family, "likelihood", "", device, proxy, n_particles, fixed, resample)


#: Update variants: name -> builder(family, device, visibility, particles, n_particles, resample, **options).
#: Besides the model's likelihood, the learned updates (interferometer_gym.learned): "learned" (the paper's
#: NN posterior), "frequency" (the paper's "approx"), "surrogate" (a smooth network P(d | theta)) and
#: "device" (the device's own likelihood, an oracle reference for simulated devices).
UPDATE_BUILDERS: dict[str, Callable[..., Variant]] = {
    "likelihood": build_likelihood_update,
    "learned": _learned.build_learned_update,
    "frequency": _learned.build_frequency_update,
    "surrogate": _learned.build_surrogate_update,
    "device": _learned.build_device_update,
}


def make_variant(
    family: Family | str,
    phase_range: str | None = None,
    update: str = "likelihood",
    device: Any = "ideal",
    n_particles: int = 1000,
    particles: str = "random",
    resample: bool | None = None,
    visibility: float = 1.0,
    update_options: dict[str, Any] | None = None,
) -> Variant:
    """Build the variant named by the env kwargs (see the env cards for their meaning).

    ``family`` is a :class:`Family` (e.g. :func:`~interferometer_gym.families.custom_family` of a user
    model; ``phase_range`` must then be None) or the name of a shipped family, taken at ``phase_range``
    (None: its default range).
    """
    if isinstance(family, str):
        family = family_spec(family).at(phase_range)
    elif phase_range is not None:
        raise ValueError(f"phase_range={phase_range!r} applies to a family name, not to a Family object")
    check_choice("update", update, sorted(UPDATE_BUILDERS))
    device_name, device_obj = resolve_device(family, device, visibility)
    variant = UPDATE_BUILDERS[update](
        family, device_obj, visibility=visibility, particles=particles, n_particles=n_particles,
        resample=resample, **(update_options or {}),
    )
    variant.device_name = device_name
    return variant
