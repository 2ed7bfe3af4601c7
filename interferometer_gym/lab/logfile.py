"""The lab log on disk: its line format, its reader, and the writer that makes each record durable.

A log is JSON lines (:data:`LOG_FORMAT`): a header, then one record per probe (:data:`RECORD_FIELDS`, written by
:func:`record_line`). :class:`LogWriter` appends the lines; its *durability* (:data:`DURABILITY`,
docs/lab.md "The log") says when a written line is also on the disk. Every line is handed to the operating
system (one unbuffered ``write``) before ``LabSession.record`` returns, so a crash of the process loses nothing;
what a crash of the machine (power, kernel) can lose depends on the durability:

- ``"record"`` (the default): each record is synced (``os.fdatasync``) by a background thread as soon as it is
  written, so the sync runs beside the next decision instead of before it (the sync releases the GIL). The
  next record is written only once that sync is done, and :meth:`LogWriter.close` waits for it: a crash of the
  machine loses at most the last record, and only in the one sync time after it was written.
- ``"<X>ms"`` (e.g. ``"50ms"``): the thread syncs at most every X milliseconds, whatever comes in between; a
  crash of the machine loses at most the records of the last X ms and one sync time.
- ``"none"``: no sync; the operating system writes the file back when it will (Linux: within about 30 s).

:func:`read_log` reads a log whose last line was cut short by a crash (what a machine crash before the sync,
or a process killed inside its ``write``, leaves): it reports that line (``UserWarning``) and reads without it.
"""

from __future__ import annotations

import ctypes
import errno
import functools
import itertools
import json
import math
import os
import re
import threading
import time
import warnings
import weakref
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numba import types

from ..loading import FileFormatError, parse_json, read_text

__all__ = ["DEFAULT_DURABILITY", "DURABILITY", "LOG_FORMAT", "RECORD_FIELDS", "LogWriter", "check_durability",
           "loss_window", "read_log", "record_line", "record_time"]

#: The format name in every log's header; a log of another format is refused.
LOG_FORMAT = "interferometer_gym.lab/1"
#: The keys of a probe's log record, in the order of its line (``LabSession.record``, :func:`record_line`).
RECORD_FIELDS = ("probe", "controls", "outcome", "estimate", "covariance", "log_evidence", "time")
#: The header's keys that every log has (older logs have ``fsync`` instead of ``durability``).
HEADER_FIELDS = ("package_version", "env_id", "env_kwargs", "agent", "agent_factory", "seed", "files")
#: The durability settings (module docstring): ``"record"``, ``"none"``, or a sync interval ``"<X>ms"`` with X in
#: :data:`INTERVAL_MS`.
DURABILITY = ("record", "<X>ms", "none")
DEFAULT_DURABILITY = "record"
INTERVAL_MS = (1.0, 60000.0)
#: The JSON encoder of the log lines and the server's replies, made once (``json.dumps(record, allow_nan=False)``
#: builds a new one on every call).
JSON_ENCODER = json.JSONEncoder(allow_nan=False)
_INTERVAL = re.compile(r"(\d+(?:\.\d*)?)ms")
#: The C library's ``fdatasync`` where the system has it (it skips the metadata a log's append does not need),
#: else ``fsync``: a ctypes function, which the compiled sync loop calls without the GIL.
_LIBC = ctypes.CDLL(None, use_errno=True)
_SYNC = getattr(_LIBC, "fdatasync", None) or _LIBC.fsync
_SYNC.argtypes, _SYNC.restype = (ctypes.c_int,), ctypes.c_int


def check_durability(durability: Any) -> str:
    """``durability`` when it is one of :data:`DURABILITY` (``"record"``, ``"none"``, ``"50ms"``, ...), else
    ``TypeError`` / ``ValueError`` naming what works."""
    if not isinstance(durability, str):
        raise TypeError(f"durability must be a string, 'record', 'none' or '<X>ms' (e.g. '50ms'), got {durability!r}")
    match = _INTERVAL.fullmatch(durability)
    if durability in ("record", "none") or (match and INTERVAL_MS[0] <= float(match.group(1)) <= INTERVAL_MS[1]):
        return durability
    low, high = INTERVAL_MS
    raise ValueError(f"durability must be 'record' (each record synced beside the next decision), '<X>ms' (synced "
                     f"at most every X milliseconds, X in [{low:g}, {high:g}], e.g. '50ms') or 'none' (never "
                     f"synced), got {durability!r}")


def loss_window(durability: str) -> str:
    """What a crash of the machine can lose under ``durability`` (a crash of the process loses nothing)."""
    if durability == "record":
        return "at most the last record, in the one sync time after it was written"
    if durability == "none":
        return "what the operating system had not yet written back (on Linux, up to about 30 s of records)"
    return f"at most the records of the last {durability[:-2]} ms and one sync time"


def header_durability(header: dict[str, Any]) -> str:
    """The durability a log header records (an older log's ``fsync``: true is ``"record"``, false ``"none"``)."""
    if "durability" in header:
        return check_durability(header["durability"])
    if not isinstance(header.get("fsync"), bool):
        raise FileFormatError("the header needs durability ('record', 'none' or '<X>ms')")
    return "record" if header["fsync"] else "none"


def read_log(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The header and the probe records of a lab log; ``FileFormatError`` (a ``ValueError``) for a bad log.

    A last line cut short (no newline; what a crash inside a write or before its sync leaves) is reported with a
    ``UserWarning`` and left out; ``LabSession.resume`` removes it from the file before it appends. Any other
    unreadable line is an error naming its line number.
    """
    header, records, cut = read_log_tail(path)
    if cut:
        warnings.warn(cut_message(path, cut, records), UserWarning, stacklevel=2)
    return header, records


def cut_message(path: str | Path, cut: int, records: list[dict[str, Any]]) -> str:
    """The report of a last line of ``cut`` bytes left out after ``records``."""
    return (f"{path}: left out a last line cut short by a crash ({cut} bytes without a newline), the record of probe "
            f"{len(records) + 1}: it was never written whole, or its sync had not finished")


def read_log_tail(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]], int]:
    """:func:`read_log`'s header and records, and the length in bytes of a cut-short last line (0 if none)."""
    path = Path(path)
    data = read_text(path, "lab log").encode()
    body = data[:data.rfind(b"\n") + 1]
    text = body.decode()
    lines = text.splitlines()
    if not lines:
        raise FileFormatError(f"{path}: an empty lab log (no header)")
    header = parse_json(lines[0], f"{path}: line 1 (the header)", unique_keys=True)
    if not isinstance(header, dict) or header.get("format") != LOG_FORMAT:
        raise FileFormatError(f"{path}: line 1 is not a {LOG_FORMAT} header")
    missing = [key for key in HEADER_FIELDS if key not in header]
    if missing:
        raise FileFormatError(f"{path}: the header lacks {missing}")
    try:
        header_durability(header)
    except (TypeError, ValueError) as err:
        raise FileFormatError(f"{path}: {err}") from None
    if not isinstance(header["package_version"], str):
        raise FileFormatError(f"{path}: the header's package_version must be a string")
    numerics = header.get("numerics")  # absent in logs written before it was recorded
    if numerics is not None and not (isinstance(numerics, dict) and all(isinstance(v, str) for v in numerics.values())):
        raise FileFormatError(f"{path}: the header's numerics must map library names to version strings")
    records = []
    for number, line in enumerate(lines[1:], start=2):
        record = parse_json(line, f"{path}: line {number}", unique_keys=True)
        if not isinstance(record, dict) or record.get("probe") != number - 1 or not set(RECORD_FIELDS) <= set(record):
            raise FileFormatError(f"{path}: line {number} is not the record of probe {number - 1}")
        records.append(record)
    return header, records, len(data) - len(body)


def record_time(record: dict[str, Any], source: str) -> float:
    """A record's timestamp (Unix seconds, finite: the log's JSON has no other), ``FileFormatError`` if it is not
    a number."""
    value = record["time"]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FileFormatError(f"{source}: probe {record['probe']}: time must be a number, got {value!r}")
    return float(value)


def log_float(value: float) -> float | None:
    """A float as the log writes it: None for -inf (an outcome that no particle allowed)."""
    return None if value == -math.inf else float(value)


@functools.lru_cache
def _record_format(k: int) -> str:
    """The ``%`` template of a probe's log line for ``k`` phases (:func:`record_line`): ``json``'s layout of the
    :data:`RECORD_FIELDS`."""
    floats = ", ".join(["%.17g"] * k)
    values = {"probe": "%d", "controls": f"[{floats}]", "outcome": "%d", "estimate": f"[{floats}]",
              "covariance": "[" + ", ".join([f"[{floats}]"] * k) + "]", "log_evidence": "%s", "time": "%.17g"}
    return "{" + ", ".join(f'"{key}": {values[key]}' for key in RECORD_FIELDS) + "}"


def record_line(record: dict[str, Any]) -> str:
    """A probe's record as its log line: the JSON that ``json`` writes for it (same keys, order and spacing),
    each float with 17 significant digits (``%.17g``), which read back as the same double (IEEE 754; an
    integral one is written as an integer, ``1`` for ``1.0``, except -0.0, for which the line is ``json``'s).
    Formatting them costs about half of the shortest repr that ``json`` writes, which was a fifth of a probe's
    decision time (docs/performance.md). ``ValueError`` for a non-finite number, which JSON cannot hold."""
    floats = [*record["controls"], *record["estimate"], *itertools.chain.from_iterable(record["covariance"])]
    evidence = record["log_evidence"]
    if not (all(map(math.isfinite, floats)) and math.isfinite(record["time"])
            and (evidence is None or math.isfinite(evidence))):
        raise ValueError(f"probe {record['probe']}: a non-finite number cannot be logged (JSON has none): {record}")
    k = len(record["controls"])
    line = _record_format(k) % (record["probe"], *floats[:k], record["outcome"], *floats[k:],
                                "null" if evidence is None else f"{evidence:.17g}", record["time"])
    if "-0," in line or "-0]" in line or "-0}" in line:  # -0.0 is written -0, which JSON reads as the integer 0
        return JSON_ENCODER.encode(record)
    return line


def _syscalls() -> tuple[Any, Any, Any, Any]:
    """The C library's ``read``, ``write``, ``usleep`` and ``clock_gettime``, for :func:`_sync_loop`."""
    c_int, pointer, size = types.intc, types.voidptr, types.uintp
    return (types.ExternalFunction("read", types.intp(c_int, pointer, size)),
            types.ExternalFunction("write", types.intp(c_int, pointer, size)),
            types.ExternalFunction("usleep", c_int(types.uint32)),
            types.ExternalFunction("clock_gettime", c_int(c_int, pointer)))


_read, _write, _usleep, _clock_gettime = _syscalls()


@numba.njit(nogil=True, cache=True)
def _sync_loop(sync: Any, requests: int, done: int, fd: int, interval_ns: int, clock: int) -> None:  # pragma: no cover
    """The sync thread's loop, compiled without the GIL: a Python thread would need the GIL to start each sync
    and wait for it while the main thread computes the next decision (up to the interpreter's switch interval,
    5 ms), so the sync would start only at the next write, in series after all. For each byte read from the pipe
    ``requests`` (one per written line; several at once are covered by one sync) it calls ``sync(fd)``, at least
    ``interval_ns`` nanoseconds after the previous one, and writes its result (0, or -1 for a failure) to the
    pipe ``done`` as 8 bytes. It returns when ``requests`` is closed."""
    pending = np.zeros(512, np.uint8)
    result = np.zeros(1, np.int64)
    now = np.zeros(2, np.int64)  # struct timespec: seconds, nanoseconds
    last = np.int64(-(1 << 62))
    while _read(requests, pending.ctypes, 512) > 0:
        if interval_ns > 0:
            _clock_gettime(clock, now.ctypes)
            wait = last + interval_ns - (now[0] * 1_000_000_000 + now[1])
            if wait > 0:
                _usleep(np.uint32(wait // 1000))
            _clock_gettime(clock, now.ctypes)
            last = now[0] * 1_000_000_000 + now[1]
        result[0] = sync(fd)
        _write(done, result.ctypes, 8)


def _run_sync_loop(sync: Any, requests: int, done: int, fd: int, interval_ns: int) -> None:
    try:
        _sync_loop(sync, requests, done, fd, interval_ns, time.CLOCK_MONOTONIC)
    finally:
        for descriptor in (requests, done, fd):
            os.close(descriptor)


def _stop(requests: int, done: int, thread: threading.Thread) -> None:
    """Close the sync thread's pipe and wait for it: it returns and closes its duplicate of the log's descriptor,
    which holds the log's lock, so the lock is free once a dropped writer is collected (as after a kill)."""
    for descriptor in (requests, done):
        os.close(descriptor)
    if thread is not threading.current_thread():
        thread.join()


class LogWriter:
    """Appends lines to an open log file (unbuffered, binary, at its end) with a durability (module docstring).

    :meth:`write` hands each line to the operating system before it returns; a sync that failed in the background
    is raised by the next :meth:`write` or by :meth:`close` (``OSError``), before anything more is written.
    The background syncs run in a thread of :func:`_sync_loop`, told of each line through a pipe.
    """

    def __init__(self, file: Any, durability: str):
        self.file = file
        self.durability = check_durability(durability)
        self._pending = False
        self._thread: threading.Thread | None = None
        if durability != "none":  # the thread syncs its own descriptor: closing the file leaves it valid
            interval_ns = 0 if durability == "record" else round(float(durability[:-2]) * 1e6)
            requests_read, self._requests = os.pipe()
            self._done, done_write = os.pipe()
            os.set_blocking(self._done, durability == "record")  # "<X>ms": read what is there, never wait
            self._thread = threading.Thread(target=_run_sync_loop, name="lab log sync", daemon=True,
                                            args=(_SYNC, requests_read, done_write, os.dup(file.fileno()),
                                                  interval_ns))
            self._thread.start()
            # a writer dropped without close(): closing the pipe ends its thread
            self._finalizer = weakref.finalize(self, _stop, self._requests, self._done, self._thread)

    def write(self, line: str) -> None:
        """Write ``line`` and a newline, then have it synced as the durability says."""
        self._raise_sync_error()
        data = memoryview((line + "\n").encode())
        while data:  # a write to a file may take part of the line (a full disk raises on the next)
            data = data[self.file.write(data):]
        if self._thread is not None:
            os.write(self._requests, b"\1")
            self._pending = self.durability == "record"

    def _raise_sync_error(self) -> None:
        """Wait for the last record's sync (``"record"``); raise a failed background sync."""
        if self._pending:
            self._pending = False
            results = os.read(self._done, 8)
        elif self._thread is None or self.durability == "record":
            return
        else:
            try:
                results = os.read(self._done, 4096)
            except BlockingIOError:  # no sync since the last look
                return
        if len(results) % 8 or min(np.frombuffer(results, np.int64), default=0) < 0:
            try:  # once more, to learn the error (the thread cannot read its errno); EIO if it succeeds now
                self._sync_here()
                number = errno.EIO
            except OSError as err:
                number = err.errno
            raise OSError(number, f"syncing the log failed in the background ({os.strerror(number)})")

    def _sync_here(self) -> None:
        if _SYNC(self.file.fileno()) != 0:
            number = ctypes.get_errno() or errno.EIO
            raise OSError(number, f"syncing the log failed ({os.strerror(number)})")

    def sync(self) -> None:
        """Make every written line durable now (unless the durability is ``"none"``)."""
        self._raise_sync_error()
        if self.durability != "none":
            self._sync_here()

    def close(self) -> None:
        """Sync what was written (unless ``"none"``), stop the thread and close the file; a failed sync raises
        after the file is closed."""
        try:
            self.sync()
        finally:
            if self._thread is not None:
                self._finalizer()  # closes the pipe and waits for the thread to return
                self._thread = None
            self.file.close()
