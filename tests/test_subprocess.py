"""Pickling and subprocesses: every variant pickles, and runs bit-identically in subprocess vector envs.

- A pickled and unpickled env (single and native vector) continues exactly as the original.
- Gymnasium's ``AsyncVectorEnv`` and SB3's ``SubprocVecEnv`` give bit for bit the rollouts of their
  in-process twins (``SyncVectorEnv``, ``DummyVecEnv``), run after the twin (the parent stepped the
  variant first) and before it, forked while numba's thread pool runs in the parent (the case that
  used to abort: "fork() called from a process already using GNU OpenMP"). The spawned (gymnasium)
  and forkserver (SB3's default) children, fresh interpreters of a few seconds each, are ``slow``.
"""

from __future__ import annotations

import multiprocessing
import pickle
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from typing import Any

import gymnasium as gym
import numba
import numpy as np
import pytest
from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
from variant_cases import VARIANTS

from interferometer_gym.calibration import GridSpec
from interferometer_gym.learned.table import INTERPOLATIONS, TableLikelihood
from interferometer_gym.likelihoods import PARALLEL_MIN_PARTICLES, use_parallel

N_PROBES = 3  # short episodes: the rollouts cross episode ends
NUM_ENVS = 2
STEPS = 7
LABELS = sorted(VARIANTS)


def make_env(label: str) -> gym.Env:
    env_id, kwargs = VARIANTS[label]
    return gym.make(env_id, n_probes=N_PROBES, **kwargs)


def env_factories(label: str) -> list[partial]:
    env_id, kwargs = VARIANTS[label]
    return [partial(gym.make, env_id, n_probes=N_PROBES, **kwargs)] * NUM_ENVS


def random_actions(space: gym.spaces.Box, seed: int, steps: int = STEPS) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, space.shape).astype(np.float32) for _ in range(steps)]


def flatten(x: Any, where: str = "") -> dict[str, np.ndarray]:
    """The arrays and scalars in ``x`` by path, through dicts and sequences (SB3 gives infos as list or tuple)."""
    if isinstance(x, dict):
        return {path: v for key in x for path, v in flatten(x[key], f"{where}/{key}").items()}
    if isinstance(x, (list, tuple)):
        return {path: v for i, item in enumerate(x) for path, v in flatten(item, f"{where}[{i}]").items()}
    return {where: np.asarray(x)}


def assert_same(a: Any, b: Any) -> None:
    """``a`` and ``b`` equal bit for bit: the same paths, dtypes, shapes and values."""
    a, b = flatten(a), flatten(b)
    assert sorted(a) == sorted(b)
    for path in a:
        same = a[path].dtype == b[path].dtype and a[path].shape == b[path].shape and np.array_equal(a[path], b[path])
        assert same, f"{path}: {a[path]!r} != {b[path]!r}"


def single_steps(env: gym.Env, actions: list[np.ndarray]) -> list[tuple]:
    """Each step's output; a finished episode is reset (unseeded: the env's generator goes on)."""
    out = []
    for action in actions:
        out.append(env.step(action))
        if out[-1][2] or out[-1][3]:
            out.append(env.reset())
    return out


def gym_vector_steps(env: gym.vector.VectorEnv, actions: list[np.ndarray]) -> list[tuple]:
    return [env.step(action) for action in actions]


# -- pickling -------------------------------------------------------------------------------------
@pytest.mark.parametrize("label", LABELS)
def test_a_single_env_pickles_and_continues_bit_identically(label):
    env = make_env(label)
    env.reset(seed=3)
    actions = random_actions(env.action_space, seed=1, steps=2 + STEPS)
    single_steps(env, actions[:2])
    clone = pickle.loads(pickle.dumps(env))
    assert_same(single_steps(clone, actions[2:]), single_steps(env, actions[2:]))


@pytest.mark.parametrize("label", LABELS)
def test_a_vector_env_pickles_and_continues_bit_identically(label):
    env_id, kwargs = VARIANTS[label]
    env = gym.make_vec(env_id, num_envs=NUM_ENVS, vectorization_mode="vector_entry_point", n_probes=N_PROBES,
                       **kwargs)
    env.reset(seed=3)
    actions = random_actions(env.action_space, seed=2, steps=2 + STEPS)
    gym_vector_steps(env, actions[:2])
    clone = pickle.loads(pickle.dumps(env))
    assert_same(gym_vector_steps(clone, actions[2:]), gym_vector_steps(env, actions[2:]))


@pytest.mark.parametrize("label", ["fa_learned", "fa_frequency", "mz_half_learned"])
def test_a_table_update_keeps_its_fisher_source_through_pickling(label):
    """The grid tables take their Fisher information from the surrogate, built on first use after unpickling."""
    variant = make_env(label).unwrapped.variant
    clone = pickle.loads(pickle.dumps(variant))
    theta = np.full((2, variant.family.n_phases), 0.7)
    assert_same(clone.fisher_information(theta), variant.fisher_information(theta))


# -- subprocesses ---------------------------------------------------------------------------------
def _threaded_and_values() -> tuple[bool, list[np.ndarray]]:
    """Whether a batch just large enough for the threaded kernels runs threaded here, and its table values."""
    grid = GridSpec(1, 16, 0.0, 2 * np.pi, True)
    table = np.random.default_rng(0).random((2, grid.n_points))
    n_envs = 64
    theta = np.random.default_rng(1).uniform(0, 2 * np.pi, (n_envs, PARALLEL_MIN_PARTICLES // n_envs, 1))
    values = [TableLikelihood(table, grid, interpolation)(theta, np.arange(n_envs) % 2)
              for interpolation in INTERPOLATIONS]
    return use_parallel(theta.shape[0] * theta.shape[1]), values


@pytest.fixture
def thread_pool_started() -> None:
    """numba's thread pool running in this process, as after any large batch (the fork hazard)."""
    threaded, _ = _threaded_and_values()
    assert threaded and numba.threading_layer()


def test_a_child_forked_after_the_parent_ran_threaded_kernels_runs_serial_ones(thread_pool_started):
    """GNU OpenMP cannot run in a forked child: the child takes the serial kernels, which give the same values."""
    _, expected = _threaded_and_values()
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as pool:
        threaded, values = pool.submit(_threaded_and_values).result(timeout=120)
    assert not threaded
    assert_same(values, expected)


def gym_rollout(vector: type, label: str, context: str) -> list:
    """A rollout of one of gymnasium's vector envs (``SyncVectorEnv`` or ``AsyncVectorEnv``)."""
    env = vector(env_factories(label)) if vector is SyncVectorEnv else vector(env_factories(label), context=context)
    try:
        return [env.reset(seed=5), *gym_vector_steps(env, random_actions(env.action_space, seed=4))]
    finally:
        env.close()


def sb3_rollout(vector: type, label: str, start_method: str) -> list:
    """A rollout of one of SB3's vector envs (``DummyVecEnv`` or ``SubprocVecEnv``); rewards as float32."""
    env = vector(env_factories(label)) if vector is DummyVecEnv else vector(env_factories(label), start_method)
    try:
        env.seed(5)
        per_env = [random_actions(env.action_space, seed=4 + i) for i in range(NUM_ENVS)]
        actions = [np.stack(a) for a in zip(*per_env, strict=True)]
        out = [env.reset()]
        for action in actions:
            obs, reward, done, info = env.step(action)
            out.append((obs, reward.astype(np.float32), done, info))
        return out
    finally:
        env.close()


#: name -> (rollout, in-process vector env, subprocess vector env).
VECTORS = {"gymnasium": (gym_rollout, SyncVectorEnv, AsyncVectorEnv), "sb3": (sb3_rollout, DummyVecEnv, SubprocVecEnv)}
ORDERS = ("parent_first", "children_first")


def check_subprocesses(label: str, vector: str, method: str, order: str) -> None:
    """The subprocess vector env's rollout equals its in-process twin's, run before or after it."""
    rollout, in_process, subprocess = VECTORS[vector]
    if order == "parent_first":
        expected = rollout(in_process, label, method)
        assert_same(rollout(subprocess, label, method), expected)
    else:
        got = rollout(subprocess, label, method)
        assert_same(got, rollout(in_process, label, method))


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("vector", sorted(VECTORS))
@pytest.mark.parametrize("label", LABELS)
def test_forked_vector_envs_equal_their_in_process_twins(thread_pool_started, label, vector, order):
    check_subprocesses(label, vector, "fork", order)


@pytest.mark.slow
@pytest.mark.parametrize(("vector", "method"), [("gymnasium", "spawn"), ("sb3", "forkserver")])
@pytest.mark.parametrize("label", LABELS)
def test_spawned_vector_envs_equal_their_in_process_twins(label, vector, method):
    """A fresh interpreter shares no state with the parent, so one order suffices (seconds per child)."""
    check_subprocesses(label, vector, method, "parent_first")
