"""Compare trained agents on validation episodes from the training range (never the evaluation seeds).

    python scripts/validate_agents.py FourArm-v0 runs/ppo-*/agent.npz
    python scripts/validate_agents.py MZ-v0 --phase-range full runs/cem-MZ-*/agent.npz
    python scripts/validate_agents.py FourArm-v0 runs/ppo-*/agent.npz --mean-action --report-core \\
        --report-own 777:4000000 --report-own 778:5000000     # after the choice: the official and own truths

Every agent plays the same episodes: ``--truths`` truths uniform in the ``core`` box (the estimation
box shrunk by 0.3 rad; generator seed ``--truth-seed``), ``--repetitions`` each, episode seeds from
``--seed`` (below 10**6, the evaluation seeds' floor). Prints the strict mean Qloss / bound at N = 10,
30 and the last N. This is how the shipped agent is chosen among several training runs.

``--mean-action`` also scores each stochastic agent (PPO) with its mean action. The report options score
the same agents on held-out episodes, for reporting a choice already made, never for making it:
``--report-core`` on the official ``core`` protocol (its truths and seeds), ``--report-own T:S`` on 100
truths ``draw_truths(family, 100, seed=T)`` x 10 repetitions from evaluation seed ``S``. Each line then
also gives the standard error (truths fixed, the leaderboard's) and the median at the last N.
"""

from __future__ import annotations

import argparse
import json
import sys

import gymnasium as gym
import numpy as np

import interferometer_gym  # registers the ids
from baselines import Agent, load_agent, make_agent
from baselines.agents import env_metadata, variant_kwargs
from interferometer_gym.analysis import cli
from interferometer_gym.analysis.cli import NON_NEGATIVE_INT, POSITIVE_INT, run_command
from interferometer_gym.evaluation import (
    CORE_MARGIN,
    EVALUATION_SEED,
    PROTOCOLS,
    draw_truths,
    protocol_truths,
    rollout_qloss,
    summarise_curves,
)
from interferometer_gym.families import family_spec

#: ``--report-own``: truths and repetitions of each own-truth set.
OWN_TRUTHS, OWN_REPETITIONS = 100, 10


def own_set(text: str) -> tuple[int, int]:
    """``T:S`` -> (truth seed T >= 0, evaluation seed S >= 10**6)."""
    try:
        truth_seed, seed = (int(part) for part in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected TRUTH_SEED:EVALUATION_SEED, got {text!r}") from None
    if truth_seed < 0 or seed < EVALUATION_SEED:
        raise argparse.ArgumentTypeError(f"need a truth seed >= 0 and an evaluation seed >= {EVALUATION_SEED}, "
                                         f"got {text!r}")
    return truth_seed, seed


def load(path: str, env_id: str, phase_range: str | None) -> Agent:
    """A saved agent, or ``random``: random feedback (seed 0) with the env's variant in its metadata."""
    if path != "random":
        return load_agent(path)
    env = gym.make(env_id, **({} if phase_range is None else {"phase_range": phase_range}))
    agent = make_agent("random", env, seed=0)
    agent.metadata = {**env_metadata(env), **agent.metadata}
    return agent


def main(argv: list[str] | None = None) -> dict[str, list[float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env", choices=interferometer_gym.VERSIONED_ENV_IDS, metavar="env",
                        help=f"env id, one of {', '.join(interferometer_gym.VERSIONED_ENV_IDS)}")
    parser.add_argument("agents", nargs="+", help="saved agents (agent.npz), or 'random' (random feedback, seed 0)")
    parser.add_argument("--phase-range", default=None, choices=["full", "half"], help="MZ only")
    parser.add_argument("--truths", type=POSITIVE_INT, default=300)
    parser.add_argument("--repetitions", type=POSITIVE_INT, default=10)
    parser.add_argument("--truth-seed", type=NON_NEGATIVE_INT, default=123)
    parser.add_argument("--seed", type=NON_NEGATIVE_INT, default=900_000)
    parser.add_argument("--mean-action", action="store_true", help="also score stochastic agents' mean action")
    parser.add_argument("--report-core", action="store_true", help="also score on the official core protocol")
    parser.add_argument("--report-own", type=own_set, action="append", default=[], metavar="T:S",
                        help="also score on 100 own truths (seed T) x 10 repetitions from evaluation seed S")
    args = parser.parse_args(argv)
    cli.variant_kwargs(args.env, phase_range=args.phase_range)  # refuses a phase range the env does not have
    if args.seed + args.truths * args.repetitions > EVALUATION_SEED:
        parser.error(f"validation episode seeds must stay below {EVALUATION_SEED} (the evaluation seeds)")
    metadata = {path: load(path, args.env, args.phase_range).metadata for path in args.agents}  # all, before any run
    for path, meta in metadata.items():
        missing = [key for key in ("env_id", "family", "phase_range", "n_probes") if key not in meta]
        if missing:
            parser.error(f"{path}: its metadata lacks {missing} (the agents baselines saves record them)")
        if meta["env_id"] != args.env or args.phase_range not in (None, meta["phase_range"]):
            parser.error(f"{path} was made for {meta['env_id']} (phase range {meta['phase_range']!r})")
    results = {}
    for path, meta in metadata.items():
        family = family_spec(meta["family"]).at(meta["phase_range"])
        sets = {"validation": (draw_truths(family, args.truths, seed=args.truth_seed, margin=CORE_MARGIN),
                               args.repetitions, args.seed)}
        if args.report_core:
            sets["core"] = (protocol_truths(args.env, "core", meta["phase_range"]),
                            PROTOCOLS["core"]["repetitions"], EVALUATION_SEED)
        for truth_seed, seed in args.report_own:
            sets[f"own {truth_seed}"] = (draw_truths(family, OWN_TRUTHS, seed=truth_seed), OWN_REPETITIONS, seed)
        modes = [("", None)] + ([(" (mean action)", False)] if args.mean_action and meta.get("stochastic") else [])
        for suffix, stochastic in modes:
            for name, (truths, repetitions, seed) in sets.items():
                agent = load(path, args.env, args.phase_range)  # a fresh generator per set: lines reproducible alone
                if stochastic is not None:
                    agent.stochastic = stochastic
                qloss = rollout_qloss(agent, args.env, variant_kwargs(meta), truths, repetitions, seed=seed,
                                      n_probes=int(meta["n_probes"]))
                curves = summarise_curves(qloss, family.bound)
                strict = curves["strict_mean_over_bound"]
                picks = sorted({i for i in (9, 29) if i < strict.size} | {strict.size - 1})
                key = path + suffix + ("" if name == "validation" else f" @ {name}")
                results[key] = [round(float(strict[i]), 3) for i in picks]
                extra = "" if len(sets) == 1 and not suffix else (
                    f" (± {curves['strict_mean_over_bound_se'][-1]:.3f}, median "
                    f"{np.median(qloss[..., -1]) / family.bound * strict.size:.2f})")
                print(f"{key}: strict mean / bound at N = {[i + 1 for i in picks]}: {results[key]}{extra}", flush=True)
    return results


if __name__ == "__main__":
    sys.exit(run_command(lambda: print(json.dumps(main(), indent=2))))
