"""Issue 21, item 2: every writer is atomic, and make_results replaces nothing without being asked.

A write that fails keeps the old file intact, byte for byte, and leaves no temporary or partial file
(an agent's ``.npz`` + ``.json``: both or neither). Failures are real ones: each writer runs in a forked
child whose files may not grow past a few bytes (``RLIMIT_FSIZE``, with ``SIGXFSZ`` ignored so the write
raises ``OSError(EFBIG)``), as on a full disk or a quota. Then the mechanism's own cases (rollback of a
pair, a file that appears while writing, ``KeyboardInterrupt``), and ``make_results``' refusal and list.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import warnings
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scripting import assert_clean_error, run_script

from baselines.agents import Agent
from baselines.sweep import CSVLog
from interferometer_gym import files
from interferometer_gym.analysis import leaderboard
from interferometer_gym.analysis.cli import default_results_path
from interferometer_gym.analysis.leaderboard import build, entry_status, is_stale, make_results
from interferometer_gym.calibration import CalibrationData
from interferometer_gym.evaluation import (
    VARIANT_FIELDS,
    agent_env_kwargs,
    describe_variant,
    jsonable,
    load_results,
    save_results,
)
from interferometer_gym.files import (
    AtomicFile,
    atomic_files,
    atomic_write,
    is_temporary,
    save_figure,
    save_npz,
    write_page,
    write_text,
)
from interferometer_gym.learned import NNPosterior, SurrogateLikelihood
from interferometer_gym.learned.builders import shipped_file
from interferometer_gym.loading import FileFormatError

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).parent / "fixtures"
AGENT = ROOT / "baselines" / "pretrained" / "cem-MZ-v0-likelihood-ideal-full.npz"

resource = pytest.importorskip("resource")  # POSIX only
pytestmark = pytest.mark.skipif(not hasattr(os, "fork") or not hasattr(signal, "SIGXFSZ"),
                                reason="needs fork and RLIMIT_FSIZE")


def under_size_limit(limit: int, write: Callable[[], object]) -> str:
    """Run ``write()`` in a forked child that may not grow a file past ``limit`` bytes; returns what happened:
    ``"ok"``, or ``"<exception type> <errno> <message>"``."""
    read_end, write_end = os.pipe()
    with warnings.catch_warnings():  # Python 3.12+ warns about forking a process with threads: the child only writes
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:  # the child: report through the pipe, never return into pytest
        try:
            os.close(read_end)
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            hard = resource.getrlimit(resource.RLIMIT_FSIZE)[1]
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, hard))
            try:
                write()
                report = "ok"
            except BaseException as err:
                report = f"{type(err).__name__} {getattr(err, 'errno', None)} {err}"
            os.write(write_end, report.encode()[:8000])
        finally:
            os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as pipe:
        report = pipe.read().decode()
    os.waitpid(pid, 0)
    return report


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes), and every folder (-> b"<folder>")."""
    return {p.relative_to(folder).as_posix(): (p.read_bytes() if p.is_file() else b"<folder>")
            for p in sorted(folder.rglob("*"))}


def assert_fails_and_keeps(folder: Path, limit: int, write: Callable[[], object]) -> None:
    """``write`` fails with EFBIG under ``limit`` and ``folder`` is exactly as before: old files byte for byte,
    no temporary or partial file, no new folder."""
    before = snapshot(folder)
    report = under_size_limit(limit, write)
    assert report.split()[:2] == ["OSError", str(errno.EFBIG)], report
    assert snapshot(folder) == before


def old_files(folder: Path, *names: str) -> list[Path]:
    paths = [folder / name for name in names]
    for path in paths:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(f"the old {path.name}, which must survive\n".encode())
    return paths


def mz_data() -> CalibrationData:
    return CalibrationData.load(shipped_file("mz-half-ideal", "calibration"))


def fig():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(3, 2), dpi=80)
    FigureCanvasAgg(figure)
    figure.subplots().plot(np.arange(50) ** 0.5)
    return figure


# -- every writer under a file-size limit ----------------------------------------------------------
WRITERS: dict[str, tuple[tuple[str, ...], Callable[[Path], object]]] = {
    "save_results": (("r.json",), lambda d: save_results(load_results(FIXTURES / "mz_zero.json"), d / "r.json",
                                                          overwrite=True)),
    "CalibrationData.save": (("grid.npz",), lambda d: mz_data().save(d / "grid.npz", overwrite=True)),
    "CalibrationData.to_csv": (("grid.csv",), lambda d: mz_data().to_csv(d / "grid.csv", overwrite=True)),
    "NNPosterior.save": (("nn.npz",), lambda d: NNPosterior.load(shipped_file("mz-half-ideal", "nn")).save(
        d / "nn.npz", overwrite=True)),
    "SurrogateLikelihood.save": (("s.npz",), lambda d: SurrogateLikelihood.load(
        shipped_file("mz-half-ideal", "surrogate")).save(d / "s.npz", overwrite=True)),
    "Agent.save": (("agent.npz", "agent.json"), lambda d: Agent.load(AGENT).save(d / "agent.npz", overwrite=True)),
    "write_page": (("page.md",), lambda d: write_page(d / "page.md", "T", "body " * 400, "x", overwrite=True)),
    "save_figure": (("f.png",), lambda d: save_figure(fig(), d / "f.png", overwrite=True)),
    "save_npz": (("a.npz",), lambda d: save_npz(d / "a.npz", {"x": np.arange(1000)}, overwrite=True)),
    "leaderboard.build": (("lb.md", "lb.png"), lambda d: build_leaderboard(d)),
    "CSVLog": (("log.csv",), lambda d: write_log(d / "log.csv")),
}


def build_leaderboard(folder: Path) -> None:
    """The page and its figure (committed together) from one results file kept outside ``folder``."""
    results = folder.parent / f"{folder.name}-results"
    results.mkdir(exist_ok=True)
    shutil.copy(FIXTURES / "mz_zero.json", results)
    build(results, folder / "lb.md", folder / "lb.png", overwrite=True)


def write_log(path: Path) -> None:
    with CSVLog(path, overwrite=True) as log:  # as train_run and scripts/train.py use it
        for i in range(100):
            log({"iteration": i, "return_mean": 0.5 * i})


@pytest.mark.parametrize("writer", list(WRITERS))
def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, writer):
    names, write = WRITERS[writer]
    old_files(tmp_path, *names)
    assert_fails_and_keeps(tmp_path, 200, lambda: write(tmp_path))
    assert under_size_limit(2**40, lambda: write(tmp_path)) == "ok"  # the same write, unlimited, replaces them
    assert all((tmp_path / name).read_bytes() != b"" and b"must survive" not in (tmp_path / name).read_bytes()
               for name in names)
    assert not [p for p in tmp_path.iterdir() if is_temporary(p)]


def test_a_failed_first_save_leaves_nothing_not_even_its_folder(tmp_path):
    agent = Agent.load(AGENT)
    assert_fails_and_keeps(tmp_path, 200, lambda: agent.save(tmp_path / "new" / "deeper" / "agent.npz"))
    assert_fails_and_keeps(tmp_path, 200, lambda: save_results(load_results(FIXTURES / "mz_zero.json"),
                                                                tmp_path / "new" / "r.json"))
    assert list(tmp_path.iterdir()) == []


def test_an_agent_pair_is_kept_whole_when_the_second_file_fails(tmp_path):
    """The ``.npz`` fits under the limit, the ``.json`` (a long note in the metadata) does not: neither lands."""
    shutil.copy(AGENT, tmp_path / "agent.npz")
    shutil.copy(AGENT.with_suffix(".json"), tmp_path / "agent.json")
    agent = Agent.load(AGENT)
    agent.metadata["note"] = "x" * 20_000
    scratch = tmp_path.parent / f"{tmp_path.name}-scratch"
    scratch.mkdir()
    agent.save(scratch / "agent.npz")
    npz_size, json_size = (scratch / "agent.npz").stat().st_size, (scratch / "agent.json").stat().st_size
    assert npz_size < 10_000 < json_size
    assert_fails_and_keeps(tmp_path, 10_000, lambda: agent.save(tmp_path / "agent.npz", overwrite=True))
    assert "note" not in Agent.load(tmp_path / "agent.npz").metadata  # the old pair, still loadable


# -- the mechanism ---------------------------------------------------------------------------------
def test_a_pair_is_rolled_back_when_the_second_replace_fails(tmp_path, monkeypatch):
    shutil.copy(AGENT, tmp_path / "agent.npz")
    shutil.copy(AGENT.with_suffix(".json"), tmp_path / "agent.json")
    agent = Agent.load(AGENT)
    agent.metadata["note"] = "new"
    before = snapshot(tmp_path)
    real_replace, calls = os.replace, []

    def replace(src, dst):
        calls.append(Path(dst).name)
        if Path(dst).name == "agent.json":  # the .npz is already in place: it must be put back
            raise error
        return real_replace(src, dst)

    monkeypatch.setattr(files.os, "replace", replace)
    for error in (OSError(errno.EIO, "I/O error"), KeyboardInterrupt()):
        calls.clear()
        with pytest.raises(type(error)):
            agent.save(tmp_path / "agent.npz", overwrite=True)
        assert calls[:2] == ["agent.npz", "agent.json"]  # the data file first, the metadata last
        assert snapshot(tmp_path) == before
    monkeypatch.undo()
    agent.save(tmp_path / "agent.npz", overwrite=True)
    assert Agent.load(tmp_path / "agent.npz").metadata["note"] == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["agent.json", "agent.npz"]


def test_a_first_pair_is_removed_when_the_second_file_cannot_land(tmp_path, monkeypatch):
    """Without ``overwrite`` a ``.json`` that appears while the pair is written is not replaced, and the
    ``.npz`` already linked into place is removed again."""
    agent = Agent.load(AGENT)
    real_link = os.link

    def link(src, dst):
        if Path(dst).name == "agent.json":
            Path(dst).write_text("someone else's")
        return real_link(src, dst)

    monkeypatch.setattr(files.os, "link", link)
    with pytest.raises(FileExistsError, match=r"agent\.json exists"):
        agent.save(tmp_path / "agent.npz")
    assert snapshot(tmp_path) == {"agent.json": b"someone else's"}


def test_without_overwrite_a_file_that_appears_meanwhile_is_not_replaced(tmp_path):
    path = tmp_path / "out.txt"
    file = AtomicFile(path, overwrite=False)
    file.write("mine")
    path.write_text("theirs")
    with pytest.raises(FileExistsError, match=r"out\.txt exists"):
        file.commit()
    assert snapshot(tmp_path) == {"out.txt": b"theirs"}


def test_an_interrupted_write_leaves_the_old_file(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(KeyboardInterrupt), atomic_write(path, overwrite=True) as handle:
        handle.write("new, half")
        assert [p.name for p in tmp_path.iterdir() if is_temporary(p)]  # a temporary file beside it meanwhile
        raise KeyboardInterrupt
    assert snapshot(tmp_path) == {"out.txt": b"old"}
    with pytest.raises(RuntimeError), atomic_files([tmp_path / "a", tmp_path / "b"], False, "w") as (a, _):
        a.write("x")
        raise RuntimeError
    assert snapshot(tmp_path) == {"out.txt": b"old"}


def test_refusals_come_before_any_temporary_file(tmp_path):
    (tmp_path / "agent.json").write_text("mine")
    with pytest.raises(FileExistsError, match=r"agent\.json exists"):
        Agent.load(AGENT).save(tmp_path / "agent.npz")
    write_text(tmp_path / "x.txt", "a", False)
    with pytest.raises(FileExistsError, match=r"x\.txt exists"):
        write_text(tmp_path / "x.txt", "b", False)
    assert snapshot(tmp_path) == {"agent.json": b"mine", "x.txt": b"a"}
    with pytest.raises(ValueError, match="mode"):
        AtomicFile(tmp_path / "y", True, "a")


def test_a_replaced_file_keeps_its_mode_and_npz_names_are_kept(tmp_path):
    path = tmp_path / "x.txt"
    path.write_text("old")
    path.chmod(0o640)
    write_text(path, "new", overwrite=True)
    assert path.read_text() == "new" and (path.stat().st_mode & 0o777) == 0o640
    save_npz(tmp_path / "arrays.data", {"x": np.arange(3)}, overwrite=False)  # np.savez would write arrays.data.npz
    with np.load(tmp_path / "arrays.data") as archive:
        assert archive["x"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.data", "x.txt"]


def test_a_run_log_grows_beside_its_place_and_lands_only_when_closed(tmp_path):
    (tmp_path / "log.csv").write_text("old log\n")
    log = CSVLog(tmp_path / "log.csv", overwrite=True)
    log({"iteration": 0, "return_mean": 1.0})
    (temp,) = [p for p in tmp_path.iterdir() if is_temporary(p)]
    assert temp.name.startswith(".log.csv.") and "return_mean" in temp.read_text()  # flushed row by row
    log.close(commit=False)  # a failed run
    assert snapshot(tmp_path) == {"log.csv": b"old log\n"}
    log = CSVLog(tmp_path / "log.csv", overwrite=True)
    log({"iteration": 0, "return_mean": 1.0})
    log.close()
    log.close()  # a second close does nothing
    assert (tmp_path / "log.csv").read_text().splitlines() == ["iteration,return_mean", "0,1.0"]
    with pytest.raises(FileExistsError, match=r"log\.csv exists"):
        CSVLog(tmp_path / "log.csv")


def test_a_failed_training_run_leaves_its_config_and_no_log(tmp_path, monkeypatch):
    """``train_run``: ``config.json`` is written first; the log of a run that fails is removed with it."""
    from baselines import sweep
    from baselines.cem import CEMConfig

    def failing_training(env_id, env_kwargs, config, seed, callback, checkpoint):
        callback({"iteration": 0, "return_mean": 1.0})
        raise RuntimeError("diverged")

    monkeypatch.setattr(sweep, "train_cem", failing_training)
    with pytest.raises(RuntimeError, match="diverged"):
        sweep.train_run(tmp_path / "run", "cem", "MZ-v0", {"n_probes": 5}, CEMConfig(), seed=1)
    assert sorted(snapshot(tmp_path)) == ["run", "run/config.json"]
    with pytest.raises(FileExistsError, match=r"config\.json exists"):  # nothing replaced unasked, before training
        sweep.train_run(tmp_path / "run", "cem", "MZ-v0", {"n_probes": 5}, CEMConfig(), seed=1)


# -- make_results replaces nothing without being asked ---------------------------------------------
ENV, VARIANT = "MZ-v0", {"update": "likelihood", "device": "ideal", "phase_range": "half"}
ONLY = "mz_likelihood_ideal_half"


def fake_agent(name: str):
    return SimpleNamespace(metadata={"env_id": ENV, "phase_range": "half", "trained_as": name})


def factory(name, env_id, variant, env_kwargs, seed):
    if name in ("info-gain", "cem", "ppo"):
        raise KeyError(f"no {name} here")
    return fake_agent(name)


def entry(results_dir: Path, name: str) -> Path:
    return default_results_path(ENV, VARIANT, name, "core", results_dir)


def current_results(name: str) -> dict:
    """A valid results file of the agent ``fake_agent(name)`` on the variant as it is built now."""
    data = load_results(FIXTURES / "mz_zero.json")
    described = describe_variant(ENV, agent_env_kwargs(fake_agent(name), ENV, VARIANT))
    return {**data, "variant": {**data["variant"], **{k: described[k] for k in VARIANT_FIELDS}},
            "agent": {"name": name, "metadata": jsonable(fake_agent(name).metadata)}}


def fill(results_dir: Path) -> dict[str, Path]:
    """zero: current; random: stale (another agent); fisher-greedy: invalid (schema 1); bayes-risk: unreadable."""
    paths = {name: entry(results_dir, name) for name in ("zero", "random", "fisher-greedy", "bayes-risk")}
    save_results(current_results("zero"), paths["zero"])
    save_results({**current_results("random"), "agent": {"name": "random", "metadata": {"retrained": True}}},
                 paths["random"])
    paths["fisher-greedy"].write_text(json.dumps({**current_results("fisher-greedy"), "schema_version": 1}))
    paths["bayes-risk"].write_text("{not json")
    return paths


def test_entry_status_tells_current_stale_invalid_and_unreadable_apart(tmp_path):
    paths = fill(tmp_path)
    status = {name: entry_status(path, fake_agent(name), ENV, VARIANT) for name, path in paths.items()}
    assert status["zero"] == ("current", "")
    assert status["random"][0] == "stale" and "another agent" in status["random"][1]
    assert status["fisher-greedy"][0] == "invalid" and "schema_version is 1" in status["fisher-greedy"][1]
    assert status["bayes-risk"][0] == "unreadable" and "not valid JSON" in status["bayes-risk"][1]
    assert is_stale(paths["random"], fake_agent("random"), ENV, VARIANT)
    assert not is_stale(paths["zero"], fake_agent("zero"), ENV, VARIANT)
    with pytest.raises(FileFormatError, match="not valid JSON"):  # unparsable is not "stale"
        is_stale(paths["bayes-risk"], fake_agent("bayes-risk"), ENV, VARIANT)
    with pytest.raises(ValueError, match="schema_version"):
        is_stale(paths["fisher-greedy"], fake_agent("fisher-greedy"), ENV, VARIANT)


def test_make_results_replaces_nothing_without_being_asked_and_lists_why(tmp_path, monkeypatch, capsys):
    paths = fill(tmp_path)
    before = snapshot(tmp_path)
    sizes: dict[str, dict] = {}

    def evaluate(agent, env_id, variant, protocol, agent_name, progress, **kwargs):
        sizes[agent_name] = kwargs
        return current_results(agent_name)

    monkeypatch.setattr(leaderboard, "evaluate", evaluate)
    written, unavailable, refused = make_results(factory, tmp_path, only=ONLY)
    assert written == [] and sizes == {} and len(unavailable) == 3
    assert [(r.path, r.status) for r in refused] == [(paths["random"], "stale"),
                                                     (paths["fisher-greedy"], "invalid"),
                                                     (paths["bayes-risk"], "unreadable")]
    assert str(refused[2]).startswith(f"{paths['bayes-risk']}: unreadable: ") and "not valid JSON" in str(refused[2])
    assert snapshot(tmp_path) == before
    assert f"keep {paths['zero']}" in capsys.readouterr().out
    # --overwrite-stale: exactly the refused ones, each at the sizes it recorded (none for the unreadable one)
    written, _, refused = make_results(factory, tmp_path, only=ONLY, overwrite_stale=True)
    assert written == [paths["random"], paths["fisher-greedy"], paths["bayes-risk"]] and refused == []
    recorded = {"n_truths": 2, "repetitions": 2, "n_probes": 100}
    assert sizes == {"random": recorded, "fisher-greedy": recorded, "bayes-risk": {}}
    assert paths["zero"].read_bytes() == before[paths["zero"].name]
    # --overwrite: every existing entry, with the full protocol
    sizes.clear()
    written, _, refused = make_results(factory, tmp_path, only=ONLY, overwrite=True)
    assert len(written) == 4 and refused == [] and all(s == {} for s in sizes.values())
    # a missing entry is written without any flag
    paths["zero"].unlink()
    written, _, refused = make_results(factory, tmp_path, only=ONLY)
    assert written == [paths["zero"]] and refused == []
    assert not [p for p in tmp_path.iterdir() if is_temporary(p)]


def test_make_results_script_lists_what_it_kept_and_asks_for_the_flag(tmp_path):
    target = entry(tmp_path, "zero")
    target.write_text("{not json")
    page = tmp_path / "lb.md"
    result = run_script("make_results.py", "--results", tmp_path, "--only", target.stem, "--out", page,
                        "--figure", tmp_path / "lb.png")
    assert_clean_error(result, "--overwrite-stale .*--overwrite")
    assert f"{target}: unreadable: " in result.stdout and "not valid JSON" in result.stdout
    assert "not rebuilt" in result.stdout and not page.exists()
    assert target.read_text() == "{not json" and sorted(p.name for p in tmp_path.iterdir()) == [target.name]
