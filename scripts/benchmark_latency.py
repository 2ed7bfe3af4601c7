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

``--drift`` measures the lab loop on a drifting chip instead (``interferometer_gym.lab.latency.drift_run``): a
session whose belief walks by the time between its records and a static one, side by side in blocks, each against
its own simulated MZ chip whose phase drifts by ``--drift-per-second``; it prints how often the truth lies within 3
posterior standard deviations, the squared error against the posterior Cramer-Rao bound, the log's bytes per record
at 10k, 50k and 100k probes and the ratio of the two sessions' times per probe, on the default path, and draws the
run into ``--figure`` (default docs/figures/lab-drift.png; ``--quick`` draws nothing unless it is given):

    python scripts/benchmark_latency.py --drift --overwrite           # 100 000 probes each: about 15 minutes
    python scripts/benchmark_latency.py --drift --quick               # 3000 probes, prints only
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matmuls: BLAS threads only add jitter

import argparse
import sys
import tempfile
import time
from pathlib import Path

from baselines.registry import resolve_agent
from interferometer_gym.analysis.benchmark import machine_info
from interferometer_gym.analysis.cli import POSITIVE_INT, run_command
from interferometer_gym.files import check_output
from interferometer_gym.lab.latency import (
    check_performance_outputs,
    drift_run,
    drift_summary,
    latency_record,
    latency_table,
    measure,
    targets_table,
    write_performance_page,
)
from interferometer_gym.lab.logfile import check_durability
from interferometer_gym.lab.plot import plot_tracking
from interferometer_gym.validation import check_float, cli_type

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "docs" / "performance.md"
DEFAULT_FIGURE = Path(__file__).resolve().parents[1] / "docs" / "figures" / "lab-drift.png"


def run_drift(args: argparse.Namespace) -> None:
    """``--drift``: the drifting and the static session side by side; prints the summary, draws the figure."""
    figure = args.figure if args.figure is not None else (None if args.quick else DEFAULT_FIGURE)
    if figure is not None:  # before measuring, not after
        check_output(figure, args.overwrite, create_parent=True)
    n_probes = args.drift_probes if args.drift_probes is not None else (3000 if args.quick else 100_000)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(dir=args.log_dir, prefix=".benchmark-drift-") as folder:
        run = drift_run(resolve_agent, n_probes, Path(folder), args.drift_per_second, durability=args.durability)
    summary = drift_summary(run, burn_in=min(1000, n_probes // 4))
    elapsed = time.perf_counter() - start
    print(f"{n_probes} probes per session, durability {args.durability!r} (logs in {args.log_dir}), drift "
          f"{args.drift_per_second:g} rad per sqrt(s), median interval {summary['median_dt_s'] * 1e3:.2f} ms, "
          f"F = V^2 = {summary['fisher']:.4f}")
    print("| session | truth within 3 std | MSE after burn-in (rad^2) | median per probe (us) | bytes per record |")
    print("|---|---|---|---|---|")
    for name in ("drift", "static"):
        s = summary[name]
        sizes = ", ".join(f"{n // 1000}k: {b:.1f}" for n, b in s["bytes_per_record"].items())
        print(f"| {name} | {100 * s['inside_3_std']:.2f}% +- {100 * s['inside_3_std_se']:.2f}% | "
              f"{s['mse']:.3g} +- {s['mse_se']:.2g} | {s['median_us']:.0f} | {sizes or '-'} |")
    print(f"PCRB: {summary['pcrb_run']:.3g} (the run's recursion after burn-in), steady state "
          f"{summary['pcrb_steady']:.3g}; MSE / PCRB {summary['drift']['mse'] / summary['pcrb_run']:.2f}")
    print(f"time per probe, drifting / static: {summary['latency_ratio']:.3f} +- {summary['latency_ratio_se']:.3f} "
          f"(the means of the blocks' medians; bootstrap standard error over the pairs of blocks); {elapsed:.0f} s")
    if figure is not None:
        plot_tracking(run, summary, figure, overwrite=args.overwrite)
        print(f"wrote {figure}")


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
    parser.add_argument("--overwrite", action="store_true", help="replace an existing page (or --figure)")
    parser.add_argument("--drift", action="store_true", help="the lab loop on a drifting chip instead (docstring)")
    parser.add_argument("--drift-probes", type=POSITIVE_INT, default=None,
                        help="--drift: probes per session (default 100000, quick 3000)")
    parser.add_argument("--drift-per-second", type=cli_type(check_float, float, 0.0, low_open=True), default=0.1,
                        help="--drift: the chip's drift, radians per sqrt(second) (default 0.1)")
    parser.add_argument("--durability", type=cli_type(lambda _, text: check_durability(text), str), default="record",
                        help="--drift: the sessions' durability (default 'record', the default path; 'none': "
                             "compute only)")
    parser.add_argument("--figure", type=Path, default=None, help=f"--drift: the figure (default {DEFAULT_FIGURE})")
    args = parser.parse_args(argv)
    if not args.log_dir.is_dir():
        raise FileNotFoundError(f"--log-dir {args.log_dir} is not an existing folder")
    if args.drift:
        return run_drift(args)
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
