"""Learned policies on the resource tasks (docs/design.md §17): a few CEM iterations beat random, and so does the
imitation warm start; the regression recovers a network; save and load; the training and page scripts as a user
runs them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scripting import assert_clean_error, run_script

from baselines import make_agent
from baselines.cem import MLPPolicy
from baselines.resource_learning import (
    ResourcePolicyAgent,
    fit_policy,
    imitate_teacher,
    load_resource_policy,
    train_resource_cem,
)
from interferometer_gym.analysis.resource_tasks import targets_text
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


def _beats(agent, other, env_id, kwargs, other_kwargs) -> bool:
    """``agent``'s squared errors below ``other``'s by more than 2 SE of the paired difference (the same truths)."""
    mine = evaluate_resource(lambda env, s: agent, env_id, kwargs, n_episodes=100, batch=50)
    theirs = evaluate_resource(lambda env, s: other(env, s), env_id, other_kwargs, n_episodes=100, batch=50)
    difference = np.array(mine["squared_errors"]) - np.array(theirs["squared_errors"])
    return difference.mean() < -2 * difference.std(ddof=1) / np.sqrt(difference.size)


def test_the_imitation_warm_start_beats_random_and_records_itself():
    env_id, kwargs = SMALL
    rows = []
    params, meta = imitate_teacher(env_id, kwargs, "info_gain", episodes=60, rounds=2, epochs=400, seed=2,
                                   log=rows.append)
    assert [row["imitation_round"] for row in rows] == [0, 1] and rows[1]["samples"] > rows[0]["samples"]
    assert meta["teacher"] == "info_gain" and meta["rounds"] == 2
    agent = ResourcePolicyAgent(params, {"obs_dim": 17, "hidden": 16})
    assert _beats(agent, lambda env, s: make_agent("random", env, s), env_id, kwargs, kwargs)
    tuned = train_resource_cem(env_id, kwargs, population=4, episodes=2, iterations=1, sigma0=0.0, extra_std=0.0,
                               imitate={"teacher": "info_gain", "episodes": 60, "rounds": 2, "epochs": 400}, seed=2)
    assert np.allclose(tuned.params, params, rtol=1e-12, atol=0)  # a search of step 0 stays at the start
    assert tuned.metadata["imitation"]["teacher"] == "info_gain"


def test_a_search_continues_from_a_saved_policy():
    env_id, kwargs = SMALL
    first = train_resource_cem(env_id, kwargs, population=4, episodes=1, iterations=1, seed=4)
    again = train_resource_cem(env_id, kwargs, population=4, episodes=1, iterations=1, sigma0=0.0, extra_std=0.0,
                               warm_start=first)
    assert np.allclose(again.params, first.params, rtol=1e-12, atol=0)
    assert again.metadata["warm_start"] == first.metadata
    with pytest.raises(ValueError, match="warm_start was trained with hidden=16"):
        train_resource_cem(env_id, kwargs, population=4, episodes=1, iterations=1, hidden=8, warm_start=first)
    with pytest.raises(ValueError, match="imitate or warm_start"):
        train_resource_cem(env_id, kwargs, imitate={"teacher": "info_gain"}, warm_start=first)


def test_fit_policy_recovers_a_network():
    rng = np.random.default_rng(0)
    policy = MLPPolicy(5, 2, 8)
    truth = rng.standard_normal(policy.n_params)
    obs = rng.uniform(-1, 1, (2000, 5))
    actions = policy.actions(truth[None], obs[None])[0]
    fitted = fit_policy(obs, actions, hidden=16, epochs=1000, seed=1)
    error = ((MLPPolicy(5, 2, 16).actions(fitted[None], obs[None])[0] - actions) ** 2).mean()
    assert error < 0.03 * actions.var()  # a constant fit leaves 1 x the variance


def test_the_learned_target_compares_with_the_better_greedy_rule():
    def result(rmse):
        return {"rmse": rmse, "rmse_se": 0.1 * rmse, "rmse_over_heisenberg": rmse, "rmse_over_heisenberg_se": 0.0}

    results = {"multipass": {"bayes_risk": result(1.3), "info_gain": result(1.2), "cem": result(1.5)}}
    line = targets_text(results, ["cem"], "protocol seed")[1]
    ratio, se = 1.5 / 1.2, 1.25 * math.hypot(0.1, 0.1)
    assert line == (f"- protocol seed, `multipass`: `cem` RMSE / best greedy rule (`info_gain`) RMSE = {ratio:.3f} ± "
                    f"{se:.3f} (target: <= 1.1).")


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
    assert_clean_error(run_script("train_resource.py", "--agent", "static_schedule", "--task", "multipass",
                                  "--hidden", "8", "--out", tmp_path / "s.json"), "--hidden applies to --agent cem")
    assert_clean_error(run_script("train_resource.py", "--task", "multipass", "--imitation-rounds", "2",
                                  "--out", tmp_path / "a.npz"), "need --imitate")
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
