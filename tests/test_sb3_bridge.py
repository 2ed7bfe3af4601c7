"""``interferometer_gym.integrations.sb3.GymnasiumVecEnv``: the native vector env through the public bridge
steps exactly as SB3's ``make_vec_env`` over single envs, refuses what it cannot bridge, and trains PPO."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env

from baselines.ppo import PPOConfig, train_ppo
from interferometer_gym.integrations.sb3 import GymnasiumVecEnv, info_rows

KWARGS = {"n_probes": 6, "n_particles": 100, "reward": "log_trace", "observation": "log", "action": "relative"}


def native(num_envs: int, autoreset_mode: str = "SameStep", **kwargs) -> gym.vector.VectorEnv:
    return gym.make_vec("FourArm-v0", num_envs=num_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=autoreset_mode, **{**KWARGS, **kwargs})


def test_bridge_steps_as_make_vec_env_over_single_envs():
    num_envs, seed = 3, 11
    bridged, single = GymnasiumVecEnv(native(num_envs)), make_vec_env(lambda: gym.make("FourArm-v0", **KWARGS),
                                                                      n_envs=num_envs)
    bridged.seed(seed)
    single.seed(seed)  # both: env i reset with seed + i, then unseeded
    np.testing.assert_array_equal(bridged.reset(), single.reset())
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(15):  # past two episode ends: the autoreset rows too
        actions = rng.uniform(-1, 1, (num_envs, 3)).astype(np.float32)
        obs, rewards, dones, infos = bridged.step(actions)
        obs_s, rewards_s, dones_s, infos_s = single.step(actions)
        np.testing.assert_array_equal(obs, obs_s)
        np.testing.assert_array_equal(rewards.astype(np.float32), rewards_s)  # DummyVecEnv keeps float32
        np.testing.assert_array_equal(dones, dones_s)
        for info, info_s, done in zip(infos, infos_s, dones, strict=True):
            assert info["qloss"] == info_s["qloss"]
            assert ("TimeLimit.truncated" in info) == done
            if done:
                assert info["TimeLimit.truncated"] == info_s["TimeLimit.truncated"]
                np.testing.assert_array_equal(info["terminal_observation"], info_s["terminal_observation"])
                ended += 1
    assert ended == 2 * num_envs
    bridged.close()


def test_bridge_refuses_other_autoreset_modes_and_non_vector_envs():
    with pytest.raises(ValueError, match="autoreset_mode='SameStep'"):
        GymnasiumVecEnv(native(2, autoreset_mode="NextStep"))
    with pytest.raises(TypeError, match=r"gymnasium\.vector\.VectorEnv"):
        GymnasiumVecEnv(gym.make("FourArm-v0"))


def test_bridge_attributes_belong_to_the_batch():
    envs = GymnasiumVecEnv(native(2))
    assert envs.get_attr("n_probes") == [6, 6] and envs.get_attr("bound", [1]) == [envs.envs.unwrapped.bound]
    assert envs.env_is_wrapped(gym.Wrapper) == [False, False]


def test_info_rows_keeps_each_key_where_its_mask_is_set_nested_too():
    info = {"a": np.array([1.0, 2.0, 3.0]), "_a": np.array([True, False, True]),
            "b": np.array([4, 5, 6]),  # no mask: every row
            "episode": {"r": np.array([0.5, 0.0, 0.0]), "_r": np.array([True, False, False])},
            "_episode": np.array([True, False, False]), "final_obs": np.zeros(3), "final_info": {}}
    assert info_rows(info, 3) == [{"a": 1.0, "b": 4, "episode": {"r": 0.5}}, {"b": 5}, {"a": 3.0, "b": 6}]


def test_ppo_trains_on_make_vec_through_the_bridge_seeded():
    config = PPOConfig(num_envs=4, n_steps=6, batch_size=12, total_timesteps=48, vec_env="make_vec")
    first, second = (train_ppo("FourArm-v0", KWARGS, config, seed=3) for _ in range(2))
    assert first.metadata["config"]["vec_env"] == "make_vec" and first.metadata["budget"]["env_steps"] == 48
    assert (first.metadata["observation"], first.metadata["action"], first.metadata["reward"]) == (
        "log", "relative", "log_trace")
    obs = np.zeros((2, first.metadata["obs_dim"]), dtype=np.float32)
    np.testing.assert_array_equal(first.act(obs, True), second.act(obs, True))  # seeded: the same agent twice
