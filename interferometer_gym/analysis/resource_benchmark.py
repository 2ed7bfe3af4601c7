"""The resource tasks' speed (docs/design.md §17), measured inside ``scripts/benchmark.py``'s runs.

Side by side in one run: the native vector env step (``gymnasium.make_vec``, 64 envs, the default kwargs and
autoreset, every env fed the same seeded random actions) of ``MZ-v1``, ``MultiPassMZ-v0`` and ``Ramsey-v0``,
passes interleaved; and the greedy Bayes-risk agent's decision (``predict`` on a single env, over whole episodes).
The agent comes from a factory ``factory(name, env, seed)`` (``baselines.make_agent``), so
the package never imports ``baselines``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["RESOURCE_ENVS", "RESOURCE_TARGETS", "derive_resource", "resource_rates"]

#: The envs whose vector step is compared (MZ-v1 the reference).
RESOURCE_ENVS = ("MZ-v1", "MultiPassMZ-v0", "Ramsey-v0")
#: The targets: a resource env's vector step costs at most twice MZ-v1's (its rate at least half), a Bayes-risk
#: decision at most 1 ms (at least 1000 per second).
RESOURCE_TARGETS = [
    ("vs_resource/MultiPassMZ-v0", "MultiPassMZ-v0 / MZ-v1 vector env-steps/s (64 envs)", 0.5),
    ("vs_resource/Ramsey-v0", "Ramsey-v0 / MZ-v1 vector env-steps/s (64 envs)", 0.5),
    ("decision/MultiPassMZ-v0", "Bayes-risk decisions/s, MultiPassMZ-v0", 1000.0),
    ("decision/Ramsey-v0", "Bayes-risk decisions/s, Ramsey-v0", 1000.0),
]


def _vector_seconds(env: Any, actions: np.ndarray) -> float:
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return (time.perf_counter() - start) / len(actions)


def _decision_rate(factory: Callable[[str, Any, int], Any], env_id: str, episodes: int, seed: int) -> float:
    env = gym.make(env_id)
    agent = factory("bayes_risk", env, 0)
    times = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        while True:
            start = time.perf_counter()
            action, _ = agent.predict(obs)
            times.append(time.perf_counter() - start)
            obs, _, terminated, _, _ = env.step(action)
            if terminated:
                break
    return 1.0 / float(np.median(times))


def resource_rates(factory: Callable[[str, Any, int], Any], quick: bool, seed: int) -> dict[str, float]:
    """``resource_vector/<id>`` (env-steps per second, median over interleaved passes) and ``decision/<id>``."""
    n_envs, n_steps, passes = 64, 20 if quick else 200, 1 if quick else 5
    envs = {env_id: gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point")
            for env_id in RESOURCE_ENVS}
    rng = np.random.default_rng(seed)
    seconds: dict[str, list[float]] = {env_id: [] for env_id in RESOURCE_ENVS}
    for _ in range(passes):
        for env_id, env in envs.items():
            actions = rng.uniform(-1, 1, (n_steps + 3, n_envs, env.single_action_space.shape[0])).astype(np.float32)
            env.reset(seed=seed)
            _vector_seconds(env, actions[:3])  # warm-up (compilation, caches)
            seconds[env_id].append(_vector_seconds(env, actions[3:]))
    out = {f"resource_vector/{env_id}": n_envs / float(np.median(s)) for env_id, s in seconds.items()}
    for env_id in RESOURCE_ENVS[1:]:
        out[f"decision/{env_id}"] = _decision_rate(factory, env_id, 1 if quick else 4, seed)
    return out


def derive_resource(run: dict[str, float]) -> dict[str, float]:
    """The ratios of one run: each resource env's vector rate over MZ-v1's (measured side by side)."""
    return {f"vs_resource/{env_id}": run[f"resource_vector/{env_id}"] / run["resource_vector/MZ-v1"]
            for env_id in RESOURCE_ENVS[1:] if f"resource_vector/{env_id}" in run}
