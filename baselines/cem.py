"""Cross-entropy method (CEM), as in Cimini et al. (Methods and Supplementary).

Policy: an MLP ``obs -> 16 ReLU -> k sigmoid`` on the env's observation; the sigmoid output ``s`` in
``(0, 1)`` is the env's action ``u = 2 s - 1``. What the network sees and what its action means are the
env's own modes (``observation=``, ``action=``; the shipped agents use ``observation="log_clock"`` and
``action="relative"``), as are the training truths (``truth_margin=``). Weights are sampled from
``N(mu, sigma^2)`` (diagonal, ``mu_0 = 0``, ``sigma_0 = 0.5``), a population of 100 is scored by episode
return (the env's reward, telescoped: ``Tr Cov_0 - Tr Cov_N`` by default), and the best 10% (the elite)
give the next ``mu`` and ``sigma``.

The whole population is scored in one batch of the native vector env
(``gymnasium.make_vec(id, num_envs=population * episodes, vectorization_mode="vector_entry_point")``),
with one compiled forward pass for all candidates at once. Within an iteration every candidate plays
the same ``episodes`` seeds (common random numbers: the same truths and prior particles), so the
ranking compares policies, not luck; the seeds change every iteration. With ``backend="ray"`` the
population is split into contiguous shares, each scored on a Ray actor holding its own vector env; the
shares' returns are put back in order, so the agent is the local one, bit for bit.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import partial
from typing import Any

import gymnasium as gym
import numba
import numpy as np

from interferometer_gym.distributed import ActorPool, check_backend, init_ray, split_range, worker_count
from interferometer_gym.families import EVALUATION_SEED
from interferometer_gym.learned.dense import dense_into
from interferometer_gym.validation import check_array, check_float, check_int, check_positive_int

from .agents import Agent, check_public_inputs, env_metadata, observation_dim

__all__ = ["CEMAgent", "CEMConfig", "MLPPolicy", "PopulationShare", "check_training_seed",
           "ray_episode_returns", "train_cem"]


def check_training_seed(seed: int) -> int:
    """``seed`` as an int, or ``ValueError`` when it is outside ``[0, EVALUATION_SEED)``."""
    return check_int(f"training seed (evaluation seeds are >= {EVALUATION_SEED})", seed, low=0,
                     high=EVALUATION_SEED - 1)


class MLPPolicy:
    """Shapes of the paper's policy network and its batched forward pass over many weight vectors."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: int = 16):
        self.obs_dim, self.action_dim, self.hidden = int(obs_dim), int(action_dim), int(hidden)
        self.shapes = [(self.obs_dim, self.hidden), (self.hidden,), (self.hidden, self.action_dim), (self.action_dim,)]
        self._sizes = [int(np.prod(s)) for s in self.shapes]  # once: np.prod costs microseconds per call
        self.n_params = sum(self._sizes)

    def unpack(self, params: np.ndarray) -> list[np.ndarray]:
        """Split ``params`` of shape ``(P, n_params)`` into ``W1 (P,i,h), b1 (P,h), W2 (P,h,k), b2 (P,k)``."""
        out, start = [], 0
        for shape, size in zip(self.shapes, self._sizes, strict=True):
            out.append(params[:, start:start + size].reshape(params.shape[0], *shape))
            start += size
        return out

    def actions(self, params: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Actions ``(P, E, k)`` of ``P`` weight vectors ``(P, n_params)`` on their observations ``(P, E, obs_dim)``,
        in one compiled call."""
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        out = np.empty((*obs.shape[:2], self.action_dim))
        _policy_actions(np.ascontiguousarray(params, dtype=np.float64), obs, self.hidden, out)
        return out


@numba.njit(cache=True)
def _policy_actions(params: np.ndarray, obs: np.ndarray, hidden: int, out: np.ndarray) -> None:
    """The paper's network, ``2 sigmoid(relu(x W1 + b1) W2 + b2) - 1``, of each weight vector ``params[p]``
    (:meth:`MLPPolicy.unpack`'s layout) on its observations ``x = obs[p]``, into ``out[p]``."""
    k, n_in = out.shape[2], obs.shape[2]
    b1, w2 = n_in * hidden, n_in * hidden + hidden
    b2 = w2 + hidden * k
    units = np.empty(hidden)
    for p in range(params.shape[0]):
        w = params[p]
        for e in range(obs.shape[1]):
            dense_into(obs[p, e], w[:b1].reshape(n_in, hidden), w[b1:w2], units)
            for j in range(hidden):
                units[j] = units[j] if units[j] >= 0.0 else 0.0  # np.maximum(units, 0.0)
            dense_into(units, w[w2:b2].reshape(hidden, k), w[b2:], out[p, e])
            for c in range(k):
                out[p, e, c] = 2.0 / (1.0 + np.exp(-out[p, e, c])) - 1.0


class CEMAgent(Agent):
    """The trained CEM policy: the elite mean ``mu`` of the last iteration."""

    name = "cem"

    def __init__(self, params: np.ndarray, metadata: dict[str, Any]):
        check_public_inputs(metadata)
        self.policy = MLPPolicy(metadata["obs_dim"], metadata["action_dim"], metadata.get("hidden", 16))
        self.params = check_array("CEM params", params).reshape(-1)  # real and finite
        if self.params.size != self.policy.n_params:
            raise ValueError(f"CEM policy needs {self.policy.n_params} parameters, got {self.params.size}")
        super().__init__(self.policy.obs_dim, self.policy.action_dim, {"hidden": self.policy.hidden, **metadata})

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        return self.policy.actions(self.params[None], obs[None])[0]

    def arrays(self) -> dict[str, np.ndarray]:
        return {"params": self.params}

    @classmethod
    def from_arrays(cls, metadata: dict[str, Any], arrays: dict[str, np.ndarray], env: Any = None) -> CEMAgent:
        return cls(arrays["params"], metadata)


@dataclass
class CEMConfig:
    """CEM hyperparameters (paper values as defaults, except ``episodes`` and ``iterations``)."""

    population: int = 100
    elite_fraction: float = 0.1
    sigma0: float = 0.5
    hidden: int = 16
    episodes: int = 8  # episodes per candidate and iteration (common seeds across the population)
    iterations: int = 100
    extra_std: float = 0.0  # added to the elite std each iteration (0: plain CEM)

    @property
    def n_elite(self) -> int:
        """Number of elite candidates per iteration."""
        return round(self.population * self.elite_fraction)

    def validate(self) -> None:
        for name in ("population", "hidden", "episodes", "iterations"):
            check_positive_int(f"CEM {name}", getattr(self, name))
        check_float("elite_fraction", self.elite_fraction, 0.0, 1.0, low_open=True)
        check_float("sigma0", self.sigma0, low=0.0, low_open=True)
        check_float("extra_std", self.extra_std, low=0.0)
        if self.n_elite < 2:
            raise ValueError(f"elite_fraction {self.elite_fraction} of population {self.population} "
                             "must leave at least 2 elite candidates")


def episode_returns(policy: MLPPolicy, params: np.ndarray, env: Any, seeds: list[int]) -> np.ndarray:
    """Mean episode return of each weight vector ``(P, n_params)`` over the episodes ``seeds``.

    ``env`` is a native vector env with ``P * len(seeds)`` rows; row ``p * E + e`` is candidate ``p``
    playing episode seed ``seeds[e]`` (its truth drawn at reset, by the env's rule, from that seed).
    """
    n_cand, n_ep = params.shape[0], len(seeds)
    obs, _ = env.reset(seed=[s for _ in range(n_cand) for s in seeds])
    total = np.zeros(n_cand * n_ep)
    done = np.zeros(n_cand * n_ep, dtype=bool)
    while not done.all():
        actions = policy.actions(params, obs.reshape(n_cand, n_ep, -1).astype(np.float64))
        obs, rewards, terminated, truncated, _ = env.step(actions.reshape(n_cand * n_ep, -1))
        total += rewards
        done |= terminated | truncated
    return total.reshape(n_cand, n_ep).mean(axis=1)


class PopulationShare:
    """A contiguous share of ``n_candidates`` of the population with its own vector env (a Ray actor's object)."""

    def __init__(self, env_id: str, env_kwargs: dict[str, Any], policy: MLPPolicy, n_candidates: int, episodes: int):
        self.policy = policy
        self.env = gym.make_vec(env_id, num_envs=n_candidates * episodes, vectorization_mode="vector_entry_point",
                                **env_kwargs)

    def returns(self, params: np.ndarray, seeds: list[int]) -> np.ndarray:
        return episode_returns(self.policy, params, self.env, seeds)


def ray_episode_returns(env_id: str, env_kwargs: dict[str, Any], policy: MLPPolicy, population: int, episodes: int,
                        num_workers: int | None) -> tuple[Callable[..., np.ndarray], ActorPool]:
    """:func:`episode_returns` of a whole population as ``score(params, seeds)``, over Ray actors.

    Returns ``score`` and the actor pool (close it when done). ``num_workers`` actors (``None``: one per
    CPU of the cluster) each score a contiguous share of the candidates (:func:`split_range`).
    """
    init_ray()
    shares = split_range(population, worker_count(num_workers))
    pool = ActorPool([partial(PopulationShare, env_id, env_kwargs, policy, b - a, episodes) for a, b in shares])

    def score(params: np.ndarray, seeds: list[int]) -> np.ndarray:
        return np.concatenate(pool.call_each("returns", [(params[a:b], seeds) for a, b in shares]))

    return score, pool


def train_cem(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    config: CEMConfig | None = None,
    seed: int = 0,
    callback: Callable[[dict[str, Any]], None] | None = None,
    checkpoint: Callable[[CEMAgent], None] | None = None,
    backend: str = "local",
    num_workers: int | None = None,
) -> CEMAgent:
    """Train a CEM policy on ``env_id`` with ``env_kwargs``; ``callback`` gets one log row per iteration.

    ``checkpoint``, when given, gets the current policy (the elite mean) after every iteration.
    ``backend="ray"`` scores each population on ``num_workers`` Ray actors (:func:`ray_episode_returns`)
    and gives the same agent as the local run.

    Everything is drawn from ``numpy.random.default_rng(seed)``; episode seeds stay below
    :data:`~interferometer_gym.families.EVALUATION_SEED`, disjoint from the evaluation seeds.
    """
    config = config or CEMConfig()
    config.validate()
    seed = check_training_seed(seed)
    check_backend(backend, num_workers)
    env_kwargs = dict(env_kwargs or {})
    local = backend == "local"  # on Ray, the actors hold the population's envs and this one gives the metadata
    env = gym.make_vec(env_id, num_envs=config.population * config.episodes if local else 1,
                       vectorization_mode="vector_entry_point", **env_kwargs)
    policy = MLPPolicy(observation_dim(env), env.single_action_space.shape[0], config.hidden)
    rng = np.random.default_rng(seed)
    mu = np.zeros(policy.n_params)
    sigma = np.full(policy.n_params, config.sigma0)
    n_elite = config.n_elite
    if local:
        score, pool = partial(episode_returns, policy, env=env), None
    else:
        score, pool = ray_episode_returns(env_id, env_kwargs, policy, config.population, config.episodes, num_workers)
    start = time.perf_counter()

    def current_agent(iterations_done: int) -> CEMAgent:
        budget = iterations_done * config.population * config.episodes
        metadata = env_metadata(env, seed=seed,
                                budget={"episodes": budget, "env_steps": budget * env.unwrapped.n_probes},
                                env_kwargs=env_kwargs, config=asdict(config),
                                wall_s=round(time.perf_counter() - start, 1))
        metadata.update(obs_dim=policy.obs_dim, action_dim=policy.action_dim)
        return CEMAgent(mu, metadata)

    try:
        for iteration in range(config.iterations):
            params = mu + sigma * rng.standard_normal((config.population, policy.n_params))
            first = int(rng.integers(0, EVALUATION_SEED - config.episodes))
            fitness = score(params, seeds=list(range(first, first + config.episodes)))
            elite = params[np.argsort(fitness)[::-1][:n_elite]]
            mu = elite.mean(axis=0)
            sigma = elite.std(axis=0) + config.extra_std
            if callback is not None:
                callback({"iteration": iteration, "episodes": (iteration + 1) * config.population * config.episodes,
                          "return_mean": float(fitness.mean()),
                          "return_elite": float(np.sort(fitness)[-n_elite:].mean()),
                          "return_best": float(fitness.max()), "sigma_mean": float(sigma.mean()),
                          "wall_s": time.perf_counter() - start})
            if checkpoint is not None:
                checkpoint(current_agent(iteration + 1))
        return current_agent(config.iterations)
    finally:
        env.close()
        if pool is not None:
            pool.close()
