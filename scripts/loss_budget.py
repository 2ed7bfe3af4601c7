"""Where an agent loses to the quantum Cramér-Rao bound: the probes it chose, or the env's filter.

    python scripts/loss_budget.py --agent cem --env FourArm-v0
    python scripts/loss_budget.py --agent random --n-truths 20 --repetitions 5 --out budget.json
    python scripts/loss_budget.py --page docs/loss-budget.md --out docs/loss-budget.json --overwrite  # page, results
    python scripts/loss_budget.py --page docs/loss-budget.md --results docs/loss-budget.json --overwrite  # from them

The agent plays the protocol's episodes (the evaluator's truths and seeds). At N = 10, 30 and 100 the
script reports, each over the bound: the env filter's strict mean Qloss, a large reference filter's on
the same controls and outcomes, that filter's Tr Cov, and the information bound of the probes chosen
(``interferometer_gym.analysis.loss_budget`` says what each means). The device must have a known
model (``--device ideal``). ``--page`` runs every agent of the page (``PAGE_ENTRIES``: the ``-v0`` and ``-v1``
ids) and adds, per section, the filter's health at the last N. Existing ``--out`` and ``--page`` files are
kept unless ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import interferometer_gym
from baselines.registry import resolve_agent
from interferometer_gym.analysis.cli import (
    EVALUATION_SEED_ARG,
    POSITIVE_INT,
    parse_env_kwargs,
    run_command,
    variant_kwargs,
)
from interferometer_gym.analysis.loss_budget import (
    REFERENCE_PARTICLES,
    format_table,
    loss_budget,
    page_command,
    page_results,
    page_results_json,
    read_page_results,
    write_loss_budget_page,
)
from interferometer_gym.evaluation import EVALUATION_SEED, PROTOCOLS
from interferometer_gym.files import all_or_none, check_output, write_text


def main(argv: list[str] | None = None) -> dict[str, Any] | list[tuple[str, dict[str, Any]]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="cem",
                        help="agent name (random, zero, fisher-greedy, bayes-risk, info-gain, cem, ppo) or path")
    parser.add_argument("--env", default="FourArm-v0", choices=sorted(interferometer_gym.VERSIONED_ENV_IDS))
    parser.add_argument("--update", default="likelihood", help="update variant of the env")
    parser.add_argument("--device", default="ideal", help="device (must be 'ideal': the model is needed)")
    parser.add_argument("--phase-range", default=None, choices=["half", "full"], help="MZ-v0 only")
    parser.add_argument("--env-kwargs", default="{}", help='extra env kwargs as JSON, e.g. \'{"n_particles": 2000}\'')
    parser.add_argument("--protocol", default="core", choices=sorted(PROTOCOLS))
    parser.add_argument("--n-truths", type=POSITIVE_INT, default=None, help="use only the first truths")
    parser.add_argument("--repetitions", type=POSITIVE_INT, default=None, help="fewer repetitions")
    parser.add_argument("--reference-particles", type=POSITIVE_INT, default=REFERENCE_PARTICLES)
    parser.add_argument("--seed", type=EVALUATION_SEED_ARG, default=EVALUATION_SEED,
                        help=f"first evaluation seed (>= {EVALUATION_SEED})")
    parser.add_argument("--out", default=None, help="write the result as JSON here (with --page: the list of results)")
    parser.add_argument("--page", default=None, help="write the docs page (every PAGE_ENTRIES agent) here")
    parser.add_argument("--results", default=None,
                        help="with --page: write the page from this file (the --out of a --page run), running nothing")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out or --page file")
    args = parser.parse_args(argv)
    env_kwargs = parse_env_kwargs(args.env_kwargs)
    sizes = {"n_truths": args.n_truths, "repetitions": args.repetitions,
             "reference_particles": args.reference_particles, "seed": args.seed}
    for path in (args.out, args.page):  # before the run, not after it
        if path is not None:
            check_output(path, args.overwrite)
    if args.results is not None and (args.page is None or args.out is not None):
        raise ValueError("--results writes a --page from saved results: give --page and no --out")
    if args.page is not None:
        if args.results is not None:
            results = read_page_results(args.results)
        else:
            results = page_results(resolve_agent, env_kwargs, args.protocol, **sizes)
        saved = args.out if args.results is None else args.results
        with all_or_none():  # the page and the results it is made from land together, or neither does
            write_loss_budget_page(args.page, results, page_command(args.page, results, saved),
                                   overwrite=args.overwrite)
            if args.out is not None:
                write_text(args.out, page_results_json(results), args.overwrite)
        print(f"wrote {args.page}" + (f" and {args.out}" if args.out is not None else ""))
        return results
    variant = variant_kwargs(args.env, args.update, args.device, args.phase_range)
    agent = resolve_agent(args.agent, args.env, variant, env_kwargs)
    result = loss_budget(agent, args.env, variant, env_kwargs, args.protocol, **sizes)
    print(f"{args.agent} on {args.env} {variant}, {result['n_truths']} truths x {result['repetitions']} "
          f"repetitions, reference {args.reference_particles} particles ({result['wall_time_s']:.0f} s)")
    print(format_table(result))
    if args.out is not None:
        write_text(args.out, json.dumps(result, indent=2) + "\n", args.overwrite)
        print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    sys.exit(run_command(main))
