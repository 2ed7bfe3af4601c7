"""render_mode="rgb_array": posterior marginals, estimate and truth as an image of the declared shape."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from interferometer_gym.render import RENDER_SHAPE, marginal_histogram

CASES = [
    ("FourArm-v0", {"n_particles": 200}),
    ("FourArm-v0", {"n_particles": 1000, "particles": "grid"}),
    ("MZ-v0", {"n_particles": 100}),
    ("MZ-v0", {"n_particles": 20, "particles": "grid", "phase_range": "half"}),
]


@pytest.mark.parametrize("env_id, kwargs", CASES)
def test_single_env_renders_declared_shape(env_id, kwargs):
    env = gym.make(env_id, render_mode="rgb_array", n_probes=5, **kwargs)
    env.reset(seed=3)
    first = env.render()
    assert first.shape == RENDER_SHAPE and first.dtype == np.uint8
    for _ in range(5):
        env.step(env.action_space.sample())
    last = env.render()
    assert last.shape == RENDER_SHAPE and last.dtype == np.uint8
    assert not np.array_equal(first, last)  # the posterior (and the title) changed


@pytest.mark.parametrize("env_id", ["FourArm-v0", "MZ-v0"])
def test_vector_env_renders_one_frame_per_env(env_id):
    envs = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array",
                        n_particles=64)
    envs.reset(seed=0)
    frames = envs.render()
    assert isinstance(frames, tuple) and len(frames) == 2
    assert all(f.shape == RENDER_SHAPE and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])  # different truths


def test_no_render_mode_renders_nothing():
    env = gym.make("MZ-v0", n_particles=16)
    env.reset(seed=0)
    assert env.render() is None


def test_marginal_histogram_keeps_the_probability_mass():
    rng = np.random.default_rng(0)
    weights = rng.random(500)
    weights /= weights.sum()
    left, width, mass = marginal_histogram(rng.uniform(0, np.pi, 500), weights, 0.0, np.pi)
    assert mass.sum() == pytest.approx(1.0) and left[0] == 0.0 and np.all(width > 0)
    grid = np.repeat([0.5, 1.5, 2.5], 4)  # a fixed grid: one bar per distinct value
    left, width, mass = marginal_histogram(grid, np.full(12, 1 / 12), 0.0, 3.0)
    np.testing.assert_allclose(left + width / 2, [0.5, 1.5, 2.5])
    np.testing.assert_allclose(mass, [1 / 3] * 3)
