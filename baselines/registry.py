"""Finding agents: saved files by path, shipped pretrained agents by name, simple agents by name.

Pretrained agents live in ``baselines/pretrained/`` as ``<agent>-<env id>-<update>-<device>-<phase range>.npz``
plus the ``.json`` metadata written by :meth:`Agent.save` (``scripts/train.py`` produced them; the
commands are in ``docs/agents.md``).
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

import interferometer_gym
from interferometer_gym.families import family_of_env

from .agents import Agent, RandomAgent, ZeroAgent, check_variant, env_metadata
from .bayes_design import BayesRiskAgent, InfoGainAgent
from .greedy import FisherGreedyAgent

__all__ = [
    "PRETRAINED_DIR",
    "SIMPLE_AGENTS",
    "TRAINED_AGENTS",
    "list_pretrained",
    "load_agent",
    "make_agent",
    "pretrained_path",
    "resolve_agent",
    "resolve_variant",
]

PRETRAINED_DIR = Path(__file__).parent / "pretrained"

#: Agents that need training; shipped as files.
TRAINED_AGENTS = ("cem", "ppo")

#: Agents built directly from an env: name -> factory(env, seed).
SIMPLE_AGENTS = {
    "random": lambda env, seed: RandomAgent(env.action_space, seed),
    "zero": lambda env, seed: ZeroAgent(env),
    "fisher_greedy": lambda env, seed: FisherGreedyAgent(env, seed=seed),
    "bayes_risk": lambda env, seed: BayesRiskAgent(env, seed=seed),
    "info_gain": lambda env, seed: InfoGainAgent(env, seed=seed),
}


def resolve_variant(env_id: str, **variant: Any) -> dict[str, Any]:
    """``env_id``, ``update``, ``device``, ``phase_range`` with the env's own defaults filled in.

    ``env_id`` is spelled as for ``gymnasium.make``: ``"FourArm-v0"`` or ``"interferometer_gym:FourArm-v0"``;
    the resolved ``env_id`` is the bare one (what agents' metadata records).
    """
    env_id = env_id.removeprefix(f"{interferometer_gym.__name__}:") if isinstance(env_id, str) else env_id
    if env_id not in interferometer_gym.ENV_IDS:
        raise ValueError(f"unknown env id {env_id!r}; valid: {list(interferometer_gym.ENV_IDS)} "
                         f"(or with the prefix '{interferometer_gym.__name__}:')")
    unknown = set(variant) - {"update", "device", "phase_range"}
    if unknown:
        raise TypeError(f"unknown variant kwarg(s) {sorted(unknown)}; valid: ['device', 'phase_range', 'update']")
    env_class = load_env_creator(gym.spec(env_id).entry_point)
    params = inspect.signature(env_class).parameters
    resolved = {"env_id": env_id}
    for key in ("update", "device", "phase_range"):
        default = params[key].default if key in params else family_of_env(env_id).default_range  # no kwarg: one range
        resolved[key] = variant.get(key, default)
    if not isinstance(resolved["device"], str):
        raise TypeError(f"pretrained agents are named by a device name, got {resolved['device']!r}")
    return resolved


def pretrained_path(agent: str, env_id: str, **variant: Any) -> Path:
    """Where the shipped ``agent`` for this env variant lives (the file may not exist)."""
    v = resolve_variant(env_id, **variant)
    return PRETRAINED_DIR / f"{agent}-{v['env_id']}-{v['update']}-{v['device']}-{v['phase_range']}.npz"


def list_pretrained() -> list[str]:
    """Stems of the shipped pretrained agents."""
    return sorted(p.stem for p in PRETRAINED_DIR.glob("*.npz"))


def load_agent(name_or_path: str | Path, env_id: str | None = None, env: Any = None, **variant: Any) -> Agent:
    """A saved agent (a path to its ``.npz``) or a shipped pretrained one (``"cem"``/``"ppo"`` + env id + variant).

    ``load_agent("cem", "FourArm-v0")`` (or ``"interferometer_gym:FourArm-v0"``, as for ``gymnasium.make``),
    ``load_agent("cem", "FourArm-v0", update="learned")``,
    ``load_agent("runs/cem/agent.npz", "FourArm-v0")``. With ``env_id`` (and variant kwargs), a
    saved agent made for another env or variant raises ``ValueError``.
    """
    text = str(name_or_path)
    if text in TRAINED_AGENTS:
        if env_id is None:
            raise ValueError(f"load_agent({text!r}) needs an env id, e.g. load_agent({text!r}, 'FourArm-v0')")
        path = pretrained_path(text, env_id, **variant)
        if not path.is_file():
            raise FileNotFoundError(f"no pretrained {text!r} agent for {resolve_variant(env_id, **variant)}; "
                                    f"shipped: {list_pretrained()}")
    elif text in SIMPLE_AGENTS:
        raise ValueError(f"{text!r} needs no training and has no file; use make_agent({text!r}, env)")
    elif Path(text).suffix or Path(text).parent != Path(".") or Path(text).with_suffix(".npz").exists():
        path = Path(text)  # looks like a path: Agent.load names a missing file
    else:
        raise ValueError(f"unknown agent {text!r}: give a path to a saved agent (.npz), a pretrained agent "
                         f"{list(TRAINED_AGENTS)} with an env id, or see make_agent for {sorted(SIMPLE_AGENTS)}")
    agent = Agent.load(path, env=env)
    if env_id is not None:
        check_variant(agent.metadata, resolve_variant(env_id, **variant), what=f"agent {path}")
    return agent


def make_agent(name: str, env: Any, seed: int = 0) -> Agent:
    """Any agent by name for ``env``: a simple one (random, zero, fisher_greedy, bayes_risk, info_gain) or a pretrained one."""
    if name in SIMPLE_AGENTS:
        return SIMPLE_AGENTS[name](env, seed)
    if name in TRAINED_AGENTS:
        meta = env_metadata(env)
        return load_agent(name, meta["env_id"], env=env, update=meta["update"], device=meta["device"],
                          phase_range=meta["phase_range"])
    raise ValueError(f"unknown agent {name!r}; valid: {sorted(SIMPLE_AGENTS) + list(TRAINED_AGENTS)}")


def resolve_agent(name_or_path: str | Path, env_id: str, variant: dict[str, Any] | None = None,
                  env_kwargs: dict[str, Any] | None = None, seed: int = 0) -> Agent:
    """The agent a command line names: a simple agent made for the env, or a shipped or saved trained one.

    ``name_or_path`` is a simple agent (``random``, ``zero``, ``fisher-greedy``; ``-`` and ``_`` alike), built
    by :func:`make_agent` on ``gym.make(env_id, **variant, **env_kwargs)`` with ``seed``; otherwise a
    pretrained name or a path, loaded by :func:`load_agent` for ``env_id`` and the ``variant`` kwargs
    (``update``, ``device``, ``phase_range``) it must have been trained for.
    """
    variant, env_kwargs = dict(variant or {}), dict(env_kwargs or {})
    simple = str(name_or_path).replace("-", "_")
    if simple in SIMPLE_AGENTS:
        return make_agent(simple, gym.make(env_id, **{**variant, **env_kwargs}), seed=seed)
    return load_agent(name_or_path, env_id=env_id, **variant)
