"""A user's ``ResourceModel`` on ``Interferometer-v1`` (issue 33 item 7; docs/design.md §17, docs/own-interferometer.md
§6): the resource env of that model, through the shared mechanism. Gymnasium's and SB3's checkers, vector == single,
pickling, seeded determinism, the agents and the evaluator; a user model with a shipped family's physics gives that
family's numbers exactly; the probe-count path of the id is unchanged; bad models and kwargs get errors naming them."""

from __future__ import annotations

import json
import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from test_resource_envs import _episode, _script
from test_vector_parity import assert_identical

import interferometer_gym  # noqa: F401  (registers the ids)
from baselines import load_agent, make_agent
from baselines.registry import resolve_resource_agent
from baselines.resource_learning import (
    StaticScheduleAgent,
    load_resource_policy,
    train_resource_cem,
    train_static_schedule,
)
from interferometer_gym.circular import TWO_PI
from interferometer_gym.envs import InterferometerEnv, InterferometerV1Env, UserResourceEnv, UserResourceVectorEnv
from interferometer_gym.envs.base import versioned_class
from interferometer_gym.evaluation import EVALUATION_SEED, evaluate, evaluate_resource, rollout_qloss
from interferometer_gym.evaluation.resource import resource_config, resource_results
from interferometer_gym.physics import MachZehnder
from interferometer_gym.resource_families import MultiPassModel, RamseyModel, ResourceModel


class TwoPassLossy(ResourceModel):
    """A photon that passes the phase once or twice, losing 5 % per pass, seen with visibility 0.9: the multi-pass
    family's physics written by a user (``r_max = 2``)."""

    outcome_labels = ("0", "1", "lost")
    lost = 2
    resources = ("passes",)
    integer = circular = True
    low, high, r_min, r_max = 0.0, TWO_PI, 1.0, 2.0

    def fringe(self, r):
        survive = 0.95**r
        half = 0.5 * survive
        zero = np.zeros_like(r)
        return (np.stack([half, half, 1.0 - survive], axis=-1),
                np.stack([0.9 * half, -0.9 * half, zero], axis=-1))


class Qubit(ResourceModel):
    """A Ramsey qubit with Gaussian dephasing (T2 = 12) and a read-out error of 3 %; omega in [0.2, 0.7]."""

    outcome_labels = ("0", "1")
    resources = ("time", "shots")
    low, high, r_min, r_max = 0.2, 0.7, 0.5, 40.0

    def fringe(self, t):
        b0 = 0.97 * np.exp(-((t / 12.0) ** 2)) / 2
        a0 = np.full_like(t, 0.5)
        return np.stack([a0, a0], axis=-1), np.stack([b0, -b0], axis=-1)


class BoxPasses(TwoPassLossy):
    """Up to 8 passes through a phase known to lie in [0.5, 1.5] (a box: the exact grid posterior)."""

    circular = False
    low, high, r_max = 0.5, 1.5, 8.0


class MyMultiPass(ResourceModel):
    """``MultiPassModel``'s physics (``P(0) = T^k (1 + V cos x) / 2``, lost ``1 - T^k``) in a user's own code."""

    outcome_labels = ("0", "1", "lost")
    lost = 2
    resources = ("passes",)
    integer = circular = True
    low, high, r_min = 0.0, TWO_PI, 1.0

    def __init__(self, visibility, transmission, max_passes):
        self.visibility, self.transmission, self.r_max = visibility, transmission, float(max_passes)

    def fringe(self, r):
        survive = self.transmission**r
        half = 0.5 * survive[..., None]
        return (np.concatenate([half, half, (1.0 - survive)[..., None]], axis=-1),
                np.concatenate([half * self.visibility, -half * self.visibility, np.zeros_like(half)], axis=-1))


class MyRamsey(ResourceModel):
    """``RamseyModel``'s physics (exponential dephasing) in a user's own code."""

    outcome_labels = ("0", "1")
    resources = ("time", "shots")

    def __init__(self, T2, omega_range, t_min, t_max):
        self.T2, (self.low, self.high), self.r_min, self.r_max = T2, omega_range, t_min, t_max

    def fringe(self, t):
        contrast = np.exp(-((t / self.T2) ** 1.0))
        return np.full((*t.shape, 2), 0.5), np.stack([0.5 * contrast, -0.5 * contrast], axis=-1)


USER_CASES = [
    ({"model": TwoPassLossy(), "budget": 40}),
    ({"model": Qubit(), "budget": 120.0, "overhead": 0.5}),
    ({"model": Qubit(), "resource": "shots", "budget": 16, "action": "relative", "observation": "log"}),
    ({"model": BoxPasses(), "budget": 30, "n_grid": 256}),
]
USER_IDS = ["two_pass", "qubit_time", "qubit_shots", "box_passes"]
#: A user model with a shipped family's physics, and that family's env: the same numbers.
TWINS = [
    (MyMultiPass(0.95, 0.9, 16), "MultiPassMZ-v0", {"visibility": 0.95, "transmission": 0.9, "max_passes": 16},
     {"budget": 64}),
    (MyRamsey(10.0, (0.0, 1.0), 1.0, 50.0), "Ramsey-v0", {"T2": 10.0, "t_max": 50.0},
     {"budget": 200.0, "overhead": 1.0}),
    (MyRamsey(20.0, (0.2, 0.7), 1.0, 30.0), "Ramsey-v0", {"T2": 20.0, "omega_range": (0.2, 0.7), "t_max": 30.0},
     {"resource": "shots", "budget": 12, "drift": 4e-3}),
    (MultiPassModel(transmission=0.99, max_passes=32), "MultiPassMZ-v0", {"transmission": 0.99, "max_passes": 32},
     {"budget": 100, "action": "relative", "drift": 0.02}),
]


def make_user(**kwargs):
    return gym.make("Interferometer-v1", **kwargs)


@pytest.mark.parametrize("kwargs", USER_CASES, ids=USER_IDS)
def test_a_resource_model_makes_the_resource_env_of_that_model(kwargs):
    env = make_user(**kwargs)
    assert type(env.unwrapped) is UserResourceEnv and env.unwrapped.config.env_id == "Interferometer-v1"
    assert env.unwrapped.engine.circular == kwargs["model"].circular
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(make_user(**kwargs).unwrapped)
        sb3_check_env(make_user(**kwargs), warn=True)
    vector = gym.make_vec("Interferometer-v1", num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    assert type(vector) is UserResourceVectorEnv and vector.single_observation_space == env.observation_space


@pytest.mark.parametrize("kwargs", USER_CASES, ids=USER_IDS)
def test_budget_determinism_and_pickling(kwargs):
    env, twin = make_user(**kwargs), make_user(**kwargs)
    steps = _episode(env, 5)
    assert_identical(tuple(steps), tuple(_episode(twin, 5)))
    budget, overhead = env.unwrapped.engine.budget, kwargs.get("overhead", 0.0)
    used = [s[-1]["resource_used"] for s in steps]
    assert all(u <= budget for u in used) and 0.0 <= steps[-1][-1]["resource_left"] <= overhead
    env.reset(seed=1)
    env.step(np.array([0.3, -0.2], dtype=np.float32))
    copy = pickle.loads(pickle.dumps(env))
    action = np.array([0.5, 0.1], dtype=np.float32)
    assert_identical(env.step(action), copy.step(action))


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("kwargs", USER_CASES[:2], ids=USER_IDS[:2])
def test_native_vector_env_equals_sync_vector_env(kwargs, mode):
    native = gym.make_vec("Interferometer-v1", num_envs=3, vectorization_mode="vector_entry_point",
                          autoreset_mode=mode, **kwargs)
    sync = gym.make_vec("Interferometer-v1", num_envs=3, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": mode}, **kwargs)
    for t, (mine, theirs) in enumerate(zip(_script(native, 20, 3), _script(sync, 20, 3), strict=True)):
        assert_identical(mine, theirs, f"call {t}")


@pytest.mark.parametrize("twin", TWINS, ids=["multipass", "ramsey_time", "ramsey_shots_drift", "shipped_model"])
def test_a_user_model_with_a_shipped_familys_physics_gives_its_numbers_exactly(twin):
    model, env_id, physics, kwargs = twin
    mine, theirs = make_user(model=model, **kwargs), gym.make(env_id, **physics, **kwargs)
    assert mine.observation_space == theirs.observation_space
    for seed in (0, 7):
        assert_identical(tuple(_episode(mine, seed, seed)), tuple(_episode(theirs, seed, seed)))
    assert mine.unwrapped.limits(100.0) == theirs.unwrapped.limits(100.0)
    for name in ("sigma_inverse", "bayes_risk", "info_gain", "higgins_berry"):
        actions = []
        for env in (mine, theirs):
            env.reset(seed=3)
            agent = make_agent(name, env, seed=0)
            record = []
            for _ in range(4):
                action, _ = agent.predict(np.zeros(env.observation_space.shape))
                record.append(env.step(action))
            actions.append(tuple(record))
        assert_identical(*actions, name)


def test_the_agents_act_and_the_resource_evaluator_runs_a_user_model():
    kwargs = {"model": Qubit(), "budget": 200.0}
    runs = {name: evaluate_resource(lambda envs, seed, name=name: make_agent(name, envs, seed), "Interferometer-v1",
                                    kwargs, n_episodes=24, batch=12)
            for name in ("random", "higgins_berry", "sigma_inverse", "bayes_risk", "info_gain", "pgh", "exp_sparse")}
    for run in runs.values():
        assert run["n_episodes"] == 24 and math.isfinite(run["rmse"]) and run["limits"]["fisher_rate"] > 0
    for name in ("higgins_berry", "bayes_risk", "info_gain", "exp_sparse"):  # 2x or more better here; sigma_inverse
        assert runs[name]["rmse"] < 0.6 * runs["random"]["rmse"], name  # and pgh are within their errors of random
    config = resource_config("Interferometer-v1", kwargs)
    assert config.kind == "Interferometer" and config.resource_model is kwargs["model"]
    with pytest.raises(ValueError, match="evaluate_resource"):
        resource_results(lambda envs, seed: make_agent("random", envs, seed), "Interferometer-v1", kwargs,
                         agent_name="random", n_episodes=2)
    random = make_agent("random", make_user(**kwargs))
    with pytest.raises(ValueError, match="evaluate_resource"):  # the probe-count evaluator refuses it by name
        evaluate(random, "Interferometer-v1", kwargs, truths=np.array([[0.3], [0.4]]), repetitions=1)
    with pytest.raises(ValueError, match="evaluate_resource"):
        rollout_qloss(random, "Interferometer-v1", kwargs, np.array([[0.3]]), 2, seed=EVALUATION_SEED)
    env = make_user(**kwargs)
    for name in ("cem", "static_schedule"):
        with pytest.raises(ValueError, match=f"no '{name}' is shipped for Interferometer-v1"):
            make_agent(name, env)


def _paired_gain(agent_factory, other_factory, kwargs, n_episodes=60) -> tuple[float, float]:
    """Mean and standard error of the paired difference of squared errors (the same truths) of two agents."""
    mine, theirs = (evaluate_resource(factory, "Interferometer-v1", kwargs, n_episodes=n_episodes, batch=20)
                    for factory in (agent_factory, other_factory))
    difference = np.array(mine["squared_errors"]) - np.array(theirs["squared_errors"])
    return difference.mean(), difference.std(ddof=1) / np.sqrt(difference.size)


def test_agents_trained_on_a_user_model_beat_random_and_come_back_by_path(tmp_path):
    """A few CEM iterations and a static schedule trained on a user's model, through the public functions, beat
    random; the saved policy records its model's class and comes back by path through the command lines' resolver,
    which refuses it on a model of another class."""
    kwargs = {"model": Qubit(), "budget": 120.0}
    policy = train_resource_cem("Interferometer-v1", kwargs, population=12, iterations=4, episodes=6, seed=1)
    schedule = train_static_schedule("Interferometer-v1", kwargs, population=12, iterations=4, episodes=6, seed=1)
    random = lambda envs, seed: make_agent("random", envs, seed)  # noqa: E731
    for factory in (lambda envs, seed: policy, lambda envs, seed: StaticScheduleAgent(envs, schedule["params"], seed)):
        gain, se = _paired_gain(factory, random, kwargs)
        assert gain < -2 * se
    path = policy.save(tmp_path / "qubit_cem")
    assert json.loads(path.with_suffix(".json").read_text())["env_kwargs"]["model"] == "Qubit"
    factory, metadata, env_kwargs = resolve_resource_agent(str(path), "Interferometer-v1", kwargs)
    again = factory(None, 0)
    assert np.array_equal(again.params, policy.params) and metadata["agent"] == "cem"
    assert env_kwargs["model"] is kwargs["model"]
    with pytest.raises(ValueError, match="trained on the model 'Qubit', this env's model is 'TwoPassLossy'"):
        resolve_resource_agent(str(path), "Interferometer-v1", {"model": TwoPassLossy(), "budget": 40})
    assert np.array_equal(load_resource_policy(path).params, policy.params)
    with pytest.raises(ValueError, match=r"a user's model.*load_resource_policy"):  # not "unknown env id"
        load_agent(str(path), "Interferometer-v1")
    assert np.array_equal(load_agent(str(path), env=make_user(**kwargs)).params, policy.params)  # by its env
    with pytest.raises(ValueError, match="trained on the model 'Qubit'"):
        load_agent(str(path), env=make_user(model=TwoPassLossy(), budget=40))
    shipped = load_agent("cem", env=gym.make("MultiPassMZ-v0"))  # a shipped family's env: its shipped policy
    assert np.array_equal(shipped.params, load_agent("cem", "MultiPassMZ-v0").params)


def test_an_interferometer_model_on_v1_is_unchanged():
    """``Interferometer-v1`` with an ``InterferometerModel``: the class it was before (v0's at version 1)."""
    before = versioned_class(InterferometerEnv, 1)
    kwargs = {"model": MachZehnder(), "low": 0.0, "high": np.pi, "n_probes": 12}
    env = gym.make("Interferometer-v1", **kwargs)
    assert type(env.unwrapped) is InterferometerV1Env and env.unwrapped.version == 1
    old = before(**kwargs)
    for seed in (0, 4):
        rng = [np.random.default_rng(seed) for _ in range(2)]
        runs = []
        for e, r in zip((env.unwrapped, old), rng, strict=True):
            run = [e.reset(seed=seed)]
            run += [e.step(r.uniform(-1, 1, 1).astype(np.float32)) for _ in range(12)]
            runs.append(tuple(run))
        assert_identical(*runs)
    twin = pickle.loads(pickle.dumps(env.unwrapped))
    assert type(twin) is InterferometerV1Env


class NoResource(Qubit):
    resources = ()


def _with(**attrs):
    return type("Bad", (Qubit,), attrs)()


class WrongSum(Qubit):
    def fringe(self, t):
        a, b = super().fringe(t)
        return 0.9 * a, 0.9 * b


class WrongBeyond(Qubit):
    """Right on the grid it is checked on when the env is built (257 log-spaced times), wrong for t in
    (3.29, 3.31)."""

    def fringe(self, t):
        a, b = super().fringe(t)
        return np.where((np.abs(np.asarray(t) - 3.3) < 0.01)[..., None], a + 0.2, a), b


@pytest.mark.parametrize("kwargs, error, match", [
    ({"model": 3}, TypeError, "InterferometerModel .* or .*ResourceModel"),
    ({"model": Qubit(), "n_probes": 10}, TypeError, r"takes no \['n_probes'\].*InterferometerModel"),
    ({"model": Qubit(), "low": 0.0}, TypeError, r"takes no \['low'\]"),
    ({"model": MachZehnder(), "low": 0.0, "high": 1.0, "budget": 5}, TypeError,
     r"takes no \['budget'\].*ResourceModel"),
    ({"model": Qubit(), "nope": 1}, TypeError, r"unknown kwarg\(s\) \['nope'\]"),
    ({"model": NoResource()}, ValueError, "NoResource.resources must declare what a probe spends"),
    ({"model": _with(resources=("energy",))}, ValueError, "resources must declare"),
    ({"model": _with(resources=("passes",))}, ValueError, "spends 'passes'.*integer = True"),
    ({"model": _with(integer=True)}, ValueError, "spends 'time'.*integer = False"),
    ({"model": _with(circular=True)}, ValueError, "circular = True needs"),
    ({"model": _with(low=1.0)}, ValueError, "low < high"),
    ({"model": _with(r_min=50.0)}, ValueError, "r_min <= r_max"),
    ({"model": _with(high=float("nan"))}, ValueError, "Bad.high must be a finite number"),
    ({"model": _with(outcome_labels=("only",))}, ValueError, "at least two outcomes"),
    ({"model": _with(lost=5)}, ValueError, "Bad.lost"),
    ({"model": WrongSum()}, ValueError, "WrongSum.fringe returned probabilities that do not sum to 1"),
    ({"model": Qubit(), "resource": "passes"}, ValueError, "resource"),
    ({"model": Qubit(), "resource": "shots", "budget": 10, "overhead": 1.0}, ValueError, "overhead"),
    ({"model": TwoPassLossy(), "n_grid": 64}, ValueError, "n_grid applies to a parameter on a box"),
    ({"model": TwoPassLossy(), "budget": 10.5}, TypeError, "budget must be an integer"),
    ({"model": Qubit(), "budget": -1.0}, ValueError, "budget"),
])
def test_bad_models_and_kwargs_are_refused_by_name(kwargs, error, match):
    with pytest.raises(error, match=match):
        make_user(**kwargs)
    with pytest.raises(error, match=match):
        gym.make_vec("Interferometer-v1", num_envs=2, vectorization_mode="vector_entry_point", **kwargs)


def test_a_fringe_wrong_where_a_probe_enters_is_caught_and_the_failed_step_changes_nothing():
    env, twin = make_user(model=WrongBeyond(), budget=50.0), make_user(model=Qubit(), budget=50.0)
    engine = env.unwrapped.engine
    for e in (env, twin):
        e.reset(seed=2)
    bad = engine.actions_of([3.3], [0.0])[0]
    with pytest.raises(ValueError, match=r"WrongBeyond.fringe returned a probability .* at r = 3.3"):
        env.step(bad)
    ok = np.array([0.2, 0.2], dtype=np.float32)
    assert_identical(env.step(ok), twin.step(ok))
    assert isinstance(RamseyModel(), ResourceModel)


class SkewedQubit(Qubit):
    """Read-out errors of 0 % and 30 %: the fringe is asymmetric, its information peaks away from ``cos x = 0``."""

    def fringe(self, t):
        b0 = 0.7 * np.exp(-t / 12.0) / 2
        a0 = np.full_like(t, 0.3 + 0.35)
        return np.stack([a0, 1.0 - a0], axis=-1), np.stack([b0, -b0], axis=-1)


def test_a_user_models_best_fisher_is_the_maximum_over_the_control_phase():
    model, r = SkewedQubit(), np.array([0.7, 3.0, 12.0])
    a, b = model.fringe(r)
    x = np.linspace(1e-9, np.pi - 1e-9, 400001)
    p = a[:, None, :] + b[:, None, :] * np.cos(x)[None, :, None]
    brute = r**2 * ((b[:, None, :] * np.sin(x)[None, :, None]) ** 2 / p).sum(axis=-1).max(axis=1)
    quadrature = r**2 * (b**2 / a).sum(axis=-1)
    assert np.all(brute > quadrature * (1 + 1e-3))  # the quadrature point is not the best here
    assert np.allclose(model.best_fisher(r), brute, rtol=1e-8, atol=0)
    ts = np.geomspace(0.5, 40.0, 2001)  # a time budget: a probe costs its t
    a, b = model.fringe(ts)
    quadrature_rate = (ts * (b**2 / a).sum(axis=-1)).max()
    bound = make_user(model=model, budget=100.0).unwrapped.limits(100.0)["fisher_rate"]
    assert bound < 1.0 / math.sqrt(100.0 * quadrature_rate) * (1 - 1e-3)  # the limit reads the best phase
