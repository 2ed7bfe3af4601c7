"""Train a learned policy (CEM or PPO) or the static schedule of a resource task (docs/design.md §17) and save it.

    python scripts/train_resource.py --task ramsey-T2-10 --out baselines/pretrained/resource/cem-ramsey-T2-10.npz
    python scripts/train_resource.py --task multipass --iterations 40 --seed 2 --out runs/cem-multipass.npz
    python scripts/train_resource.py --agent ppo --task multipass --timesteps 1000000 --seed 1 \\
        --out baselines/pretrained/resource/ppo-multipass.npz
    python scripts/train_resource.py --agent static_schedule --task multipass \\
        --out baselines/pretrained/resource/static_schedule-multipass.json

``--agent cem`` (the default) and ``--agent ppo``: the task's env kwargs
(``interferometer_gym.analysis.resource_tasks.TASKS``) plus ``action="relative"``, ``observation="log"``; the policy
sees the observation alone. CEM: ``baselines.resource_learning.train_resource_cem``; PPO: SB3's PPO with ``gamma = 1``
through ``gymnasium.make_vec`` and the SB3 bridge (``baselines.resource_learning.train_resource_ppo``,
``RESOURCE_PPO_SETTINGS``). Writes the ``.npz`` and its ``.json`` metadata (the command included) together.
``--agent static_schedule``: the schedule's parameters (``baselines.resource_learning.train_static_schedule``, by
the cross-entropy method on the task's env kwargs as they are) in one ``.json`` with its metadata. Nothing is
replaced without ``--overwrite``, checked before training starts. Prints one line per iteration (PPO: per rollout).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from baselines.resource_learning import (
    save_static_schedule,
    train_resource_cem,
    train_resource_ppo,
    train_static_schedule,
)
from interferometer_gym.analysis.cli import POSITIVE_INT, TRAINING_SEED_ARG, run_command
from interferometer_gym.analysis.resource_tasks import TASKS, task_kwargs
from interferometer_gym.files import check_output

#: Each option's agents: the others refuse it.
OPTIONS = {"iterations": ("cem", "static_schedule"), "population": ("cem", "static_schedule"),
           "episodes": ("cem", "static_schedule"), "timesteps": ("ppo",), "num_envs": ("ppo",)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agent", choices=["cem", "ppo", "static_schedule"], default="cem",
                        help="what to train (cem)")
    parser.add_argument("--task", choices=sorted(TASKS), required=True, help="the resource task")
    parser.add_argument("--iterations", type=POSITIVE_INT, help="CEM iterations (default 30; static_schedule 20)")
    parser.add_argument("--population", type=POSITIVE_INT,
                        help="candidates per iteration (default 40; static_schedule 32)")
    parser.add_argument("--episodes", type=POSITIVE_INT, help="episodes per candidate (default 12; static_schedule 32)")
    parser.add_argument("--timesteps", type=POSITIVE_INT, help="PPO's env steps (default 3000000)")
    parser.add_argument("--num-envs", type=POSITIVE_INT, help="PPO's envs stepped together (default 16)")
    parser.add_argument("--seed", type=TRAINING_SEED_ARG, default=0, help="training seed, < 10**6 (default 0)")
    parser.add_argument("--out", required=True, help="the policy's .npz path (its .json lies beside it)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing files")
    args = parser.parse_args()
    for key, agents in OPTIONS.items():
        if getattr(args, key) is not None and args.agent not in agents:
            parser.error(f"--{key.replace('_', '-')} applies to --agent {' or '.join(agents)}, not {args.agent}")
    if args.population is not None and args.population < 4:
        parser.error(f"--population must be at least 4, got {args.population}")
    names = {"timesteps": "total_timesteps"}  # the option's PPOConfig field
    sizes = {names.get(key, key): getattr(args, key) for key in OPTIONS if getattr(args, key) is not None}

    def log(row: dict) -> None:
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True)

    command = shlex.join([sys.executable.rsplit("/", 1)[-1], *sys.argv])
    if args.agent == "static_schedule":
        out = check_output(Path(args.out).with_suffix(".json"), args.overwrite, create_parent=True)
        trained = train_static_schedule(*task_kwargs(args.task), **sizes, seed=args.seed, log=log)
        trained["metadata"].update(task=args.task, command=command)
        print(f"params {trained['params']}")
        print(f"wrote {save_static_schedule(trained, out, overwrite=args.overwrite)}")
        return
    out = check_output(args.out, args.overwrite, create_parent=True)
    check_output(out.with_suffix(".json"), args.overwrite, create_parent=True)
    env_id, kwargs = task_kwargs(args.task, learned=True)
    train = train_resource_ppo if args.agent == "ppo" else train_resource_cem
    agent = train(env_id, kwargs, **sizes, seed=args.seed, log=log)
    agent.metadata.update(task=args.task, command=command)
    print(f"wrote {agent.save(out, overwrite=args.overwrite)}")


if __name__ == "__main__":
    sys.exit(run_command(main))
