"""Learned policies on the resource tasks (docs/design.md §17): CEM on the public interface.

The policy is the paper's network (``baselines.cem.MLPPolicy``: ``obs -> 16 ReLU -> 2``, sigmoid outputs mapped to
``[-1, 1]``) acting on the env's observation alone; train it with ``action="relative"`` so that ``a_1 = 0`` probes
the fringe's steepest point at the estimate and the network learns the multiplier. A candidate's fitness is minus
the log of the mean final posterior spread over its episodes, read from the public reward alone: the return is
``M_0 - M_N`` with ``M = log spread``, so ``spread_N = exp(M_0 - return)``, and the mean posterior spread of an exact
posterior is the Bayes risk, the mean squared error of its estimate (circular variance on a circle). Every candidate
plays the same episode seeds within an iteration (common random numbers); episodes of different lengths are
masked, each row's first episode alone counting.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import interferometer_gym
from interferometer_gym.families import EVALUATION_SEED
from interferometer_gym.files import atomic_files, jsonable
from interferometer_gym.loading import open_npz, read_json
from interferometer_gym.validation import check_float, check_int, check_positive_int

from .cem import MLPPolicy, check_training_seed

__all__ = ["RESOURCE_PRETRAINED_DIR", "ResourcePolicyAgent", "load_resource_policy", "shipped_resource_policy",
           "train_resource_cem"]

#: Where the shipped resource policies live: ``<agent>-<task>.npz`` beside its ``.json`` metadata.
RESOURCE_PRETRAINED_DIR = Path(__file__).resolve().parent / "pretrained" / "resource"


class ResourcePolicyAgent:
    """A trained MLP policy of the observation: ``predict`` as SB3's, for one observation or a batch."""

    name = "cem"

    def __init__(self, params: np.ndarray, metadata: dict[str, Any]):
        self.params = np.asarray(params, dtype=np.float64)
        self.metadata = dict(metadata)
        self.policy = MLPPolicy(int(metadata["obs_dim"]), 2, int(metadata["hidden"]))
        if self.params.shape != (self.policy.n_params,):
            raise ValueError(f"policy weights have shape {self.params.shape}, the network needs "
                             f"({self.policy.n_params},)")

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        batch = np.atleast_2d(np.asarray(obs, dtype=np.float64))
        if batch.shape[1] != self.policy.obs_dim:
            raise ValueError(f"observation has {batch.shape[1]} entries, the policy was trained on "
                             f"{self.policy.obs_dim} ({self.metadata.get('env_id')} {self.metadata.get('env_kwargs')})")
        actions = self.policy.actions(self.params[None], batch[None])[0].astype(np.float32)
        return (actions[0] if np.ndim(obs) == 1 else actions), state

    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write ``path`` (``.npz``) and its ``.json`` metadata, both or neither (``files.atomic_files``)."""
        path = Path(path).with_suffix(".npz")
        with atomic_files([path, path.with_suffix(".json")], overwrite, ["wb", "w"], create_parent=True) as (npz, meta):
            np.savez(npz, params=self.params)
            meta.write(json.dumps(jsonable(self.metadata), indent=2, sort_keys=True) + "\n")
        return path


def load_resource_policy(path: str | Path) -> ResourcePolicyAgent:
    """A policy saved by :meth:`ResourcePolicyAgent.save` (a name in :data:`RESOURCE_PRETRAINED_DIR` or a path)."""
    path = Path(path)
    if not path.suffix and not path.exists():
        path = RESOURCE_PRETRAINED_DIR / f"{path.name}.npz"
    path = path.with_suffix(".npz")
    metadata = read_json(path.with_suffix(".json"), "resource policy metadata")
    if not isinstance(metadata, dict) or not {"obs_dim", "hidden"} <= set(metadata):
        raise ValueError(f"{path.with_suffix('.json')}: not a resource policy's metadata (needs obs_dim and hidden)")
    with open_npz(path, "resource policy") as arrays:
        params = arrays.read("params", shape=(None,))
    return ResourcePolicyAgent(params, metadata)


def shipped_resource_policy(name: str, env_id: str, task: str | None = None) -> ResourcePolicyAgent:
    """The shipped policy ``name`` trained on ``env_id`` (its metadata's ``env_id``) and, when given, on the protocol
    task ``task``; ``FileNotFoundError`` listing the shipped ones when there is none, ``ValueError`` when several
    fit and no ``task`` picks one."""
    shipped = {path: read_json(path, "resource policy metadata")
               for path in sorted(RESOURCE_PRETRAINED_DIR.glob(f"{name}-*.json"))}
    fits = [path for path, meta in shipped.items()
            if meta.get("env_id") == env_id and (task is None or meta.get("task") == task)]
    if not fits:
        raise FileNotFoundError(f"no pretrained {name!r} agent for {env_id}" + (f", task {task!r}" if task else "")
                                + f"; shipped resource policies: {[path.stem for path in shipped]}")
    if len(fits) > 1:
        raise ValueError(f"several pretrained {name!r} agents for {env_id}: {[p.stem for p in fits]}; name the "
                         f"task (task=...) of one: {[shipped[p].get('task') for p in fits]}")
    return load_resource_policy(fits[0].with_suffix(".npz"))


def _fitness(policy: MLPPolicy, params: np.ndarray, env: Any, seeds: list[int]) -> np.ndarray:
    """Minus the log mean final spread of each candidate over the episodes ``seeds`` (see the module docstring)."""
    n_cand, n_ep = params.shape[0], len(seeds)
    obs, _ = env.reset(seed=[s for _ in range(n_cand) for s in seeds])
    spread0 = float(env.unwrapped.engine.spread_measure()[0])
    total = np.zeros(n_cand * n_ep)
    done = np.zeros(n_cand * n_ep, dtype=bool)
    while not done.all():
        actions = policy.actions(params, obs.reshape(n_cand, n_ep, -1))
        obs, rewards, terminated, _, _ = env.step(actions.reshape(n_cand * n_ep, -1).astype(np.float32))
        total += np.where(done, 0.0, rewards)  # a row's later episodes (autoreset) do not count
        done |= terminated
    final_spread = np.exp(spread0 - total).reshape(n_cand, n_ep)
    return -np.log(final_spread.mean(axis=1))


def train_resource_cem(env_id: str, env_kwargs: dict[str, Any] | None = None, *, population: int = 40,
                       episodes: int = 12, iterations: int = 30, elite_fraction: float = 0.2, sigma0: float = 0.5,
                       extra_std: float = 0.02, hidden: int = 16, seed: int = 0,
                       log: Any = None) -> ResourcePolicyAgent:
    """Train a CEM policy on ``env_id`` (a resource task) with ``env_kwargs``; ``log(row)`` gets one dict per
    iteration. Everything is drawn from ``numpy.random.default_rng(seed)``; episode seeds stay below
    :data:`~interferometer_gym.families.EVALUATION_SEED`."""
    population, episodes = check_int("population", population, low=4), check_positive_int("episodes", episodes)
    iterations = check_positive_int("iterations", iterations)
    elite_fraction = check_float("elite_fraction", elite_fraction, low=0.0, high=1.0, low_open=True)
    n_elite = max(2, round(elite_fraction * population))
    seed = check_training_seed(seed)
    env_kwargs = dict(env_kwargs or {})
    env = gym.make_vec(env_id, num_envs=population * episodes, vectorization_mode="vector_entry_point", **env_kwargs)
    policy = MLPPolicy(env.single_observation_space.shape[0], 2, hidden)
    rng = np.random.default_rng(seed)
    mu, sigma = np.zeros(policy.n_params), np.full(policy.n_params, check_float("sigma0", sigma0, low=0.0))
    start = time.perf_counter()
    best = -np.inf
    for iteration in range(iterations):
        params = mu + sigma * rng.standard_normal((population, policy.n_params))
        first = int(rng.integers(0, EVALUATION_SEED - episodes))
        fitness = _fitness(policy, params, env, list(range(first, first + episodes)))
        elite = params[np.argsort(fitness)[::-1][:n_elite]]
        mu, sigma = elite.mean(axis=0), elite.std(axis=0) + extra_std
        best = max(best, float(fitness.max()))
        if log is not None:
            log({"iteration": iteration, "fitness_mean": float(fitness.mean()),
                 "fitness_elite": float(np.sort(fitness)[-n_elite:].mean()), "wall_s": time.perf_counter() - start})
    env.close()
    metadata = {"agent": "cem", "env_id": env_id, "env_kwargs": env_kwargs, "obs_dim": policy.obs_dim,
                "hidden": hidden, "seed": seed, "package_version": interferometer_gym.__version__,
                "config": {"population": population, "episodes": episodes, "iterations": iterations,
                           "elite_fraction": elite_fraction, "sigma0": sigma0, "extra_std": extra_std},
                "budget": {"episodes": population * episodes * iterations},
                "wall_s": round(time.perf_counter() - start, 1)}
    return ResourcePolicyAgent(mu, metadata)
