"""The lab's drift model: the walk of a session's belief between records, timed by the log (docs/design.md §15, §18).

A lab has no truth to move (its outcomes come from outside), so the env's ``drift=`` does not apply; a session
takes the walk its belief assumes instead: ``drift_per_probe`` (the standard deviation of a Gaussian random walk of
the phases per probe) and ``drift_per_second`` (per square root of a second), each a number or one per phase,
``>= 0`` (``drift.check_drift``). The log's header records both (``"drift"``). Before each record's update the
belief takes one step of the per-probe walk and one of the per-second walk scaled by ``sqrt(dt)``, ``dt`` the time
between this record's timestamp and the last one's, both as the log holds them (a real lab's probes are irregular
in time), so that ``resume`` and ``replay`` recompute the same steps bit for bit. The first record of a session
takes no step (the prior is the belief at the first probe); an interval that is not positive (the system clock
stepped back) takes no per-second step.

A moving cloud's particles each take a step, drawn from the session's generator (``env.np_random``) before the
update's own draws; an exact grid posterior (``particles="grid"``) is convolved with the walk's kernel and draws
nothing (``ParticleFilter.diffuse``, ``drift.BeliefWalk``). A belief fixed at a calibration grid's points (the
table updates' ``-v0`` layout) cannot diffuse: a drift there is refused.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..beliefs import ParticleFilter
from ..drift import BeliefWalk, check_drift
from ..envs.engine import grid_shape
from ..loading import FileFormatError
from ..variant import Variant

__all__ = ["DRIFT_ARGUMENTS", "LabDrift", "belief_walk", "check_lab_drift"]

#: The session's drift arguments, by the header's ``"drift"`` key they are recorded under.
DRIFT_ARGUMENTS = {"per_probe": "drift_per_probe", "per_second": "drift_per_second"}


def check_lab_drift(per_probe: Any, per_second: Any) -> dict[str, Any]:
    """The header's ``"drift"`` entry of the session arguments (each a number or one per phase, ``>= 0``: shapes
    are checked against the env's phases when the session is built); ``TypeError`` / ``ValueError`` naming the
    argument."""
    given = {"per_probe": per_probe, "per_second": per_second}
    return {key: check_drift(DRIFT_ARGUMENTS[key], value).tolist() for key, value in given.items()}


def belief_walk(variant: Variant, std: np.ndarray, name: str) -> BeliefWalk:
    """The walk ``std`` (per phase) of the belief of ``variant``, as the env engine's filter walks
    (``envs.engine.grid_shape``): of a moving cloud, or of an even grid of cell centres (``particles="grid"``),
    wrapped on a box that is one period of the phase, reflected in any other; ``ValueError`` naming ``name`` for a
    belief fixed at other points."""
    family = variant.family
    try:
        shape = grid_shape(variant)
    except ValueError:
        raise ValueError(f"{name}: the {variant.update!r} update's belief is fixed at its calibration grid's points, "
                         f"which cannot follow a drift; use a moving cloud (a -v1 id) or an exact grid "
                         f"(particles='grid')") from None
    return BeliefWalk(std, family.low, family.high, bool(family.high_excluded), shape)


class LabDrift:
    """A session's drift model (module docstring): the header's ``"drift"`` entry (None: an older log, static)
    for the belief of ``variant``; :meth:`step` moves the belief before each record's update."""

    def __init__(self, entry: dict[str, Any] | None, variant: Variant):
        if entry is None:
            entry = {key: 0.0 for key in DRIFT_ARGUMENTS}
        if not isinstance(entry, dict) or set(entry) != set(DRIFT_ARGUMENTS):
            raise FileFormatError(f"the header's drift must be an object with the keys {sorted(DRIFT_ARGUMENTS)}, "
                                  f"got {entry!r}")
        k = variant.family.n_phases
        self.entry = entry
        self.per_probe, self.per_second = (check_drift(DRIFT_ARGUMENTS[key], entry[key], k) for key in DRIFT_ARGUMENTS)
        self._probe_walk = belief_walk(variant, self.per_probe, "drift_per_probe") if self.per_probe.any() else None
        self._second_walk = belief_walk(variant, self.per_second, "drift_per_second") if self.per_second.any() \
            else None
        #: The timestamp of the last record (None before the first).
        self.last_time: float | None = None

    @property
    def drifting(self) -> bool:
        """Whether the belief walks at all."""
        return self._probe_walk is not None or self._second_walk is not None

    def step(self, belief: ParticleFilter, rng: np.random.Generator, timestamp: float) -> None:
        """The belief's walk from the last record to a record at ``timestamp`` (seconds, as the log holds it; a
        cloud draws from ``rng``): the per-probe step, then the per-second step of ``sqrt(dt)``."""
        last, self.last_time = self.last_time, timestamp
        if last is None:
            return
        if self._probe_walk is not None:
            belief.diffuse(self._probe_walk, [rng])
        elapsed = timestamp - last
        if self._second_walk is not None and elapsed > 0:
            belief.diffuse(self._second_walk, [rng], scale=math.sqrt(elapsed))
