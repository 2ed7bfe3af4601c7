"""Inputs and outputs of the policy networks (CEM and PPO): features of the env's observation, and
the map from the network's output to the env's action."""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from interferometer_gym.envs.actions import ACTIONS, RELATIVE_CAP, RELATIVE_SCALE, relative_control, spans_the_circle
from interferometer_gym.validation import check_choice

__all__ = [
    "ACTION_MAPS",
    "ANCHOR_MARGIN",
    "CLOCK_PERIODS",
    "FEATURES",
    "FEATURE_PARTS",
    "RELATIVE_CAP",
    "RELATIVE_SCALE",
    "anchor_logits",
    "check_action_map",
    "check_env_modes",
    "dense_into",
    "env_actions",
    "feature_dim",
    "features_into",
    "policy_features",
    "posterior_std",
    "relative_action_into",
    "relative_actions",
]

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


#: Per name in :data:`FEATURES`: (log variances and correlations, clock, anchor logits).
FEATURE_PARTS = {"raw": (False, False, False), "log_cov": (True, False, False),
                 "log_cov_clock": (True, True, False), "log_cov_clock_anchor": (True, True, True)}
_PERIODS = np.array(CLOCK_PERIODS, dtype=np.float64)


def policy_features(obs: np.ndarray, k: int, features: str, n_probes: int | None = None) -> np.ndarray:
    """The network input for observations ``(..., obs_dim)`` (see :data:`FEATURES`), float64.

    The variances shrink from ~1 to ~1e-4 over an episode, so the raw observation hides how far the
    estimate can be trusted (and a posterior stuck between two modes) in its last digits; their
    logarithm and the correlations show it on a scale of order one. A policy of the observation
    alone is deterministic in the belief: while the estimate is steady it repeats one control, and
    probes at one setting cannot resolve the four-arm device's ambiguous posteriors. The clock lets it
    cycle through settings (``n_probes`` turns the observed fraction of probes used into the index).
    One compiled call for the whole batch (:func:`features_into`, row by row).
    """
    if features not in FEATURE_PARTS:
        check_choice("features", features, FEATURES)  # raises, naming the valid ones
    if features == "raw":
        return obs
    _, clock, anchor = FEATURE_PARTS[features]
    if clock and n_probes is None:
        raise ValueError(f"features={features!r} needs n_probes")
    rows = _float64_rows(obs)
    width = obs.shape[-1] + (2 * len(CLOCK_PERIODS) if clock else 0) + (k if anchor else 0)
    out = np.empty((rows.shape[0], width))
    _features_rows(rows, k, 0 if n_probes is None else n_probes, clock, anchor, out)
    return out.reshape(*obs.shape[:-1], width)


def _float64_rows(array: np.ndarray) -> np.ndarray:
    """``array`` as a C-contiguous float64 array of rows ``(n, last)`` (a view when it already is one)."""
    return np.ascontiguousarray(array, dtype=np.float64).reshape(-1, array.shape[-1])


@numba.njit(cache=True, inline="always")
def _diagonal(k: int, a: int) -> int:
    """Position of the variance of phase ``a`` in the covariance's upper triangle, row by row."""
    return a * k - a * (a - 1) // 2


@numba.njit(cache=True, inline="always")
def _clip(x: float, low: float, high: float) -> float:
    """``np.clip`` of a finite float, zeros' signs included."""
    x = x if x > low else low
    return x if x < high else high


@numba.njit(cache=True)
def features_into(obs: np.ndarray, k: int, n_probes: int, log_cov: bool, clock: bool, anchor: bool,
                  out: np.ndarray) -> None:
    """One observation's network input into ``out``: the observation itself (not ``log_cov``), or estimate and
    probes used as they are, in the covariance's upper triangle ``log10`` of the variances (floored at 1e-12)
    and the correlations ``cov_ab / (std_a std_b)``; then ``cos``, ``sin`` of ``2 pi m / P`` for the periods
    (``clock``); then :func:`anchor_logits` of the estimate (``anchor``). The same float64 operations, in the
    same order, as NumPy's."""
    if not log_cov:
        out[:] = obs
        return
    for j in range(k + 1):
        out[j] = obs[j]
    j = k + 1
    for a in range(k):
        std_a = np.sqrt(max(obs[k + 1 + _diagonal(k, a)], 1e-12))
        for b in range(a, k):
            if a == b:
                out[j] = np.log10(max(obs[j], 1e-12))
            else:
                out[j] = obs[j] / (std_a * np.sqrt(max(obs[k + 1 + _diagonal(k, b)], 1e-12)))
            j += 1
    if clock:
        index = np.rint(obs[k] * n_probes)
        n = _PERIODS.size
        for p in range(n):
            angle = 2 * np.pi * index / _PERIODS[p]
            out[j + p], out[j + n + p] = np.cos(angle), np.sin(angle)
        j += 2 * n
    if anchor:
        for a in range(k):
            estimate = _clip(obs[a], ANCHOR_MARGIN, np.pi - ANCHOR_MARGIN)
            out[j + a] = np.log((np.pi - estimate) / estimate)


@numba.njit(cache=True)
def _features_rows(obs: np.ndarray, k: int, n_probes: int, clock: bool, anchor: bool, out: np.ndarray) -> None:
    for r in range(obs.shape[0]):
        features_into(obs[r], k, n_probes, True, clock, anchor, out[r])


@numba.njit(cache=True)
def dense_into(x: np.ndarray, weights: np.ndarray, bias: np.ndarray, out: np.ndarray) -> None:
    """A dense layer of the policy networks: ``out = x @ weights + bias`` for one input ``x`` (``weights`` of
    shape ``(inputs, outputs)``), each sum running over the inputs in order (compiled, vectorised over the
    outputs)."""
    out[:] = 0.0
    for i in range(x.size):
        xi = x[i]
        for j in range(out.size):
            out[j] += xi * weights[i, j]
    for j in range(out.size):
        out[j] += bias[j]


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
    diagonal = [k + 1 + _diagonal(k, a) for a in range(k)]
    return np.sqrt(np.maximum(obs[..., diagonal], 0.0))


def relative_actions(obs: np.ndarray, u: np.ndarray, family: Any, n_probes: int) -> np.ndarray:
    """Env actions (``action="absolute"``) whose controls are the env's ``action="relative"`` controls of ``u``.

    :func:`interferometer_gym.envs.actions.relative_controls` (the formula and its reasons) applied to
    the observation: the estimate, the posterior standard deviations (:func:`posterior_std`) and ``m``, the
    number of probes used (from the observed fraction and ``n_probes``); the controls are then mapped back
    onto the action box. One compiled call (the env's ``relative_control`` per phase).
    """
    k = family.n_phases
    shape = (*obs.shape[:-1], k)
    if np.shape(u) != shape:
        shape = np.broadcast_shapes(shape, np.shape(u))
        obs, u = np.broadcast_to(obs, shape[:-1] + obs.shape[-1:]), np.broadcast_to(u, shape)
    out = np.empty(shape)
    _relative_actions_rows(_float64_rows(obs), _float64_rows(u), k, n_probes, family.control_low,
                           family.control_high, out.reshape(-1, k))
    return out


@numba.njit(cache=True)
def relative_action_into(obs: np.ndarray, u: np.ndarray, k: int, n_probes: int, low: np.ndarray, high: np.ndarray,
                         wrap: bool, out: np.ndarray) -> None:
    """One observation's :func:`relative_actions`: ``relative_control`` of each phase (the env's own compiled map,
    ``wrap``: ``spans_the_circle``), mapped onto the action box, into ``out``."""
    probes_used = np.rint(obs[k] * n_probes)
    for a in range(k):
        std = np.sqrt(max(obs[k + 1 + _diagonal(k, a)], 0.0))
        control = relative_control(obs[a], std, probes_used, u[a], low[a], high[a], wrap)
        out[a] = _clip(2.0 * (control - low[a]) / (high[a] - low[a]) - 1.0, -1.0, 1.0)


@numba.njit(cache=True)
def _relative_actions_rows(obs: np.ndarray, u: np.ndarray, k: int, n_probes: int, low: np.ndarray,
                           high: np.ndarray, out: np.ndarray) -> None:
    wrap = spans_the_circle(low, high)
    for r in range(obs.shape[0]):
        relative_action_into(obs[r], u[r], k, n_probes, low, high, wrap, out[r])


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
