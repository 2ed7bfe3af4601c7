"""Calibration data: a grid of settings x outcome counts, its file formats, its collection from a device and
its replay as a device (:class:`RecordedDevice`) (docs/design.md §4).

A calibration data set is what an experimentalist records on a device: at each setting ``theta_j``
of a regular grid, the device is probed ``r`` times and the outcome counts ``counts[j, d]`` are kept.
Learned updates (NN posterior, frequencies, surrogate) and the recorded-data device are built from it.

The grid is regular, the same on every axis, and stored in a fixed order (the LAST axis varies
fastest, as :func:`regular_grid` makes it):

- periodic grids cover one full period ``[low, low + 2 pi)`` without endpoint (``high = low + 2 pi``);
- non-periodic grids run from ``low`` to ``high`` with both ends included.

File formats (``.npz`` and CSV) are documented in ``docs/calibration-format.md``.
"""

from __future__ import annotations

import array
import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from .devices import Device
from .families import FAMILY_SPECS, family_spec
from .files import atomic_write
from .loading import FileFormatError, open_npz, parse_json, read_text
from .physics import InterferometerModel, as_settings
from .validation import check_labels, check_positive_int

__all__ = [
    "FORMAT_VERSION",
    "REQUIRED_METADATA",
    "CalibrationData",
    "GridSpec",
    "RecordedDevice",
    "collect",
    "family_model",
    "infer_grid",
    "open_for_writing",
    "regular_grid",
]

#: Version of the ``.npz`` schema written by :meth:`CalibrationData.save`.
FORMAT_VERSION = 1
#: Keys every calibration data set's metadata carries.
REQUIRED_METADATA = ("family", "low", "high", "points_per_axis", "periodic", "repetitions", "device", "seed")
#: Keys of the ``.npz`` file.
NPZ_KEYS = ("settings", "counts", "outcome_labels", "metadata_json", "format_version")
#: Settings may differ from the exact grid by this fraction of the grid spacing (lab values are rounded).
GRID_TOLERANCE = 1e-3
#: Prefix of the optional metadata line of a CSV file.
CSV_METADATA_PREFIX = "# metadata:"
#: Largest count (and row total) an int64 holds.
MAX_COUNT = np.iinfo(np.int64).max
TWO_PI = 2.0 * np.pi


def regular_grid(points_per_axis: int, low: float, high: float, n_phases: int, endpoint: bool) -> np.ndarray:
    """Settings of a regular grid, shape ``(points_per_axis ** n_phases, n_phases)``, the LAST axis fastest.

    Each axis is ``np.linspace(low, high, points_per_axis, endpoint=endpoint)``. Paper grids:
    FourArm ``regular_grid(20, -pi, pi, 3, endpoint=False)`` (8000 points), MZ Fig. 2a
    ``regular_grid(100, 0, pi, 1, endpoint=True)`` (spacing pi / 99), MZ full period
    ``regular_grid(200, 0, 2 pi, 1, endpoint=False)``.
    """
    check_positive_int("points_per_axis", points_per_axis)
    check_positive_int("n_phases", n_phases)
    if not (np.isfinite(low) and np.isfinite(high) and high > low):
        raise ValueError(f"the grid needs finite low < high, got low={low}, high={high}")
    axis = np.linspace(float(low), float(high), int(points_per_axis), endpoint=bool(endpoint))
    mesh = np.meshgrid(*([axis] * int(n_phases)), indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1)


def infer_grid(settings: np.ndarray) -> dict[str, Any]:
    """Grid metadata (``low``, ``high``, ``points_per_axis``, ``periodic``) of settings that form a regular grid.

    The grid is periodic when ``points_per_axis`` steps span 2 pi (within :data:`GRID_TOLERANCE` of a
    step). The row order is not used; :meth:`CalibrationData.validate` checks the result.
    """
    settings = np.asarray(settings, dtype=float)
    if settings.ndim != 2 or settings.shape[0] < 2:
        raise ValueError(f"settings must have shape (M, k) with M >= 2, got {settings.shape}")
    if not np.all(np.isfinite(settings)):
        raise ValueError("settings contain NaN or infinite values")
    n_settings, k = settings.shape
    points = round(n_settings ** (1.0 / k))
    if points**k != n_settings:
        raise ValueError(f"{n_settings} settings of {k} phases cannot be a regular grid (not a {k}-th power)")
    low, last = float(settings.min()), float(settings.max())
    if last <= low:
        raise ValueError(f"settings do not span a range (all equal to {low}): not a grid")
    step = (last - low) / (points - 1)
    periodic = bool(abs(points * step - TWO_PI) <= GRID_TOLERANCE * step)
    return {"low": low, "high": low + TWO_PI if periodic else last, "points_per_axis": points, "periodic": periodic}


@dataclass(frozen=True)
class GridSpec:
    """A regular grid, equal on every axis: the lookup shared by calibration data and everything built on it.

    Periodic grids cover ``[low, low + 2 pi)`` (``high = low + 2 pi``, no endpoint); non-periodic grids
    run from ``low`` to ``high`` inclusive.
    """

    n_phases: int
    points_per_axis: int
    low: float
    high: float
    periodic: bool

    def __post_init__(self) -> None:
        n_phases, points = self.n_phases, self.points_per_axis
        if not (isinstance(n_phases, (int, np.integer)) and isinstance(points, (int, np.integer))
                and not isinstance(n_phases, bool) and not isinstance(points, bool) and n_phases >= 1 and points >= 2):
            raise ValueError(f"a grid needs integers n_phases >= 1 and points_per_axis >= 2, got {n_phases!r} "
                             f"and {points!r}")
        if not (_is_number(self.low) and _is_number(self.high) and np.isfinite(self.low) and np.isfinite(self.high)
                and self.high > self.low) or not isinstance(self.periodic, (bool, np.bool_)):
            raise ValueError(f"a grid needs finite numbers low < high and a bool periodic, got low={self.low!r}, "
                             f"high={self.high!r}, periodic={self.periodic!r}")

    @classmethod
    def from_metadata(cls, metadata: dict[str, Any], n_phases: int) -> GridSpec:
        return cls(int(n_phases), int(metadata["points_per_axis"]), float(metadata["low"]),
                   float(metadata["high"]), bool(metadata["periodic"]))

    @property
    def n_points(self) -> int:
        """Number of grid points, ``points_per_axis ** n_phases``."""
        return self.points_per_axis**self.n_phases

    @property
    def step(self) -> float:
        """Grid spacing."""
        n = self.points_per_axis
        return (self.high - self.low) / (n if self.periodic else n - 1)

    @property
    def axis(self) -> np.ndarray:
        """The 1-D axis (the same for every phase)."""
        return np.linspace(self.low, self.high, self.points_per_axis, endpoint=not self.periodic)

    def settings(self) -> np.ndarray:
        """All grid points in grid order (last axis fastest), shape ``(points_per_axis ** n_phases, n_phases)``."""
        return regular_grid(self.points_per_axis, self.low, self.high, self.n_phases, endpoint=not self.periodic)

    def axis_indices(self, theta: np.ndarray) -> np.ndarray:
        """Nearest grid index on each axis, shape ``(..., k)``: periodic grids wrap ``theta`` modulo 2 pi,
        non-periodic grids take the nearest point within ``[low, high]`` (outside maps to the end points)."""
        theta = np.asarray(theta, dtype=float)
        if theta.ndim == 0 or theta.shape[-1] != self.n_phases:
            raise ValueError(f"theta must have shape (..., {self.n_phases}), got {theta.shape}")
        if not np.all(np.isfinite(theta)):
            raise ValueError("theta contains NaN or infinite values")
        n = self.points_per_axis
        index = np.rint((theta - self.low) / self.step).astype(np.int64)
        return np.mod(index, n) if self.periodic else np.clip(index, 0, n - 1)

    def nearest_index(self, theta: np.ndarray) -> np.ndarray:
        """Flat index (grid order) of the grid point nearest to each setting in ``theta``, shape ``(...)``."""
        strides = self.points_per_axis ** np.arange(self.n_phases - 1, -1, -1)
        return self.axis_indices(theta) @ strides


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"metadata value {value!r} of type {type(value).__name__} is not JSON-serialisable")


def open_for_writing(path: str | Path, overwrite: bool, binary: bool = True):
    """``with open_for_writing(path, overwrite) as handle:`` write ``path`` atomically (``files.atomic_write``).

    Refuses (``FileExistsError``) to replace an existing file unless ``overwrite``, also one that appears
    while writing; a write that fails leaves the old file (or no file) and no temporary file.
    """
    return atomic_write(path, overwrite, "wb" if binary else "w", **({} if binary else {"newline": ""}))


class CalibrationData:
    """A calibration grid: ``settings`` (M, k), ``counts`` (M, D) int64, ``outcome_labels`` (D distinct non-empty
    strings naming the count columns, in the family's outcome order), ``metadata``.

    ``metadata`` holds at least :data:`REQUIRED_METADATA`: ``family`` (a name of ``families.FAMILY_SPECS``), the grid
    (``low``, ``high``, ``points_per_axis``, ``periodic``; see the module docstring), ``repetitions``
    (probes per setting, or None when rows differ), ``device`` (a description) and ``seed`` (or None).
    Any further JSON-serialisable keys are kept. Construction validates everything (:meth:`validate`)
    and raises ``ValueError`` naming the problem.
    """

    def __init__(self, settings: Any, counts: Any, outcome_labels: Sequence[str], metadata: dict[str, Any]):
        if not isinstance(metadata, dict):
            raise TypeError(f"metadata must be a dict, got {type(metadata).__name__}")
        self.settings = np.array(settings, dtype=float)
        self.counts = _as_counts(counts)
        # names of the count columns: distinct non-empty strings, never coerced (``(0, 1)`` is refused)
        self.outcome_labels = check_labels("outcome_labels", outcome_labels)
        self.metadata = dict(metadata)
        self.validate()

    # -- shape ------------------------------------------------------------------------------------
    @property
    def n_settings(self) -> int:
        return self.settings.shape[0]

    @property
    def n_phases(self) -> int:
        return self.settings.shape[1]

    @property
    def n_outcomes(self) -> int:
        return self.counts.shape[1]

    @property
    def family(self) -> str:
        return self.metadata["family"]

    @property
    def periodic(self) -> bool:
        return bool(self.metadata["periodic"])

    @property
    def points_per_axis(self) -> int:
        return int(self.metadata["points_per_axis"])

    @property
    def frequencies(self) -> np.ndarray:
        """Relative frequencies ``counts / row totals``, shape (M, D)."""
        return self.counts / self.counts.sum(axis=1, keepdims=True)

    @property
    def grid(self) -> GridSpec:
        """The grid the metadata describes (axes, spacing, nearest-point lookup)."""
        return GridSpec.from_metadata(self.metadata, self.n_phases)

    @property
    def axes(self) -> list[np.ndarray]:
        """The k 1-D grid axes (equal for every phase)."""
        axis = self.grid.axis
        return [axis.copy() for _ in range(self.n_phases)]

    def axis_indices(self, theta: np.ndarray) -> np.ndarray:
        """Nearest grid index on each axis, shape ``(..., k)`` (see :meth:`GridSpec.axis_indices`)."""
        return self.grid.axis_indices(theta)

    def nearest_index(self, theta: np.ndarray) -> np.ndarray:
        """Row of :attr:`settings` nearest to each setting in ``theta`` (shape ``(..., k)``), shape ``(...)``.

        Periodic grids wrap ``theta`` modulo 2 pi; non-periodic grids take the nearest point within range.
        """
        return self.grid.nearest_index(theta)

    # -- validation -------------------------------------------------------------------------------
    def validate(self) -> None:
        """Check shapes, counts, labels, metadata and that the settings are the grid the metadata describes."""
        settings, counts = self.settings, self.counts
        model = _check_metadata(self.metadata)
        if settings.ndim != 2 or settings.shape[1] != model.n_phases:
            raise ValueError(
                f"settings must have shape (M, {model.n_phases}) for family {model.name}, got {settings.shape}"
            )
        if not np.all(np.isfinite(settings)):
            rows = np.flatnonzero(~np.all(np.isfinite(settings), axis=1))
            raise ValueError(f"settings contain NaN or infinite values (rows {rows[:5].tolist()})")
        if counts.shape[0] != settings.shape[0]:
            raise ValueError(f"counts has {counts.shape[0]} rows but settings has {settings.shape[0]} (shape mismatch)")
        if counts.shape[1] != model.n_outcomes:
            raise ValueError(
                f"family {model.name} has {model.n_outcomes} outcomes, but counts has {counts.shape[1]} columns"
            )
        if len(self.outcome_labels) != counts.shape[1]:
            raise ValueError(f"{len(self.outcome_labels)} outcome labels for {counts.shape[1]} count columns")
        totals = counts.sum(axis=1)
        if np.any(totals == 0):
            rows = np.flatnonzero(totals == 0)
            raise ValueError(f"{rows.size} settings have no counts at all (rows {rows[:5].tolist()})")
        self._check_repetitions(totals)
        _check_grid_size(self.metadata, model.n_phases, settings.shape[0])
        grid = self.grid
        expected = grid.settings()
        error = np.abs(settings - expected).max()
        if error > GRID_TOLERANCE * grid.step:
            raise ValueError(
                f"settings are not the regular grid of the metadata in order (last axis fastest): max deviation "
                f"{error:.3g} rad > {GRID_TOLERANCE} x spacing {grid.step:.3g}"
            )

    def _check_repetitions(self, totals: np.ndarray) -> None:
        meta = self.metadata
        reps = meta["repetitions"]
        if reps is not None:
            if _whole_number(reps) is None or reps < 1:
                raise ValueError(f"metadata repetitions must be a positive integer or None, got {reps!r}")
            meta["repetitions"] = _whole_number(reps)
            if np.any(totals != reps):
                raise ValueError(
                    f"metadata says {reps} repetitions per setting, but row totals range "
                    f"{totals.min()}..{totals.max()} (set repetitions=None for unequal rows)"
                )

    # -- files ------------------------------------------------------------------------------------
    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write the ``.npz`` schema (``docs/calibration-format.md``); refuse to replace a file unless ``overwrite``."""
        path = Path(path)
        arrays = {
            "settings": self.settings,
            "counts": self.counts,
            "outcome_labels": np.array(self.outcome_labels, dtype=str),
            "metadata_json": np.array(json.dumps(self.metadata, default=_json_default, sort_keys=True)),
            "format_version": np.array(FORMAT_VERSION),
        }
        with open_for_writing(path, overwrite, binary=True) as handle:
            np.savez_compressed(handle, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> CalibrationData:
        """Read and validate a ``.npz`` file written by :meth:`save` (or by hand, following the schema).

        The metadata are checked first, then each array's header against the shape they imply, and
        only then are the arrays read (``interferometer_gym.loading``). Any problem raises
        :class:`~interferometer_gym.loading.FileFormatError` (a ``ValueError``) naming the file.
        """
        path = Path(path)
        with open_npz(path, "calibration") as archive:
            missing = [key for key in NPZ_KEYS if key not in archive]
            if missing:
                raise archive.error(f"lacks keys {missing}; a calibration file holds {list(NPZ_KEYS)}")
            version = archive.read("format_version", "iu", ()).item()
            if version != FORMAT_VERSION:
                raise archive.error(f"has format_version {version}; this package reads version {FORMAT_VERSION}")
            metadata = archive.read_json("metadata_json")
            if not isinstance(metadata, dict):
                raise archive.error(f"metadata_json must hold a JSON object, got {type(metadata).__name__}")
            try:
                model = _check_metadata(metadata)
            except ValueError as err:
                raise archive.error(str(err)) from None
            n_settings = archive.shape("settings")[0] if archive.shape("settings") else 0
            try:
                _check_grid_size(metadata, model.n_phases, n_settings)
            except ValueError as err:
                raise archive.error(str(err)) from None
            settings = archive.read("settings", "iuf", (n_settings, model.n_phases))
            counts = archive.read("counts", "iuf", (n_settings, model.n_outcomes))
            labels = archive.read("outcome_labels", "U", (model.n_outcomes,))
            try:
                return cls(settings, counts, labels.tolist(), metadata)
            except ValueError as err:
                raise archive.error(str(err)) from None

    def to_csv(self, path: str | Path, overwrite: bool = False, setting_names: Sequence[str] | None = None) -> Path:
        """Write the CSV import format, with the metadata on a leading ``# metadata: {json}`` line."""
        path = Path(path)
        names = list(setting_names or [f"theta{i + 1}" for i in range(self.n_phases)])
        if len(names) != self.n_phases:
            raise ValueError(f"need {self.n_phases} setting column names, got {names}")
        with open_for_writing(path, overwrite, binary=False) as handle:
            handle.write(f"{CSV_METADATA_PREFIX} {json.dumps(self.metadata, default=_json_default, sort_keys=True)}\n")
            writer = csv.writer(handle)
            writer.writerow(names + list(self.outcome_labels))
            for setting, count in zip(self.settings, self.counts, strict=True):
                writer.writerow([repr(float(v)) for v in setting] + [int(c) for c in count])
        return path

    @classmethod
    def from_csv(
        cls, path: str | Path, family: str | None = None, metadata: dict[str, Any] | None = None
    ) -> CalibrationData:
        """Import lab data: one row per setting, k setting columns then D count columns, a header naming them.

        ``family`` (a name of ``families.FAMILY_SPECS``) fixes k and D (it may also come from ``metadata`` or a
        ``# metadata: {json}`` line). The count column names become the outcome labels; the columns
        must be in the family's outcome order. Grid metadata not given is inferred from the settings
        (:func:`infer_grid`); rows may come in any order and are sorted onto the grid. Missing
        ``repetitions`` is the common row total (None when rows differ); missing ``device`` and ``seed``
        are recorded as ``"imported from <file name>"`` and None.
        """
        path = Path(path)
        lines = read_text(path, "CSV").splitlines()
        try:
            return cls._from_csv_lines(path, lines, family, metadata)
        except FileFormatError:
            raise
        except ValueError as err:
            raise FileFormatError(f"{path}: {err}") from None

    @classmethod
    def _from_csv_lines(cls, path: Path, lines: list[str], family: str | None,
                        metadata: dict[str, Any] | None) -> CalibrationData:
        file_meta: dict[str, Any] = {}
        for line in lines:
            if line.startswith(CSV_METADATA_PREFIX):
                file_meta = parse_json(line[len(CSV_METADATA_PREFIX):], f"{path}: the metadata line")
                if not isinstance(file_meta, dict):
                    raise ValueError(f"the metadata line must hold a JSON object, got {type(file_meta).__name__}")
        meta = {**file_meta, **(metadata or {})}
        if family is not None:
            meta["family"] = family
        if "family" not in meta:
            raise ValueError(f"from_csv needs family= one of {sorted(FAMILY_SPECS)} (or a family in the metadata)")
        model = family_model(meta["family"])
        k, d = model.n_phases, model.n_outcomes
        try:
            rows = csv.reader(line for line in lines if not line.startswith("#"))
            rows = (row for row in rows if row)
            header = next(rows, None)
            if header is None:
                raise ValueError("needs a header row and at least one data row")
            if len(header) != k + d:
                raise ValueError(
                    f"family {model.name} needs {k} setting columns then {d} count columns ({k + d}); "
                    f"the header has {len(header)}: {header}"
                )
            cells = array.array("d")  # 8 bytes a cell, whatever the number of rows
            for i, row in enumerate(rows):
                if len(row) != k + d:
                    raise ValueError(f"data row {i + 1} has {len(row)} values, expected {k + d}")
                for j, cell in enumerate(row):
                    try:
                        cells.append(float(cell) if cell.strip() else np.nan)
                    except ValueError:
                        raise ValueError(f"data row {i + 1}, column {header[j]!r}: {cell!r} is not a number") from None
        except csv.Error as err:
            raise ValueError(f"is not a readable CSV file ({err})") from None
        if not cells:
            raise ValueError("needs a header row and at least one data row")
        table = np.frombuffer(cells, dtype=float).reshape(-1, k + d)
        settings, counts = table[:, :k], _as_counts(table[:, k:])
        if not np.all(np.isfinite(settings)):
            bad = np.flatnonzero(~np.all(np.isfinite(settings), axis=1))
            raise ValueError(f"settings contain NaN or missing values (data rows {(bad[:5] + 1).tolist()})")
        for key, value in infer_grid(settings).items():
            meta.setdefault(key, value)
        totals = counts.sum(axis=1)
        meta.setdefault("repetitions", int(totals[0]) if np.all(totals == totals[0]) else None)
        meta.setdefault("device", f"imported from {path.name}")
        meta.setdefault("seed", None)
        _check_grid_size(meta, _check_metadata(meta).n_phases, settings.shape[0])
        order = _grid_order(settings, meta)
        return cls(settings[order], counts[order], header[k:], meta)

    def __repr__(self) -> str:
        meta = self.metadata
        return (
            f"CalibrationData(family={meta['family']!r}, settings={self.n_settings}, outcomes={self.n_outcomes}, "
            f"repetitions={meta['repetitions']!r}, device={meta['device']!r})"
        )


def family_model(family: Any, what: str = "family") -> InterferometerModel:
    """The ideal model of a family named in a file, or ``ValueError`` (also for a value that is not a name)."""
    if not isinstance(family, str) or family not in FAMILY_SPECS:
        raise ValueError(f"{what} must be one of {sorted(FAMILY_SPECS)}, got {family!r}")
    return family_spec(family).model_factory()


def _whole_number(value: Any) -> int | None:
    """``value`` as an int when it is an integer or an integral finite float (not a bool), else None."""
    if isinstance(value, (bool, np.bool_)):
        return None
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer():
        return int(value)
    return None


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _check_metadata(meta: dict[str, Any]) -> InterferometerModel:
    """Check the required keys, the family and the grid keys (whole numbers become ints); the family's model."""
    missing = [key for key in REQUIRED_METADATA if key not in meta]
    if missing:
        raise ValueError(f"metadata lacks required keys {missing}; required: {list(REQUIRED_METADATA)}")
    model = family_model(meta["family"], "metadata family")
    low, high, points, periodic = (meta[key] for key in ("low", "high", "points_per_axis", "periodic"))
    if not (_is_number(low) and _is_number(high)) or _whole_number(points) is None or points < 2 \
            or not isinstance(periodic, (bool, np.bool_)):
        raise ValueError(
            "metadata low/high must be numbers, points_per_axis an integer >= 2 and periodic a bool; got "
            f"low={low!r}, high={high!r}, points_per_axis={points!r}, periodic={periodic!r}"
        )
    meta["low"], meta["high"], meta["periodic"] = float(low), float(high), bool(periodic)
    meta["points_per_axis"] = _whole_number(points)
    if not (np.isfinite(meta["low"]) and np.isfinite(meta["high"]) and meta["high"] > meta["low"]):
        raise ValueError(f"metadata needs finite low < high, got low={meta['low']}, high={meta['high']}")
    if meta["periodic"] and not np.isclose(meta["high"] - meta["low"], TWO_PI):
        raise ValueError(
            f"a periodic grid spans 2 pi (high = low + 2 pi), got low={meta['low']}, high={meta['high']}"
        )
    return model


def _check_grid_size(meta: dict[str, Any], n_phases: int, n_settings: int) -> None:
    """The checked metadata's grid must have ``n_settings`` points (checked before building it: it may be huge)."""
    points = meta["points_per_axis"]
    n_points = points**n_phases
    if n_points != n_settings:
        shown = f"{n_points}" if n_points < 10**12 else f"{n_points:.3g}"
        raise ValueError(f"metadata describes {shown} grid points ({points:.6g} per axis), "
                         f"but there are {n_settings} settings")


def _as_counts(counts: Any) -> np.ndarray:
    """Counts as int64, or ``ValueError`` for non-integer, non-finite, negative or too large values.

    Each row total must fit an int64 too (:data:`MAX_COUNT`), so the frequencies are right.
    """
    arr = np.asarray(counts)
    if arr.ndim != 2:
        raise ValueError(f"counts must have shape (M, D), got {arr.shape}")
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"counts must be integers, got dtype {arr.dtype}")
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)):
            raise ValueError("counts contain NaN or infinite values")
        if np.any(arr != np.round(arr)):
            raise ValueError("counts must be whole numbers (non-integer values found)")
    if arr.size and np.any(arr < 0):
        raise ValueError(f"counts must be non-negative (minimum {arr.min()})")
    # float64(MAX_COUNT) rounds up to 2**63, so ">=" refuses exactly the floats an int64 cannot hold
    if arr.size and (arr.max() >= 2.0**63 if arr.dtype.kind == "f" else arr.max() > MAX_COUNT):
        raise ValueError(f"counts must be at most {MAX_COUNT} (the int64 range), got {arr.max():.6g}")
    arr = arr.astype(np.int64)
    # float sums are within a relative 1e-15 of the exact total: check the rows near the bound exactly
    near = np.flatnonzero(arr.sum(axis=1, dtype=float) > 2.0**62)
    over = [int(row) for row in near if sum(int(v) for v in arr[row]) > MAX_COUNT]
    if over:
        raise ValueError(f"the counts of {len(over)} settings add up to more than {MAX_COUNT} (the int64 range; "
                         f"rows {over[:5]})")
    return arr


def _grid_order(settings: np.ndarray, metadata: dict[str, Any]) -> np.ndarray:
    """Row permutation that puts ``settings`` in grid order (last axis fastest); error on repeated points."""
    index = GridSpec.from_metadata(metadata, settings.shape[1]).nearest_index(settings)
    if np.unique(index).size != index.size:
        raise ValueError("settings repeat grid points (or are not a regular grid): each grid point needs one row")
    return np.argsort(index)


def collect(
    device: Device,
    settings: np.ndarray,
    repetitions: int,
    rng: np.random.Generator,
    progress: bool = True,
    metadata: dict[str, Any] | None = None,
    chunk_size: int = 1000,
) -> CalibrationData:
    """Probe ``device`` ``repetitions`` times at each grid setting; multinomial counts drawn with ``rng``.

    ``settings`` must be a regular grid (e.g. from :func:`regular_grid`) in grid order. Grid metadata
    is inferred from it, and a device with a ``params`` dict (the simulated chips) records it as
    ``device_params``; ``metadata`` adds or overrides keys (e.g. ``seed``, the integer that made
    ``rng``). ``progress`` shows a tqdm bar over chunks of ``chunk_size`` settings.
    """
    if not isinstance(device, Device):
        raise TypeError(f"device must be a Device (wrap a model in IdealDevice), got {type(device).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy Generator, got {type(rng).__name__}")
    check_positive_int("repetitions", repetitions)
    check_positive_int("chunk_size", chunk_size)
    settings = np.asarray(settings, dtype=float)
    if settings.ndim != 2 or settings.shape[1] != device.n_phases:
        raise ValueError(f"settings must have shape (M, {device.n_phases}) for this device, got {settings.shape}")
    meta = {
        **infer_grid(settings),
        "family": device.family,
        "repetitions": int(repetitions),
        "device": repr(device),
        "seed": None,
        **({"device_params": device.params} if isinstance(getattr(device, "params", None), dict) else {}),
        **(metadata or {}),
    }
    counts = np.empty((settings.shape[0], device.n_outcomes), dtype=np.int64)
    with tqdm(total=settings.shape[0], disable=not progress, desc="collecting", unit="settings") as bar:
        for start in range(0, settings.shape[0], chunk_size):
            stop = min(start + chunk_size, settings.shape[0])
            probs = np.asarray(device.probabilities(settings[start:stop]), dtype=float)
            probs = probs / probs.sum(axis=1, keepdims=True)  # rounding: multinomial wants sums <= 1
            counts[start:stop] = rng.multinomial(int(repetitions), probs)
            bar.update(stop - start)
    labels = getattr(device, "outcome_labels", None) or family_spec(device.family).model_factory().outcome_labels
    return CalibrationData(settings, counts, labels, meta)


class RecordedDevice(Device):
    """Outcomes from recorded data (the paper's offline protocol): the frequencies of a (high-statistics)
    calibration grid at the grid point nearest to ``theta`` (periodic wrap on periodic grids)."""

    def __init__(self, data: CalibrationData, name: str = "recorded"):
        if not isinstance(data, CalibrationData):
            raise TypeError(f"RecordedDevice needs CalibrationData, got {type(data).__name__}")
        self.data = data
        self.family = data.family
        self.n_phases, self.n_outcomes = data.n_phases, data.n_outcomes
        self.outcome_labels = data.outcome_labels
        self.name = name
        self._frequencies = data.frequencies

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        theta = as_settings(theta, self.n_phases)
        return self._frequencies[self.data.nearest_index(theta)]

    def __repr__(self) -> str:
        return f"RecordedDevice({self.data!r})"
