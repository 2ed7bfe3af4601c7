"""The batched loop of the resource envs (docs/design.md §17): ``B`` episodes that each spend a budget of resource.

It has :class:`~.engine.EstimationEngine`'s interface, so the single and vector envs share the Gymnasium loops of
``envs/base.py`` (``_SingleLoop``, ``_VectorLoop``): reset draws the truth with the row's generator, a step draws
one uniform per active row for the outcome (then, with ``drift``, one normal for the truth's walk), and every row is
independent, so ``vector == single`` holds bit for bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..circular import TWO_PI, angle, wrap, wrapped_squared_error
from ..drift import drift_std, walk
from ..resource_families import checked_fringe, fisher_rate, heisenberg_limit, is_shipped, standard_quantum_limit
from ..resource_posterior import FourierPosterior, GridPosterior
from ..validation import check_array
from .engine import MAX_MEMORY_BYTES, _in_action_box, box_text
from .resource_config import ResourceConfig

__all__ = ["LADDER_LENGTH", "SPREAD_FLOOR", "ResourceEngine", "default_grid_points", "resource_observation_bounds"]

#: The log-spread reward and observation floor a spread at this value (a posterior collapsed to a point).
SPREAD_FLOOR = 1e-12
#: The most multipliers on the observation's ladder of moments (powers of two).
LADDER_LENGTH = 12


def default_grid_points(t_max: float, low: float, high: float) -> int:
    """The smallest power of two with at least 8 points per fringe period ``2 pi / t_max`` over the box, >= 1024."""
    needed = 8.0 * t_max * (high - low) / TWO_PI
    return int(max(1024, 2 ** int(np.ceil(np.log2(max(needed, 1.0))))))


def _ladder(r_min: float, r_max: float, integer: bool) -> np.ndarray:
    """The observation's multipliers, ascending, at most :data:`LADDER_LENGTH` (the largest): the powers of two from 1
    to ``r_max`` for whole multipliers, else ``r_max / 2^l`` down to ``r_min``."""
    if integer:
        values = [2.0**j for j in range(64) if 2.0**j <= r_max][-LADDER_LENGTH:]
        return np.array(values)
    values = [r_max / 2.0**j for j in range(LADDER_LENGTH) if r_max / 2.0**j >= r_min]
    return np.array(values[::-1])


def resource_observation_bounds(config: ResourceConfig) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of a resource env's observation (see the env cards): fractions in ``[0, 1]``, a scaled mean in
    ``[-1, 1]``, a log spread, then the moments: real and imaginary parts in ``[-1, 1]`` (``"moments"``), or scaled
    log circular variances in ``[-1, 0]`` and the cosines and sines of relative phases (``"log"``)."""
    model = config.resource_model
    n_moments = _ladder(model.r_min, model.r_max, model.integer).size
    if config.observation == "log":  # log circular variances, cosines, sines
        moments_low = np.full(3 * n_moments, -1.0)
        moments_high = np.concatenate([np.zeros(n_moments), np.ones(2 * n_moments)])
    else:  # real and imaginary parts
        moments_low, moments_high = np.full(2 * n_moments, -1.0), np.ones(2 * n_moments)
    if model.circular:
        low, high = np.concatenate([[0.0, 0.0], moments_low]), np.concatenate([[1.0, 1.0], moments_high])
    else:
        low = np.concatenate([[0.0, 0.0, -1.0, 0.5 * np.log(SPREAD_FLOOR)], moments_low])
        high = np.concatenate([[1.0, 1.0, 1.0, np.log(0.5)], moments_high])
    return low.astype(np.float32), high.astype(np.float32)


class ResourceEngine:
    """``B`` episodes of a resource family stepped together: truth, outcome, exact posterior, budget, reward.

    A control is ``(r, c)``: the multiplier ``r`` (passes ``k`` or evolution time ``t``) and the control phase ``c``.
    Everything about the family is read from its model (``config.resource_model``, a shipped family's or a user's):
    the prior box or circle, whether the multiplier is whole, its range, the fringe.
    """

    def __init__(self, config: ResourceConfig, n_envs: int, max_memory_bytes: int = MAX_MEMORY_BYTES):
        self.config, self.n_envs, self.n_phases = config, int(n_envs), 1
        model = self.model = config.resource_model
        # a step saves the state only for a user model, whose fringe may raise mid-step: the package's own code raises
        # nothing once the inputs are checked (docs/design.md §6.5)
        self.snapshot_steps = not is_shipped(model)
        self.low, self.high = float(model.low), float(model.high)
        self.width = self.high - self.low
        self.circular, self.integer = bool(model.circular), bool(model.integer)
        self.budget = float(config.budget)
        self.overhead = float(config.overhead or 0.0)
        self.counts_shots = config.resource == "shots"
        self.relative = config.action == "relative"
        self.log_layout = config.observation == "log"
        self.r_min, self.r_max = float(model.r_min), float(model.r_max)
        self.ladder = _ladder(self.r_min, self.r_max, self.integer)
        if self.circular:
            size = self.n_envs * (int(self.budget) + 1) * 16
            what = f"budget={int(self.budget)}"
        else:
            n_grid = config.n_grid or default_grid_points(self.r_max, self.low, self.high)
            size = self.n_envs * n_grid * 8
            what = f"n_grid={n_grid}"
        if size > max_memory_bytes:
            raise ValueError(f"{what} x num_envs={self.n_envs} needs about {size} bytes, more than "
                             f"max_memory_bytes={max_memory_bytes}; use a smaller budget, grid or fewer envs")
        #: The walk of the truth and the filter's per unit resource, shape ``(1,)``, or None where nothing moves.
        self.truth_drift, self.filter_drift = drift_std(config.drift, config.filter_drift, 1)
        self._box = np.array([self.low]), np.array([self.high])
        self.posterior = (FourierPosterior(self.n_envs, int(self.budget), self.low) if self.circular
                          else GridPosterior(self.n_envs, n_grid, self.low, self.high))
        self.true_phase = np.zeros((self.n_envs, 1))
        self.resource_used = np.zeros(self.n_envs)
        self.resource_left = np.full(self.n_envs, self.budget)
        self.probes_used = np.zeros(self.n_envs, dtype=np.int64)
        self.last_outcome = np.full(self.n_envs, -1, dtype=np.int64)
        self.multiplier = np.zeros(self.n_envs)
        self.control = np.zeros(self.n_envs)
        self.capped = np.zeros(self.n_envs, dtype=bool)
        self.log_evidence = np.zeros(self.n_envs)
        self._measure = np.zeros(self.n_envs)
        self._all_active = np.ones(self.n_envs, dtype=bool)
        self._obs_low, self._obs_high = resource_observation_bounds(config)
        self._saved: tuple[Any, ...] | None = None

    def fringe(self, multiplier: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's fringe ``(a, b)`` at the multipliers ``multiplier`` (shape ``(n,)``), checked for a user model
        (:func:`~interferometer_gym.resource_families.checked_fringe`): what the step and the agents read."""
        return checked_fringe(self.model, multiplier)

    # -- limits -----------------------------------------------------------------------------------------------------
    def cost(self, multiplier: Any) -> np.ndarray:
        """The resource one probe at ``multiplier`` spends: its passes, its time plus the overhead, or one shot."""
        multiplier = np.asarray(multiplier, dtype=np.float64)
        return np.ones_like(multiplier) if self.counts_shots else multiplier + self.overhead

    def limits(self, total: Any) -> dict[str, np.ndarray]:
        """The RMSE limits after spending ``total``: ``"heisenberg"`` (``pi / total``, lossless; for a shot budget
        the total evolution time ``total t_max`` stands for it), ``"sql"`` (``1 / sqrt(total)``; likewise) and
        ``"fisher_rate"`` (``1 / sqrt(total rate)``, the asymptotic Cramer-Rao bound of the best repeated probe,
        :func:`~interferometer_gym.resource_families.fisher_rate`, which holds with loss and dephasing)."""
        total = np.asarray(total, dtype=np.float64)
        rate, _ = fisher_rate(self.model, self.cost, self.r_min, self.r_max, self.integer)
        time = total * self.r_max if self.counts_shots else total
        return {"heisenberg": heisenberg_limit(time), "sql": standard_quantum_limit(time),
                "fisher_rate": 1.0 / np.sqrt(total * rate)}

    # -- inputs -----------------------------------------------------------------------------------------------------
    def check_true_phases(self, true_phase: Any, n_rows: int | None = None) -> np.ndarray:
        """The ``true_phase`` reset option (the parameter: ``phi``, or Ramsey's ``omega``), inside the prior box:
        shape ``(1,)`` for a single env, ``(1,)`` or ``(n_rows, 1)`` for ``n_rows`` envs."""
        arr = check_array("true_phase", true_phase)
        if n_rows is not None and arr.shape == (1,):
            arr = np.broadcast_to(arr, (n_rows, 1))
        expected = (1,) if n_rows is None else (n_rows, 1)
        if arr.shape != expected:
            raise ValueError(f"true_phase must have shape {expected}, got shape {arr.shape}")
        above = arr >= self.high if self.circular else arr > self.high
        if np.any((arr < self.low) | above):
            box = box_text(np.array([self.low]), np.array([self.high]), self.circular)
            raise ValueError(f"true_phase {arr.ravel().tolist()} lies outside the prior box {box}")
        return arr

    def controls_from_actions(self, actions: Any) -> np.ndarray:
        """Controls ``(r, c)`` of actions of shape ``(B, 2)`` in ``[-1, 1]``: ``r`` from the first coordinate on a log
        scale (``r_min (r_max / r_min)^((a_0 + 1) / 2)``, rounded to an integer for passes), ``c = pi a_1``."""
        arr = actions if type(actions) is np.ndarray and actions.dtype == np.float64 else \
            check_array("action", actions, finite=False)
        if arr.shape != (self.n_envs, 2):
            raise ValueError(f"actions must have shape {(self.n_envs, 2)}, got {arr.shape}")
        if not _in_action_box(arr):
            if not np.isfinite(arr).all():
                raise ValueError(f"action contains NaN or infinite values: {actions}")
            raise ValueError(f"action must lie in [-1, 1] (the action space), got {actions}")
        fraction = 0.5 * (arr[:, 0] + 1.0)
        r = self.r_min * (self.r_max / self.r_min) ** fraction
        if self.integer:
            r = np.clip(np.rint(r), self.r_min, self.r_max)  # rounding may step past an end by half a pass
        c = np.pi * arr[:, 1]
        if self.relative:
            c = wrap(c + np.pi / 2 - r * self.estimate())
        return np.stack([r, c], axis=1)

    def actions_of(self, multiplier: Any, control: Any) -> np.ndarray:
        """The actions that give ``(r, c)`` now (the inverse map, in either action mode; ``c`` wrapped into
        ``[-pi, pi]``): for agents that choose a multiplier and a phase."""
        r = np.clip(np.asarray(multiplier, dtype=np.float64), self.r_min, self.r_max)
        a0 = 2.0 * np.log(r / self.r_min) / np.log(self.r_max / self.r_min) - 1.0 if self.r_max > self.r_min \
            else np.zeros_like(r)
        c = np.asarray(control, dtype=np.float64)
        if self.relative:
            c = c - (np.pi / 2 - r * self.estimate())
        c = np.mod(c + np.pi, TWO_PI) - np.pi
        return np.stack([np.clip(a0, -1.0, 1.0), c / np.pi], axis=-1)

    # -- episode ----------------------------------------------------------------------------------------------------
    def reset_rows(self, rows: Sequence[int], rngs: Sequence[np.random.Generator],
                   true_phases: Sequence[Any | None]) -> None:
        """Start new episodes in ``rows``; a ``None`` truth is drawn uniformly from the prior box with ``rngs[b]``."""
        rows = np.asarray(list(rows), dtype=np.int64)
        for b, truth in zip(rows, true_phases, strict=True):
            self.true_phase[b] = rngs[b].uniform(self.low, self.high, 1) if truth is None else truth
        self.posterior.reset(rows)
        self.resource_used[rows] = 0.0
        self.resource_left[rows] = self.budget
        self.probes_used[rows] = 0
        self.last_outcome[rows] = -1
        self.multiplier[rows] = 0.0
        self.control[rows] = 0.0
        self.capped[rows] = False
        self.log_evidence[rows] = 0.0
        self._measure = self.spread_measure()

    def finished(self) -> np.ndarray:
        """Rows whose budget is spent: nothing left, or (time with overhead) no more than one shot's overhead."""
        return self.resource_left <= self.overhead if self.overhead else self.resource_left <= 0.0

    def step(self, actions: Any, rngs: Sequence[np.random.Generator], active: np.ndarray | None = None,
             validated: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Send one probe per active row. Returns ``(rewards, terminated)``; inactive rows draw nothing."""
        controls = actions if validated else self.controls_from_actions(actions)
        active = self._all_active if active is None else np.ascontiguousarray(active, dtype=bool)
        rows = np.flatnonzero(active)
        if np.any(self.finished()[rows]):
            raise RuntimeError("step() called on a finished episode; call reset() first")
        r, c = controls[rows, 0].copy(), controls[rows, 1]
        left = self.resource_left[rows]
        over = self.cost(r) > left
        # a probe asking for more than is left spends exactly what is left (passes are whole: left is an integer)
        r[over] = left[over] - self.overhead
        a, b = self.fringe(r)
        probs = a + b * np.cos(r * self.true_phase[rows, 0] + c)[:, None]
        uniforms = np.array([rngs[i].random() for i in rows])
        outcomes = np.minimum((uniforms[:, None] >= np.cumsum(probs, axis=1)).sum(axis=1), probs.shape[1] - 1)
        pick = np.arange(rows.size)
        measure_before = self._measure
        multipliers = r.astype(np.int64) if self.circular else r
        full_a, full_b = np.zeros(self.n_envs), np.zeros(self.n_envs)
        full_r = np.zeros(self.n_envs, dtype=multipliers.dtype)
        full_c = np.zeros(self.n_envs)
        full_a[rows], full_b[rows], full_r[rows], full_c[rows] = a[pick, outcomes], b[pick, outcomes], multipliers, c
        self.posterior.update(rows, full_r, full_c, full_a, full_b)
        with np.errstate(divide="ignore"):
            self.log_evidence[rows] = np.log(self.posterior.evidence[rows])
        spent = np.where(over, left, self.cost(r))
        self._drift(rows, rngs, spent)
        # a capped probe spends the budget exactly (sums of times would round to a hair from it)
        self.resource_used[rows] = np.where(over, self.budget, self.resource_used[rows] + spent)
        self.resource_left[rows] = np.where(over, 0.0, left - spent)
        self.probes_used[rows] += 1
        self.last_outcome[rows] = outcomes
        self.multiplier[rows], self.control[rows], self.capped[rows] = r, c, over
        self._measure = self.spread_measure()
        rewards = np.where(active, measure_before - self._measure, 0.0)
        return rewards, active & self.finished()

    def _drift(self, rows: np.ndarray, rngs: Sequence[np.random.Generator], spent: np.ndarray) -> None:
        """After a probe that spent ``spent`` (docs/design.md §18): the truth walks by ``N(0, drift^2 spent)`` (one
        normal from each row's generator; wrapped on the circle, reflected in the box), then the posterior diffuses
        by ``N(0, filter_drift^2 spent)``. Without drift nothing is drawn."""
        if self.truth_drift is not None:
            normals = np.array([rngs[i].standard_normal() for i in rows]) * np.sqrt(spent)
            moved = self.true_phase[rows]
            walk(moved, self.truth_drift, normals[:, None], *self._box, self.circular)
            self.true_phase[rows] = moved
        if self.filter_drift is not None:
            self.posterior.diffuse(rows, self.filter_drift[0] * np.sqrt(spent))

    # -- transactions (docs/design.md §6.5) -------------------------------------------------------------------------
    ROW_STATE = ("true_phase", "resource_used", "resource_left", "probes_used", "last_outcome", "multiplier",
                 "control", "capped", "log_evidence")

    def _posterior_arrays(self) -> tuple[np.ndarray, ...]:
        p = self.posterior
        return (p.coef, p.degree, p.evidence) if self.circular else (p.weights, p.evidence, p.mean, p.variance)

    def checkpoint(self, rngs: Sequence[np.random.Generator]) -> None:
        """Remember the state that :meth:`reset_rows` and :meth:`step` change (:meth:`rollback` restores it)."""
        self._saved = ([(rng, rng.bit_generator.state) for rng in rngs],
                       [getattr(self, name).copy() for name in self.ROW_STATE],
                       [a.copy() for a in self._posterior_arrays()], self._measure)

    def rollback(self) -> None:
        states, arrays, posterior, self._measure = self._saved
        self._saved = None
        for rng, state in states:
            rng.bit_generator.state = state
        for name, then in zip(self.ROW_STATE, arrays, strict=True):
            np.copyto(getattr(self, name), then)
        for now, then in zip(self._posterior_arrays(), posterior, strict=True):
            np.copyto(now, then)

    def commit(self) -> None:
        self._saved = None

    # -- outputs ----------------------------------------------------------------------------------------------------
    def estimate(self) -> np.ndarray:
        """Each row's estimate: the circular mean on a circle, the posterior mean on a box."""
        if self.circular:
            return self.posterior.estimate()
        return self.posterior.mean.copy()

    def spread(self) -> np.ndarray:
        """Each row's posterior spread: the circular variance ``1 - |E e^{i phi}|`` on a circle, the variance on a
        box."""
        if self.circular:
            return 1.0 - np.abs(self.posterior.coef[:, 1])
        return self.posterior.variance.copy()

    def spread_measure(self) -> np.ndarray:
        return np.log(np.maximum(self.spread(), SPREAD_FLOOR))

    def squared_error(self, estimate: np.ndarray | None = None) -> np.ndarray:
        """Each row's squared error of the estimate (``estimate``, if already computed) against the truth (wrapped on
        a circle)."""
        estimate = self.estimate() if estimate is None else estimate
        if self.circular:
            return wrapped_squared_error(estimate, self.true_phase[:, 0])
        return (estimate - self.true_phase[:, 0]) ** 2

    def holevo_variance(self) -> np.ndarray:
        """The posterior's Holevo variance ``|E e^{i phi}|^-2 - 1`` (circular families; the variance on a box)."""
        return self.posterior.spread() if self.circular else self.spread()

    def observations(self) -> np.ndarray:
        """Every row's observation (see the env cards), float32 within the observation bounds."""
        fractions = [self.resource_used / self.budget, self.resource_left / self.budget]
        if self.circular:
            moments = np.stack([self.posterior.moment(int(m)) for m in self.ladder], axis=1)
            parts = [np.stack(fractions, axis=1)]
        else:
            mean, variance, moments = self.posterior.mean, self.posterior.variance, self.posterior.moments(self.ladder)
            std = np.sqrt(np.maximum(variance, SPREAD_FLOOR * self.width**2)) / self.width
            parts = [np.stack([*fractions, 2.0 * (mean - self.low) / self.width - 1.0, np.log(std)], axis=1)]
        if self.log_layout:  # rotation-invariant: how well each multiple is known, and its phase relative to the mean
            relative = angle(moments) - (self.ladder * angle(moments[:, :1]) if self.circular else 0.0)
            circular_variance = np.maximum(1.0 - np.abs(moments), SPREAD_FLOOR)
            obs = np.concatenate([*parts, np.log(circular_variance) / -np.log(SPREAD_FLOOR), np.cos(relative),
                                  np.sin(relative)], axis=1)
        else:
            obs = np.concatenate([*parts, moments.real, moments.imag], axis=1)
        obs = obs.astype(np.float32)
        # float32 rounding may step a hair over a bound that the exact value respects
        return np.clip(obs, self._obs_low, self._obs_high)

    def row_info(self, b: int) -> dict[str, Any]:
        return {key: (value[b].copy() if value.ndim > 1 else value[b].item()) for key, value in
                self.batch_info().items()}

    def batch_info(self) -> dict[str, np.ndarray]:
        estimate = self.estimate()  # once per step: the info's estimate and its error
        return {
            "true_phase": self.true_phase.copy(),
            "estimate": estimate[:, None],
            "squared_error": self.squared_error(estimate),
            "holevo_variance": self.holevo_variance(),
            "outcome": self.last_outcome.copy(),
            "probes_used": self.probes_used.copy(),
            "resource_used": self.resource_used.copy(),
            "resource_left": self.resource_left.copy(),
            "multiplier": self.multiplier.copy(),
            "control": self.control.copy(),
            "capped": self.capped.copy(),
            "log_evidence": self.log_evidence.copy(),
        }
