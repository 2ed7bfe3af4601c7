"""Likelihood proxies: the one seam between beliefs and everything that knows ``P(d | theta)``.

A proxy is a batched function ``(theta of shape (B, M, k), outcomes of shape (B,)) -> (B, M)``
returning values proportional to ``P(d_b | theta_bm)`` (DESIGN.md §2). Beliefs call it through two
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

from .physics import FourArmInterferometer, InterferometerModel, MachZehnder, as_settings

__all__ = ["LikelihoodProxy", "ModelLikelihood", "checked_probe"]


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
            for whole, new in zip(prepared, part):
                whole[rows] = new
        else:
            prepared[rows] = part
        return prepared

    def evaluate(self, prepared: Any, controls: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        """Likelihood of ``outcomes`` (B,) at ``theta = particles + controls[:, None, :]``."""
        return self(prepared + controls[:, None, :], outcomes)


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
    """``controls`` (B, k) float and ``outcomes`` (B,) int64, contiguous, for a compiled ``evaluate``; else ``ValueError``.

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
        r1, i1 = np.cos(theta[n, 0]), np.sin(theta[n, 0])
        r2, i2 = np.cos(theta[n, 1]), np.sin(theta[n, 1])
        r3, i3 = np.cos(theta[n, 2]), np.sin(theta[n, 2])
        # the ten products e_j e_j' in FOURARM_PHASOR_PAIRS order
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
        for d in range(n_outcomes):
            re, im = 0.0, 0.0
            for p in range(10):
                re += coef_re[d, p] * pr[p] - coef_im[d, p] * pi[p]
                im += coef_re[d, p] * pi[p] + coef_im[d, p] * pr[p]
            out[n, d] = re * re + im * im


# Each kernel comes as a serial and a threaded loop over rows around the same row function.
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
        """All outcome probabilities of the model, shape ``(..., n_outcomes)``.

        The four-arm model uses a compiled kernel (equal to the NumPy model to rounding, and several
        times cheaper per call, which is what sampling one outcome per env step needs).
        """
        if type(self.model) is not FourArmInterferometer:
            return self.model.probabilities(theta)
        theta = as_settings(theta, 3)
        flat = np.ascontiguousarray(theta.reshape(-1, 3))
        out = np.empty((flat.shape[0], self.n_outcomes))
        _fourarm_probabilities(flat, self._coef_re, self._coef_im, out)
        return out.reshape(theta.shape[:-1] + (self.n_outcomes,))

    def fisher_information(self, theta: np.ndarray) -> np.ndarray:
        """Classical Fisher information of the model at ``theta``, shape ``(..., k, k)``."""
        return self.model.fisher_information(theta)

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
        cos_p, sin_p = prepared
        out = np.empty((cos_p.shape[0], cos_p.shape[2]))
        controls, outcomes = checked_probe(self, controls, outcomes, out.shape[0])
        parallel = use_parallel(out.size)
        if isinstance(self.model, FourArmInterferometer):
            kernel = _fourarm_parallel if parallel else _fourarm_serial
            kernel(cos_p, sin_p, controls, outcomes, self._coef_re, self._coef_im, out)
        else:
            kernel = _mz_parallel if parallel else _mz_serial
            kernel(cos_p, sin_p, controls, outcomes, self.model.visibility, out)
        return out

    def __repr__(self) -> str:
        return f"ModelLikelihood({self.model!r})"
