"""Compiled kernels of the two ideal models (``MachZehnder``, ``FourArmInterferometer``), behind
:class:`~interferometer_gym.likelihoods.ModelLikelihood`, and the inverse-CDF draw that the chips share.

The likelihood kernels take the particle phasors ``cos``/``sin`` (phase-major, ``(B, k, M)``, cached while the
particles stay put) and apply the control by angle addition, so a probe costs no trigonometric function per
particle; each comes serial and threaded (``numba.prange`` over rows), chosen by
:func:`~interferometer_gym.likelihoods.use_parallel`. They index without bounds checks: their callers pass
inputs checked by :func:`~interferometer_gym.likelihoods.checked_probe`.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def inverse_cdf_into(probs, uniforms, outcomes):  # pragma: no cover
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


@numba.njit(cache=True)
def phasors_into(particles, rows, cos_out, sin_out):  # pragma: no cover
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
def fourarm_probabilities(theta, coef_re, coef_im, out):  # pragma: no cover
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
def fourarm_draw(theta, uniforms, coef_re, coef_im, outcomes):  # pragma: no cover
    """:func:`fourarm_probabilities` at each setting, then :func:`inverse_cdf_into` with ``uniforms``."""
    probs = np.empty((theta.shape[0], coef_re.shape[0]))
    fourarm_probabilities(theta, coef_re, coef_im, probs)
    inverse_cdf_into(probs, uniforms, outcomes)


#: Settings per block of :func:`fourarm_fisher` (its scratch arrays stay in the L1 cache).
_FISHER_BLOCK = 64


@numba.njit(cache=True, fastmath={"contract"})  # fused multiply-adds
def fourarm_fisher(theta, coef_re, coef_im, eps, out):  # pragma: no cover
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
def fourarm_phasor_features(settings, out):  # pragma: no cover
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
def fourarm_candidates_serial(particles, controls, coef_re, coef_im, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _fourarm_candidates_row(particles[b], controls[b], coef_re, coef_im, out[b])


@numba.njit(parallel=True, cache=True)
def fourarm_candidates_parallel(particles, controls, coef_re, coef_im, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _fourarm_candidates_row(particles[b], controls[b], coef_re, coef_im, out[b])


@numba.njit(cache=True)
def mz_candidates_serial(particles, controls, visibility, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _mz_candidates_row(particles[b], controls[b], visibility, out[b])


@numba.njit(parallel=True, cache=True)
def mz_candidates_parallel(particles, controls, visibility, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _mz_candidates_row(particles[b], controls[b], visibility, out[b])


@numba.njit(cache=True)
def fourarm_serial(cos_p, sin_p, controls, outcomes, coef_re, coef_im, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _fourarm_row(cos_p[b], sin_p[b], controls[b], coef_re[outcomes[b]], coef_im[outcomes[b]], out[b])


@numba.njit(parallel=True, cache=True)
def fourarm_parallel(cos_p, sin_p, controls, outcomes, coef_re, coef_im, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _fourarm_row(cos_p[b], sin_p[b], controls[b], coef_re[outcomes[b]], coef_im[outcomes[b]], out[b])


@numba.njit(cache=True)
def mz_serial(cos_p, sin_p, controls, outcomes, visibility, out):  # pragma: no cover
    for b in range(out.shape[0]):
        _mz_row(cos_p[b], sin_p[b], controls[b], outcomes[b], visibility, out[b])


@numba.njit(parallel=True, cache=True)
def mz_parallel(cos_p, sin_p, controls, outcomes, visibility, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        _mz_row(cos_p[b], sin_p[b], controls[b], outcomes[b], visibility, out[b])
