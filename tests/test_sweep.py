"""The sweep's pure parts: search spaces, trial configs, the validation protocol, the ranking.

The end-to-end sweep on Ray is in test_distributed.py (which starts Ray once for its module).
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from baselines.cem import CEMConfig
from baselines.ppo import PPOConfig
from baselines.sweep import ValidationProtocol, agent_config, rank_configs, summary_table, trial_configs


@given(st.dictionaries(st.sampled_from(["sigma0", "episodes", "hidden", "budget"]),
                       st.lists(st.integers(1, 9), min_size=1, max_size=3), min_size=1))
def test_grid_is_every_combination_in_order(space):
    configs = trial_configs(space)
    assert len(configs) == math.prod(len(v) for v in space.values())
    assert all(list(c) == list(space) for c in configs)
    assert configs[0] == {k: v[0] for k, v in space.items()} and configs[-1] == {k: v[-1] for k, v in space.items()}


def test_random_search_draws_reproducibly_within_the_space():
    space = {"sigma0": {"uniform": [0.1, 0.9]}, "learning_rate": {"loguniform": [1e-4, 1e-2]},
             "episodes": {"randint": [2, 4]}, "extra_std": [0.0, 0.1]}
    configs = trial_configs(space, "random", num_samples=50, sample_seed=3)
    assert configs == trial_configs(space, "random", num_samples=50, sample_seed=3)
    assert configs != trial_configs(space, "random", num_samples=50, sample_seed=4)
    assert all(0.1 <= c["sigma0"] <= 0.9 and 1e-4 <= c["learning_rate"] <= 1e-2 for c in configs)
    assert {c["episodes"] for c in configs} == {2, 3, 4} and {c["extra_std"] for c in configs} == {0.0, 0.1}


@pytest.mark.parametrize(("space", "search", "message"), [
    ({}, "grid", "non-empty mapping"),
    ({"sigma0": 0.3}, "grid", "must be a list of values"),
    ({"sigma0": []}, "grid", "empty list"),
    ({"sigma0": {"uniform": [0, 1]}}, "grid", "must be a list of values"),
    ({"sigma0": {"normal": [0, 1]}}, "random", "or one of"),
    ({"sigma0": [0.3]}, "bayes", "unknown search"),
])
def test_bad_search_spaces_are_refused(space, search, message):
    with pytest.raises(ValueError, match=message):
        trial_configs(space, search)


def test_agent_config_derives_iterations_and_rollouts_from_the_budget():
    cem = agent_config("cem", {"population": 20, "episodes": 4, "budget": 10_000, "sigma0": 0.3}, n_probes=10)
    assert isinstance(cem, CEMConfig) and cem.iterations == 12 and cem.sigma0 == 0.3
    assert agent_config("cem", {"population": 20, "episodes": 4, "budget": 5}, n_probes=10).iterations == 1
    ppo = agent_config("ppo", {"num_envs": 8, "budget": 4000}, n_probes=10)
    assert isinstance(ppo, PPOConfig) and (ppo.n_steps, ppo.batch_size, ppo.total_timesteps) == (10, 20, 4000)
    assert agent_config("ppo", {"batch_size": 40}, n_probes=10).batch_size == 40


@pytest.mark.parametrize(("agent", "params", "message"), [
    ("sac", {}, "unknown agent 'sac'"),
    ("cem", {"sigma": 0.3}, r"unknown cem trial key\(s\) \['sigma'\]"),
    ("cem", {"iterations": 3}, "iterations follow from the budget"),
    ("ppo", {"total_timesteps": 3}, "follow from the budget"),
    ("cem", {"budget": 0}, "budget must be an integer >= 1"),
    ("cem", {"population": 5}, "at least 2 elite"),
])
def test_bad_trial_configs_are_refused(agent, params, message):
    with pytest.raises(ValueError, match=message):
        agent_config(agent, params, n_probes=10)


def test_validation_episodes_stay_below_the_evaluation_seeds():
    with pytest.raises(ValueError, match="must stay below 1000000"):
        ValidationProtocol(n_truths=300, repetitions=400)
    with pytest.raises(ValueError, match="repetitions must be an integer >= 1"):
        ValidationProtocol(repetitions=0)


def test_ranking_orders_by_mean_and_puts_failed_configs_last():
    configs = {"c0": {"sigma0": 0.3}, "c1": {"sigma0": 0.5}, "c2": {"sigma0": 0.7}}
    trials = [
        {"config_id": "c0", "seed": 1, "score": 3.0, "error": None},
        {"config_id": "c0", "seed": 2, "score": 5.0, "error": None},
        {"config_id": "c1", "seed": 1, "score": 2.0, "error": None},
        {"config_id": "c1", "seed": 2, "score": None, "error": "ValueError: boom"},
        {"config_id": "c2", "seed": 1, "score": None, "error": "ValueError: bang"},
    ]
    rows = rank_configs(configs, trials)
    assert [r["config_id"] for r in rows] == ["c1", "c0", "c2"] and [r["rank"] for r in rows] == [1, 2, 3]
    assert rows[1]["mean"] == 4.0 and rows[1]["spread"] == pytest.approx(math.sqrt(2))
    assert rows[0]["mean"] == 2.0 and math.isnan(rows[0]["spread"]) and rows[0]["failed"] == {"2": "ValueError: boom"}
    assert math.isnan(rows[2]["mean"])
    table = summary_table(rows, n_probes=10).splitlines()
    assert len(table) == 5 and "seed 2: ValueError: boom" in table[2] and "4.000 | 1.414" in table[3]
