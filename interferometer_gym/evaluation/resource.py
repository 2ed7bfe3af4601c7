"""Evaluation of an agent on a resource task (docs/design.md §17): the RMSE after the budget is spent.

Episodes run through the public interface only: ``gymnasium.make_vec`` of the native vector env (``NextStep``
autoreset), seeded ``seed + i`` per row as every vector env here is, truths drawn from the prior by a generator of
their own (``EVALUATION_SEED`` upwards, away from training seeds) and given as the ``true_phase`` reset option. Each
row's first episode counts; a row that finishes early plays on until every row has finished one (its later
episodes are not counted). The figure of merit is the field's: ``RMSE x N_total / pi`` (1 at the pi-corrected
Heisenberg limit), with the standard error of the RMSE by the delta method, ``SE(MSE) / (2 RMSE)``, and the Holevo
variance of the errors on a circle.

The protocol (:data:`RESOURCE_PROTOCOLS`) names the episodes and batches, and :data:`TASKS` the protocol's tasks;
:func:`resource_results` is a results file (``scripts/evaluate.py --env MultiPassMZ-v0``, the leaderboard's
resource sections), :func:`validate_resource_results` its check (``results.validate_results`` dispatches here for a
resource env).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import jsonschema
import numpy as np

from ..circular import holevo_variance_of_errors, wrap
from ..envs.config import USER_MODEL
from ..envs.resource_config import USER_RESOURCE_ENV_ID, ResourceConfig
from ..families import EVALUATION_SEED, bare_env_id
from ..files import jsonable
from ..resource_families import RESOURCE_FAMILY_SPECS, ResourceModel
from ..validation import check_choice, check_int, check_positive_int

__all__ = ["ACTING_KWARGS", "RESOURCE_PROTOCOLS", "RESOURCE_RESULTS_SCHEMA", "TASKS", "AgentFactory",
           "evaluate_resource", "resource_config", "resource_results", "resource_truths", "task_of",
           "validate_resource_results"]

#: The protocol's tasks: name -> (env id, env kwargs). ``multipass``: the lossless multi-pass phase, budget 1024
#: passes; ``multipass-lossy``: 1 % loss per pass; ``ramsey-T2-10``: a qubit with ``1/T2 = 0.1`` on a total
#: evolution time of 1024 (``t`` from 1 to 100, ten times T2).
TASKS: dict[str, tuple[str, dict[str, Any]]] = {
    "multipass": ("MultiPassMZ-v0", {"budget": 1024}),
    "multipass-lossy": ("MultiPassMZ-v0", {"budget": 1024, "transmission": 0.99}),
    "ramsey-T2-10": ("Ramsey-v0", {"T2": 10.0, "budget": 1024.0, "t_min": 1.0, "t_max": 100.0}),
}
#: The env kwargs that say how an agent acts and is paid, not which task it is on.
ACTING_KWARGS = ("action", "observation", "reward")
#: The resource protocol: episodes per agent and task, and the rows stepped together (the truths and seeds of a
#: batch follow from its first episode, so the batch is part of the protocol).
RESOURCE_PROTOCOLS: dict[str, dict[str, int]] = {"resource": {"n_episodes": 500, "batch": 50}}

#: ``factory(env, seed) -> agent``: builds an agent (SB3 ``predict``) for a vector env.
AgentFactory = Callable[[Any, int], Any]


def resource_config(env_id: str, env_kwargs: dict[str, Any] | None = None) -> ResourceConfig:
    """The checked config of ``gymnasium.make(env_id, **env_kwargs)`` for a resource env, without building it
    (``Interferometer-v1`` with ``model=`` a ``ResourceModel`` is one)."""
    families = {spec.env_id: spec.name for spec in RESOURCE_FAMILY_SPECS.values()}
    bare, env_kwargs = bare_env_id(env_id), env_kwargs or {}
    if bare == USER_RESOURCE_ENV_ID and isinstance(env_kwargs.get("model"), ResourceModel):
        return ResourceConfig.of(USER_MODEL, owner=f"{bare} with a ResourceModel", **env_kwargs)
    if bare not in families:
        raise ValueError(f"{env_id!r} is not a resource env; valid: {sorted(families)}, or {USER_RESOURCE_ENV_ID} "
                         f"with model= a ResourceModel")
    return ResourceConfig.of(families[bare], owner=bare, **env_kwargs)


def task_of(config: ResourceConfig) -> str | None:
    """The protocol task (:data:`TASKS`) an env of ``config`` (:func:`resource_config`, or a resource env's
    ``unwrapped.config``) is, the acting modes (:data:`ACTING_KWARGS`) aside; None when it is none of them."""
    def settings(config: ResourceConfig) -> ResourceConfig:
        return dataclasses.replace(config, **{key: None for key in ACTING_KWARGS})

    return next((task for task, (env_id, kwargs) in TASKS.items()
                 if env_id == config.env_id and settings(resource_config(env_id, kwargs)) == settings(config)), None)


def resource_truths(env: Any, n: int, seed: int) -> np.ndarray:
    """``n`` truths uniform in the env's prior box, shape ``(n, 1)``, from ``np.random.default_rng(seed)``."""
    engine = env.unwrapped.engine
    return np.random.default_rng(seed).uniform(engine.low, engine.high, (n, 1))


def evaluate_resource(factory: AgentFactory, env_id: str, env_kwargs: dict[str, Any] | None = None,
                      n_episodes: int = 200, seed: int = EVALUATION_SEED, batch: int = 50,
                      agent_seed: int = 0) -> dict[str, Any]:
    """Run ``n_episodes`` episodes of ``env_id`` (kwargs ``env_kwargs``) in batches of ``batch`` rows with the agent
    ``factory`` builds for each batch's vector env; return the RMSE, its SE, ``RMSE x N / pi``, the RMSE over the
    limits, the Holevo variance of the errors, the mean probes per episode, the final errors and the wall time.
    ``env_id`` and ``env_kwargs`` are resolved once, into their :class:`ResourceConfig` (:func:`resource_config`:
    another env or a bad kwarg is refused before any env is built)."""
    env_kwargs = dict(env_kwargs or {})
    return _run_resource(factory, resource_config(env_id, env_kwargs), env_kwargs, n_episodes, seed, batch, agent_seed)


def _run_resource(factory: AgentFactory, config: ResourceConfig, env_kwargs: dict[str, Any], n_episodes: int,
                  seed: int, batch: int, agent_seed: int) -> dict[str, Any]:
    """:func:`evaluate_resource` of an env already resolved into ``config`` from ``env_kwargs``: each batch's env
    is ``gymnasium.make_vec(config.env_id, **env_kwargs)``."""
    n_episodes = check_positive_int("n_episodes", n_episodes)
    batch = min(check_positive_int("batch", batch), n_episodes)
    seed = check_int("seed", seed, low=0)
    errors, probes, squared = [], [], []
    start = time.perf_counter()
    done_episodes, limits, budget, circular = 0, None, None, None
    while done_episodes < n_episodes:
        rows = min(batch, n_episodes - done_episodes)
        envs = gym.make_vec(config.env_id, num_envs=rows, vectorization_mode="vector_entry_point", **env_kwargs)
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
        "env_id": config.env_id, "env_kwargs": env_kwargs, "n_episodes": n_episodes, "seed": seed, "budget": budget,
        "rmse": rmse, "rmse_se": se, "rmse_over_heisenberg": rmse / heisenberg,
        "rmse_over_heisenberg_se": se / heisenberg,
        "limits": {key: float(value) for key, value in limits.items()},
        "holevo_variance": holevo_variance_of_errors(errors_all, np.zeros_like(errors_all)) if circular else None,
        "mean_probes": float(np.concatenate(probes).mean()), "squared_errors": squared_all.tolist(),
        "wall_s": time.perf_counter() - start,
    }


def resource_results(factory: AgentFactory, env_id: str, env_kwargs: dict[str, Any] | None = None, *,
                     agent_name: str, agent_metadata: dict[str, Any] | None = None, protocol: str = "resource",
                     n_episodes: int | None = None, seed: int = EVALUATION_SEED, agent_seed: int = 0) -> dict[str, Any]:
    """A resource results file (:data:`RESOURCE_RESULTS_SCHEMA`): :func:`evaluate_resource` with the protocol's
    episodes (fewer with ``n_episodes``: a reduced run) and batch, the task the env is (:func:`task_of`), the agent
    and its metadata."""
    from .. import __version__

    sizes = RESOURCE_PROTOCOLS[check_choice("protocol", protocol, RESOURCE_PROTOCOLS)]
    env_kwargs = dict(env_kwargs or {})
    config = resource_config(env_id, env_kwargs)  # resolved once: the runs and the record read it
    if config.kind == USER_MODEL:
        raise ValueError(f"a results file is of a shipped resource env "
                         f"({sorted(spec.env_id for spec in RESOURCE_FAMILY_SPECS.values())}), for the "
                         f"leaderboard; for {config.env_id} with a user's ResourceModel call evaluate_resource")
    n_episodes = sizes["n_episodes"] if n_episodes is None else check_int("n_episodes", n_episodes, low=2)
    run = _run_resource(factory, config, env_kwargs, n_episodes, seed, sizes["batch"], agent_seed)
    return jsonable({
        "schema_version": RESOURCE_SCHEMA_VERSION, "env": config.env_id, "task": task_of(config),
        "env_kwargs": env_kwargs,
        "agent": {"name": agent_name, "metadata": dict(agent_metadata or {})}, "protocol": protocol,
        "seeds": {"evaluation": seed, "agent": agent_seed}, "n_episodes": run["n_episodes"], "batch": sizes["batch"],
        **{key: run[key] for key in ("budget", "rmse", "rmse_se", "rmse_over_heisenberg", "rmse_over_heisenberg_se",
                                     "limits", "holevo_variance", "mean_probes", "squared_errors")},
        "wall_time_s": run["wall_s"], "package_version": __version__,
    })


#: Version of the resource results layout.
RESOURCE_SCHEMA_VERSION = 1
_NUMBER = {"type": "number", "minimum": 0}
#: JSON schema of a resource results file (documented in docs/protocol.md).
RESOURCE_RESULTS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "interferometer_gym resource evaluation results",
    "type": "object",
    "required": ["schema_version", "env", "task", "env_kwargs", "agent", "protocol", "seeds", "n_episodes", "batch",
                 "budget", "rmse", "rmse_se", "rmse_over_heisenberg", "rmse_over_heisenberg_se", "limits",
                 "holevo_variance", "mean_probes", "squared_errors", "wall_time_s", "package_version"],
    "additionalProperties": False,
    "properties": {
        "schema_version": {"const": RESOURCE_SCHEMA_VERSION},
        "env": {"enum": sorted(spec.env_id for spec in RESOURCE_FAMILY_SPECS.values())},
        "task": {"enum": [*TASKS, None]},
        "env_kwargs": {"type": "object"},
        "agent": {"type": "object", "required": ["name", "metadata"], "additionalProperties": False,
                  "properties": {"name": {"type": "string", "minLength": 1}, "metadata": {"type": "object"}}},
        "protocol": {"enum": sorted(RESOURCE_PROTOCOLS)},
        "seeds": {"type": "object", "required": ["evaluation", "agent"], "additionalProperties": False,
                  "properties": {"evaluation": {"type": "integer", "minimum": EVALUATION_SEED},
                                 "agent": {"type": "integer", "minimum": 0}}},
        "n_episodes": {"type": "integer", "minimum": 2},
        "batch": {"type": "integer", "minimum": 1},
        "budget": {"type": "number", "exclusiveMinimum": 0},
        **{key: _NUMBER for key in ("rmse", "rmse_se", "rmse_over_heisenberg", "rmse_over_heisenberg_se",
                                    "mean_probes", "wall_time_s")},
        "limits": {"type": "object", "required": ["heisenberg", "sql", "fisher_rate"], "additionalProperties": False,
                   "properties": {key: {"type": "number", "exclusiveMinimum": 0}
                                  for key in ("heisenberg", "sql", "fisher_rate")}},
        "holevo_variance": {"type": ["number", "null"]},
        "squared_errors": {"type": "array", "items": _NUMBER, "minItems": 2},
        "package_version": {"type": "string"},
    },
}


def validate_resource_results(results: Any, source: str = "results") -> None:
    """Raise ``ValueError`` naming the first problem when ``results`` does not follow
    :data:`RESOURCE_RESULTS_SCHEMA` or disagrees with itself: one squared error per episode, and the RMSE, its SE and
    ``RMSE x N / pi`` recomputed from them and the limits (to 1e-9 relative; an edited file)."""
    error = jsonschema.exceptions.best_match(jsonschema.Draft202012Validator(RESOURCE_RESULTS_SCHEMA)
                                             .iter_errors(results))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or "(top level)"
        raise ValueError(f"{source} is not a valid resource results file: at {where}: {error.message}")
    squared = np.asarray(results["squared_errors"], dtype=np.float64)
    if squared.size != results["n_episodes"]:
        raise ValueError(f"{source}: squared_errors has {squared.size} entries, expected n_episodes = "
                         f"{results['n_episodes']}")
    rmse = math.sqrt(float(squared.mean()))
    se = float(squared.std(ddof=1) / math.sqrt(squared.size)) / (2 * rmse) if rmse > 0 else math.nan
    heisenberg = results["limits"]["heisenberg"]
    recomputed = {"rmse": rmse, "rmse_se": se, "rmse_over_heisenberg": rmse / heisenberg,
                  "rmse_over_heisenberg_se": se / heisenberg}
    for key, value in recomputed.items():
        if not math.isclose(results[key], value, rel_tol=1e-9, abs_tol=1e-300):
            raise ValueError(f"{source}: {key} is {results[key]}, but the file's own squared_errors and limits give "
                             f"{value} (an edited file?); evaluate the agent again")
