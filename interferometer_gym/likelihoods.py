"""Likelihood proxies: the one seam between beliefs and everything that knows ``P(d | theta)``.

A proxy is a batched function ``(theta of shape (B, M, k), outcomes of shape (B,)) -> (B, M)``
returning values proportional to ``P(d_b | theta_bm)`` (docs/design.md §5). Beliefs call it through two
hooks so that a proxy can cache per-particle work while particles stay put:

- ``prepare(particles)`` once per particle move (reset, resampling), or ``prepare_rows`` for the
  rows that moved,
- ``evaluate(prepared, controls, outcomes)`` once per probe, with ``theta = particles + controls``.

The defaults route both through ``__call__``; :class:`ModelLikelihood` overrides them with compiled
kernels (:mod:`interferometer_gym.model_kernels`) that cache the particle phasors ``exp(i phi)`` and apply
the control by angle addition, so a probe costs no trigonometric function per particle.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from typing import Any

import numba
import numpy as np

from . import physics
from .model_kernels import (
    fourarm_candidates_parallel,
    fourarm_candidates_serial,
    fourarm_draw,
    fourarm_fisher,
    fourarm_parallel,
    fourarm_phasor_features,
    fourarm_probabilities,
    fourarm_serial,
    inverse_cdf_into,
    mz_candidates_parallel,
    mz_candidates_serial,
    mz_parallel,
    mz_serial,
    phasors_into,
)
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


def row_uniforms(rngs: Any) -> np.ndarray:
    """One uniform number per row, row ``b`` from its own generator ``rngs[b]`` (the outcome draw of a step)."""
    return np.array([rng.random() for rng in rngs])


def inverse_cdf(probs: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
    """Outcome ``b``: inverse-CDF sampling of the probabilities ``probs[b]`` (``(B, D)``) with ``uniforms[b]``."""
    outcomes = np.empty(len(uniforms), dtype=np.int64)
    inverse_cdf_into(np.ascontiguousarray(probs, dtype=float), uniforms, outcomes)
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
        fourarm_probabilities(flat, self._coef_re, self._coef_im, out)
        return out.reshape((*theta.shape[:-1], self.n_outcomes))

    def draw(self, theta: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """Outcomes by inverse CDF (:func:`inverse_cdf`) at unchecked settings ``theta`` ``(B, k)`` (float64),
        row ``b`` with ``uniforms[b]``: the ideal device's draw, one compiled call for the four-arm model."""
        if type(self.model) is MachZehnder:
            return inverse_cdf(self.model.probabilities(theta), uniforms)
        if type(self.model) is not FourArmInterferometer:
            return inverse_cdf(self._model_probabilities(theta), uniforms)
        outcomes = np.empty(theta.shape[0], dtype=np.int64)
        fourarm_draw(np.ascontiguousarray(theta), uniforms, self._coef_re, self._coef_im, outcomes)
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
        fourarm_fisher(flat, self._fisher_re, self._fisher_im, FISHER_EPS, out)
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
        phasors_into(particles, np.arange(n_envs), cos_p, sin_p)
        return cos_p, sin_p

    def prepare_rows(self, prepared: Any, particles: np.ndarray, rows: np.ndarray) -> Any:
        if not self.compiled:
            return super().prepare_rows(prepared, particles, rows)
        phasors_into(np.ascontiguousarray(particles, dtype=float), np.asarray(rows, dtype=np.int64), *prepared)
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
            kernel = fourarm_parallel if parallel else fourarm_serial
            kernel(cos_p, sin_p, controls, outcomes, self._coef_re, self._coef_im, out)
        else:
            kernel = mz_parallel if parallel else mz_serial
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
            kernel = fourarm_candidates_parallel if parallel else fourarm_candidates_serial
            kernel(particles, controls, self._coef_re, self._coef_im, out)
        else:
            kernel = mz_candidates_parallel if parallel else mz_candidates_serial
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
        fourarm_phasor_features(particles, features)
        at_controls = np.empty((controls.shape[0], 10, controls.shape[1]), dtype=complex)
        fourarm_phasor_features(controls, at_controls)
        gains = self.model.amplitude_coefficients * np.swapaxes(at_controls, 1, 2)[:, :, None, :]  # (B, K, D, P)
        return features, gains

    def __repr__(self) -> str:
        return f"ModelLikelihood({self.model!r})"
