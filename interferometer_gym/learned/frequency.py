"""The paper's frequency baseline ("approx"): the relative outcome frequencies of the calibration grid.

``f[d, j] = counts[j, d] / r_j`` read by the same table lookup as the NN posterior
(:class:`~interferometer_gym.learned.table.TableLikelihood`). Raw zeros rule a particle out for good
(a true particle whose nearest grid point never showed the outcome dies), so additive smoothing
``(counts + alpha) / (r + D alpha)`` is offered: with ``alpha > 0`` no table entry is zero.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..validation import check_float
from .table import TableLikelihood

__all__ = ["frequency_likelihood", "frequency_table"]


def frequency_table(data: Any, smoothing: float = 0.0) -> np.ndarray:
    """``(counts + alpha) / (r_j + D alpha)`` transposed to shape ``(D, M)``; ``alpha = smoothing >= 0``."""
    alpha = check_float("smoothing", smoothing, low=0.0)
    counts = np.asarray(data.counts, dtype=float)
    smoothed = (counts + alpha) / (counts.sum(axis=1, keepdims=True) + counts.shape[1] * alpha)
    return np.ascontiguousarray(smoothed.T)


def frequency_likelihood(data: Any, smoothing: float = 0.0, interpolation: str = "nearest") -> TableLikelihood:
    """The frequency update as a likelihood proxy over the calibration grid of ``data``."""
    name = "frequencies" if smoothing == 0 else f"frequencies (smoothing {float(smoothing):g})"
    return TableLikelihood(frequency_table(data, smoothing), data.grid, interpolation, name=name)
