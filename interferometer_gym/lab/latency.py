"""Per-probe decision time of the lab loop: outcome in, next control out (``scripts/benchmark_latency.py``).

For each agent and update, a :class:`~interferometer_gym.lab.LabSession` on ``FourArm-v1`` (1000 particles
for the likelihood update) is fed outcomes of the simulated imperfect chip (``make_chip(CHIP_SEED)``, the
truths drawn in the core box). Timed per probe: in process, ``record(outcome)`` then ``next_controls()``;
over the socket, one ``record`` request to a :class:`~interferometer_gym.lab.server.LabServer` on loopback
(its reply carries the next controls), the server in a thread of the same process. The chip's draw is not
timed. Each row is measured twice, in turn: on the *default path* (``durability="record"``: each log line
synced by a background thread beside the next decision, the logs in the folder the user names, on the disk
the lab will use) and *compute only* (``durability="none"``: the code's own cost); beside them, that folder's
bare ``write`` + ``os.fsync`` of one log line (:func:`fsync_times`), what a sync paid in series would add, by
which the default path is judged (:data:`DEFAULT_PATH_SLACK_US`). Agents come from an *agent factory*
(``baselines.registry.resolve_agent``'s signature, docs/design.md §8).

The results go into ``docs/performance.md``, the page that also holds the benchmark's
(:func:`write_performance_page`), and are kept in ``docs/performance.json`` beside it (:func:`latency_record`).
"""

from __future__ import annotations

import itertools
import json
import os
import tempfile
import textwrap
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.benchmark import RECORD_KEYS, benchmark_body
from ..devices import CHIP_SEED, make_chip
from ..families import CORE_MARGIN, family_of_env
from ..files import atomic_files, check_output, page_text
from ..loading import FileFormatError, read_json
from ..pcrb import scalar_recursion, scalar_steady_state
from ..validation import check_positive_int
from .server import LabClient, LabServer
from .session import LabSession, read_log

__all__ = [
    "AGENTS",
    "BARE_SYNCS",
    "DEFAULT_PATH_SLACK_US",
    "DRIFT_CHECKPOINTS",
    "DRIFT_ENV_ID",
    "MODES",
    "TARGETS",
    "UPDATES",
    "check_performance_outputs",
    "claim_text",
    "default_path_limit",
    "drift_run",
    "drift_summary",
    "file_system",
    "fsync_times",
    "latency_record",
    "latency_result",
    "latency_section",
    "latency_table",
    "measure",
    "performance_results_path",
    "probe_times",
    "read_performance_results",
    "targets_table",
    "write_performance_page",
]

ENV_ID = "FourArm-v1"
#: The agents measured (names for the agent factory) and the updates.
AGENTS = ("random", "fisher_greedy", "bayes_risk", "cem", "ppo")
UPDATES = ("likelihood", "learned")
#: Probes per session (one episode).
SESSION_PROBES = 100
#: The latency targets: (agent, update, where, statistic, limit in microseconds).
TARGETS = [(agent, "likelihood", where, stat, limit) for agent in ("cem", "ppo")
           for where, stat, limit in (("in process", "median", 100.0), ("in process", "p99", 300.0),
                                      ("socket", "p99", 1000.0))]
#: The two ways each row is measured: the durability of its sessions' logs.
MODES = {"default": "record", "compute": "none"}
#: The default path's target: median <= max(compute-only median, bare fsync median) + this (microseconds).
DEFAULT_PATH_SLACK_US = 30.0


def _truth(rng: np.random.Generator) -> np.ndarray:
    family = family_of_env(ENV_ID).at(None)
    return rng.uniform(family.low + CORE_MARGIN, family.high - CORE_MARGIN)


def probe_times(agent_factory: Callable[..., Any], agent: str, update: str, n_probes: int, socket: bool,
                folder: Path, seed: int = 0, durability: str = "record") -> tuple[np.ndarray, np.ndarray]:
    """Seconds per probe (outcome in -> next controls out) over ``n_probes`` timed probes, in sessions of
    :data:`SESSION_PROBES` logging to ``folder`` with ``durability``, of wall time and of this process's CPU
    time (client and server threads; other jobs on the machine do not dilute it; the sync thread's wait for the
    disk is not CPU time); ``socket``: through a loopback server. A first session of 10 probes warms up,
    untimed."""
    chip, rng = make_chip(CHIP_SEED), np.random.default_rng(seed)
    times: list[float] = []
    cpu: list[float] = []
    session_index = 0
    while len(times) < n_probes:
        warmup = session_index == 0
        log = folder / f"{agent}-{update}-{'socket' if socket else 'local'}-{durability}-{session_index}.jsonl"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # PPO was trained with another reward mode
            session = LabSession.start(agent, ENV_ID, {"update": update, "n_probes": SESSION_PROBES}, log=log,
                                       seed=seed + session_index, agent_factory=agent_factory,
                                       durability=durability)
        truth = _truth(rng)
        probes = 10 if warmup else min(SESSION_PROBES, n_probes - len(times) + 1)
        if socket:
            server = LabServer(session)
            thread = threading.Thread(target=server.serve, daemon=True)
            thread.start()
            client = LabClient(server.address[1])
            controls = client.next_controls()["controls"]
            for t in range(probes):
                outcome = int(chip.sample((truth + np.asarray(controls))[None], [rng])[0])
                start, start_cpu = time.perf_counter(), time.process_time()
                reply = client.record(t + 1, outcome)
                elapsed, elapsed_cpu = time.perf_counter() - start, time.process_time() - start_cpu
                if not warmup and reply["next"] is not None:
                    times.append(elapsed)
                    cpu.append(elapsed_cpu)
                controls = None if reply["next"] is None else reply["next"]["controls"]
            client.shutdown()
            client.close()
            thread.join(10)
        else:
            controls = session.next_controls()
            for t in range(probes):
                outcome = int(chip.sample((truth + controls)[None], [rng])[0])
                start, start_cpu = time.perf_counter(), time.process_time()
                session.record(outcome)
                if t + 1 == SESSION_PROBES:
                    break  # no next controls after the last probe
                controls = session.next_controls()
                if not warmup:
                    times.append(time.perf_counter() - start)
                    cpu.append(time.process_time() - start_cpu)
            session.close()
        session_index += 1
    return np.array(times[:n_probes]), np.array(cpu[:n_probes])


#: The drift run (:func:`drift_run`): the env (the exact grid posterior on the MZ's circle), its agent, and the probe
#: counts at which the log's size is read.
DRIFT_ENV_ID, DRIFT_AGENT = "MZ-v2", "fisher_greedy"
DRIFT_CHECKPOINTS = (10_000, 50_000, 100_000)
#: Probes per block of the drift run: the drifting and the static session take turns, a block each.
DRIFT_BLOCK = 1000


def drift_run(agent_factory: Callable[..., Any], n_probes: int, folder: Path, drift_per_second: float,
              durability: str = "record", block: int = DRIFT_BLOCK, seed: int = 0) -> dict[str, Any]:
    """Two sessions of ``n_probes`` on :data:`DRIFT_ENV_ID` side by side, logging to ``folder`` with ``durability``,
    each against its own simulated MZ chip (``make_chip(CHIP_SEED, "MZ")`` with its visibility, no phase offset or
    gain error, so that the env's likelihood is the chip's) whose phase walks by ``drift_per_second`` (radians per
    square root of a second of ``time.time``, the clock of the log's timestamps): ``"drift"``, whose belief walks
    by the same drift (``LabSession.start(drift_per_second=...)``), and ``"static"``, whose belief stands still.
    They take turns, ``block`` probes each, so that the machine's load falls on both alike. Per session: seconds
    per probe (``record`` then ``next_controls``, the chip's draw untimed), the chip's phase at each probe's draw,
    the recorded estimates, posterior variances and times, the log's size at :data:`DRIFT_CHECKPOINTS`, and the
    block of each probe."""
    n_probes, block = check_positive_int("n_probes", n_probes), check_positive_int("block", block)
    runs: dict[str, dict[str, Any]] = {}
    for name, belief_drift in (("drift", drift_per_second), ("static", 0.0)):
        chip = make_chip(CHIP_SEED, "MZ", phase_offset=0.0, control_gain=1.0, drift_per_second=drift_per_second)
        chip.set_phases([1.0])
        log = folder / f"drift-{name}.jsonl"
        session = LabSession.start(DRIFT_AGENT, DRIFT_ENV_ID, {"n_probes": n_probes, "visibility": chip.visibility},
                                   log=log, seed=seed, agent_factory=agent_factory, durability=durability,
                                   drift_per_second=belief_drift)
        runs[name] = {"session": session, "chip": chip, "log": log, "rng": np.random.default_rng(seed + 1),
                      "controls": session.next_controls(), "seconds": np.empty(n_probes),
                      "truth": np.empty(n_probes), "sizes": {}}
    for start in range(0, n_probes, block):
        for run in runs.values():
            session, chip, rng = run["session"], run["chip"], run["rng"]
            for t in range(start, min(start + block, n_probes)):
                outcome = chip.probe(run["controls"], rng)
                run["truth"][t] = chip.probed_phases[0]
                began = time.perf_counter()
                session.record(outcome)
                if not session.finished:
                    run["controls"] = session.next_controls()
                run["seconds"][t] = time.perf_counter() - began
                if t + 1 in DRIFT_CHECKPOINTS:
                    run["sizes"][t + 1] = run["log"].stat().st_size
    out: dict[str, Any] = {"n_probes": n_probes, "block": block, "drift_per_second": float(drift_per_second),
                           "durability": durability, "visibility": runs["drift"]["chip"].visibility}
    for name, run in runs.items():
        run["session"].close()
        _, records = read_log(run["log"])
        with open(run["log"], "rb") as file:
            header_bytes = len(file.readline())
        out[name] = {"seconds": run["seconds"], "truth": run["truth"], "sizes": run["sizes"],
                     "header_bytes": header_bytes,
                     "estimate": np.array([r["estimate"][0] for r in records]),
                     "variance": np.array([r["covariance"][0][0] for r in records]),
                     "time": np.array([r["time"] for r in records], dtype=float)}
    return out


def drift_summary(run: dict[str, Any], burn_in: int = 1000) -> dict[str, Any]:
    """What :func:`drift_run` measured, per session: the fraction of probes whose truth lies within 3 posterior
    standard deviations of the estimate (wrapped on the circle), the mean squared error after ``burn_in``
    probes, each with the standard error of the mean of its blocks' values (the probes of a block are correlated,
    the blocks nearly not); the median seconds per probe; the log's bytes per record at each checkpoint. Beside
    them, the bound (``pcrb.scalar_recursion`` over the drifting log's intervals: its mean after ``burn_in``, and per
    block; ``pcrb.scalar_steady_state`` at the median interval), and the ratio of the drifting session's time per probe
    to the static one's: of the means of their blocks' medians (the blocks in turn), its standard error a bootstrap
    over the pairs of blocks."""
    block, out = run["block"], {}
    medians = {}
    for name in ("drift", "static"):
        part = run[name]
        error = (part["estimate"] - part["truth"] + np.pi) % (2 * np.pi) - np.pi
        inside = np.abs(error) <= 3 * np.sqrt(part["variance"])
        n = error.size
        blocks = [slice(i, min(i + block, n)) for i in range(0, n, block)]
        medians[name] = np.array([np.median(part["seconds"][b]) for b in blocks])
        late = [slice(max(b.start, burn_in), b.stop) for b in blocks if b.stop > burn_in]
        squared = np.array([np.mean(error[b] ** 2) for b in late])
        coverage = np.array([np.mean(inside[b]) for b in blocks])
        out[name] = {"inside_3_std": float(np.mean(inside)), "inside_3_std_se": _block_se(coverage),
                     "mse": float(np.mean(error[burn_in:] ** 2)), "mse_se": _block_se(squared),
                     "median_us": float(np.median(part["seconds"]) * 1e6),
                     "bytes_per_record": {n: (size - part["header_bytes"]) / n for n, size in part["sizes"].items()}}
    out["latency_ratio"] = float(np.mean(medians["drift"]) / np.mean(medians["static"]))
    pairs = np.random.default_rng(0).integers(0, medians["drift"].size, (1000, medians["drift"].size))
    out["latency_ratio_se"] = float(np.std(medians["drift"][pairs].mean(1) / medians["static"][pairs].mean(1)))
    # the bound: F the chip's best Fisher information per probe (V^2, at mid-fringe), q per probe the truth's
    # variance over the time between records, from the drifting session's log
    fisher = run["visibility"] ** 2
    q = run["drift_per_second"] ** 2 * np.diff(run["drift"]["time"])
    out["fisher"], out["median_dt_s"] = fisher, float(np.median(np.diff(run["drift"]["time"])))
    out["pcrb_steady"] = 1.0 / scalar_steady_state(fisher, run["drift_per_second"] ** 2 * out["median_dt_s"])
    bound = 1.0 / scalar_recursion(fisher, q)
    out["pcrb_run"] = float(np.mean(bound[burn_in:]))
    starts = np.arange(0, bound.size, block)
    out["pcrb_blocks"] = np.add.reduceat(bound, starts) / np.diff(np.append(starts, bound.size))
    return out


def _block_se(values: np.ndarray) -> float:
    return float(np.std(values, ddof=1) / np.sqrt(values.size)) if values.size > 1 else float("nan")


#: The bare syncs measured beside the rows, by name: whether the file is preallocated, the sync called after each
#: line, and the pause (seconds, untimed) before the next line. ``"fsync"`` is the target's: a log line's
#: ``write`` + ``os.fsync``, back to back. The log itself appends and calls ``fdatasync`` once per probe
#: (``lab/logfile.py``), which on a journalling file system can cost far less with a probe's pause between the
#: syncs than back to back: ``"fdatasync"`` pauses 100 us, about a decision. Databases preallocate their logs so
#: that ``fdatasync`` need not update the file's size (the lab's logs do not: docs/design.md §15).
BARE_SYNCS = {"fsync": (False, "fsync", 0.0), "fdatasync": (False, "fdatasync", 1e-4),
              "fdatasync_preallocated": (True, "fdatasync", 1e-4)}


def fsync_times(folder: Path, n: int = 200, kind: str = "fsync") -> np.ndarray:
    """Seconds per ``write`` + sync of a log-sized line (400 bytes) appended to an unbuffered file in ``folder``,
    the sync and the file as :data:`BARE_SYNCS` ``kind`` says: the bare cost of the disk."""
    preallocated, name, pause = BARE_SYNCS[kind]
    sync = getattr(os, name, os.fsync)
    path = folder / "fsync-probe.jsonl"
    line = b"x" * 399 + b"\n"
    out = np.empty(n)
    with open(path, "wb", buffering=0) as handle:
        if preallocated and hasattr(os, "posix_fallocate"):
            os.posix_fallocate(handle.fileno(), 0, n * len(line))
            os.fsync(handle.fileno())
        for i in range(n):
            start = time.perf_counter()
            handle.write(line)
            sync(handle.fileno())
            out[i] = time.perf_counter() - start
            if pause:
                time.sleep(pause)
    path.unlink()
    return out


def file_system(folder: str | Path) -> str:
    """The type of the file system that holds ``folder`` (``ext4``, ``tmpfs``, ...; from ``/proc/mounts``, so
    "unknown" off Linux)."""
    folder, best, kind = str(Path(folder).resolve()), "", "unknown"
    try:
        mounts = Path("/proc/mounts").read_text().splitlines()
    except OSError:
        return kind
    for line in mounts:
        fields = line.split()
        point = fields[1].replace("\\040", " ")
        if (folder == point or folder.startswith(point.rstrip("/") + "/")) and len(point) >= len(best):
            best, kind = point, fields[2]
    return kind


def _stats(seconds: np.ndarray, cpu: np.ndarray | None = None) -> dict[str, float]:
    micro = seconds * 1e6
    out = {"median": float(np.median(micro)), "p99": float(np.percentile(micro, 99)), "n": int(micro.size)}
    if cpu is not None:
        out.update(cpu_median=float(np.median(cpu * 1e6)), cpu_p99=float(np.percentile(cpu * 1e6, 99)))
    return out


def measure(agent_factory: Callable[..., Any], n_probes: int, log_dir: str | Path | None = None,
            agents: tuple[str, ...] = AGENTS, updates: tuple[str, ...] = UPDATES, rounds: int = 3,
            progress: bool = True) -> dict[str, Any]:
    """Every (agent, update, in process / socket) row's median and p99 in microseconds over ``rounds`` x
    ``n_probes`` probes, in each of :data:`MODES` (``row["default"]``, ``row["compute"]``), the logs in a new
    folder inside ``log_dir`` (default: the current folder, on the disk the user works on), and the bare fsync
    cost there; also the load average before and after. Each round measures every row in turn, each mode in
    turn (round ``r``: sessions seeded from ``r``), so a burst of other jobs' load falls on one round of a row,
    not on all of it; ``round_medians`` and ``round_p99s`` keep each round's statistics."""
    rounds = check_positive_int("rounds", rounds)
    log_dir = Path.cwd() if log_dir is None else Path(log_dir)
    times: dict[tuple[str, str, str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    skipped: dict[tuple[str, str], str] = {}
    bare: dict[str, list[np.ndarray]] = {}
    loads = [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory(dir=log_dir, prefix=".benchmark-latency-") as name:
        folder = Path(name)
        for round_index in range(rounds):
            round_folder = folder / f"round-{round_index}"  # the rounds' sessions reuse the log names
            round_folder.mkdir()
            for kind in BARE_SYNCS:
                bare.setdefault(kind, []).append(fsync_times(round_folder, kind=kind))
            for agent, update, where in itertools.product(agents, updates, ("in process", "socket")):
                if (agent, update) in skipped:
                    continue
                try:
                    for mode, durability in MODES.items():
                        measured = probe_times(agent_factory, agent, update, n_probes, where == "socket",
                                               round_folder, seed=round_index, durability=durability)
                        times.setdefault((agent, update, where, mode), []).append(measured)
                except FileNotFoundError as err:  # no shipped agent of this variant (PPO: likelihood only)
                    skipped[(agent, update)] = "no shipped agent"
                    if progress:
                        print(f"{agent:14s} {update:10s} skipped: {err}", flush=True)
                    continue
                if progress:
                    s = {mode: _stats(*times[(agent, update, where, mode)][-1]) for mode in MODES}
                    print(f"round {round_index + 1}/{rounds} {agent:14s} {update:10s} {where:10s} median "
                          f"{s['default']['median']:8.1f} us (compute only {s['compute']['median']:8.1f} us), "
                          f"p99 {s['default']['p99']:8.1f} us", flush=True)
    loads.append(os.getloadavg()[0])
    rows: dict[tuple[str, str, str], dict[str, Any]] = {}
    for (agent, update, where, mode), measured in times.items():
        per_round = [_stats(*m) for m in measured]
        rows.setdefault((agent, update, where), {})[mode] = {
            **_stats(*(np.concatenate(parts) for parts in zip(*measured, strict=True))),
            "round_medians": [s["median"] for s in per_round], "round_p99s": [s["p99"] for s in per_round]}
    syncs = {kind: _stats(np.concatenate(times)) for kind, times in bare.items()}
    return {"rows": rows, "skipped": skipped, "fsync": syncs.pop("fsync"), "bare_syncs": syncs, "loads": loads,
            "n_probes": n_probes, "rounds": rounds, "fsync_folder": str(log_dir.resolve()),
            "file_system": file_system(log_dir)}


def default_path_limit(result: dict[str, Any], row: dict[str, Any], sync: str = "fsync") -> float:
    """The default path's target for ``row``: max(compute-only median, bare ``sync`` median) + slack (us); ``sync``
    one of :data:`BARE_SYNCS` (the target's: ``"fsync"``)."""
    bare = result["fsync"] if sync == "fsync" else result["bare_syncs"][sync]
    return max(row["compute"]["median"], bare["median"]) + DEFAULT_PATH_SLACK_US


def latency_table(result: dict[str, Any]) -> str:
    """The Markdown table of :func:`measure`'s rows (default path, compute only, the default path's target), and
    the bare fsync row."""
    lines = ["| agent | update | where | median (us) | p99 (us) | compute only: median (us) | compute only: p99 (us) "
             "| target: median <= (us) | met | met with fdatasync | CPU median (us) | round medians (us) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (agent, update, where), row in result["rows"].items():
        s, c = row["default"], row["compute"]
        limit, strict = default_path_limit(result, row), default_path_limit(result, row, "fdatasync")
        spread = " / ".join(f"{m:.0f}" for m in s["round_medians"])
        lines.append(f"| {agent} | {update} | {where} | {s['median']:.0f} | {s['p99']:.0f} | {c['median']:.0f} | "
                     f"{c['p99']:.0f} | {limit:.0f} | {'yes' if s['median'] <= limit else 'no'} | "
                     f"{'yes' if s['median'] <= strict else 'no'} (<= {strict:.0f}) | {s['cpu_median']:.0f} | "
                     f"{spread} |")
    for (agent, update), why in result["skipped"].items():
        lines.append(f"| {agent} | {update} | - | {why} | | | | | | | | |")
    f = result["fsync"]
    lines.append(f"| bare write + fsync of one log line | | {result['fsync_folder']} ({result['file_system']}) | "
                 f"{f['median']:.0f} | {f['p99']:.0f} | | | | | | | |")
    for kind, label in (("fdatasync", "write + fdatasync, 100 us apart (what the log calls, once a probe)"),
                        ("fdatasync_preallocated", "write + fdatasync, 100 us apart, preallocated file")):
        b = result["bare_syncs"][kind]
        lines.append(f"| bare {label} | | | {b['median']:.0f} | {b['p99']:.0f} | | | | | | | |")
    return "\n".join(lines)


def targets_table(result: dict[str, Any]) -> str:
    """The issue's targets against the measured rows' compute-only times, judged on the statistic over all rounds;
    beside it, the same statistic in the row's quietest round (lowest median): the code's cost with the least of
    the shared machine's load on it, shown, not judged."""
    lines = ["| agent | update | where | statistic | required (us) | measured (us) | met | quietest round (us) |",
             "|---|---|---|---|---|---|---|---|"]
    for agent, update, where, stat, limit in TARGETS:
        row = result["rows"].get((agent, update, where))
        if row is None:
            continue
        row = row["compute"]
        value = row[stat]
        quietest = int(np.argmin(row["round_medians"]))
        lines.append(f"| {agent} | {update} | {where} | {stat} | <= {limit:.0f} | {value:.0f} | "
                     f"{'yes' if value <= limit else 'no'} | {row[f'round_{stat}s'][quietest]:.0f} |")
    return "\n".join(lines)


def claim_text(result: dict[str, Any]) -> str:
    """The paper's claim in the measured numbers: a trained policy's decision (CEM, PPO) against an adaptive
    design that optimises the next control after every outcome on the same belief (Bayes-risk), in process,
    median, per update; empty when the rows are not all measured."""
    rows = result["rows"]
    sentences = []
    for update in UPDATES:
        design = rows.get(("bayes_risk", update, "in process"), {}).get("compute")
        trained = [(agent, rows[(agent, update, "in process")]["compute"]["median"]) for agent in ("cem", "ppo")
                   if (agent, update, "in process") in rows]
        if design is None or not trained:
            continue
        policies = " and ".join(f"{agent.upper()} {median:.0f} us" for agent, median in trained)
        ratios = " and ".join(f"{design['median'] / median:.1f}x" for _, median in trained)
        sentences.append(f"with the {update} update, {policies} against {design['median']:.0f} us for Bayes-risk "
                         f"({ratios} faster)")
    if not sentences:
        return ""
    return textwrap.fill("The paper's point, in these numbers: a trained policy picks each control at once, while an "
                         "adaptive protocol optimises it after every outcome. Median decision time per probe, in "
                         "process: " + "; ".join(sentences) + ". Both include the same filter update and log line; "
                         "the difference is the choice of the control.", 108, break_on_hyphens=False)


#: The keys copied from :func:`measure`'s result into a :func:`latency_record` unchanged.
_PLAIN_KEYS = ("fsync", "bare_syncs", "loads", "n_probes", "rounds", "fsync_folder", "file_system")


def latency_record(result: dict[str, Any], elapsed: float, info: dict[str, str]) -> dict[str, Any]:
    """:func:`measure`'s result as the JSON-ready dict that ``docs/performance.json`` keeps (rows as a list, each
    with its agent, update and where), with the machine (``machine_info``) and the wall time; :func:`latency_result`
    turns it back."""
    rows = [{"agent": agent, "update": update, "where": where, **stats}
            for (agent, update, where), stats in result["rows"].items()]
    skipped = [{"agent": agent, "update": update, "why": why} for (agent, update), why in result["skipped"].items()]
    return {"machine": info, "elapsed_s": float(elapsed), "rows": rows, "skipped": skipped,
            **{key: result[key] for key in _PLAIN_KEYS}}


def latency_result(record: dict[str, Any]) -> dict[str, Any]:
    """A :func:`latency_record` back in :func:`measure`'s form (rows keyed by ``(agent, update, where)``)."""
    rows = {(row["agent"], row["update"], row["where"]): {key: value for key, value in row.items()
                                                         if key not in ("agent", "update", "where")}
            for row in record["rows"]}
    skipped = {(entry["agent"], entry["update"]): entry["why"] for entry in record["skipped"]}
    return {"rows": rows, "skipped": skipped, **{key: record[key] for key in _PLAIN_KEYS}}


def latency_section(record: dict[str, Any]) -> str:
    """The lab loop's section of the performance page, from a :func:`latency_record`."""
    result = latency_result(record)
    machine = "\n".join(f"- {key}: {value}" for key, value in record["machine"].items() if key != "date")
    loads = ", ".join(f"{load:.2f}" for load in result["loads"])
    return f"""## Lab loop: decision time per probe

Measured by `{LATENCY_COMMAND}` (under two minutes) on {record['machine']['date']}, in {record['elapsed_s']:.0f} s:

{machine}
- load average (1 min) before and after: {loads}

What a probe's decision costs in the lab loop ([the lab loop](lab.md)): the time from the outcome
reaching the session to the next control phases leaving it, per probe, median and 99th percentile over
{result['rounds']} rounds of {result['n_probes']} probes per row (sessions of {SESSION_PROBES} probes on `{ENV_ID}`,
outcomes from the simulated imperfect chip, a first session of 10 probes untimed; each round measures every
row in turn, so that a burst of other jobs' load falls on one round of a row: the last column gives each
round's median). *In process*: `LabSession.record(outcome)`
then `next_controls()`. *Socket*: one `record` request to the server over loopback TCP (JSON lines; its
reply carries the next controls), server and client in one process on the same two cores. The likelihood
update uses 1000 particles; the learned one the shipped NN posterior, read by v1's cloud of 1000 particles
that moves (linear interpolation between the calibration grid's points). The paper's
approach is meant to choose each control online, between probes: these numbers are what that choice
costs here; compare them with the time one probe takes on your device.

Each row is measured on the *default path* (the first two columns): `durability="record"`, each log line
synced to the disk by a background thread beside the next decision (a crash of the machine loses at most the
last record), the logs in `{result['fsync_folder']}` ({result['file_system']}; `--log-dir` names the folder, on
the lab's disk). Beside it, in the same round, *compute only*: `durability="none"` (each line written to the file,
never synced: the code's own cost). The last rows are that folder's bare `write` + `os.fsync` of one log line,
what a sync paid in series would add to each probe, back to back, and `fdatasync` (what the log's sync thread
calls, once a probe) with a pause of 100 us between the syncs, as a decision makes (on a journalling file system
back-to-back syncs can each wait for the last one's journal commit), on a plain and on a preallocated file.
The target: default-path median <= max(compute-only median, bare fsync median) + {DEFAULT_PATH_SLACK_US:.0f} us,
judged row by row on these side-by-side numbers; the column after it holds the default path to the stricter
max(compute-only median, bare paced fdatasync median) + {DEFAULT_PATH_SLACK_US:.0f} us.

The machine is shared: other jobs' load inflates wall times, their tails most. The CPU columns, this
process's CPU time per probe (client and server threads together), leave out the time spent waiting for a
core, but not a core slowed by its neighbours (shared caches, a virtual machine's host): the round medians
show how much that moves.

{latency_table(result)}

{claim_text(result)}

Targets of the code's own cost, judged on the compute-only statistics over all rounds (the last column, the
row's quietest round, shows what the code costs when the least of other jobs' load falls on it; it is not
what is judged):

{targets_table(result)}
"""


#: The commands that measure the performance page's two parts.
BENCHMARK_COMMAND = "python scripts/benchmark.py --overwrite"
LATENCY_COMMAND = "python scripts/benchmark_latency.py --overwrite"
#: The parts of ``docs/performance.json``: what each holds (the record its script saves), its renderer and the
#: command that measures it.
PERFORMANCE_PARTS = {"benchmark": (RECORD_KEYS, benchmark_body, BENCHMARK_COMMAND),
                     "latency": (("machine", "elapsed_s", "rows", "skipped", *_PLAIN_KEYS), latency_section,
                                 LATENCY_COMMAND)}


def performance_results_path(page: str | Path) -> Path:
    """Where the results of the performance page ``page`` are kept: beside it, ``.json`` for ``.md``."""
    return Path(page).with_suffix(".json")


def check_performance_outputs(page: str | Path, overwrite: bool) -> None:
    """Refuse, before measuring, a page or results file that exists without ``overwrite`` (:func:`check_output`)."""
    for path in (page, performance_results_path(page)):
        check_output(path, overwrite, create_parent=True)


def read_performance_results(path: str | Path, replaced: tuple[str, ...] = ()) -> dict[str, dict[str, Any]]:
    """The saved parts of a performance page (``docs/performance.json``): ``{"benchmark": ..., "latency": ...}``,
    either part absent where it was never measured; a ``FileFormatError`` names what is wrong. The parts
    ``replaced`` (about to be measured anew) are left out unchecked: an older record of one does not block it."""
    data = read_json(path, "performance results")
    if not isinstance(data, dict) or not set(data) <= set(PERFORMANCE_PARTS):
        raise FileFormatError(f"{path}: expected an object with the parts {sorted(PERFORMANCE_PARTS)}")
    data = {part: record for part, record in data.items() if part not in replaced}
    for part, record in data.items():
        missing = [key for key in PERFORMANCE_PARTS[part][0] if key not in record] if isinstance(record, dict) \
            else ["an object"]
        if missing:
            raise FileFormatError(f"{path}: the {part} results lack {', '.join(missing)}")
    return data


def write_performance_page(page: str | Path, overwrite: bool, **parts: dict[str, Any]) -> str:
    """Write the performance page ``page`` and its results beside it (:func:`performance_results_path`), both
    atomically and together, from the parts given (``benchmark=``, ``latency=``: what the two scripts measured)
    and, for a part not given, the one saved beside the page; a part never measured is named as such. Either
    file is replaced only with ``overwrite``. Returns the page's text.

    The page lives here, in the lab layer, because it renders both the benchmark's part
    (``analysis.benchmark``) and the lab loop's (this module), and the lab sits above analysis."""
    unknown = set(parts) - set(PERFORMANCE_PARTS)
    if unknown:
        raise ValueError(f"unknown performance page parts {sorted(unknown)}; expected {sorted(PERFORMANCE_PARTS)}")
    results_path = performance_results_path(page)
    check_performance_outputs(page, overwrite)
    results = read_performance_results(results_path, tuple(parts)) if results_path.exists() else {}
    results.update(parts)
    sections, dates = [], []
    for part, (_, render, command) in PERFORMANCE_PARTS.items():
        record = results.get(part)
        if record is None:
            sections.append(f"*The {part} part was not measured for this page: run `{command}`.*")
        else:
            sections.append(render(record))
            dates.append(f"the {part} part on {record['machine']['date']} ({record['elapsed_s']:.0f} s)")
    intro = (f"Two scripts measure this page: `{BENCHMARK_COMMAND}` the update kernel, the envs, the agents and the "
             "step's profile (`--quick` is a smoke test that writes nothing, `--out PATH` writes elsewhere, `--runs N` "
             f"sets the number of measurement runs), and `{LATENCY_COMMAND}` the lab loop's decision time per probe "
             f"(its last section). Each keeps what it measured in `{results_path.name}` beside the page and writes the "
             f"page from that and the other's saved part.")
    body = textwrap.fill(intro, 108, break_on_hyphens=False) + "\n\n" + "\n\n".join(s.strip() for s in sections)
    note = "Measured: " + "; ".join(dates) + "." if dates else ""
    text = page_text("Performance", body, f"{BENCHMARK_COMMAND}` and `{LATENCY_COMMAND}", note)
    with atomic_files([results_path, page], overwrite, "w", create_parent=True) as (results_file, page_file):
        results_file.write(json.dumps(results, indent=2) + "\n")
        page_file.write(text)
    return text
