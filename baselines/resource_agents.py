"""The field's agents on the resource tasks (``MultiPassMZ-v0``, ``Ramsey-v0``; docs/design.md §17), registered
in the agent registry as the resource envs' agents (``baselines.catalog.RESOURCE_AGENTS``): ``make_agent(name, env)``
builds them.

Every agent answers SB3's ``predict(obs, state=None, episode_start=None, deterministic=True) -> (actions, state)``
for the env it was built on (single or native vector; through wrappers), one row of actions per env row. The
belief-aware ones read the env's exact posterior (``env.unwrapped.posterior``) and its budget, never the truth:

- ``random``: uniform actions.
- ``higgins_berry``: the non-adaptive Kitaev / Higgins-Berry schedule (Berry et al., PRA 80, 052114 (2009)):
  ``k = 2^j`` for ``j = 0..K-1``, each repeated ``M_j = G + F (K - 1 - j)`` times at the phases ``pi m / M_j``,
  ``K`` the largest that fits the budget (``G = 5``, ``F = 2``, their best non-adaptive choice); on Ramsey the
  times ``t_min 2^j`` likewise.
- ``sigma_inverse``: ``r = 1 / sigma`` (the posterior's standard deviation, Holevo's on a circle), inverted at the
  estimate (``c = pi / 2 - r estimate``: the fringe's steepest point there).
- ``pgh`` and ``exp_sparse``: QInfer's own ``PGH`` (particle guess heuristic, ``t = 1 / |x - x'|`` for two posterior
  samples, inverted at ``x``) and ``ExpSparseHeuristic`` (``t = A b^n``), run from the ``qinfer`` package through
  ``interferometer_gym.qinfer_adapter.ResourceUpdater`` (the exact posterior as a QInfer updater).
- ``bayes_risk``: the greedy Bayes-risk rule: the ``(r, c)`` of a grid of multipliers and phases that most
  lowers the expected posterior spread per unit resource (circular variance ``1 - |E e^{i phi}|`` on a circle,
  variance on a box); on a circle only ``k <= 1 / sigma_H`` (:data:`REACH`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from interferometer_gym.validation import check_float, check_seed

__all__ = ["REACH", "BayesRiskAgent", "ExpSparseAgent", "HigginsBerryAgent", "PGHAgent", "RandomAgent",
           "ResourceAgent", "SigmaInverseAgent", "schedule_of"]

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
        raise TypeError(f"expected a resource env (MultiPassMZ-v0, Ramsey-v0), got {env!r}")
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


class BayesRiskAgent(ResourceAgent):
    """The greedy Bayes-risk rule per unit resource (see the module docstring)."""

    name = "bayes_risk"

    def __init__(self, env: Any, seed: int = 0, reach: float | None = REACH):
        super().__init__(env, seed)
        e = self.engine
        self.reach = None if reach is None else check_float("reach", reach, low=0.0, low_open=True)
        self.phases = np.pi * np.arange(N_PHASES) / N_PHASES
        if e.integer:
            self.multipliers = np.arange(1, int(e.r_max) + 1, dtype=np.float64)
        else:
            self.multipliers = np.geomspace(e.r_min, e.r_max, N_TIMES)
        self._a, self._b = e.model.fringe(self.multipliers)  # (R, D)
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
        """The expected drop of the posterior spread for the first ``n`` multipliers and every phase, ``(n, C)``."""
        post = self.engine.posterior
        a, b = self._a[:n], self._b[:n]
        if self.engine.circular:
            return post.expected_sharpness(row, self._k[:n], self.phases, a, b) - abs(post.coef[row, 1])
        w, x = post.weights[row], post.points
        variance = float(np.sum(w * x * x) - np.sum(w * x) ** 2)
        return variance - post.expected_variance(row, self.multipliers[:n], self.phases, a, b)
