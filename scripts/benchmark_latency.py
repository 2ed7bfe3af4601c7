"""Latency of the lab loop: per-probe decision time (outcome in -> next control out), in process and over the socket.

Measures median and p99 for the random, Fisher-greedy, Bayes-risk, CEM and PPO agents with the likelihood and
learned updates on FourArm-v1 (``interferometer_gym.lab.latency`` says exactly what), each on the default path
(every log line synced, the logs in ``--log-dir``: name a folder on the disk your lab logs to; default the current
folder) and compute only (no sync) side by side, with that disk's bare write + fsync cost, prints the
table and the machine load, and writes the lab loop's section of ``docs/performance.md`` (or ``--out``) and its
results into ``docs/performance.json`` beside it, the page's other part taken from there (existing files only
with ``--overwrite``; ``--quick`` writes nothing unless ``--out`` is given).

    python scripts/benchmark_latency.py --overwrite   # about a minute, rewrites docs/performance.md
    python scripts/benchmark_latency.py --quick       # smoke test, prints only
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matmuls: BLAS threads only add jitter

import argparse
import sys
import time
from pathlib import Path

from baselines.registry import resolve_agent
from interferometer_gym.analysis.benchmark import machine_info
from interferometer_gym.analysis.cli import POSITIVE_INT, run_command
from interferometer_gym.lab.latency import (
    check_performance_outputs,
    latency_record,
    latency_table,
    measure,
    targets_table,
    write_performance_page,
)

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "docs" / "performance.md"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run; writes nothing unless --out is given")
    parser.add_argument("--probes", type=POSITIVE_INT, default=None,
                        help="timed probes per row and round (default 300, quick 30)")
    parser.add_argument("--rounds", type=POSITIVE_INT, default=None,
                        help="rounds, each measuring every row in turn (default 3, quick 1)")
    parser.add_argument("--log-dir", type=Path, default=Path.cwd(), help="an existing folder on the disk whose "
                        "fsync to measure: the logs go to a temporary folder inside it (default: the current folder; "
                        "not a tmpfs such as /dev/shm, which has no disk)")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"performance page (default {DEFAULT_OUT}); its results go beside it, .json")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing page")
    args = parser.parse_args(argv)
    if not args.log_dir.is_dir():
        raise FileNotFoundError(f"--log-dir {args.log_dir} is not an existing folder")
    out = args.out if args.out is not None else (None if args.quick else DEFAULT_OUT)
    if out is not None:  # before measuring, not after
        check_performance_outputs(out, args.overwrite)
    n_probes = args.probes if args.probes is not None else (30 if args.quick else 300)
    start = time.perf_counter()
    rounds = args.rounds if args.rounds is not None else (1 if args.quick else 3)
    result = measure(resolve_agent, n_probes, args.log_dir, rounds=rounds)
    elapsed = time.perf_counter() - start
    print()
    print(latency_table(result))
    print()
    print(targets_table(result))
    print(f"\nlogs and fsync in {result['fsync_folder']} ({result['file_system']})")
    print(f"load average (1 min) before and after: {result['loads'][0]:.2f}, {result['loads'][1]:.2f}; "
          f"{elapsed:.0f} s")
    if out is not None:
        write_performance_page(out, args.overwrite, latency=latency_record(result, elapsed, machine_info()))
        print(f"wrote {out}")


if __name__ == "__main__":
    sys.exit(run_command(main))
