"""Benchmark Ray: the full evaluation of an agent in one process against Ray workers, side by side.

Each of ``--runs`` runs evaluates the agent (default: the shipped CEM on FourArm-v0, ``core`` protocol,
3000 episodes x 100 probes) in this process with numba's default threads, in this process with one
numba thread, and on Ray with ``--num-workers`` workers, checks that the curves are equal, and prints
the times and speed-ups; the cluster's start-up is timed on its own. Writes ``docs/ray-benchmark.md``
(or ``--out``; an existing file only with ``--overwrite``); ``--out -`` prints only; ``--quick`` is a
smoke run (one run of 4 truths x 2 repetitions x 10 probes) that prints only unless ``--out`` is given.
The measurement is ``interferometer_gym.analysis.ray_benchmark``.

    python scripts/benchmark_ray.py --runs 5 --overwrite   # replaces docs/ray-benchmark.md
    python scripts/benchmark_ray.py --quick                # smoke run, prints only
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import interferometer_gym
from baselines.registry import resolve_agent
from interferometer_gym.analysis.benchmark import machine_info
from interferometer_gym.analysis.cli import POSITIVE_INT, run_command
from interferometer_gym.analysis.ray_benchmark import measure, report
from interferometer_gym.evaluation import PROTOCOLS
from interferometer_gym.files import check_output, write_page

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "docs" / "ray-benchmark.md"
QUICK_SIZES = {"n_truths": 4, "repetitions": 2, "n_probes": 10}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agent", default="cem", help="agent name or path (as scripts/evaluate.py takes it)")
    parser.add_argument("--env", default="FourArm-v0", choices=list(interferometer_gym.VERSIONED_ENV_IDS))
    parser.add_argument("--protocol", default="core", choices=sorted(PROTOCOLS))
    parser.add_argument("--runs", type=POSITIVE_INT, default=3)
    parser.add_argument("--num-workers", type=POSITIVE_INT, default=2)
    parser.add_argument("--num-cpus", type=POSITIVE_INT, default=None,
                        help="CPUs of a new local cluster (default: all cores; not with RAY_ADDRESS)")
    parser.add_argument("--quick", action="store_true", help="smoke run; writes nothing unless --out is given")
    parser.add_argument("--out", default=None, help=f"markdown page, or - to print only (default {DEFAULT_OUT})")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing page")
    args = parser.parse_args(argv)
    out = args.out if args.out is not None else ("-" if args.quick else str(DEFAULT_OUT))
    out = None if out == "-" else check_output(out, args.overwrite, create_parent=True)  # before measuring

    agent = resolve_agent(args.agent, args.env)
    measured = measure(agent, args.env, protocol=args.protocol, runs=1 if args.quick else args.runs,
                       num_workers=args.num_workers, num_cpus=args.num_cpus, sizes=QUICK_SIZES if args.quick else None)
    info = machine_info()
    body = report(measured, args.agent) + "\n\nMachine: " + "; ".join(f"{k} {v}" for k, v in info.items()) + "."
    print(body)
    if out is not None:
        command = "python scripts/benchmark_ray.py " + " ".join(argv if argv is not None else sys.argv[1:])
        write_page(out, "Ray against one process", body, command.strip(), overwrite=args.overwrite)
        print(f"\nwrote {out}")


if __name__ == "__main__":
    sys.exit(run_command(main))
