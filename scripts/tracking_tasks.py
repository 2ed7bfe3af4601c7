"""The agents on the tracking tasks (docs/design.md §18): docs/tracking.md, its figure and results.

    python scripts/tracking_tasks.py --overwrite                       # the whole run (tens of minutes)
    python scripts/tracking_tasks.py --results docs/tracking.json --overwrite   # the page from saved results
    python scripts/tracking_tasks.py --quick --out-dir /tmp/tt          # a small run, seconds
    python scripts/tracking_tasks.py --sweep FourArmTrack-v0:0.005,0.02 --overwrite   # and the best agent at drifts

Runs ``baselines``' agents that read the belief and the shipped ``cem`` and ``ppo`` (``--agents``) on every
tracking task with the tracking filter at the protocol's seed (``--seed``, ``EVALUATION_SEED``) and at a check
seed (``--check-seed``), the best of them with the static filter (``filter_drift=0``) beside it, and, for
``--sweep TASK:DRIFT,...``, the best agent at those drifts with both filters. Writes ``tracking.md``,
``tracking.json`` and ``figures/tracking.png`` under ``--out-dir`` (docs/), all three or none, none replaced
without ``--overwrite`` (checked before the run).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from baselines.registry import resolve_agent
from interferometer_gym.analysis.cli import (
    POSITIVE_INT,
    add_page_set_arguments,
    add_seed_arguments,
    page_set_paths,
    run_command,
    write_page_set,
)
from interferometer_gym.analysis.tracking_tasks import TASK_IDS, drift_sweep, evaluate_tasks, figure, page_body
from interferometer_gym.evaluation.tracking import TRACKING_EPISODES
from interferometer_gym.families import tracking_task
from interferometer_gym.files import page_text
from interferometer_gym.loading import read_json
from interferometer_gym.validation import check_float

COMMAND = "scripts/tracking_tasks.py"
#: The rows: the agents that read the belief (random reads nothing: the floor of the table) and the trained agents
#: shipped for the tracking tasks (``baselines/pretrained``).
AGENTS = ("random", "fisher_greedy", "bayes_risk", "info_gain", "cem", "ppo")


def sweep_arg(text: str) -> tuple[str, list[float]]:
    """``TASK:DRIFT,DRIFT,...`` as ``(task id, drifts)``."""
    task, _, drifts = text.partition(":")
    if tracking_task(task) is None or not drifts:
        raise argparse.ArgumentTypeError(f"--sweep takes TASK:DRIFT,DRIFT,... with TASK one of {list(TASK_IDS)}; "
                                         f"got {text!r}")
    try:
        return task, [check_float("drift", float(d), low=0.0, low_open=True) for d in drifts.split(",")]
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"--sweep {text!r}: {err}") from None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=POSITIVE_INT, default=TRACKING_EPISODES,
                        help="episodes per agent and task (%(default)s)")
    parser.add_argument("--agents", nargs="+", choices=AGENTS, default=list(AGENTS), help="the agents (all)")
    add_seed_arguments(parser)
    parser.add_argument("--sweep", type=sweep_arg, action="append", default=[],
                        help="TASK:DRIFT,...: the best agent at these drifts too (repeatable)")
    add_page_set_arguments(parser, Path(__file__).resolve().parents[1] / "docs",
                           "a small run (two episodes, 20 probes after the burn-in)")
    args = parser.parse_args()
    paths = page_set_paths(args, ["tracking.md", "tracking.json", "figures/tracking.png"])
    if args.results:
        saved = read_json(args.results, "tracking tasks results")
    else:
        episodes = 2 if args.quick else args.episodes
        # a quick run keeps each task's burn-in and counts 20 probes after it
        n_probes = max(tracking_task(t).burn_in for t in TASK_IDS) + 20 if args.quick else None
        saved = {"results": evaluate_tasks(resolve_agent, args.agents, episodes, args.seed, n_probes=n_probes),
                 "check": evaluate_tasks(resolve_agent, args.agents, episodes, args.check_seed, n_probes=n_probes)}
        best = {task: entry["best"] for task, entry in saved["results"].items()}
        saved["sweeps"] = {task: drift_sweep(resolve_agent, best[task], task, drifts, episodes, args.seed, n_probes)
                           for task, drifts in args.sweep}
    text = page_text("Tracking tasks: drifting phases against the posterior Cramer-Rao bound", page_body(saved),
                     COMMAND, "Results in `tracking.json` (`--results` rewrites the page from them).")
    write_page_set(paths, args.overwrite, text, saved, figure(saved["results"]))


if __name__ == "__main__":
    sys.exit(run_command(main))
