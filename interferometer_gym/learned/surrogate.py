"""Surrogate likelihood (beyond the paper): a small smooth network ``P(d | theta)`` fitted to calibration counts.

Input features (:class:`Features`) are periodic, ``(cos h theta_i, sin h theta_i)`` for each phase
and harmonics ``h = 1..H`` (default ``H = 2``: the ideal four-arm probabilities are trigonometric
polynomials of low degree, and the second harmonic halves the fitting error for the same training
time), plus by default the setting itself scaled over the grid range (for devices that are not
exactly periodic in the set phases, e.g. with heater crosstalk), then ``tanh`` hidden
layers and a softmax over the ``D`` outcomes. It is trained by the count-weighted cross-entropy
``-sum_j sum_d counts[j, d] log P(d | theta_j) / sum counts`` (the exact likelihood of the recorded
events), with Adam on the full table and a cosine-decayed learning rate.

Unlike the table proxies it is smooth and defined everywhere, so it works with free particles and
Liu-West resampling, and it offers :meth:`SurrogateLikelihood.probabilities`,
:meth:`~SurrogateLikelihood.probability_gradients` (analytic, forward-mode through the layers) and
:meth:`~SurrogateLikelihood.fisher_information` for Fisher-greedy agents. At env-step time it runs
on NumPy and the fixed-order dense layer of :mod:`.dense` with the exported weights (trained in float32;
the filter's ``__call__`` runs in float32, everything else in float64); torch is imported only to train.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import family_model
from ..likelihoods import LikelihoodProxy, probabilities_at_candidates
from ..validation import check_int, check_positive_int
from .dense import dense
from .network_file import load_network, network_file_problems, save_network
from .torch_threads import TORCH_MAX_SEED, torch_threads

__all__ = ["Features", "SurrogateLikelihood", "total_variation"]

FILE_KIND = "interferometer_gym.SurrogateLikelihood"
#: Settings evaluated per block: keeps the temporaries in cache.
CHUNK = 8192
TWO_PI = 2.0 * np.pi


def total_variation(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Total-variation distance ``sum_d |p_d - q_d| / 2`` over the last axis."""
    return 0.5 * np.abs(np.asarray(p) - np.asarray(q)).sum(axis=-1)


@dataclass(frozen=True)
class Features:
    """Input features of the surrogate, from the settings ``theta`` (shape ``(..., k)``).

    ``cos(h theta_i), sin(h theta_i)`` for ``h = 1..harmonics``, then, with ``linear``, the setting
    itself scaled to ``[-1, 1)`` over the grid range ``[low, high]`` (wrapped into ``[low, low + 2 pi)``
    on a periodic grid). The linear feature lets the network follow a device that is not exactly
    2 pi-periodic in the set phases (heater crosstalk mixes the set phases, so ``theta`` and
    ``theta + 2 pi`` differ), at the price of a jump at the grid's wrap point.
    """

    harmonics: int
    linear: bool
    low: float
    high: float
    periodic: bool

    def size(self, k: int) -> int:
        return k * (2 * self.harmonics + int(self.linear))

    def _linear(self, theta: np.ndarray) -> np.ndarray:
        t = self.low + np.mod(theta - self.low, TWO_PI) if self.periodic else theta
        return (2.0 * t - (self.low + self.high)) / (self.high - self.low)

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        angles = np.concatenate([h * theta for h in range(1, self.harmonics + 1)], axis=-1)
        parts = [np.cos(angles), np.sin(angles)] + ([self._linear(theta)] if self.linear else [])
        return np.concatenate(parts, axis=-1)

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """``d features / d theta``, shape ``(..., n_features, k)`` (the wrap jump has measure zero)."""
        k = theta.shape[-1]
        eye = np.eye(k)
        orders = np.repeat(np.arange(1, self.harmonics + 1), k)  # harmonic of each angle column
        angles = np.concatenate([h * theta for h in range(1, self.harmonics + 1)], axis=-1)
        d_angle = orders[:, None] * np.tile(eye, (self.harmonics, 1))  # (k H, k)
        parts = [-np.sin(angles)[..., :, None] * d_angle, np.cos(angles)[..., :, None] * d_angle]
        if self.linear:
            parts.append(np.broadcast_to(eye * (2.0 / (self.high - self.low)), (*theta.shape[:-1], k, k)))
        return np.concatenate(parts, axis=-2)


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
        self.features = Features(**self.metadata["features"])
        self.n_phases = int(self.metadata["n_phases"])
        self.n_outcomes = self.weights[-1].shape[0]

    @property
    def family(self) -> str:
        return self.metadata["family"]

    # -- training ---------------------------------------------------------------------------------
    @classmethod
    def train(cls, data: Any, seed: int = 0, hidden: tuple[int, ...] = (128, 128), harmonics: int = 2,
              linear: bool = True, steps: int = 6000, learning_rate: float = 5e-3, threads: int | None = None,
              progress: bool = True) -> SurrogateLikelihood:
        """Fit to a :class:`~interferometer_gym.calibration.CalibrationData` (full-batch Adam, cosine decay).

        Defaults (two tanh layers of 128, harmonics 1-2 plus the linear feature, 6000 steps) were
        chosen on the shipped FourArm grids (r = 1000): mean TV to the true likelihood 0.016 on the
        ideal device and 0.0195 on the imperfect chip, against 0.018 and 0.026 with 64 units and no
        linear feature (measured with ``scripts/calibrate.py``).

        ``seed`` fixes the initial weights (a local ``torch.Generator``); ``threads`` sets torch's
        intra-op threads during training (default 1; restored afterwards).
        """
        import torch
        from tqdm.auto import tqdm

        check_int("seed", seed, 0, TORCH_MAX_SEED)
        check_positive_int("harmonics", harmonics)
        check_positive_int("steps", steps)
        counts = np.asarray(data.counts, dtype=float)
        with torch_threads(threads):
            gen = torch.Generator().manual_seed(int(seed))
            k, n_outcomes = data.n_phases, data.n_outcomes
            grid = data.grid
            features = Features(int(harmonics), bool(linear), grid.low, grid.high, grid.periodic)
            sizes = (features.size(k), *hidden, n_outcomes)
            layers = [torch.nn.Linear(a, b, dtype=torch.float32) for a, b in itertools.pairwise(sizes)]
            for layer in layers:
                torch.nn.init.xavier_normal_(layer.weight, generator=gen)
                torch.nn.init.zeros_(layer.bias)
            blocks: list[torch.nn.Module] = []
            for layer in layers[:-1]:
                blocks += [layer, torch.nn.Tanh()]
            net = torch.nn.Sequential(*blocks, layers[-1])
            x = torch.from_numpy(features(np.asarray(data.settings, dtype=float)).astype(np.float32))
            weight = torch.from_numpy((counts / counts.sum()).astype(np.float32))
            optimiser = torch.optim.Adam(net.parameters(), lr=learning_rate)
            schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=int(steps),
                                                                  eta_min=learning_rate / 100)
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
        metadata = {
            "family": data.metadata["family"],
            "outcome_labels": list(data.outcome_labels),
            "data": {key: data.metadata.get(key) for key in ("device", "repetitions", "seed", "low", "high",
                                                             "points_per_axis", "periodic")},
            "seed": int(seed),
            "n_phases": int(k),
            "features": dataclasses.asdict(features),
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
                x = self.features(flat[start:stop]).astype(weights[0].dtype)
                for w_t, b in zip(weights[:-1], biases[:-1], strict=False):
                    x = np.tanh(dense(x, w_t, b))
                logits = dense(x, weights[-1], biases[-1])
                logits -= logits.max(axis=-1, keepdims=True)
                out[start:stop] = logits - np.log(np.exp(logits).sum(axis=-1, keepdims=True))
        return out.reshape((*theta.shape[:-1], self.n_outcomes))

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        """``P(d | theta)`` for every outcome, shape ``(..., D)`` (float64)."""
        return np.exp(self._log_probabilities(self._check(theta)))

    def outcome_probabilities(self, particles: np.ndarray, controls: np.ndarray,
                              out: np.ndarray | None = None) -> np.ndarray:
        """All outcomes in one network pass (the default would run it once per outcome)."""
        return probabilities_at_candidates(self.probabilities, particles, controls, self.n_phases, out)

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
        x = self.features(theta)
        # Forward mode with the phase index before the unit index, (..., k, units), so every layer's
        # Jacobian product is one matrix product over all settings and phases.
        jac_t = np.swapaxes(self.features.jacobian(theta), -1, -2)

        for w_t, b in zip(self._weights_t[:-1], self.biases[:-1], strict=False):
            x = np.tanh(dense(x, w_t, b))
            jac_t = dense(jac_t, w_t) * (1.0 - x * x)[..., None, :]
        logits = dense(x, self._weights_t[-1], self.biases[-1])
        jac = np.swapaxes(dense(jac_t, self._weights_t[-1]), -1, -2)  # (..., D, k)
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
    def load(cls, path: str | Path, family: str | None = None) -> SurrogateLikelihood:
        """Read a file written by :meth:`save`; with ``family`` ("MZ" | "FourArm"), refuse a network for another.

        Besides the checks of :func:`~.network_file.load_network`: the output layer gives the family's
        outcomes, ``n_phases`` is the family's, and the input layer takes the features' size.
        Problems raise :class:`~interferometer_gym.loading.FileFormatError` naming the file.
        """
        weights, biases, _, metadata = load_network(path, FILE_KIND, (), ("features", "n_phases", "data"), family)
        with network_file_problems(path, FILE_KIND):
            model = family_model(metadata["family"])
            if weights[-1].shape[0] != model.n_outcomes or metadata["n_phases"] != model.n_phases:
                raise ValueError(f"the network gives {weights[-1].shape[0]} outcomes of {metadata['n_phases']!r} "
                                 f"phases; family {model.name} has {model.n_outcomes} of {model.n_phases}")
            if not isinstance(metadata["features"], dict):
                raise ValueError(f"metadata features must be a JSON object, got {metadata['features']!r}")
            features = Features(**metadata["features"])
            if type(features.harmonics) is not int or features.harmonics < 1 or type(features.linear) is not bool \
                    or type(features.periodic) is not bool or not np.isfinite([features.low, features.high]).all():
                raise ValueError(f"metadata features need a positive integer harmonics, bools linear and periodic "
                                 f"and finite low/high, got {metadata['features']!r}")
            if weights[0].shape[1] != features.size(model.n_phases):
                raise ValueError(f"the input layer takes {weights[0].shape[1]} values; the features give "
                                 f"{features.size(model.n_phases)}")
            return cls(weights, biases, metadata)

    def __repr__(self) -> str:
        return f"SurrogateLikelihood(family={self.family!r}, data={self.metadata['data'].get('device')!r})"
