"""The paper's Bayesian NN posterior (after Nolan et al.): a classifier ``P_NN(theta_j | d)``.

Architecture and training follow the paper (Methods, "Bayesian neural network"; docs/design.md §4):
input = the outcome ``d`` (one-hot), three hidden layers of 64 ReLU units (He-normal init, zero
biases), a softmax over the ``M`` grid classes, categorical cross-entropy, Adam (learning rate
1e-3), 60 epochs of 256 minibatches over all ``r M`` recorded events.

**Training from the count table is exact.** The input takes only ``D`` values, so the loss of a
minibatch of events equals the count-weighted loss over the ``D x M`` table of (outcome, class)
pairs in that minibatch. Each epoch shuffles the events (as keras does) and splits them into 256
minibatches; each minibatch is reduced to its ``D x M`` pair counts, and the network is evaluated
on the ``D`` one-hot inputs only. Every gradient step therefore equals the step on the raw events,
at the cost of ``D`` forward passes instead of ``r M / 256``.

The prior over the grid solves ``p = K p`` with ``K[j, k] = sum_d P_NN(theta_j | d) f[d, k]``
(column-stochastic, so eigenvalue 1 exists). ``K = A^T F`` has rank at most ``D``: with
``q = F p`` the problem reduces to the ``D x D`` eigenproblem ``(F A^T) q = q`` and ``p = A^T q``,
solved exactly (no ``M x M`` matrix).

Inference needs only NumPy and a compiled dense layer (:mod:`.dense`, whose fixed summation order makes the
table the same under any BLAS thread count): the trained weights are kept as arrays and saved with the metadata in
one ``.npz`` file; torch is imported only to train.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import GridSpec, family_model
from ..validation import check_int, check_positive_int
from .dense import dense
from .network_file import load_network, network_file_problems, save_network
from .table import TableLikelihood
from .torch_threads import TORCH_MAX_SEED, torch_threads

__all__ = ["MAX_EVENTS", "NNPosterior", "check_event_count", "eigen_prior", "exact_posterior"]

#: Training holds every event of the data in memory, one int32 each: at most this many (1 GiB; the shipped
#: FourArm grid has 8 * 10**6).
MAX_EVENTS = 2**28


def check_event_count(n_events: int, what: str = "the data") -> int:
    """``n_events`` when training can hold them (:data:`MAX_EVENTS`), else ``ValueError`` naming ``what``."""
    if n_events > MAX_EVENTS:
        raise ValueError(f"{what} make {n_events} events; training the NN posterior holds every event in memory: "
                         f"at most MAX_EVENTS = {MAX_EVENTS}")
    return n_events

FILE_KIND = "interferometer_gym.NNPosterior"


def eigen_prior(posterior: np.ndarray, frequencies: np.ndarray) -> np.ndarray:
    """The prior ``p`` with ``p = K p``, ``K[j, k] = sum_d posterior[d, j] frequencies[k, d]``, summing to 1.

    ``posterior`` is ``P_NN(theta_j | d)`` of shape ``(D, M)`` (rows sum to 1); ``frequencies`` is
    ``f`` of shape ``(M, D)`` (rows sum to 1), as :attr:`CalibrationData.frequencies` gives it.
    """
    posterior = np.asarray(posterior, dtype=float)
    freq_dm = np.asarray(frequencies, dtype=float).T  # F[d, k]
    if posterior.shape != freq_dm.shape:
        raise ValueError(f"posterior (D, M) = {posterior.shape} and frequencies (M, D) = {freq_dm.T.shape} disagree")
    small = freq_dm @ posterior.T  # G[d, d'] = sum_k F[d, k] A[d', k], column-stochastic (D x D)
    evals, evecs = np.linalg.eig(small)
    q = np.real(evecs[:, np.argmin(np.abs(evals - 1.0))])
    q = q * np.sign(q.sum()) if q.sum() != 0 else q
    prior = posterior.T @ q
    prior = np.clip(prior, 0.0, None)  # removes round-off below zero; the Perron vector is non-negative
    return prior / prior.sum()


def exact_posterior(likelihood: np.ndarray) -> np.ndarray:
    """The posterior ``P(theta_j | d)`` under a uniform grid prior from a likelihood table ``(M, D)``;
    shape ``(D, M)``."""
    like = np.asarray(likelihood, dtype=float).T
    return like / like.sum(axis=1, keepdims=True)


def _forward(weights: list[np.ndarray], biases: list[np.ndarray], x: np.ndarray) -> np.ndarray:
    """Logits of the MLP (ReLU hidden layers, linear output), in a fixed summation order (:func:`.dense.dense`)."""
    for w, b in zip(weights[:-1], biases[:-1], strict=False):
        x = np.maximum(dense(x, w.T, b), 0.0)
    return dense(x, weights[-1].T, biases[-1])


def _softmax(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def cross_entropy(posterior: np.ndarray, counts: np.ndarray) -> float:
    """Mean categorical cross-entropy (nats per event) of ``posterior`` (D, M) on events ``counts`` (M, D)."""
    counts = np.asarray(counts, dtype=float)
    with np.errstate(divide="ignore"):
        logp = np.log(np.asarray(posterior, dtype=float)).T
    mask = counts > 0
    return float(-(counts[mask] * logp[mask]).sum() / counts.sum())


class NNPosterior:
    """A trained Bayesian NN posterior over a calibration grid.

    Build one with :meth:`train` (torch) or :meth:`load`. ``weights``/``biases`` are float32
    arrays of the ``Linear`` layers (``weight`` of shape (out, in)); ``prior`` is the eigenvalue
    prior; ``metadata`` holds the grid, the family, the outcome labels, the training data's
    description, the seed and the training statistics.
    """

    def __init__(self, weights: list[np.ndarray], biases: list[np.ndarray], prior: np.ndarray,
                 metadata: dict[str, Any]):
        self.weights = [np.asarray(w, dtype=np.float32) for w in weights]
        self.biases = [np.asarray(b, dtype=np.float32) for b in biases]
        self.metadata = dict(metadata)
        self.grid = GridSpec(**self.metadata["grid"])
        self.prior = np.asarray(prior, dtype=float)
        if self.prior.shape != (self.grid.n_points,) or self.weights[-1].shape[0] != self.grid.n_points:
            raise ValueError(f"prior {self.prior.shape} and output layer {self.weights[-1].shape} must match the "
                             f"{self.grid.n_points} grid points")
        self.n_outcomes = self.weights[0].shape[1]
        self.n_phases = self.grid.n_phases

    @property
    def family(self) -> str:
        return self.metadata["family"]

    # -- training ---------------------------------------------------------------------------------
    @classmethod
    def train(cls, data: Any, seed: int = 0, epochs: int = 60, batches_per_epoch: int = 256,
              hidden: tuple[int, ...] = (64, 64, 64), learning_rate: float = 1e-3, threads: int | None = None,
              progress: bool = True) -> NNPosterior:
        """Train on a :class:`~interferometer_gym.calibration.CalibrationData` (see the module docstring).

        ``seed`` fixes the initial weights (a local ``torch.Generator``) and the event shuffling
        (a NumPy generator). ``threads`` sets torch's intra-op threads during training (default 1:
        the matrices are small, and one thread measured faster than two on a 2-core machine; the
        previous setting is restored afterwards).
        """
        import torch
        from tqdm.auto import tqdm

        check_int("seed", seed, 0, TORCH_MAX_SEED)
        for name, value in (("epochs", epochs), ("batches_per_epoch", batches_per_epoch)):
            check_positive_int(name, value)
        counts = np.asarray(data.counts, dtype=np.int64)  # (M, D)
        n_classes, n_outcomes = counts.shape
        n_events = check_event_count(int(counts.sum()))
        if n_events < batches_per_epoch:
            raise ValueError(f"{n_events} events cannot fill {batches_per_epoch} minibatches")
        # Every event as its (outcome, class) pair index d * M + j.
        events = np.repeat(np.arange(n_outcomes * n_classes, dtype=np.int32), counts.T.ravel())
        bounds = np.linspace(0, n_events, batches_per_epoch + 1).astype(np.int64)
        rng = np.random.default_rng(seed)

        with torch_threads(threads) as used_threads:
            gen = torch.Generator().manual_seed(int(seed))
            sizes = (n_outcomes, *hidden, n_classes)
            layers = [torch.nn.Linear(a, b, dtype=torch.float32) for a, b in itertools.pairwise(sizes)]
            for layer in layers:
                torch.nn.init.kaiming_normal_(layer.weight, nonlinearity="relu", generator=gen)
                torch.nn.init.zeros_(layer.bias)
            blocks: list[torch.nn.Module] = []
            for layer in layers[:-1]:
                blocks += [layer, torch.nn.ReLU()]
            net = torch.nn.Sequential(*blocks, layers[-1])
            optimiser = torch.optim.Adam(net.parameters(), lr=learning_rate, fused=True)
            inputs = torch.eye(n_outcomes, dtype=torch.float32)
            epoch_loss = []
            start = time.perf_counter()
            for _ in tqdm(range(epochs), desc="training NN posterior", unit="epoch", disable=not progress):
                rng.shuffle(events)
                total = 0.0
                for lo, hi in itertools.pairwise(bounds):
                    pair_counts = np.bincount(events[lo:hi], minlength=n_outcomes * n_classes)
                    weight = torch.from_numpy(pair_counts.reshape(n_outcomes, n_classes).astype(np.float32))
                    logp = torch.log_softmax(net(inputs), dim=1)
                    loss = -(weight * logp).sum() / float(hi - lo)
                    optimiser.zero_grad()
                    loss.backward()
                    optimiser.step()
                    total += float(loss.detach()) * (hi - lo)
                epoch_loss.append(total / n_events)
            seconds = time.perf_counter() - start

        weights = [layer.weight.detach().numpy().copy() for layer in layers]
        biases = [layer.bias.detach().numpy().copy() for layer in layers]
        posterior = _softmax(_forward(weights, biases, np.eye(n_outcomes, dtype=np.float32)).astype(float))
        prior = eigen_prior(posterior, data.frequencies)
        metadata = {
            "family": data.metadata["family"],
            "grid": dataclasses.asdict(data.grid),
            "outcome_labels": list(data.outcome_labels),
            "data": {key: data.metadata.get(key) for key in ("device", "repetitions", "seed")},
            "seed": int(seed),
            "training": {
                "epochs": int(epochs), "batches_per_epoch": int(batches_per_epoch), "events": n_events,
                "hidden": list(hidden), "learning_rate": float(learning_rate), "threads": used_threads,
                "seconds": seconds, "epoch_loss": epoch_loss,
                "final_cross_entropy": cross_entropy(posterior, counts),
            },
        }
        return cls(weights, biases, prior, metadata)

    # -- inference --------------------------------------------------------------------------------
    def posterior(self) -> np.ndarray:
        """``P_NN(theta_j | d)`` for every outcome, shape ``(D, M)`` (rows sum to 1)."""
        eye = np.eye(self.n_outcomes, dtype=np.float32)
        return _softmax(_forward(self.weights, self.biases, eye).astype(float))

    def likelihood_table(self) -> np.ndarray:
        """``P_NN(theta_j | d) / p(theta_j)``, shape ``(D, M)``: the paper's update factor, up to a constant.

        Grid points where the prior vanishes (to round-off) get the factor 0: the data say nothing
        about them, and the factor would otherwise be 0/0.
        """
        posterior = self.posterior()
        floor = 1e-12 * self.prior.max()
        with np.errstate(divide="ignore", invalid="ignore"):
            table = np.where(self.prior > floor, posterior / self.prior, 0.0)
        return table

    def proxy(self, interpolation: str = "nearest") -> TableLikelihood:
        """The adaptive NN update as a likelihood proxy (shift to ``phi + c`` by the table lookup)."""
        return TableLikelihood(self.likelihood_table(), self.grid, interpolation, name="NN posterior")

    def cross_entropy(self, data: Any) -> float:
        """Mean cross-entropy (nats per event) on a calibration data set over the same grid (e.g. held out)."""
        if data.grid != self.grid:
            raise ValueError(f"data grid {data.grid} differs from the network's grid {self.grid}")
        return cross_entropy(self.posterior(), data.counts)

    # -- files ------------------------------------------------------------------------------------
    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write weights, prior and metadata to one ``.npz`` file; refuse to replace a file unless ``overwrite``."""
        return save_network(path, FILE_KIND, self.weights, self.biases, self.metadata, overwrite, prior=self.prior)

    @classmethod
    def load(cls, path: str | Path, family: str | None = None) -> NNPosterior:
        """Read a file written by :meth:`save`; with ``family`` ("MZ" | "FourArm"), refuse a network for another.

        Besides the checks of :func:`~.network_file.load_network`: the input layer takes the family's
        outcomes, the grid has the family's phases, and the prior is non-negative and not all zero.
        Problems raise :class:`~interferometer_gym.loading.FileFormatError` naming the file.
        """
        weights, biases, extra, metadata = load_network(path, FILE_KIND, ("prior",), ("grid", "data"), family)
        with network_file_problems(path, FILE_KIND):
            model = family_model(metadata["family"])
            if weights[0].shape[1] != model.n_outcomes:
                raise ValueError(f"the input layer takes {weights[0].shape[1]} outcomes; family "
                                 f"{model.name} has {model.n_outcomes}")
            if not isinstance(metadata["grid"], dict):
                raise ValueError(f"metadata grid must be a JSON object, got {metadata['grid']!r}")
            if metadata["grid"].get("n_phases") != model.n_phases:
                raise ValueError(f"the grid has n_phases {metadata['grid'].get('n_phases')!r}; family "
                                 f"{model.name} has {model.n_phases}")
            prior = extra["prior"]
            if np.any(prior < 0) or not np.any(prior > 0):
                raise ValueError("the prior must be non-negative and not all zero")
            return cls(weights, biases, prior, metadata)

    def __repr__(self) -> str:
        return f"NNPosterior(family={self.family!r}, grid={self.grid}, data={self.metadata['data']})"
