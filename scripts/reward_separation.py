"""How well each reward mode's return separates the shipped CEM agent from random feedback.

    python scripts/reward_separation.py                                # FourArm-v0, 300 episodes, truth seeds 0, 1
    python scripts/reward_separation.py --episodes 100 --truth-seeds 5 --out separation.json

Both agents play the same episodes (truths uniform in the ``core`` box, ``draw_truths`` with each truth
seed; episode seeds from ``--seed``) with every ``reward=`` mode, and the script prints, per mode and
truth seed, each agent's mean return ± its standard error and their separation in standard errors
(``interferometer_gym.analysis.reward_separation``). ``--out`` (kept unless ``--overwrite``) gets the rows
as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys

import gymnasium as gym

import interferometer_gym  # noqa: F401 (registers the ids)
from baselines import load_agent, make_agent
from interferometer_gym.analysis.cli import (
    EVALUATION_SEED_ARG,
    NON_NEGATIVE_INT,
    POSITIVE_INT,
    parse_env_kwargs,
    run_command,
)
from interferometer_gym.analysis.reward_separation import format_table, reward_separation
from interferometer_gym.evaluation import EVALUATION_SEED, jsonable
from interferometer_gym.files import check_output, write_text


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="FourArm-v0", choices=["FourArm-v0", "MZ-v0"])
    parser.add_argument("--env-kwargs", default="{}", help="variant kwargs as JSON, e.g. '{\"update\": \"learned\"}'")
    parser.add_argument("--episodes", type=POSITIVE_INT, default=300, help="episodes per agent, reward and truth seed")
    parser.add_argument("--truth-seeds", type=NON_NEGATIVE_INT, nargs="+", default=[0, 1])
    parser.add_argument("--seed", type=EVALUATION_SEED_ARG, default=EVALUATION_SEED, help="first episode seed")
    parser.add_argument("--n-probes", type=POSITIVE_INT, default=100)
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    args = parser.parse_args(argv)
    if args.out is not None:
        check_output(args.out, args.overwrite)  # before the run, not after it
    variant = parse_env_kwargs(args.env_kwargs)
    env = gym.make(args.env, **variant)
    policies = {"cem": load_agent("cem", args.env, **variant), "random": make_agent("random", env, seed=0)}
    rows = reward_separation(policies, args.env, env.unwrapped.variant.family, truth_seeds=args.truth_seeds,
                             n_episodes=args.episodes, seed=args.seed, n_probes=args.n_probes, env_kwargs=variant)
    print(format_table(rows, list(policies)))
    if args.out is not None:
        write_text(args.out, json.dumps(jsonable(rows), indent=2), args.overwrite)
    return rows


if __name__ == "__main__":
    sys.exit(run_command(main))
