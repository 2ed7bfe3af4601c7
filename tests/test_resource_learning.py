"""Learned policies on the resource tasks (docs/design.md §17): a few CEM iterations beat random; save and load;
the training and page scripts as a user runs them."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scripting import assert_clean_error, run_script

from baselines import make_agent
from baselines.resource_learning import ResourcePolicyAgent, load_resource_policy, train_resource_cem
from interferometer_gym.evaluation.resource import evaluate_resource

SMALL = ("MultiPassMZ-v0", {"budget": 64, "max_passes": 16, "action": "relative", "observation": "log"})


def test_a_few_cem_iterations_beat_random():
    env_id, kwargs = SMALL
    rows = []
    agent = train_resource_cem(env_id, kwargs, population=12, episodes=4, iterations=4, seed=3, log=rows.append)
    assert len(rows) == 4 and rows[-1]["fitness_elite"] >= rows[0]["fitness_mean"]
    trained = evaluate_resource(lambda env, s: agent, env_id, kwargs, n_episodes=100, batch=50)
    random = evaluate_resource(lambda env, s: make_agent("random", env, s), env_id, kwargs,
                               n_episodes=100, batch=50)
    difference = np.array(trained["squared_errors"]) - np.array(random["squared_errors"])
    assert difference.mean() < -2 * difference.std(ddof=1) / np.sqrt(difference.size)


def test_save_and_load_round_trip(tmp_path):
    env_id, kwargs = SMALL
    agent = train_resource_cem(env_id, kwargs, population=4, episodes=1, iterations=1)
    path = agent.save(tmp_path / "cem.npz")
    again = load_resource_policy(path)
    assert np.array_equal(again.params, agent.params) and again.metadata == json.loads(json.dumps(agent.metadata))
    with pytest.raises(FileExistsError, match="overwrite"):
        agent.save(path)
    obs = np.zeros((3, agent.policy.obs_dim), dtype=np.float32)
    assert np.array_equal(again.predict(obs)[0], agent.predict(obs)[0])
    with pytest.raises(ValueError, match="observation has 5 entries"):
        agent.predict(np.zeros(5))
    with pytest.raises(ValueError, match="weights"):
        ResourcePolicyAgent(np.zeros(3), agent.metadata)


@pytest.mark.parametrize("kwargs, match", [({"population": 2}, "population"), ({"iterations": 0}, "iterations"),
                                           ({"elite_fraction": 0.0}, "elite_fraction"),
                                           ({"seed": 10**6}, "training seed")])
def test_bad_training_arguments_are_refused(kwargs, match):
    with pytest.raises((TypeError, ValueError), match=match):
        train_resource_cem(*SMALL, **kwargs)


def test_train_script_refuses_bad_input(tmp_path):
    assert_clean_error(run_script("train_resource.py", "--task", "nope", "--out", tmp_path / "a.npz"), "task")
    assert_clean_error(run_script("train_resource.py", "--task", "multipass", "--population", "2",
                                  "--out", tmp_path / "a.npz"), "population")
    assert_clean_error(run_script("train_resource.py", "--task", "multipass", "--timesteps", "100",
                                  "--out", tmp_path / "a.npz"), "--timesteps applies to --agent ppo, not cem")
    assert_clean_error(run_script("train_resource.py", "--agent", "ppo", "--task", "multipass", "--iterations", "3",
                                  "--out", tmp_path / "a.npz"), "--iterations applies to --agent cem or static_sch")
    (tmp_path / "a.npz").write_text("")
    assert_clean_error(run_script("train_resource.py", "--task", "multipass", "--out", tmp_path / "a.npz"),
                       "overwrite")


@pytest.mark.slow  # a fresh interpreter and every agent on every task: runs in CI's slow step (.ci/run)
def test_page_script_quick_run_writes_all_three_files(tmp_path):
    result = run_script("resource_tasks.py", "--quick", "--out-dir", tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    page = (tmp_path / "resource-tasks.md").read_text()
    assert "## Targets" in page and "higgins_berry" in page
    assert (tmp_path / "figures" / "resource-heisenberg.png").stat().st_size > 0
    saved = json.loads((tmp_path / "resource-tasks.json").read_text())
    assert set(saved["results"]) == {"multipass", "multipass-lossy", "ramsey-T2-10"}
    again = run_script("resource_tasks.py", "--results", tmp_path / "resource-tasks.json", "--out-dir", tmp_path,
                       "--overwrite")
    assert again.returncode == 0, again.stderr[-3000:]
    assert (tmp_path / "resource-tasks.md").read_text() == page
    assert_clean_error(run_script("resource_tasks.py", "--quick", "--out-dir", tmp_path), "overwrite")
