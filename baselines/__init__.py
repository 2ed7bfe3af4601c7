"""Baseline agents for interferometer_gym: random feedback, zero control, Fisher-greedy, Bayes risk,
information gain, CEM, PPO.

All agents share one interface (:class:`baselines.agents.Agent`): SB3-style ``predict``,
``metadata`` and ``save``; :func:`load_agent` reads a saved agent or a shipped pretrained one.

``import baselines`` imports only the agent registry (``baselines.catalog``, which imports nothing): each
other public name is imported on first access (PEP 562), so the package costs nothing until it is used, and
torch and stable-baselines3 load only with the PPO agent (:func:`load_agent` imports the PPO module when it
reads a saved PPO agent). The agent classes among these names are the registry's.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from .catalog import AGENTS, AgentEntry, register_agent, unregister_agent

if TYPE_CHECKING:  # imported lazily below; named here for type checkers and IDEs (the shipped agent classes
    # too, which at run time come from the registry: "X as X" marks them re-exported)
    from .agents import Agent
    from .agents import RandomAgent as RandomAgent
    from .agents import ZeroAgent as ZeroAgent
    from .bayes_design import BayesRiskAgent as BayesRiskAgent
    from .bayes_design import InfoGainAgent as InfoGainAgent
    from .cem import CEMAgent as CEMAgent
    from .cem import CEMConfig, train_cem
    from .greedy import FisherGreedyAgent as FisherGreedyAgent
    from .ppo import PPOAgent as PPOAgent
    from .ppo import PPOConfig, train_ppo
    from .registry import list_pretrained, load_agent, make_agent, save_sb3

__version__ = "0.1.0"

#: Public names -> the module defining them, imported on first access; the agent classes come from the registry.
LAZY_ATTRIBUTES = {
    "Agent": ".agents",
    "CEMConfig": ".cem",
    "train_cem": ".cem",
    "PPOConfig": ".ppo",
    "train_ppo": ".ppo",
    "list_pretrained": ".registry",
    "load_agent": ".registry",
    "make_agent": ".registry",
    "save_sb3": ".registry",
}
_AGENT_CLASSES = {entry.class_name: entry.module for entry in AGENTS.values()}
LAZY_ATTRIBUTES.update(_AGENT_CLASSES)

__all__ = [
    "AGENTS",
    "Agent",
    "AgentEntry",
    "CEMConfig",
    "PPOConfig",
    "list_pretrained",
    "load_agent",
    "make_agent",
    "register_agent",
    "save_sb3",
    "train_cem",
    "train_ppo",
    "unregister_agent",
    *_AGENT_CLASSES,
]


def __getattr__(name: str) -> Any:
    if name in LAZY_ATTRIBUTES:
        value = getattr(importlib.import_module(LAZY_ATTRIBUTES[name], __name__), name)
        globals()[name] = value  # later accesses skip this hook
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(LAZY_ATTRIBUTES))
