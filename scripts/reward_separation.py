"""How well each reward mode's return separates the shipped CEM agent from random feedback.

    python scripts/reward_separation.py                                # FourArm-v0, 300 episodes, truth seeds 0, 1
    python scripts/reward_separation.py --env FourArm-v1 --episodes 100 --truth-seeds 5 --out separation.json
    python scripts/reward_separation.py --page docs/reward-separation.md --overwrite   # regenerate the docs page

Both agents play the same episodes (truths uniform in the ``core`` box, ``draw_truths`` with each truth
seed; episode seeds from ``--seed``) with every ``reward=`` mode, and the script prints, per mode and
truth seed, each agent's mean return ± its standard error and their separation in standard errors
(``interferometer_gym.analysis.reward_separation``). ``--page`` does it for each env of the page
(``PAGE_ENVS``, in place of ``--env``) and writes the tables as a generated page. ``--out`` gets the rows
as JSON (with ``--page``: per env id). Existing ``--out`` and ``--page`` files are kept unless ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import gymnasium as gym

import interferometer_gym
from baselines import load_agent, make_agent
from interferometer_gym.analysis.cli import (
    EVALUATION_SEED_ARG,
    NON_NEGATIVE_INT,
    POSITIVE_INT,
    parse_variant,
    run_command,
)
from interferometer_gym.analysis.reward_separation import (
    PAGE_ENVS,
    format_table,
    reward_separation,
    write_separation_page,
)
from interferometer_gym.evaluation import EVALUATION_SEED, jsonable
from interferometer_gym.files import all_or_none, check_output, write_text


def main(argv: list[str] | None = None) -> list[dict] | dict[str, list[dict]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="FourArm-v0", choices=sorted(interferometer_gym.VERSIONED_ENV_IDS))
    parser.add_argument("--env-kwargs", default="{}", help="variant kwargs as JSON, e.g. '{\"update\": \"learned\"}'")
    parser.add_argument("--episodes", type=POSITIVE_INT, default=300, help="episodes per agent, reward and truth seed")
    parser.add_argument("--truth-seeds", type=NON_NEGATIVE_INT, nargs="+", default=[0, 1])
    parser.add_argument("--seed", type=EVALUATION_SEED_ARG, default=EVALUATION_SEED, help="first episode seed")
    parser.add_argument("--n-probes", type=POSITIVE_INT, default=100)
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    parser.add_argument("--page", default=None, help=f"write the docs page (every env of {list(PAGE_ENVS)}) here")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out or --page file")
    args = parser.parse_args(argv)
    for path in (args.out, args.page):  # before the run, not after it
        if path is not None:
            check_output(path, args.overwrite)
    variant = parse_variant(args.env_kwargs)
    sections: dict[str, Any] = {}
    for env_id in PAGE_ENVS if args.page is not None else [args.env]:
        env = gym.make(env_id, **variant)
        policies = {"cem": load_agent("cem", env_id, **variant), "random": make_agent("random", env, seed=0)}
        rows = reward_separation(policies, env_id, env.unwrapped.variant.family, truth_seeds=args.truth_seeds,
                                 n_episodes=args.episodes, seed=args.seed, n_probes=args.n_probes, env_kwargs=variant)
        print(f"{env_id}\n{format_table(rows, list(policies))}", flush=True)
        sections[env_id] = rows
    result = sections if args.page is not None else sections[args.env]
    with all_or_none():  # the page and the rows land together, or neither does
        if args.page is not None:
            command = f"python scripts/reward_separation.py --page {args.page}"
            for option in ("env_kwargs", "episodes", "truth_seeds", "seed", "n_probes"):  # those not at their default
                value = getattr(args, option)
                if value != parser.get_default(option):
                    values = value if isinstance(value, list) else [value]
                    shown = f"'{value}'" if isinstance(value, str) else " ".join(map(str, values))
                    command += f" --{option.replace('_', '-')} {shown}"
            write_separation_page(args.page, list(sections.items()), list(policies), command, args.overwrite,
                                  seed=args.seed, n_probes=args.n_probes)
        if args.out is not None:
            write_text(args.out, json.dumps(jsonable(result), indent=2), args.overwrite)
    written = [str(path) for path in (args.page, args.out) if path is not None]
    if written:
        print("wrote " + " and ".join(written))
    return result


if __name__ == "__main__":
    sys.exit(run_command(main))
