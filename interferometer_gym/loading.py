"""Safe, bounded file reading: ``.npz`` archives, JSON and text files, with errors that name the file.

Every loader of the package (calibration data, NN posteriors, surrogates, agents, results) reads
through this module, so every file problem surfaces as one exception type, :class:`FileFormatError`
(a ``ValueError``), whose message names the path and the problem.

``.npz`` archives are read without ``numpy.load``: :class:`NpzArchive` opens the zip itself, reads
each member's ``.npy`` header first and checks it before any data is read:

- at most :data:`MAX_MEMBERS` members, each named ``<key>.npy``, no name twice;
- dtypes of the kinds in :data:`ALLOWED_KINDS` only (booleans, integers, floats, unicode strings):
  no object arrays, no pickles, no structured or raw-bytes dtypes;
- each array at most :data:`MAX_ARRAY_BYTES` bytes as its header declares, all arrays together at
  most :data:`MAX_TOTAL_BYTES`;
- the shape and dtype kind the caller expects (:meth:`NpzArchive.read`).

The data are then decompressed in blocks up to the size the header declares, never further: a
member holding more data than its header declares is refused after at most one more block, so a
small deflate bomb is never inflated. Memory for reading a file is thus bounded by the sizes its
headers declare (at most the limits above). Truncated, empty or corrupted archives (``BadZipFile``,
``EOFError``, ``zlib.error``, a bad CRC, a broken ``.npy`` header) become :class:`FileFormatError`.

JSON and text files are read whole, at most :data:`MAX_TEXT_BYTES`, as UTF-8 (a leading byte-order mark is
dropped); JSON must be standard JSON (``NaN`` and ``Infinity`` are refused). The limits are documented in
``docs/calibration-format.md``.
"""

from __future__ import annotations

import json
import math
import struct
import tokenize
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib import format as npy_format

__all__ = [
    "ALLOWED_KINDS",
    "MAX_ARRAY_BYTES",
    "MAX_MEMBERS",
    "MAX_TEXT_BYTES",
    "MAX_TOTAL_BYTES",
    "FileFormatError",
    "NpzArchive",
    "open_npz",
    "parse_json",
    "read_json",
    "read_text",
]

#: Most members an ``.npz`` archive may hold (the shipped files hold at most 16).
MAX_MEMBERS = 256
#: Most bytes one array may declare (256 MiB; the largest shipped array is 2 MB).
MAX_ARRAY_BYTES = 2**28
#: Most bytes all arrays of one archive may declare together (1 GiB).
MAX_TOTAL_BYTES = 2**30
#: Most bytes of a JSON or CSV file (64 MiB; the shipped FourArm grid as CSV is about 0.5 MB).
MAX_TEXT_BYTES = 2**26
#: Dtype kinds an array may have: bool, signed and unsigned integers, floats, unicode strings.
ALLOWED_KINDS = "biufU"
#: Data are decompressed in blocks of this many bytes.
BLOCK_BYTES = 2**20
#: Errors the zip, zlib and npy readers raise on a damaged file.
_DAMAGE = (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, zlib.error, struct.error, OSError, ValueError,
           NotImplementedError, RuntimeError, OverflowError, IndexError, KeyError, TypeError, SyntaxError,
           RecursionError, tokenize.TokenError)  # numpy re-tokenizes a header that does not parse
_KIND_NAMES = {"b": "bool", "i": "integer", "u": "unsigned integer", "f": "float", "U": "unicode string"}


class FileFormatError(ValueError):
    """A file that cannot be read as what it should be; the message names the path and the problem."""


def _limit(value: int | None, default: int) -> int:
    return default if value is None else int(value)


def _check_size(path: Path, what: str, max_bytes: int) -> None:
    if not path.is_file():
        raise FileNotFoundError(f"no {what} file at {path}")
    size = path.stat().st_size
    if size > max_bytes:
        raise FileFormatError(f"{path}: {what} file is {size} bytes, more than the limit of {max_bytes}")


def read_text(path: str | Path, what: str, max_bytes: int | None = None) -> str:
    """The UTF-8 text of ``path`` (at most :data:`MAX_TEXT_BYTES`), without a leading byte-order mark (spreadsheet
    programs write one before a CSV file's first line); ``FileNotFoundError`` or :class:`FileFormatError`."""
    path = Path(path)
    _check_size(path, what, _limit(max_bytes, MAX_TEXT_BYTES))
    try:
        return path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise FileFormatError(f"{path}: {what} file is not UTF-8 text ({err})") from None


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def _unique_object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) < len(pairs):
        twice = sorted({key for key, _ in pairs if sum(k == key for k, _ in pairs) > 1})
        raise ValueError(f"an object names the key(s) {twice} more than once")
    return out


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} is out of the float range")
    return value


def parse_json(text: str, source: str, unique_keys: bool = False) -> Any:
    """Standard JSON with finite numbers (``NaN``, ``Infinity``, ``1e999`` refused); errors start with ``source``.
    ``unique_keys``: an object that names a key twice (``{"a": 5, "a": 1}``, which ``json`` reads as its last
    value) is refused too."""
    try:
        return json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float,
                          object_pairs_hook=_unique_object if unique_keys else None)
    except RecursionError:
        raise FileFormatError(f"{source} is not valid JSON: nested too deeply") from None
    except ValueError as err:  # JSONDecodeError is a ValueError
        raise FileFormatError(f"{source} is not valid JSON: {err}") from None


def read_json(path: str | Path, what: str, max_bytes: int | None = None) -> Any:
    """The standard JSON in ``path`` (at most :data:`MAX_TEXT_BYTES`)."""
    return parse_json(read_text(path, what, max_bytes), f"{path}: {what} file")


def _describe_shape(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("any" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


class NpzArchive:
    """An ``.npz`` archive opened for checked reading (see the module docstring); use as a context manager.

    Opening reads the zip directory and every member's ``.npy`` header, and checks the member count,
    names, dtypes and declared sizes. :meth:`read` checks a member's shape and dtype kind against what
    the caller expects, then reads exactly the declared bytes.
    """

    def __init__(self, path: str | Path, what: str, max_members: int | None = None,
                 max_array_bytes: int | None = None, max_total_bytes: int | None = None):
        self.path = Path(path)
        self.what = what
        self.max_array_bytes = _limit(max_array_bytes, MAX_ARRAY_BYTES)
        if not self.path.is_file():
            raise FileNotFoundError(f"no {what} file at {self.path}")
        self._zip: zipfile.ZipFile | None = None
        max_members = _limit(max_members, MAX_MEMBERS)
        try:
            with open(self.path, "rb") as handle:
                # zipfile keeps an object per member: check the count the end record declares first
                end_record = zipfile._EndRecData(handle)
            if end_record is None:
                raise zipfile.BadZipFile("no end of central directory record")
            if end_record[zipfile._ECD_ENTRIES_TOTAL] > max_members:
                raise self.error(f"{end_record[zipfile._ECD_ENTRIES_TOTAL]} members, more than the limit of "
                                 f"{max_members}")
            self._zip = zipfile.ZipFile(self.path)
        except FileFormatError:
            raise
        except zipfile.BadZipFile as err:
            raise self.error(f"not an .npz archive, or a truncated or damaged one ({err})") from None
        except _DAMAGE as err:
            raise self.error(f"not a readable .npz archive ({type(err).__name__}: {err})") from None
        try:
            self._headers = self._read_headers(max_members, _limit(max_total_bytes, MAX_TOTAL_BYTES))
        except BaseException:
            self.close()
            raise

    def error(self, problem: str) -> FileFormatError:
        """A :class:`FileFormatError` naming this file."""
        return FileFormatError(f"{self.path}: {self.what} file: {problem}")

    @property
    def keys(self) -> tuple[str, ...]:
        """Array names, in archive order."""
        return tuple(self._headers)

    def __contains__(self, key: str) -> bool:
        return key in self._headers

    def shape(self, key: str) -> tuple[int, ...]:
        """The shape the header of ``key`` declares."""
        return self._headers[self._known(key)][0]

    def _known(self, key: str) -> str:
        if key not in self._headers:
            raise self.error(f"no array {key!r} (it holds {list(self._headers)})")
        return key

    def _read_headers(self, max_members: int, max_total_bytes: int) -> dict[str, tuple]:
        assert self._zip is not None
        try:
            infos = self._zip.infolist()
        except _DAMAGE as err:
            raise self.error(f"corrupted zip directory ({type(err).__name__}: {err})") from None
        if not infos:
            raise self.error("the archive is empty (no arrays)")
        if len(infos) > max_members:
            raise self.error(f"{len(infos)} members, more than the limit of {max_members}")
        headers: dict[str, tuple] = {}
        total = 0
        for info in infos:
            name = info.filename
            if not name.endswith(".npy"):
                raise self.error(f"member {name!r} is not a .npy array")
            key = name[: -len(".npy")]
            if key in headers:
                raise self.error(f"member {name!r} appears twice")
            header = self._read_header(info)
            headers[key] = header
            total += header[3]
            if total > max_total_bytes:
                raise self.error(f"its arrays declare {total} bytes together, more than the limit of "
                                 f"{max_total_bytes}")
        return headers

    def _read_header(self, info: zipfile.ZipInfo) -> tuple:
        """``(shape, fortran_order, dtype, nbytes, data_offset)`` of one member, checked."""
        assert self._zip is not None
        name = info.filename
        try:
            with self._zip.open(info) as member:
                version = npy_format.read_magic(member)
                if version == (1, 0):
                    shape, fortran, dtype = npy_format.read_array_header_1_0(member)
                elif version == (2, 0):
                    shape, fortran, dtype = npy_format.read_array_header_2_0(member)
                else:
                    raise ValueError(f"unsupported .npy format version {version}")
                offset = member.tell()
        except _DAMAGE as err:
            raise self.error(f"member {name!r} has no valid .npy header or is damaged ({type(err).__name__}: {err})"
                             ) from None
        if dtype.hasobject or dtype.names is not None or dtype.subdtype is not None or dtype.kind not in ALLOWED_KINDS:
            raise self.error(f"member {name!r} has dtype {dtype}; allowed are plain {', '.join(_KIND_NAMES.values())} "
                             "arrays (no objects, no pickles)")
        count = 1
        for n in shape:
            count *= n
        nbytes = count * dtype.itemsize
        if nbytes > self.max_array_bytes:
            raise self.error(f"member {name!r} declares shape {shape} of {dtype} ({nbytes} bytes), more than the "
                             f"limit of {self.max_array_bytes} bytes per array")
        if info.file_size != offset + nbytes:
            raise self.error(f"member {name!r} holds {info.file_size - offset} data bytes, but its header declares "
                             f"shape {shape} of {dtype} ({nbytes} bytes)")
        return shape, fortran, dtype, nbytes, offset

    def read(self, key: str, kinds: str = ALLOWED_KINDS, shape: Sequence[int | None] | None = None,
             finite: bool = False) -> np.ndarray:
        """The array ``key``, after checking that its dtype kind is in ``kinds`` and its shape matches ``shape``.

        ``shape`` entries may be ``None`` (any length on that axis). With ``finite``, a float array
        holding NaN or infinity is refused.
        """
        declared, fortran, dtype, nbytes, offset = self._headers[self._known(key)]
        if dtype.kind not in kinds:
            wanted = " or ".join(_KIND_NAMES[k] for k in kinds)
            raise self.error(f"{key} has dtype {dtype}, expected {wanted}")
        if shape is not None and (len(shape) != len(declared)
                                  or any(s is not None and s != d for s, d in zip(shape, declared, strict=True))):
            raise self.error(f"{key} has shape {declared}, expected {_describe_shape(shape)}")
        array = np.empty(declared, dtype=dtype, order="F" if fortran else "C")
        buffer = memoryview(array.reshape(-1, order="A").view(np.uint8)) if nbytes else memoryview(b"")
        assert self._zip is not None
        try:
            with self._zip.open(key + ".npy") as member:
                member.read(offset)
                filled = 0
                while filled < nbytes:
                    block = member.read(min(BLOCK_BYTES, nbytes - filled))
                    if not block:
                        raise EOFError(f"the data end after {filled} of {nbytes} bytes")
                    buffer[filled:filled + len(block)] = block
                    filled += len(block)
                if member.read(1):  # also makes zipfile check the CRC at the end
                    raise ValueError("more data than its header declares")
        except FileFormatError:
            raise
        except _DAMAGE as err:
            raise self.error(f"{key} cannot be read ({type(err).__name__}: {err})") from None
        if finite and dtype.kind == "f" and not np.all(np.isfinite(array)):
            raise self.error(f"{key} contains NaN or infinite values")
        return array

    def read_string(self, key: str) -> str:
        """A 0-d unicode member as a Python string."""
        return str(self.read(key, "U", ()))

    def read_json(self, key: str) -> Any:
        """A 0-d unicode member parsed as standard JSON."""
        return parse_json(self.read_string(key), f"{self.path}: {self.what} file: {key}")

    def close(self) -> None:
        if self._zip is not None:
            self._zip.close()
            self._zip = None

    def __enter__(self) -> NpzArchive:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def open_npz(path: str | Path, what: str) -> NpzArchive:
    """Open ``path`` as an :class:`NpzArchive` of ``what`` (e.g. ``"calibration"``), with the default limits."""
    return NpzArchive(path, what)
