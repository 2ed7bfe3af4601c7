"""The tracking tasks' page and figure (docs/design.md §18): agents on each tracking task, the best of them with a
static filter beside it, against the posterior Cramer-Rao bound of the walk.

Agents come from an *agent factory* (:data:`~.cli.AgentFactory`, the script passes
``baselines.registry.resolve_agent``), so the package still never imports ``baselines``. Every agent plays the same
episodes (:func:`~interferometer_gym.evaluation.tracking.evaluate_tracking`: the same truths and seeds).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from ..evaluation.tracking import evaluate_tracking
from ..families import TRACKING_TASKS
from .cli import AgentFactory

__all__ = ["CURVE_KEYS", "STATIC_KWARGS", "TASK_IDS", "drift_sweep", "evaluate_tasks", "figure", "page_body",
           "static_ratio", "targets_text"]

#: The tracking tasks' ids, in the table's order.
TASK_IDS = tuple(task.env_id for task in TRACKING_TASKS.values())
#: The static filter: the truth drifts, the filter assumes it stands still (``filter_drift=0``).
STATIC_KWARGS = {"filter_drift": 0.0}
#: The per-probe curves a result keeps only where the figure draws them (the best agent and the static filter).
CURVE_KEYS = ("mse_curve", "mse_curve_se", "pcrb_curve")
#: The issue's targets: the best agent within this factor of the PCRB steady state, the static filter this many
#: times worse than the best agent.
BEST_TARGET, STATIC_TARGET = 1.3, 3.0


def _run(factory: AgentFactory, name: str, task: str, kwargs: dict[str, Any], n_episodes: int, seed: int,
         n_probes: int | None) -> dict[str, Any]:
    agent = factory(name, task, {}, kwargs, seed)
    return evaluate_tracking(agent, task, n_episodes=n_episodes, seed=seed, env_kwargs=kwargs, n_probes=n_probes,
                             agent_name=name).to_dict()


def evaluate_tasks(factory: AgentFactory, agents: Sequence[str], n_episodes: int, seed: int,
                   tasks: Sequence[str] = TASK_IDS, n_probes: int | None = None) -> dict[str, dict[str, Any]]:
    """``{task: {"agents": {name: result}, "best": name, "static": result}}``: every agent on every task with the
    tracking filter, then the best (the lowest steady-state MSE) with the static filter (:data:`STATIC_KWARGS`).
    The per-probe curves are kept for the best agent and the static filter only."""
    out: dict[str, dict[str, Any]] = {}
    for task in tasks:
        results = {name: _run(factory, name, task, {}, n_episodes, seed, n_probes) for name in agents}
        best = min(results, key=lambda name: results[name]["steady_mse"])
        static = _run(factory, best, task, STATIC_KWARGS, n_episodes, seed, n_probes)
        for name, result in results.items():
            if name != best:
                for key in CURVE_KEYS:
                    result.pop(key)
        out[task] = {"agents": results, "best": best, "static": static}
    return out


def drift_sweep(factory: AgentFactory, name: str, task: str, drifts: Sequence[float], n_episodes: int, seed: int,
                n_probes: int | None = None) -> list[dict[str, float]]:
    """The agent ``name`` on ``task`` at other ``drifts``, with the tracking and the static filter: per drift, the
    steady-state MSE of each over the PCRB steady state and the static filter's over the tracking one."""
    rows = []
    for drift in drifts:
        tracking = _run(factory, name, task, {"drift": drift}, n_episodes, seed, n_probes)
        static = _run(factory, name, task, {"drift": drift, **STATIC_KWARGS}, n_episodes, seed, n_probes)
        ratio, ratio_se = static_ratio(static, tracking)
        rows.append({"drift": float(drift), "pcrb_steady": tracking["pcrb_steady"], "ratio": tracking["ratio"],
                     "ratio_se": tracking["ratio_se"], "static_ratio": static["ratio"],
                     "static_over_best": ratio, "static_over_best_se": ratio_se})
    return rows


def static_ratio(static: dict[str, Any], best: dict[str, Any]) -> tuple[float, float]:
    """The static filter's steady-state MSE over the best agent's, and its SE (delta method, the two taken as
    independent, which overstates it: both play the same episodes)."""
    ratio = static["steady_mse"] / best["steady_mse"]
    return ratio, ratio * math.hypot(static["steady_mse_se"] / static["steady_mse"],
                                     best["steady_mse_se"] / best["steady_mse"])


def targets_text(results: dict[str, dict[str, Any]], label: str) -> list[str]:
    """The issue's targets, each measured on ``results`` (one seed), as Markdown bullets."""
    lines = []
    for task, entry in results.items():
        best = entry["agents"][entry["best"]]
        ratio, ratio_se = static_ratio(entry["static"], best)
        met = ("met" if best["ratio"] <= BEST_TARGET else "not met",
               "met" if ratio >= STATIC_TARGET else "not met")
        lines.append(f"- {label}, `{task}`: the best agent, `{entry['best']}`, at {best['ratio']:.3f} ± "
                     f"{best['ratio_se']:.3f} x the PCRB steady state (target <= {BEST_TARGET}: {met[0]}); the "
                     f"static filter {ratio:.2f} ± {ratio_se:.2f} x worse (target >= {STATIC_TARGET}: {met[1]}).")
    return lines


def _drift_text(drift: Sequence[float]) -> str:
    """A drift per phase as a number where every phase has the same."""
    return f"{drift[0]:g}" if len(set(drift)) == 1 else ", ".join(f"{d:g}" for d in drift)


def _mse(r: dict[str, Any]) -> str:
    return f"{r['steady_mse']:.4g} ± {r['steady_mse_se']:.2g} | {r['ratio']:.3f} ± {r['ratio_se']:.3f}"


def page_body(saved: dict[str, Any]) -> str:
    """The Markdown body of docs/tracking.md from the saved results (:func:`evaluate_tasks` at two seeds, and
    :func:`drift_sweep` where it was run)."""
    results, check = saved["results"], saved["check"]
    parts = ["""The tracking tasks: the true phases take a Gaussian random walk (`drift=`, per probe) and the filter
follows it by the same walk ([docs/design.md §18](design.md)). The tracking MSE is each probe's squared (wrapped,
on MZ's circle) error of the estimate against the truth as it then is, averaged over the probes after the burn-in,
then over the episodes (± its standard error over episodes). Its limit is the posterior Cramer-Rao bound of the walk
with the quantum Fisher information per probe (`interferometer_gym/pcrb.py`), in its steady state and against the
truth after its step (`Tr (J^-1 + Q)`, §18.1). The agents are `baselines`' (docs/agents.md): random feedback, those
that read the belief (Fisher-greedy, Bayes risk, information gain) and the policies trained on each task (CEM, PPO);
all see the same episodes. The **static filter** row is the best of them with `filter_drift=0`: the truth drifts,
the filter assumes it stands still.""", "", "## Tasks", "",
             "| task | drift per probe | probes | burn-in | PCRB steady state |", "|---|---|---|---|---|"]
    for task, entry in results.items():
        best = entry["agents"][entry["best"]]
        parts.append(f"| `{task}` | {_drift_text(best['drift'])} | {best['n_probes']} | {best['burn_in']} | "
                     f"{best['pcrb_steady']:.4g} |")
    for label, table in (("seed", results), ("check seed", check)):
        for task, entry in table.items():
            first = next(iter(entry["agents"].values()))
            parts += ["", f"## `{task}` ({label} {first['seed']}, {first['n_episodes']} episodes)", "",
                      "| agent | steady-state MSE | / PCRB |", "|---|---|---|"]
            parts += [f"| `{name}` | {_mse(r)} |" for name, r in entry["agents"].items()]
            parts.append(f"| static filter (`{entry['best']}`, `filter_drift=0`) | {_mse(entry['static'])} |")
    parts += ["", "## Targets", "", *targets_text(results, "seed"), *targets_text(check, "check seed")]
    for task, rows in saved.get("sweeps", {}).items():
        name = results[task]["best"]
        parts += ["", f"## `{task}` at other drifts (`{name}`, seed {results[task]['agents'][name]['seed']})", "",
                  "| drift | PCRB steady state | best / PCRB | static / PCRB | static / best |",
                  "|---|---|---|---|---|"]
        parts += [f"| {r['drift']} | {r['pcrb_steady']:.4g} | {r['ratio']:.3f} ± {r['ratio_se']:.3f} | "
                  f"{r['static_ratio']:.2f} | {r['static_over_best']:.2f} ± {r['static_over_best_se']:.2f} |"
                  for r in rows]
    parts += ["", "## The MSE per probe", "",
              "![The per-probe tracking MSE against the probe index on each task, for the best agent and the static "
              "filter, with the PCRB recursion's curve](figures/tracking.png)"]
    return "\n".join(parts) + "\n"


def figure(results: dict[str, dict[str, Any]]) -> Any:
    """Per task, the per-probe MSE of the best agent and of the static filter against the probe index (log axes),
    with the PCRB recursion's curve and its steady state."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4.2), squeeze=False)
    for ax, (task, entry) in zip(axes[0], results.items(), strict=True):
        best = entry["agents"][entry["best"]]
        probes = range(1, len(best["mse_curve"]) + 1)
        for r, label in ((best, f"{entry['best']} (tracking filter)"),
                         (entry["static"], f"{entry['best']} (static filter)")):
            ax.plot(probes, r["mse_curve"], label=label)
        ax.plot(probes, best["pcrb_curve"], "k--", label="PCRB (QFI)")
        ax.axhline(best["pcrb_steady"], color="k", lw=0.8, label="PCRB steady state")
        ax.set(xscale="log", yscale="log", xlabel="probe", ylabel="MSE (summed over phases)",
               title=f"{task}, drift {_drift_text(best['drift'])}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
