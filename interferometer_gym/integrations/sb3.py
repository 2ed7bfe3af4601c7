"""stable-baselines3 on the native vector env: an SB3 ``VecEnv`` over a Gymnasium vector env.

SB3 has its own vector API and neither SB3 nor Gymnasium ships a bridge from a Gymnasium vector env to
it. A Gymnasium vector env in ``SameStep`` autoreset mode already has SB3's semantics (the step that ends
an episode returns the next episode's first observation, the last one in ``info["final_obs"]``), so the
bridge only reshapes the info dict into SB3's list of per-env dicts::

    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor
    from interferometer_gym.integrations.sb3 import GymnasiumVecEnv

    envs = gym.make_vec("interferometer_gym:FourArm-v1", num_envs=64, vectorization_mode="vector_entry_point",
                        autoreset_mode="SameStep", reward="log_trace", observation="log", action="relative",
                        truth_margin=0.3)
    model = PPO("MlpPolicy", VecMonitor(GymnasiumVecEnv(envs)), n_steps=100, gamma=1.0)

SB3's wrappers need the bridge: given the vector env itself, ``VecMonitor`` and ``VecNormalize`` raise a
``TypeError`` naming it. ``baselines.save_sb3(model, path)`` saves the model with the metadata of the env it
trained on, which ``scripts/evaluate.py`` reads. Nothing here is specific to this project's envs; it works for
any Gymnasium vector env in ``SameStep`` mode. Importing this module imports stable-baselines3 (a dependency of
the package).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env import VecEnv

__all__ = ["GymnasiumVecEnv", "info_rows"]


def info_rows(info: dict[str, Any], num_envs: int) -> list[dict[str, Any]]:
    """A Gymnasium vector info dict as SB3's per-env dicts: entry ``i`` of each key where its ``_key``
    mask (if any) is set; nested dicts (``info["episode"]``, ``final_info``) the same way, recursively."""
    rows: list[dict[str, Any]] = [{} for _ in range(num_envs)]
    for key, value in info.items():
        if key.startswith("_") or key in ("final_obs", "final_info"):
            continue
        mask = info.get("_" + key, np.ones(num_envs, dtype=bool))
        nested = info_rows(value, num_envs) if isinstance(value, dict) else None
        for i in np.flatnonzero(mask):
            rows[i][key] = nested[i] if nested is not None else value[i]
    return rows


class GymnasiumVecEnv(VecEnv):
    """SB3's ``VecEnv`` over a Gymnasium vector env in ``SameStep`` autoreset mode.

    ``step_wait`` returns SB3's ``(obs, rewards, dones, infos)``: ``dones = terminated | truncated``;
    ``infos[i]`` holds row ``i`` of the step's info (of the ended episode's last step where row ``i``
    finished, with ``terminal_observation`` and SB3's ``TimeLimit.truncated``). ``reset`` passes the seeds
    of ``VecEnv.seed`` (SB3 calls it with the model's seed: one seed per env, ``seed + i``) to the vector
    env once. ``get_attr``/``set_attr``/``env_method`` act on the vector env itself (its attributes
    belong to the whole batch), so they return the same value for every index.
    """

    def __init__(self, envs: gym.vector.VectorEnv):
        if not isinstance(envs, gym.vector.VectorEnv):
            raise TypeError(f"GymnasiumVecEnv wraps a gymnasium.vector.VectorEnv, got {type(envs).__name__}")
        mode = envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if AutoresetMode(mode) != AutoresetMode.SAME_STEP:
            raise ValueError(f"GymnasiumVecEnv needs autoreset_mode='SameStep' (SB3's semantics), got {mode!r}: "
                             "make the vector env with autoreset_mode='SameStep'")
        self.envs = envs
        self._actions: np.ndarray | None = None
        super().__init__(envs.num_envs, envs.single_observation_space, envs.single_action_space)

    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else self._seeds
        obs, info = self.envs.reset(seed=seeds)
        self._reset_seeds()
        self.reset_infos = info_rows(info, self.num_envs)
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        obs, rewards, terminated, truncated, info = self.envs.step(self._actions)
        infos = info_rows(info, self.num_envs)
        dones = np.logical_or(terminated, truncated)
        if dones.any():
            final = info_rows(info["final_info"], self.num_envs)
            for i in np.flatnonzero(dones):
                infos[i] = {**final[i], "terminal_observation": info["final_obs"][i],
                            "TimeLimit.truncated": bool(truncated[i] and not terminated[i])}
        return obs, rewards, dones, infos

    def close(self) -> None:
        self.envs.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.envs.unwrapped, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.envs.unwrapped, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        result = getattr(self.envs.unwrapped, method_name)(*method_args, **method_kwargs)
        return [result] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> Sequence[bool]:
        return [False] * len(self._get_indices(indices))
