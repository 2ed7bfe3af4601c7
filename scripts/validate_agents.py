"""Compare trained agents on validation episodes from the training range (never the evaluation seeds).

    python scripts/validate_agents.py FourArm-v0 runs/ppo-*/agent.npz
    python scripts/validate_agents.py MZ-v0 --phase-range full runs/cem-MZ-*/agent.npz

Every agent plays the same episodes: ``--truths`` truths uniform in the ``core`` box (the estimation
box shrunk by 0.3 rad; generator seed ``--truth-seed``), ``--repetitions`` each, episode seeds from
``--seed`` (below 10**6, the evaluation seeds' floor). Prints the strict mean Qloss / bound at N = 10,
30 and the last N. This is how the shipped agent is chosen among several training runs.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from baselines import load_agent
from baselines.agents import variant_kwargs
from baselines.cem import training_truths
from interferometer_gym.analysis.cli import NON_NEGATIVE_INT, POSITIVE_INT, run_command
from interferometer_gym.evaluation import CORE_MARGIN, EVALUATION_SEED, rollout_qloss, summarise_curves
from interferometer_gym.families import family_spec


def main(argv: list[str] | None = None) -> dict[str, list[float]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env", help="env id, e.g. FourArm-v0")
    parser.add_argument("agents", nargs="+", help="saved agents (agent.npz)")
    parser.add_argument("--phase-range", default=None, choices=["full", "half"], help="MZ-v0 only")
    parser.add_argument("--truths", type=POSITIVE_INT, default=300)
    parser.add_argument("--repetitions", type=POSITIVE_INT, default=10)
    parser.add_argument("--truth-seed", type=NON_NEGATIVE_INT, default=123)
    parser.add_argument("--seed", type=NON_NEGATIVE_INT, default=900_000)
    args = parser.parse_args(argv)
    if args.seed + args.truths * args.repetitions > EVALUATION_SEED:
        parser.error(f"validation episode seeds must stay below {EVALUATION_SEED} (the evaluation seeds)")
    results = {}
    for path in args.agents:
        agent = load_agent(path)
        meta = agent.metadata
        if meta["env_id"] != args.env or args.phase_range not in (None, meta["phase_range"]):
            parser.error(f"{path} was made for {meta['env_id']} (phase range {meta['phase_range']!r})")
        family = family_spec(meta["family"]).at(meta["phase_range"])
        truths = training_truths(family, np.random.default_rng(args.truth_seed), args.truths, CORE_MARGIN)
        kwargs = variant_kwargs(meta)
        qloss = rollout_qloss(agent, args.env, kwargs, truths, args.repetitions, seed=args.seed,
                              n_probes=int(meta["n_probes"]))
        strict = summarise_curves(qloss, family.bound)["strict_mean_over_bound"]
        picks = sorted({i for i in (9, 29) if i < strict.size} | {strict.size - 1})
        results[path] = [round(float(strict[i]), 3) for i in picks]
        print(f"{path}: strict mean / bound at N = {[i + 1 for i in picks]}: {results[path]}", flush=True)
    return results


if __name__ == "__main__":
    sys.exit(run_command(lambda: print(json.dumps(main(), indent=2))))
