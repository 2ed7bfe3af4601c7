"""The batched estimation loop shared by the single envs (B = 1) and the native vector env.

Keeping one implementation is what makes ``vector == single`` hold bit for bit: every row draws
from its own generator in the same order (reset: truth, then particles; step: outcome, then any
resampling), and every kernel treats rows independently.
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numba
import numpy as np

from ..beliefs import ParticleFilter, grid_particles, uniform_particles
from ..circular import wrapped_squared_errors
from ..drift import BeliefWalk, drift_std, walk
from ..families import Family
from ..validation import check_array, check_choice, check_int, check_positive_int
from ..variant import Variant
from .actions import ACTIONS, relative_controls_of_belief

__all__ = ["CLOCK_CARD", "CLOCK_PERIODS", "INFO_CARD", "LOG_FLOOR", "MAX_MEMORY_BYTES", "MAX_PROBES", "OBSERVATIONS",
           "REWARDS", "REWARDS_CARD", "SIZE_CARD", "TRUTH_MARGIN_CARD", "TRUTH_REWARDS", "EstimationEngine", "Reward",
           "check_engine_size", "engine_bytes", "observation_bounds", "runs_outside_code"]

#: The log observations and log rewards floor a standard deviation (or the root of a squared error) at
#: this fraction of the box width, so that a posterior collapsed onto one particle gives a finite log.
LOG_FLOOR = 1e-6

#: Observation layouts: ``raw`` = ``[estimate (k), probes used / n_probes, covariance upper triangle]``;
#: ``log`` = ``[estimate (k), probes used / n_probes, log std (k), correlations (upper triangle, i < j)]``;
#: ``log_clock`` = ``log`` and a clock of the probe index (see :data:`CLOCK_CARD`).
OBSERVATIONS = ("log", "log_clock", "raw")

#: Periods (in probes) of the ``log_clock`` observation's clock.
CLOCK_PERIODS = (2, 4, 8)
_CLOCK_PERIODS = np.array(CLOCK_PERIODS, dtype=np.float64)
_NO_CLOCK = np.zeros(0)

#: The ``log_clock`` observation, as every env card's ``## Observation Space`` section says it (the cards'
#: ``{clock}``).
CLOCK_CARD = """``"log_clock"``: the ``"log"`` layout followed by a clock of the probe index ``m`` (the probes used),
``cos(2 pi m / P)`` for ``P = 2, 4, 8`` and then ``sin(2 pi m / P)`` for the same periods (6 entries in
``[-1, 1]``, ``CLOCK_PERIODS`` in ``interferometer_gym.envs.engine``). A policy of the belief alone is
deterministic in it: while the estimate is steady it repeats one control, and probes at one setting cannot
resolve an ambiguous posterior; the clock lets a policy cycle through settings."""


def _trace(engine: EstimationEngine) -> np.ndarray:
    return engine.belief.covariance.trace(axis1=1, axis2=2)


def _log(engine: EstimationEngine, loss: np.ndarray) -> np.ndarray:
    return np.log(np.maximum(loss, engine.loss_floor))


def _log_trace(engine: EstimationEngine) -> np.ndarray:
    return _log(engine, _trace(engine))


def _log_qloss(engine: EstimationEngine) -> np.ndarray:
    return _log(engine, engine.qloss())


def _log_posterior_mse(engine: EstimationEngine) -> np.ndarray:
    return _log(engine, engine.qloss() + _trace(engine))


@dataclass(frozen=True)
class Reward:
    """A reward: ``measure(engine)`` gives each row's ``M`` (the reward of a probe is ``M_before - M_after``);
    ``card`` is its entry in the env cards' ``## Rewards`` section (after ``- ``"name"``: ``); ``reads_truth``
    marks a reward for training in simulation only."""

    measure: Callable[[EstimationEngine], np.ndarray]
    card: str
    reads_truth: bool = False
    #: The reward of a probe is ``-M`` after it (a loss per probe, the tracking tasks'), not the drop of ``M``.
    per_probe: bool = False


#: Rewards by name, in the order the cards list them (see :data:`REWARDS_CARD`).
REWARDS: dict[str, Reward] = {
    "trace": Reward(_trace, "(default, the paper's): ``M = Tr Cov``. The return ``Tr Cov_0 - Tr Cov_N`` is "
                    "dominated by the prior's ``Tr Cov_0``, the same in every episode, so it hardly tells policies "
                    "apart."),
    "log_trace": Reward(_log_trace, "``M = log Tr Cov``; every halving of the posterior's spread counts the same, "
                        "early or late in the episode. Recommended for training."),
    "log_qloss": Reward(_log_qloss, "``M = log Qloss``, the log of the squared error of the estimate.",
                        reads_truth=True),
    "log_posterior_mse": Reward(_log_posterior_mse, "``M = log (Qloss + Tr Cov)``, the log of the posterior's "
                                "mean squared distance to the truth, ``E_posterior |phi - phi_true|^2``: it "
                                "punishes a confidently wrong posterior like ``log_qloss`` with less variance (the "
                                "``Tr Cov`` term keeps a lucky, tiny error from dominating the return).",
                                reads_truth=True),
    "tracking": Reward(lambda engine: engine.qloss(), "each probe's reward is ``-Qloss`` after it, minus the "
                       "squared (wrapped, on a circle) error of the estimate against the truth as it is now: the "
                       "return is minus the summed tracking loss of the episode, for a drifting truth (``drift=``, "
                       "docs/design.md §18).", reads_truth=True, per_probe=True),
}
#: Rewards that read the true phase: for training in simulation only (a lab experiment has no truth).
TRUTH_REWARDS = tuple(name for name, reward in REWARDS.items() if reward.reads_truth)


def rewards_card(rewards: dict[str, Reward]) -> str:
    """The ``## Rewards`` section of the env cards, from the table ``rewards``."""
    entries = "\n".join(
        textwrap.fill(f"- ``\"{name}\"``{'' if r.card.startswith('(') else ':'} {r.card}"
                      + (" Reads the truth." if r.reads_truth else ""), 108, subsequent_indent="  ",
                      break_on_hyphens=False, break_long_words=False)
        for name, r in rewards.items())
    return f"""``reward=`` picks a measure ``M`` of the belief; each probe's reward is ``M_before - M_after``, so the
undiscounted return of an episode is ``M_0 - M_N``:

{entries}

The rewards that read the truth are for training in simulation only (a lab experiment has no truth);
unlike ``Tr Cov`` they also see a posterior that is confidently wrong (a mismatched likelihood, a twin
mode). Every loss under a log is floored at ``sum_i (LOG_FLOOR width_i)^2`` (``LOG_FLOOR = 1e-6``,
``interferometer_gym.envs.engine``), so a posterior collapsed onto one particle gives a finite reward.
"""


#: What the rewards are, as every env card's ``## Rewards`` section says it (the cards' ``{rewards}``).
REWARDS_CARD = rewards_card(REWARDS)


#: The info dict, as every env card's ``## Info`` section says it (the cards' ``{info}``).
INFO_CARD = """``true_phase``, ``estimate``, ``qloss`` (``sum_i (estimate_i - true_i)^2``; on a circle, ``MZ-v2``'s full
range, the wrapped ``sum_i wrap(estimate_i - true_i)^2``, the difference in ``(-pi, pi]``), ``outcome`` (-1 after
reset), ``probes_used``, ``control`` (the control phases of the last probe), ``belief_fallback``
(True when the last outcome had zero likelihood at every particle and was ignored), ``log_evidence``
(the filter's health: ``log sum_m w_m P(outcome | particle_m + control)`` with the weights before the
update, the log of the predictive probability of the last outcome, QInfer's normalisation record; 0.0
after reset, ``-inf`` when the outcome was ignored; summed over an episode it is the log evidence of the
data, and persistently low values flag a belief at odds with the data; for the grid-table updates,
``update="learned"`` and ``"frequency"``, whose tables are not outcome probabilities, the log of their
normaliser).
"""


#: What ``truth_margin=`` is, as every env card's ``## Arguments`` section says it (the cards' ``{truth_margin}``).
TRUTH_MARGIN_CARD = """- ``truth_margin`` (0.0): truths drawn at reset (without the ``true_phase`` reset option) are
  uniform in the box shrunk by this many radians on every side; the belief still starts from the
  uniform prior over the whole box. A training aid: the ``core`` evaluation protocol's truths lie
  ``CORE_MARGIN = 0.3`` inside the box (``interferometer_gym.families``), away from the edges and
  corners whose near-twins give bimodal posteriors, so ``truth_margin=0.3`` spends the training
  episodes where the protocol judges."""


#: Default of the env kwarg ``max_memory_bytes``: the most memory an env's engine may allocate (docs/design.md §6.5).
#: 4 GiB: a sixth of a 24 GiB machine, room for a few envs in subprocesses and for the agent beside them, and over
#: 200 times the 64-env FourArm vector env of 1000 particles (22 MB).
MAX_MEMORY_BYTES = 4 * 2**30

#: The most probes an episode may have: what the engine's int64 probe counters hold.
MAX_PROBES = int(np.iinfo(np.int64).max)

#: Bytes an env keeps besides its arrays: its generator (``np.random.Generator``, about 0.9 kB).
GENERATOR_BYTES = 1024

#: What ``max_memory_bytes=`` is, as every env card's ``## Arguments`` section says it (the cards' ``{size}``).
SIZE_CARD = """- ``max_memory_bytes`` (``2**32``, 4 GiB): the most memory the env may allocate for its episodes. The
  size (``num_envs x n_particles`` particles and the tables that grow with them, ``engine_bytes`` in
  ``interferometer_gym.envs.engine``) is estimated before anything is allocated; a larger one raises
  ``ValueError`` naming ``n_particles``, ``num_envs`` and the bytes. Pass a larger value to allow it.
  ``n_probes`` is at most ``2**63 - 1`` (the probe counters are int64)."""


def engine_bytes(n_envs: int, n_particles: int, n_phases: int, n_outcomes: int, circular: bool = False) -> int:
    """About the bytes an :class:`EstimationEngine` of ``n_envs`` rows of ``n_particles`` particles of ``n_phases``
    phases and ``n_outcomes`` outcomes allocates, counted before anything is (docs/design.md §6.5).

    Per particle, in float64: the particle (``k``), its weight and likelihood (1 each), the proxy's preparation
    (at most ``2k``: the compiled models' phasors), a reset's fresh particles (``k``), a step's snapshot (a weight
    and a particle, ``1 + k``), a NumPy model's evaluation (the settings, ``k``, and every outcome's
    probability, ``n_outcomes``) and the check of a user model's output (docs/design.md §9: a temporary of the
    probabilities' size and their sums, ``n_outcomes + 1``). Per env: its generator (:data:`GENERATOR_BYTES`),
    moments, observation and bookkeeping (``k^2 + 8k + 8`` floats). Once: the resampler's scratch arrays
    (``2k + 4`` per particle: ancestor, kept weight, shrunk point, order, normals, spacing). On a circle
    (``circular``, docs/design.md §16) also the particles' cos and sin (``2k``) and the moved particles' start
    (``k``, once).
    """
    k = n_phases
    per_particle = 8 * (6 * k + 4 + 2 * n_outcomes + (2 * k if circular else 0))
    per_env = GENERATOR_BYTES + 8 * (k * k + 8 * k + 8)
    return n_envs * (n_particles * per_particle + per_env) + 8 * n_particles * (3 * k + 4 if circular else 2 * k + 4)


def check_engine_size(n_envs: int, n_particles: int, family: Family, max_memory_bytes: int,
                      circular: bool = False) -> int:
    """``max_memory_bytes`` checked; ``ValueError`` naming ``n_particles``, ``num_envs`` and the bytes when the
    engine's estimated size (:func:`engine_bytes`, ``circular`` statistics or not) exceeds it. Returns the limit."""
    limit = check_positive_int("max_memory_bytes", max_memory_bytes)
    size = engine_bytes(n_envs, n_particles, family.n_phases, family.n_outcomes, circular)
    if size > limit:
        raise ValueError(f"n_particles={n_particles} x num_envs={n_envs} particles of {family.n_phases} phase(s) and "
                         f"{family.n_outcomes} outcomes need about {size} bytes ({size / 2**30:.3g} GiB), more than "
                         f"max_memory_bytes={limit} ({limit / 2**30:.3g} GiB); use fewer particles or envs, or pass a "
                         f"larger max_memory_bytes")
    return limit


@numba.njit(cache=True)
def _in_action_box(actions):  # pragma: no cover
    """Whether every action lies in ``[-1, 1]`` (False for NaN)."""
    for b in range(actions.shape[0]):
        for i in range(actions.shape[1]):
            if not abs(actions[b, i]) <= 1.0:
                return False
    return True


@numba.njit(cache=True)
def _absolute_controls(actions, control_low, half_range, controls):  # pragma: no cover
    """``controls = control_low + (actions + 1) half_range`` (the absolute map, the NumPy formula's rounding);
    returns False, writing nothing, when an action lies outside ``[-1, 1]`` or is NaN."""
    if not _in_action_box(actions):
        return False
    for b in range(actions.shape[0]):
        for i in range(actions.shape[1]):
            controls[b, i] = control_low[i] + (actions[b, i] + 1.0) * half_range[i]
    return True


@numba.njit(cache=True)
def _observation_values(mean, probes_used, n_probes, cov, log_layout, std_floor, clock_periods, obs,
                        floored_std):  # pragma: no cover
    """The float64 observation of every row (see :data:`OBSERVATIONS`) but the log layout's logs:
    ``[mean, probes_used / n_probes, Cov[i, j] for i <= j]``, or ``[mean, probes_used / n_probes, (logs),
    Corr[i, j] for i < j, clock]`` (a correlation with a phase of std 0 is 0; the clock's ``cos`` and then
    ``sin`` of ``2 pi probes_used / P`` for the periods ``clock_periods``, none for the ``log`` layout) and
    ``floored_std[b, i] = max(std_i, std_floor_i)``, whose logs the caller writes in the gap."""
    k = mean.shape[1]
    for b in range(mean.shape[0]):
        for i in range(k):
            obs[b, i] = mean[b, i]
        obs[b, k] = probes_used[b] / n_probes
        col = k + 1
        if not log_layout:
            for i in range(k):
                for j in range(i, k):
                    obs[b, col] = cov[b, i, j]
                    col += 1
            continue
        for i in range(k):
            std = np.sqrt(cov[b, i, i])  # the two-pass moments keep variances >= 0
            floored_std[b, i] = std if std >= std_floor[i] else std_floor[i]
        col += k
        for i in range(k):
            for j in range(i + 1, k):
                scale = np.sqrt(cov[b, i, i]) * np.sqrt(cov[b, j, j])
                obs[b, col] = cov[b, i, j] / scale if scale > 0 else 0.0
                col += 1
        n = clock_periods.size
        for p in range(n):
            angle = 2 * np.pi * probes_used[b] / clock_periods[p]
            obs[b, col + p], obs[b, col + n + p] = np.cos(angle), np.sin(angle)


@numba.njit(cache=True)
def _probe_settings(true_phase, controls, active, probes_used, n_probes, settings):  # pragma: no cover
    """``settings = true_phase + controls`` of every row; False when an active row has no probe left."""
    for b in range(active.shape[0]):
        if active[b] and probes_used[b] >= n_probes:
            return False
        for i in range(controls.shape[1]):
            settings[b, i] = true_phase[b, i] + controls[b, i]
    return True


@numba.njit(cache=True)
def _record_probe(active, outcomes, fallback, controls, n_probes, probes_used, last_outcome, last_fallback, control,
                  finished):  # pragma: no cover
    """Book one probe of each active row; ``finished[b]``: row ``b`` is active and has used its ``n_probes``."""
    for b in range(active.shape[0]):
        if not active[b]:
            finished[b] = False
            continue
        probes_used[b] += 1
        last_outcome[b] = outcomes[b]
        last_fallback[b] = fallback[b]
        for i in range(controls.shape[1]):
            control[b, i] = controls[b, i]
        finished[b] = probes_used[b] >= n_probes


@numba.njit(cache=True)
def _squared_errors(estimate, truth, out):  # pragma: no cover
    """``out[b] = sum_i (estimate[b, i] - truth[b, i])^2``, summed left to right (NumPy's order below 8 phases)."""
    for b in range(estimate.shape[0]):
        total = 0.0
        for i in range(estimate.shape[1]):
            d = estimate[b, i] - truth[b, i]
            total += d * d
        out[b] = total


@numba.njit(cache=True)
def _float32_within(values, low, high, out):  # pragma: no cover
    """``values`` rounded to float32 and put back within ``[low, high]`` (a rounding step over a bound)."""
    for b in range(values.shape[0]):
        for i in range(values.shape[1]):
            v = np.float32(values[b, i])
            if v < low[i]:
                v = low[i]
            if v > high[i]:
                v = high[i]
            out[b, i] = v


def _from_package(cls: type) -> bool:
    return cls.__module__.split(".")[0] == __name__.split(".")[0]


def runs_outside_code(variant: Variant) -> bool:
    """Whether a step of ``variant`` may run code from outside this package: a model, device or likelihood proxy
    of a class defined elsewhere (a user's, or a user's subclass of one of ours), or an object of ours holding one
    (a device's model, a proxy's network, ...: the attributes of our objects are searched, through every object
    that is an instance of a class of ours). Such code may raise once a step has begun; the package's own code
    raises nothing once the env has checked its inputs (docs/design.md §6.5)."""
    todo, seen = [variant.family.ideal_model(), variant.device, variant.proxy], set()
    while todo:
        part = todo.pop()
        if id(part) in seen:
            continue
        seen.add(id(part))
        if not _from_package(type(part)):
            return True
        todo += [value for value in getattr(part, "__dict__", {}).values()
                 if any(_from_package(cls) for cls in type(value).__mro__)]
    return False


def box_text(low: np.ndarray, high: np.ndarray, high_excluded: bool = False) -> str:
    """``"[0, 3.14159]^3"`` for a box with the same range on every phase, else one range per phase."""
    close = ")" if high_excluded else "]"
    if np.all(low == low[0]) and np.all(high == high[0]):
        return f"[{low[0]:.6g}, {high[0]:.6g}{close}" + (f"^{low.size}" if low.size > 1 else "")
    return " x ".join(f"[{lo:.6g}, {hi:.6g}{close}" for lo, hi in zip(low, high, strict=True))


def _grid_shape(variant: Variant) -> tuple[int, ...] | None:
    """The shape of a filter whose particles are a fixed, even grid of cell centres (never resampled), whose belief
    diffuses by convolution; None for particles that move; ``ValueError`` for fixed particles of another layout
    (the table updates' calibration points), where a filter's walk has no meaning."""
    fixed, fam = variant.fixed_particles, variant.family
    if fixed is None or variant.resample is not None:
        return None
    per_axis = round(fixed.shape[0] ** (1.0 / fam.n_phases))
    if per_axis**fam.n_phases == fixed.shape[0] and np.array_equal(fixed, grid_particles(fam.low, fam.high, per_axis)):
        return (per_axis,) * fam.n_phases
    raise ValueError("filter_drift needs a belief that can follow a walk: particles that move (particles=\"random\") "
                     "or an even grid (particles=\"grid\"); this filter's particles are fixed points of another "
                     "layout (the calibration grid's); pass particles=\"random\" or filter_drift=0")


def observation_bounds(variant: Variant, observation: str = "raw") -> tuple[np.ndarray, np.ndarray]:
    """Bounds of an observation in the layout ``observation`` (see :data:`OBSERVATIONS`).

    The posterior lives in the box, so each variance is at most ``width_i^2 / 4`` (a standard deviation
    at most ``width_i / 2``) and each covariance at most ``width_i width_j / 4`` in magnitude; ``log``
    floors each standard deviation at ``LOG_FLOOR * width_i``; correlations (and ``log_clock``'s clock) lie in
    ``[-1, 1]``.
    """
    check_choice("observation", observation, OBSERVATIONS)
    fam = variant.family
    width = fam.high - fam.low
    k = fam.n_phases
    if observation == "raw":
        iu = np.triu_indices(k)
        cov_max = (np.outer(width, width) / 4.0)[iu]
        scale_low, scale_high = np.where(iu[0] == iu[1], 0.0, -cov_max), cov_max
    else:  # correlations and the clock lie in [-1, 1]
        n_unit = k * (k - 1) // 2 + (2 * len(CLOCK_PERIODS) if observation == "log_clock" else 0)
        scale_low = np.concatenate([np.log(LOG_FLOOR * width), np.full(n_unit, -1.0)])
        scale_high = np.concatenate([np.log(width / 2.0), np.ones(n_unit)])
    low = np.concatenate([fam.low, [0.0], scale_low])
    high = np.concatenate([fam.high, [1.0], scale_high])
    return low.astype(np.float32), high.astype(np.float32)


class EstimationEngine:
    """``B`` estimation episodes stepped together: device, particle filter, reward, observations.

    ``reward`` names one of :data:`REWARDS`, ``observation`` one of :data:`OBSERVATIONS`, ``action`` one of
    :data:`~.actions.ACTIONS`; truths drawn at reset lie ``truth_margin`` inside the box (``Family.truth_box``).
    Its size is checked against ``max_memory_bytes`` before anything is allocated (:func:`check_engine_size`).
    """

    def __init__(self, variant: Variant, n_envs: int, n_probes: int, reward: str = "trace",
                 observation: str = "raw", action: str = "absolute", truth_margin: float = 0.0,
                 max_memory_bytes: int = MAX_MEMORY_BYTES, drift: Any = 0.0, filter_drift: Any = None):
        n_probes = check_int("n_probes", n_probes, low=1, high=MAX_PROBES)
        check_engine_size(n_envs, variant.n_particles, variant.family, max_memory_bytes,  # before allocating
                          variant.circular)
        self._truth_low, self._truth_high = variant.family.truth_box(truth_margin)
        self.truth_margin = float(truth_margin)
        check_choice("reward", reward, REWARDS)
        check_choice("action", action, ACTIONS)
        self._obs_low, self._obs_high = observation_bounds(variant, observation)  # validates the name
        self.variant = variant
        self.reward, self.observation, self.action = reward, observation, action
        fam = variant.family
        width = fam.high - fam.low
        #: Floor of the losses under a log reward: the trace of a covariance with every std at the floor.
        self.loss_floor = float(np.sum((LOG_FLOOR * width) ** 2))
        self._std_floor = LOG_FLOOR * width
        self.n_envs, self.n_probes, self.n_phases = int(n_envs), int(n_probes), fam.n_phases
        self.belief = ParticleFilter(
            variant.proxy, fam.low, fam.high, n_envs, variant.n_particles, resample=variant.resample,
            circular=variant.circular,
        )
        #: Circular statistics (docs/design.md §16): the loss of the estimate is the wrapped squared error.
        self.circular = variant.circular
        self.true_phase = np.zeros((n_envs, fam.n_phases))
        self.probes_used = np.zeros(n_envs, dtype=np.int64)
        self.last_outcome = np.full(n_envs, -1, dtype=np.int64)
        self.last_fallback = np.zeros(n_envs, dtype=bool)
        self.control = np.zeros((n_envs, fam.n_phases))
        self._obs = np.zeros((self.n_envs, self._obs_low.size))
        self._floored_std = np.zeros((self.n_envs, fam.n_phases))
        self._action_shape = (self.n_envs, fam.n_phases)
        self._control_low, self._control_high = fam.control_low, fam.control_high
        self._control_half_range = 0.5 * (fam.control_high - fam.control_low)
        self._all_active = np.ones(self.n_envs, dtype=bool)
        #: The reward's measure of every row's belief as it is now (kept current by reset_rows and step).
        self._measure = np.zeros(n_envs)
        #: Whether the envs snapshot their state before a step (:meth:`checkpoint`): only when a step may run
        #: code from outside the package (:func:`runs_outside_code`), which may raise after it has begun
        #: (docs/design.md §6.5).
        self.snapshot_steps = runs_outside_code(variant)
        self._saved: tuple[Any, ...] | None = None
        #: The truth's walk per probe (``(k,)``, docs/design.md §18), or None: the truth stands still.
        self.drift, belief_drift = drift_std(drift, filter_drift, fam.n_phases)
        #: The walk the belief takes after each probe (:class:`~.drift.BeliefWalk`), or None: a static filter.
        self.belief_walk = None if belief_drift is None else BeliefWalk(belief_drift, fam.low, fam.high,
                                                                        fam.high_excluded, _grid_shape(variant))

    # -- inputs -----------------------------------------------------------------------------------
    def check_true_phases(self, true_phase: Any, n_rows: int | None = None) -> np.ndarray:
        """The ``true_phase`` reset option, finite and inside the estimation box: shape ``(k,)`` for a single env
        (``n_rows=None``), a number refused like a number as an action (``[phi]`` for ``k = 1``); for ``n_rows``
        envs an ``(n_rows, k)`` array, from one truth for every env or one per env. A box that is one period of the
        phase (the MZ's ``[0, 2 pi)``, ``Family.high_excluded``) excludes its upper end, the same phase as its lower."""
        fam = self.variant.family
        k = fam.n_phases
        arr = check_array("true_phase", true_phase)
        if n_rows is not None and arr.shape == (k,):
            arr = np.broadcast_to(arr, (n_rows, k))
        expected = (k,) if n_rows is None else (n_rows, k)
        if arr.shape != expected:
            per_env = "" if n_rows is None else f" (one truth for every env) or ({n_rows}, {k}) (one per env)"
            number = f" (a number: pass [{float(arr)!r}], as actions are arrays too)" if arr.ndim == 0 else ""
            raise ValueError(f"true_phase must have shape ({k},){per_env}, {k} phase(s) per truth; got shape "
                             f"{arr.shape}{number}")
        above = arr >= fam.high if fam.high_excluded else arr > fam.high
        outside = np.any((arr < fam.low) | above, axis=-1)
        if np.any(outside):
            where = "" if n_rows is None else f" (env {int(np.argmax(outside))})"
            bad = arr if n_rows is None else arr[np.argmax(outside)]
            box = box_text(fam.low, fam.high, fam.high_excluded)
            period = ("; the box is one period of the phase, so its upper end is the phase of its lower end and "
                      "lies outside" if fam.high_excluded else "")
            raise ValueError(f"true_phase {bad}{where} lies outside the estimation box {box}{period}")
        return arr

    def controls_from_actions(self, actions: Any) -> np.ndarray:
        """Controls of actions (shape ``(B, k)``, in ``[-1, 1]``) under ``self.action``; raise on bad input.

        ``"absolute"``: affinely onto the control range; ``"relative"``: offsets from ``-estimate``
        (:func:`~.actions.relative_controls`, with each row's belief and probes used now).
        """
        # real numbers only (a float64 array, e.g. from the single env's own check, passes unchanged);
        # finiteness is checked below
        arr = actions if type(actions) is np.ndarray and actions.dtype == np.float64 else \
            check_array("action", actions, finite=False)
        if arr.shape != self._action_shape:
            raise ValueError(f"actions must have shape {self._action_shape}, got {arr.shape}")
        # one range test on the hot path (NaN fails it too); on failure the message says which problem
        if self.action == "absolute":
            controls = np.empty(self._action_shape)
            if _absolute_controls(arr, self._control_low, self._control_half_range, controls):
                return controls
        elif _in_action_box(arr):
            return relative_controls_of_belief(self.belief.mean, self.belief.covariance, self.probes_used, arr,
                                               self._control_low, self._control_high)
        if not np.isfinite(arr).all():
            raise ValueError(f"action contains NaN or infinite values: {actions}")
        raise ValueError(f"action must lie in [-1, 1] (the action space), got {actions}")

    # -- episode ----------------------------------------------------------------------------------
    def reset_rows(
        self, rows: Sequence[int], rngs: Sequence[np.random.Generator], true_phases: Sequence[Any | None]
    ) -> None:
        """Start new episodes in ``rows``; row ``b`` draws with ``rngs[b]``; a ``None`` truth is drawn uniformly from
        the box less ``truth_margin`` (``Family.truth_box``; the whole box, the prior, by default).

        Truths that are not None must have been checked (:meth:`check_true_phases`).
        """
        fam, var = self.variant.family, self.variant
        rows = list(rows)
        particles = np.empty((len(rows), var.n_particles, fam.n_phases))
        for i, (b, truth) in enumerate(zip(rows, true_phases, strict=True)):
            rng = rngs[b]
            if truth is None:
                self.true_phase[b] = uniform_particles(rng, self._truth_low, self._truth_high, 1)[0]
            else:
                self.true_phase[b] = truth
            if var.fixed_particles is None:
                particles[i] = uniform_particles(rng, fam.low, fam.high, var.n_particles)
            else:
                particles[i] = var.fixed_particles
        self.belief.reset(rows, particles)
        self.probes_used[rows] = 0
        self.last_outcome[rows] = -1
        self.last_fallback[rows] = False
        self.control[rows] = 0.0
        self._measure = REWARDS[self.reward].measure(self)

    def step(
        self,
        actions: Any,
        rngs: Sequence[np.random.Generator],
        active: np.ndarray | None = None,
        validated: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Send one probe per active row (all rows by default). Returns ``(rewards, terminated)``.

        ``validated=True`` means ``actions`` are already controls from :meth:`controls_from_actions`.
        Inactive rows draw nothing, keep their belief and get reward 0. The reward is the drop of the
        measure :data:`REWARDS` ``[self.reward]`` of the belief. Internal data is not checked again on this
        hot path (docs/design.md §6.1).
        """
        controls = actions if validated else self.controls_from_actions(actions)
        every_row = active is None
        active = self._all_active if every_row else np.ascontiguousarray(active, dtype=bool)
        settings = np.empty(controls.shape)
        if not _probe_settings(self.true_phase, controls, active, self.probes_used, self.n_probes, settings):
            raise RuntimeError("step() called on a finished episode; call reset() first")
        # settings from checked truths and controls: the device's unchecked draw
        if every_row:  # no index arrays and no masking (cheaper; the same numbers)
            outcomes = self.variant.device.draw(settings, rngs)
        else:
            rows = np.flatnonzero(active)
            outcomes = np.zeros(self.n_envs, dtype=np.int64)
            if rows.size:
                outcomes[rows] = self.variant.device.draw(settings[rows], [rngs[b] for b in rows])
        measure_before = self._measure
        fallback = self.belief.update(controls, outcomes, rngs, active=active, checked=True)
        if self.drift is not None:  # the truth moves after the probe, then the belief follows (docs/design.md §18)
            self._walk_truths(rngs, active)
        if self.belief_walk is not None:
            self.belief.diffuse(self.belief_walk, rngs, active)
        reward = REWARDS[self.reward]
        self._measure = reward.measure(self)
        change = -self._measure if reward.per_probe else measure_before - self._measure
        rewards = change if every_row else np.where(active, change, 0.0)
        finished = np.empty(self.n_envs, dtype=bool)
        _record_probe(active, outcomes, fallback, controls, self.n_probes, self.probes_used, self.last_outcome,
                      self.last_fallback, self.control, finished)
        return rewards, finished

    def _walk_truths(self, rngs: Sequence[np.random.Generator], active: np.ndarray) -> None:
        """One step of the truth's walk in every active row, ``k`` standard normals from the row's generator; wrapped
        on a circle (``Family.high_excluded``), reflected in a box."""
        fam = self.variant.family
        normals = np.zeros(self.true_phase.shape)
        for b in np.flatnonzero(active):
            normals[b] = rngs[b].standard_normal(fam.n_phases)
        walk(self.true_phase, self.drift, normals, fam.low, fam.high, fam.high_excluded)

    # -- transactions (docs/design.md §6.5) -------------------------------------------------------------------------
    #: The per-row arrays that :meth:`reset_rows` and :meth:`step` write in place (a :meth:`checkpoint` saves them).
    ROW_STATE = ("true_phase", "probes_used", "last_outcome", "last_fallback", "control")

    def checkpoint(self, rngs: Sequence[np.random.Generator]) -> None:
        """Remember what :meth:`reset_rows` and :meth:`step` change, so that :meth:`rollback` restores it exactly:
        the state of each generator in ``rngs``, the truths, the belief (:meth:`ParticleFilter.checkpoint`), the
        probe bookkeeping and the reward's measure."""
        self._saved = ([(rng, rng.bit_generator.state) for rng in rngs],
                       [getattr(self, name).copy() for name in self.ROW_STATE], self._measure)
        self.belief.checkpoint()

    def rollback(self) -> None:
        """Put back the state of the last :meth:`checkpoint` (in the same arrays) and close it."""
        states, arrays, self._measure = self._saved
        self._saved = None
        for rng, state in states:
            rng.bit_generator.state = state
        for name, then in zip(self.ROW_STATE, arrays, strict=True):
            np.copyto(getattr(self, name), then)
        self.belief.rollback()

    def commit(self) -> None:
        """Close the last :meth:`checkpoint`, keeping the state as it is."""
        self._saved = None
        self.belief.commit()

    # -- outputs ----------------------------------------------------------------------------------
    def observations(self) -> np.ndarray:
        """The observation of every row in the layout ``self.observation`` (:data:`OBSERVATIONS`), float32."""
        k, obs, log_layout = self.n_phases, self._obs, self.observation != "raw"
        clock_periods = _CLOCK_PERIODS if self.observation == "log_clock" else _NO_CLOCK
        _observation_values(self.belief.mean, self.probes_used, self.n_probes, self.belief.covariance, log_layout,
                            self._std_floor, clock_periods, obs, self._floored_std)
        if log_layout:  # NumPy's log (its own SIMD code, not the C library's), as always
            np.log(self._floored_std, out=obs[:, k + 1:2 * k + 1])
        # float32 rounding (and, for correlations, float64 rounding) may step a hair over a bound that
        # the exact value respects.
        out = np.empty(obs.shape, dtype=np.float32)
        _float32_within(obs, self._obs_low, self._obs_high, out)
        return out

    def qloss(self) -> np.ndarray:
        """Quadratic loss ``sum_i (estimate_i - true_i)^2`` per row; where the variant's statistics are circular
        (docs/design.md §16), the wrapped squared error ``sum_i wrap(estimate_i - true_i)^2``."""
        out = np.empty(self.n_envs)
        (wrapped_squared_errors if self.circular else _squared_errors)(self.belief.mean, self.true_phase, out)
        return out

    def row_info(self, b: int) -> dict[str, Any]:
        return {
            "true_phase": self.true_phase[b].copy(),
            "estimate": self.belief.mean[b].copy(),
            "qloss": float(self.qloss()[b]),
            "outcome": int(self.last_outcome[b]),
            "probes_used": int(self.probes_used[b]),
            "control": self.control[b].copy(),
            "belief_fallback": bool(self.last_fallback[b]),
            "log_evidence": float(self.belief.log_evidence[b]),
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
            "log_evidence": self.belief.log_evidence.copy(),
        }
