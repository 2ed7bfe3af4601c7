"""Train a CEM (paper) or PPO (stable-baselines3) agent on an interferometer_gym env.

    python scripts/train.py --agent cem --preset public --seed 1 --out runs/cem-public/   # the shipped recipes
    python scripts/train.py --agent ppo --preset public --seed 1 --out runs/ppo-public/
    python scripts/train.py --agent ppo --preset public --budget 1000000 --out runs/ppo-short/   # a short budget
    python scripts/train.py --agent cem --quick --out runs/smoke/          # a few seconds
    python scripts/train.py --agent cem --env MZ-v1 --seed 1 --budget 2000000 --out runs/cem-mz/

The env is ``FourArm-v1`` unless ``--env`` names another. ``--preset public`` is the recommended recipe (the
shipped agents', docs/agents.md): without it the agent trains on the env's default modes (``observation="raw"``,
``action="absolute"``, ``reward="trace"``, truths anywhere in the box) unless ``--env-kwargs`` sets them, and
PPO on 16 envs without gSDE (``--num-envs 16``, no ``--use-sde``, ``--log-std-init 0``) for 2 M steps, where the
recipe has the recommended modes, 64 envs, gSDE with ``--log-std-init -1`` and 5 M steps (CEM: 8 episodes per
candidate and 2 M steps, where the recipe has 48 and 14.4 M).

Writes into ``--out``: ``config.json`` (every argument, before training), ``log.csv`` (one row per
iteration: CEM generation or PPO rollout), ``sb3/progress.csv`` (PPO: SB3's own scalars,
``rollout/ep_rew_mean``, ``train/*``, ``time/fps``, and ``rollout/qloss_over_bound``), ``checkpoint.npz``
(CEM: the policy after the latest iteration, with its ``checkpoint.json``), ``agent.npz`` + ``agent.json``
(the trained agent with its metadata, the exact command included) and TensorBoard event files when
``tensorboard`` is installed. None of these files is replaced without ``--overwrite``, and all are
checked before training starts. Each of the package's files is written atomically (whole or not at
all; the agent's pair both or neither); ``log.csv`` grows as ``.log.csv.<random>.tmp`` and is moved into
place when training ends (a failed or interrupted run removes it). SB3's and TensorBoard's own files
are written by those libraries as they go. ``--budget`` counts env steps (probes) for both agents. What the
agent sees, does and is paid, and where its training truths lie, are the env's kwargs (``--env-kwargs``:
``observation=``, ``action=``, ``reward=``, ``truth_margin=``; see the env cards).
Training seeds stay below 10**6; evaluation uses seeds >= 10**6. ``--preset`` sets a recipe's values (flags
given on the command line win); ``--torch-threads`` (1) sets torch's threads: the networks are tiny, and
more threads only contend with the env's kernels (SB3 PPO runs about 5x faster with one thread than with
torch's default).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

import interferometer_gym
from baselines.catalog import PROBE, agent_names
from baselines.cem import CEMConfig, train_cem
from baselines.ppo import VEC_ENVS, PPOConfig, train_ppo
from baselines.sweep import CSVLog
from interferometer_gym.analysis.cli import (
    FINITE_FLOAT,
    NON_NEGATIVE_FLOAT,
    POSITIVE_FLOAT,
    POSITIVE_INT,
    TRAINING_SEED_ARG,
    parse_env_kwargs,
    run_command,
)
from interferometer_gym.distributed import BACKENDS
from interferometer_gym.families import CORE_MARGIN, EVALUATION_SEED, unversioned_id
from interferometer_gym.files import check_output, write_text


@dataclass
class Args:
    agent: str
    out: Path
    env: str = "FourArm-v1"
    update: str = "likelihood"
    device: str = "ideal"
    phase_range: str | None = None  # MZ only: "full" [0, 2 pi) or "half" [0, pi]
    seed: int = 1
    budget: int = 2_000_000  # env steps (probes)
    n_probes: int = 100
    quick: bool = False
    overwrite: bool = False
    preset: str | None = None
    env_kwargs: str = "{}"  # JSON: env kwargs beyond the variant: reward=, observation=, action=, truth_margin=
    torch_threads: int = 1
    backend: str = "local"
    num_workers: int | None = None
    # CEM (paper values as defaults)
    population: int = 100
    elite_fraction: float = 0.1
    sigma0: float = 0.5
    episodes: int = 8
    extra_std: float = 0.0
    # PPO
    num_envs: int = 16
    learning_rate: float = 3e-4
    log_std_init: float = 0.0
    use_sde: bool = False
    vec_env: str = "make_vec"
    sb3_log: str = "csv"  # SB3 logger formats, comma separated (stdout, csv, log, json, tensorboard)


#: ``--quick``: the sizes of a smoke run (each replaces its default, not a value given on the command line).
QUICK = {"budget": 4_000, "n_probes": 10, "population": 20, "episodes": 2, "num_envs": 4}
#: What a run writes into ``--out`` (TensorBoard event files aside); none is replaced without ``--overwrite``.
RUN_FILES = ("config.json", "log.csv", "sb3/progress.csv", "checkpoint.npz", "checkpoint.json", "agent.npz",
             "agent.json")

#: The public-interface recipes: env kwargs alone (``gym.make_vec``; PPO through the public SB3 bridge
#: ``interferometer_gym.integrations.sb3.GymnasiumVecEnv``), truths 0.3 rad inside the box (the core protocol's).
PUBLIC_CEM: dict[str, Any] = {
    "episodes": 48,
    "env_kwargs": json.dumps({"observation": "log_clock", "action": "relative", "truth_margin": CORE_MARGIN}),
    "budget": 14_400_000,
}
PUBLIC_PPO: dict[str, Any] = {
    "env_kwargs": json.dumps({"reward": "log_trace", "observation": "log", "action": "relative",
                              "truth_margin": CORE_MARGIN}),
    "log_std_init": -1.0, "use_sde": True, "num_envs": 64, "budget": 5_000_000,
}

#: ``--preset``: the recipes of the shipped agents (docs/agents.md; the shipped agents are seed 1). Each value
#: replaces its default, not a value given on the command line.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {"public": {"cem": PUBLIC_CEM, "ppo": PUBLIC_PPO}}


#: The trained agents of the registry (``--agent`` choices) that this script has a training for.
TRAINED_HERE = ("cem", "ppo")


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    defaults = Args(agent="cem", out=Path("runs/run"))
    parser.add_argument("--agent", required=True, choices=agent_names(trained=True, serves=PROBE))
    parser.add_argument("--out", required=True, type=Path, help="run folder (config, log, agent)")
    parser.add_argument("--env", default=defaults.env,
                        choices=[*interferometer_gym.VERSIONED_ENV_IDS, *interferometer_gym.TRACKING_ENV_IDS],
                        help="env id (the -v1 ids are the recommended ones)")
    parser.add_argument("--update", default=defaults.update, help="update variant (env kwarg update=)")
    parser.add_argument("--device", default=defaults.device, help="device name (env kwarg device=)")
    parser.add_argument("--phase-range", default=None, choices=["full", "half"], help="MZ only")
    parser.add_argument("--seed", type=TRAINING_SEED_ARG, default=defaults.seed,
                        help=f"training seed in [0, {EVALUATION_SEED})")
    parser.add_argument("--budget", type=POSITIVE_INT, default=defaults.budget, help="env steps (probes) to train for")
    parser.add_argument("--n-probes", type=POSITIVE_INT, default=defaults.n_probes)
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny budget, population and batch")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing run folder's files")
    parser.add_argument("--preset", default=None, choices=sorted(PRESETS),
                        help="a recipe: 'public' (the shipped agents' and the recommended one: gym.make_vec + the "
                             "recommended env kwargs; PPO: 64 envs, gSDE, 5 M steps; CEM: 48 episodes, 14.4 M steps)")
    parser.add_argument("--env-kwargs", default=defaults.env_kwargs,
                        help='env kwargs beyond the variant as JSON: what the agent sees, does and is paid, and '
                             'where training truths lie, e.g. \'{"reward": "log_trace", "truth_margin": 0.3}\'')
    parser.add_argument("--torch-threads", type=POSITIVE_INT, default=defaults.torch_threads,
                        help="torch.set_num_threads (1: tiny networks; more threads contend with the env)")
    parser.add_argument("--backend", choices=BACKENDS, default=defaults.backend,
                        help="CEM: evaluate each population here or on Ray actors (same agent; docs/scaling-out.md)")
    parser.add_argument("--num-workers", type=POSITIVE_INT, default=defaults.num_workers,
                        help="CEM with --backend ray: actors (default: one per CPU of the cluster)")
    parser.add_argument("--vec-env", default=defaults.vec_env, choices=list(VEC_ENVS),
                        help="PPO: gym.make_vec through the public integrations.sb3.GymnasiumVecEnv, or SB3's "
                             "make_vec_env over gym.make")
    parser.add_argument("--sb3-log", default=defaults.sb3_log,
                        help="PPO: SB3 logger formats into <out>/sb3, comma separated (stdout, csv, log, json, "
                             "tensorboard)")
    parser.add_argument("--use-sde", action="store_true",
                        help="PPO: state-dependent exploration noise, drawn once per rollout (whole episodes)")
    for name, kind in (("population", POSITIVE_INT), ("elite_fraction", POSITIVE_FLOAT), ("sigma0", POSITIVE_FLOAT),
                       ("episodes", POSITIVE_INT), ("extra_std", NON_NEGATIVE_FLOAT), ("num_envs", POSITIVE_INT),
                       ("learning_rate", POSITIVE_FLOAT), ("log_std_init", FINITE_FLOAT)):
        parser.add_argument("--" + name.replace("_", "-"), type=kind, default=getattr(defaults, name), help=f"{name}")
    ns = parser.parse_args(argv)
    args = Args(**{k: v for k, v in vars(ns).items()})
    # the flags on the command line, also one given its default value: argparse sets a default only where the
    # namespace has no value yet, so a namespace of placeholders keeps the flags that were not given
    unset = object()
    placeholders = argparse.Namespace(**dict.fromkeys(vars(ns), unset))
    given = {name for name, value in vars(parser.parse_args(argv, placeholders)).items() if value is not unset}
    if args.preset is not None:
        if args.agent not in PRESETS[args.preset]:
            parser.error(f"--preset {args.preset} has no recipe for --agent {args.agent}")
        for name, value in PRESETS[args.preset][args.agent].items():
            if name not in given:
                setattr(args, name, value)
    if args.agent not in TRAINED_HERE:  # a trained agent of the registry whose training lives elsewhere
        parser.error(f"--agent {args.agent} is a registered trained agent, but this script trains only "
                     f"{', '.join(TRAINED_HERE)}; train it with its own code")
    if args.backend != "local" and args.agent != "cem":
        parser.error(f"--backend {args.backend} applies to --agent cem only")
    if args.quick:  # a few seconds: the smallest run that exercises every step; values given are kept
        for name, value in QUICK.items():
            if name not in given:
                setattr(args, name, value)
    if args.phase_range is not None and unversioned_id(args.env) != "MZ":
        parser.error("--phase-range applies to MZ only")
    return args


def env_kwargs(args: Args) -> dict[str, Any]:
    """The env kwargs of the run: the variant flags, ``--n-probes`` and ``--env-kwargs``."""
    extra = parse_env_kwargs(args.env_kwargs)
    if "n_probes" in extra:
        raise ValueError("--env-kwargs must not set n_probes (use --n-probes)")
    kwargs: dict[str, Any] = {"n_probes": args.n_probes, "update": args.update, "device": args.device, **extra}
    if args.phase_range is not None:
        kwargs["phase_range"] = args.phase_range
    return kwargs


class RunLog(CSVLog):
    """``log.csv`` rows (:class:`baselines.sweep.CSVLog`), a tqdm bar over env steps and, when installed,
    TensorBoard scalars."""

    def __init__(self, out: Path, total_steps: int, steps_per_row: int | None, overwrite: bool):
        super().__init__(out / "log.csv", overwrite)
        self.bar = tqdm(total=total_steps, unit="step", unit_scale=True, desc="training")
        self.steps_per_row = steps_per_row
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tensorboard = SummaryWriter(str(out / "tensorboard"))
        except ImportError:  # tensorboard is optional
            self.tensorboard = None

    def __call__(self, row: dict[str, Any]) -> None:
        super().__call__(row)
        steps = row.get("env_steps", (row["iteration"] + 1) * (self.steps_per_row or 0))
        self.bar.update(steps - self.bar.n)
        self.bar.set_postfix(return_mean=f"{row['return_mean']:.4f}")
        if self.tensorboard is not None:
            for key, value in row.items():
                if key not in ("iteration", "env_steps"):
                    self.tensorboard.add_scalar(key, value, steps)

    def close(self, commit: bool = True) -> None:
        self.bar.close()
        try:
            super().close(commit)
        finally:
            if self.tensorboard is not None:
                self.tensorboard.close()


def main(argv: list[str] | None = None) -> Path:
    args = parse_args(argv)
    out = args.out
    for name in RUN_FILES:  # every file, before training: never replaced silently, never failing at the end
        check_output(out / name, args.overwrite, create_parent=True)
    kwargs = env_kwargs(args)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.torch_threads)  # process-wide
    command = shlex.join(["python", "scripts/train.py", *(sys.argv[1:] if argv is None else map(str, argv))])

    if args.agent == "cem":
        steps_per_iteration = args.population * args.episodes * args.n_probes
        iterations = max(1, args.budget // steps_per_iteration)
        config: Any = CEMConfig(population=args.population, elite_fraction=args.elite_fraction, sigma0=args.sigma0,
                                episodes=args.episodes, iterations=iterations, extra_std=args.extra_std)
        total = iterations * steps_per_iteration
    else:
        steps_per_iteration = None
        config = PPOConfig(num_envs=args.num_envs, n_steps=args.n_probes, batch_size=args.num_envs * args.n_probes // 4,
                           learning_rate=args.learning_rate, total_timesteps=args.budget,
                           log_std_init=args.log_std_init, use_sde=args.use_sde, torch_threads=args.torch_threads,
                           vec_env=args.vec_env)
        total = args.budget
    config.validate()  # a bad combination (e.g. too few elite candidates) fails before anything is written
    write_text(out / "config.json", json.dumps(
        {"args": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(args).items()},
         "env_kwargs": kwargs, "agent_config": asdict(config), "command": command}, indent=2) + "\n",
        args.overwrite)

    start = time.perf_counter()
    with RunLog(out, total, steps_per_iteration, args.overwrite) as log:  # a failed run leaves no log of its own
        if args.agent == "cem":
            agent = train_cem(args.env, kwargs, config, seed=args.seed, callback=log, backend=args.backend,
                              num_workers=args.num_workers,
                              checkpoint=lambda current: current.save(out / "checkpoint.npz", overwrite=True))
        else:
            agent = train_ppo(args.env, kwargs, config, seed=args.seed, callback=log, log_dir=str(out / "sb3"),
                              log_formats=tuple(f.strip() for f in args.sb3_log.split(",") if f.strip()))
    agent.metadata["train_wall_s"] = round(time.perf_counter() - start, 1)
    agent.metadata["command"] = command
    path = agent.save(out / "agent.npz", overwrite=args.overwrite)
    print(f"saved {path} ({agent.metadata['train_wall_s']} s)")
    return path


if __name__ == "__main__":
    sys.exit(run_command(main))
