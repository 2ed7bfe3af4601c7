"""Evaluate every shipped agent and baseline on every leaderboard variant, then rebuild the leaderboard.

Usage: ``python scripts/make_results.py [--overwrite] [--only SUBSTRING] [--protocol core]``.
Writes ``results/<env>_<variant>_<agent>_<protocol>.json`` with the full protocol (the same code path
as ``scripts/evaluate.py``) and then runs ``scripts/leaderboard.py``. Existing results files are kept
(so the driver can be rerun to fill in agents that became available) unless ``--overwrite`` or the
agent's metadata or the variant's description changed (a retrained agent, a new learned model). An agent
that ``baselines`` cannot provide for a variant (not trained yet, or not applicable, e.g.
Fisher-greedy without a Fisher information) is listed as unavailable with the reason, and skipped.
A stale entry is re-evaluated at the sizes its file recorded, so an entry deliberately run reduced (a slow
agent at fewer repetitions, marked "(reduced)" on the leaderboard) stays so; ``--overwrite`` runs the full
protocol.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import evaluate as evaluate_cli  # scripts/evaluate.py, the one evaluation command line
import leaderboard

from interferometer_gym.evaluation import (
    PROTOCOLS,
    VARIANT_FIELDS,
    describe_variant,
    evaluate,
    jsonable,
    load_results,
    save_results,
)

#: The leaderboard variants: (env id, variant kwargs as passed to the env and to load_agent).
VARIANTS = [
    ("FourArm-v0", {"update": "likelihood", "device": "ideal"}),
    ("FourArm-v0", {"update": "learned", "device": "ideal"}),
    ("FourArm-v0", {"update": "learned", "device": "imperfect"}),  # the paper's "experiment": NN update on a chip
    ("FourArm-v0", {"update": "likelihood", "device": "imperfect"}),  # the ideal model, mismatched to the chip
    ("MZ-v0", {"update": "likelihood", "device": "ideal", "phase_range": "full"}),
    ("MZ-v0", {"update": "likelihood", "device": "ideal", "phase_range": "half"}),
]
#: Agent names resolved by scripts/evaluate.py (simple baselines and shipped trained agents).
AGENTS = ["random", "zero", "fisher-greedy", "cem", "ppo"]


def is_stale(path: Path, agent: object, env_id: str, variant: dict) -> bool:
    """Whether a results file is invalid, or was made with another agent (metadata) or build of the variant."""
    try:
        results = load_results(path)
    except ValueError as err:
        print(f"re-evaluate: {err}")
        return True
    described = describe_variant(env_id, variant)
    return (results["agent"]["metadata"] != jsonable(getattr(agent, "metadata", None) or {})
            or any(results["variant"][k] != described[k] for k in VARIANT_FIELDS))


def recorded_sizes(path: Path) -> dict[str, int]:
    """``n_truths``, ``repetitions``, ``n_probes`` of a results file of any schema version ({} if unreadable)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    if not isinstance(data, dict):
        return {}
    return {k: data[k] for k in ("n_truths", "repetitions", "n_probes") if isinstance(data.get(k), int)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", default="core", choices=sorted(PROTOCOLS))
    parser.add_argument("--only", default=None, help="run only entries whose results file name contains this")
    parser.add_argument("--overwrite", action="store_true",
                        help="re-run entries whose results file exists, with the full protocol")
    parser.add_argument("--results", type=Path, default=Path("results"))
    args = parser.parse_args(argv)

    unavailable, written = [], []
    for env_id, entry in VARIANTS:
        for name in AGENTS:
            cli_args = evaluate_cli.parse_args(["--agent", name, "--env", env_id, "--protocol", args.protocol,
                                                "--update", entry["update"], "--device", entry["device"]]
                                               + (["--phase-range", entry["phase_range"]]
                                                  if "phase_range" in entry else []))
            variant = evaluate_cli.variant_kwargs(cli_args)
            out = args.results / evaluate_cli.default_out(cli_args, variant, name).name
            if args.only and args.only not in out.name:
                continue
            try:
                agent = evaluate_cli.resolve_agent(name, env_id, variant, {}, agent_seed=0)
            except (KeyError, ValueError, TypeError, FileNotFoundError, NotImplementedError) as err:
                unavailable.append(f"{out.name}: {type(err).__name__}: {err}")
                print(f"unavailable {out.name}: {err}")
                continue
            # a retrained agent or a changed variant (e.g. a new learned model) is evaluated again
            if out.exists() and not args.overwrite and not is_stale(out, agent, env_id, variant):
                print(f"keep {out}")
                continue
            sizes = {} if args.overwrite else recorded_sizes(out)  # a reduced entry stays reduced
            start = time.perf_counter()
            results = evaluate(agent, env_id, variant, args.protocol, agent_name=name, progress=sys.stderr.isatty(),
                               **sizes)
            save_results(results, out, overwrite=True)
            evaluate_cli.print_table(results)
            print(f"wrote {out} ({time.perf_counter() - start:.0f} s)\n")
            written.append(out)

    leaderboard.main(["--results", str(args.results)])
    print(f"{len(written)} results written; {len(unavailable)} unavailable:")
    for line in unavailable:
        print("  " + line)


if __name__ == "__main__":
    main()
