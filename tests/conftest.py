"""Shared fixtures: the two ideal models and seeded observation sequences drawn from them."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import settings

from interferometer_gym.physics import FourArmInterferometer, InterferometerModel, MachZehnder

# Hypothesis draws the same examples on every run, as every other test is seeded: a run that passed here passes
# in CI. HYPOTHESIS_PROFILE=explore draws fresh examples each run, the search for new failures (docs/design.md §14).
settings.register_profile("reproducible", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "reproducible"))


@pytest.fixture(params=["MZ", "FourArm"])
def ideal_model(request) -> InterferometerModel:
    """Each ideal model in turn (MZ with visibility 0.9, so that no outcome is impossible)."""
    return MachZehnder(0.9) if request.param == "MZ" else FourArmInterferometer()


@pytest.fixture
def draw_observations():
    """``draw(model, truths (B, k), n_steps, rng) -> (controls (T, B, k), outcomes (T, B))``.

    Controls are uniform in [-pi, 0]; outcomes are sampled from ``model`` at ``truth + control``.
    """

    def draw(model: InterferometerModel, truths: np.ndarray, n_steps: int, rng: np.random.Generator):
        controls = -np.pi * rng.random((n_steps, *truths.shape))
        probs = model.probabilities(truths[None] + controls)
        cdf = np.cumsum(probs, axis=-1)
        u = rng.random((*cdf.shape[:-1], 1)) * cdf[..., -1:]
        outcomes = np.minimum((cdf <= u).sum(axis=-1), model.n_outcomes - 1)
        return controls, outcomes

    return draw
