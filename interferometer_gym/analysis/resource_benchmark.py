"""The resource tasks' speed (docs/design.md §17), measured inside ``scripts/benchmark.py``'s runs.

Side by side in one run: the native vector env step (``gymnasium.make_vec``, 64 envs, the default kwargs and
autoreset, every env fed the same seeded random actions) of ``MZ-v1``, ``MultiPassMZ-v0`` and ``Ramsey-v0``, and of each
resource env with drift (:data:`DRIFT_KWARGS`, docs/design.md §18, fed its family's actions), passes interleaved; and
the greedy Bayes-risk and information-gain agents' decisions (``predict`` on a single env, over whole episodes).
The agent comes from a factory ``factory(name, env, seed)`` (``baselines.make_agent``), so
the package never imports ``baselines``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["DRIFT_KWARGS", "RESOURCE_ENVS", "RESOURCE_TARGETS", "derive_resource", "resource_rates"]

#: The envs whose vector step is compared (MZ-v1 the reference).
RESOURCE_ENVS = ("MZ-v1", "MultiPassMZ-v0", "Ramsey-v0")
#: The drift each resource env's tracking step is measured at (per unit resource): over the default budget of 1024
#: the walk moves the truth by ``drift sqrt(1024)``, 10 (MultiPassMZ) and 3 (Ramsey) times the Heisenberg limit
#: ``pi / 1024``, so that a static filter loses lock.
DRIFT_KWARGS = {"MultiPassMZ-v0": {"drift": 1e-3}, "Ramsey-v0": {"drift": 3e-4}}
#: The targets: a resource env's vector step costs at most twice MZ-v1's (its rate at least half), a step with drift
#: at most 1.2 times one without (issue 34), a Bayes-risk decision at most 1 ms (at least 1000 per second), and an
#: information-gain decision on MultiPassMZ-v0 too (on Ramsey-v0 its entropy series against a grid costs more).
RESOURCE_TARGETS = [
    ("vs_resource/MultiPassMZ-v0", "MultiPassMZ-v0 / MZ-v1 vector env-steps/s (64 envs)", 0.5),
    ("vs_resource/Ramsey-v0", "Ramsey-v0 / MZ-v1 vector env-steps/s (64 envs)", 0.5),
    *((f"vs_drift/{env_id}", f"{env_id} with drift={kwargs['drift']:g} / without, vector env-steps/s (64 envs)",
       1 / 1.2) for env_id, kwargs in DRIFT_KWARGS.items()),
    ("decision/MultiPassMZ-v0", "Bayes-risk decisions/s, MultiPassMZ-v0", 1000.0),
    ("decision/Ramsey-v0", "Bayes-risk decisions/s, Ramsey-v0", 1000.0),
    ("info_gain_decision/MultiPassMZ-v0", "information-gain decisions/s, MultiPassMZ-v0", 1000.0),
]


def _vector_seconds(env: Any, actions: np.ndarray) -> float:
    start = time.perf_counter()
    for a in actions:
        env.step(a)
    return (time.perf_counter() - start) / len(actions)


def _decision_rate(factory: Callable[[str, Any, int], Any], name: str, env_id: str, episodes: int,
                   seed: int) -> float:
    env = gym.make(env_id)
    agent = factory(name, env, 0)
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
    """``resource_vector/<id>`` (env-steps per second, median over interleaved passes; ``<id>+drift`` with
    :data:`DRIFT_KWARGS`), ``decision/<id>`` (Bayes-risk) and ``info_gain_decision/<id>``."""
    n_envs, n_steps, passes = 64, 20 if quick else 200, 1 if quick else 5
    cases = {**{env_id: (env_id, {}) for env_id in RESOURCE_ENVS},
             **{f"{env_id}+drift": (env_id, kwargs) for env_id, kwargs in DRIFT_KWARGS.items()}}
    envs = {name: gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **kwargs)
            for name, (env_id, kwargs) in cases.items()}
    rng = np.random.default_rng(seed)
    seconds: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(passes):
        actions = {env_id: rng.uniform(-1, 1, (n_steps + 3, n_envs, envs[env_id].single_action_space.shape[0]))
                   .astype(np.float32) for env_id in RESOURCE_ENVS}  # an env with drift gets its family's
        for name, env in envs.items():
            env.reset(seed=seed)
            _vector_seconds(env, actions[cases[name][0]][:3])  # warm-up (compilation, caches)
            seconds[name].append(_vector_seconds(env, actions[cases[name][0]][3:]))
    out = {f"resource_vector/{name}": n_envs / float(np.median(s)) for name, s in seconds.items()}
    for env_id in RESOURCE_ENVS[1:]:
        out[f"decision/{env_id}"] = _decision_rate(factory, "bayes_risk", env_id, 1 if quick else 4, seed)
        out[f"info_gain_decision/{env_id}"] = _decision_rate(factory, "info_gain", env_id, 1 if quick else 4, seed)
    return out


def derive_resource(run: dict[str, float]) -> dict[str, float]:
    """The ratios of one run (measured side by side): each resource env's vector rate over MZ-v1's, and its rate with
    drift over its rate without."""
    return {**{f"vs_resource/{env_id}": run[f"resource_vector/{env_id}"] / run["resource_vector/MZ-v1"]
               for env_id in RESOURCE_ENVS[1:] if f"resource_vector/{env_id}" in run},
            **{f"vs_drift/{env_id}": run[f"resource_vector/{env_id}+drift"] / run[f"resource_vector/{env_id}"]
               for env_id in DRIFT_KWARGS if f"resource_vector/{env_id}+drift" in run}}
