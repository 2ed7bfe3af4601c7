"""Generate ``docs/learned-updates.md``: learned updates against the likelihood, on the ideal device and a chip.

Every update variant of FourArm (ideal device and imperfect chip) with random feedback, and MZ on
[0, pi] with c = 0 (the paper's Fig. 2a), on the ``core`` truths; Qloss against N, the targets, and the
accuracy of the shipped networks (``interferometer_gym.analysis.learned_report`` does the work). The
page and its figure are replaced only with ``--overwrite``.

    python scripts/learned_report.py --overwrite     # full run (a few minutes on 2 cores)
    python scripts/learned_report.py --quick --out /tmp/report   # smoke test
"""

from __future__ import annotations

import os

# The surrogate's batched matmuls are small: one BLAS thread is much faster than two threads
# competing with other jobs on a shared 2-core CPU. Set before NumPy loads its BLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import sys
from pathlib import Path

from baselines.registry import resolve_agent
from interferometer_gym.analysis.cli import POSITIVE_INT, run_command
from interferometer_gym.analysis.learned_report import learned_report, page_paths

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repetitions", type=POSITIVE_INT, default=10, help="repetitions per truth (protocol: 30)")
    parser.add_argument("--quick", action="store_true", help="10 truths, 2 repetitions, 30 probes, MZ accuracy only")
    parser.add_argument("--out", type=Path, default=ROOT / "docs", help="folder of the page (figure in figures/)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing page and figure")
    args = parser.parse_args()
    page = learned_report(resolve_agent, args.out, args.quick, args.repetitions, overwrite=args.overwrite)
    print(f"wrote {page} and {page_paths(args.out)[1]}")


if __name__ == "__main__":
    sys.exit(run_command(main))
