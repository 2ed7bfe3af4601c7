"""Batched particle filters over the unknown phases (DESIGN.md §5).

:class:`ParticleFilter` holds ``B`` independent posteriors, one per environment, each a cloud of
``M`` particles of ``k`` phases in an estimation box. It only ever talks to a
:class:`~interferometer_gym.likelihoods.LikelihoodProxy`, so every update variant (exact model,
NN posterior, frequencies, surrogate) uses the same filter.

- Weights are kept normalised (each row sums to 1) in float64; :attr:`log_weights` gives their logs.
- **Fallback.** When an outcome has zero (or non-finite) likelihood at every particle of a row, the
  Bayes update is undefined; that row ignores the outcome, keeps its weights and reports ``True`` in
  the array returned by :meth:`ParticleFilter.update` (the envs put it in ``info["belief_fallback"]``).
- **Resampling** (optional, Liu-West with ``a = 0.98`` when ``ESS < M / 2``): multinomial resampling,
  then each particle moves to ``a x + (1 - a) mean + sqrt(1 - a^2) L z`` with ``L L^T`` the weighted
  covariance. A move that leaves the box is redrawn up to ``max_redraws`` times, then the particle
  takes the shrunk point ``a x + (1 - a) mean``, which lies in the (convex) box, so particles never
  leave it and nothing is clipped.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from .likelihoods import LikelihoodProxy

__all__ = ["ParticleFilter", "uniform_particles", "grid_particles"]


@numba.njit(cache=True)
def _row_moments(w, x, mean, cov):  # pragma: no cover
    n_particles, k = x.shape
    for i in range(k):
        mean[i] = 0.0
        for j in range(k):
            cov[i, j] = 0.0
    for m in range(n_particles):
        for i in range(k):
            mean[i] += w[m] * x[m, i]
    for m in range(n_particles):
        for i in range(k):
            di = x[m, i] - mean[i]
            for j in range(i, k):
                cov[i, j] += w[m] * di * (x[m, j] - mean[j])
    for i in range(k):
        for j in range(i):
            cov[i, j] = cov[j, i]


@numba.njit(parallel=True, cache=True)
def _bayes_update(weights, likelihood, particles, mean, cov, ess, fallback, active):  # pragma: no cover
    n_envs, n_particles = weights.shape
    for b in numba.prange(n_envs):
        if not active[b]:
            continue
        total = 0.0
        for m in range(n_particles):
            total += weights[b, m] * likelihood[b, m]
        if total > 0.0 and np.isfinite(total):
            fallback[b] = False
            inv = 1.0 / total
            for m in range(n_particles):
                weights[b, m] = weights[b, m] * likelihood[b, m] * inv
        else:
            fallback[b] = True
        sq = 0.0
        for m in range(n_particles):
            sq += weights[b, m] * weights[b, m]
        ess[b] = 1.0 / sq
        _row_moments(weights[b], particles[b], mean[b], cov[b])


@numba.njit(parallel=True, cache=True)
def _moments(weights, particles, mean, cov, ess):  # pragma: no cover
    for b in numba.prange(weights.shape[0]):
        sq = 0.0
        for m in range(weights.shape[1]):
            sq += weights[b, m] * weights[b, m]
        ess[b] = 1.0 / sq
        _row_moments(weights[b], particles[b], mean[b], cov[b])


def uniform_particles(rng: np.random.Generator, low: np.ndarray, high: np.ndarray, n: int) -> np.ndarray:
    """``n`` particles drawn uniformly from the box ``[low, high]``, shape ``(n, k)``."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    return low + (high - low) * rng.random((n, low.size))


def grid_particles(low: np.ndarray, high: np.ndarray, points_per_axis: int) -> np.ndarray:
    """Cell centres of a regular grid in the box, ``points_per_axis ** k`` rows, last axis fastest."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    if points_per_axis < 1:
        raise ValueError(f"points_per_axis must be >= 1, got {points_per_axis}")
    axes = [lo + (hi - lo) * (np.arange(points_per_axis) + 0.5) / points_per_axis for lo, hi in zip(low, high)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in mesh], axis=-1)


class ParticleFilter:
    """``B`` weighted particle clouds updated in one call by a likelihood proxy.

    Args:
        proxy: the likelihood proxy.
        low, high: the estimation box, shape ``(k,)``.
        n_envs: batch size ``B``.
        n_particles: particles per env ``M``.
        resample: Liu-West resampling on or off (off for fixed grids).
        liu_west_a: Liu-West shrinkage ``a``.
        resample_threshold: resample when ``ESS < resample_threshold * M``.
        max_redraws: redraws of a move that left the box (see the module docstring).
    """

    def __init__(
        self,
        proxy: LikelihoodProxy,
        low: Sequence[float],
        high: Sequence[float],
        n_envs: int,
        n_particles: int,
        resample: bool = True,
        liu_west_a: float = 0.98,
        resample_threshold: float = 0.5,
        max_redraws: int = 10,
    ):
        self.proxy = proxy
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        self.n_phases = self.low.size
        if not 0.0 < liu_west_a <= 1.0:
            raise ValueError(f"liu_west_a must lie in (0, 1], got {liu_west_a}")
        if not 0.0 <= resample_threshold <= 1.0:
            raise ValueError(f"resample_threshold must lie in [0, 1], got {resample_threshold}")
        self.n_envs, self.n_particles = int(n_envs), int(n_particles)
        self.resample, self.liu_west_a = bool(resample), float(liu_west_a)
        self.resample_threshold, self.max_redraws = float(resample_threshold), int(max_redraws)
        k = self.n_phases
        self.particles = np.zeros((self.n_envs, self.n_particles, k))
        self.weights = np.full((self.n_envs, self.n_particles), 1.0 / self.n_particles)
        self.mean = np.zeros((self.n_envs, k))
        self.covariance = np.zeros((self.n_envs, k, k))
        self.ess = np.full(self.n_envs, float(self.n_particles))
        self._prepared = self.proxy.prepare(self.particles)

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
        self.particles[idx] = particles
        self.weights[idx] = 1.0 / self.n_particles
        self._refresh(idx)

    def _refresh(self, idx: np.ndarray) -> None:
        if idx.size == self.n_envs:
            self._prepared = self.proxy.prepare(self.particles)
        else:
            rows = self.proxy.prepare(self.particles[idx])
            if isinstance(self._prepared, tuple):
                for whole, part in zip(self._prepared, rows):
                    whole[idx] = part
            else:
                self._prepared[idx] = rows
        mean, cov, ess = self.mean[idx], self.covariance[idx], self.ess[idx]
        _moments(np.ascontiguousarray(self.weights[idx]), np.ascontiguousarray(self.particles[idx]), mean, cov, ess)
        self.mean[idx], self.covariance[idx], self.ess[idx] = mean, cov, ess

    def update(
        self,
        controls: np.ndarray,
        outcomes: np.ndarray,
        rngs: Sequence[np.random.Generator] | None = None,
        active: np.ndarray | None = None,
    ) -> np.ndarray:
        """Bayes-update every row with its outcome at ``theta = particles + controls``.

        Returns the boolean fallback flags (rows whose outcome was ignored). With resampling on,
        rows whose ESS fell under the threshold are resampled with their own generator ``rngs[b]``.
        Rows where ``active`` is False are left untouched.
        """
        active = np.ones(self.n_envs, dtype=bool) if active is None else np.ascontiguousarray(active, dtype=bool)
        likelihood = self.proxy.evaluate(self._prepared, controls, outcomes)
        fallback = np.zeros(self.n_envs, dtype=bool)
        _bayes_update(self.weights, likelihood, self.particles, self.mean, self.covariance, self.ess, fallback, active)
        if self.resample:
            if rngs is None:
                raise ValueError("a resampling filter needs one random generator per env (rngs)")
            low = np.flatnonzero(active & (self.ess < self.resample_threshold * self.n_particles))
            for b in low:
                self._liu_west(b, rngs[b])
            if low.size:
                self._refresh(low)
        return fallback

    def _liu_west(self, b: int, rng: np.random.Generator) -> None:
        a = self.liu_west_a
        w, x = self.weights[b], self.particles[b]
        mean, cov = self.mean[b], self.covariance[b]
        cdf = np.cumsum(w)
        idx = np.minimum(np.searchsorted(cdf, rng.random(self.n_particles) * cdf[-1], side="right"), self.n_particles - 1)
        # Square root of the covariance by eigendecomposition: robust to a singular cloud.
        evals, evecs = np.linalg.eigh(cov)
        root = evecs * np.sqrt(np.clip(evals, 0.0, None))
        centre = a * x[idx] + (1.0 - a) * mean
        h = np.sqrt(1.0 - a * a)
        moved = centre + h * rng.standard_normal(centre.shape) @ root.T
        outside = np.flatnonzero(np.any((moved < self.low) | (moved > self.high), axis=1))
        for _ in range(self.max_redraws):
            if outside.size == 0:
                break
            moved[outside] = centre[outside] + h * rng.standard_normal((outside.size, self.n_phases)) @ root.T
            still = np.any((moved[outside] < self.low) | (moved[outside] > self.high), axis=1)
            outside = outside[still]
        moved[outside] = centre[outside]
        self.particles[b] = moved
        self.weights[b] = 1.0 / self.n_particles
