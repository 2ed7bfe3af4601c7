"""A stable-baselines3 ``VecEnv`` over the native batched env of interferometer_gym.

SB3 expects its own vector semantics: a finished env resets within the same ``step`` call, the
returned observation is the first of the new episode, and the last one of the old episode is in
``infos[i]["terminal_observation"]``. The native Gymnasium vector env resets on the *next* step
instead (``NEXT_STEP``), so this adapter drives the native env's :class:`EstimationEngine` itself:
one ``engine.step`` for all rows, then ``engine.reset_rows`` for the rows that finished, each row
drawing from its own generator ``env.rngs[i]`` (seeded ``seed + i`` by ``reset(seed=...)``) in the
same order as the native env does.

``features`` (see :mod:`baselines.features`) transforms the observations the learner sees; ``raw``
passes them through. ``action_map`` says what the learner's actions are (the env's own, or offsets
from ``-estimate``, see :data:`baselines.features.ACTION_MAPS`). ``truth_margin`` > 0 draws every
episode's truth uniformly that far inside the box (each row from its own generator) instead of from
the prior. ``reward="log_cov"`` hands the learner ``log Tr Cov_before - log Tr Cov_after`` instead
of the env's ``Tr Cov_before - Tr Cov_after``: both telescope to a measure of the final posterior
width, but the env's reward is ~1 on the first probes and ~1e-4 on the last ones, so its advantages
say almost nothing about the late controls, where the bound is won or lost.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from interferometer_gym.envs import InterferometerVectorEnv
from interferometer_gym.validation import check_choice

from .cem import check_truth_margin, training_truths
from .features import FEATURES, check_action_map, env_actions, feature_dim, policy_features

__all__ = ["REWARDS", "SB3VecEnv", "make_sb3_vec_env"]

#: Rewards the adapter can hand the learner: the env's own, or the change of ``log Tr Cov``.
REWARDS = ("env", "log_cov")


class SB3VecEnv(VecEnv):
    """SB3 view of an :class:`~interferometer_gym.envs.InterferometerVectorEnv` (SB3 auto-reset semantics)."""

    def __init__(self, env: InterferometerVectorEnv, features: str = "raw", action_map: str = "absolute",
                 truth_margin: float = 0.0, reward: str = "env"):
        if not isinstance(env, InterferometerVectorEnv):
            raise TypeError(f"SB3VecEnv wraps a native interferometer_gym vector env, got {env!r}")
        self.env = env
        self.features = check_choice("features", features, FEATURES)
        self.action_map = check_action_map(action_map)
        self.truth_margin = check_truth_margin(truth_margin)
        self.reward = check_choice("reward", reward, REWARDS)
        space = env.single_observation_space
        if features != "raw":  # log-variances, correlations, clock: no tight bounds
            space = spaces.Box(-np.inf, np.inf, (feature_dim(space.shape[0], features),), dtype=np.float32)
        super().__init__(env.num_envs, space, env.single_action_space)
        self._actions: np.ndarray | None = None
        self._obs: np.ndarray | None = None  # the env's observations last handed out (before features)

    def reset(self) -> VecEnvObs:
        # SB3 seeds with VecEnv.seed(s) -> [s, s + 1, ...], the same per-row seeds as the native env.
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        obs, _ = self.env.reset(seed=seeds)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        if self.truth_margin > 0:  # redraw the first episodes' truths inside the margin
            rows = np.arange(self.num_envs)
            self.env.engine.reset_rows(rows, self.env.rngs, self._truths(rows))
            obs = self.env.engine.observations()
        return self._observe(obs)

    def _truths(self, rows: np.ndarray) -> list[np.ndarray | None]:
        """Truths for new episodes in ``rows``: ``None`` (the prior) or drawn inside the margin, row by row."""
        family = self.env.variant.family
        if self.truth_margin == 0:
            return [None] * len(rows)
        return [training_truths(family, self.env.rngs[b], 1, self.truth_margin)[0] for b in rows]

    def _trace_cov(self) -> np.ndarray:
        return np.trace(self.env.engine.belief.covariance, axis1=1, axis2=2)

    def _features(self, obs: np.ndarray) -> np.ndarray:
        k = self.env.variant.family.n_phases
        return policy_features(obs, k, self.features, self.env.n_probes).astype(np.float32)

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        """Keep the env's observations (relative actions are taken from them) and return their features."""
        self._obs = obs
        return self._features(obs)

    def step_async(self, actions: np.ndarray) -> None:
        if self._obs is None:
            raise RuntimeError("SB3VecEnv.reset() must be called before step()")
        self._actions = env_actions(self._obs.astype(np.float64), np.asarray(actions), self.action_map,
                                    self.env.variant.family, self.env.n_probes)

    def step_wait(self) -> VecEnvStepReturn:
        engine, rngs = self.env.engine, self.env.rngs
        before = self._trace_cov() if self.reward == "log_cov" else None
        rewards, terminated = engine.step(self._actions, rngs)
        if before is not None:
            rewards = np.log(np.maximum(before, 1e-300)) - np.log(np.maximum(self._trace_cov(), 1e-300))
        done_rows = np.flatnonzero(terminated)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if done_rows.size:
            final_obs = self._features(engine.observations())
            final_qloss = engine.qloss()
            for b in done_rows:
                infos[b] = {"terminal_observation": final_obs[b], "TimeLimit.truncated": False,
                            "qloss": float(final_qloss[b])}
            engine.reset_rows(done_rows, rngs, self._truths(done_rows))
        return self._observe(engine.observations()), rewards.astype(np.float32), terminated.copy(), infos

    def close(self) -> None:
        self.env.close()

    # -- SB3's attribute plumbing: every row is the same env, so attributes come from the native env --
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.env, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"SB3VecEnv rows share one native env; cannot set {attr_name!r} per row")

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        raise AttributeError(f"SB3VecEnv rows share one native env; cannot call {method_name!r} per row")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]


def make_sb3_vec_env(env_id: str, num_envs: int, features: str = "raw", action_map: str = "absolute",
                     truth_margin: float = 0.0, reward: str = "env", **env_kwargs: Any) -> SB3VecEnv:
    """``gymnasium.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point", **env_kwargs)`` for SB3."""
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **env_kwargs)
    return SB3VecEnv(env.unwrapped, features, action_map, truth_margin, reward)
