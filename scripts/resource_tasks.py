"""Every agent on every resource task (docs/design.md §17): the page docs/resource-tasks.md, its figure and results.

    python scripts/resource_tasks.py --overwrite                 # the whole run (minutes)
    python scripts/resource_tasks.py --results docs/resource-tasks.json --overwrite   # the page from saved results
    python scripts/resource_tasks.py --quick --out-dir /tmp/rt   # a small run, a few seconds

Runs the field's agents (the registry's resource agents, ``baselines.resource_agents``) and the shipped learned policies
(``baselines/pretrained/resource/<cem|ppo>-<task>.npz``) on the protocol's tasks at the protocol's seed
(``--seed``, ``EVALUATION_SEED``) and at a check seed of its own (``--check-seed``), then the figure's budgets on
the lossless multi-pass task. Writes ``resource-tasks.md``, ``resource-tasks.json`` and
``figures/resource-heisenberg.png`` under ``--out-dir`` (docs/), all three or none, none replaced without
``--overwrite`` (checked before the run).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from baselines.catalog import RESOURCE, agent_names
from baselines.registry import env_id_of, load_agent, make_agent
from baselines.resource_learning import RESOURCE_PRETRAINED_DIR
from interferometer_gym.analysis.cli import (
    POSITIVE_INT,
    add_page_set_arguments,
    add_seed_arguments,
    page_set_paths,
    run_command,
    write_page_set,
)
from interferometer_gym.analysis.resource_tasks import (
    FIGURE_BUDGETS,
    TASKS,
    evaluate_tasks,
    figure,
    figure_curves,
    page_body,
)
from interferometer_gym.files import page_text
from interferometer_gym.loading import read_json

COMMAND = "scripts/resource_tasks.py"
#: The learned policies: the registry's trained resource agents, each where its policy of the task is shipped.
LEARNED = tuple(agent_names(trained=True, serves=RESOURCE))


def policy_path(name: str, task: str) -> Path:
    """The shipped learned policy ``name`` of ``task``."""
    return RESOURCE_PRETRAINED_DIR / f"{name}-{task}.npz"


def factory(name: str, env, seed: int, task: str):
    """An agent for ``env``: a field's agent by name, or the shipped learned policy of ``task``."""
    if name in LEARNED:
        return load_agent(name, env_id_of(env), task=task)
    return make_agent(name, env, seed)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=POSITIVE_INT, default=500, help="episodes per agent and task (500)")
    parser.add_argument("--figure-episodes", type=POSITIVE_INT, default=200, help="episodes per figure point (200)")
    add_seed_arguments(parser)
    add_page_set_arguments(parser, Path(__file__).resolve().parents[1] / "docs",
                           "a small run (few episodes, small budgets)")
    args = parser.parse_args()
    paths = page_set_paths(args, ["resource-tasks.md", "resource-tasks.json", "figures/resource-heisenberg.png"])
    if args.results:
        saved = read_json(args.results, "resource tasks results")
    else:
        # the field's agents on every task, a learned policy where one is shipped
        simple = agent_names(trained=False, serves=RESOURCE)
        agents = {task: [*simple, *(name for name in LEARNED if policy_path(name, task).exists())]
                  for task in sorted(TASKS)}
        episodes, figure_episodes = (20, 10) if args.quick else (args.episodes, args.figure_episodes)
        budgets = FIGURE_BUDGETS[:3] if args.quick else FIGURE_BUDGETS
        saved = {"learned": list(LEARNED),
                 "results": evaluate_tasks(factory, agents, LEARNED, episodes, args.seed),
                 "check": evaluate_tasks(factory, agents, LEARNED, episodes, args.check_seed),
                 "curves": figure_curves(factory, agents["multipass"], LEARNED, budgets, figure_episodes, args.seed)}
    text = page_text("Resource tasks: multi-pass and Ramsey against the Heisenberg limit", page_body(saved), COMMAND,
                     "Results in `resource-tasks.json` (`--results` rewrites the page from them).")
    write_page_set(paths, args.overwrite, text, saved, figure(saved["curves"]))


if __name__ == "__main__":
    sys.exit(run_command(main))
