"""The ``action=`` env kwarg: how an action in ``[-1, 1]^k`` becomes the control phases of a probe.

``"absolute"`` (the paper's): the action is mapped affinely onto the control range. ``"relative"``: the
action sets the control's offset from ``-estimate`` in units of the posterior standard deviation, with a
sign that alternates from probe to probe (:func:`relative_controls`, the map the shipped agents act with).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["ACTIONS", "ACTIONS_CARD", "RELATIVE_CAP", "RELATIVE_SCALE", "relative_control", "relative_controls",
           "relative_controls_of_belief", "spans_the_circle"]

#: Action maps by name (see :data:`ACTIONS_CARD`).
ACTIONS = ("absolute", "relative")

#: ``relative`` actions: an action of 1 offsets the control by this many posterior standard deviations ...
RELATIVE_SCALE = 4.0
#: ... and by at most this many radians.
RELATIVE_CAP = 1.0


def relative_controls(estimate: np.ndarray, std: np.ndarray, probes_used: np.ndarray, u: np.ndarray,
                      control_low: np.ndarray, control_high: np.ndarray) -> np.ndarray:
    """Controls ``c = -estimate + (-1)^m clip(RELATIVE_SCALE * std * u, +-RELATIVE_CAP)``, kept in the control range.

    ``estimate``, ``std`` (posterior standard deviations) and ``u`` have shape ``(..., k)``, ``probes_used``
    (``m``, one count per row) a shape that broadcasts against them (``(..., 1)``). Compiled: each phase is
    :func:`relative_control`. Why this form:

    - ``c = -estimate`` probes every phase at ``theta = phi + c`` near zero, where the Fisher
      information is largest; ``u = 0`` gives it.
    - A probe's likelihood is symmetric about ``phi = -c`` (``P(d | theta) = P(d | -theta)``), so at
      ``c = -estimate`` it cannot move the estimate: the offset must be comparable to the posterior
      width, hence its unit, the posterior standard deviation.
    - The same symmetry leaves a mirror image ``-phi - 2c`` of the truth in every probe's likelihood.
      Alternating the offset's sign moves it by several standard deviations every probe, so no mirror
      collects the evidence of a whole run (a steady offset lets the posterior lock onto one).

    Controls are wrapped onto a control range that spans the whole circle (MZ) and clipped onto a
    shorter one (FourArm's ``[-pi, 0]`` holds ``-estimate`` for every estimate in its box).
    """
    shape = np.broadcast_shapes(np.shape(estimate), np.shape(std), np.shape(probes_used), np.shape(u))
    k = shape[-1]
    estimate, std, probes_used, u = (np.ascontiguousarray(np.broadcast_to(x, shape), dtype=np.float64).reshape(-1, k)
                                     for x in (estimate, std, probes_used, u))
    low, high = (np.ascontiguousarray(np.broadcast_to(x, (k,)), dtype=np.float64) for x in (control_low, control_high))
    out = np.empty(shape)
    _relative_controls_rows(estimate, std, probes_used[:, 0], u, low, high, out.reshape(-1, k))  # m: one per row
    return out


def relative_controls_of_belief(mean: np.ndarray, covariance: np.ndarray, probes_used: np.ndarray, u: np.ndarray,
                                control_low: np.ndarray, control_high: np.ndarray) -> np.ndarray:
    """:func:`relative_controls` of rows ``(B, k)`` of a belief: its means, covariances ``(B, k, k)`` (the standard
    deviations are ``sqrt(max(variance, 0))``) and probes used ``(B,)``; one compiled call (the env's hot path)."""
    out = np.empty(u.shape)
    _relative_controls_of_belief(mean, covariance, probes_used, u, control_low, control_high, out)
    return out


@numba.njit(cache=True, inline="always")
def _clip(x: float, low: float, high: float) -> float:
    """``np.clip`` of a finite float, zeros' signs included."""
    x = x if x > low else low
    return x if x < high else high


@numba.njit(cache=True)
def spans_the_circle(control_low: np.ndarray, control_high: np.ndarray) -> bool:
    """Whether the control range spans the whole circle (then controls are wrapped onto it, not clipped)."""
    for a in range(control_low.size):
        if not control_high[a] - control_low[a] >= 2 * np.pi - 1e-9:
            return False
    return True


@numba.njit(cache=True)
def relative_control(estimate: float, std: float, probes_used: float, u: float, low: float, high: float,
                     wrap: bool) -> float:
    """One phase's control of :func:`relative_controls` (``wrap``: :func:`spans_the_circle`), compiled: the
    same float64 operations as NumPy's, bit for bit."""
    sign = 1.0 if probes_used % 2 == 0 else -1.0
    control = -estimate + sign * _clip(RELATIVE_SCALE * std * u, -RELATIVE_CAP, RELATIVE_CAP)
    if wrap:
        control = low + np.mod(control - low, 2 * np.pi)
    return _clip(control, low, high)


@numba.njit(cache=True)
def _relative_controls_rows(estimate: np.ndarray, std: np.ndarray, probes_used: np.ndarray, u: np.ndarray,
                            low: np.ndarray, high: np.ndarray, out: np.ndarray) -> None:
    """Rows ``(n, k)`` of controls; ``probes_used`` has one entry per row."""
    wrap = spans_the_circle(low, high)
    for r in range(out.shape[0]):
        for a in range(out.shape[1]):
            out[r, a] = relative_control(estimate[r, a], std[r, a], probes_used[r], u[r, a], low[a], high[a], wrap)


@numba.njit(cache=True)
def _relative_controls_of_belief(mean: np.ndarray, covariance: np.ndarray, probes_used: np.ndarray, u: np.ndarray,
                                 low: np.ndarray, high: np.ndarray, out: np.ndarray) -> None:
    std = np.empty(out.shape)
    for r in range(out.shape[0]):
        for a in range(out.shape[1]):
            std[r, a] = np.sqrt(max(covariance[r, a, a], 0.0))
    _relative_controls_rows(mean, std, probes_used, u, low, high, out)


#: What the action maps are, as every env card's ``## Action Space`` section says it (the cards' ``{actions}``).
ACTIONS_CARD = """``action=`` picks what an action ``u`` means:

- ``"absolute"`` (default, the paper's): ``u`` is mapped affinely onto the control range, as above.
- ``"relative"``: ``u`` is an offset from ``c = -estimate`` (which probes every phase near
  ``theta = 0``, where the Fisher information is largest) in posterior standard deviations, with a sign
  that alternates from probe to probe: ``c = -estimate + (-1)^m clip(4 std u, +-1 rad)``, ``m`` the
  probes used, then wrapped onto a control range that spans the whole circle or clipped onto a shorter
  one. The likelihood is symmetric about ``phi = -c``, so an offset of about the posterior width is
  what moves the estimate, and the alternating sign moves the mirror image ``-phi - 2c`` of the truth
  every probe. The shipped agents learned with this map (``interferometer_gym.envs.actions``).
  Recommended for training."""
