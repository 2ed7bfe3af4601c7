"""Sweep CEM or PPO training configs x seeds on Ray Tune; rank them on validation episodes.

    python scripts/sweep.py --agent cem --env FourArm-v0 --space '{"sigma0": [0.3, 0.5], "episodes": [4, 8]}' \\
        --seeds 1 2 3 --fixed '{"budget": 400000}' --out sweeps/cem-sigma/
    python scripts/sweep.py --agent ppo --search random --num-samples 6 \\
        --space '{"learning_rate": {"loguniform": [1e-4, 1e-3]}, "num_envs": [8, 16]}' --seeds 1 2 --out sweeps/ppo-lr/

Every trial (config x seed) trains into ``<out>/runs/<config id>-seed<seed>/`` (config.json, log.csv,
agent.npz + agent.json, validation.json); ``<out>/summary.md`` ranks the configs by the mean over seeds
of the strict mean Qloss / bound at the last probe on the validation episodes (truths in the ``core``
box, seeds below the evaluation seeds). Ray: a running cluster when ``RAY_ADDRESS`` is set, else a
local one of ``--num-cpus`` CPUs (docs/scaling-out.md). Library code: ``baselines.sweep``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import interferometer_gym
from baselines.catalog import PROBE, agent_names
from baselines.sweep import SEARCHES, ValidationProtocol, check_sweep, run_sweep, trial_configs
from interferometer_gym.analysis import cli
from interferometer_gym.analysis.cli import (
    NON_NEGATIVE_INT,
    POSITIVE_FLOAT,
    POSITIVE_INT,
    TRAINING_SEED_ARG,
    run_command,
)
from interferometer_gym.distributed import init_ray


def json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not valid JSON: {err}") from err
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    defaults = ValidationProtocol()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--agent", required=True, choices=agent_names(trained=True, serves=PROBE))
    parser.add_argument("--out", required=True, type=Path, help="sweep folder (runs/, tune/, summary.md)")
    parser.add_argument("--space", required=True, type=json_object,
                        help='search space: key -> list of values (grid or random) or {"uniform"|"loguniform"|'
                             '"randint": [low, high]} (random); keys are config fields or budget')
    parser.add_argument("--fixed", type=json_object, default={}, help="config fields and budget shared by all trials")
    parser.add_argument("--seeds", type=TRAINING_SEED_ARG, nargs="+", default=[1, 2, 3],
                        help="training seeds of every config")
    parser.add_argument("--search", default="grid", choices=list(SEARCHES))
    parser.add_argument("--num-samples", type=POSITIVE_INT, default=None, help="random search: configs drawn (8)")
    parser.add_argument("--sample-seed", type=NON_NEGATIVE_INT, default=None,
                        help="random search: generator of the draws (0)")
    parser.add_argument("--env", default="FourArm-v0", choices=list(interferometer_gym.VERSIONED_ENV_IDS))
    parser.add_argument("--update", default="likelihood")
    parser.add_argument("--device", default="ideal")
    parser.add_argument("--phase-range", default=None, choices=["full", "half"], help="MZ only")
    parser.add_argument("--n-probes", type=POSITIVE_INT, default=100)
    parser.add_argument("--val-truths", type=POSITIVE_INT, default=defaults.n_truths, help="validation truths")
    parser.add_argument("--val-repetitions", type=POSITIVE_INT, default=defaults.repetitions)
    parser.add_argument("--num-cpus", type=POSITIVE_INT, default=None,
                        help="CPUs of a new local Ray cluster (default: all; not with RAY_ADDRESS)")
    parser.add_argument("--cpus-per-trial", type=POSITIVE_FLOAT, default=1.0)
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier sweep in --out")
    args = parser.parse_args(argv)
    cli.variant_kwargs(args.env, phase_range=args.phase_range)  # refuses a phase range the env does not have
    if args.search == "grid" and (args.num_samples is not None or args.sample_seed is not None):
        parser.error("--num-samples and --sample-seed apply to --search random only (a grid runs every config)")
    args.num_samples = 8 if args.num_samples is None else args.num_samples
    args.sample_seed = 0 if args.sample_seed is None else args.sample_seed
    if args.num_cpus is not None and args.cpus_per_trial > args.num_cpus:
        parser.error(f"--cpus-per-trial {args.cpus_per_trial:g} is more than --num-cpus {args.num_cpus}: no trial "
                     "could start")
    overlap = set(args.space) & set(args.fixed)
    if overlap:
        parser.error(f"keys both in --space and --fixed: {sorted(overlap)}")
    return args


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_args(argv)
    env_kwargs = {"n_probes": args.n_probes, "update": args.update, "device": args.device}
    if args.phase_range is not None:
        env_kwargs["phase_range"] = args.phase_range
    try:
        configs = [{**args.fixed, **c} for c in trial_configs(args.space, args.search, args.num_samples,
                                                              args.sample_seed)]
    except ValueError as err:
        raise ValueError(f"--space {json.dumps(args.space)}: {err}") from None
    validation = ValidationProtocol(n_truths=args.val_truths, repetitions=args.val_repetitions)
    check_sweep(args.agent, args.env, configs, args.seeds, args.out, env_kwargs, args.overwrite)  # before Ray starts
    init_ray(num_cpus=args.num_cpus)
    rows = run_sweep(args.agent, args.env, configs, args.seeds, args.out, env_kwargs, validation,
                     cpus_per_trial=args.cpus_per_trial, overwrite=args.overwrite)
    print((args.out / "summary.md").read_text())
    print(f"wrote {args.out / 'summary.md'} and {args.out / 'summary.json'}")
    return rows


if __name__ == "__main__":
    sys.exit(run_command(main))
