"""How well each ``reward=`` mode's episode return tells two policies apart.

The analysis behind ``scripts/reward_separation.py`` and its generated page ``docs/reward-separation.md``
(:data:`PAGE_ENVS`), which ``docs/rl-libraries.md`` cites for its choice of reward. Both policies play the
same episodes (the same truths, uniform in the ``core`` box, and the same episode seeds) once per reward
mode; the separation is the difference of their mean returns in units of its standard error,
``(mean_a - mean_b) / sqrt(se_a^2 + se_b^2)``. A return that separates a good policy from random feedback
by many standard errors over a few hundred episodes is a learning signal an RL library can climb; one that
does not is mostly noise from the truth and the prior.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..envs.engine import REWARDS
from ..evaluation import REWARD_KEY, Policy, draw_truths, rollout_info
from ..families import EVALUATION_SEED, Family
from ..files import write_page
from ..validation import check_choice, check_positive_int

__all__ = ["PAGE_ENVS", "STATIC_REWARDS", "episode_returns", "format_table", "page_body", "reward_separation",
           "write_separation_page"]

#: The rewards compared by default: the drops of a measure of the belief; the per-probe tracking loss
#: (``"tracking"``) is the drifting tasks' (docs/design.md §18), where a truth that stands still has no use for it.
STATIC_REWARDS = tuple(sorted(name for name, reward in REWARDS.items() if not reward.per_probe))
#: The envs of the generated page: the frozen paper env and the id to benchmark on (the same shipped agents).
PAGE_ENVS = ("FourArm-v0", "FourArm-v1")
PAGE_TITLE = "Reward separation: which return tells a good policy from random feedback"
PAGE_INTRO = """The shipped CEM agent and random feedback play the same {n_episodes} episodes per truth seed
(truths uniform in the `core` box, `draw_truths(family, {n_episodes}, seed=s)` for each truth seed `s`;
episode seeds from {seed}; {n_probes} probes) once with each `reward=` mode. Each row gives both mean
returns ± their standard errors and the separation: the difference of the mean returns in units of its
standard error, `(mean_a - mean_b) / sqrt(se_a^2 + se_b^2)`. A return that separates the two by many
standard errors is a learning signal an RL library can climb; `log_qloss` and `log_posterior_mse` read
the true phase (simulation only). On `-v1` the agent is the same v0-trained CEM (an agent of one version
acts on every other, docs/design.md §6.2); only the env's filter differs. Why the recommended reward is
`log_trace`: [Use your own RL library](rl-libraries.md)."""


def episode_returns(policy: Policy, env_id: str, env_kwargs: dict[str, Any], truths: np.ndarray, seed: int,
                    n_probes: int = 100) -> np.ndarray:
    """The undiscounted return of one episode per truth (episode ``i`` seeded ``seed + i``), shape ``(n,)``."""
    rewards = rollout_info(policy, env_id, env_kwargs, truths, 1, seed, n_probes=n_probes, keys=(REWARD_KEY,))
    return rewards[REWARD_KEY][:, 0].sum(axis=-1)


def reward_separation(policies: dict[str, Policy], env_id: str, family: Family, *,
                      rewards: Sequence[str] = STATIC_REWARDS, truth_seeds: Sequence[int] = (0, 1),
                      n_episodes: int = 300, seed: int = EVALUATION_SEED, n_probes: int = 100,
                      env_kwargs: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """One row per reward mode and truth seed: each policy's mean return and its standard error, and the
    separation of the first policy from the second (see the module docstring).

    ``policies`` holds exactly two policies, the first expected to be the better one. The truths of truth
    seed ``s`` are ``draw_truths(family, n_episodes, seed=s)``.
    """
    if len(policies) != 2:
        raise ValueError(f"reward_separation compares exactly two policies, got {len(policies)}")
    check_positive_int("n_episodes", n_episodes)
    if n_episodes < 2:
        raise ValueError(f"n_episodes must be at least 2 (a standard error needs two returns), got {n_episodes}")
    rows = []
    for reward in rewards:
        check_choice("reward", reward, sorted(REWARDS))
        for truth_seed in truth_seeds:
            truths = draw_truths(family, n_episodes, seed=truth_seed)
            row: dict[str, Any] = {"reward": reward, "truth_seed": int(truth_seed), "n_episodes": n_episodes}
            stats = []
            for name, policy in policies.items():
                returns = episode_returns(policy, env_id, {**(env_kwargs or {}), "reward": reward}, truths, seed,
                                          n_probes)
                mean, se = float(returns.mean()), float(returns.std(ddof=1) / np.sqrt(returns.size))
                row[name] = {"mean": mean, "se": se}
                stats.append((mean, se))
            (mean_a, se_a), (mean_b, se_b) = stats
            row["separation_se"] = (mean_a - mean_b) / float(np.hypot(se_a, se_b))
            rows.append(row)
    return rows


def format_table(rows: list[dict[str, Any]], names: Sequence[str]) -> str:
    """The rows as a markdown table: reward, truth seed, each policy's mean return ± SE, the separation."""
    first, second = names
    lines = [f"| reward | truth seed | {first} return | {second} return | separation (SE) |", "|---|---|---|---|---|"]
    for row in rows:
        a, b = row[first], row[second]
        lines.append(f"| {row['reward']} | {row['truth_seed']} | {a['mean']:.4f} ± {a['se']:.4f} | "
                     f"{b['mean']:.4f} ± {b['se']:.4f} | {row['separation_se']:.1f} |")
    return "\n".join(lines)


def page_body(sections: Sequence[tuple[str, list[dict[str, Any]]]], names: Sequence[str], *, seed: int,
              n_probes: int) -> str:
    """The generated page below its title: the intro, then per env id a :func:`format_table` of its rows."""
    if not sections:
        raise ValueError("the reward-separation page needs at least one env's rows")
    out = [PAGE_INTRO.format(n_episodes=sections[0][1][0]["n_episodes"], seed=seed, n_probes=n_probes)]
    for env_id, rows in sections:
        out += ["", f"## {env_id}", "", format_table(rows, names)]
    return "\n".join(out) + "\n"


def write_separation_page(path: str | Path, sections: Sequence[tuple[str, list[dict[str, Any]]]],
                          names: Sequence[str], command: str, overwrite: bool = False, *, seed: int,
                          n_probes: int) -> str:
    """Write the page of :func:`page_body` to ``path`` (replacing a file only with ``overwrite``); returns it."""
    return write_page(path, PAGE_TITLE, page_body(sections, names, seed=seed, n_probes=n_probes), command, overwrite)
