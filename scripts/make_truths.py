"""Write the shipped protocol truths, ``interferometer_gym/data/truths/truths.json``, from the published seed.

Usage: ``python scripts/make_truths.py [--out PATH] [--overwrite]``. Each set is drawn by
``interferometer_gym.evaluation.generate_truths`` (``np.random.default_rng([TRUTHS_SEED, stream])``);
``tests/test_scripts.py`` checks that the shipped file equals a fresh regeneration (written with ``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from interferometer_gym.analysis.cli import run_command
from interferometer_gym.evaluation import TRUTH_SETS, TRUTHS_SEED, generate_truths, truths_path
from interferometer_gym.files import check_output, write_text


def build() -> dict:
    """The truths file content: the seed, how each set is drawn, and the truths."""
    return {
        "seed": TRUTHS_SEED,
        "generator": "numpy.random.default_rng([seed, stream]).random((n_truths, k)); "
        "interval '[)': low + (high - low) u, '(]': high - (high - low) u",
        "sets": {key: {**asdict(spec), "truths": generate_truths(key).tolist()} for key, spec in TRUTH_SETS.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=truths_path(), help="truths file (default: the shipped one)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing truths file")
    args = parser.parse_args()
    path = check_output(args.out, args.overwrite, create_parent=True)
    write_text(path, json.dumps(build(), indent=1) + "\n", args.overwrite, create_parent=True)
    print(f"wrote {len(TRUTH_SETS)} truth sets to {path}")


if __name__ == "__main__":
    sys.exit(run_command(main))
