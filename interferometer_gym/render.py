"""``render_mode="rgb_array"``: the posterior marginal of each phase, the estimate and the truth.

Drawn with matplotlib's object API on an Agg canvas (no pyplot, so no global figure state and no
display needed). Every frame has the same shape, :data:`RENDER_SHAPE`, whatever the env.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .envs.engine import EstimationEngine

__all__ = ["RENDER_SHAPE", "marginal_histogram", "render_belief"]

#: Height, width and channels of every rendered frame.
RENDER_SHAPE = (240, 720, 3)
_DPI = 100
#: Histogram bins per axis; a fixed grid with fewer distinct values is drawn point by point.
_BINS = 40


def marginal_histogram(values: np.ndarray, weights: np.ndarray, low: float, high: float,
                       bins: int = _BINS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted marginal of one phase: ``(left edges, widths, probability masses)``.

    Particles on a fixed grid with at most ``bins`` distinct values get one bar per value (a regular
    histogram would leave empty stripes between grid lines).
    """
    distinct, inverse = np.unique(values, return_inverse=True)
    if distinct.size <= bins:
        mass = np.bincount(inverse, weights=weights, minlength=distinct.size)
        step = np.min(np.diff(distinct)) if distinct.size > 1 else (high - low)
        return distinct - 0.4 * step, np.full(distinct.size, 0.8 * step), mass
    mass, edges = np.histogram(values, bins=bins, range=(low, high), weights=weights)
    return edges[:-1], np.diff(edges), mass


def render_belief(engine: EstimationEngine, row: int) -> np.ndarray:
    """An RGB frame ``RENDER_SHAPE`` (uint8) of row ``row`` of the engine: one panel per phase."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not 0 <= row < engine.n_envs:
        raise ValueError(f"row must lie in [0, {engine.n_envs}), got {row}")
    belief, family = engine.belief, engine.variant.family
    k = family.n_phases
    height, width, _ = RENDER_SHAPE
    fig = Figure(figsize=(width / _DPI, height / _DPI), dpi=_DPI)
    canvas = FigureCanvasAgg(fig)
    axes = fig.subplots(1, k, squeeze=False)[0]
    estimate, truth = belief.mean[row], engine.true_phase[row]
    for i, ax in enumerate(axes):
        left, widths, mass = marginal_histogram(belief.particles[row, :, i], belief.weights[row],
                                                family.low[i], family.high[i])
        ax.bar(left, mass, width=widths, align="edge", color="tab:blue", alpha=0.7, label="posterior")
        ax.axvline(truth[i], color="black", linestyle="--", label="truth")
        ax.axvline(estimate[i], color="tab:red", label="estimate")
        ax.set_xlim(family.low[i], family.high[i])
        ax.set_xlabel(f"phi{i + 1}" if k > 1 else "phi")
        ax.set_yticks([])
    axes[0].legend(loc="upper left", fontsize=7)
    qloss = float(np.sum((estimate - truth) ** 2))
    fig.suptitle(f"{family.name}: probe {engine.probes_used[row]}/{engine.n_probes}, Qloss {qloss:.3g}", fontsize=9)
    fig.tight_layout()
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    if image.shape != RENDER_SHAPE:  # figure size and dpi fix the shape; a mismatch is a bug here
        raise RuntimeError(f"rendered frame has shape {image.shape}, expected {RENDER_SHAPE}")
    return image
