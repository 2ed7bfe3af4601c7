"""The RLlib integration: env creators for every env id (RLlib's own part runs only where RLlib is installed)."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import interferometer_gym
from interferometer_gym.integrations.rllib import EnvCreator, register_envs
from interferometer_gym.physics import MachZehnder

#: What ``Interferometer`` needs in ``env_config``: a model and its estimation box.
USER_MODEL_CONFIG = {"model": MachZehnder(), "low": 0.0, "high": np.pi}


def test_every_registered_id_has_a_creator():
    assert set(interferometer_gym.REGISTERED_ENV_IDS) == {
        *interferometer_gym.VERSIONED_ENV_IDS, *interferometer_gym.GENERAL_ENV_IDS}
    assert {"FourArm-v1", "MZ-v1", "Interferometer-v1"} <= set(interferometer_gym.REGISTERED_ENV_IDS)


@pytest.mark.parametrize("env_id", interferometer_gym.VERSIONED_ENV_IDS)
def test_creator_builds_the_variant_from_env_config(env_id):
    env = EnvCreator(env_id)({"n_probes": 4, "device": "imperfect"})
    assert env.spec.id == env_id and env.unwrapped.n_probes == 4 and env.unwrapped.variant.device_name == "imperfect"
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert EnvCreator(env_id)(None).unwrapped.variant.device_name == "ideal"


@pytest.mark.parametrize("env_id", interferometer_gym.GENERAL_ENV_IDS)
def test_creator_builds_a_user_model_env_from_env_config(env_id):
    env = EnvCreator(env_id)({**USER_MODEL_CONFIG, "n_probes": 3})
    assert env.spec.id == env_id and env.unwrapped.n_probes == 3
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    for _ in range(3):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
    assert np.isfinite(reward) and (terminated or truncated)


def test_creator_refuses_unknown_ids_and_kwargs():
    with pytest.raises(ValueError, match="unknown env id 'CartPole-v1'"):
        EnvCreator("CartPole-v1")
    with pytest.raises(TypeError, match="no_such_kwarg"):
        EnvCreator("FourArm-v1")({"no_such_kwarg": 1})


def test_register_without_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray.tune", None)
    with pytest.raises(ImportError, match=r'pip install -e "\.\[rllib\]"'):
        register_envs()


@pytest.mark.parametrize(("env_id", "env_config"), [("FourArm-v1", {}), ("Interferometer-v1", USER_MODEL_CONFIG)])
def test_rllib_env_runner_samples_registered_envs(env_id, env_config):
    pytest.importorskip("ray.rllib.algorithms.ppo", reason="RLlib is not installed (the rllib extra)")
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    assert register_envs() == list(interferometer_gym.REGISTERED_ENV_IDS)
    config = (PPOConfig().environment(env_id, env_config={**env_config, "n_probes": 5})
              .env_runners(num_envs_per_env_runner=2))
    episodes = SingleAgentEnvRunner(config=config).sample(num_episodes=2, random_actions=True)
    assert [len(e) for e in episodes] == [5, 5]
    assert all(np.isfinite(e.get_return()) for e in episodes)
