"""Build ``docs/leaderboard.md`` and ``docs/figures/leaderboard.png`` from ``results/*.json`` only.

Usage: ``python scripts/leaderboard.py [--results results] [--out docs/leaderboard.md]
[--figure docs/figures/leaderboard.png] [--overwrite]``. Every results file is validated against the
results schema and must agree with itself (its summary recomputed from its curves); an invalid file, or
two files holding the same results, stop the build with their names. An existing page or figure is replaced
only with ``--overwrite``. The page is built by ``interferometer_gym.analysis.leaderboard.build``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from interferometer_gym.analysis.cli import run_command
from interferometer_gym.analysis.leaderboard import build, check_results_folder


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path("results"), help="folder of results JSON files")
    parser.add_argument("--out", type=Path, default=Path("docs/leaderboard.md"))
    parser.add_argument("--figure", type=Path, default=Path("docs/figures/leaderboard.png"))
    parser.add_argument("--overwrite", action="store_true", help="replace an existing page and figure")
    args = parser.parse_args(argv)
    check_results_folder(args.results)
    _, figure = build(args.results, args.out, args.figure, overwrite=args.overwrite)
    print(f"wrote {args.out}" + (f" and {figure}" if figure else f" (no results in {args.results}: no figure)"))


if __name__ == "__main__":
    sys.exit(run_command(main))
