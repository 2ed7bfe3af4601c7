"""The metrics of a Qloss array and their two standard errors, and the probe counts the results summarise."""

from __future__ import annotations

import numpy as np

from ..circular import holevo_variance
from ..validation import check_float

#: Probe counts at which the results summarise the curves (those up to a run's N: :func:`summary_probes`).
SUMMARY_PROBES = (10, 30, 100)
#: A run is an outlier when its Qloss exceeds this many times the bound.
OUTLIER_FACTOR = 10.0
#: The metrics of :func:`summarise_curves` (every key but ``"n"``), in its order.
METRICS = ("paper_metric", "strict_mean", "paper_metric_over_bound", "strict_mean_over_bound", "outlier_rate",
           "strict_mean_se", "strict_mean_over_bound_se")


def summary_probes(n_probes: int) -> tuple[int, ...]:
    """The probe counts of :data:`SUMMARY_PROBES` that a run of ``n_probes`` probes reaches."""
    return tuple(n for n in SUMMARY_PROBES if n <= n_probes)


def curve_summary(curves: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """The results' ``summary``: every metric of :func:`summarise_curves`'s ``curves`` at each of
    :func:`summary_probes`, keyed by the probe count as a string (``"10"``)."""
    return {str(n): {m: float(curves[m][n - 1]) for m in METRICS} for n in summary_probes(len(curves["n"]))}


def summarise_curves(qloss: np.ndarray, bound: float) -> dict[str, np.ndarray]:
    """Per-N metrics of a Qloss array ``(n_truths, repetitions, n_probes)``; ``bound`` is ``Tr F_Q^-1``.

    Returns arrays of length ``n_probes`` (index ``t`` is N = t + 1): ``paper_metric`` (mean over truths
    of the median over repetitions), ``strict_mean`` (mean over all runs), both divided by the bound
    ``bound / N`` (``*_over_bound``), ``outlier_rate`` (fraction of runs with Qloss > 10 x bound / N), and
    ``strict_mean_se``, ``strict_mean_over_bound_se``: the standard error of the strict mean with the
    truths held fixed (they are a shipped set; the evaluation seed varies only the repetitions),
    ``sqrt(sum_i s_i^2 / R) / T`` with ``s_i^2`` the sample variance (ddof=1) over the ``R`` repetitions
    of truth ``i`` and ``T`` the number of truths.

    With one repetition (``R = 1``) the spread within a truth cannot be told apart from the spread
    over truths, so the SE is pooled over all runs, ``std(runs, ddof=1) / sqrt(T)``: conservative, as it
    also counts the truth-to-truth variance. With a single run in all (``T = R = 1``) the SE is
    undefined and is NaN; :func:`evaluate` refuses such a protocol, so results files never hold it.
    """
    qloss = np.asarray(qloss, dtype=float)
    if qloss.ndim != 3 or 0 in qloss.shape:
        raise ValueError(f"qloss must have shape (n_truths, repetitions, n_probes), all >= 1; got {qloss.shape}")
    if not np.all(np.isfinite(qloss)):
        raise ValueError("qloss contains NaN or infinite values")
    bound = check_float("bound", bound, low=0.0, low_open=True)
    n = np.arange(1, qloss.shape[2] + 1)
    bound_n = bound / n
    paper = np.median(qloss, axis=1).mean(axis=0)
    strict = qloss.mean(axis=(0, 1))
    strict_se = se_repetitions_truths_fixed(qloss)
    return {
        "n": n,
        "paper_metric": paper,
        "strict_mean": strict,
        "paper_metric_over_bound": paper / bound_n,
        "strict_mean_over_bound": strict / bound_n,
        "outlier_rate": (qloss > OUTLIER_FACTOR * bound_n).mean(axis=(0, 1)),
        "strict_mean_se": strict_se,
        "strict_mean_over_bound_se": strict_se / bound_n,
    }


#: The curves an evaluation on a circle adds (docs/design.md §16): beside the wrapped Qloss, the Holevo variance of the
#: errors and that over the bound, not ranked (the strict mean is).
CIRCULAR_CURVES = ("holevo_variance", "holevo_variance_over_bound")


def holevo_curves(estimate: np.ndarray, truth: np.ndarray, bound: float) -> dict[str, np.ndarray]:
    """The Holevo variance of the errors per N, summed over the phases, ``sum_i |E e^{i (estimate_i - truth_i)}|^-2
    - 1`` with the mean over every run, and it over ``bound / N`` (:data:`CIRCULAR_CURVES`); ``estimate`` and
    ``truth`` of shape ``(n_truths, repetitions, n_probes, k)``."""
    moment = np.exp(1j * (np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float))).mean(axis=(0, 1))
    curve = holevo_variance(moment).sum(axis=-1)
    return {"holevo_variance": curve, "holevo_variance_over_bound": curve * np.arange(1, curve.size + 1) / bound}


def se_repetitions_truths_fixed(qloss: np.ndarray) -> np.ndarray:
    """Standard error of the strict mean ``qloss.mean(axis=(0, 1))`` per N with the truths held fixed.

    ``qloss`` has shape ``(n_truths, repetitions, n_probes)``. This is the leaderboard's "± SE" and the
    results files' ``strict_mean_se``: the truths are a shipped set and only the repetitions are random,
    so ``sqrt(sum_i s_i^2 / R) / T`` with ``s_i^2`` the sample variance over the ``R`` repetitions of truth
    ``i``; with one repetition it is pooled over all runs (the rule is in :func:`summarise_curves`).
    Compare :func:`se_over_truths`, which treats the truths as a sample.
    """
    n_truths, repetitions = qloss.shape[:2]
    if repetitions > 1:
        return np.sqrt(qloss.var(axis=1, ddof=1).sum(axis=0) / repetitions) / n_truths
    if n_truths > 1:  # one run per truth: pooled over all runs, which also counts the spread over truths
        return qloss[:, 0].std(axis=0, ddof=1) / np.sqrt(n_truths)
    return np.full(qloss.shape[2], np.nan)  # one run: no spread to estimate (np.std would warn and give NaN)


def se_over_truths(per_truth: np.ndarray) -> np.ndarray:
    """Standard error of the mean over truths (axis 0) of a per-truth metric: ``std(ddof=1) / sqrt(T)``.

    The truths are treated as a sample, so the spread from truth to truth counts: what a claim about
    the average over truths of a metric (e.g. the paper's median over repetitions) can be trusted to.
    ``docs/reproduction.md`` shows this one. Compare :func:`se_repetitions_truths_fixed`.
    """
    per_truth = np.asarray(per_truth, dtype=float)
    if per_truth.ndim < 1 or per_truth.shape[0] < 2:
        raise ValueError(f"a standard error over truths needs at least 2 truths, got shape {per_truth.shape}")
    return per_truth.std(axis=0, ddof=1) / np.sqrt(per_truth.shape[0])