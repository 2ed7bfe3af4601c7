"""Write the env card pages ``docs/envs/<id>.md`` from the env classes' docstrings.

Usage: ``python scripts/make_env_docs.py`` (``--check`` exits 1 when a page is out of date). A card
holds nothing but what the code says, so a card that differs from its docstring is replaced.
"""

from __future__ import annotations

import argparse
import inspect
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import interferometer_gym
from interferometer_gym.envs.base import vector_section
from interferometer_gym.files import page_text, write_page
from interferometer_gym.physics import MachZehnder

DOCS = Path(__file__).resolve().parents[1] / "docs" / "envs"
COMMAND = "scripts/make_env_docs.py"
NOTE = ("It is made from the env class docstring and the vector env section "
        "(`interferometer_gym.envs.base.vector_section`): edit those, not this page.")
#: The env ids with a card (every version), and the kwargs of the env its header describes (the presets: none).
EXAMPLE_MODEL = {"model": MachZehnder(), "low": 0.0, "high": np.pi}
CARDS = {**{env_id: {} for env_id in interferometer_gym.VERSIONED_ENV_IDS},
         **{env_id: EXAMPLE_MODEL for env_id in interferometer_gym.GENERAL_ENV_IDS},
         **{env_id: {} for env_id in interferometer_gym.RESOURCE_ENV_IDS},
         **{env_id: {} for env_id in interferometer_gym.TRACKING_ENV_IDS}}


def _bound_row(env) -> str:
    """The card header's row of the bound: per probe (``Tr F_Q^-1``), or a resource env's limits at its budget."""
    if env_id_of(env) in interferometer_gym.RESOURCE_ENV_IDS:
        budget = env.engine.budget
        limits = env.limits(budget)
        return (f"| RMSE limits at the default budget {budget:g} | Heisenberg pi/N {limits['heisenberg']:.4g}, "
                f"SQL {limits['sql']:.4g}, best Fisher rate {limits['fisher_rate']:.4g} |\n")
    return f"| Bound per probe (Tr F_Q^-1) | {env.bound:g} |\n"


def env_id_of(env) -> str:
    return env.spec.id if env.spec is not None else ""


def env_card(env_id: str, kwargs: dict) -> str:
    """The Markdown env card of a registered id (below its title): its class docstring and the vector env's section."""
    spec = gym.spec(env_id)
    module_name, class_name = spec.entry_point.split(":")
    cls = getattr(__import__(module_name, fromlist=[class_name]), class_name)
    body = inspect.cleandoc(cls.__doc__ or "")
    env = gym.make(env_id, **kwargs)
    example = f"The spaces and bound above are those of the example `{kwargs}`.\n\n" if kwargs else ""
    header = (
        f"`gymnasium.make(\"interferometer_gym:{env_id}\")` -> `{module_name}.{class_name}`; native vector env: "
        f"`gymnasium.make_vec(\"interferometer_gym:{env_id}\", num_envs=n, "
        "vectorization_mode=\"vector_entry_point\")`.\n\n"
        f"| | |\n|---|---|\n"
        f"| Observation space{'' if env_id in interferometer_gym.RESOURCE_ENV_IDS else ' (both layouts)'} "
        f"| `Box({env.observation_space.dtype}, shape {env.observation_space.shape})` |\n"
        f"| Action space | `{env.action_space}` |\n"
        f"{_bound_row(env.unwrapped)}\n"
        f"{example}"
    )
    env.close()
    return header + body.strip() + "\n\n" + vector_section(cls) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--check", action="store_true", help="only check that the pages are up to date")
    args = parser.parse_args()
    DOCS.mkdir(parents=True, exist_ok=True)
    stale = []
    for env_id, kwargs in CARDS.items():
        path = DOCS / f"{env_id}.md"
        card = env_card(env_id, kwargs)
        text = page_text(env_id, card, COMMAND, NOTE)
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(str(path))
        elif not path.exists() or path.read_text() != text:
            # a card holds nothing but what the code says: regenerating it is this command's job
            write_page(path, env_id, card, COMMAND, overwrite=True, note=NOTE)
            print(f"wrote {path}")
    if stale:
        print("out of date (run scripts/make_env_docs.py):", *stale, sep="\n  ")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
