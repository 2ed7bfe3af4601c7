"""The batched estimation loop shared by the single envs (B = 1) and the native vector env.

Keeping one implementation is what makes ``vector == single`` hold bit for bit: every row draws
from its own generator in the same order (reset: truth, then particles; step: outcome, then any
resampling), and every kernel treats rows independently.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..beliefs import ParticleFilter, uniform_particles
from ..variant import Variant

__all__ = ["EstimationEngine", "observation_bounds"]


def observation_bounds(variant: Variant) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the observation ``[estimate (k), probes used / n_probes, upper-triangle covariance]``.

    The posterior lives in the box, so each variance is at most ``width_i^2 / 4`` and each covariance
    at most ``width_i width_j / 4`` in magnitude.
    """
    fam = variant.family
    width = fam.high - fam.low
    iu = np.triu_indices(fam.n_phases)
    cov_max = (np.outer(width, width) / 4.0)[iu]
    cov_low = np.where(iu[0] == iu[1], 0.0, -cov_max)
    low = np.concatenate([fam.low, [0.0], cov_low])
    high = np.concatenate([fam.high, [1.0], cov_max])
    return low.astype(np.float32), high.astype(np.float32)


class EstimationEngine:
    """``B`` estimation episodes stepped together: device, particle filter, reward, observations."""

    def __init__(self, variant: Variant, n_envs: int, n_probes: int):
        if not isinstance(n_probes, (int, np.integer)) or n_probes < 1:
            raise ValueError(f"n_probes must be an integer >= 1, got {n_probes!r}")
        self.variant = variant
        fam = variant.family
        self.n_envs, self.n_probes, self.n_phases = int(n_envs), int(n_probes), fam.n_phases
        self.belief = ParticleFilter(
            variant.proxy, fam.low, fam.high, n_envs, variant.n_particles, resample=variant.resample
        )
        self.true_phase = np.zeros((n_envs, fam.n_phases))
        self.probes_used = np.zeros(n_envs, dtype=np.int64)
        self.last_outcome = np.full(n_envs, -1, dtype=np.int64)
        self.last_fallback = np.zeros(n_envs, dtype=bool)
        self.control = np.zeros((n_envs, fam.n_phases))
        self._iu = np.triu_indices(fam.n_phases)
        self._obs_low, self._obs_high = observation_bounds(variant)
        self._obs = np.zeros((self.n_envs, self._obs_low.size))
        self._action_shape = (self.n_envs, fam.n_phases)
        self._control_low = fam.control_low
        self._control_half_range = 0.5 * (fam.control_high - fam.control_low)
        self._all_active = np.ones(self.n_envs, dtype=bool)

    # -- inputs -----------------------------------------------------------------------------------
    def check_true_phase(self, true_phase: Any) -> np.ndarray:
        fam = self.variant.family
        arr = np.asarray(true_phase, dtype=float)
        if arr.ndim == 0 and fam.n_phases == 1:
            arr = arr.reshape(1)
        if arr.shape != (fam.n_phases,):
            raise ValueError(f"true_phase must have shape ({fam.n_phases},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"true_phase must be finite, got {arr}")
        if np.any(arr < fam.low) or np.any(arr > fam.high):
            raise ValueError(f"true_phase {arr} lies outside the estimation box [{fam.low}, {fam.high}]")
        return arr

    def controls_from_actions(self, actions: Any) -> np.ndarray:
        """Map actions (shape ``(B, k)``, in ``[-1, 1]``) affinely onto the control range; raise on bad input."""
        arr = np.asarray(actions, dtype=float)
        if arr.shape != self._action_shape:
            raise ValueError(f"actions must have shape {self._action_shape}, got {arr.shape}")
        # one comparison on the hot path: NaN fails it too, then the message says which problem
        if not (np.abs(arr) <= 1.0).all():
            if not np.isfinite(arr).all():
                raise ValueError(f"action contains NaN or infinite values: {actions}")
            raise ValueError(f"action must lie in [-1, 1] (the action space), got {actions}")
        return self._control_low + (arr + 1.0) * self._control_half_range

    # -- episode ----------------------------------------------------------------------------------
    def reset_rows(
        self, rows: Sequence[int], rngs: Sequence[np.random.Generator], true_phases: Sequence[Any | None]
    ) -> None:
        """Start new episodes in ``rows``; row ``b`` draws with ``rngs[b]``; a ``None`` truth is drawn from the prior."""
        fam, var = self.variant.family, self.variant
        rows = list(rows)
        particles = np.empty((len(rows), var.n_particles, fam.n_phases))
        for i, (b, truth) in enumerate(zip(rows, true_phases)):
            rng = rngs[b]
            if truth is None:
                self.true_phase[b] = uniform_particles(rng, fam.low, fam.high, 1)[0]
            else:
                self.true_phase[b] = self.check_true_phase(truth)
            if var.fixed_particles is None:
                particles[i] = uniform_particles(rng, fam.low, fam.high, var.n_particles)
            else:
                particles[i] = var.fixed_particles
        self.belief.reset(rows, particles)
        self.probes_used[rows] = 0
        self.last_outcome[rows] = -1
        self.last_fallback[rows] = False
        self.control[rows] = 0.0

    def step(
        self,
        actions: Any,
        rngs: Sequence[np.random.Generator],
        active: np.ndarray | None = None,
        validated: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Send one probe per active row (all rows by default). Returns ``(rewards, terminated)``.

        ``validated=True`` means ``actions`` are already controls from :meth:`controls_from_actions`.
        Inactive rows draw nothing, keep their belief and get reward 0.
        """
        controls = actions if validated else self.controls_from_actions(actions)
        if active is None:  # every row: slices instead of index arrays (cheaper for a single env)
            active, rows, row_rngs = self._all_active, slice(None), rngs
        else:
            active = np.asarray(active, dtype=bool)
            rows = np.flatnonzero(active)
            row_rngs = [rngs[b] for b in rows]
        if self.probes_used[rows].max(initial=0) >= self.n_probes:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        outcomes = np.zeros(self.n_envs, dtype=np.int64)
        if len(row_rngs):
            outcomes[rows] = self.variant.device.sample(self.true_phase[rows] + controls[rows], row_rngs)
        belief = self.belief
        trace_before = belief.covariance.trace(axis1=1, axis2=2)
        fallback = belief.update(controls, outcomes, rngs, active=active)
        rewards = np.where(active, trace_before - belief.covariance.trace(axis1=1, axis2=2), 0.0)
        self.probes_used[rows] += 1
        self.last_outcome[rows] = outcomes[rows]
        self.last_fallback[rows] = fallback[rows]
        self.control[rows] = controls[rows]
        return rewards, active & (self.probes_used >= self.n_probes)

    # -- outputs ----------------------------------------------------------------------------------
    def observations(self) -> np.ndarray:
        """``[estimate (k), probes used / n_probes (1), covariance upper triangle]`` per row, float32."""
        k, obs = self.n_phases, self._obs
        obs[:, :k] = self.belief.mean
        np.divide(self.probes_used, self.n_probes, out=obs[:, k])
        obs[:, k + 1:] = self.belief.covariance[:, self._iu[0], self._iu[1]]
        # float32 rounding may step a hair over a bound that the float64 value respects.
        out = obs.astype(np.float32)
        np.maximum(out, self._obs_low, out=out)
        return np.minimum(out, self._obs_high, out=out)

    def qloss(self) -> np.ndarray:
        """Quadratic loss ``sum_i (estimate_i - true_i)^2`` per row."""
        return np.sum((self.belief.mean - self.true_phase) ** 2, axis=1)

    def row_info(self, b: int) -> dict[str, Any]:
        return {
            "true_phase": self.true_phase[b].copy(),
            "estimate": self.belief.mean[b].copy(),
            "qloss": float(((self.belief.mean[b] - self.true_phase[b]) ** 2).sum()),
            "outcome": int(self.last_outcome[b]),
            "probes_used": int(self.probes_used[b]),
            "control": self.control[b].copy(),
            "belief_fallback": bool(self.last_fallback[b]),
        }

    def batch_info(self) -> dict[str, np.ndarray]:
        return {
            "true_phase": self.true_phase.copy(),
            "estimate": self.belief.mean.copy(),
            "qloss": self.qloss(),
            "outcome": self.last_outcome.copy(),
            "probes_used": self.probes_used.copy(),
            "control": self.control.copy(),
            "belief_fallback": self.last_fallback.copy(),
        }
