"""Train the CEM policy of a resource task (docs/design.md §17) on the public interface and save it.

    python scripts/train_resource.py --task ramsey-T2-10 --out baselines/pretrained/resource/cem-ramsey-T2-10.npz
    python scripts/train_resource.py --task multipass --iterations 40 --seed 2 --out runs/cem-multipass.npz

The task's env kwargs (``interferometer_gym.analysis.resource_tasks.TASKS``) plus ``action="relative"``; the policy
sees the observation alone. Writes the ``.npz`` and its ``.json`` metadata (the command included) together; neither
is replaced without ``--overwrite``, and both are checked before training starts. Prints one line per iteration.
"""

from __future__ import annotations

import argparse
import shlex
import sys

from baselines.resource_learning import train_resource_cem
from interferometer_gym.analysis.cli import POSITIVE_INT, TRAINING_SEED_ARG, run_command
from interferometer_gym.analysis.resource_tasks import TASKS, task_kwargs
from interferometer_gym.files import check_output


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", choices=sorted(TASKS), required=True, help="the resource task")
    parser.add_argument("--iterations", type=POSITIVE_INT, default=30, help="CEM iterations (default 30)")
    parser.add_argument("--population", type=POSITIVE_INT, default=40, help="candidates per iteration (default 40)")
    parser.add_argument("--episodes", type=POSITIVE_INT, default=12, help="episodes per candidate (default 12)")
    parser.add_argument("--seed", type=TRAINING_SEED_ARG, default=0, help="training seed, < 10**6 (default 0)")
    parser.add_argument("--out", required=True, help="the policy's .npz path (its .json lies beside it)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing files")
    args = parser.parse_args()
    if args.population < 4:
        parser.error(f"--population must be at least 4, got {args.population}")
    out = check_output(args.out, args.overwrite, create_parent=True)
    check_output(out.with_suffix(".json"), args.overwrite, create_parent=True)
    env_id, kwargs = task_kwargs(args.task, learned=True)
    agent = train_resource_cem(env_id, kwargs, population=args.population, episodes=args.episodes,
                               iterations=args.iterations, seed=args.seed,
                               log=lambda row: print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                                              for k, v in row.items()), flush=True))
    agent.metadata.update(task=args.task, command=shlex.join([sys.executable.rsplit("/", 1)[-1], *sys.argv]))
    print(f"wrote {agent.save(out, overwrite=args.overwrite)}")


if __name__ == "__main__":
    sys.exit(run_command(main))
