"""Devices: where outcomes come from (DESIGN.md §2).

A device turns settings ``theta = phi + c`` into outcome probabilities and samples outcomes with
generators passed in (one per batch row, so a batch of envs draws exactly what the single envs
would). Estimators never look inside a device: they see outcomes, or a calibration grid.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .likelihoods import LikelihoodProxy
from .physics import InterferometerModel, as_settings

__all__ = ["Device", "IdealDevice", "DeviceLikelihood"]


class Device:
    """Base class: ``probabilities(theta)`` of shape ``(B, n_outcomes)`` and :meth:`sample`."""

    name: str = "device"
    family: str
    n_phases: int
    n_outcomes: int

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        """Outcome probabilities at settings ``theta`` (shape ``(..., k)``), shape ``(..., n_outcomes)``."""
        raise NotImplementedError

    def sample(self, theta: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """One outcome per row of ``theta`` (shape ``(B, k)``), row ``b`` drawn with ``rngs[b]``.

        Inverse-CDF sampling with one uniform number per row.
        """
        theta = as_settings(theta, self.n_phases)
        if theta.ndim != 2 or theta.shape[0] != len(rngs):
            raise ValueError(f"theta must have shape ({len(rngs)}, {self.n_phases}), got {theta.shape}")
        cdf = np.cumsum(self.probabilities(theta), axis=-1)
        u = np.array([rng.random() for rng in rngs]) * cdf[:, -1]
        outcomes = (cdf <= u[:, None]).sum(axis=-1)
        return np.minimum(outcomes, self.n_outcomes - 1)


class IdealDevice(Device):
    """A device that behaves exactly like a physical model (``device="ideal"``)."""

    def __init__(self, model: InterferometerModel):
        self.model = model
        self.family = model.name
        self.name = "ideal"
        self.n_phases = model.n_phases
        self.n_outcomes = model.n_outcomes

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        return self.model.probabilities(theta)

    def __repr__(self) -> str:
        return f"IdealDevice({self.model!r})"


class DeviceLikelihood(LikelihoodProxy):
    """The true likelihood of any device, as a proxy (a device's own probabilities, read exactly)."""

    def __init__(self, device: Device):
        self.device = device
        self.n_phases = device.n_phases
        self.n_outcomes = device.n_outcomes

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        probs = self.device.probabilities(theta)
        idx = np.broadcast_to(np.asarray(outcomes, dtype=np.int64)[:, None, None], probs.shape[:-1] + (1,))
        return np.take_along_axis(probs, idx, axis=-1)[..., 0]
