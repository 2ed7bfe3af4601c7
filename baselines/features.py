"""Input features of the policy networks (CEM and PPO), computed from the env's observation."""

from __future__ import annotations

import numpy as np

__all__ = ["CLOCK_PERIODS", "FEATURES", "feature_dim", "policy_features"]

#: Input features of the policy network: ``raw`` = the observation as it is (the paper); ``log_cov``
#: = estimate, probes used, ``log10`` of the posterior variances and the correlation coefficients;
#: ``log_cov_clock`` = ``log_cov`` plus a clock, ``cos`` and ``sin`` of ``2 pi m / P`` for the probe
#: index ``m`` and the periods :data:`CLOCK_PERIODS`.
FEATURES = ("log_cov", "log_cov_clock", "raw")

#: Periods (in probes) of the clock features.
CLOCK_PERIODS = (2, 4, 8)


def feature_dim(obs_dim: int, features: str) -> int:
    """Length of the network input for observations of length ``obs_dim``."""
    if features not in FEATURES:
        raise ValueError(f"unknown features {features!r}; valid: {list(FEATURES)}")
    return obs_dim + (2 * len(CLOCK_PERIODS) if features == "log_cov_clock" else 0)


def policy_features(obs: np.ndarray, k: int, features: str, n_probes: int | None = None) -> np.ndarray:
    """The network input for observations ``(..., obs_dim)`` (see :data:`FEATURES`).

    The variances shrink from ~1 to ~1e-4 over an episode, so the raw observation hides how far the
    estimate can be trusted (and a posterior stuck between two modes) in its last digits; their
    logarithm and the correlations show it on a scale of order one. A policy of the observation
    alone is deterministic in the belief: while the estimate is steady it repeats one control, and
    probes at one setting cannot resolve the four-arm device's ambiguous posteriors. The clock lets it
    cycle through settings (``n_probes`` turns the observed fraction of probes used into the index).
    """
    feature_dim(obs.shape[-1], features)  # validates the name
    if features == "raw":
        return obs
    iu = np.triu_indices(k)
    cov = obs[..., k + 1:]
    diag = iu[0] == iu[1]
    var = np.maximum(cov[..., diag], 1e-12)
    std = np.sqrt(var)
    scaled = np.where(diag, 0.0, cov / (std[..., iu[0]] * std[..., iu[1]]))  # correlations off the diagonal
    scaled[..., diag] = np.log10(var)
    parts = [obs[..., : k + 1], scaled]
    if features == "log_cov_clock":
        if n_probes is None:
            raise ValueError("features='log_cov_clock' needs n_probes")
        angle = 2 * np.pi * np.rint(obs[..., k] * n_probes)[..., None] / np.array(CLOCK_PERIODS)
        parts += [np.cos(angle), np.sin(angle)]
    return np.concatenate(parts, axis=-1)
