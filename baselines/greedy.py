"""Fisher-greedy: a myopic heuristic that picks the control maximising the next probe's information.

Among ``K`` candidate controls ``c``, drawn afresh for every probe from a generator seeded by
``seed``, it picks the one minimising
``Tr[(Cov^-1 + F_C(estimate + c))^-1]``, the posterior variance expected after one more probe in the
Gaussian approximation, with ``estimate`` and ``Cov`` read from the observation and ``F_C`` from the
env variant's ``fisher_information`` (the model for ``update="likelihood"``, compiled for the ideal four-arm
model, ``ModelLikelihood.fisher_information``; the surrogate network for
``"surrogate"``, and for the table updates ``"learned"``/``"frequency"`` the surrogate trained on the same
calibration data, read from its table where one applies: ``learned.surrogate_table``). The trace is
computed as ``Tr[(I + Cov F)^-1 Cov]``, which needs no ``Cov^-1`` and stays finite when the posterior
collapses; a compiled elimination computes it for every candidate of every env at once.

Why fresh candidates: with one fixed candidate set the greedy choice repeats the same control
while the estimate is steady, and probes at a single setting cannot resolve the ambiguous
(bimodal) posteriors of the four-arm device; the strict mean then grows with N. Redrawing them
reproduces the reference figures of docs/design.md §8.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numba
import numpy as np

from interferometer_gym.validation import check_positive_int, check_seed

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

__all__ = ["FisherGreedyAgent", "expected_variance", "observation_moments"]


@numba.njit(cache=True)
def _expected_variance(cov, fisher, out):  # pragma: no cover
    """``out[i] = Tr[(I + cov[i] fisher[i])^-1 cov[i]]`` by Gaussian elimination with partial pivoting.

    Compiled because the agent scores every candidate of every env at every probe (for k = 3 NumPy's
    batched ``solve`` costs several times this loop).
    """
    k = cov.shape[1]
    m = np.empty((k, k))
    x = np.empty((k, k))
    for i in range(cov.shape[0]):
        for r in range(k):
            for c in range(k):
                total = 1.0 if r == c else 0.0
                for j in range(k):
                    total += cov[i, r, j] * fisher[i, j, c]
                m[r, c] = total
                x[r, c] = cov[i, r, c]
        for col in range(k):
            pivot = col
            for r in range(col + 1, k):
                if abs(m[r, col]) > abs(m[pivot, col]):
                    pivot = r
            if pivot != col:
                for c in range(k):
                    m[col, c], m[pivot, c] = m[pivot, c], m[col, c]
                    x[col, c], x[pivot, c] = x[pivot, c], x[col, c]
            for r in range(col + 1, k):
                factor = m[r, col] / m[col, col]
                for c in range(col, k):
                    m[r, c] -= factor * m[col, c]
                for c in range(k):
                    x[r, c] -= factor * x[col, c]
        trace = 0.0
        for r in range(k - 1, -1, -1):  # back substitution; only the diagonal of the solution is needed
            for c in range(k):
                total = x[r, c]
                for j in range(r + 1, k):
                    total -= m[r, j] * x[j, c]
                x[r, c] = total / m[r, r]
            trace += x[r, r]
        out[i] = trace


def expected_variance(cov: np.ndarray, fisher: np.ndarray) -> np.ndarray:
    """``Tr[(Cov^-1 + F)^-1]`` computed as ``Tr[(I + Cov F)^-1 Cov]`` (no ``Cov^-1``); shapes broadcast.

    ``I + Cov F`` is similar to ``I + Cov^1/2 F Cov^1/2`` (eigenvalues >= 1 for positive semi-definite
    ``Cov`` and ``F``), so the elimination never meets a small pivot.
    """
    cov, fisher = np.broadcast_arrays(np.asarray(cov, dtype=float), np.asarray(fisher, dtype=float))
    k = cov.shape[-1]
    out = np.empty(cov.shape[:-2])
    _expected_variance(np.ascontiguousarray(cov.reshape(-1, k, k)), np.ascontiguousarray(fisher.reshape(-1, k, k)),
                       out.reshape(-1))
    return out


def observation_moments(obs: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Estimate ``(n, k)`` and covariance ``(n, k, k)`` from observations ``[estimate, probes used, Cov triu]``."""
    iu = np.triu_indices(k)
    cov = np.zeros((obs.shape[0], k, k))
    cov[:, iu[0], iu[1]] = obs[:, k + 1:]
    cov[:, iu[1], iu[0]] = obs[:, k + 1:]
    return obs[:, :k], cov


class FisherGreedyAgent(Agent):
    """Greedy in the expected posterior variance after the next probe (see the module docstring)."""

    name = "fisher_greedy"

    def __init__(self, env: Any, n_candidates: int = 128, seed: int = 0, *, metadata: dict[str, Any] | None = None):
        inner = native_env(env)
        self.fisher_information = inner.variant.fisher_information
        self.n_candidates = check_positive_int("n_candidates", n_candidates)
        seed = check_seed("seed", seed)
        self.family = inner.variant.family
        self.rng = np.random.default_rng(seed)
        meta = {**env_metadata(env), "seed": seed, "budget": 0, "n_candidates": self.n_candidates}
        super().__init__(observation_dim(env), self.family.n_phases, {**meta, **(metadata or {})})

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        k = self.action_dim
        candidates = self.rng.uniform(-1.0, 1.0, (obs.shape[0], self.n_candidates, k))
        controls = controls_from_actions(self.family, candidates)
        estimate, cov = observation_moments(obs, k)
        fisher = self.fisher_information(estimate[:, None, :] + controls)  # (n, K, k, k)
        score = expected_variance(cov[:, None], fisher)  # (n, K)
        # Scores equal up to rounding are ties (ideal MZ: F = 1 at every setting); candidates come in random
        # order, so taking the first tied one breaks ties at random instead of by rounding noise.
        tied = score <= score.min(axis=1, keepdims=True) * (1.0 + 1e-9)
        return candidates[np.arange(obs.shape[0]), np.argmax(tied, axis=1)]

    def arrays(self) -> dict[str, np.ndarray]:
        return {"rng_state": rng_state_array(self.rng)}

    @classmethod
    def from_arrays(cls, metadata: dict[str, Any], arrays: dict[str, np.ndarray], env: Any = None) -> FisherGreedyAgent:
        if env is None:  # the Fisher information comes from the env's proxy: rebuild the variant
            env = gym.make(metadata["env_id"], **variant_kwargs(metadata))
        agent = cls(env, int(metadata["n_candidates"]), metadata.get("seed", 0), metadata=metadata)
        restore_rng(agent.rng, arrays["rng_state"])
        return agent
