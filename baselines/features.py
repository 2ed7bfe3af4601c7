"""Input features of the policy networks (CEM and PPO), computed from the env's observation."""

from __future__ import annotations

import numpy as np

__all__ = ["FEATURES", "policy_features"]

#: Input features of the policy network: ``raw`` = the observation as it is (the paper); ``log_cov``
#: = estimate, probes used, ``log10`` of the posterior variances and the correlation coefficients.
FEATURES = ("log_cov", "raw")


def policy_features(obs: np.ndarray, k: int, features: str) -> np.ndarray:
    """The network input for observations ``(..., obs_dim)`` (same length, see :data:`FEATURES`).

    The variances shrink from ~1 to ~1e-4 over an episode, so the raw observation hides how far the
    estimate can be trusted (and a posterior stuck between two modes) in its last digits; their
    logarithm and the correlations show it on a scale of order one.
    """
    if features == "raw":
        return obs
    iu = np.triu_indices(k)
    cov = obs[..., k + 1:]
    diag = iu[0] == iu[1]
    var = np.maximum(cov[..., diag], 1e-12)
    std = np.sqrt(var)
    scaled = np.where(diag, 0.0, cov / (std[..., iu[0]] * std[..., iu[1]]))  # correlations off the diagonal
    scaled[..., diag] = np.log10(var)
    return np.concatenate([obs[..., : k + 1], scaled], axis=-1)
