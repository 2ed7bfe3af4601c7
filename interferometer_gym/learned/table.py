"""Table proxies: a table ``T[d, j]`` over a regular calibration grid, read at ``theta = phi + c``.

The paper's NN posterior and its frequency baseline are both this proxy with different tables
(docs/design.md §5): ``P_NN(theta_j | d) / p(theta_j)`` and ``f[d, j]``. The table is read by one
lookup per particle:

- ``"nearest"`` (the paper): the grid point nearest to ``theta``;
- ``"linear"``: multilinear interpolation between the ``2^k`` surrounding grid points.

Periodic grids (one full period ``[low, low + 2 pi)``) wrap ``theta`` modulo 2 pi. Non-periodic grids
(``[low, high]`` with both ends) read a setting outside the grid at the nearest end point: the
table is constant beyond its ends (documented clamping; keep ``theta`` inside such a grid, e.g. with
``c = 0`` on the MZ ``[0, pi]`` grid, as in the paper's Fig. 2a).

Speed: :meth:`TableLikelihood.prepare` stores each particle's position in grid units, so a probe
costs one addition of the control (also in grid units), one rounding (or floor) per axis and one
table read (``2^k`` for ``"linear"``) per particle. For particles on grid points this is exactly
"the particle's index plus the control's nearest index offset" (up to ties, which have measure
zero for continuous controls); for particles anywhere else it is still the direct lookup of
``phi + c``, so no special case is needed. Rows run serially, or on numba threads for large batches
(:func:`~interferometer_gym.likelihoods.use_parallel`, the rule of every kernel in the package).
"""

from __future__ import annotations

from functools import cached_property

import numba
import numpy as np

from ..calibration import GridSpec
from ..likelihoods import LikelihoodProxy, check_candidate_shapes, output_array, use_parallel

__all__ = ["INTERPOLATIONS", "TableLikelihood", "grid_points_in_box"]

INTERPOLATIONS = ("nearest", "linear")
TWO_PI = 2.0 * np.pi


def grid_points_in_box(grid: GridSpec, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Grid points inside an estimation box, in box coordinates, shape ``(n, k)``, last axis fastest.

    Periodic grids: each grid point once, at its representative in the half-open box ``(low, high]``
    (the paper's ``(0, pi]^3`` holds ``(N_phi / 2)^3`` points of the ``[-pi, pi)^3`` grid).
    Non-periodic grids: the points in the closed box ``[low, high]``. Raises ``ValueError`` when an
    axis gets no point.
    """
    k = grid.n_phases
    low = np.broadcast_to(np.asarray(low, dtype=float), (k,))
    high = np.broadcast_to(np.asarray(high, dtype=float), (k,))
    axis, tol = grid.axis, 1e-9 * grid.step
    axes = []
    for lo, hi in zip(low, high, strict=True):
        if grid.periodic:
            rep = lo + np.mod(axis - lo, TWO_PI)  # in [lo, lo + 2 pi)
            rep = np.where(rep <= lo + tol, rep + TWO_PI, rep)  # in (lo, lo + 2 pi]
            inside = np.sort(rep[rep <= hi + tol])
        else:
            inside = axis[(axis >= lo - tol) & (axis <= hi + tol)]
        if inside.size == 0:
            raise ValueError(f"the calibration grid {grid} has no point inside the box [{lo}, {hi}]")
        axes.append(inside)
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1)


@numba.njit(cache=True, inline="always")
def _wrap(i, n):  # pragma: no cover
    """``i % n`` (in ``0..n-1``) by adding or subtracting periods: an integer division costs more, and ``phi + c``
    lies within a period or two of the grid."""
    while i >= n:
        i -= n
    while i < 0:
        i += n
    return i


# Inlined into every loop over particles (a call per particle, with its array views, would cost as much as
# the lookup itself).
@numba.njit(inline="always")
def _nearest_point(pos, m, shift, n, periodic):  # pragma: no cover
    """The flat index of the grid point nearest to ``pos[m] + shift`` (grid units)."""
    flat = 0
    for a in range(pos.shape[1]):
        i = int(np.floor(pos[m, a] + shift[a] + 0.5))
        i = _wrap(i, n) if periodic else min(max(i, 0), n - 1)
        flat = flat * n + i
    return flat


@numba.njit(cache=True)
def _nearest_row(pos, shift, row, n, periodic, out):  # pragma: no cover
    """``row`` at the grid point nearest to ``pos[m] + shift`` for each particle ``m``."""
    for m in range(pos.shape[0]):
        out[m] = row[_nearest_point(pos, m, shift, n, periodic)]


@numba.njit(cache=True)
def _linear_row(pos, shift, row, n, periodic, out):  # pragma: no cover
    """``row`` interpolated multilinearly at ``pos[m] + shift`` for each particle ``m``."""
    n_particles, k = pos.shape
    base = np.empty(k, dtype=np.int64)
    frac = np.empty(k)
    for m in range(n_particles):
        for a in range(k):
            u = pos[m, a] + shift[a]
            if not periodic:
                u = min(max(u, 0.0), n - 1.0)
            f = np.floor(u)
            i = int(f)
            if not periodic and i > n - 2:
                i = n - 2
            base[a] = i
            frac[a] = u - i
        value = 0.0
        for corner in range(1 << k):
            weight = 1.0
            flat = 0
            for a in range(k):
                bit = (corner >> (k - 1 - a)) & 1
                i = base[a] + bit
                if periodic:
                    i = _wrap(i, n)
                weight *= frac[a] if bit else 1.0 - frac[a]
                flat = flat * n + i
            value += weight * row[flat]
        out[m] = value


@numba.njit(inline="always")
def _corners3_periodic(pos, m, s0, s1, s2, n):  # pragma: no cover
    """The eight grid corners (flat indices) around ``pos[m] + shift`` on a periodic three-phase grid and their
    multilinear weights, in :func:`_linear_row`'s corner order, each weight the same product ``(g0 g1) g2``."""
    u0, u1, u2 = pos[m, 0] + s0, pos[m, 1] + s1, pos[m, 2] + s2
    i0, i1, i2 = int(np.floor(u0)), int(np.floor(u1)), int(np.floor(u2))
    f0, f1, f2 = u0 - i0, u1 - i1, u2 - i2
    a0, a1, a2 = _wrap(i0, n), _wrap(i1, n), _wrap(i2, n)
    b0, b1, b2 = _wrap(i0 + 1, n), _wrap(i1 + 1, n), _wrap(i2 + 1, n)
    e0, e1, e2 = 1.0 - f0, 1.0 - f1, 1.0 - f2
    r00, r01, r10, r11 = (a0 * n + a1) * n, (a0 * n + b1) * n, (b0 * n + a1) * n, (b0 * n + b1) * n
    corners = (r00 + a2, r00 + b2, r01 + a2, r01 + b2, r10 + a2, r10 + b2, r11 + a2, r11 + b2)
    weights = (e0 * e1 * e2, e0 * e1 * f2, e0 * f1 * e2, e0 * f1 * f2,
               f0 * e1 * e2, f0 * e1 * f2, f0 * f1 * e2, f0 * f1 * f2)
    return corners, weights


@numba.njit(cache=True)
def _linear_row3_periodic(pos, shift, row, n, out):  # pragma: no cover
    """:func:`_linear_row` for three phases on a periodic grid, unrolled: the same corners in the same order,
    each weight the same product ``(g0 g1) g2``, so the same numbers, without the per-axis loops and arrays
    (the v1 table updates read 1000 moving particles this way at every step)."""
    s0, s1, s2 = shift[0], shift[1], shift[2]
    for m in range(pos.shape[0]):
        (p0, p1, p2, p3, p4, p5, p6, p7), (w0, w1, w2, w3, w4, w5, w6, w7) = _corners3_periodic(pos, m, s0, s1,
                                                                                                 s2, n)
        value = 0.0
        value += w0 * row[p0]
        value += w1 * row[p1]
        value += w2 * row[p2]
        value += w3 * row[p3]
        value += w4 * row[p4]
        value += w5 * row[p5]
        value += w6 * row[p6]
        value += w7 * row[p7]
        out[m] = value


@numba.njit(cache=True)
def _linear_outcomes3_periodic(pos, shift, table_t, n, out):  # pragma: no cover
    """``out[d, m]``: :func:`_linear_row3_periodic` of every outcome's row ``d`` (read from the outcome-minor
    table ``table_t[point, d]``), the corners and weights found once per particle for all outcomes: the same
    products and sums in the same order, so the same numbers."""
    s0, s1, s2 = shift[0], shift[1], shift[2]
    for m in range(pos.shape[0]):
        (p0, p1, p2, p3, p4, p5, p6, p7), (w0, w1, w2, w3, w4, w5, w6, w7) = _corners3_periodic(pos, m, s0, s1,
                                                                                                 s2, n)
        for d in range(table_t.shape[1]):
            value = 0.0
            value += w0 * table_t[p0, d]
            value += w1 * table_t[p1, d]
            value += w2 * table_t[p2, d]
            value += w3 * table_t[p3, d]
            value += w4 * table_t[p4, d]
            value += w5 * table_t[p5, d]
            value += w6 * table_t[p6, d]
            value += w7 * table_t[p7, d]
            out[d, m] = value


@numba.njit(cache=True)
def _row(pos, shift, row, n, periodic, linear, out):  # pragma: no cover
    if linear and periodic and pos.shape[1] == 3:
        _linear_row3_periodic(pos, shift, row, n, out)
    elif linear:
        _linear_row(pos, shift, row, n, periodic, out)
    else:
        _nearest_row(pos, shift, row, n, periodic, out)


# Serial and threaded loops over rows around the same row function (see likelihoods.use_parallel).
@numba.njit(cache=True)
def _serial(pos, shift, outcomes, table, n, periodic, linear, out):  # pragma: no cover
    for b in range(pos.shape[0]):
        _row(pos[b], shift[b], table[outcomes[b]], n, periodic, linear, out[b])


@numba.njit(parallel=True, cache=True)
def _parallel(pos, shift, outcomes, table, n, periodic, linear, out):  # pragma: no cover
    for b in numba.prange(pos.shape[0]):
        _row(pos[b], shift[b], table[outcomes[b]], n, periodic, linear, out[b])


# Every outcome at candidate controls (TableLikelihood.outcome_probabilities): the grid lookup of a setting is
# made once and serves all D outcomes, read from the outcome-minor table ``T^T[j, d]``.
@numba.njit(cache=True)
def _candidates_row(pos, shifts, table, table_t, n, periodic, linear, out):  # pragma: no cover
    """``out[j, d, m]``: outcome ``d``'s value at ``pos[m] + shifts[j]``, normalised over the outcomes
    (0 where they sum to 0). ``"nearest"`` makes one lookup for all outcomes; ``"linear"`` interpolates
    each outcome's row."""
    n_particles = pos.shape[0]
    n_outcomes = table.shape[0]
    for j in range(shifts.shape[0]):
        if linear and periodic and pos.shape[1] == 3:
            _linear_outcomes3_periodic(pos, shifts[j], table_t, n, out[j])
        elif linear:
            for d in range(n_outcomes):
                _linear_row(pos, shifts[j], table[d], n, periodic, out[j, d])
        else:
            for m in range(n_particles):
                flat = _nearest_point(pos, m, shifts[j], n, periodic)
                for d in range(n_outcomes):
                    out[j, d, m] = table_t[flat, d]
        for m in range(n_particles):
            total = 0.0
            for d in range(n_outcomes):
                total += out[j, d, m]
            for d in range(n_outcomes):
                out[j, d, m] = out[j, d, m] / total if total > 0.0 else 0.0


@numba.njit(cache=True)
def _candidates_serial(pos, shifts, table, table_t, n, periodic, linear, out):  # pragma: no cover
    for b in range(pos.shape[0]):
        _candidates_row(pos[b], shifts[b], table, table_t, n, periodic, linear, out[b])


@numba.njit(parallel=True, cache=True)
def _candidates_parallel(pos, shifts, table, table_t, n, periodic, linear, out):  # pragma: no cover
    for b in numba.prange(pos.shape[0]):
        _candidates_row(pos[b], shifts[b], table, table_t, n, periodic, linear, out[b])


class TableLikelihood(LikelihoodProxy):
    """A likelihood proxy read from a table ``T[d, j]`` over a regular grid (see the module docstring).

    Args:
        table: shape ``(D, M)``, non-negative and finite, ``M = grid.n_points`` in grid order.
        grid: the :class:`~interferometer_gym.calibration.GridSpec` of the table's columns.
        interpolation: ``"nearest"`` (paper) or ``"linear"`` (periodic multilinear).
        name: a label for ``repr`` (e.g. ``"NN posterior"``, ``"frequencies"``).
    """

    def __init__(self, table: np.ndarray, grid: GridSpec, interpolation: str = "nearest", name: str = "table"):
        table = np.ascontiguousarray(table, dtype=float)
        if not isinstance(grid, GridSpec):
            raise TypeError(f"grid must be a GridSpec, got {type(grid).__name__}")
        if table.ndim != 2 or table.shape[1] != grid.n_points:
            raise ValueError(f"table must have shape (D, {grid.n_points}) for grid {grid}, got {table.shape}")
        if not np.all(np.isfinite(table)) or np.any(table < 0):
            raise ValueError("table values must be finite and non-negative")
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"unknown interpolation {interpolation!r}; valid: {list(INTERPOLATIONS)}")
        if interpolation == "linear" and grid.points_per_axis < 2:
            raise ValueError("linear interpolation needs at least 2 grid points per axis")
        self.table, self.grid, self.interpolation, self.name = table, grid, interpolation, name
        self.n_phases, self.n_outcomes = grid.n_phases, table.shape[0]

    def prepare(self, particles: np.ndarray) -> np.ndarray:
        """Particle positions in grid units ``(phi - low) / step``, shape ``(B, M, k)``."""
        particles = np.asarray(particles, dtype=float)
        if particles.ndim != 3 or particles.shape[2] != self.n_phases:
            raise ValueError(f"theta must have shape (B, M, {self.n_phases}), got {particles.shape}")
        if not np.all(np.isfinite(particles)):
            raise ValueError("theta must be finite")
        return np.ascontiguousarray((particles - self.grid.low) / self.grid.step)

    def evaluate(self, prepared: np.ndarray, controls: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        shift = np.ascontiguousarray(np.asarray(controls, dtype=float) / self.grid.step)
        return self._read(prepared, shift, outcomes)

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        return self._read(self.prepare(theta), np.zeros((theta.shape[0], self.n_phases)), outcomes)

    def _read(self, pos: np.ndarray, shift: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        if shift.shape != (pos.shape[0], self.n_phases) or not np.all(np.isfinite(shift)):
            raise ValueError(f"controls must be finite with shape ({pos.shape[0]}, {self.n_phases}), got {shift.shape}")
        outcomes = np.ascontiguousarray(outcomes, dtype=np.int64)
        if outcomes.shape != (pos.shape[0],) or np.any((outcomes < 0) | (outcomes >= self.n_outcomes)):
            raise ValueError(f"outcomes must be {pos.shape[0]} integers in [0, {self.n_outcomes}), got {outcomes}")
        out = np.empty(pos.shape[:2])
        kernel = _parallel if use_parallel(out.size) else _serial
        kernel(pos, shift, outcomes, self.table, self.grid.points_per_axis, self.grid.periodic,
               self.interpolation == "linear", out)
        return out

    @cached_property
    def table_by_point(self) -> np.ndarray:
        """The table outcome-minor, ``(M, D)``: the D values of a grid point in one cache line."""
        return np.ascontiguousarray(self.table.T)

    def outcome_probabilities(self, particles: np.ndarray, controls: np.ndarray,
                              out: np.ndarray | None = None) -> np.ndarray:
        """As :meth:`LikelihoodProxy.outcome_probabilities` (normalised over the outcomes, all-zero settings
        give 0), compiled: one grid lookup per particle and candidate serves every outcome."""
        particles, controls = check_candidate_shapes(particles, controls, self.n_phases)
        n_envs, n_particles = particles.shape[:2]
        out = output_array(out, (n_envs, controls.shape[1], self.n_outcomes, n_particles))
        kernel = _candidates_parallel if use_parallel(n_envs * controls.shape[1] * n_particles) else _candidates_serial
        shifts = np.ascontiguousarray(controls / self.grid.step)
        kernel(self.prepare(particles), shifts, self.table, self.table_by_point, self.grid.points_per_axis,
               self.grid.periodic, self.interpolation == "linear", out)
        return out

    def __repr__(self) -> str:
        return f"TableLikelihood({self.name}, {self.interpolation}, grid={self.grid})"
