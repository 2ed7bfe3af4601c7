"""Surrogate likelihood (beyond the paper): a small smooth network ``P(d | theta)`` fitted to calibration counts.

Input features are periodic, ``(cos h theta_i, sin h theta_i)`` for each phase and harmonics
``h = 1..H`` (default ``H = 2``: the ideal four-arm probabilities are trigonometric polynomials of
low degree, and the second harmonic halves the fitting error for the same training time), then ``tanh`` hidden
layers and a softmax over the ``D`` outcomes. It is trained by the count-weighted cross-entropy
``-sum_j sum_d counts[j, d] log P(d | theta_j) / sum counts`` (the exact likelihood of the recorded
events), with Adam on the full table and a cosine-decayed learning rate.

Unlike the table proxies it is smooth and defined everywhere, so it works with free particles and
Liu-West resampling, and it offers :meth:`SurrogateLikelihood.probabilities`,
:meth:`~SurrogateLikelihood.probability_gradients` (analytic, forward-mode through the layers) and
:meth:`~SurrogateLikelihood.fisher_information` for Fisher-greedy agents. At env-step time it runs
on NumPy with the exported weights (trained in float32; the filter's ``__call__`` runs in float32,
everything else in float64); torch is imported only to train.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..likelihoods import LikelihoodProxy
from .network_file import load_network, save_network

__all__ = ["SurrogateLikelihood", "total_variation"]

FILE_KIND = "interferometer_gym.SurrogateLikelihood"
#: Settings evaluated per block: keeps the temporaries in cache.
CHUNK = 8192


def total_variation(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Total-variation distance ``sum_d |p_d - q_d| / 2`` over the last axis."""
    return 0.5 * np.abs(np.asarray(p) - np.asarray(q)).sum(axis=-1)


def _features(theta: np.ndarray, harmonics: int) -> np.ndarray:
    """``cos(h theta_i), sin(h theta_i)`` for ``h = 1..harmonics``, shape ``(..., 2 k harmonics)``."""
    angles = np.concatenate([h * theta for h in range(1, harmonics + 1)], axis=-1)
    return np.concatenate([np.cos(angles), np.sin(angles)], axis=-1)


class SurrogateLikelihood(LikelihoodProxy):
    """A trained network ``P(d | theta)`` as a likelihood proxy (see the module docstring).

    Build one with :meth:`train` or :meth:`load`; ``weights[i]`` has shape (out, in).
    """

    def __init__(self, weights: list[np.ndarray], biases: list[np.ndarray], metadata: dict[str, Any]):
        self.weights = [np.asarray(w, dtype=float) for w in weights]
        self.biases = [np.asarray(b, dtype=float) for b in biases]
        self._weights_t = [np.ascontiguousarray(w.T) for w in self.weights]
        self._weights32 = [w.astype(np.float32) for w in self._weights_t]
        self._biases32 = [b.astype(np.float32) for b in self.biases]
        self.metadata = dict(metadata)
        self.harmonics = int(self.metadata["harmonics"])
        self.n_phases = self.weights[0].shape[1] // (2 * self.harmonics)
        self.n_outcomes = self.weights[-1].shape[0]

    @property
    def family(self) -> str:
        return self.metadata["family"]

    # -- training ---------------------------------------------------------------------------------
    @classmethod
    def train(cls, data: Any, seed: int = 0, hidden: tuple[int, ...] = (64, 64), harmonics: int = 2, steps: int = 6000,
              learning_rate: float = 5e-3, threads: int | None = None, progress: bool = True) -> SurrogateLikelihood:
        """Fit to a :class:`~interferometer_gym.calibration.CalibrationData` (full-batch Adam, cosine decay).

        ``seed`` fixes the initial weights (a local ``torch.Generator``); ``threads`` sets torch's
        intra-op threads during training (default 1; restored afterwards).
        """
        import torch
        from tqdm.auto import tqdm

        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise TypeError(f"seed must be an integer, got {seed!r}")
        if isinstance(harmonics, bool) or not isinstance(harmonics, (int, np.integer)) or harmonics < 1:
            raise ValueError(f"harmonics must be a positive integer, got {harmonics!r}")
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        counts = np.asarray(data.counts, dtype=float)
        previous_threads = torch.get_num_threads()
        torch.set_num_threads(int(threads or 1))
        try:
            gen = torch.Generator().manual_seed(int(seed))
            k, n_outcomes = data.n_phases, data.n_outcomes
            sizes = (2 * k * harmonics, *hidden, n_outcomes)
            layers = [torch.nn.Linear(a, b, dtype=torch.float32) for a, b in itertools.pairwise(sizes)]
            for layer in layers:
                torch.nn.init.xavier_normal_(layer.weight, generator=gen)
                torch.nn.init.zeros_(layer.bias)
            blocks: list[torch.nn.Module] = []
            for layer in layers[:-1]:
                blocks += [layer, torch.nn.Tanh()]
            net = torch.nn.Sequential(*blocks, layers[-1])
            x = torch.from_numpy(_features(np.asarray(data.settings, dtype=float), harmonics).astype(np.float32))
            weight = torch.from_numpy((counts / counts.sum()).astype(np.float32))
            optimiser = torch.optim.Adam(net.parameters(), lr=learning_rate)
            schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=int(steps), eta_min=learning_rate / 100)
            losses = []
            start = time.perf_counter()
            for _ in tqdm(range(int(steps)), desc="training surrogate", unit="step", disable=not progress):
                loss = -(weight * torch.log_softmax(net(x), dim=1)).sum()
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                schedule.step()
                losses.append(float(loss.detach()))
            seconds = time.perf_counter() - start
        finally:
            torch.set_num_threads(previous_threads)
        metadata = {
            "family": data.metadata["family"],
            "outcome_labels": list(data.outcome_labels),
            "data": {key: data.metadata.get(key) for key in ("device", "repetitions", "seed", "low", "high",
                                                             "points_per_axis", "periodic")},
            "seed": int(seed),
            "harmonics": int(harmonics),
            "training": {"steps": int(steps), "hidden": list(hidden), "learning_rate": float(learning_rate),
                         "seconds": seconds, "final_loss": losses[-1], "loss_every_100": losses[::100]},
        }
        return cls([layer.weight.detach().numpy().copy() for layer in layers],
                   [layer.bias.detach().numpy().copy() for layer in layers], metadata)

    # -- evaluation -------------------------------------------------------------------------------
    def _check(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        if theta.ndim == 0 or theta.shape[-1] != self.n_phases:
            raise ValueError(f"theta must have shape (..., {self.n_phases}), got {theta.shape}")
        return theta

    def _log_probabilities(self, theta: np.ndarray, single: bool = False) -> np.ndarray:
        """``log P(d | theta)``, shape ``(..., D)``, in blocks of at most :data:`CHUNK` settings.

        Blocks keep the temporaries small, and never straddle two rows of the second-last axis
        (one env's particles), so a row's values do not depend on how many rows are evaluated
        together (vector env == single env bit for bit). ``single=True`` computes in float32 (the
        filter's path: several times faster, relative error ~1e-6).
        """
        weights, biases = (self._weights32, self._biases32) if single else (self._weights_t, self.biases)
        flat = theta.reshape(-1, self.n_phases)
        row = theta.shape[-2] if theta.ndim >= 2 and theta.shape[-2] > 0 else max(flat.shape[0], 1)
        out = np.empty((flat.shape[0], self.n_outcomes))
        for row_start in range(0, flat.shape[0], row):
            for start in range(row_start, row_start + row, CHUNK):
                stop = min(start + CHUNK, row_start + row)
                x = _features(flat[start:stop], self.harmonics).astype(weights[0].dtype)
                for w_t, b in zip(weights[:-1], biases[:-1]):
                    x = np.tanh(x @ w_t + b)
                logits = x @ weights[-1] + biases[-1]
                logits -= logits.max(axis=-1, keepdims=True)
                out[start:stop] = logits - np.log(np.exp(logits).sum(axis=-1, keepdims=True))
        return out.reshape(theta.shape[:-1] + (self.n_outcomes,))

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        """``P(d | theta)`` for every outcome, shape ``(..., D)`` (float64)."""
        return np.exp(self._log_probabilities(self._check(theta)))

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        theta = self._check(theta)
        outcomes = np.asarray(outcomes, dtype=np.int64)
        if outcomes.shape != theta.shape[:1] or np.any((outcomes < 0) | (outcomes >= self.n_outcomes)):
            raise ValueError(f"outcomes must be {theta.shape[0]} integers in [0, {self.n_outcomes}), got {outcomes}")
        logp = self._log_probabilities(theta, single=True)
        return np.exp(np.take_along_axis(logp, outcomes.reshape((-1,) + (1,) * (logp.ndim - 1)), axis=-1)[..., 0])

    def probability_gradients(self, theta: np.ndarray) -> np.ndarray:
        """``dP(d | theta) / dtheta_i``, shape ``(..., D, k)`` (analytic, forward mode)."""
        theta = self._check(theta)
        k = self.n_phases
        x = _features(theta, self.harmonics)
        # d features / d theta: cos(h t) -> -h sin(h t), sin(h t) -> h cos(h t), each on its own phase.
        eye = np.eye(k)
        orders = np.repeat(np.arange(1, self.harmonics + 1), k)  # harmonic of each angle column
        angles = np.concatenate([h * theta for h in range(1, self.harmonics + 1)], axis=-1)
        d_angle = orders[:, None] * np.tile(eye, (self.harmonics, 1))  # (k H, k)
        jac = np.concatenate([-np.sin(angles)[..., :, None] * d_angle, np.cos(angles)[..., :, None] * d_angle], axis=-2)
        for w_t, b in zip(self._weights_t[:-1], self.biases[:-1]):
            x = np.tanh(x @ w_t + b)
            jac = (1.0 - x * x)[..., :, None] * np.einsum("oi,...ik->...ok", w_t.T, jac)
        logits = x @ self._weights_t[-1] + self.biases[-1]
        jac = np.einsum("oi,...ik->...ok", self.weights[-1], jac)
        probs = np.exp(logits - logits.max(axis=-1, keepdims=True))
        probs /= probs.sum(axis=-1, keepdims=True)
        # softmax Jacobian: dP_d = P_d (dz_d - sum_e P_e dz_e)
        mean_jac = np.einsum("...e,...ek->...k", probs, jac)
        return probs[..., :, None] * (jac - mean_jac[..., None, :])

    def fisher_information(self, theta: np.ndarray) -> np.ndarray:
        """Classical Fisher information ``sum_d dP_d dP_d^T / P_d``, shape ``(..., k, k)``."""
        grads = self.probability_gradients(theta)
        probs = self.probabilities(theta)
        return np.einsum("...di,...dj->...ij", grads / probs[..., :, None], grads)

    # -- files ------------------------------------------------------------------------------------
    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write weights and metadata to one ``.npz`` file; refuse to replace a file unless ``overwrite``."""
        return save_network(path, FILE_KIND, self.weights, self.biases, self.metadata, overwrite)

    @classmethod
    def load(cls, path: str | Path) -> SurrogateLikelihood:
        """Read a file written by :meth:`save`."""
        weights, biases, _, metadata = load_network(path, FILE_KIND)
        return cls(weights, biases, metadata)

    def __repr__(self) -> str:
        return f"SurrogateLikelihood(family={self.family!r}, data={self.metadata['data'].get('device')!r})"
