"""The env's filter against the exact posterior on the same episodes (MZ; the A/B of MZ-v2's version history).

    python scripts/exact_posterior.py --env MZ-v2                       # random feedback, core truths
    python scripts/exact_posterior.py --env MZ-v1 --env-kwargs '{"particles": "grid"}' --own-truths 11 --repetitions 10
    python scripts/exact_posterior.py --card                            # the version history's table

An agent (default ``random``: random feedback) plays the protocol's episodes (the evaluator's truths and seeds, or
``--own-truths SEED``: truths uniform in the core box drawn from that seed); the exact posterior is computed
independently from each episode's controls and outcomes (``interferometer_gym.analysis.exact_posterior``), and both
estimates are scored with the env version's loss (wrapped on ``MZ-v2``'s circle, Euclidean on ``-v0``/``-v1``). Each
row: strict mean loss over the bound ``1 / N`` at N = 100 with its standard error, for the env's filter and for the
exact posterior, and their difference on the same episodes (paired, with its standard error); the Holevo variance
of the errors over the bound, env / exact; the runs whose two estimates lie more than 1e-3 rad apart. ``--card``
prints every row of the table in MZ-v2's card.
"""

from __future__ import annotations

import argparse
import sys

from baselines.registry import resolve_agent
from interferometer_gym.analysis.cli import (
    EVALUATION_SEED_ARG,
    NON_NEGATIVE_INT,
    POSITIVE_INT,
    parse_env_kwargs,
    run_command,
)
from interferometer_gym.analysis.exact_posterior import exact_posterior_ab, format_rows
from interferometer_gym.evaluation import EVALUATION_SEED, PROTOCOLS, draw_truths
from interferometer_gym.families import family_of_env

#: The rows of MZ-v2's version history: (env id, env kwargs, label).
CARD_ROWS = (
    ("MZ-v1", {}, "v1 cloud"),  # the default: 1000 particles, soft Liu-West
    ("MZ-v1", {"particles": "grid"}, "v1 grid"),  # the exact posterior on 1000 points, Euclidean
    ("MZ-v2", {}, "v2 grid"),  # the default: the exact posterior on 1000 points, circular
    ("MZ-v2", {"particles": "random"}, "v2 cloud"),  # 1000 particles, soft Liu-West with the wrapping move
)
#: The truth sets of the card, (truths seed or None, repetitions, first evaluation seed): the core protocol's, and two
#: of our own, with evaluation seeds of our own.
CARD_TRUTHS = ((None, 30, EVALUATION_SEED), (11, 10, 2 * EVALUATION_SEED), (12, 10, 3 * EVALUATION_SEED))


def run(agent_name: str, env_id: str, env_kwargs: dict, protocol: str, own_truths: int | None,
        n_truths: int | None, repetitions: int, seed: int) -> dict:
    agent = resolve_agent(agent_name, env_id, {}, env_kwargs)
    truths = None
    if own_truths is not None:
        family = family_of_env(env_id).at(env_kwargs.get("phase_range"))
        truths = draw_truths(family, n_truths or PROTOCOLS[protocol]["n_truths"], own_truths)
    return exact_posterior_ab(agent, env_id, env_kwargs, protocol, truths=truths, n_truths=n_truths,
                              repetitions=repetitions, seed=seed)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="random", help="agent name or path (default: random feedback)")
    parser.add_argument("--env", default="MZ-v2", choices=["MZ-v0", "MZ-v1", "MZ-v2"])
    parser.add_argument("--env-kwargs", default="{}", help='extra env kwargs as JSON, e.g. \'{"particles": "grid"}\'')
    parser.add_argument("--protocol", default="core", choices=sorted(PROTOCOLS))
    parser.add_argument("--own-truths", type=NON_NEGATIVE_INT, default=None, metavar="SEED",
                        help="truths uniform in the core box drawn from this seed instead of the protocol's")
    parser.add_argument("--n-truths", type=POSITIVE_INT, default=None, help="use only the first truths")
    parser.add_argument("--repetitions", type=POSITIVE_INT, default=30)
    parser.add_argument("--seed", type=EVALUATION_SEED_ARG, default=EVALUATION_SEED,
                        help=f"first evaluation seed (>= {EVALUATION_SEED})")
    parser.add_argument("--card", action="store_true", help="every row of MZ-v2's version-history table")
    args = parser.parse_args(argv)
    print("| filter, truths (runs) | env | exact posterior | exact - env | Holevo env / exact | apart > 1e-3 rad |")
    print("|---|---|---|---|---|---|")
    jobs = ([(env_id, kwargs, label, own, reps, seed) for own, reps, seed in CARD_TRUTHS
             for env_id, kwargs, label in CARD_ROWS]
            if args.card else [(args.env, parse_env_kwargs(args.env_kwargs), args.env, args.own_truths,
                                args.repetitions, args.seed)])
    for env_id, kwargs, label, own, reps, seed in jobs:
        result = run(args.agent, env_id, kwargs, args.protocol, own, args.n_truths, reps, seed)
        truths = args.protocol if own is None else f"own truths {own}"
        print(format_rows(f"{label}, {truths}", result), flush=True)


if __name__ == "__main__":
    sys.exit(run_command(main))
