"""Baseline agents for interferometer_gym: random feedback, zero control, Fisher-greedy, Bayes risk,
information gain, CEM, PPO.

All agents share one interface (:class:`baselines.agents.Agent`): SB3-style ``predict``,
``metadata`` and ``save``; :func:`load_agent` reads a saved agent or a shipped pretrained one.

``import baselines`` imports no submodule: each public name is imported on first access (PEP 562), so
the package costs nothing until it is used, and torch and stable-baselines3 load only with the PPO
agent (:func:`load_agent` imports the PPO module when it reads a saved PPO agent).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # imported lazily below; named here for type checkers and IDEs
    from .agents import AGENT_CLASSES, Agent, RandomAgent, ZeroAgent
    from .bayes_design import BayesRiskAgent, InfoGainAgent
    from .cem import CEMAgent, CEMConfig, train_cem
    from .greedy import FisherGreedyAgent
    from .ppo import PPOAgent, PPOConfig, train_ppo
    from .registry import list_pretrained, load_agent, make_agent

__version__ = "0.1.0"

#: Public names -> the submodule defining them, imported on first access.
LAZY_ATTRIBUTES = {
    "AGENT_CLASSES": ".agents",
    "Agent": ".agents",
    "RandomAgent": ".agents",
    "ZeroAgent": ".agents",
    "BayesRiskAgent": ".bayes_design",
    "InfoGainAgent": ".bayes_design",
    "CEMAgent": ".cem",
    "CEMConfig": ".cem",
    "train_cem": ".cem",
    "FisherGreedyAgent": ".greedy",
    "PPOAgent": ".ppo",
    "PPOConfig": ".ppo",
    "train_ppo": ".ppo",
    "list_pretrained": ".registry",
    "load_agent": ".registry",
    "make_agent": ".registry",
}
#: Modules whose agent classes register in ``AGENT_CLASSES`` when imported (PPO registers on demand).
_AGENT_MODULES = (".registry", ".cem")

__all__ = [
    "AGENT_CLASSES",
    "Agent",
    "BayesRiskAgent",
    "CEMAgent",
    "CEMConfig",
    "FisherGreedyAgent",
    "InfoGainAgent",
    "PPOAgent",
    "PPOConfig",
    "RandomAgent",
    "ZeroAgent",
    "list_pretrained",
    "load_agent",
    "make_agent",
    "train_cem",
    "train_ppo",
]


def __getattr__(name: str) -> Any:
    if name in LAZY_ATTRIBUTES:
        if name == "AGENT_CLASSES":  # the registry is complete once every agent module is imported
            for module in _AGENT_MODULES:
                importlib.import_module(module, __name__)
        value = getattr(importlib.import_module(LAZY_ATTRIBUTES[name], __name__), name)
        globals()[name] = value  # later accesses skip this hook
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(LAZY_ATTRIBUTES))
