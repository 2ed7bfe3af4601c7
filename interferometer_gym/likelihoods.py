"""Likelihood proxies: the one seam between beliefs and everything that knows ``P(d | theta)``.

A proxy is a batched function ``(theta of shape (B, M, k), outcomes of shape (B,)) -> (B, M)``
returning values proportional to ``P(d_b | theta_bm)`` (DESIGN.md §2). Beliefs call it through two
hooks so that a proxy can cache per-particle work while particles stay put:

- ``prepare(particles)`` once per particle move (reset, resampling),
- ``evaluate(prepared, controls, outcomes)`` once per probe, with ``theta = particles + controls``.

The defaults route both through ``__call__``; :class:`ModelLikelihood` overrides them with compiled
kernels that cache the particle phasors ``exp(i phi)`` and apply the control by angle addition, so a
probe costs no trigonometric function per particle.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from .physics import FourArmInterferometer, InterferometerModel, MachZehnder

__all__ = ["LikelihoodProxy", "ModelLikelihood"]


class LikelihoodProxy:
    """Base class of every update variant: a batched ``P(d | theta)`` up to a factor per row."""

    n_phases: int
    n_outcomes: int

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """Values proportional to ``P(outcomes[b] | theta[b, m])``, shape ``(B, M)``."""
        raise NotImplementedError

    def prepare(self, particles: np.ndarray) -> Any:
        """Per-particle precomputation for :meth:`evaluate`; particles have shape ``(B, M, k)``."""
        return particles

    def evaluate(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """Likelihood of ``outcomes`` (B,) at ``theta = particles + controls[:, None, :]``."""
        return self(prepared + controls[:, None, :], outcomes)


@numba.njit(parallel=True, cache=True)
def _fourarm_likelihood(cos_p, sin_p, controls, outcomes, coef_re, coef_im, out):  # pragma: no cover
    n_envs, n_particles = out.shape
    for b in numba.prange(n_envs):
        d = outcomes[b]
        cc1, sc1 = np.cos(controls[b, 0]), np.sin(controls[b, 0])
        cc2, sc2 = np.cos(controls[b, 1]), np.sin(controls[b, 1])
        cc3, sc3 = np.cos(controls[b, 2]), np.sin(controls[b, 2])
        c = coef_re[d]
        s = coef_im[d]
        for m in range(n_particles):
            # e_j = exp(i (phi_j + c_j)) by angle addition
            r1 = cos_p[b, m, 0] * cc1 - sin_p[b, m, 0] * sc1
            i1 = sin_p[b, m, 0] * cc1 + cos_p[b, m, 0] * sc1
            r2 = cos_p[b, m, 1] * cc2 - sin_p[b, m, 1] * sc2
            i2 = sin_p[b, m, 1] * cc2 + cos_p[b, m, 1] * sc2
            r3 = cos_p[b, m, 2] * cc3 - sin_p[b, m, 2] * sc3
            i3 = sin_p[b, m, 2] * cc3 + cos_p[b, m, 2] * sc3
            # the ten products e_j e_j' in FOURARM_PHASOR_PAIRS order
            r11, i11 = r1 * r1 - i1 * i1, 2.0 * r1 * i1
            r12, i12 = r1 * r2 - i1 * i2, r1 * i2 + i1 * r2
            r13, i13 = r1 * r3 - i1 * i3, r1 * i3 + i1 * r3
            r22, i22 = r2 * r2 - i2 * i2, 2.0 * r2 * i2
            r23, i23 = r2 * r3 - i2 * i3, r2 * i3 + i2 * r3
            r33, i33 = r3 * r3 - i3 * i3, 2.0 * r3 * i3
            re = (
                c[0]
                + c[1] * r1 - s[1] * i1
                + c[2] * r2 - s[2] * i2
                + c[3] * r3 - s[3] * i3
                + c[4] * r11 - s[4] * i11
                + c[5] * r12 - s[5] * i12
                + c[6] * r13 - s[6] * i13
                + c[7] * r22 - s[7] * i22
                + c[8] * r23 - s[8] * i23
                + c[9] * r33 - s[9] * i33
            )
            im = (
                s[0]
                + c[1] * i1 + s[1] * r1
                + c[2] * i2 + s[2] * r2
                + c[3] * i3 + s[3] * r3
                + c[4] * i11 + s[4] * r11
                + c[5] * i12 + s[5] * r12
                + c[6] * i13 + s[6] * r13
                + c[7] * i22 + s[7] * r22
                + c[8] * i23 + s[8] * r23
                + c[9] * i33 + s[9] * r33
            )
            out[b, m] = re * re + im * im


@numba.njit(parallel=True, cache=True)
def _mz_likelihood(cos_p, sin_p, controls, outcomes, visibility, out):  # pragma: no cover
    n_envs, n_particles = out.shape
    for b in numba.prange(n_envs):
        cc, sc = np.cos(controls[b, 0]), np.sin(controls[b, 0])
        sign = 1.0 if outcomes[b] == 0 else -1.0
        for m in range(n_particles):
            cos_theta = cos_p[b, m, 0] * cc - sin_p[b, m, 0] * sc
            out[b, m] = 0.5 * (1.0 + sign * visibility * cos_theta)


class ModelLikelihood(LikelihoodProxy):
    """The exact likelihood of a physical model (the ``update="likelihood"`` variant).

    ``__call__`` evaluates the NumPy model; ``prepare``/``evaluate`` use compiled kernels for the
    ideal Mach-Zehnder and four-arm models (cached particle phasors, control by angle addition)
    and fall back to ``__call__`` for any other model.
    """

    def __init__(self, model: InterferometerModel):
        self.model = model
        self.n_phases = model.n_phases
        self.n_outcomes = model.n_outcomes
        if isinstance(model, FourArmInterferometer):
            coef = model.amplitude_coefficients
            self._coef_re = np.ascontiguousarray(coef.real)
            self._coef_im = np.ascontiguousarray(coef.imag)

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        return self.model.likelihood(theta, np.asarray(outcomes)[:, None])

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        """All outcome probabilities of the model, shape ``(..., n_outcomes)``."""
        return self.model.probabilities(theta)

    def fisher_information(self, theta: np.ndarray) -> np.ndarray:
        """Classical Fisher information of the model at ``theta``, shape ``(..., k, k)``."""
        return self.model.fisher_information(theta)

    @property
    def compiled(self) -> bool:
        return isinstance(self.model, (FourArmInterferometer, MachZehnder))

    def prepare(self, particles: np.ndarray) -> Any:
        if not self.compiled:
            return particles
        return np.ascontiguousarray(np.cos(particles)), np.ascontiguousarray(np.sin(particles))

    def evaluate(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        if not self.compiled:
            return super().evaluate(prepared, controls, outcomes)
        cos_p, sin_p = prepared
        out = np.empty(cos_p.shape[:2])
        controls = np.ascontiguousarray(controls, dtype=float)
        outcomes = np.ascontiguousarray(outcomes, dtype=np.int64)
        if isinstance(self.model, FourArmInterferometer):
            _fourarm_likelihood(cos_p, sin_p, controls, outcomes, self._coef_re, self._coef_im, out)
        else:
            _mz_likelihood(cos_p, sin_p, controls, outcomes, self.model.visibility, out)
        return out

    def __repr__(self) -> str:
        return f"ModelLikelihood({self.model!r})"
