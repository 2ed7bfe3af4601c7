"""Circular statistics of a phase that is a full circle (docs/design.md §16).

A phase known on ``[low, low + 2 pi)`` is a point on the circle: its posterior's estimate is the circular mean
``arg sum_m w_m e^{i phi_m}`` (put back into the box), its loss the wrapped squared error (the difference taken in
``(-pi, pi]``) and its spread the Holevo variance ``|E e^{i phi}|^-2 - 1``. On a circle the Euclidean mean and
error are wrong: a posterior split between ``0.01`` and ``2 pi - 0.01`` is one narrow peak, whose Euclidean mean
``pi`` is as far from the truth as a point can be.

Pure functions of arrays, vectorised over leading axes, and their compiled twins for the filter's and the engine's
hot paths (``wrapped``, ``period_point``, ``row_circular_moments``, ``circular_move``, ``wrapped_squared_errors``: the
same formulas, element by element; ``tests/test_mz_v2.py`` compares them with the NumPy functions, the reference).
This module is a leaf: it imports nothing from the package.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

__all__ = ["TWO_PI", "angle", "circular_mean", "circular_moment", "circular_move", "holevo_variance",
           "holevo_variance_of_errors", "into_period", "period_point", "row_circular_moments", "wrap", "wrapped",
           "wrapped_squared_error", "wrapped_squared_errors", "wrapped_variance"]

TWO_PI = 2.0 * np.pi


def angle(z: Any) -> np.ndarray:
    """``np.angle(z)``, the argument of complex ``z`` in ``(-pi, pi]``, the same value wherever ``z`` lies in memory.

    It is ``arctan2`` of contiguous copies of the parts. NumPy 1.x on AVX-512 (SVML) computes ``arctan2`` of a
    strided input with libm instead when the new output lands within the input's stride span, which for ``z.imag``
    runs past the array's end; the two differ by an ulp in about a third of the values, so ``np.angle`` of one
    posterior gave one of two answers from run to run (docs/design.md §5.3)."""
    z = np.asarray(z)
    return np.arctan2(np.array(z.imag, order="C"), np.array(z.real, order="C"))  # copies, 0-d kept


def wrap(x: Any) -> np.ndarray:
    """``x`` taken modulo ``2 pi`` into ``(-pi, pi]`` (``pi`` stays ``pi``, ``-pi`` becomes ``pi``)."""
    x = np.asarray(x, dtype=np.float64)
    y = x - TWO_PI * np.round(x / TWO_PI)  # exact for |x| < pi, where nothing is subtracted
    return np.where(y <= -np.pi, y + TWO_PI, y)


def into_period(x: Any, low: Any = 0.0) -> np.ndarray:
    """``x`` taken modulo ``2 pi`` into ``[low, low + 2 pi)``."""
    x = np.asarray(x, dtype=np.float64)
    y = low + np.mod(x - low, TWO_PI)
    # np.mod may round a tiny negative offset up to exactly 2 pi: that is the phase ``low`` itself
    return np.where(y >= low + TWO_PI, low, y)


def circular_moment(weights: Any, phases: Any, harmonic: int = 1) -> np.ndarray:
    """``E e^{i m phi} = sum_j w_j e^{i m phi_j} / sum_j w_j`` over the last axis (``m = harmonic``), complex."""
    w = np.asarray(weights, dtype=np.float64)
    phi = np.asarray(phases, dtype=np.float64)
    return np.sum(w * np.exp(1j * harmonic * phi), axis=-1) / np.sum(w, axis=-1)


def circular_mean(weights: Any, phases: Any, low: Any = 0.0) -> np.ndarray:
    """The circular mean ``arg sum_j w_j e^{i phi_j}`` over the last axis, in ``[low, low + 2 pi)``.

    A posterior whose first moment is exactly 0 (e.g. uniform on an even grid) has no circular mean: its argument is
    taken as ``arg 0 = 0`` by NumPy's convention, i.e. the phase ``0`` put into the box.
    """
    return into_period(angle(circular_moment(weights, phases)), low)


def wrapped_squared_error(estimate: Any, truth: Any) -> np.ndarray:
    """``wrap(estimate - truth)^2``: the squared distance on the circle (at most ``pi^2``)."""
    return wrap(np.asarray(estimate, dtype=np.float64) - np.asarray(truth, dtype=np.float64)) ** 2


def wrapped_variance(weights: Any, phases: Any, centre: Any) -> np.ndarray:
    """``E wrap(phi - centre)^2``, the mean squared wrapped distance of the phases to ``centre`` over the last axis
    (at most ``pi^2``): about the circular mean, the posterior's expected wrapped squared error of its estimate, the
    circular spread the envs observe (docs/design.md §16)."""
    w = np.asarray(weights, dtype=np.float64)
    d = wrap(np.asarray(phases, dtype=np.float64) - np.asarray(centre, dtype=np.float64)[..., None])
    return np.sum(w * d * d, axis=-1) / np.sum(w, axis=-1)


def holevo_variance(moment: Any) -> np.ndarray:
    """The Holevo variance ``|m|^-2 - 1`` of a first circular moment ``m = E e^{i phi}`` (``inf`` when ``m = 0``).

    For a narrow distribution it is the variance; it is scale-free on the circle and 0 only for a point mass.
    """
    r2 = np.abs(np.asarray(moment)) ** 2
    with np.errstate(divide="ignore"):
        return np.where(r2 > 0, 1.0 / np.where(r2 > 0, r2, 1.0) - 1.0, np.inf)


def holevo_variance_of_errors(estimates: Any, truths: Any) -> float:
    """The Holevo variance ``|E e^{i (phi_hat - phi)}|^-2 - 1`` of a set of estimates against their truths (the
    figure of merit reported beside the wrapped mean squared error)."""
    errors = np.asarray(estimates, dtype=np.float64) - np.asarray(truths, dtype=np.float64)
    return float(holevo_variance(np.mean(np.exp(1j * errors))))


# -- compiled twins, element by element (the hot paths of beliefs.py and envs/engine.py) -----------------------------
@numba.njit(cache=True, inline="always")
def wrapped(x):  # pragma: no cover
    """:func:`wrap` of one number: ``x`` modulo ``2 pi`` into ``(-pi, pi]``."""
    y = x - TWO_PI * np.rint(x / TWO_PI)
    return y + TWO_PI if y <= -np.pi else y


@numba.njit(cache=True, inline="always")
def period_point(x, low):  # pragma: no cover
    """:func:`into_period` of one number: ``x`` modulo ``2 pi`` into ``[low, low + 2 pi)``."""
    y = low + (x - low) % TWO_PI
    return low if y >= low + TWO_PI else y


@numba.njit(cache=True)
def row_circular_moments(w, x, low, phasors, mean, cov):  # pragma: no cover
    """The circular moments of one cloud (normalised weights ``w``, particles ``x`` of shape ``(M, k)``, each phase a
    circle starting at ``low[i]``; ``phasors[m, i]`` = ``(cos x_mi, sin x_mi)``): ``mean[i]`` the circular mean
    ``arg sum_m w_m e^{i x_mi}`` put into ``[low_i, low_i + 2 pi)``, ``cov[i, j] = sum_m w_m d_mi d_mj`` with
    ``d_mi = wrap(x_mi - mean_i)``: the covariance of the wrapped deviations from it (for one phase
    :func:`wrapped_variance`)."""
    n_particles, k = x.shape
    for i in range(k):
        c = s = 0.0
        for m in range(n_particles):
            c += w[m] * phasors[m, i, 0]
            s += w[m] * phasors[m, i, 1]
        mean[i] = period_point(np.arctan2(s, c), low[i])
        for j in range(k):
            cov[i, j] = 0.0
    for m in range(n_particles):
        for i in range(k):
            di = wrapped(x[m, i] - mean[i])
            for j in range(i, k):
                cov[i, j] += w[m] * di * wrapped(x[m, j] - mean[j])
    for i in range(k):
        for j in range(i):
            cov[i, j] = cov[j, i]


@numba.njit(cache=True)
def circular_move(x, ancestor, mean, a, root, z, h, low):  # pragma: no cover
    """The Liu-West move on a box that is one period of every phase (``beliefs``, docs/design.md §5.2): particle
    ``m`` moves to ``mean + a wrap(x[ancestor[m]] - mean) + h root z[m]`` (every ancestor read before a particle
    moves), taken modulo ``2 pi`` into ``[low, low + 2 pi)``."""
    n_particles, k = x.shape
    start = np.empty((n_particles, k))
    for m in range(n_particles):
        for j in range(k):
            start[m, j] = mean[j] + a * wrapped(x[ancestor[m], j] - mean[j])
    for m in range(n_particles):
        for r in range(k):
            v = start[m, r]
            for j in range(k):
                v += h * root[r, j] * z[m, j]
            x[m, r] = period_point(v, low[r])


@numba.njit(cache=True)
def wrapped_squared_errors(estimate, truth, out):  # pragma: no cover
    """``out[b] = sum_i wrap(estimate[b, i] - truth[b, i])^2`` (:func:`wrapped_squared_error`), summed left to
    right."""
    for b in range(estimate.shape[0]):
        total = 0.0
        for i in range(estimate.shape[1]):
            d = wrapped(estimate[b, i] - truth[b, i])
            total += d * d
        out[b] = total
