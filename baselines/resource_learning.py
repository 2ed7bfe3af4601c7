"""Learned policies on the resource tasks (docs/design.md §17): CEM and PPO on the public interface.

The policy is the paper's network (``baselines.cem.MLPPolicy``: ``obs -> 16 ReLU -> 2``, sigmoid outputs mapped to
``[-1, 1]``) acting on the env's observation alone; train it with ``action="relative"`` so that ``a_1 = 0`` probes
the fringe's steepest point at the estimate and the network learns the multiplier. A candidate's fitness is minus
the log of the mean final posterior spread over its episodes, read from the public reward alone: the return is
``M_0 - M_N`` with ``M = log spread``, so ``spread_N = exp(M_0 - return)``, and the mean posterior spread of an exact
posterior is the Bayes risk, the mean squared error of its estimate (circular variance on a circle). Every candidate
plays the same episode seeds within an iteration (common random numbers); episodes of different lengths are
masked, each row's first episode alone counting.

The search may start warm (:func:`imitate_teacher`): a network fitted by regression (:func:`fit_policy`) to a
greedy rule's actions (:data:`TEACHERS`), the teacher reading the env's posterior, the network only the observation,
with rounds of DAgger; CEM then fine-tunes it, or continues a saved policy's search (``warm_start``). The shipped
MultiPassMZ policy is made so (its ``.json`` records the commands).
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
from interferometer_gym.resource_families import RESOURCE_FAMILY_SPECS
from interferometer_gym.validation import check_float, check_int, check_positive_int

from .agents import agent_class
from .catalog import RESOURCE, agent_names
from .cem import MLPPolicy, check_training_seed
from .resource_agents import SCHEDULE_PARAMS, BayesRiskAgent, InfoGainAgent, ResourceAgent, static_schedule_of

__all__ = ["RESOURCE_PPO_SETTINGS", "RESOURCE_PRETRAINED_DIR", "SCHEDULE_SEARCH", "TEACHERS", "ResourcePolicyAgent",
           "StaticScheduleAgent", "fit_policy", "imitate_teacher", "load_resource_policy", "save_static_schedule",
           "schedule_params", "shipped_resource_policy", "shipped_schedule", "shipped_schedule_params",
           "train_resource_cem", "train_resource_ppo", "train_static_schedule"]

#: The agents a network may imitate (:func:`imitate_teacher`): the greedy design rules, by name.
TEACHERS = {cls.name: cls for cls in (InfoGainAgent, BayesRiskAgent)}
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

    @classmethod
    def load(cls, path: str | Path) -> ResourcePolicyAgent:
        """A policy saved by :meth:`save` (its ``.npz`` path)."""
        path = Path(path).with_suffix(".npz")
        metadata = read_json(path.with_suffix(".json"), "resource policy metadata")
        if not isinstance(metadata, dict) or not {"obs_dim", "hidden"} <= set(metadata):
            raise ValueError(f"{path.with_suffix('.json')}: not a resource CEM policy's metadata (needs obs_dim and "
                             "hidden)")
        with open_npz(path, "resource policy") as arrays:
            params = arrays.read("params", shape=(None,))
        return cls(params, metadata)


def load_resource_policy(path: str | Path, env_id: str | None = None) -> Any:
    """A trained resource policy (a name in :data:`RESOURCE_PRETRAINED_DIR` or a path), loaded by the class of the
    resource agent its metadata names (the registry's: :meth:`ResourcePolicyAgent.load` for ``cem``, the common
    ``Agent.load`` for ``ppo``); with ``env_id``, ``ValueError`` before anything else is read when it was trained
    on another env."""
    path = Path(path)
    if not path.suffix and not path.exists():
        path = RESOURCE_PRETRAINED_DIR / f"{path.name}.npz"
    path = path.with_suffix(".npz")
    metadata = read_json(path.with_suffix(".json"), "resource policy metadata")
    trained = agent_names(trained=True, serves=RESOURCE)
    if not isinstance(metadata, dict) or metadata.get("agent") not in trained:
        agent = metadata.get("agent") if isinstance(metadata, dict) else None
        raise ValueError(f"{path.with_suffix('.json')}: not a resource policy's metadata (its agent {agent!r} is "
                         f"none of the resource envs' trained agents {trained})")
    if env_id is not None and metadata.get("env_id") != env_id:
        raise ValueError(f"agent {path} was made for env_id={metadata.get('env_id')!r}, not {env_id!r}")
    return agent_class(metadata["agent"], RESOURCE).load(path)


def shipped_resource_policy(name: str, env_id: str, task: str | None = None) -> Any:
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
    return load_resource_policy(fits[0].with_suffix(".npz"), env_id)


def _mean_final_spread(act: Any, env: Any, n_cand: int, seeds: list[int]) -> np.ndarray:
    """The mean final posterior spread of each of ``n_cand`` candidates over the episodes ``seeds`` (see the module
    docstring): ``act(obs, probes_used)`` gives the actions of every row, candidate by candidate."""
    n_ep = len(seeds)
    obs, _ = env.reset(seed=[s for _ in range(n_cand) for s in seeds])
    spread0 = float(env.unwrapped.engine.spread_measure()[0])
    total = np.zeros(n_cand * n_ep)
    done = np.zeros(n_cand * n_ep, dtype=bool)
    used = np.zeros(n_cand * n_ep, dtype=np.int64)
    while not done.all():
        obs, rewards, terminated, _, info = env.step(act(obs, used).astype(np.float32))
        total += np.where(done, 0.0, rewards)  # a row's later episodes (autoreset) do not count
        done |= terminated
        used = info["probes_used"]
    return np.exp(spread0 - total).reshape(n_cand, n_ep).mean(axis=1)


def _fitness(policy: MLPPolicy, params: np.ndarray, env: Any, seeds: list[int]) -> np.ndarray:
    """Minus the log mean final spread of each candidate network over the episodes ``seeds``."""
    n_cand, n_ep = params.shape[0], len(seeds)

    def act(obs: np.ndarray, used: np.ndarray) -> np.ndarray:
        return policy.actions(params, obs.reshape(n_cand, n_ep, -1)).reshape(n_cand * n_ep, -1)

    return -np.log(_mean_final_spread(act, env, n_cand, seeds))


def _cross_entropy(env_id: str, env_kwargs: dict[str, Any], n_params: int, score: Any, *, population: int,
                   episodes: int, iterations: int, elite_fraction: float, sigma0: float, extra_std: float, seed: int,
                   log: Any, init: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """The cross-entropy method both trainers share, on a vector env of ``population x episodes`` rows of ``env_id``:
    each iteration draws ``population`` candidates of ``n_params`` coordinates around the mean (``init``, else 0)
    and episode seeds below :data:`~interferometer_gym.families.EVALUATION_SEED` (everything from
    ``numpy.random.default_rng(seed)``), scores them by ``score(env, candidates, seeds)`` and refits to the elite.
    Returns the final mean and the metadata of the run (its sizes, seed and wall time); the env is made before
    anything is drawn, so ``score`` may check it first."""
    population, episodes = check_int("population", population, low=4), check_positive_int("episodes", episodes)
    iterations = check_positive_int("iterations", iterations)
    elite_fraction = check_float("elite_fraction", elite_fraction, low=0.0, high=1.0, low_open=True)
    n_elite = max(2, round(elite_fraction * population))
    seed = check_training_seed(seed)
    env = gym.make_vec(env_id, num_envs=population * episodes, vectorization_mode="vector_entry_point", **env_kwargs)
    n_params = n_params(env) if callable(n_params) else n_params
    rng = np.random.default_rng(seed)
    mu = np.zeros(n_params) if init is None else np.array(init, dtype=np.float64)
    if mu.shape != (n_params,):
        raise ValueError(f"the initial parameters have shape {mu.shape}, the network needs ({n_params},)")
    sigma = np.full(n_params, check_float("sigma0", sigma0, low=0.0))
    extra_std = check_float("extra_std", extra_std, low=0.0)
    start = time.perf_counter()
    for iteration in range(iterations):
        params = mu + sigma * rng.standard_normal((population, n_params))
        first = int(rng.integers(0, EVALUATION_SEED - episodes))
        fitness = score(env, params, list(range(first, first + episodes)))
        elite = params[np.argsort(fitness)[::-1][:n_elite]]
        mu, sigma = elite.mean(axis=0), elite.std(axis=0) + extra_std
        if log is not None:
            log({"iteration": iteration, "fitness_mean": float(fitness.mean()),
                 "fitness_elite": float(np.sort(fitness)[-n_elite:].mean()), "wall_s": time.perf_counter() - start})
    env.close()
    return mu, {"env_id": env_id, "env_kwargs": env_kwargs, "seed": seed,
                "package_version": interferometer_gym.__version__,
                "config": {"population": population, "episodes": episodes, "iterations": iterations,
                           "elite_fraction": elite_fraction, "sigma0": sigma0, "extra_std": extra_std},
                "budget": {"episodes": population * episodes * iterations},
                "wall_s": round(time.perf_counter() - start, 1)}


def _teacher_rollouts(env: Any, teacher: Any, policy: MLPPolicy | None, params: np.ndarray | None,
                      seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The observations of one episode per row of ``env`` (seeded ``seed + row``) and the teacher's actions there,
    the episodes played by the teacher (``policy`` None) or by the network ``params`` (DAgger's rounds: the states
    the learner visits, labelled by the teacher)."""
    obs, _ = env.reset(seed=seed)
    done = np.zeros(env.num_envs, dtype=bool)
    seen, labels = [], []
    while not done.all():
        taught = np.asarray(teacher.predict(obs, deterministic=True)[0], dtype=np.float64)
        seen.append(obs[~done].astype(np.float64))
        labels.append(taught[~done])
        acting = taught if policy is None else policy.actions(params[None], obs[None])[0]
        obs, _, terminated, _, _ = env.step(acting.astype(np.float32))
        done |= terminated
    return np.concatenate(seen), np.concatenate(labels)


def _phase_branch(actions: np.ndarray) -> np.ndarray:
    """The teacher's actions with ``a_1`` on one branch, ``[-0.25, 0.75)``: ``c`` and ``c + pi`` swap the outcomes
    (the same probe), and the branch keeps both of a greedy rule's clusters (the steepest point, ``a_1 = 0``, and
    the fringe's top, ``a_1 = 0.5``) away from its cut, so the regression does not average across it."""
    return np.stack([actions[:, 0], np.mod(actions[:, 1] + 0.25, 1.0) - 0.25], axis=1)


def fit_policy(obs: np.ndarray, actions: np.ndarray, hidden: int, epochs: int, seed: int,
               init: np.ndarray | None = None, batch: int = 2048, lr: float = 3e-3) -> np.ndarray:
    """The weights (``MLPPolicy``'s layout) of the network that regresses ``actions`` on ``obs``: the squared error
    of its outputs, the multiplier's coordinate weighted 4 times (a step of 0.1 there multiplies ``k`` by 1.4 at
    ``max_passes = 1024``), by Adam on minibatches of ``batch``, from ``init`` or a random start."""
    rng = np.random.default_rng(seed)
    policy = MLPPolicy(obs.shape[1], actions.shape[1], hidden)
    if init is None:
        init = np.concatenate([(rng.standard_normal((policy.obs_dim, hidden)) / np.sqrt(policy.obs_dim)).ravel(),
                               np.zeros(hidden), 0.1 * (rng.standard_normal((hidden, policy.action_dim))
                                                        / np.sqrt(hidden)).ravel(), np.zeros(policy.action_dim)])
    params = np.array(init, dtype=np.float64)
    w1, b1, w2, b2 = (part[0] for part in policy.unpack(params[None]))  # views into params
    weight = np.array([4.0, 1.0])
    moment, second, t = np.zeros_like(params), np.zeros_like(params), 0
    for _ in range(epochs):
        for chosen in np.array_split(rng.permutation(len(obs)), max(1, len(obs) // batch)):
            x, y = obs[chosen], actions[chosen]
            pre = x @ w1 + b1
            units = np.maximum(pre, 0.0)
            squashed = 1.0 / (1.0 + np.exp(-(units @ w2 + b2)))
            g_z = 4.0 * (2.0 * squashed - 1.0 - y) * weight * squashed * (1.0 - squashed) / len(chosen)
            g_pre = (g_z @ w2.T) * (pre > 0)
            grad = np.concatenate([(x.T @ g_pre).ravel(), g_pre.sum(0), (units.T @ g_z).ravel(), g_z.sum(0)])
            t += 1
            moment = 0.9 * moment + 0.1 * grad
            second = 0.999 * second + 0.001 * grad * grad
            params -= lr * (moment / (1 - 0.9**t)) / (np.sqrt(second / (1 - 0.999**t)) + 1e-8)
    return params


def imitate_teacher(env_id: str, env_kwargs: dict[str, Any], teacher: str, *, episodes: int = 4000,
                    rounds: int = 2, epochs: int = 60, hidden: int = 16, seed: int = 0,
                    log: Any = None) -> tuple[np.ndarray, dict[str, Any]]:
    """A warm start: the network that imitates the agent ``teacher`` (:data:`TEACHERS`: ``"info_gain"``, which reads
    the env's posterior; the network sees the observation alone) by regression (:func:`fit_policy`) on its actions
    (:func:`_phase_branch`) along ``episodes`` episodes it plays, then ``rounds - 1`` rounds of DAgger (Ross et al.,
    AISTATS 2011): ``episodes`` more played by the network fitted so far, labelled by the teacher, and the fit again
    on everything. Episode seeds are drawn below :data:`~interferometer_gym.families.EVALUATION_SEED`. Returns the
    weights and the run's metadata."""
    if teacher not in TEACHERS:
        raise ValueError(f"unknown teacher {teacher!r}; valid: {sorted(TEACHERS)}")
    episodes, rounds = check_positive_int("episodes", episodes), check_positive_int("rounds", rounds)
    epochs = check_positive_int("epochs", epochs)
    rng = np.random.default_rng(check_training_seed(seed))
    rows = min(episodes, 100)
    env = gym.make_vec(env_id, num_envs=rows, vectorization_mode="vector_entry_point", **env_kwargs)
    policy = MLPPolicy(env.single_observation_space.shape[0], 2, hidden)
    agent = TEACHERS[teacher](env, seed=seed)
    start = time.perf_counter()
    seen: list[np.ndarray] = []
    labels: list[np.ndarray] = []
    params = None
    for round_ in range(rounds):
        for _ in range(-(-episodes // rows)):
            obs, taught = _teacher_rollouts(env, agent, None if round_ == 0 else policy, params,
                                            int(rng.integers(0, EVALUATION_SEED - rows)))
            seen.append(obs)
            labels.append(_phase_branch(taught))
        params = fit_policy(np.concatenate(seen), np.concatenate(labels), hidden, epochs,
                            int(rng.integers(2**31)), init=params)
        if log is not None:
            x, y = np.concatenate(seen), np.concatenate(labels)
            error = ((policy.actions(params[None], x[None])[0] - y) ** 2).mean(axis=0)
            log({"imitation_round": round_, "samples": len(x), "mse_multiplier": float(error[0]),
                 "mse_phase": float(error[1]), "wall_s": time.perf_counter() - start})
    env.close()
    return params, {"teacher": teacher, "episodes": episodes, "rounds": rounds, "epochs": epochs,
                    "wall_s": round(time.perf_counter() - start, 1)}


def train_resource_cem(env_id: str, env_kwargs: dict[str, Any] | None = None, *, population: int = 40,
                       episodes: int = 12, iterations: int = 30, elite_fraction: float = 0.2, sigma0: float = 0.5,
                       extra_std: float = 0.02, hidden: int = 16, seed: int = 0, imitate: dict[str, Any] | None = None,
                       warm_start: ResourcePolicyAgent | None = None, log: Any = None) -> ResourcePolicyAgent:
    """Train a CEM policy on ``env_id`` (a resource task) with ``env_kwargs``; ``log(row)`` gets one dict per
    iteration. The search starts at 0, or at :func:`imitate_teacher`'s network (``imitate``: its keyword arguments,
    ``teacher`` among them), or at a saved policy's weights (``warm_start``, a search continued; its metadata is
    kept); then ``sigma0`` is the fine-tuning's step. Everything is drawn from ``numpy.random.default_rng(seed)``;
    episode seeds stay below :data:`~interferometer_gym.families.EVALUATION_SEED`."""
    policies: list[MLPPolicy] = []
    env_kwargs = dict(env_kwargs or {})
    init, warm = None, None
    if imitate is not None and warm_start is not None:
        raise ValueError("give imitate or warm_start, not both")
    if imitate is not None:
        init, warm = imitate_teacher(env_id, env_kwargs, **{"hidden": hidden, "seed": seed, "log": log, **imitate})
    if warm_start is not None:
        if warm_start.policy.hidden != hidden or warm_start.metadata.get("env_kwargs") != env_kwargs:
            raise ValueError(f"warm_start was trained with hidden={warm_start.policy.hidden} on "
                             f"{warm_start.metadata.get('env_kwargs')}, this search has hidden={hidden} on "
                             f"{env_kwargs}")
        init = warm_start.params

    def n_params(env: Any) -> int:
        policies.append(MLPPolicy(env.single_observation_space.shape[0], 2, hidden))
        return policies[0].n_params

    mu, run = _cross_entropy(env_id, env_kwargs, n_params,
                             lambda env, params, seeds: _fitness(policies[0], params, env, seeds),
                             population=population, episodes=episodes, iterations=iterations,
                             elite_fraction=elite_fraction, sigma0=sigma0, extra_std=extra_std, seed=seed, log=log,
                             init=init)
    metadata = {"agent": "cem", "env_id": run["env_id"], "env_kwargs": run["env_kwargs"],
                "obs_dim": policies[0].obs_dim, "hidden": hidden, **run}
    if warm is not None:
        metadata.update(imitation=warm, wall_s=round(run["wall_s"] + warm["wall_s"], 1))
    if warm_start is not None:
        metadata["warm_start"] = warm_start.metadata
    return ResourcePolicyAgent(mu, metadata)


#: PPO's settings on the resource tasks (``baselines.ppo.PPOConfig`` fields; the others its defaults, ``gamma = 1``
#: among them): rollouts of 256 probes per env, a whole episode of the longest (about 250 probes) at least.
RESOURCE_PPO_SETTINGS: dict[str, Any] = {"n_steps": 256, "batch_size": 512, "total_timesteps": 3_000_000}


def train_resource_ppo(env_id: str, env_kwargs: dict[str, Any] | None = None, *, seed: int = 0, log: Any = None,
                       **settings: Any) -> Any:
    """Train SB3 PPO on ``env_id`` (a resource task) with ``env_kwargs`` through the public interface
    (``baselines.ppo.train_ppo``: ``gymnasium.make_vec`` and the SB3 bridge), with :data:`RESOURCE_PPO_SETTINGS`
    and ``settings`` (``PPOConfig`` fields; an unknown one is a ``TypeError`` naming it); ``log(row)`` gets one
    dict per rollout. Returns the ``PPOAgent``, saved by the common mechanism, acting with its mean action
    (``stochastic=False``), which scored better than its sampled actions on validation episodes (docs/agents.md)."""
    from .ppo import PPOAgent, PPOConfig, train_ppo  # torch loads only here

    agent = train_ppo(env_id, env_kwargs, PPOConfig(**{**RESOURCE_PPO_SETTINGS, **settings}), seed=seed, callback=log)
    return PPOAgent(agent.policy, agent.metadata, stochastic=False)


#: The training's search space of a static schedule: each parameter of ``resource_agents.SCHEDULE_PARAMS`` from an
#: unbounded coordinate ``z`` (``first`` and ``last`` on the log scale of the multipliers ``r_min .. r_max``).
SCHEDULE_SEARCH = {"growth": (1.2, 4.0), "g": (1.0, 12.0), "f": (0.0, 6.0)}


def schedule_params(z: np.ndarray, r_min: float, r_max: float) -> dict[str, float]:
    """The static schedule's parameters of the search coordinates ``z`` (shape ``(5,)``, :data:`SCHEDULE_SEARCH`):
    ``first`` and ``last`` at the fractions ``sigmoid(z)`` of the log range (``last`` of what lies above ``first``),
    the others at ``low + (high - low) sigmoid(z)``."""
    u = 1.0 / (1.0 + np.exp(-np.asarray(z, dtype=np.float64)))
    first = r_min * (r_max / r_min) ** u[0]
    last = first * (r_max / first) ** u[1]
    rest = {key: low + (high - low) * float(v) for (key, (low, high)), v in zip(SCHEDULE_SEARCH.items(), u[2:],
                                                                                  strict=True)}
    return {"first": float(first), "last": float(last), **rest}


def train_static_schedule(env_id: str, env_kwargs: dict[str, Any] | None = None, *, population: int = 32,
                          episodes: int = 32, iterations: int = 20, elite_fraction: float = 0.25,
                          sigma0: float = 1.5, extra_std: float = 0.05, seed: int = 0,
                          log: Any = None) -> dict[str, Any]:
    """Optimise a static schedule (``resource_agents.static_schedule_of``) for ``env_id`` with ``env_kwargs`` by the
    cross-entropy method over its parameters (:func:`schedule_params`), each candidate scored as the CEM policies
    are (minus the log mean final posterior spread, common episode seeds per iteration, below
    :data:`~interferometer_gym.families.EVALUATION_SEED`). Returns ``{"params": ..., "metadata": ...}``, what
    :func:`save_static_schedule` writes."""
    engines: list[Any] = []

    def n_params(env: Any) -> int:
        engines.append(env.unwrapped.engine)
        if engines[0].relative:
            raise ValueError("a static schedule acts with absolute actions (action='absolute'): a relative action "
                             "reads the estimate")
        return len(SCHEDULE_PARAMS)

    def score(env: Any, z: np.ndarray, seeds: list[int]) -> np.ndarray:
        e, tables = engines[0], []
        for row in z:
            schedule = static_schedule_of(schedule_params(row, e.r_min, e.r_max), e.budget, e.r_min, e.r_max, e.cost,
                                          e.integer)
            tables.append(e.actions_of(np.array([r for r, _ in schedule]), np.array([c for _, c in schedule])))

        def act(obs: np.ndarray, used: np.ndarray) -> np.ndarray:  # each row's probe of its candidate's schedule
            rows = np.array_split(used, len(tables))
            return np.concatenate([t[np.minimum(u, len(t) - 1)] for t, u in zip(tables, rows, strict=True)])

        return -np.log(_mean_final_spread(act, env, len(tables), seeds))

    mu, run = _cross_entropy(env_id, dict(env_kwargs or {}), n_params, score, population=population,
                             episodes=episodes, iterations=iterations, elite_fraction=elite_fraction, sigma0=sigma0,
                             extra_std=extra_std, seed=seed, log=log)
    e = engines[0]
    return {"params": schedule_params(mu, e.r_min, e.r_max), "metadata": {"agent": "static_schedule", **run}}


def save_static_schedule(trained: dict[str, Any], path: str | Path, overwrite: bool = False) -> Path:
    """Write a trained static schedule (:func:`train_static_schedule`) as one ``.json``, through the overwrite
    guard."""
    path = Path(path).with_suffix(".json")
    with atomic_files([path], overwrite, ["w"], create_parent=True) as (out,):
        out.write(json.dumps(jsonable({**trained["metadata"], "params": trained["params"]}), indent=2,
                             sort_keys=True) + "\n")
    return path


def check_shipped_for(config: Any, name: str) -> None:
    """``ValueError`` when the env of ``config`` is a user's ``ResourceModel`` (``Interferometer-v1``), for which no
    trained agent ``name`` is shipped: those are trained on the protocol tasks of the shipped families."""
    if config.kind not in RESOURCE_FAMILY_SPECS:
        raise ValueError(f"no {name!r} is shipped for {config.env_id} with a user's ResourceModel "
                         f"({type(config.model).__name__}): the shipped trained agents serve "
                         f"{interferometer_gym.RESOURCE_ENV_IDS}; "
                         f"use the untrained resource agents (random, higgins_berry, sigma_inverse, bayes_risk, "
                         f"info_gain, ...) or train one on this env (train_resource_cem, train_static_schedule) "
                         f"and give its saved path")


def shipped_schedule_params(config: Any) -> dict[str, float]:
    """The shipped static schedule's parameters for an env of ``config`` (:func:`shipped_schedule`)."""
    return shipped_schedule(config)["params"]


def shipped_schedule(config: Any) -> dict[str, Any]:
    """The shipped static schedule for an env of ``config`` (a resource env's ``unwrapped.config``), its file's
    content (``params`` and the training's metadata): that of its protocol task, else that of the first protocol
    task of its env id (in ``TASKS`` order: the lossless ``multipass`` for ``MultiPassMZ-v0``) that has one; the
    schedule's form adapts to any budget. ``FileNotFoundError`` listing the shipped ones when none fits."""
    from interferometer_gym.evaluation.resource import TASKS, task_of

    check_shipped_for(config, "static_schedule")
    shipped = {path: read_json(path, "static schedule") for path in
               sorted(RESOURCE_PRETRAINED_DIR.glob("static_schedule-*.json"))}
    by_task = {meta.get("task"): path for path, meta in shipped.items() if meta.get("env_id") == config.env_id}
    order = [task_of(config), *(task for task, (env_id, _) in TASKS.items() if env_id == config.env_id)]
    path = next((by_task[task] for task in order if task in by_task), None)
    if path is None:
        raise FileNotFoundError(f"no shipped static schedule for {config.env_id}; shipped: "
                                f"{[p.stem for p in shipped]}")
    if not isinstance(shipped[path].get("params"), dict):
        raise ValueError(f"{path}: a static schedule's file needs its params")
    return shipped[path]


class StaticScheduleAgent(ResourceAgent):
    """A trained static schedule (:func:`static_schedule_of`; its parameters optimised offline on simulated episodes
    by :func:`train_static_schedule`, shipped in ``baselines/pretrained/resource/``):
    non-adaptive, its probe ``n`` is the ``n``-th of the schedule whatever the outcomes (past its end, its last)."""

    name = "static_schedule"

    def __init__(self, env: Any, params: dict[str, float], seed: int = 0):
        super().__init__(env, seed)
        e = self.engine
        self.params = {key: float(params[key]) for key in params}
        self.schedule = static_schedule_of(self.params, e.budget, e.r_min, e.r_max, e.cost, e.integer)
        self._r = np.array([r for r, _ in self.schedule])
        self._c = np.array([c for _, c in self.schedule])

    @classmethod
    def shipped(cls, env: Any, seed: int = 0) -> StaticScheduleAgent:
        """The agent with the shipped parameters of ``env``'s protocol task, else of its env id."""
        return cls(env, shipped_schedule_params(env.unwrapped.config), seed)

    @classmethod
    def built_from(cls, config: Any) -> dict[str, Any]:
        """What the agent is built from on an env of ``config``, which its results record as its metadata: the
        shipped schedule (its parameters and training metadata), so that a result of another schedule is stale."""
        return {"schedule": shipped_schedule(config)}

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        n = np.minimum(self.engine.probes_used, self._r.size - 1)
        return self._r[n], self._c[n]
