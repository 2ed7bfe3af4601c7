"""The exact posterior of a Mach-Zehnder phase against the env's filter, on the same controls and outcomes.

The A/B of ``MZ-v2``'s version history (docs/design.md §16, ``scripts/exact_posterior.py``): an agent plays the
protocol's episodes (the evaluator's truths and seeds) on an MZ env; the exact posterior is computed independently
from the episode's controls and outcomes, in closed form, ``prod_j (1 + (-1)^d_j V cos(phi + c_j)) / 2`` on an even
grid of :data:`EXACT_GRID` cell centres (its circular moments are exact after up to ``EXACT_GRID - 2`` probes: the
posterior is a trigonometric polynomial of degree ``N`` in ``phi``), and both estimates are scored with the env
version's loss (the wrapped squared error where circular statistics apply, else the squared error). The exact
posterior's estimate is its circular mean on a circle, its mean otherwise, as the env's is.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np

from ..circular import circular_mean, holevo_variance_of_errors, wrap, wrapped_squared_error
from ..evaluation import EVALUATION_SEED, protocol_truths, rollout_info, se_repetitions_truths_fixed, summary_probes

__all__ = ["AGREEMENT", "EXACT_GRID", "exact_estimates", "exact_posterior_ab", "format_rows"]

#: Cell centres of the independent exact posterior: exact circular moments for up to 4094 probes.
EXACT_GRID = 4096
#: Two estimates agree when they lie within this many radians of each other (on the circle where it is one).
AGREEMENT = 1e-3
#: Runs whose exact posteriors are computed together (bounds the memory to a few arrays of CHUNK x EXACT_GRID).
CHUNK = 250


def exact_estimates(controls: np.ndarray, outcomes: np.ndarray, low: float, high: float, circular: bool,
                    visibility: float = 1.0, n_grid: int = EXACT_GRID) -> np.ndarray:
    """The exact posterior's estimate after each probe, shape ``(runs, N)``, from ``controls`` and ``outcomes`` of
    shape ``(runs, N)``: the likelihoods' product on ``n_grid`` cell centres of ``[low, high]`` (uniform prior), its
    circular mean (``circular``) or its mean."""
    controls, outcomes = np.asarray(controls, dtype=float), np.asarray(outcomes)
    if controls.ndim != 2 or controls.shape != outcomes.shape:
        raise ValueError(f"controls and outcomes must have the same shape (runs, N), got {controls.shape} and "
                         f"{outcomes.shape}")
    phi = low + (high - low) * (np.arange(n_grid) + 0.5) / n_grid
    estimates = np.empty(controls.shape)
    for start in range(0, controls.shape[0], CHUNK):
        rows = slice(start, start + CHUNK)
        log_post = np.zeros((controls[rows].shape[0], n_grid))
        for t in range(controls.shape[1]):
            p0 = 0.5 * (1.0 + visibility * np.cos(phi[None] + controls[rows, t, None]))
            with np.errstate(divide="ignore"):  # V = 1: a likelihood of exactly 0 rules a point out
                log_post += np.log(np.where(outcomes[rows, t, None] == 0, p0, 1.0 - p0))
            w = np.exp(log_post - log_post.max(axis=1, keepdims=True))
            estimates[rows, t] = circular_mean(w, phi, low) if circular else (w @ phi) / w.sum(axis=1)
    return estimates


def exact_posterior_ab(agent: Any, env_id: str, env_kwargs: dict[str, Any] | None = None, protocol: str = "core",
                       *, truths: np.ndarray | None = None, n_truths: int | None = None, repetitions: int = 30,
                       seed: int = EVALUATION_SEED, n_probes: int = 100) -> dict[str, Any]:
    """The env's filter against the exact posterior on the same episodes of ``agent`` (see the module docstring).

    Returns, per summary probe count (``"10"``, ``"30"``, ``"100"``): ``env`` and ``exact``, each the strict mean loss
    over the bound ``1 / N`` with its standard error (truths held fixed), and its Holevo variance of the errors over
    the bound (``|E e^{i (estimate - truth)}|^-2 - 1``); ``exact_minus_env``: the mean over the runs of the exact
    posterior's loss less the env's, over the bound, with its standard error (paired: the same episodes);
    ``agree``: the share of runs whose two estimates lie within :data:`AGREEMENT` rad (wrapped on a circle), and
    ``apart``: how many do not. ``truths`` default to the protocol's.
    """
    env_kwargs = dict(env_kwargs or {})
    env = gym.make(env_id, **env_kwargs).unwrapped
    variant, config = env.variant, env.config
    env.close()
    family = variant.family
    if family.name != "MZ" or variant.update != "likelihood" or variant.device_name != "ideal":
        raise ValueError(f"the exact posterior is the ideal Mach-Zehnder's: an MZ env with update='likelihood' and "
                         f"device='ideal', got {env_id} with update={variant.update!r}, device={variant.device_name!r}")
    if truths is None:
        truths = protocol_truths(env_id, protocol, family.phase_range)
    truths = np.asarray(truths, dtype=float)[:n_truths]
    start = time.perf_counter()
    runs = rollout_info(agent, env_id, env_kwargs, truths, repetitions, seed, n_probes=n_probes,
                        keys=("estimate", "control", "outcome", "true_phase"))
    shape = (truths.shape[0], repetitions, n_probes)
    env_estimate, truth = runs["estimate"][..., 0], runs["true_phase"][..., 0]
    exact = exact_estimates(runs["control"][..., 0].reshape(-1, n_probes), runs["outcome"].reshape(-1, n_probes),
                            float(family.low[0]), float(family.high[0]), variant.circular,
                            float(config.visibility)).reshape(shape)
    circular = variant.circular

    def loss(estimate: np.ndarray) -> np.ndarray:
        return wrapped_squared_error(estimate, truth) if circular else (estimate - truth) ** 2

    per_n = np.arange(1, n_probes + 1) / family.bound  # 1 / (bound / N)
    distance = np.abs(wrap(env_estimate - exact) if circular else env_estimate - exact)
    summary = {}
    for n in summary_probes(n_probes):
        entry: dict[str, Any] = {}
        for name, estimate in (("env", env_estimate), ("exact", exact)):
            q = loss(estimate)[..., n - 1]
            entry[name] = {"strict_mean_over_bound": float(q.mean() * per_n[n - 1]),
                           "se": float(se_repetitions_truths_fixed(q[..., None])[0] * per_n[n - 1]),
                           "holevo_over_bound": holevo_variance_of_errors(estimate[..., n - 1], truth[..., n - 1])
                           * per_n[n - 1]}
        paired = (loss(exact) - loss(env_estimate))[..., n - 1]  # the same episodes: the difference's own spread
        entry["exact_minus_env"] = {"mean_over_bound": float(paired.mean() * per_n[n - 1]),
                                    "se": float(se_repetitions_truths_fixed(paired[..., None])[0] * per_n[n - 1])}
        apart = int((distance[..., n - 1] > AGREEMENT).sum())
        entry["apart"], entry["agree"] = apart, 1.0 - apart / distance[..., n - 1].size
        summary[str(n)] = entry
    return {"env": env_id, "env_kwargs": env_kwargs, "circular": circular, "n_truths": int(truths.shape[0]),
            "repetitions": int(repetitions), "n_probes": int(n_probes), "seed": int(seed), "summary": summary,
            "wall_time_s": time.perf_counter() - start}


def format_rows(label: str, result: dict[str, Any], n: int | None = None) -> str:
    """One markdown table row of a result at ``n`` probes (default the last summarised):
    ``| label (runs) | env +- se | exact +- se | exact - env +- se | env / exact Holevo | apart |``."""
    key = str(n) if n is not None else max(result["summary"], key=int)
    entry, runs = result["summary"][key], result["n_truths"] * result["repetitions"]
    env, exact, paired = entry["env"], entry["exact"], entry["exact_minus_env"]
    return (f"| {label} ({runs}) | {env['strict_mean_over_bound']:.3f} +- {env['se']:.3f} | "
            f"{exact['strict_mean_over_bound']:.3f} +- {exact['se']:.3f} | "
            f"{paired['mean_over_bound']:+.3f} +- {paired['se']:.3f} | {env['holevo_over_bound']:.3f} / "
            f"{exact['holevo_over_bound']:.3f} | {entry['apart']} ({100 * (1 - entry['agree']):.1f}%) |")
