"""Experiment design on the particle cloud: the expected value of one more probe at candidate controls.

For a cloud of particles ``x_m`` with weights ``w_m`` and the outcome probabilities
``P[j, d, m] = P(d | x_m + c_j)`` of candidate controls ``c_j``
(:meth:`~interferometer_gym.likelihoods.LikelihoodProxy.outcome_probabilities`):

- :func:`expected_posterior_trace`: ``E_d Tr Cov(phi | d, c_j)``, the Bayes risk of the quadratic
  loss (QInfer's ``SMCUpdater.bayes_risk`` with ``Q = 1``),
  ``sum_m w_m |x_m - mu|^2 - sum_d |sum_m w_m P[j, d, m] (x_m - mu)|^2 / sum_m w_m P[j, d, m]``. The
  formula holds for any centre ``mu``; the cloud's mean keeps it free of cancellation when the
  posterior is narrow.
- :func:`information_gain`: the mutual information between the outcome and the phases,
  ``H(sum_m w_m P[j, ., m]) - sum_m w_m H(P[j, ., m])`` in nats (optbayesexpt's utility).

Both take several weight vectors per cloud (``weights`` of shape ``(B, R, M)``): the same
probabilities serve the hypothetical posteriors of a lookahead. The kernels run row by row
(serial, or threaded above :func:`~interferometer_gym.likelihoods.use_parallel`'s size); their sums
over particles may be reassociated by the compiler (``fastmath`` ``reassoc``), which lets them
vectorise: results are deterministic and equal for a row whatever the batch, but can differ from a
plain left-to-right sum in the last digits.
"""

from __future__ import annotations

import numba
import numpy as np

from .likelihoods import output_array, use_parallel

__all__ = ["expected_posterior_trace", "information_gain"]

#: Lets the sums over particles vectorise (a reassociated sum); no other IEEE rule is relaxed.
_SUM_FLAGS = {"reassoc", "contract"}


@numba.njit(cache=True, fastmath=_SUM_FLAGS)
def _trace_row(probs, weights, particles, out):  # pragma: no cover
    """``out[r, j] = E_d Tr Cov`` for each weight vector ``weights[r]`` of one cloud."""
    n_candidates, n_outcomes, n_particles = probs.shape
    k = particles.shape[1]
    centred = np.empty((k, n_particles))  # w_m (x_m - mu), phase-major
    for r in range(weights.shape[0]):
        w = weights[r]
        total = 0.0
        for m in range(n_particles):
            total += w[m]
        spread = 0.0
        for i in range(k):
            mean = 0.0
            for m in range(n_particles):
                mean += w[m] * particles[m, i]
            mean /= total
            for m in range(n_particles):
                delta = particles[m, i] - mean
                centred[i, m] = w[m] * delta
                spread += w[m] * delta * delta
        for j in range(n_candidates):
            explained = 0.0
            for d in range(n_outcomes):
                p = probs[j, d]
                norm = 0.0
                for m in range(n_particles):
                    norm += w[m] * p[m]
                if norm > 0.0:
                    for i in range(k):
                        moment = 0.0
                        c = centred[i]
                        for m in range(n_particles):
                            moment += c[m] * p[m]
                        explained += moment * moment / norm
            out[r, j] = (spread - explained) / total


@numba.njit(cache=True, fastmath=_SUM_FLAGS)
def _information_row(probs, plogp, weights, out):  # pragma: no cover
    """``out[r, j]`` = mutual information (nats) of outcome and phases for each weight vector of one cloud.

    ``plogp = probs log probs`` comes in precomputed (NumPy's vectorised ``log``; a scalar ``log`` per
    value would cost more than everything else here).
    """
    n_candidates, n_outcomes, n_particles = probs.shape
    for r in range(weights.shape[0]):
        w = weights[r]
        total = 0.0
        for m in range(n_particles):
            total += w[m]
        for j in range(n_candidates):
            gain = 0.0
            for d in range(n_outcomes):
                p, q = probs[j, d], plogp[j, d]
                marginal, conditional = 0.0, 0.0
                for m in range(n_particles):
                    marginal += w[m] * p[m]
                    conditional += w[m] * q[m]
                marginal /= total
                gain += conditional / total
                if marginal > 0.0:
                    gain -= marginal * np.log(marginal)
            out[r, j] = gain


# Serial and threaded loops over rows around each row function (see likelihoods.use_parallel).
@numba.njit(cache=True)
def _trace_serial(probs, weights, particles, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _trace_row(probs[b], weights[b], particles[b], out[b])


@numba.njit(parallel=True, cache=True)
def _trace_parallel(probs, weights, particles, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _trace_row(probs[b], weights[b], particles[b], out[b])


@numba.njit(cache=True)
def _information_serial(probs, plogp, weights, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _information_row(probs[b], plogp[b], weights[b], out[b])


@numba.njit(parallel=True, cache=True)
def _information_parallel(probs, plogp, weights, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _information_row(probs[b], plogp[b], weights[b], out[b])


def _run(serial, parallel, probs: np.ndarray, weights: np.ndarray, particles: np.ndarray,
         entropy_terms: bool = False, work: np.ndarray | None = None) -> np.ndarray:
    probs = np.ascontiguousarray(probs, dtype=float)
    particles = np.ascontiguousarray(particles, dtype=float)
    weights = np.asarray(weights, dtype=float)
    if probs.ndim != 4:
        raise ValueError(f"probs must have shape (B, K, D, M), got {probs.shape}")
    n_envs, n_candidates, _, n_particles = probs.shape
    if particles.ndim != 3 or particles.shape[:2] != (n_envs, n_particles):
        raise ValueError(f"particles must have shape ({n_envs}, {n_particles}, k), got {particles.shape}")
    single = weights.ndim == 2
    weights = np.ascontiguousarray(weights[:, None] if single else weights)
    if weights.ndim != 3 or weights.shape[0] != n_envs or weights.shape[2] != n_particles:
        raise ValueError(f"weights must have shape ({n_envs}, {n_particles}) or ({n_envs}, R, {n_particles}), "
                         f"got {weights.shape}")
    if not (np.all(weights >= 0) and np.all(weights.sum(axis=2) > 0)):
        raise ValueError("weights must be non-negative with a positive sum per row")
    out = np.empty((n_envs, weights.shape[1], n_candidates))
    kernel = parallel if use_parallel(n_envs * weights.shape[1] * n_candidates * n_particles) else serial
    if entropy_terms:  # p log p, with 0 log 0 = 0 (the smallest normal number stands in for 0 in the log)
        plogp = output_array(work, probs.shape)
        np.maximum(probs, np.finfo(float).tiny, out=plogp)
        np.log(plogp, out=plogp)
        np.multiply(plogp, probs, out=plogp)
        kernel(probs, plogp, weights, out)
    else:
        kernel(probs, weights, particles, out)
    return out[:, 0] if single else out


def expected_posterior_trace(probs: np.ndarray, weights: np.ndarray, particles: np.ndarray) -> np.ndarray:
    """``E_d Tr Cov(phi | d, c_j)`` after one more probe at each candidate: shape ``(B, K)`` (or ``(B, R, K)``).

    ``probs`` ``(B, K, D, M)`` from ``outcome_probabilities``, normalised over outcomes; ``weights``
    ``(B, M)`` or ``(B, R, M)`` (normalised inside); ``particles`` ``(B, M, k)``.
    """
    return _run(_trace_serial, _trace_parallel, probs, weights, particles)


def information_gain(probs: np.ndarray, weights: np.ndarray, particles: np.ndarray,
                     work: np.ndarray | None = None) -> np.ndarray:
    """Mutual information (nats) between the next outcome and the phases at each candidate:
    ``(B, K)`` (or ``(B, R, K)``).

    Arguments as for :func:`expected_posterior_trace` (``particles`` only fix the shapes); ``work``, an
    array like ``probs``, holds ``p log p`` (reused, it saves allocating that much memory per call).
    """
    return _run(_information_serial, _information_parallel, probs, weights, particles, entropy_terms=True,
                work=work)
