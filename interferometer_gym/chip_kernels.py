"""Compiled likelihoods of the imperfect chips (``devices.ImperfectChip``, ``devices.ImperfectMZ``).

Both chips see the settings through mixed phases ``eff = mixing @ theta + offsets`` (heater crosstalk
and arm offsets; gain and offset on the MZ chip). Their probabilities are trigonometric polynomials
in the phasors ``e_j = exp(i eff_j)``:

- FourArm: a photon entering mode ``s`` leaves in mode ``o`` with amplitude
  ``u_s[o] = sum_j a_s[o, j] e_j`` (``e_0 = 1``, ``a_s[o, j] = Q2[o, j] Q1[j, s]`` from the two quarter
  unitaries). Outcome ``(k, m)`` has the coherent part ``|u2[k] u3[m] + u3[k] u2[m]|^2`` and the
  incoherent part ``|u2[k]|^2 |u3[m]|^2 + |u3[k]|^2 |u2[m]|^2`` (partial distinguishability), both
  halved on bunched events, weighted ``x`` and ``1 - x``; bunched events are detected with
  efficiency ``eta``. ``U`` is unitary (``u2``, ``u3`` are orthonormal columns), so the sum over the
  detected outcomes, which renormalises them, is ``1 - (1 - eta) (1 + x) sum_o |u2[o]|^2 |u3[o]|^2``
  and one outcome costs the eight amplitudes, not all ten outcomes.
- MZ: ``P(0) = (1 + V cos eff) / 2``, the ideal kernel with the mixed phase.

As in :class:`~interferometer_gym.likelihoods.ModelLikelihood`, ``prepare`` caches ``cos``/``sin``
of the mixed particle phases ``mixing @ phi`` and ``evaluate`` adds the mixed control
``mixing @ c + offsets`` by angle addition. This module takes arrays, not chips, so that
``devices`` can import it.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from .likelihoods import LikelihoodProxy, checked_probe, inverse_cdf, use_parallel
from .model_kernels import inverse_cdf_into, mz_parallel, mz_serial
from .physics import FOURARM_OUTCOME_PAIRS, as_settings

__all__ = ["FourArmChipLikelihood", "MZChipLikelihood"]

_PAIRS = np.array(FOURARM_OUTCOME_PAIRS, dtype=np.int64)


@numba.njit(cache=True)
def _mixed_phasors_into(particles, rows, mixing, cos_out, sin_out):  # pragma: no cover
    """``cos``/``sin`` of the mixed phases of ``rows``, phase-major: ``cos_out[b, i, m] = cos((mixing @ phi_bm)_i)``."""
    n_particles, k = particles.shape[1], particles.shape[2]
    for b in rows:
        for i in range(k):
            for m in range(n_particles):
                x = 0.0
                for j in range(k):
                    x += mixing[i, j] * particles[b, m, j]
                cos_out[b, i, m] = np.cos(x)
                sin_out[b, i, m] = np.sin(x)


@numba.njit(cache=True, inline="always")
def _coefficients(a, o):  # pragma: no cover
    """Row ``o`` of a complex ``(4, 4)`` amplitude table as a tuple of 8 floats (kept in registers)."""
    return (a[o, 0].real, a[o, 0].imag, a[o, 1].real, a[o, 1].imag,
            a[o, 2].real, a[o, 2].imag, a[o, 3].real, a[o, 3].imag)


@numba.njit(cache=True, inline="always")
def _amplitude(c, e1r, e1i, e2r, e2i, e3r, e3i):  # pragma: no cover
    """``c_0 + c_1 e_1 + c_2 e_2 + c_3 e_3`` in real arithmetic, ``c`` from :func:`_coefficients`."""
    re = c[0] + c[2] * e1r - c[3] * e1i + c[4] * e2r - c[5] * e2i + c[6] * e3r - c[7] * e3i
    im = c[1] + c[2] * e1i + c[3] * e1r + c[4] * e2i + c[5] * e2r + c[6] * e3i + c[7] * e3r
    return re, im


@numba.njit(cache=True)
def _fourarm_chip_row(cos_p, sin_p, shift, a2, a3, k, m, x, eta, out):  # pragma: no cover
    """Probability of outcome ``(k, m)`` at every particle of one row (see the module docstring).

    Three passes over the particles, each with its coefficients in registers so that it vectorises:
    the phasors, the bunched sum over the four outputs (the renormalisation), then the outcome.
    """
    n = out.shape[0]
    phasors = np.empty((6, n))  # re, im of e_1, e_2, e_3 (mixed particle phase + mixed control)
    for j in range(3):
        cs, sn = np.cos(shift[j]), np.sin(shift[j])
        for p in range(n):
            phasors[2 * j, p] = cos_p[j, p] * cs - sin_p[j, p] * sn
            phasors[2 * j + 1, p] = sin_p[j, p] * cs + cos_p[j, p] * sn
    e1r, e1i, e2r, e2i, e3r, e3i = phasors[0], phasors[1], phasors[2], phasors[3], phasors[4], phasors[5]
    bunched = np.zeros(n)
    for o in range(4):
        c2, c3 = _coefficients(a2, o), _coefficients(a3, o)
        for p in range(n):
            r2, i2 = _amplitude(c2, e1r[p], e1i[p], e2r[p], e2i[p], e3r[p], e3i[p])
            r3, i3 = _amplitude(c3, e1r[p], e1i[p], e2r[p], e2i[p], e3r[p], e3i[p])
            bunched[p] += (r2 * r2 + i2 * i2) * (r3 * r3 + i3 * i3)
    # sum over outcomes: 1 (U is unitary) less the undetected share of the bunched events
    loss = (1.0 - eta) * (1.0 + x)
    c2k, c3k, c2m, c3m = _coefficients(a2, k), _coefficients(a3, k), _coefficients(a2, m), _coefficients(a3, m)
    if k == m:
        for p in range(n):
            r2, i2 = _amplitude(c2k, e1r[p], e1i[p], e2r[p], e2i[p], e3r[p], e3i[p])
            r3, i3 = _amplitude(c3k, e1r[p], e1i[p], e2r[p], e2i[p], e3r[p], e3i[p])
            out[p] = eta * (1.0 + x) * (r2 * r2 + i2 * i2) * (r3 * r3 + i3 * i3) / (1.0 - loss * bunched[p])
        return
    for p in range(n):
        r2k, i2k = _amplitude(c2k, e1r[p], e1i[p], e2r[p], e2i[p], e3r[p], e3i[p])
        r3k, i3k = _amplitude(c3k, e1r[p], e1i[p], e2r[p], e2i[p], e3r[p], e3i[p])
        r2m, i2m = _amplitude(c2m, e1r[p], e1i[p], e2r[p], e2i[p], e3r[p], e3i[p])
        r3m, i3m = _amplitude(c3m, e1r[p], e1i[p], e2r[p], e2i[p], e3r[p], e3i[p])
        amp_r = r2k * r3m - i2k * i3m + r3k * r2m - i3k * i2m
        amp_i = r2k * i3m + i2k * r3m + r3k * i2m + i3k * r2m
        w2k, w3k = r2k * r2k + i2k * i2k, r3k * r3k + i3k * i3k
        w2m, w3m = r2m * r2m + i2m * i2m, r3m * r3m + i3m * i3m
        coherent = amp_r * amp_r + amp_i * amp_i
        out[p] = (x * coherent + (1.0 - x) * (w2k * w3m + w3k * w2m)) / (1.0 - loss * bunched[p])


@numba.njit(cache=True)
def _fourarm_chip_serial(cos_p, sin_p, shifts, outcomes, pairs, a2, a3, x, eta, out):  # pragma: no cover
    for b in range(out.shape[0]):
        d = outcomes[b]
        _fourarm_chip_row(cos_p[b], sin_p[b], shifts[b], a2, a3, pairs[d, 0], pairs[d, 1], x, eta, out[b])


@numba.njit(parallel=True, cache=True)
def _fourarm_chip_parallel(cos_p, sin_p, shifts, outcomes, pairs, a2, a3, x, eta, out):  # pragma: no cover
    for b in numba.prange(out.shape[0]):
        d = outcomes[b]
        _fourarm_chip_row(cos_p[b], sin_p[b], shifts[b], a2, a3, pairs[d, 0], pairs[d, 1], x, eta, out[b])


@numba.njit(cache=True)
def _fourarm_chip_probabilities(effective, pairs, a2, a3, x, eta, out):  # pragma: no cover
    """All ten outcome probabilities at each row of mixed phases ``effective`` (N, 3), renormalised by their sum."""
    u2r, u2i, u3r, u3i = np.empty(4), np.empty(4), np.empty(4), np.empty(4)
    for n in range(effective.shape[0]):
        e1r, e1i = np.cos(effective[n, 0]), np.sin(effective[n, 0])
        e2r, e2i = np.cos(effective[n, 1]), np.sin(effective[n, 1])
        e3r, e3i = np.cos(effective[n, 2]), np.sin(effective[n, 2])
        for o in range(4):
            u2r[o], u2i[o] = _amplitude(_coefficients(a2, o), e1r, e1i, e2r, e2i, e3r, e3i)
            u3r[o], u3i[o] = _amplitude(_coefficients(a3, o), e1r, e1i, e2r, e2i, e3r, e3i)
        total = 0.0
        for d in range(pairs.shape[0]):
            k, m = pairs[d, 0], pairs[d, 1]
            w2k, w3k = u2r[k] ** 2 + u2i[k] ** 2, u3r[k] ** 2 + u3i[k] ** 2
            if k == m:
                value = eta * (1.0 + x) * w2k * w3k
            else:
                amp_r = u2r[k] * u3r[m] - u2i[k] * u3i[m] + u3r[k] * u2r[m] - u3i[k] * u2i[m]
                amp_i = u2r[k] * u3i[m] + u2i[k] * u3r[m] + u3r[k] * u2i[m] + u3i[k] * u2r[m]
                w2m, w3m = u2r[m] ** 2 + u2i[m] ** 2, u3r[m] ** 2 + u3i[m] ** 2
                value = x * (amp_r ** 2 + amp_i ** 2) + (1.0 - x) * (w2k * w3m + w3k * w2m)
            out[n, d] = value
            total += value
        for d in range(pairs.shape[0]):
            out[n, d] /= total


@numba.njit(cache=True)
def _fourarm_chip_draw(effective, uniforms, pairs, a2, a3, x, eta, outcomes):  # pragma: no cover
    """:func:`_fourarm_chip_probabilities` at each row of mixed phases, then the inverse CDF with ``uniforms``."""
    probs = np.empty((effective.shape[0], pairs.shape[0]))
    _fourarm_chip_probabilities(effective, pairs, a2, a3, x, eta, probs)
    inverse_cdf_into(probs, uniforms, outcomes)


class _MixedPhaseLikelihood(LikelihoodProxy):
    """Shared part of the chip likelihoods: mixed phases ``mixing @ theta + offsets`` and the proxy hooks."""

    def __init__(self, mixing: np.ndarray, offsets: np.ndarray, n_outcomes: int):
        self.mixing = np.ascontiguousarray(mixing, dtype=float)
        self.offsets = np.ascontiguousarray(offsets, dtype=float)
        self.n_phases, self.n_outcomes = self.offsets.size, int(n_outcomes)

    def effective_phases(self, theta: np.ndarray) -> np.ndarray:
        """``mixing @ theta + offsets`` for settings of shape ``(..., k)``."""
        return as_settings(theta, self.n_phases) @ self.mixing.T + self.offsets

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        """All outcome probabilities, shape ``(..., n_outcomes)``."""
        raise NotImplementedError

    def draw(self, theta: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """Outcomes by inverse CDF at unchecked settings ``theta`` ``(B, k)``, row ``b`` with ``uniforms[b]``
        (the chip's draw, as ``ModelLikelihood.draw`` is the ideal device's)."""
        return inverse_cdf(self.probabilities(theta), uniforms)

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        probs = self.probabilities(theta)
        idx = np.broadcast_to(np.asarray(outcomes, dtype=np.int64)[:, None, None], (*probs.shape[:-1], 1))
        return np.take_along_axis(probs, idx, axis=-1)[..., 0]

    def prepare(self, particles: np.ndarray) -> Any:
        particles = np.ascontiguousarray(particles, dtype=float)
        n_envs, n_particles, k = particles.shape
        cos_p, sin_p = np.empty((n_envs, k, n_particles)), np.empty((n_envs, k, n_particles))
        _mixed_phasors_into(particles, np.arange(n_envs), self.mixing, cos_p, sin_p)
        return cos_p, sin_p

    def prepare_rows(self, prepared: Any, particles: np.ndarray, rows: np.ndarray) -> Any:
        _mixed_phasors_into(np.ascontiguousarray(particles, dtype=float), np.asarray(rows, dtype=np.int64),
                            self.mixing, *prepared)
        return prepared

    def evaluate(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        cos_p = prepared[0]
        controls, outcomes = checked_probe(self, controls, outcomes, cos_p.shape[0])
        return self.evaluate_into(prepared, controls, outcomes, np.empty((cos_p.shape[0], cos_p.shape[2])))

    def evaluate_into(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray, out: np.ndarray) -> np.ndarray:
        cos_p, sin_p = prepared
        shifts = np.ascontiguousarray(controls @ self.mixing.T + self.offsets)
        self._kernel(cos_p, sin_p, shifts, outcomes, out, use_parallel(out.size))
        return out

    def _kernel(self, cos_p: np.ndarray, sin_p: np.ndarray, shifts: np.ndarray, outcomes: np.ndarray,
                out: np.ndarray, parallel: bool) -> None:
        raise NotImplementedError


class FourArmChipLikelihood(_MixedPhaseLikelihood):
    """The exact likelihood of an imperfect four-arm chip (see the module docstring).

    Args:
        crosstalk: ``(3, 3)`` heater mixing; ``arm_offsets``: ``(3,)`` static arm phases.
        first, second: the two ``4 x 4`` quarter unitaries.
        indistinguishability: ``x``; bunched_efficiency: ``eta``.
    """

    def __init__(self, crosstalk: np.ndarray, arm_offsets: np.ndarray, first: np.ndarray, second: np.ndarray,
                 indistinguishability: float, bunched_efficiency: float):
        super().__init__(crosstalk, arm_offsets, len(FOURARM_OUTCOME_PAIRS))
        first, second = np.asarray(first, complex), np.asarray(second, complex)
        # a_s[o, j] = Q2[o, j] Q1[j, s]: photon in mode s, arm j, output o
        self.amplitudes_in_2 = np.ascontiguousarray(second * first[:, 2])
        self.amplitudes_in_3 = np.ascontiguousarray(second * first[:, 3])
        self.indistinguishability = float(indistinguishability)
        self.bunched_efficiency = float(bunched_efficiency)

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        effective = self.effective_phases(theta)
        flat = np.ascontiguousarray(effective.reshape(-1, 3))
        out = np.empty((flat.shape[0], self.n_outcomes))
        _fourarm_chip_probabilities(flat, _PAIRS, self.amplitudes_in_2, self.amplitudes_in_3,
                                    self.indistinguishability, self.bunched_efficiency, out)
        return out.reshape((*effective.shape[:-1], self.n_outcomes))

    def draw(self, theta: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        outcomes = np.empty(theta.shape[0], dtype=np.int64)
        _fourarm_chip_draw(np.ascontiguousarray(theta @ self.mixing.T + self.offsets), uniforms, _PAIRS,
                           self.amplitudes_in_2, self.amplitudes_in_3, self.indistinguishability,
                           self.bunched_efficiency, outcomes)
        return outcomes

    def _kernel(self, cos_p, sin_p, shifts, outcomes, out, parallel):
        kernel = _fourarm_chip_parallel if parallel else _fourarm_chip_serial
        kernel(cos_p, sin_p, shifts, outcomes, _PAIRS, self.amplitudes_in_2, self.amplitudes_in_3,
               self.indistinguishability, self.bunched_efficiency, out)


class MZChipLikelihood(_MixedPhaseLikelihood):
    """The exact likelihood of an imperfect MZ chip: ``P(0) = (1 + V cos(gain theta + offset)) / 2``."""

    def __init__(self, visibility: float, control_gain: float, phase_offset: float):
        super().__init__(np.array([[control_gain]]), np.array([phase_offset]), 2)
        self.visibility = float(visibility)

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        p0 = 0.5 * (1.0 + self.visibility * np.cos(self.effective_phases(theta)[..., 0]))
        return np.stack([p0, 1.0 - p0], axis=-1)

    def _kernel(self, cos_p, sin_p, shifts, outcomes, out, parallel):
        kernel = mz_parallel if parallel else mz_serial
        kernel(cos_p, sin_p, shifts, outcomes, self.visibility, out)
