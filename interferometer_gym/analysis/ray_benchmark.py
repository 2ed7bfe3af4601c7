"""Ray against one process: the same evaluation timed three ways, side by side in one run.

Each run evaluates an agent with the full protocol (by default the shipped CEM on the ``core`` protocol,
3000 episodes x 100 probes) in this process with numba's default threads, in this process with one
numba thread, and on Ray with ``num_workers`` workers, one after the other, and checks that the three
results have the same curves bit for bit. The cluster is started (or joined, with ``RAY_ADDRESS``)
before the runs and warmed by one short call, so the run times leave out its start-up, which is
reported on its own. Used by ``scripts/benchmark_ray.py``; see docs/scaling-out.md.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numba

from interferometer_gym.distributed import init_ray
from interferometer_gym.evaluation import evaluate
from interferometer_gym.validation import check_positive_int

__all__ = ["WAYS", "measure", "report"]

#: The three ways each run times, in the order they run.
WAYS = ("local", "local_1_thread", "ray")


def measure(agent: Any, env_id: str, env_kwargs: dict[str, Any] | None = None, protocol: str = "core", *,
            runs: int = 3, num_workers: int = 2, num_cpus: int | None = None, sizes: dict[str, int] | None = None,
            log: Callable[[str], None] = print) -> dict[str, Any]:
    """Start-up times and, per run, the seconds each of :data:`WAYS` took and the load average before it.

    ``sizes`` (``n_truths``, ``repetitions``, ``n_probes``) shrinks the protocol, as in :func:`evaluate`.

    Raises ``AssertionError`` if a run's curves differ between the ways (they must not: docs/design.md §12).
    """
    runs = check_positive_int("runs", runs)
    num_workers = check_positive_int("num_workers", num_workers)
    start = time.perf_counter()
    init_ray(num_cpus=num_cpus)
    cluster_start = time.perf_counter() - start
    start = time.perf_counter()  # the workers import the package and load the compiled kernels once
    evaluate(agent, env_id, env_kwargs, protocol, n_truths=2 * num_workers, repetitions=2, n_probes=5,
             backend="ray", num_workers=num_workers)
    first_call = time.perf_counter() - start
    evaluate(agent, env_id, env_kwargs, protocol, n_truths=2, repetitions=1, n_probes=5)  # local kernels loaded
    threads = numba.get_num_threads()
    rows = []
    for index in range(runs):
        row: dict[str, float] = {}
        curves = []
        for way in WAYS:
            row[f"load/{way}"] = os.getloadavg()[0]
            numba.set_num_threads(1 if way == "local_1_thread" else threads)
            backend = {"backend": "ray", "num_workers": num_workers} if way == "ray" else {}
            start = time.perf_counter()
            result = evaluate(agent, env_id, env_kwargs, protocol, **(sizes or {}), **backend)
            row[way] = time.perf_counter() - start
            curves.append(result["curves"])
        numba.set_num_threads(threads)
        assert all(c == curves[0] for c in curves[1:]), f"run {index}: the curves differ between {WAYS}"
        row["speedup"] = row["local"] / row["ray"]
        row["speedup_1_thread"] = row["local_1_thread"] / row["ray"]
        rows.append(row)
        log(f"run {index + 1}/{runs}: " + ", ".join(f"{way} {row[way]:.1f} s" for way in WAYS)
            + f"; speed-up {row['speedup']:.2f}x (over one thread {row['speedup_1_thread']:.2f}x),"
            f" load {row['load/local']:.1f}")
    return {"env_id": env_id, "env_kwargs": env_kwargs or {}, "protocol": protocol, "sizes": sizes or {},
            "num_workers": num_workers,
            "numba_threads": threads, "cluster_start_s": cluster_start, "first_call_s": first_call, "runs": rows}


def report(measured: dict[str, Any], agent_name: str) -> str:
    """Markdown: the per-run table, the medians, and the start-up times."""
    rows = measured["runs"]
    w = measured["num_workers"]
    reduced = f" reduced to {measured['sizes']}" if measured["sizes"] else ""
    lines = [
        f"Agent `{agent_name}` on `{measured['env_id']}` (env kwargs {measured['env_kwargs'] or 'none'}),"
        f" protocol `{measured['protocol']}`{reduced}, evaluated three ways one after the other in each run: in one"
        f" process with numba's {measured['numba_threads']} threads, in one process with one numba thread,"
        f" and on Ray with {w} workers (one CPU and one numba thread each). The curves were checked equal"
        " bit for bit in every run.",
        "",
        f"| run | load (1 min) | one process, {measured['numba_threads']} numba threads | one process, 1 numba thread"
        f" | Ray, {w} workers | speed-up over {measured['numba_threads']} threads / over 1 thread |",
        "|---|---|---|---|---|---|",
    ]
    for index, row in enumerate(rows, 1):
        lines.append(f"| {index} | {row['load/local']:.1f} | {row['local']:.1f} s | {row['local_1_thread']:.1f} s"
                     f" | {row['ray']:.1f} s | {row['speedup']:.2f}x / {row['speedup_1_thread']:.2f}x |")

    def median(key: str) -> float:
        return statistics.median(row[key] for row in rows)

    lines += [
        f"| median | {median('load/local'):.1f} | {median('local'):.1f} s | {median('local_1_thread'):.1f} s"
        f" | {median('ray'):.1f} s | {median('speedup'):.2f}x / {median('speedup_1_thread'):.2f}x |",
        "",
        f"Starting the local cluster took {measured['cluster_start_s']:.1f} s and the first Ray call"
        f" {measured['first_call_s']:.1f} s (each worker imports the package and loads the compiled kernels"
        " once); both are paid once per process and are left out of the table. The load average is read"
        " before each run: other jobs on the machine take cores from every way, most from the Ray workers.",
    ]
    return "\n".join(lines)
