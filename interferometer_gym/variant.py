"""The :class:`Variant` record (a built env configuration) and the particle layout its builders share.

Update builders (:mod:`interferometer_gym.envs.variants`, :mod:`interferometer_gym.learned.builders`)
return a :class:`Variant`; this module sits below both, so neither imports the other's module back.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .beliefs import check_resample, grid_particles
from .devices import Device
from .families import ENV_VERSIONS, Family
from .likelihoods import LikelihoodProxy
from .validation import check_choice, check_int

__all__ = ["CALIBRATION", "PARTICLES", "Variant", "default_resample", "grid_points_per_axis", "particle_layout"]

#: The particle layouts ``particles=`` takes: drawn from the prior at reset, or a fixed grid of cell centres.
PARTICLES = ("grid", "random")
#: The ``particles`` value of the table updates' own layout: the calibration grid's points (``learned.builders``).
CALIBRATION = "calibration"


@dataclass
class Variant:
    """A fully built env configuration."""

    family: Family
    update: str
    device_name: str
    device: Device
    proxy: LikelihoodProxy
    n_particles: int
    fixed_particles: np.ndarray | None  # (M, k) fixed grid, or None for particles drawn from the prior
    resample: str | None  # the resampler's name (beliefs.RESAMPLERS), or None: no resampling
    info: dict[str, Any] = field(default_factory=dict)
    #: For updates whose proxy has no Fisher information (the grid tables): builds the smooth model
    #: agents should use instead, on first use (e.g. the surrogate trained on the same calibration data).
    fisher_source: Callable[[], Any] | None = None
    #: Circular statistics (docs/design.md §16): the family's box is one period of the phase and the env version
    #: turns them on (``Family.circular(version)``, set by ``make_variant``); read by the filter and the engine.
    circular: bool = False

    def fisher_information(self, theta: np.ndarray) -> np.ndarray:
        """Classical Fisher information ``(..., k, k)`` at ``theta`` for agents (e.g. Fisher-greedy).

        The proxy's own where it has one (model, surrogate); otherwise that of :attr:`fisher_source`.
        """
        model = getattr(self, "_fisher_model", None)
        if model is None:
            model = self.proxy if self.fisher_source is None else self.fisher_source()
            if not callable(getattr(model, "fisher_information", None)):
                raise TypeError(f"update={self.update!r} offers no Fisher information ({model!r} has none)")
            self._fisher_model = model
        return model.fisher_information(theta)


def grid_points_per_axis(n_particles: int, k: int) -> int:
    per_axis = round(n_particles ** (1.0 / k))
    if per_axis**k != n_particles:
        raise ValueError(f"a fixed grid needs n_particles = n ** {k}; got {n_particles}")
    return per_axis


def default_resample(particles: str | None, version: int) -> str | bool:
    """What ``resample=None`` means at env ``version`` (:data:`~.families.ENV_VERSIONS`): that version's resampler
    for particles drawn from the prior (``particles="random"``), no resampling (False) for fixed particles (a
    ``"grid"``, or the ``"calibration"`` grid of the table updates)."""
    particles = "random" if particles is None else check_choice("particles", particles, (*PARTICLES, CALIBRATION))
    return ENV_VERSIONS[version].resample if particles == "random" else False


def particle_layout(family: Family, particles: str | None, n_particles: int,
                    resample: bool | str) -> tuple[int, np.ndarray | None, str | None]:
    """``(n_particles, fixed grid or None, resampler or None)`` of a proxy that can be read anywhere in the box.

    ``particles="random"`` (or None, the env kwarg's default): drawn from the prior at reset; ``"grid"``: a
    fixed grid of cell centres.
    ``resample``: as :func:`~.beliefs.check_resample` takes it (:func:`~.envs.variants.make_variant` has
    replaced the env kwarg's None by :func:`default_resample`).
    """
    particles = "random" if particles is None else check_choice("particles", particles, PARTICLES)
    n_particles = check_int("n_particles", n_particles, low=2)
    resampler = check_resample(resample)
    fixed = None
    if particles == "grid":
        fixed = grid_particles(family.low, family.high, grid_points_per_axis(n_particles, family.n_phases))
    return n_particles, fixed, resampler
