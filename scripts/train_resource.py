"""Train the CEM or PPO policy, or the static schedule, of a resource task (docs/design.md §17) and save it.

    python scripts/train_resource.py --task ramsey-T2-10 --out baselines/pretrained/resource/cem-ramsey-T2-10.npz
    python scripts/train_resource.py --task multipass --iterations 40 --seed 2 --out runs/cem-multipass.npz
    python scripts/train_resource.py --task multipass --imitate info_gain --imitation-rounds 3 \\
        --imitation-episodes 3000 --hidden 32 --population 16 --episodes 200 --iterations 12 --sigma0 0.02 \\
        --extra-std 0 --elite-fraction 0.25 --seed 1 --out runs/cem-multipass-a.npz
    python scripts/train_resource.py --task multipass --warm-start runs/cem-multipass-a.npz --hidden 32 \\
        --population 16 --episodes 200 --iterations 12 --sigma0 0.015 --extra-std 0 --elite-fraction 0.25 \\
        --seed 2 --out runs/cem-multipass-b.npz
    python scripts/train_resource.py --task multipass --warm-start runs/cem-multipass-b.npz --hidden 32 \\
        --population 24 --episodes 200 --iterations 24 --sigma0 0.005 --extra-std 0 --elite-fraction 0.25 \\
        --seed 3 --out runs/cem-multipass-c.npz
    python scripts/train_resource.py --task multipass --warm-start runs/cem-multipass-c.npz --hidden 32 \\
        --population 8 --episodes 1000 --iterations 6 --sigma0 0.003 --extra-std 0 --elite-fraction 0.25 \\
        --seed 4 --out runs/cem-multipass.npz
    python scripts/train_resource.py --agent ppo --task multipass --timesteps 3000000 --seed 1 \\
        --out baselines/pretrained/resource/ppo-multipass.npz
    python scripts/train_resource.py --agent static_schedule --task multipass \\
        --out baselines/pretrained/resource/static_schedule-multipass.json

``--agent cem`` (the default) and ``--agent ppo``: the task's env kwargs
(``interferometer_gym.analysis.resource_tasks.TASKS``) plus ``action="relative"``, ``observation="log"``; the policy
sees the observation alone. CEM: ``baselines.resource_learning.train_resource_cem``; ``--imitate info_gain``: the
search starts from a network fitted to that agent's actions (``baselines.resource_learning.imitate_teacher``:
regression, then rounds of DAgger; the teacher reads the env's posterior, the network only its observation),
``--sigma0`` then its step; ``--warm-start`` continues the search from a saved policy (its metadata, command
included, is kept in the new one). PPO: SB3's PPO with ``gamma = 1`` through ``gymnasium.make_vec`` and the SB3
bridge (``baselines.resource_learning.train_resource_ppo``, ``RESOURCE_PPO_SETTINGS``). Writes the ``.npz`` and its
``.json`` metadata (the command included) together. ``--agent static_schedule``: the schedule's parameters
(``baselines.resource_learning.train_static_schedule``, by the cross-entropy method on the task's env kwargs as they
are) in one ``.json`` with its metadata. Nothing is replaced without ``--overwrite``, checked before training
starts. Prints one line per iteration (PPO: per rollout).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from baselines.resource_learning import (
    TEACHERS,
    load_resource_policy,
    save_static_schedule,
    train_resource_cem,
    train_resource_ppo,
    train_static_schedule,
)
from interferometer_gym.analysis.cli import POSITIVE_INT, TRAINING_SEED_ARG, run_command
from interferometer_gym.analysis.resource_tasks import TASKS, task_kwargs
from interferometer_gym.files import check_output

#: Each option's agents: the others refuse it.
SEARCH, CEM, PPO = ("cem", "static_schedule"), ("cem",), ("ppo",)
OPTIONS = {"iterations": SEARCH, "population": SEARCH, "episodes": SEARCH, "hidden": CEM, "sigma0": CEM,
           "elite_fraction": CEM, "extra_std": CEM, "imitate": CEM, "imitation_episodes": CEM,
           "imitation_rounds": CEM, "warm_start": CEM, "timesteps": PPO, "num_envs": PPO}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agent", choices=["cem", "ppo", "static_schedule"], default="cem",
                        help="what to train (cem)")
    parser.add_argument("--task", choices=sorted(TASKS), required=True, help="the resource task")
    parser.add_argument("--iterations", type=POSITIVE_INT, help="CEM iterations (default 30; static_schedule 20)")
    parser.add_argument("--population", type=POSITIVE_INT,
                        help="candidates per iteration (default 40; static_schedule 32)")
    parser.add_argument("--episodes", type=POSITIVE_INT, help="episodes per candidate (default 12; static_schedule 32)")
    parser.add_argument("--hidden", type=POSITIVE_INT, help="cem: hidden units of the network (default 16)")
    parser.add_argument("--sigma0", type=float, help="cem: the search's initial step (default 0.5)")
    parser.add_argument("--elite-fraction", type=float, help="cem: the fraction refitted to (default 0.2)")
    parser.add_argument("--extra-std", type=float, help="cem: noise added to the step each iteration (default 0.02)")
    parser.add_argument("--imitate", choices=sorted(TEACHERS),
                        help="cem: start from a network that imitates this agent (imitation and DAgger), then search")
    parser.add_argument("--imitation-episodes", type=POSITIVE_INT, help="episodes per imitation round (default 4000)")
    parser.add_argument("--imitation-rounds", type=POSITIVE_INT, help="imitation rounds, DAgger's after the first "
                        "(default 2)")
    parser.add_argument("--warm-start", help="cem: continue the search from this saved policy (.npz)")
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
    if not args.imitate and (args.imitation_episodes is not None or args.imitation_rounds is not None):
        parser.error("--imitation-episodes and --imitation-rounds need --imitate")
    names = {"timesteps": "total_timesteps"}  # the option's PPOConfig field
    taken = ("imitate", "imitation_episodes", "imitation_rounds", "warm_start")  # given to the trainer below
    sizes = {names.get(key, key): getattr(args, key) for key in OPTIONS
             if key not in taken and getattr(args, key) is not None}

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
    if args.imitate:
        imitation = {"episodes": args.imitation_episodes, "rounds": args.imitation_rounds}
        sizes["imitate"] = {"teacher": args.imitate, **{key: v for key, v in imitation.items() if v is not None}}
    if args.warm_start:
        sizes["warm_start"] = load_resource_policy(args.warm_start)
    train = train_resource_ppo if args.agent == "ppo" else train_resource_cem
    agent = train(env_id, kwargs, **sizes, seed=args.seed, log=log)
    agent.metadata.update(task=args.task, command=command)
    print(f"wrote {agent.save(out, overwrite=args.overwrite)}")


if __name__ == "__main__":
    sys.exit(run_command(main))
