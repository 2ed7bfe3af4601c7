"""Regenerate the learned-update data shipped in ``interferometer_gym/data/learned/`` from fixed seeds.

For every set in ``interferometer_gym.learned.builders.SHIPPED_SETS``: collect the calibration grid
from the named device (``np.random.default_rng(set.seed)``), train the NN posterior and the surrogate
likelihood on it (seed ``set.seed``), and save the three files. Existing files are kept unless
``--overwrite`` is given; a set's files are committed together (all or none).

    python scripts/make_package_data.py [--only fourarm-ideal ...] [--parts calibration nn surrogate] [--overwrite]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from interferometer_gym.analysis.cli import run_command
from interferometer_gym.calibration import CalibrationData, collect
from interferometer_gym.envs.variants import named_device
from interferometer_gym.families import family_spec
from interferometer_gym.files import all_or_none, check_output
from interferometer_gym.learned import NNPosterior, SurrogateLikelihood
from interferometer_gym.learned.builders import DATA_DIR, SHIPPED_SETS, shipped_file


def main() -> None:
    names = [s.name for s in SHIPPED_SETS]
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", nargs="+", choices=names, default=names, help="sets to build (default: all)")
    parser.add_argument("--parts", nargs="+", choices=["calibration", "nn", "surrogate"],
                        default=["calibration", "nn", "surrogate"],
                        help="files to build (default: all; the others must exist and are read)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing files")
    args = parser.parse_args()
    DATA_DIR.mkdir(parents=True, exist_ok=True)
    specs = [spec for spec in SHIPPED_SETS if spec.name in args.only]
    for spec in specs:  # every set's files before the first is built, not after
        for kind in args.parts:
            check_output(shipped_file(spec.name, kind), args.overwrite)
        if "calibration" not in args.parts:
            CalibrationData.load(shipped_file(spec.name, "calibration"))  # the grid the networks are trained on
    for spec in specs:
        paths = {kind: shipped_file(spec.name, kind) for kind in args.parts}
        with all_or_none():  # a set's grid and the networks trained on it land together, or none does
            if "calibration" in paths:
                family = family_spec(spec.family).at(spec.phase_range)
                device = named_device(family, spec.device)
                data = collect(device, spec.grid.settings(), spec.repetitions, np.random.default_rng(spec.seed),
                               progress=False, metadata={"seed": spec.seed})
                data.save(paths["calibration"], overwrite=args.overwrite)
            else:
                data = CalibrationData.load(shipped_file(spec.name, "calibration"))
            report = [f"{spec.name}: {data!r}"]
            for kind, model in (("nn", NNPosterior), ("surrogate", SurrogateLikelihood)):
                if kind in paths:
                    start = time.perf_counter()
                    model.train(data, seed=spec.seed).save(paths[kind], overwrite=args.overwrite)
                    report.append(f"{kind} trained in {time.perf_counter() - start:.1f} s")
        sizes = ", ".join(f"{kind} {p.stat().st_size / 1e6:.2f} MB" for kind, p in paths.items())
        print("; ".join(report) + f"; {sizes}")
    total = sum(p.stat().st_size for p in DATA_DIR.glob("*.npz"))
    print(f"total shipped learned data: {total / 1e6:.2f} MB in {DATA_DIR}")


if __name__ == "__main__":
    sys.exit(run_command(main))
