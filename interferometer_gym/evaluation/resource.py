"""Evaluation of an agent on a resource task (docs/design.md §17): the RMSE after the budget is spent.

Episodes run through the public interface only: ``gymnasium.make_vec`` of the native vector env (``NextStep``
autoreset), seeded ``seed + i`` per row as every vector env here is, truths drawn from the prior by a generator of
their own (``EVALUATION_SEED`` upwards, away from training seeds) and given as the ``true_phase`` reset option. Each
row's first episode counts; a row that finishes early plays on until every row has finished one (its later
episodes are not counted). The figure of merit is the field's: ``RMSE x N_total / pi`` (1 at the pi-corrected
Heisenberg limit), with the standard error of the RMSE by the delta method, ``SE(MSE) / (2 RMSE)``, and the Holevo
variance of the errors on a circle.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from ..circular import holevo_variance_of_errors, wrap
from ..families import EVALUATION_SEED
from ..validation import check_int, check_positive_int

__all__ = ["AgentFactory", "evaluate_resource", "resource_truths"]

#: ``factory(env, seed) -> agent``: builds an agent (SB3 ``predict``) for a vector env.
AgentFactory = Callable[[Any, int], Any]


def resource_truths(env: Any, n: int, seed: int) -> np.ndarray:
    """``n`` truths uniform in the env's prior box, shape ``(n, 1)``, from ``np.random.default_rng(seed)``."""
    engine = env.unwrapped.engine
    return np.random.default_rng(seed).uniform(engine.low, engine.high, (n, 1))


def evaluate_resource(factory: AgentFactory, env_id: str, env_kwargs: dict[str, Any] | None = None,
                      n_episodes: int = 200, seed: int = EVALUATION_SEED, batch: int = 50,
                      agent_seed: int = 0) -> dict[str, Any]:
    """Run ``n_episodes`` episodes of ``env_id`` (kwargs ``env_kwargs``) in batches of ``batch`` rows with the agent
    ``factory`` builds for each batch's vector env; return the RMSE, its SE, ``RMSE x N / pi``, the RMSE over the
    limits, the Holevo variance of the errors, the mean probes per episode, the final errors and the wall time."""
    n_episodes = check_positive_int("n_episodes", n_episodes)
    batch = min(check_positive_int("batch", batch), n_episodes)
    seed = check_int("seed", seed, low=0)
    env_kwargs = dict(env_kwargs or {})
    errors, probes, squared = [], [], []
    start = time.perf_counter()
    done_episodes, limits, budget, circular = 0, None, None, None
    while done_episodes < n_episodes:
        rows = min(batch, n_episodes - done_episodes)
        envs = gym.make_vec(env_id, num_envs=rows, vectorization_mode="vector_entry_point", **env_kwargs)
        engine = envs.unwrapped.engine
        budget, circular = engine.budget, engine.circular
        limits = envs.unwrapped.limits(budget)
        truths = resource_truths(envs, rows, seed + 7919 * (done_episodes + 1))
        obs, _ = envs.reset(seed=seed + done_episodes, options={"true_phase": truths})
        agent = factory(envs, agent_seed + done_episodes)
        final = np.full(rows, np.nan)
        error = np.full(rows, np.nan)
        n_probes = np.zeros(rows, dtype=np.int64)
        while np.isnan(final).any():
            actions, _ = agent.predict(obs, deterministic=True)
            obs, _, terminated, _, info = envs.step(actions)
            first = terminated & np.isnan(final)
            final[first] = info["squared_error"][first]
            error[first] = (info["estimate"][first, 0] - info["true_phase"][first, 0])
            n_probes[first] = info["probes_used"][first]
        envs.close()
        squared.append(final)
        errors.append(wrap(error) if circular else error)
        probes.append(n_probes)
        done_episodes += rows
    squared_all, errors_all = np.concatenate(squared), np.concatenate(errors)
    mse = float(squared_all.mean())
    rmse = math.sqrt(mse)
    se_mse = float(squared_all.std(ddof=1) / math.sqrt(squared_all.size)) if squared_all.size > 1 else math.nan
    se = se_mse / (2 * rmse) if rmse > 0 else math.nan
    heisenberg = float(limits["heisenberg"])
    return {
        "env_id": env_id, "env_kwargs": env_kwargs, "n_episodes": n_episodes, "seed": seed, "budget": budget,
        "rmse": rmse, "rmse_se": se, "rmse_over_heisenberg": rmse / heisenberg,
        "rmse_over_heisenberg_se": se / heisenberg,
        "limits": {key: float(value) for key, value in limits.items()},
        "holevo_variance": holevo_variance_of_errors(errors_all, np.zeros_like(errors_all)) if circular else None,
        "mean_probes": float(np.concatenate(probes).mean()), "squared_errors": squared_all.tolist(),
        "wall_s": time.perf_counter() - start,
    }
