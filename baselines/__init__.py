"""Baseline agents for interferometer_gym: random feedback, zero control, Fisher-greedy, CEM, PPO.

All agents share one interface (:class:`baselines.agents.Agent`): SB3-style ``predict``,
``metadata`` and ``save``; :func:`load_agent` reads a saved agent or a shipped pretrained one.

``import baselines`` does not import torch or stable-baselines3: the PPO agent and the SB3 adapter
are imported on first access to their names (PEP 562), and :func:`load_agent` imports the PPO
module when it reads a saved PPO agent.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .agents import AGENT_CLASSES, Agent, RandomAgent, ZeroAgent
from .cem import CEMAgent, CEMConfig, train_cem
from .greedy import FisherGreedyAgent
from .registry import list_pretrained, load_agent, make_agent

if TYPE_CHECKING:  # imported lazily below; named here for type checkers and IDEs
    from .ppo import PPOAgent, PPOConfig, train_ppo
    from .sb3_vec import SB3VecEnv, make_sb3_vec_env

__version__ = "0.1.0"

#: Public names whose modules import torch or stable-baselines3: name -> submodule, imported on first access.
LAZY_ATTRIBUTES = {
    "PPOAgent": ".ppo",
    "PPOConfig": ".ppo",
    "train_ppo": ".ppo",
    "SB3VecEnv": ".sb3_vec",
    "make_sb3_vec_env": ".sb3_vec",
}

__all__ = [
    "AGENT_CLASSES",
    "Agent",
    "CEMAgent",
    "CEMConfig",
    "FisherGreedyAgent",
    "PPOAgent",
    "PPOConfig",
    "RandomAgent",
    "SB3VecEnv",
    "ZeroAgent",
    "list_pretrained",
    "load_agent",
    "make_agent",
    "make_sb3_vec_env",
    "train_cem",
    "train_ppo",
]


def __getattr__(name: str) -> Any:
    if name in LAZY_ATTRIBUTES:
        value = getattr(importlib.import_module(LAZY_ATTRIBUTES[name], __name__), name)
        globals()[name] = value  # later accesses skip this hook
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(LAZY_ATTRIBUTES))
