"""Fisher-greedy beyond the model likelihood: table updates (tabulated surrogate Fisher information) and exact ties."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import interferometer_gym  # noqa: F401  (registers the ids)
from baselines.greedy import FisherGreedyAgent
from interferometer_gym.learned.surrogate import SurrogateLikelihood
from interferometer_gym.learned.surrogate_table import TabulatedSurrogate


def test_learned_variant_uses_the_surrogate_of_the_same_data():
    env = gym.make("FourArm-v0", update="learned", n_probes=3)
    variant = env.unwrapped.variant
    theta = np.random.default_rng(0).uniform(-np.pi, np.pi, (200, 3))
    fisher = variant.fisher_information(theta)
    # the surrogate's table (periodic shipped grid): its interpolated Fisher information, near the network's
    table = variant._fisher_model
    assert isinstance(table, TabulatedSurrogate) and isinstance(table.surrogate, SurrogateLikelihood)
    np.testing.assert_allclose(fisher, table.fisher_information(theta))
    network = table.surrogate.fisher_information(theta)
    scale = np.abs(network).max(axis=(1, 2))[:, None, None]
    assert np.median(np.abs(fisher - network) / scale) < 0.05
    agent = FisherGreedyAgent(env, n_candidates=8, seed=1)
    obs, _ = env.reset(seed=2)
    for _ in range(3):
        action, _ = agent.predict(obs)
        assert env.action_space.contains(action)
        obs, *_ = env.step(action)


def test_exact_ties_are_broken_at_random_not_by_rounding():
    """Ideal MZ: F = 1 at every setting, so the greedy choice must spread like random feedback.

    Breaking the ties by rounding noise instead held ``theta = phi + c`` at one value modulo pi (the
    action modulo 1) for the second half of the episode, which cannot tell phi from its mirror image.
    """
    env = gym.make("MZ-v0", n_probes=100)
    agent = FisherGreedyAgent(env, n_candidates=128, seed=3)
    obs, _ = env.reset(seed=4)
    actions = []
    for _ in range(100):
        action, _ = agent.predict(obs)
        actions.append(float(action[0]))
        obs, *_ = env.step(action)
    late = np.mod(np.array(actions[50:]), 1.0)  # c = pi * action: the action modulo 1 is theta modulo pi
    assert np.std(late) > 0.2
    assert len(np.unique(np.round(late, 1))) >= 8
