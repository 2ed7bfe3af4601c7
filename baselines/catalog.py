"""The agent registry: one :class:`AgentEntry` per agent, the one place an agent is declared.

An entry names the agent (its key here, the ``"agent"`` of its saved metadata and the ``name`` of its class;
command lines also take ``-`` for ``_``), where its class lives (``"module:Class"``, imported only when the
agent is used, so ``import baselines`` stays light and torch loads only with PPO) and how it is had: a
*simple* agent is built for an env (``make_agent``), a *trained* one is trained by ``scripts/train.py`` or
``scripts/sweep.py`` and shipped as files (``load_agent``). ``make_agent``, ``load_agent``, ``Agent.load``,
the agent classes among ``baselines``' lazy names and the ``--agent`` choices of the scripts all read
:data:`AGENTS`. This module imports nothing, so that ``import baselines`` can read it.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

__all__ = [
    "AGENTS",
    "CALLABLE_PATTERN",
    "AgentEntry",
    "agent_entry",
    "agent_names",
    "cli_name",
    "register_agent",
    "unregister_agent",
]

#: ``module:callable``: how an entry names its class, and how a command line names an outside agent.
CALLABLE_PATTERN = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*")
#: An agent's name: lower-case letters, digits and ``_``, starting with a letter.
NAME_PATTERN = re.compile(r"[a-z][a-z0-9_]*")

#: ``build(cls, env, seed) -> agent``: how ``make_agent`` builds a simple agent from its imported class.
Builder = Callable[[type, Any, int], Any]


@dataclass(frozen=True)
class AgentEntry:
    """One agent: ``name``, ``target`` (``"module:Class"``), ``trained`` (trained and shipped as files) and,
    for a simple agent, ``build`` (None: ``cls(env, seed=seed)``)."""

    name: str
    target: str
    trained: bool = False
    build: Builder | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not NAME_PATTERN.fullmatch(self.name):
            raise ValueError(f"an agent name is lower-case letters, digits and '_', starting with a letter; "
                             f"got {self.name!r}")
        if not isinstance(self.target, str) or not CALLABLE_PATTERN.fullmatch(self.target):
            raise ValueError(f"agent {self.name!r}: target must be 'module:Class', got {self.target!r}")
        if not isinstance(self.trained, bool):
            raise TypeError(f"agent {self.name!r}: trained must be True or False, got {self.trained!r}")
        if self.build is not None and not callable(self.build):
            raise TypeError(f"agent {self.name!r}: build must be callable(cls, env, seed), got {self.build!r}")
        if self.trained and self.build is not None:
            raise ValueError(f"agent {self.name!r}: a trained agent is loaded from its files, not built; give no build")

    @property
    def module(self) -> str:
        """The module that defines the agent's class."""
        return self.target.partition(":")[0]

    @property
    def class_name(self) -> str:
        """The agent class's name in :attr:`module`."""
        return self.target.partition(":")[2]


_ENTRIES: dict[str, AgentEntry] = {}
#: Every registered agent by name, in registration order (a read-only view; :func:`register_agent` adds).
AGENTS = MappingProxyType(_ENTRIES)


def register_agent(entry: AgentEntry) -> AgentEntry:
    """Add ``entry`` to :data:`AGENTS`; ``ValueError`` when its name or class is registered already."""
    if not isinstance(entry, AgentEntry):
        raise TypeError(f"register_agent takes an AgentEntry, got {type(entry).__name__}")
    if entry.name in _ENTRIES:
        raise ValueError(f"agent {entry.name!r} is registered already (as {_ENTRIES[entry.name].target}); "
                         f"unregister_agent({entry.name!r}) first")
    same_class = [e.name for e in _ENTRIES.values() if e.target == entry.target]
    if same_class:
        raise ValueError(f"{entry.target} is registered already as agent {same_class[0]!r}")
    _ENTRIES[entry.name] = entry
    return entry


def unregister_agent(name: str) -> AgentEntry:
    """Remove the agent ``name`` from :data:`AGENTS` and return its entry."""
    entry = agent_entry(name)
    del _ENTRIES[name]
    return entry


def agent_entry(name: str) -> AgentEntry:
    """The entry of the registered agent ``name``; ``ValueError`` naming the known agents otherwise."""
    if name not in _ENTRIES:
        raise ValueError(f"unknown agent {name!r}; known agents: {sorted(_ENTRIES)}")
    return _ENTRIES[name]


def agent_names(trained: bool | None = None) -> list[str]:
    """Registered agent names in registration order: all, or only the trained (True) or simple (False) ones."""
    return [name for name, entry in _ENTRIES.items() if trained is None or entry.trained == trained]


def cli_name(name: str) -> str:
    """How command lines and results files spell an agent: ``-`` for ``_`` (``fisher-greedy``)."""
    return name.replace("_", "-")


# -- the shipped agents (docs/agents.md): one declaration each (docs/design.md §8.1) ----------------------------
register_agent(AgentEntry("random", "baselines.agents:RandomAgent",
                          # the action space of one env (a vector env's single one)
                          build=lambda cls, env, seed: cls(getattr(env, "single_action_space", env.action_space),
                                                           seed)))
register_agent(AgentEntry("zero", "baselines.agents:ZeroAgent", build=lambda cls, env, seed: cls(env)))  # no seed
register_agent(AgentEntry("fisher_greedy", "baselines.greedy:FisherGreedyAgent"))
register_agent(AgentEntry("bayes_risk", "baselines.bayes_design:BayesRiskAgent"))
register_agent(AgentEntry("info_gain", "baselines.bayes_design:InfoGainAgent"))
register_agent(AgentEntry("cem", "baselines.cem:CEMAgent", trained=True))
register_agent(AgentEntry("ppo", "baselines.ppo:PPOAgent", trained=True))
