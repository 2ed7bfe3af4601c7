"""Regenerate analogues of the paper's Figs. 2a, 2c, 6a-d and Supplementary Fig. 1, and write docs/reproduction.md.

Every number comes from this run (``interferometer_gym.analysis.reproduction`` holds the runs, the
claims and how each is checked). The doc puts each claim of the paper beside our measurement and says
where they differ.

Usage::

    python scripts/reproduce_paper.py --overwrite        # full run (about 15 minutes on 2 cores), writes docs/
    python scripts/reproduce_paper.py --quick --out-dir /tmp/repro   # tiny smoke run (seconds)
    python scripts/reproduce_paper.py --figures 2a,6b --out-dir /tmp/repro

``docs/reproduction.md`` and the figures are not replaced unless ``--overwrite`` is given.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from baselines.registry import resolve_agent
from interferometer_gym.analysis.cli import EVALUATION_SEED_ARG, POSITIVE_INT, run_command
from interferometer_gym.analysis.reproduction import SCALES, figures, reproduce
from interferometer_gym.distributed import BACKENDS
from interferometer_gym.evaluation import EVALUATION_SEED

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="tiny run (few truths, probes, small grids)")
    parser.add_argument("--out-dir", type=Path, default=ROOT / "docs",
                        help="where reproduction.md and figures/ go (default: docs/)")
    parser.add_argument("--figures", default="all",
                        help="comma-separated panels: " + ",".join(figures(SCALES["quick"])) + " (default: all)")
    parser.add_argument("--seed", type=EVALUATION_SEED_ARG, default=EVALUATION_SEED,
                        help="evaluation seed (default %(default)s)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing reproduction.md and figures")
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="run the rollouts here or on Ray (docs/scaling-out.md; random feedback draws differently)")
    parser.add_argument("--num-workers", type=POSITIVE_INT, default=None,
                        help="Ray tasks per rollout (default: one per CPU of the cluster)")
    args = parser.parse_args(argv)

    names = None if args.figures == "all" else [n.strip() for n in args.figures.split(",") if n.strip()]
    arguments = argv if argv is not None else sys.argv[1:]
    command = "python scripts/reproduce_paper.py" + "".join(f" {a}" for a in arguments)
    start = time.perf_counter()
    path, selected = reproduce(names, args.out_dir, resolve_agent, args.quick, args.seed, command, args.overwrite,
                               backend=args.backend, num_workers=args.num_workers)
    print(f"wrote {path} and {len(selected)} figure(s) under {args.out_dir / 'figures'} "
          f"in {time.perf_counter() - start:.0f} s")
    for fig in selected:
        for claim in fig.results:
            print(f"  {claim.figure}: {claim.verdict}: {claim.measured}")
    return 0


if __name__ == "__main__":
    sys.exit(run_command(main))
