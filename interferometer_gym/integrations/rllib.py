"""RLlib: env creators for every interferometer_gym env id, registered with ``ray.tune.register_env``.

RLlib builds its envs from its own registry, not Gymnasium's, so ``config.environment("FourArm-v1")``
needs :func:`register_envs` first. Every id Gymnasium knows from this package is registered
(:data:`interferometer_gym.REGISTERED_ENV_IDS`: the presets and ``Interferometer``, at every version). The
variant kwargs (``update``, ``device``, ``phase_range``, ``n_probes``, ``Interferometer``'s ``model``, ...)
travel in RLlib's ``env_config``::

    from ray.rllib.algorithms.ppo import PPOConfig
    from interferometer_gym.integrations.rllib import register_envs

    register_envs()
    config = PPOConfig().environment("FourArm-v1", env_config={"update": "likelihood", "n_probes": 100})

Needs the ``rllib`` extra (``pip install -e ".[rllib]"``; RLlib pins its own Gymnasium). The recipe
is in ``docs/scaling-out.md``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym

from .. import REGISTERED_ENV_IDS

__all__ = ["EnvCreator", "register_envs"]


class EnvCreator:
    """``creator(env_config) -> gymnasium.make(env_id, **env_config)``: what RLlib calls on each env runner."""

    def __init__(self, env_id: str):
        if env_id not in REGISTERED_ENV_IDS:
            raise ValueError(f"unknown env id {env_id!r}; valid: {list(REGISTERED_ENV_IDS)}")
        self.env_id = env_id

    def __call__(self, env_config: Mapping[str, Any] | None = None) -> gym.Env:
        return gym.make(self.env_id, **dict(env_config or {}))  # RLlib's EnvContext is a dict of the user's keys

    def __repr__(self) -> str:
        return f"EnvCreator({self.env_id!r})"


def register_envs() -> list[str]:
    """Register every env id (:data:`interferometer_gym.REGISTERED_ENV_IDS`) with ``ray.tune.register_env``;
    returns the names.

    Each name is the Gymnasium id; any variant is that id with its kwargs as RLlib's ``env_config``.
    """
    try:
        from ray.tune import register_env
    except ImportError as err:
        raise ImportError('RLlib integration needs Ray: pip install -e ".[rllib]" (see docs/scaling-out.md)') from err
    for env_id in REGISTERED_ENV_IDS:
        register_env(env_id, EnvCreator(env_id))
    return list(REGISTERED_ENV_IDS)
