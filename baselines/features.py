"""Input features of the policy networks (CEM and PPO), computed from the env's observation."""

from __future__ import annotations

import numpy as np

__all__ = ["ANCHOR_MARGIN", "CLOCK_PERIODS", "FEATURES", "anchor_logits", "feature_dim", "policy_features"]

#: Input features of the policy network: ``raw`` = the observation as it is (the paper); ``log_cov``
#: = estimate, probes used, ``log10`` of the posterior variances and the correlation coefficients;
#: ``log_cov_clock`` = ``log_cov`` plus a clock, ``cos`` and ``sin`` of ``2 pi m / P`` for the probe
#: index ``m`` and the periods :data:`CLOCK_PERIODS`; ``log_cov_clock_anchor`` = ``log_cov_clock`` plus,
#: per phase, the logit of the action whose control is ``c = -estimate`` (see :func:`anchor_logits`).
FEATURES = ("log_cov", "log_cov_clock", "log_cov_clock_anchor", "raw")

#: Periods (in probes) of the clock features.
CLOCK_PERIODS = (2, 4, 8)

#: Estimates are kept this far inside ``[0, pi]`` in :func:`anchor_logits` (bounds the logits to about +-4).
ANCHOR_MARGIN = 0.05


def feature_dim(obs_dim: int, features: str) -> int:
    """Length of the network input for observations of length ``obs_dim``."""
    if features not in FEATURES:
        raise ValueError(f"unknown features {features!r}; valid: {list(FEATURES)}")
    clock = 2 * len(CLOCK_PERIODS) if features.startswith("log_cov_clock") else 0
    k = (round(np.sqrt(8 * obs_dim + 1)) - 3) // 2  # from obs_dim = k + 1 + k (k + 1) / 2
    anchor = k if features == "log_cov_clock_anchor" else 0
    return obs_dim + clock + anchor


def anchor_logits(estimate: np.ndarray) -> np.ndarray:
    """Per phase, the logit ``z`` with ``2 sigmoid(z) - 1`` = the action whose control is ``c = -estimate``.

    On FourArm's control range ``[-pi, 0]`` that action is ``1 - 2 estimate / pi``, so
    ``z = log((pi - estimate) / estimate)``; estimates are kept :data:`ANCHOR_MARGIN` inside ``[0, pi]``.
    Probing at ``theta = phi + c`` near a fixed offset from zero is where the Fisher information is
    largest; with this input the paper's network reaches ``c = -estimate + offset`` (the offset cycling
    with the clock, so the posterior's mirror images move every probe) through a few ReLU units.
    """
    est = np.clip(estimate, ANCHOR_MARGIN, np.pi - ANCHOR_MARGIN)
    return np.log((np.pi - est) / est)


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
    if features.startswith("log_cov_clock"):
        if n_probes is None:
            raise ValueError(f"features={features!r} needs n_probes")
        angle = 2 * np.pi * np.rint(obs[..., k] * n_probes)[..., None] / np.array(CLOCK_PERIODS)
        parts += [np.cos(angle), np.sin(angle)]
    if features == "log_cov_clock_anchor":
        parts.append(anchor_logits(obs[..., :k]))
    return np.concatenate(parts, axis=-1)
