"""Issue 35: sets of files land together, and a killed writer's temporary files do not stay forever.

``files.all_or_none`` commits every file a block writes (``scripts/calibrate.py``'s grid and the networks
trained on it) all or none; ``files.clear_stale`` removes the temporary files of writers that died (their
lock is free) on the next write to the same destination, keeps those of a writer still running, and
reports backups an interrupted set left.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from scripting import ROOT, assert_clean_error

from interferometer_gym import files
from interferometer_gym.files import AtomicFile, all_or_none, atomic_files, clear_stale, is_temporary, write_text

resource = pytest.importorskip("resource")  # POSIX only
pytest.importorskip("fcntl")


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def calibrate(out: Path, *args: str, file_size_limit: int | None = None) -> subprocess.CompletedProcess:
    """``scripts/calibrate.py`` on a tiny MZ grid, as a user runs it, optionally under ``ulimit -f``."""
    def limit() -> None:
        if file_size_limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    return subprocess.run([sys.executable, "scripts/calibrate.py", "--device", "ideal", "--family", "MZ",
                           "--phase-range", "half", "--quick", "--out", str(out), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, preexec_fn=limit, check=False)


@pytest.mark.slow  # over 5 s (two calibrations): runs in CI's slow step (.ci/run)
def test_calibrate_overwrite_on_a_full_disk_keeps_the_previous_set_whole(tmp_path):
    """The grid (1 kB) and the NN (40 kB) fit under the limit, the surrogate (80 kB) does not: none is replaced.

    Before, the new grid and NN landed beside the surrogate trained on the old grid."""
    assert calibrate(tmp_path).returncode == 0
    before = snapshot(tmp_path)
    sizes = sorted(len(data) for data in before.values())
    assert len(before) == 3 and sizes[1] < 60_000 < sizes[2]
    result = calibrate(tmp_path, "--seed", "3", "--overwrite", file_size_limit=60_000)
    assert_clean_error(result, r"cannot write .*mz-half-ideal\.surrogate\.npz: File too large")
    assert snapshot(tmp_path) == before
    assert calibrate(tmp_path, "--seed", "3", "--overwrite").returncode == 0
    assert all(snapshot(tmp_path)[name] != data for name, data in before.items())  # unlimited: all three new


def test_a_failed_second_write_replaces_nothing(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    write_text(a, "old a", False)
    write_text(b, "old b", False)
    with pytest.raises(OSError, match="No space"), all_or_none():
        write_text(a, "new a", True)
        assert a.read_text() == "old a"  # written and synced, not yet in place
        raise OSError(errno.ENOSPC, "No space left on device")
    assert snapshot(tmp_path) == {"a.txt": b"old a", "b.txt": b"old b"}


def test_a_failed_rename_undoes_the_renames_made(tmp_path, monkeypatch):
    for name in "abc":
        write_text(tmp_path / name, f"old {name}", False)
    real_replace = os.replace

    def replace(src, dst):
        if Path(dst).name == "c":
            raise OSError(errno.EIO, "I/O error")
        return real_replace(src, dst)

    monkeypatch.setattr(files.os, "replace", replace)
    with pytest.raises(OSError, match=r"cannot write .*c: I/O error"), all_or_none():
        write_text(tmp_path / "a", "new a", True)
        with atomic_files([tmp_path / "b"], True, "w") as (handle,), all_or_none():  # both join the outer set
            handle.write("new b")
        write_text(tmp_path / "c", "new c", True)
    assert snapshot(tmp_path) == {name: f"old {name}".encode() for name in "abc"}
    monkeypatch.undo()
    with all_or_none():
        for name in "abc":
            write_text(tmp_path / name, f"new {name}", True)
    assert snapshot(tmp_path) == {name: f"new {name}".encode() for name in "abc"}


def test_an_error_creating_the_temporary_file_names_the_destination(tmp_path, monkeypatch):
    real_open = os.open

    def full_disk(path, *args):
        if is_temporary(path):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_open(path, *args)

    monkeypatch.setattr(files.os, "open", full_disk)
    with pytest.raises(OSError, match=r"cannot write .*out\.json: No space left on device") as info:
        write_text(tmp_path / "out.json", "{}", False)
    assert ".tmp" not in str(info.value)


WRITER = """
import sys, time
from interferometer_gym.files import AtomicFile
f = AtomicFile(sys.argv[1], overwrite=True)
f.write("half of a result")
f.flush()
print(f.temp, flush=True)
time.sleep(120)
"""


def test_a_killed_writers_temporary_file_is_removed_by_the_next_write_a_living_ones_kept(tmp_path, monkeypatch):
    monkeypatch.setattr(files, "STALE_AFTER_S", 0.0)
    target = tmp_path / "result.json"
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        temp = Path(writer.stdout.readline().strip())
        assert temp.exists() and is_temporary(temp)
        write_text(target, "mine", True)  # the writer still runs: its file is left alone
        assert temp.exists()
        writer.send_signal(signal.SIGKILL)
        writer.wait(timeout=30)
    finally:
        writer.kill()
        writer.stdout.close()
    assert clear_stale(tmp_path / "other.json") == []  # another destination's files are not touched
    assert temp.exists()
    write_text(target, "mine again", True)
    assert snapshot(tmp_path) == {"result.json": b"mine again"}


def test_a_fresh_temporary_file_is_kept_and_a_backup_is_reported(tmp_path):
    target = tmp_path / "agent.npz"
    fresh = tmp_path / ".agent.npz.0123abcd.tmp"
    fresh.write_text("a writer that has just created its file, before taking the lock")
    backup = tmp_path / ".agent.npz.89abcdef.bak"
    backup.write_text("the previous version, left by a set killed between its renames")
    old = time.time() - 60
    os.utime(backup, (old, old))
    assert clear_stale(target) == []  # too young to judge (its ctime is now), and a backup is never removed
    assert fresh.exists() and backup.exists()
    files_stale = files.STALE_AFTER_S
    try:
        files.STALE_AFTER_S = 0.0
        with pytest.warns(UserWarning, match=r"\.agent\.npz\.89abcdef\.bak is the backup of .*agent\.npz"):
            assert clear_stale(target) == [fresh]
    finally:
        files.STALE_AFTER_S = files_stale
    assert backup.exists() and not fresh.exists()


def test_a_queued_file_cannot_be_committed_twice(tmp_path):
    with pytest.raises(ValueError, match="already committed"), all_or_none():
        file = AtomicFile(tmp_path / "x", overwrite=False)
        file.commit()
        file.commit()
    assert list(tmp_path.iterdir()) == []


def test_a_file_whose_name_is_as_long_as_allowed_is_written(tmp_path):
    """Before: ``File name too long``, as the temporary name adds 14 characters to a 255-byte name."""
    target = tmp_path / ("x" * 250 + ".json")
    write_text(target, "{}", False)
    assert snapshot(tmp_path) == {target.name: b"{}"}
    living = AtomicFile(target, overwrite=True)  # its temporary file is locked: kept
    temp = living.temp
    assert len(temp.name.encode()) <= 255 and is_temporary(temp)
    files.STALE_AFTER_S, stale_after = 0.0, files.STALE_AFTER_S
    try:
        os.close(os.open(temp.with_name(temp.name[:-12] + "89abcdef.tmp"), os.O_CREAT | os.O_WRONLY))
        assert len(clear_stale(target)) == 1  # a killed writer's, found by the same cut name
        assert temp.exists()
    finally:
        files.STALE_AFTER_S = stale_after
        living.discard()
    assert snapshot(tmp_path) == {target.name: b"{}"}


def test_the_reproduction_page_and_its_figures_land_together(tmp_path, monkeypatch):
    """Before: a page that failed to be written left its figures, new, beside the old page."""
    from baselines.registry import resolve_agent
    from interferometer_gym.analysis import reproduction

    def no_page(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(reproduction, "write_doc", no_page)
    with pytest.raises(OSError, match="No space"):
        reproduction.reproduce(["2a"], tmp_path, resolve_agent, quick=True)
    assert not [p for p in tmp_path.rglob("*") if p.is_file()]
