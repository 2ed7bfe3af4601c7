"""Batched particle filters over the unknown phases (docs/design.md §5.2).

:class:`ParticleFilter` holds ``B`` independent posteriors, one per environment, each a cloud of ``M`` particles of
``k`` phases in an estimation box. It only ever talks to a :class:`~interferometer_gym.likelihoods.LikelihoodProxy`,
so every update variant (exact model, NN posterior, frequencies, surrogate) uses the same filter.

- Weights are kept normalised (each row sums to 1) in float64; :attr:`log_weights` gives their logs.
- **Fallback.** When an outcome has zero (or non-finite) likelihood at every particle of a row, the Bayes update is
  undefined; that row ignores the outcome, keeps its weights and reports ``True`` in the array returned by
  :meth:`ParticleFilter.update` (the envs put it in ``info["belief_fallback"]``).
- **Resampling** (optional, when ``ESS < M / 2``; :data:`RESAMPLERS`): ``"liu_west"`` draws ancestors by multinomial
  resampling and ends with uniform weights; ``"soft_liu_west"`` draws them by systematic resampling from ``q = w / 2 +
  1 / (2 M)`` and keeps the importance weights ``w / q`` (normalised). Then each particle moves to ``a x + (1 - a)
  mean + sqrt(1 - a^2) L z`` (Liu-West, ``a = 0.98``) with ``L L^T`` the weighted covariance. A move that leaves the
  box is redrawn up to ``max_redraws`` times, then the particle takes the shrunk point ``a x + (1 - a) mean``, which
  lies in the (convex) box, so particles never leave it and nothing is clipped. A compiled kernel does this per row
  with that env's own generator, in a fixed draw order, so a batch of envs resamples exactly as the single envs would.
- **Circles.** On a box that is one period of the phase with circular statistics on (``circular=True``, ``MZ-v2``,
  docs/design.md §16) the moments are circular and the move wraps into the box (:mod:`interferometer_gym.circular`).
- **Evidence.** :attr:`ParticleFilter.log_evidence` holds each row's ``log sum_m w_m P(d | theta_m)`` of its last
  update, the log predictive probability of the outcome (QInfer's normalisation record).
- **Checkpoints**: :meth:`ParticleFilter.checkpoint` / ``rollback`` / ``commit`` let the env engine undo an update or
  a reset whose call raised (docs/design.md §6.5). **Drift**: :meth:`ParticleFilter.diffuse` (§18).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from .circular import circular_move, row_circular_moments
from .drift import BeliefWalk
from .likelihoods import LikelihoodProxy, checked_probe, use_parallel

__all__ = ["RESAMPLERS", "SOFT_MIX", "BeliefView", "ParticleFilter", "check_resample", "grid_particles", "read_only",
           "uniform_particles"]

#: The uniform's share in the soft draw ``q = (1 - SOFT_MIX) w + SOFT_MIX / M`` (docs/design.md §5.2): each particle
#: has at least ``SOFT_MIX = 1/2`` an expected copy, so a minority mode (often the truth's) is not wiped out by one
#: unlucky draw, and the kept weights ``w / q`` lie in ``[0, 1 / (1 - SOFT_MIX)] = [0, 2]`` (mean 1 under ``q``),
#: so no survivor weighs over twice the average and the ESS right after resampling is about ``M / 2`` or more.
SOFT_MIX = 0.5
#: Resamplers by the name ``resample=`` takes: the uniform's share of the soft draw, or None for multinomial.
RESAMPLERS: dict[str, float | None] = {"liu_west": None, "soft_liu_west": SOFT_MIX}


def check_resample(value: Any) -> str | None:
    """The resampler a ``resample`` argument names: a name from :data:`RESAMPLERS`, ``True`` (``"liu_west"``,
    the meaning it always had) or ``False`` (None: no resampling); anything else raises naming ``resample``."""
    if isinstance(value, (bool, np.bool_)):
        return "liu_west" if value else None
    if not isinstance(value, str):
        raise TypeError(f"resample must be True, False or one of {sorted(RESAMPLERS)}, got {value!r} "
                        f"({type(value).__name__})")
    if value not in RESAMPLERS:
        raise ValueError(f"unknown resample {value!r}; valid: {sorted(RESAMPLERS)}, True or False")
    return value


@numba.njit(cache=True, inline="always")
def _covariance3(w, x, m0, m1, m2, cov):  # pragma: no cover
    """Second pass of the three-phase moments: the weighted covariance about the mean ``(m0, m1, m2)``."""
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for m in range(x.shape[0]):
        d0, d1, d2 = x[m, 0] - m0, x[m, 1] - m1, x[m, 2] - m2
        wd0, wd1, wd2 = w[m] * d0, w[m] * d1, w[m] * d2
        c00 += wd0 * d0
        c01 += wd0 * d1
        c02 += wd0 * d2
        c11 += wd1 * d1
        c12 += wd1 * d2
        c22 += wd2 * d2
    cov[0, 0], cov[0, 1], cov[0, 2] = c00, c01, c02
    cov[1, 0], cov[1, 1], cov[1, 2] = c01, c11, c12
    cov[2, 0], cov[2, 1], cov[2, 2] = c02, c12, c22


@numba.njit(cache=True)
def _row_moments(w, x, mean, cov):  # pragma: no cover
    """Weighted mean and covariance of one cloud.

    Two passes (mean, then centred products) keep the covariance free of cancellation. The two
    families (k = 3 and k = 1) get scalar accumulators, several times faster than the generic loop
    whose accumulators live in memory that might alias ``x``.
    """
    n_particles, k = x.shape
    if k == 3:
        m0 = m1 = m2 = 0.0
        for m in range(n_particles):
            m0 += w[m] * x[m, 0]
            m1 += w[m] * x[m, 1]
            m2 += w[m] * x[m, 2]
        mean[0], mean[1], mean[2] = m0, m1, m2
        _covariance3(w, x, m0, m1, m2, cov)
        return
    if k == 1:
        m0 = 0.0
        for m in range(n_particles):
            m0 += w[m] * x[m, 0]
        c00 = 0.0
        for m in range(n_particles):
            d0 = x[m, 0] - m0
            c00 += w[m] * d0 * d0
        mean[0], cov[0, 0] = m0, c00
        return
    for i in range(k):
        mean[i] = 0.0
        for j in range(k):
            cov[i, j] = 0.0
    for m in range(n_particles):
        for i in range(k):
            mean[i] += w[m] * x[m, i]
    for m in range(n_particles):
        for i in range(k):
            wdi = w[m] * (x[m, i] - mean[i])
            for j in range(i, k):
                cov[i, j] += wdi * (x[m, j] - mean[j])
    for i in range(k):
        for j in range(i):
            cov[i, j] = cov[j, i]


@numba.njit(cache=True, inline="always")
def _row_moments_of(w, x, circle_low, phasors, mean, cov):  # pragma: no cover
    """The moments of one cloud: Euclidean (:func:`_row_moments`), or circular on a box that is one period
    starting at ``circle_low`` with the particles' ``phasors`` (``circle_low`` empty: not a circle;
    ``circular.row_circular_moments``)."""
    if circle_low.size:
        row_circular_moments(w, x, circle_low, phasors, mean, cov)
    else:
        _row_moments(w, x, mean, cov)


@numba.njit(cache=True)
def _row_bayes_update(w, likelihood, x, mean, cov, circle_low, phasors):  # pragma: no cover
    """Multiply one row's weights by the likelihood and renormalise; returns (fallback, ESS, log evidence).

    The log evidence is ``log sum_m w_m likelihood_m`` (the normaliser), ``-inf`` for a fallback row.
    The moments are circular when ``circle_low`` (the box's lower end) is given, Euclidean when it is empty.

    For three phases the new weights, their squares and the mean accumulate in one loop (independent
    sums, each in particle order as in :func:`_row_moments`: the same numbers, fewer passes).
    """
    n_particles = w.shape[0]
    total = 0.0
    for m in range(n_particles):
        total += w[m] * likelihood[m]
    fallback = not (total > 0.0 and np.isfinite(total))
    inv = 1.0 if fallback else 1.0 / total
    sq = 0.0
    if x.shape[1] == 3 and not circle_low.size:
        m0 = m1 = m2 = 0.0
        for m in range(n_particles):
            if not fallback:
                w[m] = w[m] * likelihood[m] * inv
            sq += w[m] * w[m]
            m0 += w[m] * x[m, 0]
            m1 += w[m] * x[m, 1]
            m2 += w[m] * x[m, 2]
        mean[0], mean[1], mean[2] = m0, m1, m2
        _covariance3(w, x, m0, m1, m2, cov)
        return fallback, 1.0 / sq, -np.inf if fallback else np.log(total)
    for m in range(n_particles):
        if not fallback:
            w[m] = w[m] * likelihood[m] * inv
        sq += w[m] * w[m]
    _row_moments_of(w, x, circle_low, phasors, mean, cov)
    return fallback, 1.0 / sq, -np.inf if fallback else np.log(total)


# Serial and threaded loops over rows around the same row function (see likelihoods.use_parallel); both
# return how many active rows end with an ESS under ``min_ess`` (the rows to resample, if any).
@numba.njit(cache=True)
def _bayes_update_serial(weights, likelihood, particles, mean, cov, ess, fallback, log_evidence, active,
                         min_ess, circle_low, phasors):  # pragma: no cover
    degenerate = 0
    for b in range(weights.shape[0]):
        if active[b]:
            fallback[b], ess[b], log_evidence[b] = _row_bayes_update(weights[b], likelihood[b], particles[b],
                                                                     mean[b], cov[b], circle_low, phasors[b])
            degenerate += ess[b] < min_ess
    return degenerate


@numba.njit(parallel=True, cache=True)
def _bayes_update_parallel(weights, likelihood, particles, mean, cov, ess, fallback, log_evidence, active,
                           min_ess, circle_low, phasors):  # pragma: no cover
    degenerate = 0
    for b in numba.prange(weights.shape[0]):
        if active[b]:
            fallback[b], ess[b], log_evidence[b] = _row_bayes_update(weights[b], likelihood[b], particles[b],
                                                                     mean[b], cov[b], circle_low, phasors[b])
            degenerate += ess[b] < min_ess
    return degenerate


@numba.njit(cache=True)
def _moments(weights, particles, rows, mean, cov, ess, circle_low, phasors):  # pragma: no cover
    for b in rows:
        sq = 0.0
        for m in range(weights.shape[1]):
            sq += weights[b, m] * weights[b, m]
        ess[b] = 1.0 / sq
        _row_moments_of(weights[b], particles[b], circle_low, phasors[b], mean[b], cov[b])


@numba.njit(cache=True)
def _covariance_root(cov):  # pragma: no cover
    """A square root ``L`` (``L L^T = cov``) from the eigendecomposition (LAPACK's ``syevd``, as
    ``np.linalg.eigh``), robust to a singular cloud: negative rounding-noise eigenvalues count as 0."""
    k = cov.shape[0]
    evals, evecs = np.linalg.eigh(cov)
    root = np.empty((k, k))
    for j in range(k):
        std = np.sqrt(evals[j] if evals[j] > 0.0 else 0.0)
        for r in range(k):
            root[r, j] = evecs[r, j] * std
    return root


@numba.njit(cache=True)
def _multinomial_ancestors(spacings, w, ancestor, kept):  # pragma: no cover
    """Multinomial resampling in O(M) (``"liu_west"``): ``M`` sorted uniforms from the normalised partial sums of
    the ``M + 1`` exponentials ``spacings`` (the order statistics of ``M`` uniforms), merged with the weights'
    CDF; the weights end uniform."""
    n_particles = w.shape[0]
    scale = 1.0 / np.sum(spacings)
    total_weight = 0.0  # summed in the same order as the CDF below
    for m in range(n_particles):
        total_weight += w[m]
    cdf, pick, u = w[0], 0, 0.0
    for m in range(n_particles):
        u += spacings[m] * scale
        # first particle whose CDF exceeds u (as searchsorted(..., side="right"))
        while cdf <= u * total_weight and pick < n_particles - 1:
            pick += 1
            cdf += w[pick]
        ancestor[m] = pick
        kept[m] = 1.0 / n_particles


@numba.njit(cache=True)
def _soft_systematic_ancestors(u, w, mix, ancestor, kept):  # pragma: no cover
    """Soft systematic resampling (``"soft_liu_west"``, docs/design.md §5.2): ancestors drawn by systematic
    resampling (one uniform ``u``, points ``(m + u) / M``) from ``q = (1 - mix) w / sum(w) + mix / M``; the drawn
    particles keep the weights ``kept[m] = w / q`` of their ancestors, normalised (importance weights of a draw
    from ``q``, so the weighted cloud still represents the posterior)."""
    n_particles = w.shape[0]
    total_weight = 0.0
    for m in range(n_particles):
        total_weight += w[m]
    share, floor = (1.0 - mix) / total_weight, mix / n_particles
    q_pick = share * w[0] + floor
    kept_pick = share * w[0] / q_pick  # the same for every copy of an ancestor: divided once per ancestor
    cdf, pick, total_kept = q_pick, 0, 0.0
    for m in range(n_particles):
        point = (m + u) / n_particles
        if cdf <= point and pick < n_particles - 1:
            while cdf <= point and pick < n_particles - 1:
                pick += 1
                q_pick = share * w[pick] + floor
                cdf += q_pick
            kept_pick = share * w[pick] / q_pick
        ancestor[m] = pick
        kept[m] = kept_pick
        total_kept += kept_pick
    for m in range(n_particles):
        kept[m] /= total_kept


@numba.njit(cache=True)
def _liu_west_start(w, x, mean, a, soft_mix, u, spacings, ancestor, kept, centre, todo):  # pragma: no cover
    """The ancestors of one cloud (``soft_mix < 0``: multinomial from the ``M + 1`` exponentials ``spacings``;
    else soft systematic with that mix from the uniform ``u``), their kept weights, each particle's shrunk
    point ``centre = a x[ancestor] + (1 - a) mean`` (every ancestor read before a particle moves) and the list
    of particles to move, all of them."""
    n_particles, k = x.shape
    if soft_mix < 0.0:
        _multinomial_ancestors(spacings, w, ancestor, kept)
    else:
        _soft_systematic_ancestors(u, w, soft_mix, ancestor, kept)
    shrunk_mean = np.empty(k)
    for j in range(k):
        shrunk_mean[j] = (1.0 - a) * mean[j]
    for m in range(n_particles):
        for j in range(k):
            centre[m, j] = a * x[ancestor[m], j] + shrunk_mean[j]
    for m in range(n_particles):
        todo[m] = m


@numba.njit(cache=True)
def _liu_west_end(w, x, kept, centre, todo, n_todo):  # pragma: no cover
    """Particles still outside after the last redraw take their shrunk point (in the box); weights: the kept."""
    for n in range(n_todo):
        for j in range(x.shape[1]):
            x[todo[n], j] = centre[todo[n], j]
    for m in range(w.shape[0]):
        w[m] = kept[m]


def _liu_west_row(rng: np.random.Generator, w: np.ndarray, x: np.ndarray, mean: np.ndarray, cov: np.ndarray,
                  a: float, low: np.ndarray, high: np.ndarray, max_redraws: int, soft_mix: float,
                  work: tuple[np.ndarray, ...], circular: bool = False) -> None:
    """Liu-West resample-and-move of one cloud (weights ``w``, particles ``x``, updated in place), drawing
    from the row's own generator ``rng`` in a fixed order: the resampler's draws (``soft_mix < 0``:
    multinomial, ``M + 1`` exponentials; else soft systematic with that mix, one uniform), ``M x k`` normals
    for the moves, then ``k`` normals per redraw of a particle that left the box, round by round in particle
    order. NumPy draws them (a generator passed to a compiled function costs more to unbox than the whole
    move); the compiled kernels do the rest. ``work``: the filter's scratch arrays (ancestor, kept, centre,
    todo, normals, spacings).

    Each particle moves to ``centre + sqrt(1 - a^2) L z`` with ``centre = a x + (1 - a) mean`` and ``L`` the
    root of the weighted covariance (:func:`_covariance_root`); a move that left the box is redrawn up to
    ``max_redraws`` times, then takes ``centre``. The weights end uniform (multinomial) or the kept importance
    weights (soft) (docs/design.md §5.2). On a ``circular`` box (one period, docs/design.md §16) the shrunk point is
    ``mean + a wrap(x - mean)``, along the shorter arc, and a moved particle is taken modulo ``2 pi`` into the box
    (``circular.circular_move``): nothing leaves it, so there are no redraws.
    """
    ancestor, kept, centre, todo, normals, spacings = work
    n_particles = x.shape[0]
    u = 0.0
    if soft_mix < 0.0:
        rng.standard_exponential(out=spacings)
    else:
        u = rng.random()
    rng.standard_normal(out=normals)
    _liu_west_start(w, x, mean, a, soft_mix, u, spacings, ancestor, kept, centre, todo)
    root, h = _covariance_root(cov), math.sqrt(1.0 - a * a)  # IEEE's sqrt: numba's, NumPy's, bit for bit
    if circular:
        circular_move(x, ancestor, mean, a, root, normals, h, low)
        _liu_west_end(w, x, kept, centre, todo, 0)
        return
    n_todo = _liu_west_round(x, centre, root, normals, h, low, high, todo, n_particles)
    for _ in range(max_redraws):
        if not n_todo:
            break
        rng.standard_normal(out=normals[:n_todo])
        n_todo = _liu_west_round(x, centre, root, normals, h, low, high, todo, n_todo)
    _liu_west_end(w, x, kept, centre, todo, n_todo)


@numba.njit(cache=True, inline="always")
def _liu_west_round(x, centre, root, z, h, low, high, todo, n_todo):  # pragma: no cover
    """Move the particles ``todo[:n_todo]`` of one cloud by ``h root z[n]`` (``z[n]``: the ``n``-th listed
    particle's ``k`` normals); keep those that left the box at the front of ``todo`` and return their count.

    Each coordinate is ``centre + (h root[r, 0]) z[n, 0] + (h root[r, 1]) z[n, 1] + ...``, summed left to
    right; three phases keep the nine products ``h root[r, j]`` and the box in locals (``x`` might alias the
    arrays they come from, so the generic loop reloads them for every particle).
    """
    k = x.shape[1]
    still = 0
    if k == 3:
        r00, r01, r02 = h * root[0, 0], h * root[0, 1], h * root[0, 2]
        r10, r11, r12 = h * root[1, 0], h * root[1, 1], h * root[1, 2]
        r20, r21, r22 = h * root[2, 0], h * root[2, 1], h * root[2, 2]
        lo0, lo1, lo2, hi0, hi1, hi2 = low[0], low[1], low[2], high[0], high[1], high[2]
        for n in range(n_todo):
            m = todo[n]
            z0, z1, z2 = z[n, 0], z[n, 1], z[n, 2]
            v0 = centre[m, 0] + r00 * z0 + r01 * z1 + r02 * z2
            v1 = centre[m, 1] + r10 * z0 + r11 * z1 + r12 * z2
            v2 = centre[m, 2] + r20 * z0 + r21 * z1 + r22 * z2
            x[m, 0], x[m, 1], x[m, 2] = v0, v1, v2
            if v0 < lo0 or v0 > hi0 or v1 < lo1 or v1 > hi1 or v2 < lo2 or v2 > hi2:
                todo[still] = m
                still += 1
        return still
    for n in range(n_todo):
        m = todo[n]
        left = False
        for r in range(k):
            v = centre[m, r]
            for j in range(k):
                v += h * root[r, j] * z[n, j]
            x[m, r] = v
            left = left or v < low[r] or v > high[r]
        if left:
            todo[still] = m
            still += 1
    return still


def uniform_particles(rng: np.random.Generator, low: np.ndarray, high: np.ndarray, n: int) -> np.ndarray:
    """``n`` particles drawn uniformly from the box ``[low, high]``, shape ``(n, k)``."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    return low + (high - low) * rng.random((n, low.size))


def grid_particles(low: np.ndarray, high: np.ndarray, points_per_axis: int) -> np.ndarray:
    """Cell centres of a regular grid in the box, ``points_per_axis ** k`` rows, last axis fastest."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    if points_per_axis < 1:
        raise ValueError(f"points_per_axis must be >= 1, got {points_per_axis}")
    axes = [lo + (hi - lo) * (np.arange(points_per_axis) + 0.5) / points_per_axis
            for lo, hi in zip(low, high, strict=False)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in mesh], axis=-1)


def read_only(array: np.ndarray) -> np.ndarray:
    """A view of ``array`` that cannot be written through (the array itself stays writeable)."""
    view = array.view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True)
class BeliefView:
    """What an agent may read of an env's belief: the estimator's own state, never the truth.

    ``particles`` ``(B, M, k)``, ``weights`` ``(B, M)`` (normalised), ``mean`` ``(B, k)`` and ``covariance``
    ``(B, k, k)`` are read-only views of the filter's arrays (the single env has ``B = 1``), current as of the
    last step; ``proxy`` is the likelihood proxy the filter updates with, ``family`` the box and control range."""

    particles: np.ndarray
    weights: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    proxy: LikelihoodProxy
    family: Any


class ParticleFilter:
    """``B`` weighted particle clouds updated in one call by a likelihood proxy.

    Args:
        proxy: the likelihood proxy.
        low, high: the estimation box, shape ``(k,)``.
        n_envs: batch size ``B``.
        n_particles: particles per env ``M``.
        resample: the resampler (:func:`check_resample`): a name from :data:`RESAMPLERS`, ``True``
            (``"liu_west"``), or ``False`` or None (off, for fixed grids).
        liu_west_a: Liu-West shrinkage ``a``.
        resample_threshold: resample when ``ESS < resample_threshold * M``.
        max_redraws: redraws of a move that left the box (see the module docstring).
        circular: the box is one period of every phase and its statistics are circular (docs/design.md §16): the
            mean is the circular mean, the covariance that of the wrapped deviations from it, and the Liu-West move
            wraps into the box.
    """

    def __init__(self, proxy: LikelihoodProxy, low: Sequence[float], high: Sequence[float], n_envs: int,
                 n_particles: int, resample: bool | str | None = True, liu_west_a: float = 0.98,
                 resample_threshold: float = 0.5, max_redraws: int = 10, circular: bool = False):
        self.proxy = proxy
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        self.n_phases = self.low.size
        if not 0.0 < liu_west_a <= 1.0:
            raise ValueError(f"liu_west_a must lie in (0, 1], got {liu_west_a}")
        if not 0.0 <= resample_threshold <= 1.0:
            raise ValueError(f"resample_threshold must lie in [0, 1], got {resample_threshold}")
        self.n_envs, self.n_particles = int(n_envs), int(n_particles)
        #: The resampler's name (:data:`RESAMPLERS`), or None: no resampling.
        self.resample = None if resample is None else check_resample(resample)
        self.liu_west_a = float(liu_west_a)
        self.circular = bool(circular)
        if self.circular and not np.allclose(self.high - self.low, 2 * np.pi, rtol=0.0, atol=1e-12):
            raise ValueError(f"circular statistics need a box of one period, high - low = 2 pi; got [{self.low}, "
                             f"{self.high})")
        # the moments' circle: the box's lower end, or empty (Euclidean moments); on a circle the particles' cos and
        # sin, kept while they stay put (a grid never moves), so that an update costs no trigonometric function
        self._circle_low = self.low.copy() if self.circular else np.zeros(0)
        self.resample_threshold, self.max_redraws = float(resample_threshold), int(max_redraws)
        k = self.n_phases
        self.particles = np.zeros((self.n_envs, self.n_particles, k))
        self._phasors = np.zeros((self.n_envs, self.n_particles if self.circular else 0, k, 2))
        self.weights = np.full((self.n_envs, self.n_particles), 1.0 / self.n_particles)
        self.mean = np.zeros((self.n_envs, k))
        self.covariance = np.zeros((self.n_envs, k, k))
        self.ess = np.full(self.n_envs, float(self.n_particles))
        #: Each row's log predictive probability of its last outcome (0.0 after a reset: no data yet).
        self.log_evidence = np.zeros(self.n_envs)
        self._prepared = self.proxy.prepare(self.particles)
        # rows whose particles moved since the proxy prepared them: prepared when an update next needs them
        # (:attr:`prepared`), so that a resampling probe does not also pay for the next probe's preparation
        self._stale = np.zeros(self.n_envs, dtype=bool)
        self._any_stale = False
        # reused by every update: the likelihood buffer, every row active
        self._likelihood = np.empty((self.n_envs, self.n_particles))
        self._all_rows = np.ones(self.n_envs, dtype=bool)
        # what a checkpoint saved (see checkpoint); None when none is open
        self._saved: tuple[Any, ...] | None = None
        self._moved: list[tuple[np.ndarray, np.ndarray]] | None = None
        self._work: tuple[np.ndarray, ...] | None = None  # the resampler's scratch arrays, made when first needed

    def view(self, family: Any) -> BeliefView:
        """A read-only :class:`BeliefView` of the clouds (``family``: the env's box and control range)."""
        return BeliefView(read_only(self.particles), read_only(self.weights), read_only(self.mean),
                          read_only(self.covariance), self.proxy, family)

    @property
    def log_weights(self) -> np.ndarray:
        """Normalised log-weights, shape ``(B, M)`` (``-inf`` for particles ruled out)."""
        with np.errstate(divide="ignore"):
            return np.log(self.weights)

    def reset(self, env_indices: Sequence[int], particles: np.ndarray) -> None:
        """Start the listed rows afresh with the given particles (shape ``(len, M, k)``), uniform weights."""
        idx = np.asarray(env_indices, dtype=np.int64)
        particles = np.asarray(particles, dtype=float)
        if particles.shape != (idx.size, self.n_particles, self.n_phases):
            raise ValueError(
                f"particles must have shape {(idx.size, self.n_particles, self.n_phases)}, got {particles.shape}"
            )
        self._before_move(idx)
        self.particles[idx] = particles
        self.weights[idx] = 1.0 / self.n_particles
        self.log_evidence[idx] = 0.0
        self._refresh(idx)

    # -- transactions (docs/design.md §6.5) -------------------------------------------------------------------------
    #: The arrays that :meth:`update` and :meth:`reset` write in place for every row (a :meth:`checkpoint` saves them;
    #: the particles it saves row by row, as they move).
    STATE = ("weights", "mean", "covariance", "ess", "log_evidence", "_stale")

    def checkpoint(self) -> None:
        """Remember what :meth:`update` and :meth:`reset` change, so that :meth:`rollback` restores it exactly: the
        weights, moments and ESS now, and the particles of each row before it moves (a reset, resampling)."""
        self._saved = ([getattr(self, name).copy() for name in self.STATE], self._prepared)
        self._moved = []

    def rollback(self) -> None:
        """Put back the state of the last :meth:`checkpoint` (in the same arrays, so views stay valid; the proxy
        prepares the restored rows again, when next needed) and close it."""
        (arrays, prepared), moved = self._saved, self._moved
        self.commit()
        for name, then in zip(self.STATE, arrays, strict=True):
            np.copyto(getattr(self, name), then)
        for rows, particles in reversed(moved):  # the first save of a row is its state at the checkpoint
            self.particles[rows] = particles
            self._stale[rows] = True
            self._set_phasors(rows)
        self._prepared = prepared
        self._any_stale = bool(self._stale.any())

    def commit(self) -> None:
        """Close the last :meth:`checkpoint`, keeping the state as it is."""
        self._saved = self._moved = None

    def _before_move(self, rows: np.ndarray) -> None:
        if self._moved is not None:
            self._moved.append((rows, self.particles[rows]))

    def _refresh(self, idx: np.ndarray, prepare: bool | None = True) -> None:
        """After the particles of ``idx`` moved: their preparation (or, ``prepare=False``, a note that it waits
        for the next update: a resampling's; None: they stayed, only their weights changed), then their moments."""
        if prepare:
            self._prepared = self.proxy.prepare_rows(self._prepared, self.particles, idx)
            self._stale[idx] = False
        elif prepare is not None:
            self._stale[idx] = True
            self._any_stale = True
        if prepare is not None:
            self._set_phasors(idx)
        _moments(self.weights, self.particles, idx, self.mean, self.covariance, self.ess, self._circle_low,
                 self._phasors)

    def _set_phasors(self, rows: np.ndarray) -> None:
        if self.circular:
            self._phasors[rows, :, :, 0], self._phasors[rows, :, :, 1] = (np.cos(self.particles[rows]),
                                                                           np.sin(self.particles[rows]))

    @property
    def prepared(self) -> Any:
        """The proxy's preparation of every row's particles (:meth:`~.likelihoods.LikelihoodProxy.prepare`), as
        :meth:`update` evaluates it; rows whose particles moved since are prepared first."""
        if self._any_stale:
            self._prepared = self.proxy.prepare_rows(self._prepared, self.particles, np.flatnonzero(self._stale))
            self._stale[:] = False
            self._any_stale = False
        return self._prepared

    def update(
        self,
        controls: np.ndarray,
        outcomes: np.ndarray,
        rngs: Sequence[np.random.Generator] | None = None,
        active: np.ndarray | None = None,
        *,
        checked: bool = False,
    ) -> np.ndarray:
        """Bayes-update every row with its outcome at ``theta = particles + controls``.

        Returns the boolean fallback flags (rows whose outcome was ignored); each active row's
        :attr:`log_evidence` becomes the log of its normaliser. With resampling on,
        rows whose ESS fell under the threshold are resampled with their own generator ``rngs[b]``.
        Rows where ``active`` is False are left untouched. ``controls`` and ``outcomes`` are checked
        (:func:`~.likelihoods.checked_probe`) unless ``checked`` says they already are (the env engine's
        controls and its device's outcomes: validated once, at the env's boundary).
        """
        active = self._all_rows if active is None else np.ascontiguousarray(active, dtype=bool)
        if not checked:
            controls, outcomes = checked_probe(self.proxy, controls, outcomes, self.n_envs)
        likelihood = self.proxy.evaluate_into(self.prepared, controls, outcomes, self._likelihood)
        fallback = np.zeros(self.n_envs, dtype=bool)
        kernel = _bayes_update_parallel if use_parallel(self.weights.size) else _bayes_update_serial
        min_ess = self.resample_threshold * self.n_particles
        degenerate = kernel(self.weights, likelihood, self.particles, self.mean, self.covariance, self.ess, fallback,
                            self.log_evidence, active, min_ess, self._circle_low, self._phasors)
        if self.resample:
            if rngs is None:
                raise ValueError("a resampling filter needs one random generator per env (rngs)")
            if degenerate:
                rows = np.flatnonzero(active & (self.ess < min_ess))
                self._before_move(rows)
                self._liu_west(rows, rngs)
        return fallback

    def diffuse(self, walk: BeliefWalk, rngs: Sequence[np.random.Generator], active: np.ndarray | None = None,
                scale: float = 1.0) -> None:
        """One step of the random walk ``walk`` (std times ``scale``) of each active row's belief (docs/design.md
        §18): a grid's weights are convolved with its kernel, a cloud's particles move (drawn from ``rngs[b]``)."""
        rows = np.flatnonzero(self._all_rows if active is None else active)
        if walk.grid_shape is None:
            self._before_move(rows)
            walk.move_particles(self.particles, rows, rngs, scale)
            self._refresh(rows, prepare=False)
        else:
            walk.convolve(self.weights, rows, scale)
            self._refresh(rows, prepare=None)

    def _liu_west(self, rows: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Liu-West resample-and-move of ``rows`` with :attr:`resample`'s draw, each from its own generator
        ``rngs[b]`` (:func:`_liu_west_row`), then the moments of those rows (their preparation waits for the next
        update)."""
        mix = RESAMPLERS[self.resample]
        soft_mix = -1.0 if mix is None else mix
        if self._work is None:  # scratch arrays, made once: ancestor, kept, centre, todo, normals, spacings
            m, k = self.n_particles, self.n_phases
            self._work = (np.empty(m, dtype=np.int64), np.empty(m), np.empty((m, k)), np.empty(m, dtype=np.int64),
                          np.empty((m, k)), np.empty(m + 1))
        for b in rows:
            _liu_west_row(rngs[b], self.weights[b], self.particles[b], self.mean[b], self.covariance[b],
                          self.liu_west_a, self.low, self.high, self.max_redraws, soft_mix, self._work, self.circular)
        self._refresh(rows, prepare=False)
