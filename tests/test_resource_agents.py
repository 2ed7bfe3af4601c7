"""The field's agents on the resource tasks (docs/design.md §17): each beats random on a small instance; the
Higgins-Berry schedule fits its budget; QInfer's heuristics run from the qinfer package."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from baselines import make_agent
from baselines.catalog import RESOURCE, agent_names
from baselines.resource_agents import HigginsBerryAgent, schedule_of
from interferometer_gym.evaluation.resource import evaluate_resource

SMALL = {"MultiPassMZ-v0": {"budget": 128, "max_passes": 64}, "Ramsey-v0": {"T2": 10.0, "budget": 512.0, "t_max": 64.0}}
#: Not compared: on this dephasing qubit sigma^-1 and QInfer's PGH are not clearly better than random (their times
#: soon exceed T2, where a shot carries almost nothing): paired on 200 episodes their mean squared error is random's
#: + 0.0019 +- 0.0088 and - 0.0077 +- 0.0045 (1.7 SE). Both beat random by over 5 SE on MultiPassMZ.
NOT_COMPARED = {("sigma_inverse", "Ramsey-v0"), ("pgh", "Ramsey-v0")}


def _squared_errors(name, env_id, n=100):
    result = evaluate_resource(lambda env, s: make_agent(name, env, s), env_id, SMALL[env_id],
                               n_episodes=n, batch=50)
    return np.array(result["squared_errors"])


SIMPLE = agent_names(trained=False, serves=RESOURCE)


@pytest.mark.parametrize("name, env_id", [(name, env_id) for env_id in sorted(SMALL)
                                           for name in sorted(set(SIMPLE) - {"random"})
                                           if (name, env_id) not in NOT_COMPARED])
def test_every_agent_beats_random_on_a_small_instance(name, env_id):
    """Paired on the same truths and seeds: the agent's mean squared error below random's by 2 standard errors."""
    difference = _squared_errors(name, env_id) - _squared_errors("random", env_id)
    se = difference.std(ddof=1) / np.sqrt(difference.size)
    assert difference.mean() < -2 * se, (name, env_id, difference.mean(), se)


def test_sigma_inverse_sets_one_over_sigma():
    env = gym.make("Ramsey-v0", T2=10.0, t_max=64.0)
    env.reset(seed=0)
    agent = make_agent("sigma_inverse", env)
    for _ in range(5):
        r, c = agent.controls()
        sigma = math.sqrt(env.unwrapped.engine.spread()[0])
        assert math.isclose(r[0], min(max(1 / sigma, 0.01), 64.0))
        assert math.isclose(c[0], math.pi / 2 - r[0] * env.unwrapped.engine.estimate()[0])
        env.step(env.unwrapped.engine.actions_of(r, c)[0].astype(np.float32))


def test_the_schedule_fits_its_budget_and_uses_powers_of_two():
    schedule = schedule_of(1024, 1, 1024, lambda r: r, g=5, f=2)
    passes = [r for r, _ in schedule]
    assert sum(passes) <= 1024 and set(passes) <= {2.0**j for j in range(11)}
    levels = sorted(set(passes))
    # M_j = G + F (K - 1 - j) repetitions of 2^j (the extra budget goes to single passes)
    k = len(levels)
    for j, level in enumerate(levels[1:], start=1):
        assert passes.count(level) == 5 + 2 * (k - 1 - j)
    env = gym.make("MultiPassMZ-v0")
    agent = HigginsBerryAgent(env)
    assert agent.schedule == schedule


def test_bayes_risk_reaches_the_heisenberg_scaling_regime():
    result = evaluate_resource(lambda env, s: make_agent("bayes_risk", env, s), "MultiPassMZ-v0",
                               {"budget": 256}, n_episodes=40, batch=40)
    assert result["rmse_over_heisenberg"] < 2.0, result["rmse_over_heisenberg"]
    assert result["rmse"] < result["limits"]["sql"] / 3


def test_qinfer_heuristics_run_from_the_qinfer_package():
    import qinfer

    env = gym.make_vec("Ramsey-v0", num_envs=2, vectorization_mode="vector_entry_point", budget=20.0, t_max=10.0)
    obs, _ = env.reset(seed=0)
    for name, cls in (("pgh", qinfer.PGH), ("exp_sparse", qinfer.ExpSparseHeuristic)):
        agent = make_agent(name, env)
        assert all(isinstance(h, cls) for h in agent.heuristics)
        actions, _ = agent.predict(obs)
        assert actions.shape == (2, 2) and np.all(np.abs(actions) <= 1)
    # ExpSparse: t_n = A b^n
    agent = make_agent("exp_sparse", env)
    env.step(np.zeros((2, 2), dtype=np.float32))
    r, _ = agent.controls()
    assert math.isclose(r[0], env.unwrapped.engine.r_min * 9 / 8)


def test_unknown_agent_and_wrong_env_are_refused():
    with pytest.raises(ValueError, match="Ramsey-v0: unknown agent 'nope'; known agents: \\['bayes_risk', 'cem', "
                                         "'exp_sparse', 'higgins_berry', 'info_gain'"):
        make_agent("nope", gym.make("Ramsey-v0"))
    with pytest.raises(TypeError, match="resource env"):  # built on another env without the registry
        HigginsBerryAgent(gym.make("MZ-v1"))
