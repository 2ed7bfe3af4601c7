"""Write the shipped protocol truths, ``interferometer_gym/data/truths/truths.json``, from the published seed.

Usage: ``python scripts/make_truths.py [--overwrite]``. Each set is drawn by
``interferometer_gym.evaluation.generate_truths`` (``np.random.default_rng([TRUTHS_SEED, stream])``);
``tests/test_evaluation.py`` checks that the shipped file equals a fresh regeneration.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from interferometer_gym.evaluation import TRUTH_SETS, TRUTHS_SEED, generate_truths, truths_path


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
    parser.add_argument("--overwrite", action="store_true", help="replace an existing truths file")
    args = parser.parse_args()
    path = truths_path()
    if path.exists() and not args.overwrite:
        raise SystemExit(f"{path} exists; pass --overwrite to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(build(), indent=1) + "\n")
    print(f"wrote {len(TRUTH_SETS)} truth sets to {path}")


if __name__ == "__main__":
    main()
