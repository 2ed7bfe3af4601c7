"""The information-gain rule and the trained static schedule on the resource tasks (docs/design.md §17): the compiled
mutual information against a direct NumPy computation, the schedule non-adaptive and within its budget, the shipped
schedules through the registry, bad input refused. (Each beats random in tests/test_resource_agents.py.)"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

from baselines import make_agent
from baselines.registry import resolve_resource_agent
from baselines.resource_agents import InfoGainAgent, entropy_series, static_schedule_of
from baselines.resource_learning import (
    RESOURCE_PRETRAINED_DIR,
    StaticScheduleAgent,
    save_static_schedule,
    shipped_schedule_params,
    train_static_schedule,
)
from interferometer_gym.evaluation.resource import TASKS
from interferometer_gym.loading import read_json

CASES = [("MultiPassMZ-v0", {"budget": 256, "max_passes": 64}),
         ("MultiPassMZ-v0", {"budget": 256, "max_passes": 64, "transmission": 0.97, "visibility": 0.9}),
         ("Ramsey-v0", {"T2": 10.0, "budget": 256.0, "t_max": 32.0}),
         ("Ramsey-v0", {"budget": 64.0, "t_max": 16.0})]  # an undamped fringe: the series cut at its harmonics


def _entropy(p):
    return -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0), axis=-1)


@pytest.mark.parametrize(("env_id", "kwargs"), CASES)
def test_the_compiled_information_is_the_mutual_information(env_id, kwargs):
    """``H(predictive) - E H(outcome | parameter)`` summed directly over a fine grid of the posterior's density."""
    env = gym.make(env_id, **kwargs)
    obs, _ = env.reset(seed=4)
    agent = make_agent("info_gain", env, seed=0)
    e = env.unwrapped.engine
    for _ in range(8):
        obs, *_ = env.step(agent.predict(obs)[0])
    post = e.posterior
    if e.circular:
        x, density = post.density(0, 2**15)  # exact at its points; h(k x + c) summed there to far below the tolerance
        w = density / density.sum()
    else:
        x, w = post.points, post.weights[0]
    n = min(len(agent.multipliers), 24)
    r, a, b = agent.multipliers[:n], agent._a[:n], agent._b[:n]
    theta = r[:, None, None] * x + agent.phases[:, None]  # (R, C, points)
    p = a[:, None, None] + b[:, None, None] * np.cos(theta)[..., None]  # (R, C, points, outcomes)
    direct = _entropy(np.einsum("j,rcjd->rcd", w, p)) - np.einsum("j,rcj->rc", w, _entropy(p))
    compiled = agent._expected_gain(0, n)
    assert compiled.shape == (n, agent.phases.size)
    tolerance = 1e-8 if e.circular or kwargs.get("T2") else 2e-5  # the undamped series' tail (MAX_BOX_HARMONICS)
    np.testing.assert_allclose(compiled, direct, rtol=0, atol=tolerance)
    assert np.all(compiled >= -1e-12) and compiled.max() <= math.log(a.shape[1])


def test_the_entropy_series_and_a_lost_photon():
    """The series sums back to the entropy; a lost photon carries no information, so with transmission ``T`` per
    pass a probe tells ``T^k`` times what it tells without loss."""
    a, b = np.array([[0.4, 0.4, 0.2]]), np.array([[0.3, -0.3, 0.0]])
    h, counts = entropy_series(a, b, 64)
    theta = np.linspace(0, 2 * np.pi, 7)
    series = h[0, 0] + 2 * np.sum(h[0, 1:counts[0] + 1, None] * np.cos(np.arange(1, counts[0] + 1)[:, None] * theta),
                                  axis=0)
    np.testing.assert_allclose(series, _entropy(a + b * np.cos(theta)[:, None]), atol=1e-9)
    gains = []
    for transmission in (1.0, 0.8):
        env = gym.make("MultiPassMZ-v0", budget=64, max_passes=8, transmission=transmission)
        env.reset(seed=0)
        gains.append(InfoGainAgent(env)._expected_gain(0, 8))  # the uniform prior, the same posterior in both
    np.testing.assert_allclose(gains[1], 0.8 ** np.arange(1, 9)[:, None] * gains[0], rtol=1e-9, atol=1e-12)
    assert gains[0].min() > 0.01


def test_a_decision_reads_the_posterior():
    env = gym.make("MultiPassMZ-v0", budget=256, max_passes=64)
    obs, _ = env.reset(seed=1, options={"true_phase": np.array([1.0])})
    agent = make_agent("info_gain", env)
    ks, terminated = [], False
    while not terminated:
        obs, _, terminated, _, info = env.step(agent.predict(obs)[0])
        ks.append(info["multiplier"])
    assert ks[0] == 1 and max(ks) > 4  # longer probes as the phase is known better (Heisenberg scaling)
    assert abs(math.remainder(info["estimate"][0] - 1.0, 2 * math.pi)) < 0.1


@pytest.mark.parametrize(("env_id", "kwargs"), CASES[::2])
def test_the_static_schedule_is_non_adaptive_and_fits_its_budget(env_id, kwargs):
    """The same probes whatever the truth and the outcomes, the episode ending on the budget."""
    runs = []
    for truth, seed in ((0.1, 0), (0.7, 1)):
        env = gym.make(env_id, **kwargs)
        obs, _ = env.reset(seed=seed, options={"true_phase": np.array([truth])})
        agent = make_agent("static_schedule", env)
        probes, outcomes, terminated = [], [], False
        while not terminated:
            obs, _, terminated, _, info = env.step(agent.predict(obs)[0])
            probes.append((info["multiplier"], info["control"]))
            outcomes.append(info["outcome"])
        assert info["resource_used"] == env.unwrapped.engine.budget
        runs.append((probes, outcomes))
    assert runs[0][0] == runs[1][0] and runs[0][1] != runs[1][1]
    engine = env.unwrapped.engine
    schedule = agent.schedule
    assert float(np.sum(engine.cost(np.array([r for r, _ in schedule])))) <= engine.budget
    assert len(runs[0][0]) in (len(schedule), len(schedule) + 1)  # past its end, its last (capped)


def test_the_schedule_of_its_parameters():
    params = {"first": 1.0, "last": 16.0, "growth": 2.0, "g": 3.0, "f": 1.0}
    schedule = static_schedule_of(params, 200.0, 1.0, 64.0, lambda r: r)
    passes = [r for r, _ in schedule]
    # K = 5 levels (1, 2, 4, 8, 16) with 7, 6, 5, 4, 3 repetitions cost 7+12+20+32+48 = 119; 81 more at 16 fit 5
    assert passes == [1.0] * 7 + [2.0] * 6 + [4.0] * 5 + [8.0] * 4 + [16.0] * 8
    assert [c for r, c in schedule if r == 2.0] == [math.pi * m / 6 for m in range(6)]
    assert static_schedule_of({**params, "last": 1000.0}, 200.0, 1.0, 64.0, lambda r: r)[-1][0] <= 64.0
    with pytest.raises(ValueError, match="growth > 1"):
        static_schedule_of({**params, "growth": 1.0}, 200.0, 1.0, 64.0, lambda r: r)
    with pytest.raises(ValueError, match=r"parameters are \['first', 'last', 'growth', 'g', 'f'\], got \['f', 'first'"):
        static_schedule_of({"first": 1.0, "f": 1.0}, 200.0, 1.0, 64.0, lambda r: r)


@pytest.mark.parametrize(("task", "kwargs"), [("multipass", {"budget": 64}), ("multipass-lossy", {}),
                                              ("ramsey-T2-10", {"budget": 64.0})])
def test_the_shipped_schedules_are_the_registrys(task, kwargs):
    """The schedule of an env's protocol task, else of the first task of its env id (another budget: the same)."""
    env_id, task_kwargs = TASKS[task]
    shipped = read_json(RESOURCE_PRETRAINED_DIR / f"static_schedule-{task}.json", "static schedule")
    assert shipped["task"] == task and shipped["env_id"] == env_id
    assert shipped["command"].startswith("python scripts/train_resource.py --agent static_schedule")
    env = gym.make(env_id, **{**task_kwargs, **kwargs})
    agent = make_agent("static_schedule", env)
    assert isinstance(agent, StaticScheduleAgent) and agent.params == shipped["params"]
    factory, metadata, _ = resolve_resource_agent("static-schedule", env_id, {**task_kwargs, **kwargs})
    assert metadata == {"agent": "static_schedule", "schedule": shipped} and factory(env, 0).params == shipped["params"]


def test_training_a_schedule_and_its_errors(tmp_path, monkeypatch):
    trained = train_static_schedule("MultiPassMZ-v0", {"budget": 64, "max_passes": 16}, population=4, episodes=2,
                                    iterations=2, seed=3)
    again = train_static_schedule("MultiPassMZ-v0", {"budget": 64, "max_passes": 16}, population=4, episodes=2,
                                  iterations=2, seed=3)
    assert trained["params"] == again["params"] and set(trained["params"]) == {"first", "last", "growth", "g", "f"}
    path = save_static_schedule(trained, tmp_path / "s.json")
    with pytest.raises(FileExistsError):
        save_static_schedule(trained, path)
    with pytest.raises(ValueError, match="absolute actions"):
        train_static_schedule("MultiPassMZ-v0", {"budget": 64, "action": "relative"}, population=4, episodes=1,
                              iterations=1)
    with pytest.raises(ValueError, match="training seed"):
        train_static_schedule("MultiPassMZ-v0", {"budget": 64}, seed=10**6)
    monkeypatch.setattr("baselines.resource_learning.RESOURCE_PRETRAINED_DIR", tmp_path / "none")
    with pytest.raises(FileNotFoundError, match="no shipped static schedule for MultiPassMZ-v0"):
        shipped_schedule_params(gym.make("MultiPassMZ-v0").unwrapped.config)
    with pytest.raises(ValueError, match="reach"):
        InfoGainAgent(gym.make("MultiPassMZ-v0", budget=16), reach=0.0)
