"""Calibrate a device: collect (or load) a calibration grid, train the NN posterior and the surrogate, save.

    python scripts/calibrate.py --device imperfect --family FourArm --out calib/        # the paper's grid
    python scripts/calibrate.py --data lab.npz --out calib/                             # recorded data
    python scripts/calibrate.py --device ideal --family MZ --phase-range half --quick --out /tmp/c

A named device (``ideal`` | ``imperfect``) is probed on a regular grid (defaults: the shipped grid of
that family and phase range, ``interferometer_gym.learned.builders.SHIPPED_SETS``) with
``np.random.default_rng(seed)``. The script prints what it trained and how well:

- the mean cross-entropy (nats per event) of the NN posterior on the training data and on a second,
  independently drawn data set (seed + 1; for ``--data``, give one with ``--held-out``), next to
  that of the exact posterior where the truth is known (a named device);
- where the truth is known, the total-variation distance to the true likelihood ``P(. | theta)`` of
  the surrogate and of the raw frequencies (on the grid, and for the surrogate also at random
  off-grid settings), and of the NN posterior to the exact posterior ``P(theta | d)``.

Files: ``OUT/NAME.calibration.npz``, ``OUT/NAME.nn.npz``, ``OUT/NAME.surrogate.npz`` (load them with
``CalibrationData.load``, ``NNPosterior.load``, ``SurrogateLikelihood.load``; pass them to the envs as
``update_options``). Existing files are kept unless ``--overwrite``; the files are committed together
(``interferometer_gym.files.all_or_none``): a run that fails while writing them (a full disk) leaves the
previous set as it was, never a new grid beside networks trained on the old one. ``--quick``: a tiny grid
and a few training steps (for tests).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from interferometer_gym.analysis.cli import POSITIVE_INT, run_command
from interferometer_gym.calibration import CalibrationData, GridSpec, collect
from interferometer_gym.envs.variants import DEVICE_BUILDERS, named_device
from interferometer_gym.families import FAMILY_SPECS, family_spec
from interferometer_gym.files import all_or_none, check_output
from interferometer_gym.learned import NNPosterior, SurrogateLikelihood, exact_posterior, total_variation
from interferometer_gym.learned.builders import SHIPPED_SETS
from interferometer_gym.learned.nn_posterior import check_event_count, cross_entropy
from interferometer_gym.learned.torch_threads import TORCH_MAX_SEED
from interferometer_gym.loading import MAX_ARRAY_BYTES
from interferometer_gym.validation import check_int, cli_type


def folder_arg(text: str) -> Path:
    """``--out``: a folder's name; an empty one (an unset shell variable) is refused, not read as ``.``."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"must name a folder, got {text!r}")
    return Path(text)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--device", choices=sorted(DEVICE_BUILDERS), help="collect from this simulated device")
    source.add_argument("--data", type=Path, help="a calibration .npz file (or .csv with --family)")
    parser.add_argument("--family", choices=sorted(FAMILY_SPECS), default="FourArm")
    parser.add_argument("--phase-range", choices=sorted({r for s in FAMILY_SPECS.values() for r in s.phase_ranges}),
                        default=None,
                        help="MZ grid: half = [0, pi] (N_phi 100, r 10), full = [0, 2 pi) (N_phi 200, r 1000)")
    parser.add_argument("--points", type=POSITIVE_INT, help="grid points per axis (default: the shipped grid)")
    parser.add_argument("--repetitions", type=POSITIVE_INT, help="probes per grid point (default: the shipped grid)")
    parser.add_argument("--seed", type=cli_type(check_int, int, 0, TORCH_MAX_SEED), default=0,
                        help="collection and training seed")
    parser.add_argument("--held-out", type=Path,
                        help="with --data: a second recording over the same grid (.npz, or .csv with --family)")
    parser.add_argument("--no-surrogate", action="store_true", help="train only the NN posterior")
    parser.add_argument("--out", type=folder_arg, required=True, help="output folder")
    parser.add_argument("--name", help="file stem (default: FAMILY-DEVICE or the data file's stem)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing files")
    parser.add_argument("--quick", action="store_true", help="tiny grid and short training (tests)")
    args = parser.parse_args(argv)
    if args.held_out is not None and args.data is None:
        parser.error("--held-out applies to --data only (a named --device draws its own held-out set)")
    if args.data is not None and (args.points is not None or args.repetitions is not None or args.quick):
        parser.error("--points, --repetitions and --quick apply to --device only (--data brings its own grid)")
    if args.name is not None and (not args.name or Path(args.name).name != args.name or args.name.startswith(".")):
        parser.error(f"--name must be a file stem without a folder or a leading dot, got {args.name!r}")
    return args


def check_size(grid: GridSpec, repetitions: int) -> None:
    """Refuse, before collecting, a grid whose file could not be read back or whose events would not fit training.

    The loaders read arrays of at most ``loading.MAX_ARRAY_BYTES`` (the settings are float64, ``k`` per
    point); the NN posterior holds every event in memory (``nn_posterior.check_event_count``).
    """
    settings_bytes = grid.n_points * grid.n_phases * 8
    if settings_bytes > MAX_ARRAY_BYTES:
        raise ValueError(f"--points {grid.points_per_axis} makes {grid.n_points} settings ({settings_bytes} bytes), "
                         f"more than a calibration file holds (loading.MAX_ARRAY_BYTES = {MAX_ARRAY_BYTES} bytes)")
    check_event_count(grid.n_points * repetitions, f"--repetitions {repetitions} x {grid.n_points} settings")


def grid_for(args: argparse.Namespace) -> tuple[GridSpec, int, str]:
    """The grid, the repetitions and the phase range of a named-device run."""
    phase_range = family_spec(args.family).at(args.phase_range).phase_range  # raises for a range the family lacks
    spec = next(s for s in SHIPPED_SETS if s.family == args.family and s.phase_range == phase_range)
    grid, reps = spec.grid, spec.repetitions
    if args.quick:
        grid = GridSpec(grid.n_phases, 20 if grid.n_phases == 1 else 6, grid.low, grid.high, grid.periodic)
        reps = 200
    if args.points is not None:
        grid = GridSpec(grid.n_phases, args.points, grid.low, grid.high, grid.periodic)
    return grid, reps if args.repetitions is None else args.repetitions, phase_range


def load_recording(path: Path, family: str | None) -> CalibrationData:
    """A calibration recording from ``.npz``, or from ``.csv`` (which needs ``--family``)."""
    return CalibrationData.from_csv(path, family=family) if path.suffix == ".csv" else CalibrationData.load(path)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    device, held_out = None, None
    if args.device:
        grid, reps, phase_range = grid_for(args)
        check_size(grid, reps)
        name = args.name or f"{args.family.lower()}-{phase_range}-{args.device}"
    else:
        name = args.name or args.data.stem
    paths = {kind: args.out / f"{name}.{kind}.npz" for kind in ("calibration", "nn", "surrogate")}
    if args.no_surrogate:
        del paths["surrogate"]
    for path in paths.values():  # before collecting and training, not after
        check_output(path, args.overwrite, create_parent=True)
    if args.device:
        device = named_device(family_spec(args.family).at(phase_range), args.device)
        data = collect(device, grid.settings(), reps, np.random.default_rng(args.seed), metadata={"seed": args.seed})
        held_out = collect(device, grid.settings(), reps, np.random.default_rng(args.seed + 1), progress=False,
                           metadata={"seed": args.seed + 1})
    else:
        data = load_recording(args.data, args.family)
        held_out = load_recording(args.held_out, args.family) if args.held_out else None
    print(f"calibration data: {data!r}, grid {data.grid}")

    epochs, steps = (1, 50) if args.quick else (60, 6000)
    start = time.perf_counter()
    posterior = NNPosterior.train(data, seed=args.seed, epochs=epochs)
    print(f"NN posterior: {epochs} epochs x 256 minibatches of {int(data.counts.sum()) // 256} events, "
          f"{data.grid.n_points} classes, trained in {time.perf_counter() - start:.1f} s")
    print(f"  cross-entropy (nats/event): training {posterior.cross_entropy(data):.4f}", end="")
    if held_out is not None:
        print(f", held-out {posterior.cross_entropy(held_out):.4f}", end="")
    truth = device.probabilities(data.settings) if device is not None else None
    if truth is not None:
        exact = exact_posterior(truth)
        print(f"; exact posterior: training {cross_entropy(exact, data.counts):.4f}, "
              f"held-out {cross_entropy(exact, held_out.counts):.4f}")
        weights = (data.counts.sum(axis=0) / data.counts.sum())
        tv = total_variation(posterior.posterior(), exact)
        print(f"  TV(P_NN(. | d), exact posterior), mean over outcomes weighted by P(d): {np.dot(weights, tv):.4f}")
        print(f"  prior / uniform: min {posterior.prior.min() * data.grid.n_points:.3f}, "
              f"max {posterior.prior.max() * data.grid.n_points:.3f}")
    else:
        print()

    surrogate = None
    if not args.no_surrogate:
        start = time.perf_counter()
        surrogate = SurrogateLikelihood.train(data, seed=args.seed, steps=steps)
        print(f"surrogate: {steps} steps, trained in {time.perf_counter() - start:.1f} s")
        if truth is not None:
            rng = np.random.default_rng(args.seed + 2)
            grid = data.grid
            off_grid = grid.low + (grid.high - grid.low) * rng.random((20000, grid.n_phases))
            tv_grid = total_variation(surrogate.probabilities(data.settings), truth).mean()
            tv_off = total_variation(surrogate.probabilities(off_grid), device.probabilities(off_grid)).mean()
            tv_freq = total_variation(data.frequencies, truth).mean()
            print(f"  mean TV to the true likelihood: surrogate {tv_grid:.4f} on the grid, {tv_off:.4f} at 20000 "
                  f"random settings; raw frequencies {tv_freq:.4f} on the grid")

    args.out.mkdir(parents=True, exist_ok=True)
    with all_or_none():  # the grid and the networks trained on it: all replaced, or none
        saved = [data.save(paths["calibration"], overwrite=args.overwrite),
                 posterior.save(paths["nn"], overwrite=args.overwrite)]
        if surrogate is not None:
            saved.append(surrogate.save(paths["surrogate"], overwrite=args.overwrite))
    print("saved " + ", ".join(str(p) for p in saved))


if __name__ == "__main__":
    sys.exit(run_command(main))
