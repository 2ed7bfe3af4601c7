"""Drifting phases: the Gaussian random walk of the truth and of the filter's belief (docs/design.md §18).

A drift is the standard deviation of a Gaussian random walk of the true phases: per probe, or per unit resource
where a probe has a resource (the resource families; a probe of resource ``r`` then moves each phase by
``N(0, drift^2 r)``). After each probe the truth takes one step of the walk; on a circle (a box that is one period
of the phase) it wraps, in a box it reflects at the edges. The filter diffuses its belief by the same walk
(QInfer's ``RandomWalkModel``), or by ``filter_drift`` to model a mismatch.

This module holds what every family shares: the check of a drift argument (:func:`check_drift`), the walk's
boundary rules (:func:`reflect_into`, :func:`walk`) and the cell-to-cell kernel of a grid posterior
(:func:`grid_kernel`, :func:`diffuse_grid`). It imports nothing from the package but
:mod:`~interferometer_gym.validation`.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

from .validation import check_array

__all__ = ["DRIFT_CARD", "BeliefWalk", "check_drift", "diffuse_grid", "diffuse_rows", "drift_std", "grid_kernel",
           "kernel_reach", "kernel_taps", "reflect_into", "walk"]

#: What ``drift=`` and ``filter_drift=`` are, as the env cards' ``## Arguments`` section says it.
DRIFT_CARD = """- ``drift`` (0.0): the standard deviation (radians) of a Gaussian random walk of the true phases
  per probe, a number (every phase) or one per phase, ``>= 0``. After each probe the truth takes one step; on a
  circle (``MZ``'s full range) it wraps, in a box it reflects at the edges. ``0`` keeps the truth still,
  bit for bit as without the kwarg.
- ``filter_drift`` (None): the walk the filter assumes between probes (QInfer's ``RandomWalkModel``): its
  particles take a step of ``N(0, filter_drift^2)`` each (an exact grid posterior is convolved with the
  walk's cell-to-cell kernel instead). None: ``drift``, the true walk; ``0``: a static filter, which
  ignores the drift and loses lock on a drifting truth; another value models a mismatch."""


def check_drift(name: str, value: Any, n_phases: int | None = None) -> np.ndarray:
    """``value`` as a float64 array of standard deviations: a number or, for ``n_phases`` phases, a number or
    one per phase (shape ``(n_phases,)``, returned as such), finite and ``>= 0``; ``TypeError`` or
    ``ValueError`` naming ``name`` otherwise."""
    arr = check_array(name, value, finite=False)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if np.any(arr < 0):
        raise ValueError(f"{name} must be >= 0 (a standard deviation), got {value!r}")
    if n_phases is None:
        if arr.ndim > 1:
            raise ValueError(f"{name} must be a number or one number per phase, got shape {arr.shape}")
        return arr
    if arr.shape not in ((), (n_phases,)):
        raise ValueError(f"{name} must be a number or one per phase, shape ({n_phases},); got shape {arr.shape}")
    return np.broadcast_to(arr, (n_phases,)).astype(np.float64)


def drift_std(drift: Any, filter_drift: Any, n_phases: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The walk of the truth and the filter's, each a ``(n_phases,)`` array or None where it is 0 (nothing moves,
    nothing is drawn): ``filter_drift=None`` is ``drift``."""
    truth = check_drift("drift", drift, n_phases)
    belief = truth if filter_drift is None else check_drift("filter_drift", filter_drift, n_phases)
    return (truth if truth.any() else None), (belief if belief.any() else None)


@numba.njit(cache=True, inline="always")
def _reflected(x, low, high):  # pragma: no cover
    """``x`` reflected into ``[low, high]`` at its edges (as often as needed: a mirror, period ``2 (high - low)``)."""
    width = high - low
    y = (x - low) % (2.0 * width)
    return low + (y if y <= width else 2.0 * width - y)


@numba.njit(cache=True)
def walk(x, std, normals, low, high, circular):  # pragma: no cover
    """One step of the walk of every row of ``x`` (shape ``(B, k)``, in place): ``x += std * normals``, then wrapped
    into ``[low, high)`` (``circular``) or reflected into ``[low, high]``."""
    for b in range(x.shape[0]):
        for i in range(x.shape[1]):
            v = x[b, i] + std[i] * normals[b, i]
            if circular:
                v = low[i] + (v - low[i]) % (high[i] - low[i])
                if v >= high[i]:  # a hair below low rounds up to high, the same point as low
                    v = low[i]
            elif v < low[i] or v > high[i]:
                v = _reflected(v, low[i], high[i])
            x[b, i] = v


def reflect_into(x: Any, low: Any, high: Any) -> np.ndarray:
    """``x`` reflected into ``[low, high]`` at the edges, as the walk of a box does (NumPy, for tests and tools)."""
    x, low, high = np.asarray(x, dtype=float), np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    width = high - low
    y = np.mod(x - low, 2 * width)
    return low + np.where(y <= width, y, 2 * width - y)


def grid_kernel(std: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """The walk's cell-to-cell kernel on an even grid of cell centres with ``spacing``: ``(offsets, probs)``, where
    ``probs[i]`` is the probability that a phase spread uniformly over a cell lies ``offsets[i]`` cells away after
    a step of ``N(0, std^2)`` on the line (truncated where it falls below ``1e-17`` of the whole; it sums to 1).
    :func:`diffuse_grid` folds it onto a circle or reflects it at the edges of a box.

    The cell-integrated Gaussian is used, so that a step smaller than a cell still diffuses (a grid of point
    masses would keep it still). Compiled (:func:`kernel_taps`): a resource family's probes each take a step of
    their own."""
    size = 2 * kernel_reach(std, spacing) + 1
    offsets, probs = np.empty(size, dtype=np.int64), np.empty(size)
    count = kernel_taps(std, spacing, offsets, probs)
    return offsets[:count].copy(), probs[:count].copy()


@numba.njit(cache=True)
def kernel_reach(std, spacing):  # pragma: no cover
    """How many cells :func:`grid_kernel` looks either way (0 for no step): ``ceil(9 std / spacing) + 1``."""
    return math.ceil(9 * std / spacing) + 1 if std > 0 else 0


@numba.njit(cache=True)
def kernel_taps(std, spacing, offsets, probs):  # pragma: no cover
    """:func:`grid_kernel` into ``offsets[:count]`` (ascending) and ``probs[:count]``, each at least
    ``2 kernel_reach + 1`` long; returns ``count``. Its sums are NumPy's (:func:`_pairwise_sum`)."""
    if not std > 0:
        offsets[0], probs[0] = 0, 1.0
        return 1
    reach = kernel_reach(std, spacing)
    size = 2 * reach + 1
    _half_kernel(std, spacing, probs[reach:size])  # P(0) .. P(reach), then mirrored: P(-reach) .. P(reach)
    for d in range(1, reach + 1):
        probs[reach - d] = probs[reach + d]
    threshold = 1e-17 * _pairwise_sum(probs, 0, size)
    count = 0
    for i in range(size):  # the kept taps moved to the front (never past the one read)
        if probs[i] > threshold:
            offsets[count], probs[count] = i - reach, probs[i]
            count += 1
    total = _pairwise_sum(probs, 0, count)
    for i in range(count):
        probs[i] /= total
    return count


@numba.njit(cache=True)
def _pairwise_sum(a, start, n):  # pragma: no cover
    """``a[start:start + n].sum()`` as NumPy adds a contiguous float64 array, so that a compiled kernel equals the one
    NumPy computed bit for bit: its pairwise summation, a block of at most 128 in eight interleaved sums
    (:func:`_block_sum`), a longer run halved at a multiple of 8 and its halves' sums added. The halving is walked with
    a stack rather than recursion (a recursive function does not survive numba's on-disk cache)."""
    # frames: the run (first, length), then its left half's sum once known (stage 1: waiting for the right half)
    first, length = np.empty(64, dtype=np.int64), np.empty(64, dtype=np.int64)
    left, stage = np.empty(64), np.zeros(64, dtype=np.int64)
    depth, first[0], length[0], value = 0, start, n, 0.0
    while True:
        if stage[depth] == 0 and length[depth] > 128:  # split: the left half first
            stage[depth] = 1
            first[depth + 1], length[depth + 1], stage[depth + 1] = first[depth], _left_length(length[depth]), 0
            depth += 1
            continue
        if stage[depth] == 0:
            value = _block_sum(a, first[depth], length[depth])
        elif stage[depth] == 1:  # the left half's sum is value: now the right half
            left[depth], stage[depth] = value, 2
            half = _left_length(length[depth])
            first[depth + 1], length[depth + 1], stage[depth + 1] = first[depth] + half, length[depth] - half, 0
            depth += 1
            continue
        else:
            value = left[depth] + value
        if depth == 0:
            return value
        depth -= 1


@numba.njit(cache=True, inline="always")
def _left_length(n):  # pragma: no cover
    half = n // 2
    return half - half % 8


@numba.njit(cache=True, inline="always")
def _block_sum(a, start, n):  # pragma: no cover
    """NumPy's sum of at most 128 contiguous float64: below 8 in order, else eight interleaved sums, paired, then the
    rest in order."""
    if n < 8:
        total = 0.0
        for i in range(start, start + n):
            total += a[i]
        return total
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    while i < n - n % 8:
        j = start + i
        r0, r1, r2, r3 = r0 + a[j], r1 + a[j + 1], r2 + a[j + 2], r3 + a[j + 3]
        r4, r5, r6, r7 = r4 + a[j + 4], r5 + a[j + 5], r6 + a[j + 6], r7 + a[j + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for j in range(start + i, start + n):
        total += a[j]
    return total


@numba.njit(cache=True)
def _half_kernel(std, spacing, half):  # pragma: no cover
    """``half[d]`` for ``d = 0 .. len - 1``: ``P(d) = E_u P(d s <= u + z < (d + 1) s)`` with ``s = spacing / std``,
    ``u ~ U[0, s)``, ``z ~ N(0, 1)``, the second difference of ``G(t) = t Phi(t) + phi(t)`` (the integral of Phi);
    ``P(-d) = P(d)``, and for ``d >= 0`` it is taken at ``-t`` (``G(t) = t + G(-t)``), where ``G`` is small and
    accurate. Rounding in the far tail below 0 is set to 0."""
    s = spacing / std
    norm = 1.0 / math.sqrt(2.0 * math.pi)
    g_prev = s * 0.5 * math.erfc(-s / math.sqrt(2.0)) + math.exp(-0.5 * s * s) * norm  # G(s), for d = 0 only
    g_here = norm  # G(0)
    for d in range(half.size):
        t = -(d + 1) * s
        g_next = t * 0.5 * math.erfc(-t / math.sqrt(2.0)) + math.exp(-0.5 * t * t) * norm
        value = (s + 2.0 * g_next - 2.0 * g_here) / s if d == 0 else (g_next - 2.0 * g_here + g_prev) / s
        half[d] = value if value > 0.0 else 0.0
        g_prev, g_here = g_here, g_next


@numba.njit(cache=True)
def _fold(index, n, circular):  # pragma: no cover
    """Cell ``index`` of a line folded onto ``n`` cells: wrapped, or reflected at the edges (cell -1 is cell 0). Within
    one length of the line, the usual case, without the division of the modulo."""
    if 0 <= index < n:
        return index
    if -n <= index < 0:
        return index + n if circular else -index - 1
    if n <= index < 2 * n:
        return index - n if circular else 2 * n - 1 - index
    if circular:
        return index % n
    y = index % (2 * n)
    return y if y < n else 2 * n - 1 - y


@numba.njit(cache=True)
def diffuse_grid(weights, rows, shape, offsets, probs, circular, scratch):  # pragma: no cover
    """Convolve each row in ``rows`` of ``weights`` (shape ``(B, prod(shape))``, a grid of cell centres laid out
    C-order over the axes of ``shape``) with the kernel ``(offsets[a], probs[a])`` of each axis ``a`` (the
    padded arrays of :func:`grid_kernel`, zero-probability entries ignored), folded onto the circle or reflected
    at the box's edges (``circular``), in place. ``scratch``: a float64 array of ``prod(shape)``."""
    n_total = weights.shape[1]
    for r in range(rows.size):
        b = rows[r]
        stride = n_total
        for a in range(len(shape)):
            n = shape[a]
            stride //= n
            # the kernel's reach: a cell at least this far from both edges needs no folding (the same sums, in
            # the same order, without the modulo of the fold on every tap)
            first, last = 0, 0
            for t in range(offsets.shape[1]):
                if probs[a, t] != 0.0:
                    first, last = min(first, offsets[a, t]), max(last, offsets[a, t])
            for j in range(n_total):
                scratch[j] = 0.0
            cell, within = 0, -1  # (j // stride) % n and j % stride, counted rather than divided
            for j in range(n_total):
                within += 1
                if within == stride:
                    within = 0
                    cell = cell + 1 if cell + 1 < n else 0
                w = weights[b, j]
                if w == 0.0:
                    continue
                if cell + first >= 0 and cell + last < n:
                    for t in range(offsets.shape[1]):
                        p = probs[a, t]
                        if p != 0.0:
                            scratch[j + offsets[a, t] * stride] += w * p
                    continue
                base = j - cell * stride
                for t in range(offsets.shape[1]):
                    p = probs[a, t]
                    if p == 0.0:
                        continue
                    scratch[base + _fold(cell + offsets[a, t], n, circular) * stride] += w * p
            total = 0.0
            for j in range(n_total):
                total += scratch[j]
            for j in range(n_total):
                weights[b, j] = scratch[j] / total


@numba.njit(cache=True)
def diffuse_rows(weights, rows, stds, spacing, circular, scratch):  # pragma: no cover
    """:func:`diffuse_grid` of a one-axis grid (``weights``: ``(B, n)``) with a step of its own for each row:
    ``rows[i]`` by :func:`grid_kernel` ``(stds[i], spacing)``, equal to it bit for bit (the kernel is built compiled,
    :func:`kernel_taps`, and :func:`_convolve_line` adds the same terms in the same order)."""
    offsets, probs = np.empty(0, dtype=np.int64), np.empty(0)
    for i in range(rows.size):
        size = 2 * kernel_reach(stds[i], spacing) + 1
        if size > probs.size:
            offsets, probs = np.empty(size, dtype=np.int64), np.empty(size)
        count = kernel_taps(stds[i], spacing, offsets, probs)
        _convolve_line(weights, rows[i], offsets, probs, count, circular, scratch)


@numba.njit(cache=True)
def _convolve_line(weights, b, offsets, probs, count, circular, scratch):  # pragma: no cover
    """Row ``b`` of ``weights`` convolved with the taps ``offsets[:count]`` (ascending), ``probs[:count]``, folded
    (:func:`_fold`) and renormalised, in place: :func:`diffuse_grid`'s sums of one axis, each cell's terms added in its
    order (by source cell, then tap). A cell at least the kernel's reach from both edges receives no folded term, so
    its terms are gathered tap by tap (source ascending is offset descending) over all such cells at once, a loop the
    compiler vectorises; the cells near the edges are scattered from their sources as :func:`diffuse_grid` does."""
    n, reach = weights.shape[1], max(offsets[count - 1], -offsets[0], 0)
    inner_lo, inner_hi = min(reach, n), max(n - reach, min(reach, n))  # the cells with no folded term
    for j in range(n):
        scratch[j] = 0.0
    inner = scratch[inner_lo:inner_hi]
    # four taps per pass over the cells, added in their order (a tap of probability 0 adds +0 to a sum >= 0: nothing)
    t = count - 1
    while t >= 3:
        p0, p1, p2, p3 = probs[t], probs[t - 1], probs[t - 2], probs[t - 3]
        s0 = weights[b, inner_lo - offsets[t]:inner_hi - offsets[t]]
        s1 = weights[b, inner_lo - offsets[t - 1]:inner_hi - offsets[t - 1]]
        s2 = weights[b, inner_lo - offsets[t - 2]:inner_hi - offsets[t - 2]]
        s3 = weights[b, inner_lo - offsets[t - 3]:inner_hi - offsets[t - 3]]
        for k in range(inner.size):
            inner[k] = (((inner[k] + s0[k] * p0) + s1[k] * p1) + s2[k] * p2) + s3[k] * p3
        t -= 4
    while t >= 0:
        p, source = probs[t], weights[b, inner_lo - offsets[t]:inner_hi - offsets[t]]
        for k in range(inner.size):
            inner[k] += source[k] * p
        t -= 1
    if not circular and n > 2 * reach and offsets[count - 1] - offsets[0] == count - 1:
        _gather_box_edges(weights, b, offsets[0], probs, count, inner_lo, inner_hi, scratch)
        return _normalise(weights, b, scratch)
    near_lo = min(inner_lo + reach, n)  # sources of the edge cells: [0, near_lo) and [near_hi, n)
    near_hi = max(inner_hi - reach, near_lo)
    for j in range(near_lo):
        _scatter_to_edges(weights, b, j, offsets, probs, count, circular, inner_lo, inner_hi, scratch)
    for j in range(near_hi, n):
        _scatter_to_edges(weights, b, j, offsets, probs, count, circular, inner_lo, inner_hi, scratch)
    _normalise(weights, b, scratch)


@numba.njit(cache=True, inline="always")
def _normalise(weights, b, scratch):  # pragma: no cover
    total = 0.0
    for j in range(weights.shape[1]):
        total += scratch[j]
    for j in range(weights.shape[1]):
        weights[b, j] = scratch[j] / total


@numba.njit(cache=True)
def _gather_box_edges(weights, b, first, probs, count, inner_lo, inner_hi, scratch):  # pragma: no cover
    """The edge cells of :func:`_convolve_line` on a box (reflected) with consecutive taps ``first ..``, on a line
    longer than twice the reach: cell ``k`` receives source ``j`` directly, offset ``k - j``, and reflected at the
    near edge, offset ``m - j`` with the mirror ``m = -k - 1`` (low) or ``2 n - 1 - k`` (high)."""
    n = weights.shape[1]
    for k in range(inner_lo):
        scratch[k] = _edge_cell(weights, b, k, -k - 1, first, probs, count)
    for k in range(inner_hi, n):
        scratch[k] = _edge_cell(weights, b, k, 2 * n - 1 - k, first, probs, count)


@numba.njit(cache=True, inline="always")
def _edge_cell(weights, b, k, mirror, first, probs, count):  # pragma: no cover
    """Edge cell ``k``'s sum from its sources in the scatter's order: by source ascending, and within a source by
    offset (of ``k - j`` and ``mirror - j``, the smaller first)."""
    near, far, last = min(k, mirror), max(k, mirror), first + count - 1
    total = 0.0
    for j in range(max(0, near - last), min(weights.shape[1] - 1, far - first) + 1):
        w = weights[b, j]
        if first <= near - j <= last:
            total += w * probs[near - j - first]
        if first <= far - j <= last:
            total += w * probs[far - j - first]
    return total


@numba.njit(cache=True, inline="always")
def _scatter_to_edges(weights, b, j, offsets, probs, count, circular, inner_lo, inner_hi, scratch):  # pragma: no cover
    """The terms of source cell ``j`` of :func:`_convolve_line` that land outside ``[inner_lo, inner_hi)``, folded,
    by tap. Only the taps that can land there are visited: of a source whose every tap past ``inner_lo`` (or before
    ``inner_hi``) lands inside, those are skipped (the offsets ascend; consecutive ones, the usual kernel, are found
    by subtraction)."""
    w = weights[b, j]
    if w == 0.0:
        return
    n, reach = weights.shape[1], max(offsets[count - 1], -offsets[0])
    consecutive = offsets[count - 1] - offsets[0] == count - 1
    t_first, t_stop = 0, count
    if j + reach < inner_hi and j < inner_lo + reach:
        t_stop = min(max(inner_lo - j - offsets[0], 0), count) if consecutive else count
        while t_stop > 0 and j + offsets[t_stop - 1] >= inner_lo:
            t_stop -= 1
    elif j - reach >= inner_lo:
        t_first = min(max(inner_hi - j - offsets[0], 0), count) if consecutive else 0
        while t_first < count and j + offsets[t_first] < inner_hi:
            t_first += 1
    for t in range(t_first, t_stop):
        p = probs[t]
        if p != 0.0:
            k = _fold(j + offsets[t], n, circular)
            if k < inner_lo or k >= inner_hi:
                scratch[k] += w * p


#: The widest kernel (in cells) that :meth:`BeliefWalk.convolve` applies directly on a circle; a wider one by FFT.
DIRECT_TAPS = 24


class BeliefWalk:
    """The walk a filter's belief takes between probes (docs/design.md §18): ``std`` per phase (shape ``(k,)``) in
    the box ``[low, high]`` (a circle: ``[low, high)``, wrapped). ``grid_shape``: the belief is a fixed, even grid of
    cell centres of that shape (last axis fastest), whose weights are convolved with the walk's kernel; None: a
    particle cloud, whose particles each take a step of the walk, drawn from the row's own generator.

    :meth:`~interferometer_gym.beliefs.ParticleFilter.diffuse` applies it; ``scale`` multiplies ``std`` (a lab's
    walk per second takes ``sqrt(seconds)``)."""

    def __init__(self, std: Any, low: Any, high: Any, circular: bool, grid_shape: tuple[int, ...] | None = None):
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        self.std = check_drift("filter_drift", std, self.low.size)
        self.circular, self.grid_shape = bool(circular), grid_shape
        self._kernels: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._spectrum: tuple[float, np.ndarray] | None = None  # a circle's kernel's FFT, at the last scale
        self._scratch = np.empty(0 if grid_shape is None else int(np.prod(grid_shape)))
        self._normals = np.empty((0, self.low.size))

    def _kernel(self, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """Each axis's kernel at ``std * scale``, padded to one length (``(offsets, probs)``, shape ``(k, T)``);
        the last scale's is kept (an env's walk has one)."""
        if scale not in self._kernels:
            spacing = (self.high - self.low) / np.asarray(self.grid_shape)
            parts = [grid_kernel(s, d) for s, d in zip(self.std * scale, spacing, strict=True)]
            width = max(o.size for o, _ in parts)
            offsets, probs = np.zeros((len(parts), width), dtype=np.int64), np.zeros((len(parts), width))
            for a, (o, p) in enumerate(parts):
                offsets[a, :o.size], probs[a, :p.size] = o, p
            self._kernels = {scale: (offsets, probs)}
        return self._kernels[scale]

    def move_particles(self, particles: np.ndarray, rows: np.ndarray, rngs: Any, scale: float = 1.0) -> None:
        """One step of every particle of each row in ``rows`` (``particles``: ``(B, M, k)``, in place), with
        ``rngs[b]``'s standard normals ``(M, k)``, wrapped or reflected like the truth."""
        std = self.std * scale
        if self._normals.shape != particles.shape[1:]:
            self._normals = np.empty(particles.shape[1:])
        for b in rows:
            rngs[b].standard_normal(out=self._normals)
            walk(particles[b], std, self._normals, self.low, self.high, self.circular)

    def convolve(self, weights: np.ndarray, rows: np.ndarray, scale: float = 1.0) -> None:
        """The weights of each grid row in ``rows`` (``weights``: ``(B, M)``) after one step of the walk, in place.

        On a circle of one phase a kernel of more than :data:`DIRECT_TAPS` cells is circulant, applied by FFT
        (``O(M log M)``: the rounding, about ``1e-16`` of the largest weight, can leave a weight below 0, set to 0);
        otherwise directly, axis by axis (a lab's short steps between records: a few taps)."""
        offsets, probs = self._kernel(scale)
        if not (self.circular and len(self.grid_shape) == 1) or offsets.shape[1] <= DIRECT_TAPS:
            diffuse_grid(weights, rows, self.grid_shape, offsets, probs, self.circular, self._scratch)
            return
        n = self.grid_shape[0]
        if self._spectrum is None or self._spectrum[0] != scale:
            column = np.zeros(n)
            np.add.at(column, np.mod(offsets[0], n), probs[0])
            self._spectrum = (scale, np.fft.rfft(column))
        moved = np.fft.irfft(np.fft.rfft(weights[rows], axis=1) * self._spectrum[1], n, axis=1)
        np.maximum(moved, 0.0, out=moved)
        weights[rows] = moved / moved.sum(axis=1, keepdims=True)
