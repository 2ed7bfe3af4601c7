"""The field's agents on the resource envs (``MultiPassMZ-v0``, ``Ramsey-v0``, and ``Interferometer-v1`` with a
user's ``ResourceModel``; docs/design.md §17), registered in the agent registry as the resource envs' agents
(``baselines.catalog.RESOURCE_AGENTS``): ``make_agent(name, env)`` builds them.

Every agent answers SB3's ``predict(obs, state=None, episode_start=None, deterministic=True) -> (actions, state)``
for the env it was built on (single or native vector; through wrappers), one row of actions per env row. The
belief-aware ones read the env's exact posterior (``env.unwrapped.posterior``) and its budget, never the truth:

- ``random``: uniform actions.
- ``higgins_berry``: the non-adaptive Kitaev / Higgins-Berry schedule (Berry et al., PRA 80, 052114 (2009)):
  ``k = 2^j`` for ``j = 0..K-1``, each repeated ``M_j = G + F (K - 1 - j)`` times at the phases ``pi m / M_j``,
  ``K`` the largest that fits the budget (``G = 5``, ``F = 2``, their best non-adaptive choice); on Ramsey the
  times ``t_min 2^j`` likewise.
- ``static_schedule`` (``baselines.resource_learning.StaticScheduleAgent``): a trained non-adaptive schedule
  (:func:`static_schedule_of`): Higgins-Berry's form with its first and last levels, their growth and the
  repetitions ``M_j = g + f (K - 1 - j)`` optimised offline (``scripts/train_resource.py --agent static_schedule``),
  shipped per task; it reads only its probe count.
- ``sigma_inverse``: ``r = 1 / sigma`` (the posterior's standard deviation, Holevo's on a circle), inverted at the
  estimate (``c = pi / 2 - r estimate``: the fringe's steepest point there).
- ``pgh`` and ``exp_sparse``: QInfer's own ``PGH`` (particle guess heuristic, ``t = 1 / |x - x'|`` for two posterior
  samples, inverted at ``x``) and ``ExpSparseHeuristic`` (``t = A b^n``), run from the ``qinfer`` package through
  ``interferometer_gym.qinfer_adapter.ResourceUpdater`` (the exact posterior as a QInfer updater).
- ``bayes_risk``: the greedy Bayes-risk rule: the ``(r, c)`` of a grid of multipliers and phases that most
  lowers the expected posterior spread per unit resource (circular variance ``1 - |E e^{i phi}|`` on a circle,
  variance on a box); on a circle only ``k <= 1 / sigma_H`` (:data:`REACH`).
- ``info_gain``: the greedy information-gain rule over the same grid: the mutual information between the outcome
  and the parameter under the posterior, ``H(predictive) - E_posterior H(outcome | parameter)`` (a lost photon an
  outcome of its own), per unit resource. The outcome's entropy is a periodic function of ``r phi + c``, so its
  expectation is its cosine series against the posterior's moments (:func:`entropy_series`; compiled in
  ``FourierPosterior.expected_information``, exact on a circle, and ``GridPosterior.expected_information``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from interferometer_gym.validation import check_float, check_seed

__all__ = ["REACH", "SCHEDULE_PARAMS", "BayesRiskAgent", "ExpSparseAgent", "HigginsBerryAgent", "InfoGainAgent",
           "PGHAgent", "RandomAgent", "ResourceAgent", "SigmaInverseAgent", "entropy_series", "schedule_of",
           "static_schedule_of"]

#: Phases per half turn the Bayes-risk rule tries (``c`` and ``c + pi`` swap the outcomes, so ``[0, pi)``).
N_PHASES = 24
#: Multipliers the Bayes-risk rule tries on Ramsey (log-spaced from ``t_min`` to ``t_max``).
N_TIMES = 48
#: On a circle the Bayes-risk rule tries only ``k <= REACH / sigma_H`` (the fringes its posterior spans): uncapped, the
#: greedy rule's rare aliasing failures (about 1 episode in 300) dominate its RMSE on MultiPassMZ-v0 (1.88 +- 0.62 x
#: pi/N against 1.18 +- 0.05 capped, 300 episodes at the protocol's seed).
REACH = 1.0


def _engine(env: Any) -> Any:
    engine = getattr(getattr(env, "unwrapped", env), "engine", None)
    if engine is None or not hasattr(engine, "posterior"):
        raise TypeError(f"expected a resource env (MultiPassMZ-v0, Ramsey-v0, Interferometer-v1 with a ResourceModel), "
                        f"got {env!r}")
    return engine


class ResourceAgent:
    """Base class: an agent bound to one resource env (its engine), acting for every row."""

    name = "resource"

    def __init__(self, env: Any, seed: int = 0):
        self.env = env
        self.engine = _engine(env)
        self.rng = np.random.default_rng(check_seed("seed", seed))

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        """``(r, c)`` of every row, from its posterior and budget."""
        raise NotImplementedError

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        """One action per row (``(2,)`` for a single env's observation, ``(n, 2)`` for a batch)."""
        r, c = self.controls()
        actions = self.engine.actions_of(r, c).astype(np.float32)
        return (actions[0] if np.ndim(obs) == 1 else actions), state

    def _estimate_and_sigma(self) -> tuple[np.ndarray, np.ndarray]:
        engine = self.engine
        estimate = engine.estimate()
        spread = engine.holevo_variance() if engine.circular else engine.spread()
        return estimate, np.sqrt(np.maximum(spread, 1e-300))


class RandomAgent(ResourceAgent):
    name = "random"

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        shape = (2,) if np.ndim(obs) == 1 else (np.shape(obs)[0], 2)
        return self.rng.uniform(-1.0, 1.0, shape).astype(np.float32), state


def schedule_of(budget: float, r_min: float, r_max: float, cost: Any, g: int = 5, f: int = 2,
                integer: bool = True) -> list[tuple[float, float]]:
    """The Higgins-Berry schedule ``[(r, c), ...]`` of the largest ``K`` whose total cost fits ``budget``:
    ``r = r_min 2^j`` (at most ``r_max``) repeated ``M_j = g + f (K - 1 - j)`` times at ``c = pi m / M_j``; what is
    left of the budget is spent on more probes at ``r_min``, cycling ``c`` through ``0, pi / 2``."""
    best: list[tuple[float, float]] = []
    for levels in range(1, 64):
        if r_min * 2 ** (levels - 1) > r_max:
            break
        probes = [(r_min * 2.0**j, math.pi * m / (g + f * (levels - 1 - j)))
                  for j in range(levels) for m in range(g + f * (levels - 1 - j))]
        if float(np.sum(cost(np.array([r for r, _ in probes])))) > budget:
            break
        best = probes
    spent = float(np.sum(cost(np.array([r for r, _ in best])))) if best else 0.0
    extra = int((budget - spent) // float(cost(np.array([r_min]))[0]))
    return best + [(r_min, math.pi / 2 * (m % 2)) for m in range(extra)]


class HigginsBerryAgent(ResourceAgent):
    """The non-adaptive Kitaev / Higgins-Berry schedule (see the module docstring); its probe ``n`` is the ``n``-th of
    the schedule (each row counts its probes)."""

    name = "higgins_berry"

    def __init__(self, env: Any, seed: int = 0, g: int = 5, f: int = 2):
        super().__init__(env, seed)
        e = self.engine
        # on a box, the first time keeps omega's whole prior within half a fringe: t = pi / width
        start = e.r_min if e.circular else min(max(e.r_min, math.pi / e.width), e.r_max)
        self.schedule = schedule_of(e.budget, start, e.r_max, e.cost, g, f, e.integer)
        self._r = np.array([r for r, _ in self.schedule] or [e.r_min])
        self._c = np.array([c for _, c in self.schedule] or [0.0])

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        n = np.minimum(self.engine.probes_used, self._r.size - 1)  # past the schedule (a capped end): repeat its last
        return self._r[n], self._c[n]


#: The parameters of a static schedule (:func:`static_schedule_of`), in the order the training searches them.
SCHEDULE_PARAMS = ("first", "last", "growth", "g", "f")


def static_schedule_of(params: dict[str, float], budget: float, r_min: float, r_max: float, cost: Any,
                       integer: bool = True) -> list[tuple[float, float]]:
    """A fixed schedule ``[(r, c), ...]`` from its parameters: the levels ``r_j = first growth^j`` up to ``last``
    (the last level is ``last``; within ``[r_min, r_max]``, whole and distinct when ``integer``), level ``j`` of ``K``
    repeated ``M_j = max(1, round(g + f (K - 1 - j)))`` times at the phases ``pi m / M_j`` (Higgins-Berry's form,
    with its ``k = 2^j`` free), ``K`` the most levels that fit ``budget``; what is left is spent at the last level,
    its phases cycling on (a probe that asks for more than is left is capped by the env)."""
    unknown = set(params) ^ set(SCHEDULE_PARAMS)
    if unknown:
        raise ValueError(f"a static schedule's parameters are {list(SCHEDULE_PARAMS)}, got {sorted(params)}")
    first, last = (min(max(float(params[key]), r_min), r_max) for key in ("first", "last"))
    growth, g, f = (float(params[key]) for key in ("growth", "g", "f"))
    if not (growth > 1.0 and g >= 1.0 and f >= 0.0 and last >= first):
        raise ValueError(f"a static schedule needs growth > 1, g >= 1, f >= 0 and last >= first; got {params}")
    ladder = [first * growth**j for j in range(int(math.log(last / first) / math.log(growth)) + 1)]
    if ladder[-1] < last * (1 - 1e-12):
        ladder.append(last)
    if integer:
        ladder = sorted({float(max(1, round(r))) for r in ladder})
    best: list[tuple[float, float]] = []
    for levels in range(1, len(ladder) + 1):
        reps = [max(1, round(g + f * (levels - 1 - j))) for j in range(levels)]
        probes = [(ladder[j], math.pi * m / reps[j]) for j in range(levels) for m in range(reps[j])]
        if float(np.sum(cost(np.array([r for r, _ in probes])))) > budget:
            break
        best = probes
    if not best:  # not even one probe of the first level fits: the budget in one (capped) probe
        return [(ladder[0], 0.0)]
    top, reps = best[-1][0], max(1, round(g))  # the last level's M_(K-1)
    top_cost = float(cost(np.array([top]))[0])
    extra = int((budget - float(np.sum(cost(np.array([r for r, _ in best]))))) // top_cost)
    return best + [(top, math.pi * (m % reps) / reps) for m in range(extra)]


class SigmaInverseAgent(ResourceAgent):
    """``r = 1 / sigma``, inverted at the estimate (see the module docstring)."""

    name = "sigma_inverse"

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        estimate, sigma = self._estimate_and_sigma()
        r = np.clip(1.0 / sigma, self.engine.r_min, self.engine.r_max)
        if self.engine.integer:
            r = np.rint(r)
        return r, math.pi / 2 - r * estimate


class _QInferHeuristicAgent(ResourceAgent):
    """An agent that asks a QInfer heuristic for each row's ``(t, x_)``: ``r = t``, inverted at ``x_``."""

    def __init__(self, env: Any, seed: int = 0):
        super().__init__(env, seed)
        from interferometer_gym.qinfer_adapter import ResourceUpdater

        self.updaters = [ResourceUpdater(self.engine, row, self.rng) for row in range(self.engine.n_envs)]
        self.heuristics = [self.make_heuristic(u) for u in self.updaters]

    def make_heuristic(self, updater: Any) -> Any:
        raise NotImplementedError

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        r, c = np.empty(self.engine.n_envs), np.empty(self.engine.n_envs)
        for row, heuristic in enumerate(self.heuristics):
            eps = heuristic()
            t = float(np.clip(eps["t"][0], self.engine.r_min, self.engine.r_max))
            r[row] = float(np.rint(t)) if self.engine.integer else t
            c[row] = -r[row] * float(np.ravel(eps["x_"][0])[0])  # QInfer's inversion: cos(r (phi - x_))
        return r, c


class PGHAgent(_QInferHeuristicAgent):
    name = "pgh"

    def make_heuristic(self, updater: Any) -> Any:
        import qinfer

        return qinfer.PGH(updater, inv_field="x_", t_field="t", maxiters=100)


class ExpSparseAgent(_QInferHeuristicAgent):
    """QInfer's ``ExpSparseHeuristic``, ``t_n = A b^n`` (``A = r_min``, ``b = 9/8``, QInfer's default), inverted at
    the current estimate."""

    name = "exp_sparse"

    def make_heuristic(self, updater: Any) -> Any:
        import qinfer

        return qinfer.ExpSparseHeuristic(updater, scale=self.engine.r_min, t_field="t",
                                         other_fields={"x_": 0.0})

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        r, _ = super().controls()
        return r, math.pi / 2 - r * self.engine.estimate()


class _GreedyDesignAgent(ResourceAgent):
    """A greedy design rule over a grid of multipliers and phases: each probe the ``(r, c)`` of the most expected
    gain (:meth:`_expected_gain`) per unit resource, among the candidates that fit what is left; on a circle only
    ``k <= reach / sigma_H`` (:data:`REACH`)."""

    def __init__(self, env: Any, seed: int = 0, reach: float | None = REACH):
        super().__init__(env, seed)
        e = self.engine
        self.reach = None if reach is None else check_float("reach", reach, low=0.0, low_open=True)
        self.phases = np.pi * np.arange(N_PHASES) / N_PHASES
        if e.integer:
            self.multipliers = np.arange(int(e.r_min), int(e.r_max) + 1, dtype=np.float64)
        else:
            self.multipliers = np.geomspace(e.r_min, e.r_max, N_TIMES)
        self._a, self._b = e.fringe(self.multipliers)  # (R, D)
        self._k = self.multipliers.astype(np.int64)
        self._cost = e.cost(self.multipliers)

    def controls(self) -> tuple[np.ndarray, np.ndarray]:
        e = self.engine
        r, c = np.empty(e.n_envs), np.empty(e.n_envs)
        for row in range(e.n_envs):
            # the candidates that fit what is left (the multipliers ascend; at least the smallest)
            n = max(1, int(np.searchsorted(self._cost, e.resource_left[row], side="right")))
            if self.reach is not None and e.circular:  # only multipliers whose fringe the posterior spans
                sigma = math.sqrt(max(float(e.holevo_variance()[row]), 1e-300))
                n = max(1, min(n, int(np.searchsorted(self.multipliers, self.reach / sigma, side="right"))))
            gain = self._expected_gain(row, n) / self._cost[:n, None]
            i, j = np.unravel_index(int(np.argmax(gain)), gain.shape)
            r[row], c[row] = self.multipliers[i], self.phases[j]
        return r, c

    def _expected_gain(self, row: int, n: int) -> np.ndarray:
        """The expected gain of the first ``n`` multipliers at every phase, shape ``(n, C)``."""
        raise NotImplementedError


class BayesRiskAgent(_GreedyDesignAgent):
    """The greedy Bayes-risk rule per unit resource (see the module docstring)."""

    name = "bayes_risk"

    def _expected_gain(self, row: int, n: int) -> np.ndarray:
        """The expected drop of the posterior spread for the first ``n`` multipliers and every phase, ``(n, C)``."""
        post = self.engine.posterior
        a, b = self._a[:n], self._b[:n]
        if self.engine.circular:
            return post.expected_sharpness(row, self._k[:n], self.phases, a, b) - abs(post.coef[row, 1])
        w, x = post.weights[row], post.points
        variance = float(np.sum(w * x * x) - np.sum(w * x) ** 2)
        return variance - post.expected_variance(row, self.multipliers[:n], self.phases, a, b)


#: The entropy series' tail beyond the harmonics the information-gain rule keeps is below this (nats).
ENTROPY_TAIL = 1e-9
#: At most this many harmonics of the entropy series on a box (Ramsey): there the posterior's moments do not end, and
#: an undamped fringe's series decays only as ``m^-3`` (its tail at 256 below ``1e-6`` nats).
MAX_BOX_HARMONICS = 256


def entropy_series(a: np.ndarray, b: np.ndarray, n_harmonics: int) -> tuple[np.ndarray, np.ndarray]:
    """The cosine coefficients ``h[i, m]``, ``m = 0..n_harmonics``, of each candidate's outcome entropy
    ``h_i(theta) = -sum_d p_d log p_d``, ``p_d = a[i, d] + b[i, d] cos theta`` (``h = h_0 + 2 sum_m h_m cos m theta``),
    by an FFT on a grid fine enough that aliasing stays below :data:`ENTROPY_TAIL`; and per candidate the harmonics
    to keep, the fewest whose tail ``2 sum_{m > M} |h_m|`` is below :data:`ENTROPY_TAIL` (at most ``n_harmonics``)."""
    n_points = max(4096, 8 * 2 ** math.ceil(math.log2(n_harmonics + 1)))
    theta = 2 * np.pi * np.arange(n_points) / n_points
    pairs, inverse = np.unique(np.concatenate([a, b], axis=1), axis=0, return_inverse=True)
    h = np.empty((len(pairs), n_harmonics + 1))
    counts = np.empty(len(pairs), dtype=np.int64)
    n_out = a.shape[1]
    for u, pair in enumerate(pairs):
        p = pair[None, :n_out] + pair[None, n_out:] * np.cos(theta)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            entropy = -np.sum(np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0), axis=1)
        h[u] = (np.fft.rfft(entropy).real / n_points)[:n_harmonics + 1]
        tail = 2 * np.cumsum(np.abs(h[u, ::-1]))[::-1]  # tail[m] = 2 sum_{m' >= m} |h_m'|
        counts[u] = next((m - 1 for m in range(1, n_harmonics + 1) if tail[m] < ENTROPY_TAIL), n_harmonics)
    return h[inverse.ravel()], counts[inverse.ravel()]


class InfoGainAgent(_GreedyDesignAgent):
    """The greedy information-gain rule per unit resource (see the module docstring)."""

    name = "info_gain"

    def __init__(self, env: Any, seed: int = 0, reach: float | None = REACH):
        super().__init__(env, seed, reach)
        e = self.engine
        top = int(e.budget) if e.circular else MAX_BOX_HARMONICS  # on a circle no moment beyond the budget
        self._h, counts = entropy_series(self._a, self._b, top)
        self._counts = np.minimum(counts, top // self._k) if e.circular else counts

    def _expected_gain(self, row: int, n: int) -> np.ndarray:
        """The mutual information between the outcome and the parameter for the first ``n`` multipliers and every
        phase, ``(n, C)``."""
        post = self.engine.posterior
        r = self._k[:n] if self.engine.circular else self.multipliers[:n]
        return post.expected_information(row, r, self.phases, self._a[:n], self._b[:n], self._h[:n],
                                         self._counts[:n])
