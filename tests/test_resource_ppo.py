"""PPO on the resource tasks (docs/design.md §17): a short run beats random on a small instance; the shipped
policies load and act through the registry on both tasks; a PPO file of another env is refused, naming it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from baselines import load_agent, make_agent
from baselines.ppo import PPOAgent
from baselines.registry import PRETRAINED_DIR, resolve_resource_agent
from baselines.resource_learning import RESOURCE_PRETRAINED_DIR, load_resource_policy, train_resource_ppo
from interferometer_gym.analysis.resource_tasks import LEARNING_KWARGS, task_kwargs
from interferometer_gym.evaluation.resource import evaluate_resource

SMALL = ("MultiPassMZ-v0", {"budget": 64, "max_passes": 16, **LEARNING_KWARGS})
#: A short run: 8 rollouts of 8 envs x 128 probes.
SHORT = {"num_envs": 8, "n_steps": 128, "batch_size": 256, "total_timesteps": 8192}


@pytest.fixture(scope="module")
def small_ppo():
    rows = []
    agent = train_resource_ppo(*SMALL, seed=3, log=rows.append, **SHORT)
    return agent, rows


def test_a_short_ppo_run_beats_random(small_ppo):
    agent, rows = small_ppo
    env_id, kwargs = SMALL
    assert len(rows) == 8 and {"return_mean", "squared_error_mean", "rmse_over_heisenberg"} <= set(rows[0])
    assert agent.metadata["env_id"] == env_id and agent.metadata["env_kwargs"] == kwargs
    assert agent.metadata["budget"] == {"env_steps": 8192} and agent.metadata["config"]["gamma"] == 1.0
    trained = evaluate_resource(lambda env, s: agent, env_id, kwargs, n_episodes=100, batch=50)
    random = evaluate_resource(lambda env, s: make_agent("random", env, s), env_id, kwargs, n_episodes=100, batch=50)
    difference = np.array(trained["squared_errors"]) - np.array(random["squared_errors"])
    assert difference.mean() < -2 * difference.std(ddof=1) / np.sqrt(difference.size)


def test_a_resource_ppo_saves_and_loads_by_the_common_mechanism(small_ppo, tmp_path):
    agent, _ = small_ppo
    path = agent.save(tmp_path / "ppo.npz")
    again = load_resource_policy(path, "MultiPassMZ-v0")
    assert isinstance(again, PPOAgent) and again.metadata == load_resource_policy(path).metadata
    obs = gym.make(SMALL[0], **SMALL[1]).reset(seed=0)[0][None].repeat(3, axis=0)
    fresh = load_resource_policy(path)
    assert np.array_equal(again.predict(obs)[0], fresh.predict(obs)[0])  # the same seeded samples
    with pytest.raises(ValueError, match=r"expects observations of shape \(17,\)"):
        again.predict(np.zeros(5))
    with pytest.raises(FileExistsError, match="overwrite"):
        agent.save(path)


@pytest.mark.parametrize("task", ["multipass", "ramsey-T2-10"])
def test_the_shipped_ppo_loads_and_acts(task):
    env_id, kwargs = task_kwargs(task, learned=True)
    policy = load_agent("ppo", env_id)
    assert isinstance(policy, PPOAgent) and policy.metadata["task"] == task
    assert policy.metadata["command"].startswith(f"python scripts/train_resource.py --agent ppo --task {task} ")
    env = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    assert make_agent("ppo", env).metadata == policy.metadata
    factory, metadata, env_kwargs = resolve_resource_agent("ppo", env_id, {})
    assert metadata == policy.metadata and env_kwargs == {key: kwargs[key] for key in LEARNING_KWARGS}
    assert factory(env, 0).metadata == policy.metadata
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        actions, _ = policy.predict(obs)
        assert actions.shape == (3, 2) and np.all(np.abs(actions) <= 1.0)
        obs, _, _, _, info = env.step(actions)
    assert np.all(info["probes_used"] == 5) and np.all(info["resource_used"] > 0)


def test_a_ppo_file_of_another_env_is_refused():
    shipped = RESOURCE_PRETRAINED_DIR / "ppo-multipass.npz"
    with pytest.raises(ValueError, match=r"ppo-multipass.npz was made for env_id='MultiPassMZ-v0', not 'Ramsey-v0'"):
        load_agent(str(shipped), "Ramsey-v0")
    probe = PRETRAINED_DIR / "ppo-MZTrack-v0-likelihood-ideal-full.npz"
    with pytest.raises(ValueError, match=r"was made for env_id='MZTrack-v0', not 'MultiPassMZ-v0'"):
        load_agent(str(probe), "MultiPassMZ-v0")
    with pytest.raises(ValueError, match=r"env_id: made for 'MultiPassMZ-v0', env has 'MZ-v2'"):
        load_agent(str(shipped), "MZ-v2")
    with pytest.raises(ValueError, match=r"the shipped 'ppo' of Ramsey-v0 reads 25 observation entries, this env "
                                         r"has 22"):
        make_agent("ppo", gym.make("Ramsey-v0", t_max=50.0, **LEARNING_KWARGS))
    with pytest.raises(ValueError, match=r"the shipped 'ppo' of MultiPassMZ-v0 acts with"):
        make_agent("ppo", gym.make("MultiPassMZ-v0"))
