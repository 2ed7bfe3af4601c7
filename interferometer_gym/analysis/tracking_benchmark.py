"""The tracking tasks' step cost (docs/design.md §18), measured inside ``scripts/benchmark.py``'s runs.

Side by side in one run, passes interleaved: the native vector env step (``gymnasium.make_vec``, 64 envs, the
default kwargs, every env fed the same seeded random actions) of each tracking task and of the same task with
``drift=0`` (the static step: a truth that stands still, a filter that does not diffuse). The target: tracking
costs at most 1.2 x a static step, i.e. its rate is at least ``1 / 1.2`` of the static one.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from ..families import TRACKING_TASKS

__all__ = ["TRACKING_TARGETS", "derive_tracking", "tracking_rates"]

#: The tracking ids whose step is measured against their static step.
TRACKING_IDS = tuple(task.env_id for task in TRACKING_TASKS.values())
#: The targets: a tracking step costs at most 1.2 x the static step.
TRACKING_TARGETS = [(f"vs_static/{env_id}", f"{env_id} / its drift=0 vector env-steps/s (64 envs)", 1 / 1.2)
                    for env_id in TRACKING_IDS]


def _seconds(env: Any, actions: np.ndarray) -> float:
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return (time.perf_counter() - start) / len(actions)


def tracking_rates(quick: bool, seed: int) -> dict[str, float]:
    """``tracking_vector/<id>`` and ``static_vector/<id>`` (env-steps per second, median over interleaved passes)."""
    n_envs, n_steps, passes = 64, 20 if quick else 200, 1 if quick else 5
    envs = {(kind, env_id): gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
                                         **({} if kind == "tracking" else {"drift": 0.0}))
            for env_id in TRACKING_IDS for kind in ("tracking", "static")}
    seconds: dict[tuple[str, str], list[float]] = {key: [] for key in envs}
    rng = np.random.default_rng(seed)
    for _ in range(passes):
        for env_id in TRACKING_IDS:
            k = envs["tracking", env_id].single_action_space.shape[0]
            actions = rng.uniform(-1, 1, (n_steps + 3, n_envs, k)).astype(np.float32)
            for kind in ("tracking", "static"):  # the same actions, one after the other
                env = envs[kind, env_id]
                env.reset(seed=seed)
                _seconds(env, actions[:3])  # warm-up (compilation, caches)
                seconds[kind, env_id].append(_seconds(env, actions[3:]))
    return {f"{kind}_vector/{env_id}": n_envs / float(np.median(s)) for (kind, env_id), s in seconds.items()}


def derive_tracking(run: dict[str, float]) -> dict[str, float]:
    """The ratios of one run: each tracking task's vector rate over its static rate (measured side by side)."""
    return {f"vs_static/{env_id}": run[f"tracking_vector/{env_id}"] / run[f"static_vector/{env_id}"]
            for env_id in TRACKING_IDS if f"tracking_vector/{env_id}" in run}
