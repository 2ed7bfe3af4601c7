"""Batched, seeded rollouts of an agent on the evaluation envs, and what the evaluator accepts as an agent.

An agent is any :class:`Policy`, an object with ``predict(obs, state=None, episode_start=None,
deterministic=True) -> (actions, state)``, an optional ``metadata`` dict (``env_id``, ``update``, ``device``,
``phase_range``: an agent made for another env is refused, :func:`~.compat.check_agent_variant`;
``observation``, ``action``: the modes its episodes run in, :func:`~.compat.agent_env_kwargs`) and an optional
``bind(env)`` method, which the rollouts call with each vector env they create (belief-aware agents read
``env.belief`` through it). Evaluation episodes are seeded from ``EVALUATION_SEED`` upwards (episode ``e``
gets ``seed + e``); training code uses seeds below it, so evaluation never replays a training episode.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from ..distributed import check_backend
from ..validation import check_array, check_bool, check_non_negative_int, check_positive_int
from .compat import agent_env_kwargs, check_interferometer_env


@runtime_checkable
class Policy(Protocol):
    """What the evaluator accepts: an object with a stable-baselines3-style ``predict``.

    ``baselines`` agents, SB3 models (``PPO``, ...) and their policies all qualify. ``observation`` is a
    batch ``(n, obs_dim)``; the returned actions have shape ``(n, k)`` in the action space ``[-1, 1]^k``.
    """

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


def policy_actions(agent: Any, obs: np.ndarray, state: Any, episode_start: np.ndarray) -> tuple[Any, Any]:
    """``agent.predict(obs, state=state, episode_start=episode_start, deterministic=True)``, checked to be the
    pair ``(actions, state)`` an SB3-style ``predict`` returns; else ``TypeError`` saying what came back.
    (The env checks the actions themselves: shape, range, real numbers.)"""
    result = agent.predict(obs, state=state, episode_start=episode_start, deterministic=True)
    if not (isinstance(result, tuple) and len(result) == 2):
        what = (f"an array of shape {np.shape(result)} (return (actions, None): the actions and the policy state)"
                if isinstance(result, np.ndarray) else
                f"a {len(result)}-tuple" if isinstance(result, tuple) else f"{result!r} ({type(result).__name__})")
        raise TypeError(f"{type(agent).__name__}.predict must return a pair (actions, state), as an SB3 policy's "
                        f"predict does; it returned {what}")
    actions, state = result
    if actions is None:
        raise TypeError(f"{type(agent).__name__}.predict returned (None, state); the actions must be an array of "
                        f"shape (n_envs, k)")
    return np.asarray(actions), state


def check_policy(agent: Any) -> None:
    """Raise ``TypeError`` unless ``agent`` is a :class:`Policy` (has a callable ``predict``)."""
    if not isinstance(agent, Policy) or not callable(agent.predict):
        raise TypeError(f"the agent must have an SB3-style method predict(observation, state=None, "
                        f"episode_start=None, deterministic=True) -> (actions, state); got {type(agent).__name__}")


#: :func:`rollout_info`'s key for the step reward (the env's ``reward=`` mode), recorded beside info entries.
REWARD_KEY = "reward"


def _make_vector_env(env_id: str, num_envs: int, n_probes: int, env_kwargs: dict[str, Any]) -> gym.vector.VectorEnv:
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        n_probes=n_probes, **env_kwargs)


def rollout_info(
    agent: Policy,
    env_id: str,
    env_kwargs: dict[str, Any] | None,
    truths: np.ndarray,
    repetitions: int,
    seed: int,
    n_probes: int = 100,
    batch_size: int = 500,
    progress: bool = False,
    keys: Sequence[str] = ("qloss",),
    backend: str = "local",
    num_workers: int | None = None,
) -> dict[str, np.ndarray]:
    """Run ``repetitions`` episodes per truth with the agent, recording the step ``info`` entries named in
    ``keys``.

    Episode ``e = truth_index * repetitions + repetition`` is seeded ``seed + e``, so the result does
    not depend on ``batch_size`` (the native vector env steps rows independently). Returns
    ``{key: array of shape (n_truths, repetitions, n_probes, *entry shape)}``, where index ``t`` holds
    ``info[key]`` after probe ``t + 1`` (e.g. ``"control"``, ``"outcome"``, ``"estimate"``); the key
    ``"reward"`` (:data:`REWARD_KEY`, not an info entry) records the step's reward instead.

    ``backend="ray"`` runs chunks of truths as ``num_workers`` Ray tasks (``None``: one per CPU of the
    cluster), each episode with its own seed, so the arrays are the local ones bit for bit
    (:func:`interferometer_gym.distributed.rollout_on_ray`); the agent must be picklable.
    """
    check_policy(agent)
    check_backend(backend, num_workers)
    check_interferometer_env(env_id, env_kwargs)
    env_kwargs = agent_env_kwargs(agent, env_id, env_kwargs)  # the modes the agent acts in (ACTING_MODES)
    for reserved in ("n_probes", "render_mode"):
        if reserved in env_kwargs:
            raise ValueError(f"env_kwargs must not set {reserved!r}; the evaluator sets it (use n_probes=)")
    truths = check_array("truths", truths)
    if truths.ndim == 1:
        truths = truths[:, None]
    if truths.ndim != 2 or truths.shape[0] == 0:
        raise ValueError(f"truths must have shape (n_truths, k) with n_truths >= 1, got {truths.shape}")
    repetitions, n_probes, batch_size = (check_positive_int(name, value) for name, value in
                                         (("repetitions", repetitions), ("n_probes", n_probes),
                                          ("batch_size", batch_size)))
    seed = check_non_negative_int("seed", seed)
    check_bool("progress", progress)
    keys = tuple(keys)
    if not keys or not all(isinstance(key, str) for key in keys):
        raise ValueError(f"keys must be a non-empty sequence of info key names, got {keys!r}")
    if backend == "ray":
        from ..distributed import rollout_on_ray

        return rollout_on_ray(rollout_info, agent, env_id, env_kwargs, truths, repetitions, seed, num_workers,
                              progress=progress, n_probes=n_probes, batch_size=batch_size, keys=keys)

    n_truths = truths.shape[0]
    n_episodes = n_truths * repetitions
    records: dict[str, np.ndarray] = {}  # allocated at the first step, when the entries' shapes are known
    envs: dict[int, gym.vector.VectorEnv] = {}  # one env per batch size (the last batch may be smaller)
    starts = range(0, n_episodes, batch_size)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_episodes * n_probes, unit="probe", unit_scale=True, desc=f"{env_id} rollouts")
    try:
        for start in starts:
            episodes = np.arange(start, min(start + batch_size, n_episodes))
            size = episodes.size
            if size not in envs:
                envs[size] = _make_vector_env(env_id, size, n_probes, env_kwargs)
            env = envs[size]
            if callable(getattr(agent, "bind", None)):  # belief-aware agents read the env they act in
                agent.bind(env)
            obs, _ = env.reset(seed=[int(seed + e) for e in episodes],
                               options={"true_phase": truths[episodes // repetitions]})
            state, episode_start = None, np.ones(size, dtype=bool)
            for t in range(n_probes):
                actions, state = policy_actions(agent, obs, state, episode_start)
                obs, rewards, terminated, _, info = env.step(actions)
                for key in keys:
                    if key != REWARD_KEY and key not in info:
                        raise ValueError(f"unknown info key {key!r}; the env's step info has {sorted(info)} "
                                         f"(and {REWARD_KEY!r}: the reward)")
                    value = np.asarray(rewards if key == REWARD_KEY else info[key])
                    if key not in records:
                        records[key] = np.empty((n_episodes, n_probes, *value.shape[1:]), dtype=value.dtype)
                    records[key][episodes, t] = value
                episode_start = np.zeros(size, dtype=bool)
                if bar is not None:
                    bar.update(size)
            if not np.all(terminated):
                raise RuntimeError("episodes did not terminate after n_probes probes")
    finally:
        for env in envs.values():
            env.close()
        if bar is not None:
            bar.close()
    return {key: value.reshape(n_truths, repetitions, *value.shape[1:]) for key, value in records.items()}


def rollout_qloss(agent: Policy, env_id: str, env_kwargs: dict[str, Any] | None, truths: np.ndarray,
                  repetitions: int, seed: int, **options: Any) -> np.ndarray:
    """:func:`rollout_info`'s Qloss alone, shape ``(n_truths, repetitions, n_probes)``: ``qloss[..., t]`` is
    ``info["qloss"]`` after probe ``t + 1``. ``options`` are :func:`rollout_info`'s keyword arguments
    (``n_probes``, ``batch_size``, ``progress``, ``backend``, ``num_workers``) but ``keys``."""
    if "keys" in options:
        raise TypeError("rollout_qloss records the Qloss only; call rollout_info(..., keys=...) for other entries")
    return rollout_info(agent, env_id, env_kwargs, truths, repetitions, seed, **options)["qloss"]
