"""Circular statistics of a phase that is a full circle (docs/design.md §16).

A phase known on ``[low, low + 2 pi)`` is a point on the circle: its posterior's estimate is the circular mean
``arg sum_m w_m e^{i phi_m}`` (put back into the box), its loss the wrapped squared error (the difference taken in
``(-pi, pi]``) and its spread the Holevo variance ``|E e^{i phi}|^-2 - 1``. On a circle the Euclidean mean and
error are wrong: a posterior split between ``0.01`` and ``2 pi - 0.01`` is one narrow peak, whose Euclidean mean
``pi`` is as far from the truth as a point can be.

Pure functions of arrays, vectorised over leading axes. This module is a leaf: it imports nothing from the package.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["TWO_PI", "circular_mean", "circular_moment", "holevo_variance", "holevo_variance_of_errors",
           "into_period", "wrap", "wrapped_squared_error"]

TWO_PI = 2.0 * np.pi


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
    return into_period(np.angle(circular_moment(weights, phases)), low)


def wrapped_squared_error(estimate: Any, truth: Any) -> np.ndarray:
    """``wrap(estimate - truth)^2``: the squared distance on the circle (at most ``pi^2``)."""
    return wrap(np.asarray(estimate, dtype=np.float64) - np.asarray(truth, dtype=np.float64)) ** 2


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
