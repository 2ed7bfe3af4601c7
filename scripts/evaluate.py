"""Evaluate an agent with the ``core`` or ``paper`` protocol and write a results JSON.

Examples::

    python scripts/evaluate.py --agent random --env FourArm-v0 --out results/fourarm_likelihood_random.json
    python scripts/evaluate.py --agent ppo --env FourArm-v0 --update learned
    python scripts/evaluate.py --agent path/to/agent.zip --env MZ-v0 --phase-range full --protocol paper

``--agent`` is a simple agent built for the env by ``baselines.make_agent`` (random, zero,
fisher-greedy), a shipped trained agent (cem, ppo) or a saved agent's path, both resolved by
``baselines.load_agent``. The agent must have been trained for the env and variant evaluated on, or the
evaluator refuses it. The protocol is documented in docs/protocol.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym

from interferometer_gym.evaluation import (
    DEFAULT_PHASE_RANGE,
    EVALUATION_SEED,
    PROTOCOLS,
    evaluate,
    save_results,
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", required=True, help="agent name (random, zero, fisher-greedy, cem, ppo) or path")
    parser.add_argument("--name", default=None,
                        help="agent name shown on the leaderboard (default: --agent, or its file stem for a path)")
    parser.add_argument("--env", default="FourArm-v0", choices=sorted(DEFAULT_PHASE_RANGE))
    parser.add_argument("--update", default="likelihood", help="update variant (likelihood, learned, frequency, ...)")
    parser.add_argument("--device", default="ideal", help="device name (ideal, imperfect, ...)")
    parser.add_argument("--phase-range", default=None, choices=["half", "full"],
                        help="MZ only: 'full' [0, 2 pi) (the env default) or 'half' [0, pi]")
    parser.add_argument("--env-kwargs", default="{}", help='extra env kwargs as JSON, e.g. \'{"n_particles": 2000}\'')
    parser.add_argument("--protocol", default="core", choices=sorted(PROTOCOLS))
    parser.add_argument("--agent-seed", type=int, default=0, help="seed of a simple agent's own generator")
    parser.add_argument("--seed", type=int, default=EVALUATION_SEED, help=f"first evaluation seed (>= {EVALUATION_SEED})")
    parser.add_argument("--n-truths", type=int, default=None, help="use only the first truths (quick check)")
    parser.add_argument("--repetitions", type=int, default=None, help="fewer repetitions (quick check)")
    parser.add_argument("--n-probes", type=int, default=None, help="fewer probes (quick check)")
    parser.add_argument("--batch-size", type=int, default=500, help="episodes stepped together")
    parser.add_argument("--out", default=None, help="results JSON (default: results/<env>_<variant>_<agent>.json)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing results file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser.parse_args(argv)


def variant_kwargs(args: argparse.Namespace) -> dict:
    """The variant kwargs shared by the env and ``baselines.load_agent``."""
    if args.phase_range is not None and args.env != "MZ-v0":
        raise SystemExit(f"--phase-range applies to MZ-v0 only, not {args.env}")
    variant = {"update": args.update, "device": args.device}
    if args.env == "MZ-v0":
        variant["phase_range"] = args.phase_range or DEFAULT_PHASE_RANGE["MZ-v0"]
    return variant


def resolve_agent(name_or_path: str, env_id: str, variant: dict, env_kwargs: dict, agent_seed: int):
    """A simple agent (random, zero, fisher-greedy) made for the env variant, or a trained/saved one."""
    import baselines  # scripts may import baselines; the library never does
    from baselines.registry import SIMPLE_AGENTS

    simple = name_or_path.replace("-", "_")
    if simple in SIMPLE_AGENTS:
        env = gym.make(env_id, **variant, **env_kwargs)
        return baselines.make_agent(simple, env, seed=agent_seed)
    return baselines.load_agent(name_or_path, env_id=env_id, **variant)


def default_out(args: argparse.Namespace, variant: dict, agent_name: str) -> Path:
    parts = [args.env.removesuffix("-v0"), *variant.values(), Path(agent_name).stem, args.protocol]
    return Path("results") / ("_".join(str(p) for p in parts).lower().replace("-", "") + ".json")


def print_table(results: dict) -> None:
    print(f"{results['agent']['name']} on {results['env']} {results['variant']['update']}/"
          f"{results['variant']['device']}/{results['variant']['phase_range']}, protocol {results['protocol']} "
          f"({results['n_truths']} truths x {results['repetitions']} reps), {results['wall_time_s']:.1f} s")
    print(f"{'N':>5} {'paper/bound':>12} {'strict/bound':>13} {'± SE':>7} {'outliers':>9}")
    for n, row in results["summary"].items():
        print(f"{n:>5} {row['paper_metric_over_bound']:12.3f} {row['strict_mean_over_bound']:13.3f} "
              f"{row['strict_mean_over_bound_se']:7.3f} {row['outlier_rate']:9.3f}")


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    variant = variant_kwargs(args)
    try:
        extra = json.loads(args.env_kwargs)
    except json.JSONDecodeError as err:
        raise SystemExit(f"--env-kwargs is not valid JSON: {err}") from err
    if not isinstance(extra, dict) or set(extra) & set(variant):
        raise SystemExit("--env-kwargs must be a JSON object without update/device/phase_range (use the flags)")
    name = args.name or (Path(args.agent).stem if Path(args.agent).exists() else args.agent)
    out = Path(args.out) if args.out else default_out(args, variant, name)
    if out.exists() and not args.overwrite:
        raise SystemExit(f"{out} exists; pass --overwrite to replace it")

    agent = resolve_agent(args.agent, args.env, variant, extra, args.agent_seed)
    results = evaluate(
        agent, args.env, {**variant, **extra}, args.protocol, agent_name=name, seed=args.seed,
        n_truths=args.n_truths, repetitions=args.repetitions, n_probes=args.n_probes,
        batch_size=args.batch_size, progress=not args.no_progress,
    )
    save_results(results, out, overwrite=args.overwrite)
    print_table(results)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
