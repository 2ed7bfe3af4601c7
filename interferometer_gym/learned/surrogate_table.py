"""The surrogate likelihood tabulated once on a fine periodic grid, interpolated by compiled kernels.

A :class:`~interferometer_gym.learned.surrogate.SurrogateLikelihood` on a periodic calibration grid
is a 2 pi-periodic function of the settings (its features wrap ``theta`` into the grid range), so it
can be evaluated once at the ``N^k`` points of a periodic grid and read back by multilinear
interpolation. Interpolated probability vectors are convex combinations of probability vectors:
every value stays a probability and every row sums to one, nothing is clipped. A probe then costs
``2^k`` table reads per particle instead of the network's matrix products.

With the default ``N = 48`` on the shipped FourArm sets the mean total-variation distance to the
true likelihood (20000 random settings, as ``scripts/learned_report.py`` measures it) is 0.0195 on
the imperfect chip (network 0.0194) and 0.0159 on the ideal device (network 0.0179); the table is
0.004 to 0.006 from the network itself. MZ tables have 1024 points.

The network's Fisher information (for Fisher-greedy) is tabulated on the same grid and interpolated
alike. ``update="surrogate"`` reads the table by default when its surrogate is periodic;
``update_options={"evaluation": "network"}`` evaluates the network itself.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numba
import numpy as np

from ..calibration import GridSpec
from ..likelihoods import LikelihoodProxy, checked_probe, use_parallel
from .surrogate import TWO_PI, SurrogateLikelihood

__all__ = ["DEFAULT_POINTS_PER_AXIS", "TabulatedSurrogate"]

#: Grid points per axis of the table by number of phases (see the module docstring for the accuracy
#: this gives): one phase is cheap to tabulate finely, three phases take ``N^3`` network evaluations.
DEFAULT_POINTS_PER_AXIS = {1: 1024, 3: 48}


@numba.njit(cache=True, inline="always")
def _cell(theta, low, inv_step, n):  # pragma: no cover
    """Lower grid index ``0..n-1`` of ``theta`` wrapped into the period, and its fractional distance from it."""
    u = (theta - low) * inv_step
    u -= np.floor(u * (1.0 / n)) * n
    i = min(int(u), n - 1)  # u may round up to n
    return i, u - i


@numba.njit(cache=True, inline="always")
def _trilinear(v000, v001, v010, v011, v100, v101, v110, v111, fi, fj, fk):  # pragma: no cover
    """The trilinear interpolant of a cell's corner values ``v_ijk`` at fractions ``fi, fj, fk``."""
    c00 = v000 * (1.0 - fk) + v001 * fk
    c01 = v010 * (1.0 - fk) + v011 * fk
    c10 = v100 * (1.0 - fk) + v101 * fk
    c11 = v110 * (1.0 - fk) + v111 * fk
    return (c00 * (1.0 - fj) + c01 * fj) * (1.0 - fi) + (c10 * (1.0 - fj) + c11 * fj) * fi


@numba.njit(cache=True)
def _row3(particles, control, table, low, inv_step, n, out):  # pragma: no cover
    """Trilinear interpolation of one outcome's padded table at ``particles[m] + control`` (three phases)."""
    side = n + 1  # padded: index n repeats index 0, so that i + 1 needs no wrap
    plane = side * side
    for m in range(out.shape[0]):
        i, fi = _cell(particles[m, 0] + control[0], low, inv_step, n)
        j, fj = _cell(particles[m, 1] + control[1], low, inv_step, n)
        k, fk = _cell(particles[m, 2] + control[2], low, inv_step, n)
        base = i * plane + j * side + k
        out[m] = _trilinear(table[base], table[base + 1], table[base + side], table[base + side + 1],
                            table[base + plane], table[base + plane + 1], table[base + plane + side],
                            table[base + plane + side + 1], fi, fj, fk)


@numba.njit(cache=True)
def _row1(particles, control, table, low, inv_step, n, out):  # pragma: no cover
    """Linear interpolation of one outcome's padded table at ``particles[m] + control`` (one phase)."""
    for m in range(out.shape[0]):
        i, f = _cell(particles[m, 0] + control[0], low, inv_step, n)
        out[m] = table[i] * (1.0 - f) + table[i + 1] * f


@numba.njit(cache=True)
def _every_table(theta, tables, low, inv_step, n, out):  # pragma: no cover
    """``out[m, c]``: column ``c`` of the point-major padded ``tables`` (points x columns) interpolated at
    ``theta[m]``: one cell lookup per setting for all columns, the arithmetic of :func:`_row3` and :func:`_row1`."""
    side = n + 1
    plane = side * side
    for m in range(theta.shape[0]):
        if theta.shape[1] == 3:
            i, fi = _cell(theta[m, 0], low, inv_step, n)
            j, fj = _cell(theta[m, 1], low, inv_step, n)
            k, fk = _cell(theta[m, 2], low, inv_step, n)
            base = i * plane + j * side + k
            for c in range(tables.shape[1]):
                out[m, c] = _trilinear(tables[base, c], tables[base + 1, c], tables[base + side, c],
                                       tables[base + side + 1, c], tables[base + plane, c],
                                       tables[base + plane + 1, c], tables[base + plane + side, c],
                                       tables[base + plane + side + 1, c], fi, fj, fk)
        else:
            i, f = _cell(theta[m, 0], low, inv_step, n)
            for c in range(tables.shape[1]):
                out[m, c] = tables[i, c] * (1.0 - f) + tables[i + 1, c] * f


@numba.njit(cache=True)
def _row(particles, control, table, low, inv_step, n, out):  # pragma: no cover
    if particles.shape[1] == 3:
        _row3(particles, control, table, low, inv_step, n, out)
    else:
        _row1(particles, control, table, low, inv_step, n, out)


@numba.njit(cache=True)
def _serial(particles, controls, outcomes, tables, low, inv_step, n, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _row(particles[b], controls[b], tables[outcomes[b]], low, inv_step, n, out[b])


@numba.njit(parallel=True, cache=True)
def _parallel(particles, controls, outcomes, tables, low, inv_step, n, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _row(particles[b], controls[b], tables[outcomes[b]], low, inv_step, n, out[b])


class TabulatedSurrogate(LikelihoodProxy):
    """A periodic surrogate read from a table of its probabilities (see the module docstring).

    Args:
        surrogate: a surrogate trained on a periodic grid (FourArm or MZ).
        points_per_axis: table points per axis ``N`` (``N^k`` settings are evaluated once, here); default
            :data:`DEFAULT_POINTS_PER_AXIS`.
    """

    def __init__(self, surrogate: SurrogateLikelihood, points_per_axis: int | None = None):
        if not isinstance(surrogate, SurrogateLikelihood):
            raise TypeError(f"TabulatedSurrogate needs a SurrogateLikelihood, got {type(surrogate).__name__}")
        features = surrogate.features
        if not features.periodic:
            raise ValueError(f"a table needs a surrogate trained on a periodic grid; {surrogate!r} is not periodic "
                             f"(use the network evaluation)")
        if surrogate.n_phases not in (1, 3):
            raise ValueError(f"tables are compiled for 1 or 3 phases, got {surrogate.n_phases}")
        points_per_axis = DEFAULT_POINTS_PER_AXIS[surrogate.n_phases] if points_per_axis is None else points_per_axis
        if isinstance(points_per_axis, bool) or not isinstance(points_per_axis, (int, np.integer)) \
                or points_per_axis < 2:
            raise ValueError(f"points_per_axis must be an integer >= 2, got {points_per_axis!r}")
        self.surrogate = surrogate
        self.n_phases, self.n_outcomes = surrogate.n_phases, surrogate.n_outcomes
        self.grid = GridSpec(self.n_phases, int(points_per_axis), features.low, features.low + TWO_PI, True)
        self.tables = self._padded(surrogate.probabilities(self.grid.settings()))
        k = self.n_phases
        triu = np.triu_indices(k)
        self._triu = triu
        # column of the tabulated upper triangle that holds each entry (i, j) of a Fisher matrix, row-major
        column = np.empty((k, k), dtype=np.int64)
        column[triu], column[triu[::-1]] = np.arange(triu[0].size), np.arange(triu[0].size)
        self._symmetric = column.ravel()
        self._low, self._inv_step = float(self.grid.low), 1.0 / self.grid.step

    @cached_property
    def fisher_tables(self) -> np.ndarray:
        """The upper triangle of the network's Fisher information, tabulated like the probabilities.

        Built on first use (Fisher-greedy), as it costs several times the probabilities (about 10 s for FourArm).
        Point-major (a cell corner's entries side by side), unlike the probability tables: Fisher-greedy
        reads every entry at each setting.
        """
        fisher = self.surrogate.fisher_information(self.grid.settings())
        return np.ascontiguousarray(self._padded(fisher[:, self._triu[0], self._triu[1]]).T)

    def _padded(self, values: np.ndarray) -> np.ndarray:
        """Values at the grid settings ``(N^k, C)`` as ``C`` flat tables, padded for the kernels.

        Column-major (one column's reads stay together), each axis padded with its first point at
        the end (the period), so that a cell's upper corner needs no wrap.
        """
        n, k = self.grid.points_per_axis, self.n_phases
        columns = np.moveaxis(values.reshape((n,) * k + (values.shape[-1],)), -1, 0)
        padded = np.pad(columns, [(0, 0)] + [(0, 1)] * k, mode="wrap")
        return np.ascontiguousarray(padded.reshape(values.shape[-1], -1))

    @property
    def family(self) -> str:
        return self.surrogate.family

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        """Interpolated ``P(d | theta)`` for every outcome, shape ``(..., D)``."""
        return self._interpolate_all(self.tables.T, self.surrogate._check(theta))

    def _interpolate_all(self, tables: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Every column of ``tables`` (padded points x columns) interpolated at ``theta`` (shape ``(..., k)``),
        shape ``(..., columns)``."""
        flat = np.ascontiguousarray(theta.reshape(-1, self.n_phases), dtype=float)
        out = np.empty((flat.shape[0], tables.shape[1]))
        _every_table(flat, tables, self._low, self._inv_step, self.grid.points_per_axis, out)
        return out.reshape((*theta.shape[:-1], tables.shape[1]))

    def _interpolate(self, tables: np.ndarray, particles: np.ndarray, controls: np.ndarray,
                     rows: np.ndarray) -> np.ndarray:
        """``tables[rows[b]]`` at ``particles[b] + controls[b]``, shape ``(B, M)``."""
        out = np.empty(particles.shape[:2])
        kernel = _parallel if use_parallel(out.size) else _serial
        kernel(np.ascontiguousarray(particles, dtype=float), np.ascontiguousarray(controls, dtype=float),
               rows, tables, self._low, self._inv_step, self.grid.points_per_axis, out)
        return out

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        theta = self.surrogate._check(theta)
        return self.evaluate(theta, np.zeros((theta.shape[0], self.n_phases)), outcomes)

    def evaluate(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        controls, outcomes = checked_probe(self, controls, outcomes, prepared.shape[0])
        return self._interpolate(self.tables, prepared, controls, outcomes)

    def fisher_information(self, theta: np.ndarray) -> np.ndarray:
        """The network's Fisher information, interpolated from its table, shape ``(..., k, k)``.

        The interpolant's own gradients are piecewise constant, so the network's smooth Fisher
        information is tabulated instead; a convex combination of positive semi-definite matrices
        stays positive semi-definite.
        """
        entries = self._interpolate_all(self.fisher_tables, self.surrogate._check(theta))
        return entries[..., self._symmetric].reshape((*entries.shape[:-1], self.n_phases, self.n_phases))

    def __repr__(self) -> str:
        return f"TabulatedSurrogate({self.surrogate!r}, points_per_axis={self.grid.points_per_axis})"
