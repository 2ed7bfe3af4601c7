"""Baseline agents for interferometer_gym: random feedback, zero control, Fisher-greedy, CEM, PPO.

All agents share one interface (:class:`baselines.agents.Agent`): SB3-style ``predict``,
``metadata`` and ``save``; :func:`load_agent` reads a saved agent or a shipped pretrained one.
"""

from .agents import AGENT_CLASSES, Agent, RandomAgent, ZeroAgent
from .cem import CEMAgent, CEMConfig, train_cem
from .greedy import FisherGreedyAgent
from .ppo import PPOAgent, PPOConfig, train_ppo
from .registry import list_pretrained, load_agent, make_agent
from .sb3_vec import SB3VecEnv, make_sb3_vec_env

__version__ = "0.1.0"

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
