"""Likelihood proxies: the one seam between beliefs and everything that knows ``P(d | theta)``.

A proxy is a batched function ``(theta of shape (B, M, k), outcomes of shape (B,)) -> (B, M)``
returning values proportional to ``P(d_b | theta_bm)`` (docs/design.md §5). Beliefs call it through two
hooks so that a proxy can cache per-particle work while particles stay put:

- ``prepare(particles)`` once per particle move (reset, resampling), or ``prepare_rows`` for the
  rows that moved,
- ``evaluate(prepared, controls, outcomes)`` once per probe, with ``theta = particles + controls``.

The defaults route both through ``__call__``; :class:`ModelLikelihood` overrides them with compiled
kernels that cache the particle phasors ``exp(i phi)`` and apply the control by angle addition, so a
probe costs no trigonometric function per particle.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from typing import Any

import numba
import numpy as np

from . import physics
from .physics import (
    FISHER_EPS,
    PROBABILITY_NEGATIVE_TOLERANCE,
    PROBABILITY_SUM_TOLERANCE,
    FourArmInterferometer,
    InterferometerModel,
    MachZehnder,
    as_settings,
    check_model_fisher,
    check_model_gradients,
    check_model_likelihood,
    fisher_from_gradients,
)

__all__ = ["PROBABILITY_NEGATIVE_TOLERANCE", "PROBABILITY_SUM_TOLERANCE", "LikelihoodProxy", "ModelLikelihood",
           "check_candidate_shapes", "check_model_fisher", "check_model_gradients", "check_model_likelihood",
           "check_model_probabilities", "checked_probe", "output_array", "probabilities_at_candidates"]


_FLOAT64 = np.dtype(np.float64)


@numba.njit(cache=True)
def _first_bad_row(probs, sum_tolerance, negative_tolerance):  # pragma: no cover
    """The first row of ``probs`` (``(R, D)``) with a value below ``-negative_tolerance`` (or NaN) or a sum off 1 by
    more than ``sum_tolerance`` (or not finite); -1 when every row is good, -2 when every row is good but some value
    lies below 0 (within the tolerance)."""
    negative = False
    for r in range(probs.shape[0]):
        total = 0.0
        for d in range(probs.shape[1]):
            value = probs[r, d]
            if not value >= -negative_tolerance:  # NaN fails too
                return r
            negative |= value < 0.0
            total += value
        if not abs(total - 1.0) <= sum_tolerance:  # an infinite value fails here
            return r
    return -2 if negative else -1


def check_model_probabilities(model: InterferometerModel, probs: Any, theta: np.ndarray,
                              method: str = "probabilities") -> np.ndarray:
    """:func:`interferometer_gym.physics.check_model_probabilities` with the compiled pass over the rows (one pass,
    a few microseconds for a 1000-particle cloud): what the env's hot path calls on a user model's probabilities."""
    if (type(probs) is np.ndarray and probs.dtype is _FLOAT64 and type(theta) is np.ndarray and probs.size
            and probs.shape[:-1] == theta.shape[:-1] and probs.shape[-1] == model.n_outcomes
            and _first_bad_row(probs.reshape(-1, probs.shape[-1]), PROBABILITY_SUM_TOLERANCE,
                               PROBABILITY_NEGATIVE_TOLERANCE) == -1):
        return probs  # the common case, with the least Python around the compiled pass
    return physics.check_model_probabilities(model, probs, theta, method, find_bad_row=_first_bad_row)


class LikelihoodProxy(ABC):
    """Base class of every update variant: a batched ``P(d | theta)`` up to a factor per row.

    Subclasses set ``n_phases`` and ``n_outcomes`` and implement :meth:`__call__`; ``prepare`` /
    ``evaluate`` are optional fast paths.
    """

    n_phases: int
    n_outcomes: int

    @abstractmethod
    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """Values proportional to ``P(outcomes[b] | theta[b, m])``, shape ``(B, M)``."""

    def prepare(self, particles: np.ndarray) -> Any:
        """Per-particle precomputation for :meth:`evaluate`; particles have shape ``(B, M, k)``."""
        return particles

    def prepare_rows(self, prepared: Any, particles: np.ndarray, rows: np.ndarray) -> Any:
        """Refresh ``prepared`` after the particles of ``rows`` moved (``particles`` is the whole ``(B, M, k)``).

        Returns the refreshed preparation (updated in place where possible).
        """
        if rows.size == particles.shape[0]:
            return self.prepare(particles)
        part = self.prepare(particles[rows])
        if isinstance(prepared, tuple):
            for whole, new in zip(prepared, part, strict=True):
                whole[rows] = new
        else:
            prepared[rows] = part
        return prepared

    def evaluate(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """Likelihood of ``outcomes`` (B,) at ``theta = particles + controls[:, None, :]``."""
        return self(prepared + controls[:, None, :], outcomes)

    def evaluate_into(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray, out: np.ndarray) -> np.ndarray:
        """:meth:`evaluate` on the filter's hot path, for inputs as :func:`checked_probe` returns them
        (``controls`` ``(B, k)`` C-contiguous float64, ``outcomes`` ``(B,)`` int64 in range), not checked again.

        Returns the likelihood; the compiled proxies write it into ``out`` (``(B, M)`` float64, C-contiguous),
        the default returns :meth:`evaluate`'s own array (docs/design.md §5.1).
        """
        return self.evaluate(prepared, controls, outcomes)

    def outcome_probabilities(self, particles: np.ndarray, controls: np.ndarray,
                              out: np.ndarray | None = None) -> np.ndarray:
        """Every outcome's probability at ``theta = particles[b, m] + controls[b, j]``, shape ``(B, K, D, M)``.

        ``particles`` has shape ``(B, M, k)``, ``controls`` (candidate settings per row) ``(B, K, k)``.
        The layout is outcome-major so that sums over a row's particles read consecutive memory
        (what experiment design on the particle cloud needs: :mod:`interferometer_gym.design`).
        ``out``, a C-contiguous float array of that shape, receives the result (a caller that asks every
        probe saves allocating megabytes, and zeroing fresh pages, each time).

        This default evaluates the proxy once per candidate and outcome through :meth:`prepare` and
        :meth:`evaluate`, then normalises over the outcomes at each setting: a proxy that is only
        proportional to ``P(d | theta)`` by a factor per outcome (the NN-posterior table
        ``P_NN(theta | d) / p(theta)``) is read as if the outcomes were equally likely a priori.
        Settings where every outcome has value 0 give 0 for all outcomes.
        """
        particles, controls = check_candidate_shapes(particles, controls, self.n_phases)
        n_envs, n_particles = particles.shape[:2]
        n_candidates = controls.shape[1]
        prepared = self.prepare(particles)
        out = output_array(out, (n_envs, n_candidates, self.n_outcomes, n_particles))
        for j in range(n_candidates):
            control = np.ascontiguousarray(controls[:, j])
            for d in range(self.n_outcomes):
                out[:, j, d] = self.evaluate(prepared, control, np.full(n_envs, d, dtype=np.int64))
        total = out.sum(axis=2, keepdims=True)
        np.divide(out, total, out=out, where=total > 0)
        out[np.broadcast_to(total == 0, out.shape)] = 0.0
        return out

    def amplitude_factors(self, particles: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``(features, gains)`` with ``P(d | particles[b, m] + controls[b, j]) = |sum_p gains[b, j, d, p]
        features[b, p, m]|^2``, where the proxy's probabilities have that form; ``None`` otherwise (the default).

        Complex ``features`` ``(B, P, M)`` depend on the particles alone and ``gains`` ``(B, K, D, P)``
        on the candidates alone, so that a sum over a cloud's particles of a candidate's probabilities
        reduces to ``P x P`` moment matrices formed once per cloud
        (:func:`~interferometer_gym.design.expected_posterior_trace_from_amplitudes`). Arguments as for
        :meth:`outcome_probabilities`.
        """
        return None


def probabilities_at_candidates(probabilities: Any, particles: np.ndarray, controls: np.ndarray,
                                n_phases: int, out: np.ndarray | None = None) -> np.ndarray:
    """:meth:`LikelihoodProxy.outcome_probabilities` from a function ``theta (..., k) -> P (..., D)``
    of all outcomes."""
    particles, controls = check_candidate_shapes(particles, controls, n_phases)
    probs = np.swapaxes(probabilities(particles[:, None, :, :] + controls[:, :, None, :]), 2, 3)  # (B, K, D, M)
    out = output_array(out, probs.shape)
    out[...] = probs
    return out


def output_array(out: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
    """``out`` checked to be a C-contiguous float64 array of ``shape``, or a new one."""
    if out is None:
        return np.empty(shape)
    if out.shape != shape or out.dtype != np.float64 or not out.flags.c_contiguous or not out.flags.writeable:
        raise ValueError(f"out must be a writeable C-contiguous float64 array of shape {shape}, got {out.shape} "
                         f"{out.dtype}")
    return out


def check_candidate_shapes(particles: np.ndarray, controls: np.ndarray, n_phases: int) -> tuple[np.ndarray, np.ndarray]:
    """``particles (B, M, k)`` and candidate ``controls (B, K, k)`` as finite contiguous float arrays,
    or ``ValueError``."""
    particles = np.ascontiguousarray(particles, dtype=float)
    controls = np.ascontiguousarray(controls, dtype=float)
    if particles.ndim != 3 or particles.shape[2] != n_phases:
        raise ValueError(f"particles must have shape (B, M, {n_phases}), got {particles.shape}")
    if controls.ndim != 3 or controls.shape[0] != particles.shape[0] or controls.shape[2] != n_phases:
        raise ValueError(f"controls must have shape ({particles.shape[0]}, K, {n_phases}), got {controls.shape}")
    if not (np.isfinite(particles).all() and np.isfinite(controls).all()):
        raise ValueError("particles and controls must be finite")
    return particles, controls


@numba.njit(cache=True)
def _inverse_cdf_into(probs, uniforms, outcomes):  # pragma: no cover
    """``outcomes[b]``: how many partial sums of ``probs[b]`` are <= ``uniforms[b]`` times their total (at most D - 1).

    The partial sums accumulate left to right, as ``np.cumsum`` does, so the draws are those of
    the NumPy formulation bit for bit.
    """
    n_outcomes = probs.shape[1]
    cdf = np.empty(n_outcomes)
    for b in range(probs.shape[0]):
        total = 0.0
        for d in range(n_outcomes):
            total += probs[b, d]
            cdf[d] = total
        u = uniforms[b] * total
        count = 0
        for d in range(n_outcomes):
            count += cdf[d] <= u
        outcomes[b] = min(count, n_outcomes - 1)


def row_uniforms(rngs: Any) -> np.ndarray:
    """One uniform number per row, row ``b`` from its own generator ``rngs[b]`` (the outcome draw of a step)."""
    return np.array([rng.random() for rng in rngs])


def inverse_cdf(probs: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """Outcome ``b``: inverse-CDF sampling of the probabilities ``probs[b]`` (``(B, D)``) with ``uniforms[b]``."""
    outcomes = np.empty(len(uniforms), dtype=np.int64)
    _inverse_cdf_into(np.ascontiguousarray(probs, dtype=float), uniforms, outcomes)
    return outcomes


#: Batches with fewer particles (B x M) than this run the serial kernels. A threaded call costs a
#: thread wake-up, and on a busy machine it also waits for a scheduler time slice whenever a worker
#: is descheduled; scripts/benchmark.py times both variants at 64 x 1000 particles
#: (docs/performance.md): on the shared 2-core machine the threads help a little when it is quiet
#: and cost far more than they save when it is busy.
PARALLEL_MIN_PARTICLES = 262144

#: False in a process forked from one that had started numba's thread pool (see :func:`_serial_after_fork`).
_threads_usable = True


def _serial_after_fork() -> None:
    """In a forked child: no threaded kernels if the parent had started numba's thread pool.

    numba's usual threading layer on Linux, GNU OpenMP, cannot run again in a forked child (numba
    aborts it: "fork() called from a process already using GNU OpenMP"), so a subprocess vector env
    forked after the parent stepped a large batch would die. A child whose parent never started the
    pool (or a spawned one) may start its own.
    """
    global _threads_usable
    try:
        numba.threading_layer()  # raises ValueError while no pool was started
    except ValueError:
        return
    _threads_usable = False


os.register_at_fork(after_in_child=_serial_after_fork)


def use_parallel(n_particles_total: int) -> bool:
    """Whether a batch of ``n_particles_total`` particle evaluations should use the threaded kernels.

    Every ``parallel=True`` kernel of the package is chosen through this rule.
    """
    return _threads_usable and n_particles_total >= PARALLEL_MIN_PARTICLES


def checked_probe(proxy: LikelihoodProxy, controls: np.ndarray, outcomes: np.ndarray,
                  n_envs: int) -> tuple[np.ndarray, np.ndarray]:
    """``controls`` (B, k) float and ``outcomes`` (B,) int64, contiguous, for a compiled ``evaluate``;
    else ``ValueError``.

    The compiled kernels index without bounds checks: this refuses what would read past their tables.
    """
    controls = np.ascontiguousarray(controls, dtype=float)
    outcomes = np.ascontiguousarray(outcomes, dtype=np.int64)
    if controls.shape != (n_envs, proxy.n_phases) or outcomes.shape != (n_envs,):
        raise ValueError(
            f"controls must have shape {(n_envs, proxy.n_phases)} and outcomes {(n_envs,)}; "
            f"got {controls.shape} and {outcomes.shape}"
        )
    if outcomes.size and (outcomes.min() < 0 or outcomes.max() >= proxy.n_outcomes):
        raise ValueError(f"outcomes must lie in 0..{proxy.n_outcomes - 1}, got {outcomes}")
    return controls, outcomes


@numba.njit(cache=True)
def _phasors_into(particles, rows, cos_out, sin_out):  # pragma: no cover
    """``cos``/``sin`` of the particles of ``rows``, phase-major: ``cos_out[b, i, m] = cos(particles[b, m, i])``."""
    n_particles, k = particles.shape[1], particles.shape[2]
    for b in rows:
        for i in range(k):  # phase-outer: consecutive writes
            for m in range(n_particles):
                x = particles[b, m, i]
                cos_out[b, i, m] = np.cos(x)
                sin_out[b, i, m] = np.sin(x)


@numba.njit(cache=True)
def _fourarm_row(cos_p, sin_p, control, c, s, out):  # pragma: no cover
    # Coefficients in locals: loaded once, and the loop then vectorises (``out`` might alias ``c``).
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9 = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], c[9]
    s0, s1, s2, s3, s4, s5, s6, s7, s8, s9 = s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9]
    cc1, sc1 = np.cos(control[0]), np.sin(control[0])
    cc2, sc2 = np.cos(control[1]), np.sin(control[1])
    cc3, sc3 = np.cos(control[2]), np.sin(control[2])
    for m in range(out.shape[0]):
        # e_j = exp(i (phi_j + c_j)) by angle addition
        r1 = cos_p[0, m] * cc1 - sin_p[0, m] * sc1
        i1 = sin_p[0, m] * cc1 + cos_p[0, m] * sc1
        r2 = cos_p[1, m] * cc2 - sin_p[1, m] * sc2
        i2 = sin_p[1, m] * cc2 + cos_p[1, m] * sc2
        r3 = cos_p[2, m] * cc3 - sin_p[2, m] * sc3
        i3 = sin_p[2, m] * cc3 + cos_p[2, m] * sc3
        # the ten products e_j e_j' in FOURARM_PHASOR_PAIRS order
        r11, i11 = r1 * r1 - i1 * i1, 2.0 * r1 * i1
        r12, i12 = r1 * r2 - i1 * i2, r1 * i2 + i1 * r2
        r13, i13 = r1 * r3 - i1 * i3, r1 * i3 + i1 * r3
        r22, i22 = r2 * r2 - i2 * i2, 2.0 * r2 * i2
        r23, i23 = r2 * r3 - i2 * i3, r2 * i3 + i2 * r3
        r33, i33 = r3 * r3 - i3 * i3, 2.0 * r3 * i3
        re = (
            c0
            + c1 * r1 - s1 * i1
            + c2 * r2 - s2 * i2
            + c3 * r3 - s3 * i3
            + c4 * r11 - s4 * i11
            + c5 * r12 - s5 * i12
            + c6 * r13 - s6 * i13
            + c7 * r22 - s7 * i22
            + c8 * r23 - s8 * i23
            + c9 * r33 - s9 * i33
        )
        im = (
            s0
            + c1 * i1 + s1 * r1
            + c2 * i2 + s2 * r2
            + c3 * i3 + s3 * r3
            + c4 * i11 + s4 * r11
            + c5 * i12 + s5 * r12
            + c6 * i13 + s6 * r13
            + c7 * i22 + s7 * r22
            + c8 * i23 + s8 * r23
            + c9 * i33 + s9 * r33
        )
        out[m] = re * re + im * im


@numba.njit(cache=True)
def _mz_row(cos_p, sin_p, control, outcome, visibility, out):  # pragma: no cover
    cc, sc = np.cos(control[0]), np.sin(control[0])
    sign = 1.0 if outcome == 0 else -1.0
    for m in range(out.shape[0]):
        cos_theta = cos_p[0, m] * cc - sin_p[0, m] * sc
        out[m] = 0.5 * (1.0 + sign * visibility * cos_theta)


@numba.njit(cache=True)
def _fourarm_probabilities(theta, coef_re, coef_im, out):  # pragma: no cover
    """All ten outcome probabilities at each setting ``theta[n]`` (the same sums as ``_fourarm_row``)."""
    n_outcomes = coef_re.shape[0]
    pr, pi = np.empty(10), np.empty(10)
    for n in range(theta.shape[0]):
        _phasor_products(theta[n], pr, pi)
        for d in range(n_outcomes):
            re, im = 0.0, 0.0
            for p in range(10):
                re += coef_re[d, p] * pr[p] - coef_im[d, p] * pi[p]
                im += coef_re[d, p] * pi[p] + coef_im[d, p] * pr[p]
            out[n, d] = re * re + im * im


@numba.njit(cache=True)
def _fourarm_draw(theta, uniforms, coef_re, coef_im, outcomes):  # pragma: no cover
    """:func:`_fourarm_probabilities` at each setting, then :func:`_inverse_cdf_into` with ``uniforms``."""
    probs = np.empty((theta.shape[0], coef_re.shape[0]))
    _fourarm_probabilities(theta, coef_re, coef_im, probs)
    _inverse_cdf_into(probs, uniforms, outcomes)


#: Settings per block of :func:`_fourarm_fisher` (its scratch arrays stay in the L1 cache).
_FISHER_BLOCK = 64


@numba.njit(cache=True, fastmath={"contract"})  # fused multiply-adds
def _fourarm_fisher(theta, coef_re, coef_im, eps, out):  # pragma: no cover
    """Classical Fisher information ``out[n] = sum_d grad P_d grad P_d^T / P_d`` at each setting ``theta[n]``.

    The formula of :meth:`InterferometerModel.fisher_information` (outcomes with ``P_d <= eps`` left
    out). ``coef[d, 0]`` holds the amplitude coefficients ``C[d, p]`` and ``coef[d, m + 1]`` the
    coefficients ``n[p, m] C[d, p]`` of ``-i dA_d / dtheta_m`` (``dE_p / dtheta_m = i n[p, m] E_p``), so
    ``dP_d / dtheta_m = 2 Re(conj(A_d) dA_d / dtheta_m)``. Settings go in blocks, innermost, so that
    the sums over the ten phasor products vectorise; exactly-zero coefficients are skipped.
    """
    n_settings, n_outcomes = theta.shape[0], coef_re.shape[0]
    block = _FISHER_BLOCK
    er, ei = np.empty((10, block)), np.empty((10, block))
    sr, si = np.empty((4, block)), np.empty((4, block))
    fisher = np.empty((6, block))  # upper triangle 00, 01, 02, 11, 12, 22
    pr, pi = np.empty(10), np.empty(10)
    for first in range(0, n_settings, block):
        size = min(block, n_settings - first)
        for n in range(size):
            _phasor_products(theta[first + n], pr, pi)
            for p in range(10):
                er[p, n], ei[p, n] = pr[p], pi[p]
        fisher[:, :size] = 0.0
        for d in range(n_outcomes):
            sr[:, :size] = 0.0
            si[:, :size] = 0.0
            for q in range(4):
                for p in range(10):
                    cr, ci = coef_re[d, q, p], coef_im[d, q, p]
                    if cr == 0.0 and ci == 0.0:
                        continue
                    for n in range(size):
                        sr[q, n] += cr * er[p, n] - ci * ei[p, n]
                        si[q, n] += cr * ei[p, n] + ci * er[p, n]
            for n in range(size):
                ar, ai = sr[0, n], si[0, n]
                prob = ar * ar + ai * ai
                inv = 1.0 / prob if prob > eps else 0.0
                g0 = 2.0 * (ai * sr[1, n] - ar * si[1, n])  # 2 Re(conj(A) i S)
                g1 = 2.0 * (ai * sr[2, n] - ar * si[2, n])
                g2 = 2.0 * (ai * sr[3, n] - ar * si[3, n])
                w0, w1 = g0 * inv, g1 * inv
                fisher[0, n] += w0 * g0
                fisher[1, n] += w0 * g1
                fisher[2, n] += w0 * g2
                fisher[3, n] += w1 * g1
                fisher[4, n] += w1 * g2
                fisher[5, n] += g2 * inv * g2
        for n in range(size):
            f = out[first + n]
            f[0, 0], f[0, 1], f[0, 2] = fisher[0, n], fisher[1, n], fisher[2, n]
            f[1, 0], f[1, 1], f[1, 2] = fisher[1, n], fisher[3, n], fisher[4, n]
            f[2, 0], f[2, 1], f[2, 2] = fisher[2, n], fisher[4, n], fisher[5, n]


@numba.njit(cache=True)
def _phasor_products(theta, pr, pi):  # pragma: no cover
    """The ten products ``e_j e_j'`` at one setting, in FOURARM_PHASOR_PAIRS order (``e_0 = 1``)."""
    r1, i1 = np.cos(theta[0]), np.sin(theta[0])
    r2, i2 = np.cos(theta[1]), np.sin(theta[1])
    r3, i3 = np.cos(theta[2]), np.sin(theta[2])
    pr[0], pi[0] = 1.0, 0.0
    pr[1], pi[1] = r1, i1
    pr[2], pi[2] = r2, i2
    pr[3], pi[3] = r3, i3
    pr[4], pi[4] = r1 * r1 - i1 * i1, 2.0 * r1 * i1
    pr[5], pi[5] = r1 * r2 - i1 * i2, r1 * i2 + i1 * r2
    pr[6], pi[6] = r1 * r3 - i1 * i3, r1 * i3 + i1 * r3
    pr[7], pi[7] = r2 * r2 - i2 * i2, 2.0 * r2 * i2
    pr[8], pi[8] = r2 * r3 - i2 * i3, r2 * i3 + i2 * r3
    pr[9], pi[9] = r3 * r3 - i3 * i3, 2.0 * r3 * i3


@numba.njit(cache=True)
def _fourarm_phasor_features(settings, out):  # pragma: no cover
    """``out[b, p, n]`` = phasor product ``E_p`` (FOURARM_PHASOR_PAIRS order) of ``settings[b, n]``."""
    pr, pi = np.empty(10), np.empty(10)
    for b in range(settings.shape[0]):
        for n in range(settings.shape[1]):
            _phasor_products(settings[b, n], pr, pi)
            for p in range(10):
                out[b, p, n] = complex(pr[p], pi[p])


@numba.njit(cache=True, fastmath={"contract"})  # fused multiply-adds: half the instructions
def _fourarm_candidates_row(particles, controls, coef_re, coef_im, out):  # pragma: no cover
    """All outcome probabilities of one cloud at every candidate control: ``out[j, d, m]``.

    ``A_d(x + c) = sum_p C[d, p] E_p(c) E_p(x)`` (a phasor product of a sum is the product of the
    phasor products), so a candidate's coefficients ``G[d, p] = C[d, p] E_p(c)`` are formed once and
    the loop over particles, innermost, is ten complex multiply-adds per outcome with no branch
    (it vectorises).
    """
    n_particles = particles.shape[0]
    er, ei = np.empty((10, n_particles)), np.empty((10, n_particles))
    pr, pi = np.empty(10), np.empty(10)
    for m in range(n_particles):
        _phasor_products(particles[m], pr, pi)
        er[:, m], ei[:, m] = pr, pi
    e1r, e2r, e3r, e4r, e5r, e6r, e7r, e8r, e9r = er[1], er[2], er[3], er[4], er[5], er[6], er[7], er[8], er[9]
    e1i, e2i, e3i, e4i, e5i, e6i, e7i, e8i, e9i = ei[1], ei[2], ei[3], ei[4], ei[5], ei[6], ei[7], ei[8], ei[9]
    gr, gi = np.empty(10), np.empty(10)
    for j in range(controls.shape[0]):
        _phasor_products(controls[j], pr, pi)
        for d in range(coef_re.shape[0]):
            for p in range(10):
                gr[p] = coef_re[d, p] * pr[p] - coef_im[d, p] * pi[p]
                gi[p] = coef_re[d, p] * pi[p] + coef_im[d, p] * pr[p]
            g0r, g1r, g2r, g3r, g4r = gr[0], gr[1], gr[2], gr[3], gr[4]
            g5r, g6r, g7r, g8r, g9r = gr[5], gr[6], gr[7], gr[8], gr[9]
            g0i, g1i, g2i, g3i, g4i = gi[0], gi[1], gi[2], gi[3], gi[4]
            g5i, g6i, g7i, g8i, g9i = gi[5], gi[6], gi[7], gi[8], gi[9]
            row = out[j, d]
            for m in range(n_particles):
                re = (g0r + g1r * e1r[m] - g1i * e1i[m] + g2r * e2r[m] - g2i * e2i[m] + g3r * e3r[m] - g3i * e3i[m]
                      + g4r * e4r[m] - g4i * e4i[m] + g5r * e5r[m] - g5i * e5i[m] + g6r * e6r[m] - g6i * e6i[m]
                      + g7r * e7r[m] - g7i * e7i[m] + g8r * e8r[m] - g8i * e8i[m] + g9r * e9r[m] - g9i * e9i[m])
                im = (g0i + g1r * e1i[m] + g1i * e1r[m] + g2r * e2i[m] + g2i * e2r[m] + g3r * e3i[m] + g3i * e3r[m]
                      + g4r * e4i[m] + g4i * e4r[m] + g5r * e5i[m] + g5i * e5r[m] + g6r * e6i[m] + g6i * e6r[m]
                      + g7r * e7i[m] + g7i * e7r[m] + g8r * e8i[m] + g8i * e8r[m] + g9r * e9i[m] + g9i * e9r[m])
                row[m] = re * re + im * im


@numba.njit(cache=True)
def _mz_candidates_row(particles, controls, visibility, out):  # pragma: no cover
    """``out[j, 0, m] = (1 + V cos(x_m + c_j)) / 2`` and ``out[j, 1, m] = 1 - out[j, 0, m]``."""
    n_particles = particles.shape[0]
    cos_x, sin_x = np.empty(n_particles), np.empty(n_particles)
    for m in range(n_particles):
        cos_x[m], sin_x[m] = np.cos(particles[m, 0]), np.sin(particles[m, 0])
    for j in range(controls.shape[0]):
        half_vc, half_vs = 0.5 * visibility * np.cos(controls[j, 0]), 0.5 * visibility * np.sin(controls[j, 0])
        bright, dark = out[j, 0], out[j, 1]
        for m in range(n_particles):
            fringe = half_vc * cos_x[m] - half_vs * sin_x[m]
            bright[m] = 0.5 + fringe
            dark[m] = 0.5 - fringe


# Each kernel comes as a serial and a threaded loop over rows around the same row function.
@numba.njit(cache=True)
def _fourarm_candidates_serial(particles, controls, coef_re, coef_im, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _fourarm_candidates_row(particles[b], controls[b], coef_re, coef_im, out[b])


@numba.njit(parallel=True, cache=True)
def _fourarm_candidates_parallel(particles, controls, coef_re, coef_im, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _fourarm_candidates_row(particles[b], controls[b], coef_re, coef_im, out[b])


@numba.njit(cache=True)
def _mz_candidates_serial(particles, controls, visibility, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _mz_candidates_row(particles[b], controls[b], visibility, out[b])


@numba.njit(parallel=True, cache=True)
def _mz_candidates_parallel(particles, controls, visibility, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _mz_candidates_row(particles[b], controls[b], visibility, out[b])


@numba.njit(cache=True)
def _fourarm_serial(cos_p, sin_p, controls, outcomes, coef_re, coef_im, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _fourarm_row(cos_p[b], sin_p[b], controls[b], coef_re[outcomes[b]], coef_im[outcomes[b]], out[b])


@numba.njit(parallel=True, cache=True)
def _fourarm_parallel(cos_p, sin_p, controls, outcomes, coef_re, coef_im, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _fourarm_row(cos_p[b], sin_p[b], controls[b], coef_re[outcomes[b]], coef_im[outcomes[b]], out[b])


@numba.njit(cache=True)
def _mz_serial(cos_p, sin_p, controls, outcomes, visibility, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _mz_row(cos_p[b], sin_p[b], controls[b], outcomes[b], visibility, out[b])


@numba.njit(parallel=True, cache=True)
def _mz_parallel(cos_p, sin_p, controls, outcomes, visibility, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _mz_row(cos_p[b], sin_p[b], controls[b], outcomes[b], visibility, out[b])


class ModelLikelihood(LikelihoodProxy):
    """The exact likelihood of a physical model (the ``update="likelihood"`` variant).

    ``__call__`` evaluates the NumPy model; ``prepare``/``evaluate`` use compiled kernels for the
    ideal Mach-Zehnder and four-arm models (cached particle phasors, control by angle addition)
    and fall back to ``__call__`` for any other model, subclasses of those two included (the
    kernels know only the ideal formulas).

    Any other model is a user model: what its methods return is checked where it enters
    (:func:`check_model_probabilities`, :func:`check_model_gradients`, ...; docs/design.md §9), on
    every call, so that a NaN, a negative probability or a wrong shape away from where the env was
    built is a ``ValueError`` naming the method, never a silently frozen or wrong estimate.
    """

    def __init__(self, model: InterferometerModel):
        self.model = model
        self.n_phases = model.n_phases
        self.n_outcomes = model.n_outcomes
        if isinstance(model, FourArmInterferometer):
            coef = model.amplitude_coefficients
            self._coef_re = np.ascontiguousarray(coef.real)
            self._coef_im = np.ascontiguousarray(coef.imag)
            # amplitude and derivative coefficients, C[d, p] and n[p, m] C[d, p], for the Fisher kernel
            derivative = np.concatenate([np.ones((10, 1)), model.phasor_pair_counts], axis=1).T[None] * coef[:, None]
            self._fisher_re = np.ascontiguousarray(derivative.real)
            self._fisher_im = np.ascontiguousarray(derivative.imag)

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        outcome = np.asarray(outcomes)[:, None]
        model = self.model
        if self.compiled:
            return model.likelihood(theta, outcome)
        if type(model).likelihood is not InterferometerModel.likelihood:  # the user's own: its values are checked
            return check_model_likelihood(model, model.likelihood(theta, outcome), theta)
        probs = self._model_probabilities(theta)
        outcome = np.broadcast_to(model.check_outcomes(outcome), probs.shape[:-1])
        return np.take_along_axis(probs, outcome[..., None], axis=-1)[..., 0]

    def _model_probabilities(self, theta: np.ndarray) -> np.ndarray:
        """A user model's probabilities at ``theta``, checked (:func:`check_model_probabilities`)."""
        return check_model_probabilities(self.model, self.model.probabilities(theta), theta)

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        """All outcome probabilities of the model, shape ``(..., n_outcomes)``.

        The four-arm model uses a compiled kernel (equal to the NumPy model to rounding, and several
        times cheaper per call, which is what sampling one outcome per env step needs).
        """
        if type(self.model) is MachZehnder:
            return self.model.probabilities(theta)
        if type(self.model) is not FourArmInterferometer:
            return self._model_probabilities(theta)
        theta = as_settings(theta, 3)
        flat = np.ascontiguousarray(theta.reshape(-1, 3))
        out = np.empty((flat.shape[0], self.n_outcomes))
        _fourarm_probabilities(flat, self._coef_re, self._coef_im, out)
        return out.reshape((*theta.shape[:-1], self.n_outcomes))

    def draw(self, theta: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """Outcomes by inverse CDF (:func:`inverse_cdf`) at unchecked settings ``theta`` ``(B, k)`` (float64),
        row ``b`` with ``uniforms[b]``: the ideal device's draw, one compiled call for the four-arm model."""
        if type(self.model) is MachZehnder:
            return inverse_cdf(self.model.probabilities(theta), uniforms)
        if type(self.model) is not FourArmInterferometer:
            return inverse_cdf(self._model_probabilities(theta), uniforms)
        outcomes = np.empty(theta.shape[0], dtype=np.int64)
        _fourarm_draw(np.ascontiguousarray(theta), uniforms, self._coef_re, self._coef_im, outcomes)
        return outcomes

    def fisher_information(self, theta: np.ndarray) -> np.ndarray:
        """Classical Fisher information of the model at ``theta``, shape ``(..., k, k)``.

        The four-arm model uses a compiled kernel over all settings at once (equal to the NumPy
        :meth:`~interferometer_gym.physics.InterferometerModel.fisher_information`, its reference, to
        rounding): Fisher-greedy agents score every candidate control of every env at every probe.
        """
        model = self.model
        if type(model) is MachZehnder:
            return model.fisher_information(theta)
        if type(model) is not FourArmInterferometer:  # a user model: what it returns is checked
            if type(model).fisher_information is not InterferometerModel.fisher_information:
                return check_model_fisher(model, model.fisher_information(theta), theta)
            probs = self._model_probabilities(theta)
            return fisher_from_gradients(probs, check_model_gradients(model, model.probability_gradients(theta), theta))
        theta = as_settings(theta, 3)
        flat = np.ascontiguousarray(theta.reshape(-1, 3))
        out = np.empty((flat.shape[0], 3, 3))
        _fourarm_fisher(flat, self._fisher_re, self._fisher_im, FISHER_EPS, out)
        return out.reshape((*theta.shape[:-1], 3, 3))

    @property
    def compiled(self) -> bool:
        """Whether the compiled kernels apply (exactly the ideal models, not subclasses)."""
        return type(self.model) in (FourArmInterferometer, MachZehnder)

    def prepare(self, particles: np.ndarray) -> Any:
        if not self.compiled:
            return particles
        # phase-major (B, k, M) so that the kernels read consecutive particles (and vectorise)
        particles = np.ascontiguousarray(particles, dtype=float)
        n_envs, n_particles, k = particles.shape
        cos_p, sin_p = np.empty((n_envs, k, n_particles)), np.empty((n_envs, k, n_particles))
        _phasors_into(particles, np.arange(n_envs), cos_p, sin_p)
        return cos_p, sin_p

    def prepare_rows(self, prepared: Any, particles: np.ndarray, rows: np.ndarray) -> Any:
        if not self.compiled:
            return super().prepare_rows(prepared, particles, rows)
        _phasors_into(np.ascontiguousarray(particles, dtype=float), np.asarray(rows, dtype=np.int64), *prepared)
        return prepared

    def evaluate(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        if not self.compiled:
            return super().evaluate(prepared, controls, outcomes)
        cos_p = prepared[0]
        controls, outcomes = checked_probe(self, controls, outcomes, cos_p.shape[0])
        return self.evaluate_into(prepared, controls, outcomes, np.empty((cos_p.shape[0], cos_p.shape[2])))

    def evaluate_into(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray, out: np.ndarray) -> np.ndarray:
        if not self.compiled:
            return super().evaluate_into(prepared, controls, outcomes, out)
        cos_p, sin_p = prepared
        parallel = use_parallel(out.size)
        if isinstance(self.model, FourArmInterferometer):
            kernel = _fourarm_parallel if parallel else _fourarm_serial
            kernel(cos_p, sin_p, controls, outcomes, self._coef_re, self._coef_im, out)
        else:
            kernel = _mz_parallel if parallel else _mz_serial
            kernel(cos_p, sin_p, controls, outcomes, self.model.visibility, out)
        return out

    def outcome_probabilities(self, particles: np.ndarray, controls: np.ndarray,
                              out: np.ndarray | None = None) -> np.ndarray:
        """As :meth:`LikelihoodProxy.outcome_probabilities`; compiled for the two ideal models."""
        if not self.compiled:
            return super().outcome_probabilities(particles, controls, out)
        particles, controls = check_candidate_shapes(particles, controls, self.n_phases)
        n_envs, n_particles = particles.shape[:2]
        out = output_array(out, (n_envs, controls.shape[1], self.n_outcomes, n_particles))
        parallel = use_parallel(n_envs * controls.shape[1] * n_particles)
        if isinstance(self.model, FourArmInterferometer):
            kernel = _fourarm_candidates_parallel if parallel else _fourarm_candidates_serial
            kernel(particles, controls, self._coef_re, self._coef_im, out)
        else:
            kernel = _mz_candidates_parallel if parallel else _mz_candidates_serial
            kernel(particles, controls, self.model.visibility, out)
        return out

    def amplitude_factors(self, particles: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """As :meth:`LikelihoodProxy.amplitude_factors`; the ideal four-arm model has that form.

        ``A_d(x + c) = sum_p C[d, p] E_p(c) E_p(x)`` (the phasor products of a sum are the products of
        the phasor products, as in the candidate kernel): ``features = E_p(x_m)``,
        ``gains = C[d, p] E_p(c_j)``. Other models return ``None``.
        """
        if type(self.model) is not FourArmInterferometer:
            return None
        particles, controls = check_candidate_shapes(particles, controls, self.n_phases)
        features = np.empty((particles.shape[0], 10, particles.shape[1]), dtype=complex)
        _fourarm_phasor_features(particles, features)
        at_controls = np.empty((controls.shape[0], 10, controls.shape[1]), dtype=complex)
        _fourarm_phasor_features(controls, at_controls)
        gains = self.model.amplitude_coefficients * np.swapaxes(at_controls, 1, 2)[:, :, None, :]  # (B, K, D, P)
        return features, gains

    def __repr__(self) -> str:
        return f"ModelLikelihood({self.model!r})"
