"""Cross-entropy method (CEM), as in Cimini et al. (Methods and Supplementary).

Policy: an MLP ``obs -> 16 ReLU -> k sigmoid``; the sigmoid output ``s`` in ``(0, 1)`` is mapped onto
``u = 2 s - 1`` in the action box: the action itself (``action_map="absolute"``, the paper) or the
control's offset from ``-estimate`` in posterior standard deviations (``"relative"``, see
:func:`baselines.features.relative_actions`). Weights are sampled from ``N(mu, sigma^2)`` (diagonal,
``mu_0 = 0``, ``sigma_0 = 0.5``), a population of 100 is scored by episode return (the telescoped
reward ``Tr Cov_0 - Tr Cov_N``), and the best 10% (the elite) give the next ``mu`` and ``sigma``.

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
from interferometer_gym.envs.actions import spans_the_circle
from interferometer_gym.families import EVALUATION_SEED, FAMILIES, Family
from interferometer_gym.validation import check_array, check_choice, check_float, check_int, check_positive_int

from .agents import Agent, env_metadata, observation_dim
from .features import (
    FEATURE_PARTS,
    FEATURES,
    check_action_map,
    dense_into,
    feature_dim,
    features_into,
    relative_action_into,
)

__all__ = ["CEM_INITS", "CEMAgent", "CEMConfig", "MLPPolicy", "PopulationShare",
           "anchor_weights", "check_training_seed", "check_truth_margin", "ray_episode_returns", "train_cem",
           "training_truths"]


def check_training_seed(seed: int) -> int:
    """``seed`` as an int, or ``ValueError`` when it is outside ``[0, EVALUATION_SEED)``."""
    return check_int(f"training seed (evaluation seeds are >= {EVALUATION_SEED})", seed, low=0,
                     high=EVALUATION_SEED - 1)


def check_truth_margin(margin: float) -> float:
    """``margin`` as a float, or ``ValueError`` unless ``0 <= margin < pi / 2`` (the box must stay non-empty)."""
    return check_float("truth_margin", margin, 0.0, np.pi / 2, high_open=True)


def training_truths(family: Any, rng: np.random.Generator, n: int, margin: float) -> np.ndarray | None:
    """``n`` training truths uniform in the family's box shrunk by ``margin``; ``None`` (the prior) for 0.

    The ``core`` evaluation protocol keeps truths 0.3 rad inside the box, away from the corners whose
    near-twins give bimodal posteriors; training with the same margin spends the episodes (and the
    fitness's signal) where the agent is judged. The filter's prior stays the whole box either way.
    """
    if check_truth_margin(margin) == 0.0:
        return None
    return rng.uniform(family.low + margin, family.high - margin, (n, family.n_phases))


class MLPPolicy:
    """Shapes of the paper's policy network and its batched forward pass over many weight vectors."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: int = 16, features: str = "raw",
                 n_probes: int | None = None, action_map: str = "absolute", family: Family | None = None):
        if check_action_map(action_map) == "relative" and family is None:
            raise ValueError("action_map='relative' needs the env's family (its control range)")
        self.features, self.n_probes, self.action_map, self.family = features, n_probes, action_map, family
        self.obs_dim, self.action_dim, self.hidden = int(obs_dim), int(action_dim), int(hidden)
        self.input_dim = feature_dim(self.obs_dim, features)
        self.shapes = [(self.input_dim, self.hidden), (self.hidden,),
                       (self.hidden, self.action_dim), (self.action_dim,)]
        self._sizes = [int(np.prod(s)) for s in self.shapes]  # once: np.prod costs microseconds per call
        self.n_params = sum(self._sizes)
        # the compiled pass's arguments: the features' parts, the relative map and the control range it maps onto
        self._missing = None if n_probes is not None else (
            f"features={features!r} needs n_probes" if features.startswith("log_cov_clock") else
            "relative actions need n_probes (the sign alternates with the probe index)" if action_map == "relative"
            else None)
        self._parts = (*FEATURE_PARTS[features], action_map == "relative")
        self._n_probes = 0 if n_probes is None else int(n_probes)
        unused = (np.zeros(self.action_dim), np.ones(self.action_dim))  # the absolute map reads no control range
        self._control_range = unused if family is None else (
            np.ascontiguousarray(family.control_low, dtype=np.float64),
            np.ascontiguousarray(family.control_high, dtype=np.float64))

    def unpack(self, params: np.ndarray) -> list[np.ndarray]:
        """Split ``params`` of shape ``(P, n_params)`` into ``W1 (P,i,h), b1 (P,h), W2 (P,h,k), b2 (P,k)``."""
        out, start = [], 0
        for shape, size in zip(self.shapes, self._sizes, strict=True):
            out.append(params[:, start:start + size].reshape(params.shape[0], *shape))
            start += size
        return out

    def actions(self, params: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Actions ``(P, E, k)`` of ``P`` weight vectors ``(P, n_params)`` on their observations ``(P, E, obs_dim)``:
        features, network and action map in one compiled call."""
        if self._missing:
            raise ValueError(self._missing)
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        out = np.empty((*obs.shape[:2], self.action_dim))
        _policy_actions(np.ascontiguousarray(params, dtype=np.float64), obs, self.hidden, self.input_dim,
                        self._n_probes, *self._parts, *self._control_range, out)
        return out


@numba.njit(cache=True)
def _policy_actions(params: np.ndarray, obs: np.ndarray, hidden: int, n_in: int, n_probes: int, log_cov: bool,
                    clock: bool, anchor: bool, relative: bool, control_low: np.ndarray, control_high: np.ndarray,
                    out: np.ndarray) -> None:
    """The paper's network, ``2 sigmoid(relu(x W1 + b1) W2 + b2) - 1``, of each weight vector ``params[p]``
    (:meth:`MLPPolicy.unpack`'s layout) on the features ``x`` of its observations ``obs[p]``, then the action map,
    into ``out[p]``."""
    k = out.shape[2]
    b1, w2 = n_in * hidden, n_in * hidden + hidden
    b2 = w2 + hidden * k
    wrap = spans_the_circle(control_low, control_high)
    inputs, units, logits = np.empty(n_in), np.empty(hidden), np.empty(k)
    for p in range(params.shape[0]):
        w = params[p]
        for e in range(obs.shape[1]):
            features_into(obs[p, e], k, n_probes, log_cov, clock, anchor, inputs)
            dense_into(inputs, w[:b1].reshape(n_in, hidden), w[b1:w2], units)
            for j in range(hidden):
                units[j] = units[j] if units[j] >= 0.0 else 0.0  # np.maximum(units, 0.0)
            dense_into(units, w[w2:b2].reshape(hidden, k), w[b2:], logits)
            for c in range(k):
                logits[c] = 2.0 / (1.0 + np.exp(-logits[c])) - 1.0
            if relative:
                relative_action_into(obs[p, e], logits, k, n_probes, control_low, control_high, wrap, out[p, e])
            else:
                out[p, e] = logits


class CEMAgent(Agent):
    """The trained CEM policy: the elite mean ``mu`` of the last iteration."""

    name = "cem"

    def __init__(self, params: np.ndarray, metadata: dict[str, Any]):
        action_map = metadata.get("action_map", "absolute")
        family = FAMILIES[(metadata["family"], metadata["phase_range"])] if action_map != "absolute" else None
        self.policy = MLPPolicy(metadata["obs_dim"], metadata["action_dim"], metadata.get("hidden", 16),
                                metadata.get("features", "raw"), metadata.get("n_probes"), action_map, family)
        self.params = check_array("CEM params", params).reshape(-1)  # real and finite
        if self.params.size != self.policy.n_params:
            raise ValueError(f"CEM policy needs {self.policy.n_params} parameters, got {self.params.size}")
        super().__init__(self.policy.obs_dim, self.policy.action_dim,
                         {"hidden": self.policy.hidden, "features": self.policy.features, "action_map": action_map,
                          **metadata})

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        return self.policy.actions(self.params[None], obs[None])[0]

    def arrays(self) -> dict[str, np.ndarray]:
        return {"params": self.params}

    @classmethod
    def from_arrays(cls, metadata: dict[str, Any], arrays: dict[str, np.ndarray], env: Any = None) -> CEMAgent:
        return cls(arrays["params"], metadata)


#: Initial elite means of CEM: ``zero`` (the paper's ``mu_0 = 0``) or ``anchor`` (:func:`anchor_weights`).
CEM_INITS = ("anchor", "zero")


def anchor_weights(policy: MLPPolicy) -> np.ndarray:
    """Weights of ``policy`` (features ``log_cov_clock_anchor``) whose action is the control ``c = -estimate``.

    Hidden units ``2 i`` and ``2 i + 1`` carry ``relu(z_i)`` and ``relu(-z_i)`` of the anchor logit
    ``z_i`` (the last ``k`` inputs), and output ``i`` is their difference, ``z_i``; every other weight
    is zero. CEM started here (``init="anchor"``) searches for offsets around the estimate (the clock
    inputs can make them cycle) instead of first having to learn to follow the estimate.
    """
    if policy.features != "log_cov_clock_anchor":
        raise ValueError(f"anchor weights need features='log_cov_clock_anchor', not {policy.features!r}")
    k = policy.action_dim
    if policy.hidden < 2 * k:
        raise ValueError(f"anchor weights need at least {2 * k} hidden units, got {policy.hidden}")
    params = np.zeros((1, policy.n_params))
    w1, _, w2, _ = policy.unpack(params)  # views into params
    for i in range(k):
        w1[0, policy.input_dim - k + i, 2 * i], w1[0, policy.input_dim - k + i, 2 * i + 1] = 1.0, -1.0
        w2[0, 2 * i, i], w2[0, 2 * i + 1, i] = 1.0, -1.0
    return params[0]


@dataclass
class CEMConfig:
    """CEM hyperparameters (paper values as defaults, except ``episodes`` and ``iterations``)."""

    population: int = 100
    elite_fraction: float = 0.1
    sigma0: float = 0.5
    hidden: int = 16
    features: str = "raw"  # see baselines.features.FEATURES
    episodes: int = 8  # episodes per candidate and iteration (common seeds across the population)
    iterations: int = 100
    extra_std: float = 0.0  # added to the elite std each iteration (0: plain CEM)
    init: str = "zero"  # mu_0: "zero" (the paper) or "anchor" (see anchor_weights)
    action_map: str = "absolute"  # "absolute" (the paper) or "relative" (see baselines.features.ACTION_MAPS)
    truth_margin: float = 0.0  # training truths uniform this far inside the box (0: the prior, the paper)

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
        check_choice("features", self.features, FEATURES)
        if self.n_elite < 2:
            raise ValueError(f"elite_fraction {self.elite_fraction} of population {self.population} "
                             "must leave at least 2 elite candidates")
        check_choice("CEM init", self.init, CEM_INITS)
        if self.init == "anchor" and self.features != "log_cov_clock_anchor":
            raise ValueError(f"CEM init 'anchor' needs features='log_cov_clock_anchor', not {self.features!r}")
        check_truth_margin(self.truth_margin)
        check_action_map(self.action_map)
        if self.init == "anchor" and self.action_map != "absolute":
            raise ValueError("CEM init 'anchor' is for absolute actions; "
                             "relative actions start at -estimate with mu_0 = 0")


def episode_returns(policy: MLPPolicy, params: np.ndarray, env: Any, seeds: list[int],
                    truths: np.ndarray | None = None) -> np.ndarray:
    """Mean episode return of each weight vector ``(P, n_params)`` over the episodes ``seeds``.

    ``env`` is a native vector env with ``P * len(seeds)`` rows; row ``p * E + e`` is candidate ``p``
    playing episode seed ``seeds[e]`` (with true phase ``truths[e]`` when given, else drawn from the prior).
    """
    n_cand, n_ep = params.shape[0], len(seeds)
    options = None if truths is None else {"true_phase": np.tile(truths, (n_cand, 1))}
    obs, _ = env.reset(seed=[s for _ in range(n_cand) for s in seeds], options=options)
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

    def returns(self, params: np.ndarray, seeds: list[int], truths: np.ndarray | None) -> np.ndarray:
        return episode_returns(self.policy, params, self.env, seeds, truths)


def ray_episode_returns(env_id: str, env_kwargs: dict[str, Any], policy: MLPPolicy, population: int, episodes: int,
                        num_workers: int | None) -> tuple[Callable[..., np.ndarray], ActorPool]:
    """:func:`episode_returns` of a whole population as ``score(params, seeds, truths)``, over Ray actors.

    Returns ``score`` and the actor pool (close it when done). ``num_workers`` actors (``None``: one per
    CPU of the cluster) each score a contiguous share of the candidates (:func:`split_range`).
    """
    init_ray()
    shares = split_range(population, worker_count(num_workers))
    pool = ActorPool([partial(PopulationShare, env_id, env_kwargs, policy, b - a, episodes) for a, b in shares])

    def score(params: np.ndarray, seeds: list[int], truths: np.ndarray | None) -> np.ndarray:
        return np.concatenate(pool.call_each("returns", [(params[a:b], seeds, truths) for a, b in shares]))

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
    policy = MLPPolicy(observation_dim(env), env.single_action_space.shape[0], config.hidden, config.features,
                       env.unwrapped.n_probes, config.action_map, env.unwrapped.variant.family)
    rng = np.random.default_rng(seed)
    mu = anchor_weights(policy) if config.init == "anchor" else np.zeros(policy.n_params)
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
        metadata.update(obs_dim=policy.obs_dim, action_dim=policy.action_dim, features=policy.features,
                        action_map=policy.action_map)
        return CEMAgent(mu, metadata)

    try:
        for iteration in range(config.iterations):
            params = mu + sigma * rng.standard_normal((config.population, policy.n_params))
            first = int(rng.integers(0, EVALUATION_SEED - config.episodes))
            truths = training_truths(env.unwrapped.variant.family, rng, config.episodes, config.truth_margin)
            fitness = score(params, seeds=list(range(first, first + config.episodes)), truths=truths)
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
