"""Lab log durability (docs/lab.md §2, lab/logfile.py): the sync runs beside the next decision, a killed session
loses nothing acknowledged, a cut-short tail is reported and resumed past, every durability is validated."""

from __future__ import annotations

import ctypes
import gc
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from interferometer_gym.lab import LabSession, logfile, read_log
from interferometer_gym.lab.logfile import check_durability, loss_window

ROOT = Path(__file__).resolve().parents[1]
OUTCOMES = np.random.default_rng(11).integers(0, 10, 40).tolist()

#: A session run by a child process: it prints "acked N" once record() returned for probe N.
CHILD = """
import json, sys, time, warnings
warnings.simplefilter("ignore")
from interferometer_gym.lab import LabSession
log, durability, outcomes = sys.argv[1], sys.argv[2], [int(o) for o in sys.argv[3].split(",")]
drift = json.loads(sys.argv[4])
session = LabSession.start("cem", "FourArm-v1", {"n_probes": 40}, log=log, seed=2, durability=durability, **drift)
for outcome in outcomes:
    session.next_controls()
    record = session.record(outcome)
    print("acked", record["probe"], flush=True)
    time.sleep(0.005)  # the lab's probe
"""


def run(log: Path, outcomes: list[int], durability: str = "record", **drift) -> tuple[list, list]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        session = LabSession.start("cem", "FourArm-v1", {"n_probes": 40}, log=log, seed=2, durability=durability,
                                   **drift)
    controls, estimates = [], []
    for outcome in outcomes:
        controls.append(session.next_controls().tolist())
        session.record(outcome)
        estimates.append(session.estimate.tolist())
    session.close()
    return controls, estimates


@pytest.mark.parametrize("durability, kill_after, drift", [
    ("record", 1, {}), ("record", 17, {}), ("20ms", 9, {}), ("none", 25, {}),
    ("record", 12, {"drift_per_probe": 0.02}),  # a drifting session: its belief walks before each update
    ("record", 5, {"drift_per_probe": 0.01, "drift_per_second": 0.3}),  # ... by the time between its records
])
def test_sigkill_at_a_probe_loses_nothing_acknowledged_and_resume_goes_on_bit_for_bit(tmp_path, durability,
                                                                                       kill_after, drift):
    """A crash of the process: every record whose record() returned is in the log, whatever the durability (each
    line is handed to the system before record() returns; the durability bounds what a crash of the machine
    loses); the resumed session continues as one that never stopped (with a drift per second, as one whose
    records came at the same times: the log's)."""
    log = tmp_path / "killed.jsonl"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(log), durability, ",".join(map(str, OUTCOMES)),
                              json.dumps(drift)],
                             cwd=ROOT, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        acked = 0
        while acked < kill_after:
            acked = int(child.stdout.readline().split()[1])
        child.kill()  # SIGKILL, somewhere in the next probes
        child.wait(30)
    finally:
        if child.poll() is None:
            child.kill()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # a line cut short by the kill, if it came inside a write
        resumed = LabSession.resume(log)
    assert kill_after <= resumed.probes_used < len(OUTCOMES)
    assert f"Durability {durability!r}: a crash of the machine loses {loss_window(durability)}" in resumed.resume_note
    for outcome in OUTCOMES[resumed.probes_used:]:
        resumed.next_controls()
        resumed.record(outcome)
    resumed.close()
    records = read_log(log)[1]
    assert [r["probe"] for r in records] == list(range(1, len(OUTCOMES) + 1))
    if drift.get("drift_per_second"):  # the walk follows the log's times: the whole log resumes bit for bit
        LabSession.resume(log).close()
        return
    controls, estimates = run(tmp_path / "whole.jsonl", OUTCOMES, durability, **drift)
    assert [r["controls"] for r in records] == controls and [r["estimate"] for r in records] == estimates


def test_a_tail_cut_anywhere_by_a_crash_is_reported_and_resumed_past(tmp_path):
    """What a crash of the machine before the sync can leave: the last line cut at any byte, or zeros."""
    log = tmp_path / "log.jsonl"
    run(log, OUTCOMES[:4])
    whole = log.read_bytes()
    last = whole[whole.rstrip(b"\n").rfind(b"\n") + 1:]
    for tail in [last[:cut] for cut in range(1, len(last), 37)] + [b"\0" * 512, last[:50] + b"\0" * 100]:
        log.write_bytes(whole[:-len(last)] + tail)
        with pytest.warns(UserWarning, match=rf"cut short by a crash \({len(tail)} bytes.*probe 4"):
            assert len(read_log(log)[1]) == 3
        with pytest.warns(UserWarning, match="removed it"):
            session = LabSession.resume(log)
        assert session.probes_used == 3 and log.read_bytes() == whole[:-len(last)]
        assert "if the lab holds an outcome for probe 4, record it again" in session.resume_note
        session.next_controls()
        session.record(OUTCOMES[3])
        session.close()
        assert log.read_bytes() == whole[:-len(last)] + last[:last.index(b'"time"')] + log.read_bytes()[
            len(whole) - len(last) + last.index(b'"time"'):]  # the same record again, but for its time


class SlowSync:
    """In place of the C library's ``fdatasync`` (a C function pointer, which the sync thread calls): taking
    ``seconds``, noting when each call starts and ends and the file's size; it fails (-1) once the file is longer
    than ``fail_above`` bytes."""

    def __init__(self, seconds: float, fail_above: float = float("inf")):
        self.seconds, self.fail_above, self.calls = seconds, fail_above, []
        self.function = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_int)(self._sync)

    def _sync(self, fd: int) -> int:
        start = time.monotonic()
        time.sleep(self.seconds)
        if os.fstat(fd).st_size > self.fail_above:
            return -1
        self.calls.append((start, time.monotonic(), os.fstat(fd).st_size))
        return 0

    def install(self, monkeypatch) -> SlowSync:
        monkeypatch.setattr(logfile, "_SYNC", self.function)
        return self


def test_the_sync_runs_beside_the_next_decision_and_the_next_record_waits_for_it(tmp_path, monkeypatch):
    sync = SlowSync(0.05).install(monkeypatch)
    session = LabSession.start("random", "MZ-v1", {"n_probes": 5}, log=tmp_path / "log.jsonl")
    sync.calls.clear()  # the header's
    writes = []
    for outcome in (0, 1, 1):
        session.next_controls()
        started = time.monotonic()
        session.record(outcome)
        returned = time.monotonic()
        writes.append((started, returned, (tmp_path / "log.jsonl").stat().st_size))
    session.close()
    assert len(sync.calls) == 4  # one per record, and close()'s
    for (_, returned, size), (_, sync_end, synced) in zip(writes, sync.calls, strict=False):
        assert returned < sync_end and synced == size  # record() returned before its own sync ended
    for (_, sync_end, _), (_, returned, _) in zip(sync.calls, writes[1:], strict=False):
        assert returned >= sync_end  # and the next record waited for it


def test_a_failed_background_sync_stops_the_session_before_the_next_record(tmp_path, monkeypatch):
    log = tmp_path / "log.jsonl"
    failing = SlowSync(0.0).install(monkeypatch)
    session = LabSession.start("random", "MZ-v1", {"n_probes": 5}, log=log)
    session.next_controls()
    session.record(1)
    failing.fail_above = log.stat().st_size  # the next record's sync fails
    session.next_controls()
    session.record(0)  # written; its sync fails in the background
    session.next_controls()
    with pytest.raises(OSError, match=r"Errno 5\] syncing the log failed in the background"):
        session.record(1)
    with pytest.raises(RuntimeError, match="stopped: writing probe 3"):
        session.record(1)
    assert len(read_log(log)[1]) == 2  # nothing of probe 3 was written


def test_an_interval_durability_syncs_at_most_every_interval_and_soon_after_the_last_record(tmp_path, monkeypatch):
    sync = SlowSync(0.0).install(monkeypatch)
    log = tmp_path / "log.jsonl"
    session = LabSession.start("random", "MZ-v1", {"n_probes": 30}, log=log, durability="40ms")
    sync.calls.clear()
    started = time.monotonic()
    for outcome in [0, 1] * 10:
        session.next_controls()
        session.record(outcome)
    elapsed = time.monotonic() - started
    time.sleep(0.15)  # no more records: the last ones are synced within the interval all the same
    assert sync.calls and sync.calls[-1][2] == log.stat().st_size
    # the records' syncs: the header's may start before the loop and end in it, on a loaded machine
    calls = [call for call in sync.calls if call[0] >= started]
    # one sync per batch of lines read from the pipe, 40 ms apart: during the records' span, then the batch read while
    # the last of those waited (its lines were written before that sync, which covered them), then none
    assert len(calls) < elapsed / 0.04 + 3
    assert all(b[0] - a[0] >= 0.035 for a, b in zip(sync.calls, sync.calls[1:], strict=False))
    session.close()
    assert json.loads(log.read_text().splitlines()[0])["durability"] == "40ms"


@pytest.mark.parametrize("bad, error", [("fast", ValueError), ("0ms", ValueError), ("0.5ms", ValueError),
                                        ("60001ms", ValueError), ("-5ms", ValueError), ("nanms", ValueError),
                                        ("1e3ms", ValueError), (" record", ValueError), ("RECORD", ValueError),
                                        ("50 ms", ValueError), (50, TypeError), (None, TypeError), (True, TypeError)])
def test_a_bad_durability_is_refused_before_the_log_is_made(tmp_path, bad, error):
    with pytest.raises(error, match="durability must be"):
        LabSession.start("random", "MZ-v1", log=tmp_path / "log.jsonl", durability=bad)
    assert not (tmp_path / "log.jsonl").exists()


def test_the_durabilities_and_an_older_logs_fsync(tmp_path):
    assert [check_durability(d) for d in ("record", "none", "1ms", "2.5ms", "60000ms")] == \
        ["record", "none", "1ms", "2.5ms", "60000ms"]
    log = tmp_path / "log.jsonl"
    run(log, OUTCOMES[:3], durability="none")
    lines = log.read_text().splitlines()
    header = json.loads(lines[0])
    assert header["durability"] == "none"
    for fsync, durability in ((True, "record"), (False, "none")):  # a log written before durability was recorded
        old = {key: value for key, value in header.items() if key != "durability"} | {"fsync": fsync}
        log.write_text("\n".join([json.dumps(old), *lines[1:]]) + "\n")
        session = LabSession.resume(log)
        assert session.durability == durability and session.probes_used == 3
        session.close()
    log.write_text("\n".join([json.dumps({**header, "durability": "sometimes"}), *lines[1:]]) + "\n")
    with pytest.raises(ValueError, match="durability must be"):
        LabSession.resume(log)


def test_close_waits_for_the_last_sync_and_a_dropped_session_stops_its_thread(tmp_path, monkeypatch):
    sync = SlowSync(0.05).install(monkeypatch)
    session = LabSession.start("random", "MZ-v1", {"n_probes": 5}, log=tmp_path / "log.jsonl")
    session.next_controls()
    session.record(1)
    session.close()
    assert sync.calls[-1][2] == (tmp_path / "log.jsonl").stat().st_size
    dropped = LabSession.start("random", "MZ-v1", {"n_probes": 5}, log=tmp_path / "other.jsonl")
    thread = dropped._log._thread
    assert thread.is_alive()
    del dropped
    gc.collect()
    thread.join(timeout=30)  # it returns once its pipe is closed: soon, however loaded the machine
    assert not thread.is_alive()


def test_a_log_line_or_header_that_names_a_key_twice_is_refused(tmp_path):
    log = tmp_path / "log.jsonl"
    run(log, OUTCOMES[:2], durability="none")
    lines = log.read_text().splitlines()
    edited = lines[2].replace('"outcome": ', '"outcome": 0, "outcome": ', 1)  # which json reads as the last
    log.write_text("\n".join([*lines[:2], edited]) + "\n")
    with pytest.raises(ValueError, match=r"line 3 is not valid JSON: an object names the key\(s\) \['outcome'\]"):
        LabSession.resume(log)
    log.write_text("\n".join([lines[0].replace('"seed": ', '"seed": 5, "seed": ', 1), *lines[1:]]) + "\n")
    with pytest.raises(ValueError, match=r"line 1 \(the header\) is not valid JSON: .*\['seed'\]"):
        read_log(log)
