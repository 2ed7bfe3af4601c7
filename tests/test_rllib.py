"""The RLlib integration: env creators for every env id (RLlib's own part runs only where RLlib is installed)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import interferometer_gym
from interferometer_gym.integrations.rllib import EnvCreator, register_envs


@pytest.mark.parametrize("env_id", interferometer_gym.ENV_IDS)
def test_creator_builds_the_variant_from_env_config(env_id):
    env = EnvCreator(env_id)({"n_probes": 4, "device": "imperfect"})
    assert env.spec.id == env_id and env.unwrapped.n_probes == 4 and env.unwrapped.variant.device_name == "imperfect"
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert EnvCreator(env_id)(None).unwrapped.variant.device_name == "ideal"


def test_creator_refuses_unknown_ids_and_kwargs():
    with pytest.raises(ValueError, match="unknown env id 'CartPole-v1'"):
        EnvCreator("CartPole-v1")
    with pytest.raises(TypeError, match="no_such_kwarg"):
        EnvCreator("FourArm-v0")({"no_such_kwarg": 1})


def test_register_without_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray.tune", None)
    with pytest.raises(ImportError, match=r'pip install -e "\.\[rllib\]"'):
        register_envs()


def test_rllib_env_runner_samples_registered_envs():
    pytest.importorskip("ray.rllib.algorithms.ppo", reason="RLlib is not installed (the rllib extra)")
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    assert register_envs() == list(interferometer_gym.ENV_IDS)
    config = PPOConfig().environment("FourArm-v0", env_config={"n_probes": 5}).env_runners(num_envs_per_env_runner=2)
    episodes = SingleAgentEnvRunner(config=config).sample(num_episodes=2, random_actions=True)
    assert [len(e) for e in episodes] == [5, 5]
    assert all(np.isfinite(e.get_return()) for e in episodes)
