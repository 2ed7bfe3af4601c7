"""Every env variant once, for the tests that must cover all of them (pickling, subprocesses, adversarial rollouts).

A module of its own (not a test module), so that spawned subprocesses can import the user model by
reference, as they would a user's own module.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from interferometer_gym.physics import InterferometerModel


class TwoPhaseUserModel(InterferometerModel):
    """A user's own model defined at module level: two phases, three outcomes, probabilities only."""

    name, n_phases, n_outcomes, outcome_labels = "TwoPhaseUser", 2, 3, ("a", "b", "c")

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        a = 0.5 * (1 + 0.9 * np.cos(theta[..., 0]))
        b = 0.5 * (1 + 0.9 * np.cos(theta[..., 0] + theta[..., 1]))
        return np.stack([0.5 * a, 0.5 * b, 1 - 0.5 * (a + b)], axis=-1)


FOURARM, MZ = "interferometer_gym:FourArm-v0", "interferometer_gym:MZ-v0"
GENERAL = "interferometer_gym:Interferometer-v0"

#: label -> (env id, env kwargs): every update and device of the shipped families, and a user model.
#: The particle-filter variants of the learned updates use 200 particles, as their networks are slow.
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "mz_full": (MZ, {}),
    "mz_half": (MZ, {"phase_range": "half"}),
    "mz_half_learned": (MZ, {"phase_range": "half", "update": "learned"}),
    "fa_likelihood": (FOURARM, {}),
    "fa_likelihood_imperfect": (FOURARM, {"device": "imperfect"}),
    "fa_learned": (FOURARM, {"update": "learned"}),
    "fa_learned_imperfect": (FOURARM, {"update": "learned", "device": "imperfect"}),
    "fa_frequency": (FOURARM, {"update": "frequency"}),
    "fa_surrogate": (FOURARM, {"update": "surrogate", "n_particles": 200,
                                "update_options": {"evaluation": "network"}}),
    "fa_surrogate_table": (FOURARM, {"update": "surrogate", "n_particles": 200,
                                     "update_options": {"evaluation": "table"}}),
    "fa_device": (FOURARM, {"update": "device", "device": "imperfect", "n_particles": 200}),
    "user_model": (GENERAL, {"model": TwoPhaseUserModel(), "low": 0.0, "high": np.pi}),
}
