"""The plot of a lab log: the estimate against the probe number, and N x loss against N beside the bound."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from matplotlib.figure import Figure

from ..files import check_output
from ..validation import check_array, check_float
from .session import decode_env_kwargs, read_log

__all__ = ["log_arrays", "plot_log", "plot_tracking"]


def log_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """A log's probes as arrays: ``n`` (1..N), ``controls`` ``(N, k)``, ``outcome`` ``(N,)``, ``estimate``
    ``(N, k)``, ``covariance`` ``(N, k, k)``."""
    _, records = read_log(path)
    if not records:
        raise ValueError(f"{path}: the log has no probes yet")
    return {"n": np.arange(1, len(records) + 1),
            "controls": np.array([r["controls"] for r in records], dtype=float),
            "outcome": np.array([r["outcome"] for r in records], dtype=np.int64),
            "estimate": np.array([r["estimate"] for r in records], dtype=float),
            "covariance": np.array([r["covariance"] for r in records], dtype=float)}


def plot_log(path: str | Path, out: str | Path, truth: Any = None, bound: float | None = None,
             overwrite: bool = False) -> Figure:
    """Plot the log ``path`` into the image ``out``: left, each estimated phase (posterior mean, +- 1 posterior
    standard deviation) against the probe number; right, ``N x Tr Cov`` (the filter's own error) and, when the
    ``truth`` is known (a simulated chip; a lab has none), ``N x Qloss``, against ``N``, beside the bound per
    probe (``bound``: the env's ``Tr F_Q^-1`` unless given). Returns the figure."""
    out = check_output(out, overwrite)
    data = log_arrays(path)
    k = data["estimate"].shape[1]
    if truth is not None:
        truth = check_array("truth", truth).reshape(-1)
        if truth.shape != (k,):
            raise ValueError(f"truth must hold {k} phase(s), got shape {truth.shape}")
    if bound is None:
        header, _ = read_log(path)
        env = gym.make(header["env_id"], **decode_env_kwargs(header["env_kwargs"])).unwrapped
        bound = env.bound
        env.close()
    bound = check_float("bound", bound, low=0.0, low_open=True)
    n, est = data["n"], data["estimate"]
    std = np.sqrt(np.maximum(np.diagonal(data["covariance"], axis1=1, axis2=2), 0.0))
    fig = Figure(figsize=(11.0, 4.0), dpi=100)
    left, right = fig.subplots(1, 2)
    for i in range(k):
        line, = left.plot(n, est[:, i], label=f"phi_{i + 1}")
        left.fill_between(n, est[:, i] - std[:, i], est[:, i] + std[:, i], color=line.get_color(), alpha=0.2)
        if truth is not None:
            left.axhline(truth[i], color=line.get_color(), linestyle="--", linewidth=1)
    left.set(xlabel="probe N", ylabel="estimate (rad)", title="estimate ± posterior std" +
             (" (dashed: truth)" if truth is not None else ""))
    left.legend(loc="best")
    right.plot(n, n * np.trace(data["covariance"], axis1=1, axis2=2), label="N x Tr Cov (posterior)")
    if truth is not None:
        right.plot(n, n * np.sum((est - truth) ** 2, axis=1), label="N x Qloss")
    right.axhline(bound, color="k", linestyle="--", label=f"bound {bound:g}")
    right.set(xlabel="probe N", ylabel="N x loss", yscale="log", title="loss x N against the bound")
    right.legend(loc="best")
    fig.tight_layout()
    fig.savefig(out)
    return fig


def plot_tracking(run: dict[str, Any], summary: dict[str, Any], out: str | Path, overwrite: bool = False,
                  points: int = 4000) -> Figure:
    """Plot a drift run (``latency.drift_run`` and its ``drift_summary``) into the image ``out``: for the session
    whose belief walks and for the static one, the chip's phase and the estimate +- 3 posterior standard deviations
    against the probe number (both unwrapped, the estimate from the truth's branch; at most ``points`` probes
    drawn); right, each session's squared error per block of probes against the
    posterior Cramer-Rao bound of the run (its recursion over the log's intervals, per block) and its steady state
    at the median interval. Returns the figure."""
    out = check_output(out, overwrite)
    n, block = run["n_probes"], run["block"]
    probes = np.arange(1, n + 1)
    shown = slice(None, None, max(1, n // points))
    fig = Figure(figsize=(15.0, 4.2), dpi=100)
    axes = fig.subplots(1, 3)
    starts = np.arange(0, n, block)
    for ax, name, title in ((axes[0], "drift", "belief walks by the log's intervals"),
                            (axes[1], "static", "static belief (no walk)")):
        part, stats = run[name], summary[name]
        truth, estimate = np.unwrap(part["truth"]), np.unwrap(part["estimate"])
        estimate += 2 * np.pi * np.round((truth[0] - estimate[0]) / (2 * np.pi))  # the truth's branch at the start
        error = (part["estimate"] - part["truth"] + np.pi) % (2 * np.pi) - np.pi
        band = 3 * np.sqrt(part["variance"])
        ax.plot(probes[shown], truth[shown], color="k", linewidth=1, label="chip's phase")
        ax.plot(probes[shown], estimate[shown], color="C0", linewidth=0.8, label="estimate")
        ax.fill_between(probes[shown], (estimate - band)[shown], (estimate + band)[shown], color="C0", alpha=0.25,
                        label="± 3 posterior std")
        low, high = min(truth.min(), estimate.min()), max(truth.max(), estimate.max())
        ax.set(xlabel="probe", ylabel="phase (rad, unwrapped)", ylim=(low - 0.5, high + 0.5),
               title=f"{title}:\ntruth within 3 std in {100 * stats['inside_3_std']:.1f}% of probes")
        ax.legend(loc="best", fontsize=8)
        blocks = np.add.reduceat(error ** 2, starts) / np.diff(np.append(starts, n))
        middles = starts + 0.5 * np.diff(np.append(starts, n))
        axes[2].plot(middles, blocks, marker=".", label=f"{name}: squared error per block of {block}",
                     color="C0" if name == "drift" else "C3")
    axes[2].plot(middles, summary["pcrb_blocks"], color="k", label="PCRB of the run (per block)")
    axes[2].axhline(summary["pcrb_steady"], color="k", linestyle="--",
                    label="PCRB steady state, F = V^2, q at the median interval")
    axes[2].set(xlabel="probe", ylabel="mean squared error (rad^2)", yscale="log",
                title="error against the bound\n(posterior Cramer-Rao, one phase)")
    axes[2].legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    return fig
