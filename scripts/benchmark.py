"""Benchmark: the FourArm Bayes-update kernel against plain NumPy and QInfer, every env variant, every agent.

Measures the update kernel (particle-updates per second) of this package, of plain NumPy and of
QInfer on the same workload; single-env and native vector-env steps per second of every variant
beside its likelihood kernel alone; the experiment-design kernels; one reduced evaluation per agent;
and the per-stage profile of the vector step (``interferometer_gym.analysis.benchmark`` says exactly
what). The whole set is measured ``--runs`` times (default 2, the machine is shared) and the tables
report the median over runs. Writes ``docs/performance.md`` (or ``--out``) and its results into
``docs/performance.json`` beside it, the lab loop's section taken from there (``scripts/benchmark_latency.py``
measures it); existing files only with ``--overwrite``; ``--quick`` is a short smoke run that writes nothing
unless ``--out`` is given.

    python scripts/benchmark.py --overwrite   # full measurement, rewrites docs/performance.md
    python scripts/benchmark.py --quick       # smoke test, prints only
"""

from __future__ import annotations

import os

# Single-threaded BLAS (unless the caller chose otherwise), set before NumPy loads it: on a shared
# 2-core machine OpenBLAS threads competing for the cores stall the small matmuls of the NumPy and
# QInfer references by milliseconds, which would flatter this package's ratios.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import sys
import time
from pathlib import Path

from baselines.registry import make_agent, resolve_agent
from interferometer_gym.analysis.benchmark import (
    agents_table,
    benchmark_record,
    fisher_table,
    machine_info,
    results_table,
    run,
    runs_table,
    summarise,
    targets_table,
    variants_table,
)
from interferometer_gym.analysis.cli import NON_NEGATIVE_INT, POSITIVE_INT, run_command
from interferometer_gym.lab.latency import check_performance_outputs, write_performance_page

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "docs" / "performance.md"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short smoke run; writes nothing unless --out is given")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"performance page (default {DEFAULT_OUT}); its results go beside it, .json")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing report")
    parser.add_argument("--runs", type=POSITIVE_INT, default=None, help="full measurement runs (default 2, quick 1)")
    parser.add_argument("--seed", type=NON_NEGATIVE_INT, default=0)
    args = parser.parse_args(argv)
    n_runs = args.runs if args.runs is not None else (1 if args.quick else 2)
    out = args.out if args.out is not None else (None if args.quick else DEFAULT_OUT)
    if out is not None:  # before measuring, not after
        check_performance_outputs(out, args.overwrite)

    start = time.perf_counter()
    derived, loads, max_diff, profile = run(args.quick, n_runs, args.seed, resolve_agent, make_agent)
    s = summarise(derived)
    print()
    print(targets_table(s))
    print()
    print(runs_table(derived))
    print()
    print(results_table(s))
    print()
    print(variants_table(s))
    print()
    print(fisher_table(s))
    print()
    print(agents_table(s))
    print()
    print(profile)
    if out is not None:
        record = benchmark_record(derived, machine_info(), max_diff, loads, profile, time.perf_counter() - start)
        write_performance_page(out, args.overwrite, benchmark=record)
        print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(run_command(main))
