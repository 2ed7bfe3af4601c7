"""The agent registry: one :class:`AgentEntry` per agent, the one place an agent is declared.

An entry names the agent (its key here, the ``"agent"`` of its saved metadata and the ``name`` of its class;
command lines also take ``-`` for ``_``), where its class lives (``"module:Class"``, imported only when the
agent is used, so ``import baselines`` stays light and torch loads only with PPO), how it is had (a *simple*
agent is built for an env, ``make_agent``; a *trained* one is trained by ``scripts/train.py`` or
``scripts/sweep.py`` and shipped as files, ``load_agent``) and which envs it serves (``serves``): the
probe-count envs (:data:`PROBE`: the families' presets, ``Interferometer-v*``, the tracking tasks), whose agents
are :data:`AGENTS`, or the resource envs (:data:`RESOURCE`: ``MultiPassMZ-v0``, ``Ramsey-v0``, docs/design.md
§17), whose agents are :data:`RESOURCE_AGENTS`. A name is unique among the agents of one kind of env:
``bayes_risk`` is one agent on the probe-count envs and another on the resource envs, and ``make_agent``,
``load_agent`` and ``resolve_agent`` pick the entry of the env's kind (``baselines.registry.env_tier``) and
refuse an agent that does not serve it, naming those that do. ``Agent.load``, the agent classes among
``baselines``' lazy names and the ``--agent`` choices of the scripts read the tables too. This module imports
nothing, so that ``import baselines`` can read it.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

__all__ = [
    "AGENTS",
    "AGENT_TABLES",
    "CALLABLE_PATTERN",
    "PROBE",
    "RESOURCE",
    "RESOURCE_AGENTS",
    "TIERS",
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

#: The kinds of env an agent serves (an entry's ``serves``): the probe-count envs, whose probes all cost one, and
#: the resource envs, whose probes choose the resource they spend.
PROBE, RESOURCE = "probe", "resource"
#: Each kind, as errors name it.
TIERS = {PROBE: "the probe-count envs", RESOURCE: "the resource envs"}

#: ``build(cls, env, seed) -> agent``: how ``make_agent`` builds a simple agent from its imported class.
Builder = Callable[[type, Any, int], Any]


@dataclass(frozen=True)
class AgentEntry:
    """One agent: ``name``, ``target`` (``"module:Class"``), ``trained`` (trained and shipped as files),
    for a simple agent ``build`` (None: ``cls(env, seed=seed)``), and the kind of env it ``serves``
    (:data:`PROBE` or :data:`RESOURCE`)."""

    name: str
    target: str
    trained: bool = False
    build: Builder | None = None
    serves: str = PROBE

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
        if self.serves not in TIERS:
            raise ValueError(f"agent {self.name!r}: serves must be one of {list(TIERS)}, got {self.serves!r}")

    @property
    def module(self) -> str:
        """The module that defines the agent's class."""
        return self.target.partition(":")[0]

    @property
    def class_name(self) -> str:
        """The agent class's name in :attr:`module`."""
        return self.target.partition(":")[2]


_TABLES: dict[str, dict[str, AgentEntry]] = {tier: {} for tier in TIERS}
#: The agents of each kind of env by name, in registration order (read-only views; :func:`register_agent` adds).
AGENT_TABLES = MappingProxyType({tier: MappingProxyType(table) for tier, table in _TABLES.items()})
#: The agents of the probe-count envs.
AGENTS = AGENT_TABLES[PROBE]
#: The agents of the resource envs (``baselines.resource_agents``, ``baselines.resource_learning``).
RESOURCE_AGENTS = AGENT_TABLES[RESOURCE]


def register_agent(entry: AgentEntry) -> AgentEntry:
    """Add ``entry`` to the agents of the envs it serves; ``ValueError`` when its name is registered already for
    those envs, or its class under another name (one class may serve both kinds of env under its one name, as PPO
    does: saved files name the class by its name)."""
    if not isinstance(entry, AgentEntry):
        raise TypeError(f"register_agent takes an AgentEntry, got {type(entry).__name__}")
    table = _TABLES[entry.serves]
    if entry.name in table:
        raise ValueError(f"agent {entry.name!r} is registered already (as {table[entry.name].target}); "
                         f"unregister_agent({entry.name!r}) first")
    same_class = [e.name for t in _TABLES.values() for e in t.values()
                  if e.target == entry.target and e.name != entry.name]
    if same_class:
        raise ValueError(f"{entry.target} is registered already as agent {same_class[0]!r}")
    table[entry.name] = entry
    return entry


def unregister_agent(name: str, serves: str = PROBE) -> AgentEntry:
    """Remove the agent ``name`` of the envs ``serves`` names and return its entry."""
    entry = agent_entry(name, serves)
    del _TABLES[serves][name]
    return entry


def agent_entry(name: str, serves: str = PROBE) -> AgentEntry:
    """The entry of the agent ``name`` of the envs ``serves`` names; ``ValueError`` naming the agents that serve
    them otherwise (and, for an agent of the other kind of env, which envs it serves)."""
    if serves not in TIERS:
        raise ValueError(f"serves must be one of {list(TIERS)}, got {serves!r}")
    table = _TABLES[serves]
    if name in table:
        return table[name]
    elsewhere = [tier for tier, other in _TABLES.items() if name in other]
    if elsewhere:
        raise ValueError(f"agent {name!r} serves {TIERS[elsewhere[0]]}, not {TIERS[serves]}; the agents of "
                         f"{TIERS[serves]}: {sorted(table)}")
    raise ValueError(f"unknown agent {name!r}; known agents: {sorted(table)}")


def agent_names(trained: bool | None = None, serves: str | None = None) -> list[str]:
    """Registered agent names in registration order: all, or only the trained (True) or simple (False) ones; of the
    envs ``serves`` names, or of every kind (the probe-count envs' first, each name once)."""
    tables = [_TABLES[serves]] if serves is not None else list(_TABLES.values())
    names = [name for table in tables for name, entry in table.items() if trained is None or entry.trained == trained]
    return list(dict.fromkeys(names))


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

# -- the resource envs' agents (docs/resource-tasks.md; docs/design.md §17) -------------------------------------
register_agent(AgentEntry("random", "baselines.resource_agents:RandomAgent", serves=RESOURCE))
register_agent(AgentEntry("higgins_berry", "baselines.resource_agents:HigginsBerryAgent", serves=RESOURCE))
register_agent(AgentEntry("sigma_inverse", "baselines.resource_agents:SigmaInverseAgent", serves=RESOURCE))
register_agent(AgentEntry("pgh", "baselines.resource_agents:PGHAgent", serves=RESOURCE))
register_agent(AgentEntry("exp_sparse", "baselines.resource_agents:ExpSparseAgent", serves=RESOURCE))
register_agent(AgentEntry("bayes_risk", "baselines.resource_agents:BayesRiskAgent", serves=RESOURCE))
register_agent(AgentEntry("info_gain", "baselines.resource_agents:InfoGainAgent", serves=RESOURCE))
register_agent(AgentEntry("static_schedule", "baselines.resource_learning:StaticScheduleAgent", serves=RESOURCE,
                          # trained offline, but built on the env (it counts its probes) from its shipped parameters
                          build=lambda cls, env, seed: cls.shipped(env, seed)))
register_agent(AgentEntry("cem", "baselines.resource_learning:ResourcePolicyAgent", trained=True, serves=RESOURCE))
# the probe-count envs' PPO agent, trained on a resource task by baselines.resource_learning.train_resource_ppo
register_agent(AgentEntry("ppo", "baselines.ppo:PPOAgent", trained=True, serves=RESOURCE))
