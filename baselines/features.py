"""Inputs and outputs of the policy networks (CEM and PPO): features of the env's observation, and
the map from the network's output to the env's action."""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from interferometer_gym.envs.actions import ACTIONS, RELATIVE_CAP, RELATIVE_SCALE, relative_controls
from interferometer_gym.validation import check_choice

__all__ = ["ACTION_MAPS", "ANCHOR_MARGIN", "CLOCK_PERIODS", "FEATURES", "RELATIVE_CAP", "RELATIVE_SCALE",
           "anchor_logits", "check_action_map", "check_env_modes", "env_actions", "feature_dim", "policy_features",
           "posterior_std", "relative_actions"]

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
    check_choice("features", features, FEATURES)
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


@lru_cache(maxsize=16)
def triu_indices(k: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(k)``, made once per ``k`` (read-only): the per-probe paths of the agents call it often
    and it costs tens of microseconds each time."""
    rows, cols = np.triu_indices(k)
    rows.flags.writeable = cols.flags.writeable = False
    return rows, cols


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
    iu = triu_indices(k)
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


#: How the network's output ``u`` in ``[-1, 1]^k`` becomes the env's action: the env's own ``action=``
#: maps (``interferometer_gym.envs.actions``), applied here to an env with ``action="absolute"``:
#: ``absolute`` = ``u`` is the action (the paper); ``relative`` = ``u`` sets the control's offset from
#: ``-estimate`` in units of the posterior standard deviation, with a sign that alternates from probe to
#: probe (:func:`relative_actions`).
ACTION_MAPS = ACTIONS


def check_action_map(action_map: str) -> str:
    """``action_map`` itself, or ``ValueError`` naming the valid ones."""
    return check_choice("action map", action_map, ACTION_MAPS)


def posterior_std(obs: np.ndarray, k: int) -> np.ndarray:
    """Posterior standard deviations ``(..., k)`` from observations ``(..., obs_dim)`` (the covariance diagonal)."""
    iu = triu_indices(k)
    diagonal = np.flatnonzero(iu[0] == iu[1])
    return np.sqrt(np.maximum(obs[..., k + 1 + diagonal], 0.0))


def relative_actions(obs: np.ndarray, u: np.ndarray, family: Any, n_probes: int) -> np.ndarray:
    """Env actions (``action="absolute"``) whose controls are the env's ``action="relative"`` controls of ``u``.

    :func:`interferometer_gym.envs.actions.relative_controls` (the formula and its reasons) applied to
    the observation: the estimate, the posterior standard deviations and ``m``, the number of probes used
    (from the observed fraction and ``n_probes``); the controls are then mapped back onto the action box.
    """
    k = family.n_phases
    probes_used = np.rint(obs[..., k:k + 1] * n_probes)
    low, high = family.control_low, family.control_high
    controls = relative_controls(obs[..., :k], posterior_std(obs, k), probes_used, u, low, high)
    return np.clip(2.0 * (controls - low) / (high - low) - 1.0, -1.0, 1.0)


def check_env_modes(features: str, action_map: str, env_kwargs: dict[str, Any]) -> None:
    """``ValueError`` when the network's input or output maps would be applied on top of the env's own modes.

    :func:`policy_features` reads the ``raw`` observation layout and :func:`env_actions` emits absolute
    actions, so ``features`` other than ``raw`` need ``observation="raw"`` and ``action_map="relative"``
    needs ``action="absolute"`` (or use the env's ``observation="log"`` / ``action="relative"`` alone).
    """
    observation, action = env_kwargs.get("observation", "raw"), env_kwargs.get("action", "absolute")
    if features != "raw" and observation != "raw":
        raise ValueError(f"features={features!r} reads the raw observation; the env has observation={observation!r}")
    if action_map != "absolute" and action != "absolute":
        raise ValueError(f"action_map={action_map!r} emits absolute actions; the env has action={action!r} "
                         f"(use one of the two)")


def env_actions(obs: np.ndarray, u: np.ndarray, action_map: str, family: Any, n_probes: int | None) -> np.ndarray:
    """The env's actions for network outputs ``u`` in ``[-1, 1]^k`` under ``action_map`` (:data:`ACTION_MAPS`)."""
    if check_action_map(action_map) == "absolute":
        return u
    if n_probes is None:
        raise ValueError("relative actions need n_probes (the sign alternates with the probe index)")
    return relative_actions(obs, u, family, n_probes)
