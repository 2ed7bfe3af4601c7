"""Baseline agents for interferometer_gym: random feedback, zero control, Fisher-greedy, CEM, PPO.

All agents share one interface (:class:`baselines.agents.Agent`): SB3-style ``predict``,
``metadata`` and ``save``; :func:`load_agent` reads a saved agent or a shipped pretrained one.
"""

from .agents import AGENT_CLASSES, Agent, RandomAgent, ZeroAgent

__all__ = ["Agent", "RandomAgent", "ZeroAgent", "AGENT_CLASSES"]
