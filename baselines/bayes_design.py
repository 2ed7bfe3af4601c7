"""Greedy Bayesian experiment design on the env's own particle cloud: Bayes risk and information gain.

These are the agents an experimentalist would pick instead of RL (QInfer's ``ExperimentDesigner``,
optbayesexpt). Before every probe they score candidate controls ``c_j`` on the filter's cloud
(particles ``x_m``, weights ``w_m``), read through the env's read-only ``belief`` view, with the outcome
probabilities ``P(d | x_m + c_j)`` of the env's own likelihood proxy
(:meth:`~interferometer_gym.likelihoods.LikelihoodProxy.outcome_probabilities`), and take the best:

- ``bayes_risk`` (:class:`BayesRiskAgent`): the smallest expected posterior covariance trace after the
  probe, ``E_d Tr Cov(phi | d, c_j)`` (:func:`interferometer_gym.design.expected_posterior_trace`);
  with ``lookahead=2`` it looks one probe further (below).
- ``info_gain`` (:class:`InfoGainAgent`): the largest mutual information between the outcome and the
  phases (:func:`interferometer_gym.design.information_gain`).

Unlike Fisher-greedy, which takes the Fisher information at the estimate, the score sums over the
whole cloud, so it sees a bimodal posterior: each probe's likelihood is symmetric about
``phi = -c`` (``P(d | theta) = P(d | -theta)``), which leaves a twin ``-phi - 2c`` of the truth, and a
candidate that splits the twins scores better than one that keeps them.

**Candidates** (``1 + 2 len(offsets) + n_candidates`` per env and probe), in this order:

1. ``c = -estimate + s std`` for the offsets ``s`` in ``0, +a_1, -a_1, +a_2, -a_2, ...`` (``offsets``,
   in posterior standard deviations per phase), the sign of every ``a`` flipped on odd probes. The
   probe at ``theta = phi + c`` near zero carries the most Fisher information; an offset of the order
   of the posterior width moves the estimate and the twins (the env's ``action="relative"``,
   :func:`interferometer_gym.envs.actions.relative_controls`). Both signs are candidates; the flip makes ties (a
   symmetric posterior) go to alternating signs, which moves the twins every probe.
2. ``n_candidates`` controls uniform in the control range, drawn afresh for every probe from the
   agent's seeded generator (they keep a search that the structured ones would miss).

Structured controls outside the control range are wrapped onto it when it spans the whole circle
(MZ) and otherwise clipped to its edge (FourArm's ``[-pi, 0]``): part of the construction, so every
candidate is a valid control. Ties (scores equal to ``1e-9`` relative) go to the first candidate.

**Lookahead** (``lookahead=2``, Bayes risk only): the ``lookahead_candidates`` best one-step candidates
are scored by ``E_d1 min_c2 E_d2 Tr Cov(phi | d1, c1, d2, c2)``, the second probe chosen greedily from
the same candidates; the probabilities are reused, the reduction runs ``lookahead_candidates x D`` times.

Belief-aware: the agent reads ``env.unwrapped.belief`` of the env it is bound to. ``make_agent`` binds
it to the env it is made for, and :func:`interferometer_gym.evaluation.rollout_info` calls
:meth:`CloudDesignAgent.bind` with every vector env it creates, so ``evaluate`` works unchanged.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from interferometer_gym.design import (
    expected_posterior_trace,
    expected_posterior_trace_from_amplitudes,
    information_gain,
)

from .agents import (
    Agent,
    controls_from_actions,
    env_metadata,
    native_env,
    observation_dim,
    restore_rng,
    rng_state_array,
    variant_kwargs,
)

__all__ = ["DEFAULT_OFFSETS", "BayesRiskAgent", "CloudDesignAgent", "InfoGainAgent", "structured_controls"]

#: Offsets of the structured candidates from ``c = -estimate``, in posterior standard deviations.
DEFAULT_OFFSETS = (0.5, 1.0, 2.0, 4.0)

#: Probabilities (candidates x outcomes x particles) scored per chunk of rows: 8 MB, so a chunk stays in cache.
CHUNK_VALUES = 2**20


def structured_controls(estimate: np.ndarray, std: np.ndarray, probes_used: np.ndarray, offsets: np.ndarray,
                        family: Any) -> np.ndarray:
    """The structured candidates ``(n, 1 + 2 len(offsets), k)`` of the module docstring, inside the control range."""
    sign = np.where(probes_used % 2 == 0, 1.0, -1.0)[:, None]  # (n, 1)
    signed = np.stack([offsets, -offsets], axis=-1).reshape(-1)  # +a1, -a1, +a2, -a2, ...
    steps = np.concatenate([np.zeros((sign.shape[0], 1)), sign * signed], axis=1)  # (n, S)
    controls = -estimate[:, None, :] + steps[:, :, None] * std[:, None, :]
    low, high = family.control_low, family.control_high
    if np.all(high - low >= 2 * np.pi - 1e-9):  # a whole circle: wrap
        controls = low + np.mod(controls - low, 2 * np.pi)
    return np.clip(controls, low, high)


class CloudDesignAgent(Agent):
    """Greedy experiment design on the bound env's particle cloud (see the module docstring).

    Subclasses set ``name``, ``utility`` (the design score) and ``maximise``.
    """

    utility: ClassVar[Any]
    maximise: ClassVar[bool]

    def __init__(self, env: Any, n_candidates: int = 32, offsets: Any = DEFAULT_OFFSETS, seed: int = 0,
                 lookahead: int = 1, lookahead_candidates: int = 4, *, metadata: dict[str, Any] | None = None):
        for name, value, least in (("n_candidates", n_candidates, 0),
                                   ("lookahead_candidates", lookahead_candidates, 1)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise ValueError(f"{name} must be an integer >= {least}, got {value!r}")
        offsets = np.asarray(offsets, dtype=float).reshape(-1)
        if not (np.all(np.isfinite(offsets)) and np.all(offsets > 0)):
            raise ValueError(f"offsets must be positive finite numbers (posterior standard deviations), got {offsets}")
        if lookahead not in (1, 2):
            raise ValueError(f"lookahead must be 1 (greedy) or 2 (two-step), got {lookahead!r}")
        if lookahead == 2 and self.maximise:
            raise ValueError(f"lookahead=2 is implemented for the Bayes risk only, not for {self.name!r}")
        self.n_candidates, self.offsets = int(n_candidates), offsets
        self.lookahead, self.lookahead_candidates = int(lookahead), int(lookahead_candidates)
        self.family = native_env(env).variant.family
        self.rng = np.random.default_rng(seed)
        self._buffers: tuple[np.ndarray, np.ndarray] | None = None
        self.bind(env)
        meta = {**env_metadata(env), "seed": seed, "budget": 0, "n_candidates": self.n_candidates,
                "offsets": offsets.tolist(), "lookahead": self.lookahead,
                "lookahead_candidates": self.lookahead_candidates}
        super().__init__(observation_dim(env), self.family.n_phases, {**meta, **(metadata or {})})

    def bind(self, env: Any) -> None:
        """Act on ``env`` (single or native vector env, wrapped or not) from now on: read its belief."""
        inner = native_env(env)
        if inner.variant.family != self.family:
            raise ValueError(f"{type(self).__name__} was made for the {self.family.name} family, "
                             f"not {inner.variant.family.name}")
        self.env = inner

    # -- candidates and scores --------------------------------------------------------------------
    def candidate_controls(self, obs: np.ndarray, belief: Any) -> np.ndarray:
        """The candidates ``(n, 1 + 2 len(offsets) + n_candidates, k)`` for observations ``(n, obs_dim)``."""
        k = self.action_dim
        std = np.sqrt(np.maximum(np.diagonal(belief.covariance, axis1=1, axis2=2), 0.0))
        probes_used = np.rint(obs[:, k] * self.env.n_probes).astype(np.int64)
        structured = structured_controls(belief.mean, std, probes_used, self.offsets, self.family)
        drawn = controls_from_actions(self.family, self.rng.uniform(-1.0, 1.0, (obs.shape[0], self.n_candidates, k)))
        return np.concatenate([structured, drawn], axis=1)

    def scores(self, belief: Any, controls: np.ndarray) -> np.ndarray:
        """The design score ``(n, K)`` of every candidate (lower is better for the Bayes risk)."""
        n_envs, n_particles = belief.weights.shape
        per_row = (controls.shape[1], belief.proxy.n_outcomes, n_particles)
        chunk = min(n_envs, max(1, CHUNK_VALUES // int(np.prod(per_row))))
        out = np.empty(controls.shape[:2])
        for start in range(0, n_envs, chunk):
            rows = slice(start, min(start + chunk, n_envs))
            particles, weights = belief.particles[rows], belief.weights[rows]
            one_step = self.score_chunk(belief.proxy, particles, weights, controls[rows])
            out[rows] = one_step if self.lookahead == 1 else self._two_step(belief.proxy, particles, weights,
                                                                            controls[rows], one_step)
        return out

    def buffers(self, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Two scratch arrays of at least ``shape``'s size, reused every probe: fresh megabytes per call cost
        more in page faults than the kernels."""
        size = int(np.prod(shape))
        if self._buffers is None or self._buffers[0].size < size:
            self._buffers = (np.empty(size), np.empty(size))
        return self._buffers[0][:size].reshape(shape), self._buffers[1][:size].reshape(shape)

    def probabilities(self, proxy: Any, particles: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """``P(d | x_m + c_j)`` ``(n, K, D, M)`` of one chunk of rows, in the first scratch buffer."""
        shape = (particles.shape[0], controls.shape[1], proxy.n_outcomes, particles.shape[1])
        return proxy.outcome_probabilities(particles, controls, out=self.buffers(shape)[0])

    def score_chunk(self, proxy: Any, particles: np.ndarray, weights: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """The utility ``(n, K)`` (or ``(n, R, K)`` for ``weights`` ``(n, R, M)``) of one chunk of rows."""
        return self.utility(self.probabilities(proxy, particles, controls), weights, particles)

    def _two_step(self, proxy: Any, particles: np.ndarray, weights: np.ndarray, controls: np.ndarray,
                  one_step: np.ndarray) -> np.ndarray:
        """Two-step Bayes risk of the best ``lookahead_candidates`` candidates; the others score ``inf``."""
        n, n_particles = weights.shape
        top = np.argsort(one_step, axis=1, kind="stable")[:, : self.lookahead_candidates]  # (n, L)
        rows = np.arange(n)[:, None]
        first = self.probabilities(proxy, particles, np.ascontiguousarray(controls[rows, top]))
        joint = weights[:, None, None, :] * first  # w_m P(d1 | x_m + c1), (n, L, D, M)
        evidence = joint.sum(axis=-1)  # P(d1 | c1)
        posterior = np.where(evidence[..., None] > 0, joint / np.where(evidence > 0, evidence, 1.0)[..., None],
                             weights[:, None, None, :])
        second = self.score_chunk(proxy, particles, posterior.reshape(n, -1, n_particles), controls)  # (n, L D, K)
        best_second = second.min(axis=-1).reshape(evidence.shape)
        out = np.full(one_step.shape, np.inf)
        out[rows, top] = (evidence * best_second).sum(axis=-1)
        return out

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        belief = self.env.belief
        k = self.action_dim
        if belief.mean.shape[0] != obs.shape[0] or not np.allclose(obs[:, :k], belief.mean, atol=1e-4):
            raise ValueError(f"{type(self).__name__} is bound to an env with {belief.mean.shape[0]} rows whose "
                             f"estimates are not these observations'; call agent.bind(env) with the env it acts in")
        controls = self.candidate_controls(obs, belief)
        score = self.scores(belief, controls)
        if self.maximise:
            score = -score
        best = score.min(axis=1, keepdims=True)
        tied = score <= best + 1e-9 * np.abs(best)  # ties up to rounding go to the first candidate
        chosen = controls[np.arange(obs.shape[0]), np.argmax(tied, axis=1)]
        low, high = self.family.control_low, self.family.control_high
        return np.clip(2.0 * (chosen - low) / (high - low) - 1.0, -1.0, 1.0)  # inverse of the env's action map

    # -- saving -----------------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        return {"rng_state": rng_state_array(self.rng)}

    @classmethod
    def from_arrays(cls, metadata: dict[str, Any], arrays: dict[str, np.ndarray], env: Any = None) -> CloudDesignAgent:
        if env is None:  # the belief comes from an env: build one of the variant (bind to the real one later)
            env = gym.make(metadata["env_id"], **variant_kwargs(metadata))
        agent = cls(env, int(metadata["n_candidates"]), metadata["offsets"], metadata.get("seed", 0),
                    int(metadata["lookahead"]), int(metadata["lookahead_candidates"]), metadata=metadata)
        restore_rng(agent.rng, arrays["rng_state"])
        return agent


class BayesRiskAgent(CloudDesignAgent):
    """Greedy in the expected posterior covariance trace after the next probe (QInfer's Bayes risk, ``Q = 1``).

    Where the proxy's probabilities are squared amplitudes (the ideal four-arm likelihood:
    ``LikelihoodProxy.amplitude_factors``), the score comes from moment matrices of the cloud
    (:func:`interferometer_gym.design.expected_posterior_trace_from_amplitudes`), equal to the
    per-particle score to rounding and several times cheaper; otherwise from the probabilities.
    """

    name = "bayes_risk"
    utility = staticmethod(expected_posterior_trace)
    maximise = False

    def score_chunk(self, proxy: Any, particles: np.ndarray, weights: np.ndarray, controls: np.ndarray) -> np.ndarray:
        factors = proxy.amplitude_factors(particles, controls)
        if factors is None:
            return super().score_chunk(proxy, particles, weights, controls)
        return expected_posterior_trace_from_amplitudes(*factors, weights, particles)


class InfoGainAgent(CloudDesignAgent):
    """Greedy in the expected information gain of the next probe (optbayesexpt's utility)."""

    name = "info_gain"
    utility = staticmethod(information_gain)
    maximise = True

    def score_chunk(self, proxy: Any, particles: np.ndarray, weights: np.ndarray, controls: np.ndarray) -> np.ndarray:
        probs = self.probabilities(proxy, particles, controls)
        return self.utility(probs, weights, particles, work=self.buffers(probs.shape)[1])
