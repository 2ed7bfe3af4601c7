"""The ``action=`` env kwarg: how an action in ``[-1, 1]^k`` becomes the control phases of a probe.

``"absolute"`` (the paper's): the action is mapped affinely onto the control range. ``"relative"``: the
action sets the control's offset from ``-estimate`` in units of the posterior standard deviation, with a
sign that alternates from probe to probe (:func:`relative_controls`, the map the shipped agents learned
with; ``baselines.features`` applies the same function to observations).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ACTIONS", "ACTIONS_CARD", "RELATIVE_CAP", "RELATIVE_SCALE", "relative_controls"]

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
    (``m``) a shape that broadcasts against them (``(..., 1)``). Why this form:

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
    sign = np.where(probes_used % 2 == 0, 1.0, -1.0)
    offset = sign * np.clip(RELATIVE_SCALE * std * u, -RELATIVE_CAP, RELATIVE_CAP)
    controls = -estimate + offset
    if np.all(control_high - control_low >= 2 * np.pi - 1e-9):
        controls = control_low + np.mod(controls - control_low, 2 * np.pi)
    return np.clip(controls, control_low, control_high)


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
