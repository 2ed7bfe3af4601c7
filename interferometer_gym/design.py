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

- :func:`expected_posterior_trace_from_amplitudes`: the same Bayes risk for a proxy whose
  probabilities are squared amplitudes linear in particle features,
  ``P[j, d, m] = |sum_p G[j, d, p] f_p(x_m)|^2``
  (:meth:`~interferometer_gym.likelihoods.LikelihoodProxy.amplitude_factors`). Then
  ``sum_m v_m P[j, d, m] = sum_pq G[j, d, p] conj(G[j, d, q]) F_pq`` with the moment matrix
  ``F_pq = sum_m v_m f_p(x_m) conj(f_q(x_m))``, for ``v_m = w_m`` and ``v_m = w_m (x_mi - mu_i)``: the
  ``k + 1`` matrices are formed once per cloud, and a candidate costs ``D (k + 1)`` quadratic forms of
  size ``P``, whatever the number of particles. It equals :func:`expected_posterior_trace` on the
  same probabilities to rounding, at a fraction of the cost (the probabilities are never formed).

All take several weight vectors per cloud (``weights`` of shape ``(B, R, M)``): the same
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

__all__ = ["expected_posterior_trace", "expected_posterior_trace_from_amplitudes", "information_gain"]

#: Lets the sums over particles vectorise (a reassociated sum); no other IEEE rule is relaxed.
_SUM_FLAGS = {"reassoc", "contract"}


@numba.njit(cache=True, fastmath=_SUM_FLAGS, inline="always")
def _centre(w, particles, centred):  # pragma: no cover
    """``centred[i, m] = w_m (x_mi - mu_i)`` about the weighted mean ``mu``; returns ``sum w`` and
    ``sum_m w_m |x_m - mu|^2``."""
    n_particles, k = particles.shape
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
    return total, spread


@numba.njit(cache=True, fastmath=_SUM_FLAGS)
def _trace_row(probs, weights, particles, out):  # pragma: no cover
    """``out[r, j] = E_d Tr Cov`` for each weight vector ``weights[r]`` of one cloud."""
    n_candidates, n_outcomes, n_particles = probs.shape
    k = particles.shape[1]
    centred = np.empty((k, n_particles))  # w_m (x_m - mu), phase-major
    for r in range(weights.shape[0]):
        w = weights[r]
        total, spread = _centre(w, particles, centred)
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
def _amplitude_trace_row(features, gains, weights, particles, out):  # pragma: no cover
    """``out[r, j] = E_d Tr Cov`` for each weight vector of one cloud, from ``P = |gains[j, d] . features[:, m]|^2``.

    The Hermitian forms run over the pairs ``p <= q`` with off-diagonal pairs doubled:
    ``sum_pq h_pq F_pq = sum_{p <= q} (1 or 2) Re(h_pq F_pq)`` with ``h_pq = g_p conj(g_q)``.
    """
    n_features, n_particles = features.shape
    n_candidates, n_outcomes = gains.shape[0], gains.shape[1]
    k = particles.shape[1]
    n_pairs = n_features * (n_features + 1) // 2
    linear = np.empty((k + 1, n_particles))  # v_m: w_m, then w_m (x_mi - mu_i)
    pair_re, pair_im = np.empty(n_particles), np.empty(n_particles)  # (1 or 2) f_p conj(f_q)
    moment_re, moment_im = np.empty((k + 1, n_pairs)), np.empty((k + 1, n_pairs))
    h_re, h_im = np.empty(n_pairs), np.empty(n_pairs)
    for r in range(weights.shape[0]):
        w = weights[r]
        linear[0] = w
        total, spread = _centre(w, particles, linear[1:])
        pair = 0
        for p in range(n_features):
            for q in range(p, n_features):
                scale = 1.0 if p == q else 2.0
                for m in range(n_particles):
                    z = features[p, m] * np.conj(features[q, m])
                    pair_re[m], pair_im[m] = scale * z.real, scale * z.imag
                for a in range(k + 1):
                    sum_re, sum_im = 0.0, 0.0
                    v = linear[a]
                    for m in range(n_particles):
                        sum_re += v[m] * pair_re[m]
                        sum_im += v[m] * pair_im[m]
                    moment_re[a, pair], moment_im[a, pair] = sum_re, sum_im
                pair += 1
        for j in range(n_candidates):
            explained = 0.0
            for d in range(n_outcomes):
                g = gains[j, d]
                pair = 0
                for p in range(n_features):
                    for q in range(p, n_features):
                        z = g[p] * np.conj(g[q])
                        h_re[pair], h_im[pair] = z.real, z.imag
                        pair += 1
                norm = 0.0
                for pair in range(n_pairs):
                    norm += h_re[pair] * moment_re[0, pair] - h_im[pair] * moment_im[0, pair]
                if norm > 0.0:
                    for i in range(1, k + 1):
                        moment = 0.0
                        for pair in range(n_pairs):
                            moment += h_re[pair] * moment_re[i, pair] - h_im[pair] * moment_im[i, pair]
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
def _amplitude_trace_serial(features, gains, weights, particles, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _amplitude_trace_row(features[b], gains[b], weights[b], particles[b], out[b])


@numba.njit(parallel=True, cache=True)
def _amplitude_trace_parallel(features, gains, weights, particles, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _amplitude_trace_row(features[b], gains[b], weights[b], particles[b], out[b])


@numba.njit(cache=True)
def _information_serial(probs, plogp, weights, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _information_row(probs[b], plogp[b], weights[b], out[b])


@numba.njit(parallel=True, cache=True)
def _information_parallel(probs, plogp, weights, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _information_row(probs[b], plogp[b], weights[b], out[b])


def _checked_cloud(weights: np.ndarray, particles: np.ndarray, n_envs: int,
                   n_particles: int) -> tuple[np.ndarray, np.ndarray, bool]:
    """``weights`` as ``(B, R, M)``, ``particles`` ``(B, M, k)``, contiguous, and whether ``weights`` was 2-D."""
    particles = np.ascontiguousarray(particles, dtype=float)
    weights = np.asarray(weights, dtype=float)
    if particles.ndim != 3 or particles.shape[:2] != (n_envs, n_particles):
        raise ValueError(f"particles must have shape ({n_envs}, {n_particles}, k), got {particles.shape}")
    single = weights.ndim == 2
    weights = np.ascontiguousarray(weights[:, None] if single else weights)
    if weights.ndim != 3 or weights.shape[0] != n_envs or weights.shape[2] != n_particles:
        raise ValueError(f"weights must have shape ({n_envs}, {n_particles}) or ({n_envs}, R, {n_particles}), "
                         f"got {weights.shape}")
    if not (np.all(weights >= 0) and np.all(weights.sum(axis=2) > 0)):
        raise ValueError("weights must be non-negative with a positive sum per row")
    return weights, particles, single


def _run(serial, parallel, probs: np.ndarray, weights: np.ndarray, particles: np.ndarray,
         entropy_terms: bool = False, work: np.ndarray | None = None) -> np.ndarray:
    probs = np.ascontiguousarray(probs, dtype=float)
    if probs.ndim != 4:
        raise ValueError(f"probs must have shape (B, K, D, M), got {probs.shape}")
    n_envs, n_candidates, _, n_particles = probs.shape
    weights, particles, single = _checked_cloud(weights, particles, n_envs, n_particles)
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


def expected_posterior_trace_from_amplitudes(features: np.ndarray, gains: np.ndarray, weights: np.ndarray,
                                             particles: np.ndarray) -> np.ndarray:
    """:func:`expected_posterior_trace` for ``P[b, j, d, m] = |sum_p gains[b, j, d, p] features[b, p, m]|^2``.

    ``features`` complex ``(B, P, M)``, ``gains`` complex ``(B, K, D, P)`` (from
    :meth:`~interferometer_gym.likelihoods.LikelihoodProxy.amplitude_factors`), ``weights`` and
    ``particles`` as there; returns ``(B, K)`` (or ``(B, R, K)``). Costs one set of moment matrices
    per weight vector plus ``K D`` small quadratic forms (module docstring).
    """
    features = np.ascontiguousarray(features, dtype=complex)
    gains = np.ascontiguousarray(gains, dtype=complex)
    if features.ndim != 3:
        raise ValueError(f"features must have shape (B, P, M), got {features.shape}")
    n_envs, n_features, n_particles = features.shape
    if gains.ndim != 4 or gains.shape[0] != n_envs or gains.shape[3] != n_features:
        raise ValueError(f"gains must have shape ({n_envs}, K, D, {n_features}), got {gains.shape}")
    weights, particles, single = _checked_cloud(weights, particles, n_envs, n_particles)
    out = np.empty((n_envs, weights.shape[1], gains.shape[1]))
    work = n_envs * weights.shape[1] * n_features * (n_features + 1) // 2 * n_particles
    kernel = _amplitude_trace_parallel if use_parallel(work) else _amplitude_trace_serial
    kernel(features, gains, weights, particles, out)
    return out[:, 0] if single else out


def information_gain(probs: np.ndarray, weights: np.ndarray, particles: np.ndarray,
                     work: np.ndarray | None = None) -> np.ndarray:
    """Mutual information (nats) between the next outcome and the phases at each candidate:
    ``(B, K)`` (or ``(B, R, K)``).

    Arguments as for :func:`expected_posterior_trace` (``particles`` only fix the shapes); ``work``, an
    array like ``probs``, holds ``p log p`` (reused, it saves allocating that much memory per call).
    """
    return _run(_information_serial, _information_parallel, probs, weights, particles, entropy_terms=True,
                work=work)
