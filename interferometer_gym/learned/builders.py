"""Env variants of the learned updates: builders registered in ``envs.variants.UPDATE_BUILDERS``.

- ``update="learned"``: the paper's NN posterior, ``w_i <- w_i P_NN(g(phi_i + c) | d) / p(g(phi_i + c))``.
- ``update="frequency"``: the paper's "approx", ``w_i <- w_i f[d, g(phi_i + c)]`` (optionally smoothed).
- ``update="surrogate"``: a smooth network ``P(d | theta)``, free particles with Liu-West resampling.
- ``update="device"``: the device's own likelihood (:class:`~interferometer_gym.devices.DeviceLikelihood`),
  an oracle reference for simulated devices (on ``device="ideal"`` it equals ``update="likelihood"``).

**Particles.** ``learned`` and ``frequency`` read a table over the calibration grid at each particle.
``particles="calibration"`` (the default on ``-v0``, the paper): the particles are the grid points inside
the estimation box (:func:`~interferometer_gym.learned.table.grid_points_in_box`: FourArm ``(N_phi / 2)^3 =
1000``, MZ ``[0, pi]`` grid 100, MZ ``[0, 2 pi)`` grid 200), fixed, with no resampling; ``n_particles`` and
``resample`` do not apply and passing one is an error. ``particles="random"`` (the default on ``-v1``) or
``"grid"``: particles as for ``update="likelihood"`` (1000 drawn from the prior, resampled by the version's
resampler), which read the table between grid points (``interpolation`` ``"linear"`` by default). Why v1
moves the cloud: a fixed grid cannot hold a posterior narrower than its spacing, and the cloud that moves
lets the robust resampler serve the learned updates too (docs/design.md §4). ``surrogate`` and ``device``
take the particle kwargs as ``update="likelihood"`` does.

**Where the data come from** (first that applies):

1. ``update_options={"posterior": NNPosterior}`` (learned) / ``{"surrogate": SurrogateLikelihood}``;
2. ``update_options={"data": CalibrationData}``: the frequencies of that grid; the NN posterior and
   the surrogate are trained on it at construction (seed ``update_options["seed"]``, default 0;
   FourArm: one to two minutes each on 2 cores; cached per process, so further envs on the same
   data are cheap);
3. ``device=<CalibrationData>`` (a :class:`~interferometer_gym.devices.RecordedDevice`): as 2. with
   the recorded data themselves, so the outcomes and the update come from the same recording. The
   paper's offline protocol uses two recordings: pass the training recording as
   ``update_options={"data": ...}`` and the high-statistics one as ``device``;
4. the data and networks shipped in the package (:data:`SHIPPED_SETS`), chosen by family, phase
   range and device: the device must be the one the set was recorded on (``device="ideal"`` with
   visibility 1, or ``device="imperfect"``; matched by the device's description and knobs);
5. otherwise ``ValueError`` (e.g. an unshipped device object: collect a grid from it with
   :func:`~interferometer_gym.calibration.collect` and pass it as ``update_options={"data": ...}``).

``update="surrogate"`` takes ``evaluation``: ``"table"`` (the network tabulated on a fine periodic grid
and interpolated, :class:`~interferometer_gym.learned.surrogate_table.TabulatedSurrogate`; the default for
a surrogate trained on a periodic grid) or ``"network"`` (the network at every particle; the default
otherwise, e.g. MZ on ``[0, pi]``).
Other options: ``interpolation`` (``"nearest"``, the paper's and the default on the calibration grid's
points, or ``"linear"``, the default elsewhere) for ``learned`` and ``frequency``; ``smoothing`` (additive
alpha, default 0 = raw) for ``frequency``.
Loading is cached per process (:func:`functools.lru_cache`), so constructing envs stays cheap.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cache, partial
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import CalibrationData, GridSpec, RecordedDevice
from ..devices import Device, DeviceLikelihood
from ..families import Family, family_spec
from ..validation import check_choice, check_non_negative_int
from ..variant import CALIBRATION, Variant, particle_layout
from .frequency import frequency_likelihood
from .nn_posterior import NNPosterior
from .surrogate import SurrogateLikelihood
from .surrogate_table import TabulatedSurrogate
from .table import INTERPOLATIONS, grid_points_in_box

__all__ = [
    "DATA_DIR",
    "SHIPPED_SETS",
    "ShippedSet",
    "build_device_update",
    "build_frequency_update",
    "build_learned_update",
    "build_surrogate_update",
    "load_shipped_data",
    "load_shipped_posterior",
    "load_shipped_surrogate",
    "shipped_file",
]

#: Folder of the shipped calibration grids and trained networks.
DATA_DIR = Path(__file__).resolve().parent.parent / "data" / "learned"


@dataclass(frozen=True)
class ShippedSet:
    """A calibration grid shipped with the package, and the networks trained on it (same ``seed``)."""

    name: str
    family: str
    phase_range: str
    device: str  # a DEVICE_BUILDERS name
    points_per_axis: int
    low: float
    high: float
    periodic: bool
    repetitions: int
    seed: int

    @property
    def grid(self) -> GridSpec:
        n_phases = family_spec(self.family).at(self.phase_range).n_phases
        return GridSpec(n_phases, self.points_per_axis, self.low, self.high, self.periodic)


_PI = float(np.pi)
#: What ``scripts/make_package_data.py`` builds: MZ Fig. 2a (N_phi = 100 on [0, pi], r = 10), MZ on
#: [0, 2 pi) (N_phi = 200, r = 1000), FourArm (N_phi = 20 on [-pi, pi)^3, r = 1000); each on the ideal
#: device and on the project's imperfect chip.
SHIPPED_SETS: tuple[ShippedSet, ...] = (
    ShippedSet("mz-half-ideal", "MZ", "half", "ideal", 100, 0.0, _PI, False, 10, 101),
    ShippedSet("mz-half-imperfect", "MZ", "half", "imperfect", 100, 0.0, _PI, False, 10, 102),
    ShippedSet("mz-full-ideal", "MZ", "full", "ideal", 200, 0.0, 2 * _PI, True, 1000, 103),
    ShippedSet("mz-full-imperfect", "MZ", "full", "imperfect", 200, 0.0, 2 * _PI, True, 1000, 104),
    ShippedSet("fourarm-ideal", "FourArm", "half", "ideal", 20, -_PI, _PI, True, 1000, 105),
    ShippedSet("fourarm-imperfect", "FourArm", "half", "imperfect", 20, -_PI, _PI, True, 1000, 106),
)
_KINDS = ("calibration", "nn", "surrogate")


def shipped_file(name: str, kind: str) -> Path:
    """Path of a shipped file: ``kind`` is ``"calibration"``, ``"nn"`` or ``"surrogate"``."""
    if kind not in _KINDS:
        raise ValueError(f"unknown kind {kind!r}; valid: {list(_KINDS)}")
    return DATA_DIR / f"{name}.{kind}.npz"


def _shipped_family(name: str) -> str:
    return next(s.family for s in SHIPPED_SETS if s.name == name)


@cache
def load_shipped_data(name: str) -> CalibrationData:
    """The shipped calibration grid ``name`` (cached per process)."""
    return CalibrationData.load(shipped_file(name, "calibration"))


@cache
def load_shipped_posterior(name: str) -> NNPosterior:
    """The NN posterior trained on the shipped grid ``name`` (cached per process)."""
    return NNPosterior.load(shipped_file(name, "nn"), family=_shipped_family(name))


@cache
def load_shipped_surrogate(name: str) -> SurrogateLikelihood:
    """The surrogate likelihood trained on the shipped grid ``name`` (cached per process)."""
    return SurrogateLikelihood.load(shipped_file(name, "surrogate"), family=_shipped_family(name))


#: ``update_options["evaluation"]`` of ``update="surrogate"``: the network's table
#: (:mod:`~interferometer_gym.learned.surrogate_table`: about 30x the network's env steps per second on FourArm,
#: with the network's accuracy) or the network itself. The default is the table for a surrogate trained on
#: a periodic grid and the network otherwise (a table needs a periodic function of the settings).
SURROGATE_EVALUATIONS = ("table", "network")


@cache
def tabulated(surrogate: SurrogateLikelihood) -> TabulatedSurrogate:
    """The table of ``surrogate`` (built once per surrogate and process: a few seconds for FourArm)."""
    return TabulatedSurrogate(surrogate)


# -- choosing the data ----------------------------------------------------------------------------
def _params_json(params: Any) -> str:
    return json.dumps(params, sort_keys=True)


def _shipped_set(family: Family, device: Device) -> ShippedSet:
    """The shipped set recorded on ``device`` for this family and phase range, or ``ValueError``."""
    phase_range = family.phase_range
    candidates = [s for s in SHIPPED_SETS if s.family == family.name and s.phase_range == phase_range]
    signature = (repr(device), _params_json(getattr(device, "params", None)))
    for candidate in candidates:
        meta = load_shipped_data(candidate.name).metadata
        if (meta["device"], _params_json(meta.get("device_params"))) == signature:
            return candidate
    raise ValueError(
        f"no shipped calibration data for {family.name} (phase_range={phase_range!r}) on device {device!r}; "
        f"shipped devices: {[load_shipped_data(c.name).metadata['device'] for c in candidates]}. Collect a grid "
        f"from your device (interferometer_gym.calibration.collect, or scripts/calibrate.py) and pass it as "
        f"update_options={{'data': data}}"
    )


def _fingerprint(data: CalibrationData) -> str:
    digest = hashlib.sha1(np.ascontiguousarray(data.settings).tobytes())
    digest.update(np.ascontiguousarray(data.counts).tobytes())
    digest.update(json.dumps(data.metadata, sort_keys=True, default=str).encode())
    return digest.hexdigest()


_TRAINED: dict[tuple[str, str, int], Any] = {}


def _trained(kind: str, data: CalibrationData, seed: int) -> Any:
    """An NN posterior or surrogate trained on ``data`` with ``seed``, trained once per process."""
    key = (kind, _fingerprint(data), seed)
    if key not in _TRAINED:
        model = NNPosterior if kind == "nn" else SurrogateLikelihood
        _TRAINED[key] = model.train(data, seed=seed, progress=False)
    return _TRAINED[key]


def _options(update: str, options: dict[str, Any], valid: tuple[str, ...]) -> dict[str, Any]:
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(f"update={update!r} got unknown update_options {unknown}; valid: {sorted(valid)}")
    if "interpolation" in options:
        check_choice("interpolation", options["interpolation"], INTERPOLATIONS)
    if "seed" in options:
        check_non_negative_int("update_options seed", options["seed"])
    return options


def _check_data(family: Family, data: Any, what: str = "data") -> CalibrationData:
    if not isinstance(data, CalibrationData):
        raise TypeError(f"update_options {what!r} must be CalibrationData, got {type(data).__name__}")
    _check_family(family, data.family, data.n_outcomes, what)
    return data


def _check_family(family: Family, name: str, n_outcomes: int, what: str) -> None:
    if name != family.name or n_outcomes != family.n_outcomes:
        raise ValueError(f"{what} is for family {name!r} ({n_outcomes} outcomes); this env is {family.name} "
                         f"({family.n_outcomes} outcomes)")


def _data_source(family: Family, device: Device, options: dict[str, Any]) -> tuple[str, CalibrationData | None,
                                                                                    ShippedSet | None]:
    """``(description, data to use or train on, shipped set)``: steps 2-4 of the module docstring."""
    if "data" in options:
        return "update_options data", _check_data(family, options["data"]), None
    if isinstance(device, RecordedDevice):
        return "the recorded device's data", _check_data(family, device.data, "device data"), None
    shipped = _shipped_set(family, device)
    return f"shipped set {shipped.name!r}", None, shipped


def _network(family: Family, device: Device, options: dict[str, Any], key: str, cls: type, load_shipped: Any,
             kind: str) -> tuple[str, Any]:
    """``(source, network)``: ``update_options[key]`` if given, else trained on the data or loaded from the package."""
    if key in options:
        network = options[key]
        if not isinstance(network, cls):
            raise TypeError(f"update_options {key!r} must be a {cls.__name__}, got {type(network).__name__}")
        _check_family(family, network.family, network.n_outcomes, f"the {cls.__name__}")
        return f"update_options {key}", network
    source, data, shipped = _data_source(family, device, options)
    if shipped and "seed" in options:  # refused, not ignored
        raise ValueError(f"update_options seed={options['seed']!r} seeds the training on update_options data (or a "
                         f"recorded device); the {source}'s networks are already trained")
    return source, load_shipped(shipped.name) if shipped else _trained(kind, data, int(options.get("seed", 0)))


def _grid_particles(family: Family, grid: GridSpec) -> np.ndarray:
    """Calibration grid points in the estimation box; a non-periodic grid must cover the box."""
    if grid.n_phases != family.n_phases:
        raise ValueError(f"the calibration grid has {grid.n_phases} phases; {family.name} needs {family.n_phases}")
    if not grid.periodic and (grid.low > family.low.min() + 1e-9 or grid.high < family.high.max() - 1e-9):
        raise ValueError(f"the non-periodic calibration grid [{grid.low}, {grid.high}] does not cover the estimation "
                         f"box [{family.low.min()}, {family.high.max()}]")
    return grid_points_in_box(grid, family.low, family.high)


def _surrogate(family: Family, device: Device, options: dict[str, Any]) -> SurrogateLikelihood:
    """The surrogate of the calibration data named by ``options``, ``device`` or the package."""
    return _network(family, device, options, "surrogate", SurrogateLikelihood, load_shipped_surrogate, "surrogate")[1]


def _surrogate_fisher(family: Family, device: Device, options: dict[str, Any]) -> Any:
    """That surrogate, tabulated where a table applies (periodic grid, 1 or 3 phases): its interpolated
    Fisher information costs a small fraction of the network's."""
    network = _surrogate(family, device, options)
    return tabulated(network) if network.features.periodic and network.n_phases in (1, 3) else network


def _surrogate_source(family: Family, device: Device, options: dict[str, Any]) -> partial[Any]:
    """The Fisher-information model of a table update, built on first call (:func:`_surrogate_fisher`).

    A ``partial`` of a module-level function, not a closure, so that the variant (and its env) pickles.
    """
    data_options = {key: options[key] for key in ("data", "seed") if key in options}
    return partial(_surrogate_fisher, family, device, data_options)


#: The updates that read a table over the calibration grid; ``particles=None`` is the env version's
#: ``table_particles`` for them (``families.ENV_VERSIONS``).
TABLE_UPDATES = ("learned", "frequency")


# -- builders -------------------------------------------------------------------------------------
def _table_variant(update: str, family: Family, device: Device, options: dict[str, Any], table_proxy: Any,
                   grid: GridSpec, info: dict[str, Any], *, particles: str, n_particles: int,
                   resample: bool | str) -> Variant:
    """A table update's variant: on the calibration grid's points (``particles="calibration"``, fixed, no
    resampling: the paper), or on particles laid out as for ``update="likelihood"`` (``"random"``: a cloud that
    moves, resampled; ``"grid"``), which read the table between its points; ``particles`` is resolved by
    :func:`~interferometer_gym.envs.variants.make_variant` (None: the env version's ``table_particles``).
    ``table_proxy(interpolation)`` builds the proxy; the default interpolation is ``"nearest"`` on the
    calibration grid (the paper) and ``"linear"`` elsewhere (a particle between grid points reads the table
    there)."""
    on_calibration = particles == CALIBRATION
    interpolation = options.get("interpolation", "nearest" if on_calibration else "linear")
    info = {**info, "particles": particles, "interpolation": interpolation}
    if on_calibration:  # make_variant has refused n_particles and resample (they do not apply)
        fixed = _grid_particles(family, grid)
        n_particles, resampler = len(fixed), None
    else:
        n_particles, fixed, resampler = particle_layout(family, particles, n_particles, resample)
    return Variant(family, update, "", device, table_proxy(interpolation), n_particles, fixed, resampler, info,
                   fisher_source=_surrogate_source(family, device, options))


def build_learned_update(family: Family, device: Device, options: dict[str, Any], *, particles: str,
                         n_particles: int, resample: bool | str) -> Variant:
    """``update="learned"``: the paper's NN posterior (see the module docstring for the options and particles)."""
    options = _options("learned", options, ("posterior", "data", "interpolation", "seed"))
    source, posterior = _network(family, device, options, "posterior", NNPosterior, load_shipped_posterior, "nn")
    return _table_variant("learned", family, device, options, posterior.proxy, posterior.grid,
                          {"source": source, "posterior": repr(posterior)}, particles=particles,
                          n_particles=n_particles, resample=resample)


def build_frequency_update(family: Family, device: Device, options: dict[str, Any], *, particles: str,
                           n_particles: int, resample: bool | str) -> Variant:
    """``update="frequency"``: the calibration frequencies, raw or smoothed (``smoothing`` alpha)."""
    options = _options("frequency", options, ("data", "interpolation", "smoothing"))
    source, data, shipped = _data_source(family, device, options)
    data = load_shipped_data(shipped.name) if shipped else data
    smoothing = options.get("smoothing", 0.0)
    return _table_variant("frequency", family, device, options, partial(frequency_likelihood, data, smoothing),
                          data.grid, {"source": source, "smoothing": float(smoothing), "data": repr(data)},
                          particles=particles, n_particles=n_particles, resample=resample)


def build_surrogate_update(family: Family, device: Device, options: dict[str, Any], *, particles: str | None,
                           n_particles: int, resample: bool | str) -> Variant:
    """``update="surrogate"``: a smooth network ``P(d | theta)``; particle kwargs as for ``update="likelihood"``."""
    options = _options("surrogate", options, ("surrogate", "data", "seed", "evaluation"))
    if "evaluation" in options:
        check_choice("surrogate evaluation", options["evaluation"], SURROGATE_EVALUATIONS)
    source, surrogate = _network(family, device, options, "surrogate", SurrogateLikelihood, load_shipped_surrogate,
                                 "surrogate")
    evaluation = options.get("evaluation", "table" if surrogate.features.periodic else "network")
    proxy = surrogate if evaluation == "network" else tabulated(surrogate)
    n_particles, fixed, resample = particle_layout(family, particles, n_particles, resample)
    info = {"source": source, "surrogate": repr(surrogate), "evaluation": evaluation}
    return Variant(family, "surrogate", "", device, proxy, n_particles, fixed, resample, info)


def build_device_update(family: Family, device: Device, options: dict[str, Any], *, particles: str | None,
                        n_particles: int, resample: bool | str) -> Variant:
    """``update="device"``: the device's own likelihood, an oracle reference; particle kwargs as for
    ``"likelihood"``."""
    if options:
        raise ValueError(f"update='device' takes no update_options, got {sorted(options)}")
    n_particles, fixed, resample = particle_layout(family, particles, n_particles, resample)
    return Variant(family, "device", "", device, DeviceLikelihood(device), n_particles, fixed, resample)
