"""The resource tasks' protocol, page and figure (docs/design.md §17): every agent on every task against the limits.

:data:`TASKS` names the protocol's tasks (an env id and its kwargs; ``evaluation.resource`` holds them);
:data:`FIGURE_BUDGETS` the budgets of the field's figure, ``RMSE x N_total / pi`` against ``N_total`` on the
lossless multi-pass task. Agents come from an *agent factory* ``factory(name, env, seed)`` (``baselines.make_agent``
and the shipped learned policies), so the package still never imports ``baselines``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from ..evaluation.resource import TASKS, evaluate_resource

__all__ = ["FIGURE_BUDGETS", "GREEDY_RULES", "LEARNING_KWARGS", "NON_ADAPTIVE", "RAMSEY_HEURISTICS", "TASKS",
           "evaluate_tasks", "figure", "figure_curves", "page_body", "sql_ratio", "targets_text", "task_kwargs"]

#: What the learned policies add to a task's kwargs: the relative action (``a_1 = 0`` probes the fringe's steepest
#: point at the estimate) and the rotation-invariant observation.
LEARNING_KWARGS = {"action": "relative", "observation": "log"}
#: The budgets of the figure (``2^4 .. 2^12`` passes).
FIGURE_BUDGETS = tuple(2**j for j in range(4, 13))

Factory = Callable[[str, Any, int], Any]


def task_kwargs(task: str, learned: bool = False) -> tuple[str, dict[str, Any]]:
    """``(env id, env kwargs)`` of ``task``; with the learned policies' action mode if ``learned``."""
    if task not in TASKS:
        raise ValueError(f"unknown resource task {task!r}; valid: {sorted(TASKS)}")
    env_id, kwargs = TASKS[task]
    return env_id, {**kwargs, **(LEARNING_KWARGS if learned else {})}


def evaluate_tasks(factory: Factory, agents: dict[str, Sequence[str]], learned: Sequence[str], n_episodes: int,
                   seed: int, batch: int = 50) -> dict[str, dict[str, Any]]:
    """``{task: {agent: result}}`` of :func:`~interferometer_gym.evaluation.evaluate_resource` for the agents of each
    task (``agents``: task -> names; the ``learned`` ones in their action mode), the same truths and seeds for all."""
    out: dict[str, dict[str, Any]] = {}
    for task, names in agents.items():
        out[task] = {}
        for name in names:
            env_id, kwargs = task_kwargs(task, learned=name in learned)
            result = evaluate_resource(lambda env, s, name=name, task=task: factory(name, env, s, task), env_id,
                                       kwargs, n_episodes=n_episodes, seed=seed, batch=batch)
            result.pop("squared_errors")
            out[task][name] = result
    return out


def figure_curves(factory: Factory, agents: Sequence[str], learned: Sequence[str], budgets: Sequence[int],
                  n_episodes: int, seed: int, batch: int = 50) -> dict[str, list[dict[str, float]]]:
    """``{agent: [{budget, ratio, se}, ...]}``: ``RMSE x N / pi`` and its SE per budget on the lossless multi-pass
    task (the learned policies, trained at the task's budget, act at every budget through their observation)."""
    curves: dict[str, list[dict[str, float]]] = {}
    for name in agents:
        points = []
        for budget in budgets:
            kwargs = {"budget": int(budget), **(LEARNING_KWARGS if name in learned else {})}
            r = evaluate_resource(lambda env, s, name=name: factory(name, env, s, "multipass"), "MultiPassMZ-v0",
                                  kwargs, n_episodes=n_episodes, seed=seed, batch=batch)
            points.append({"budget": int(budget), "ratio": r["rmse_over_heisenberg"],
                           "se": r["rmse_over_heisenberg_se"]})
        curves[name] = points
    return curves


def sql_ratio(budget: float) -> float:
    """The standard quantum limit in the figure's units: ``(1 / sqrt(N)) x N / pi``."""
    return math.sqrt(budget) / math.pi


#: The heuristics the Ramsey target compares a learned policy with (the issue's "best of PGH, sigma^-1, ExpSparse").
RAMSEY_HEURISTICS = ("pgh", "sigma_inverse", "exp_sparse")
#: The greedy rules the multi-pass target compares a learned policy with (the issue's "best greedy rule").
GREEDY_RULES = ("bayes_risk", "info_gain")
#: The non-adaptive schedules the multi-pass target reports beside the best agent.
NON_ADAPTIVE = ("higgins_berry", "static_schedule")


def _row(name: str, r: dict[str, Any], multipass: bool) -> str:
    ratio = f"{r['rmse_over_heisenberg']:.3f} ± {r['rmse_over_heisenberg_se']:.3f}" if multipass else "-"
    mse, mse_se = r["rmse"] ** 2, 2 * r["rmse"] * r["rmse_se"]
    return (f"| `{name}` | {r['rmse']:.4g} ± {r['rmse_se']:.2g} | {ratio} | {mse:.3g} ± {mse_se:.2g} | "
            f"{r['mean_probes']:.1f} |")


def targets_text(results: dict[str, dict[str, Any]], learned: Sequence[str], label: str) -> list[str]:
    """The issue's targets, each measured on ``results`` (one seed set), as Markdown bullets."""
    lines = []
    multipass = results.get("multipass")
    if multipass:
        best = min(multipass, key=lambda n: multipass[n]["rmse"])
        b = multipass[best]
        beside = "; ".join(f"`{name}` at {multipass[name]['rmse_over_heisenberg']:.3f} ± "
                           f"{multipass[name]['rmse_over_heisenberg_se']:.3f}" for name in NON_ADAPTIVE
                           if name in multipass)
        lines.append(f"- {label}, `multipass`: the best agent, `{best}`, at {b['rmse_over_heisenberg']:.3f} ± "
                     f"{b['rmse_over_heisenberg_se']:.3f} x pi/N (target: <= 1.42); {beside}.")
        greedy = min((n for n in GREEDY_RULES if n in multipass), key=lambda n: multipass[n]["rmse"], default=None)
        for name in learned:
            if name in multipass and greedy is not None:
                g = multipass[greedy]
                ratio = multipass[name]["rmse"] / g["rmse"]
                se = ratio * math.hypot(multipass[name]["rmse_se"] / multipass[name]["rmse"], g["rmse_se"] / g["rmse"])
                lines.append(f"- {label}, `multipass`: `{name}` RMSE / best greedy rule (`{greedy}`) RMSE = "
                             f"{ratio:.3f} ± {se:.3f} (target: <= 1.1).")
    ramsey = results.get("ramsey-T2-10")
    if ramsey:
        heuristics = [n for n in RAMSEY_HEURISTICS if n in ramsey]
        best = min(heuristics, key=lambda n: ramsey[n]["rmse"])
        for name in learned:
            if name in ramsey:
                ratio = (ramsey[name]["rmse"] / ramsey[best]["rmse"]) ** 2
                se = 2 * ratio * math.hypot(ramsey[name]["rmse_se"] / ramsey[name]["rmse"],
                                            ramsey[best]["rmse_se"] / ramsey[best]["rmse"])
                beside = ", ".join(f"`{other}` {(ramsey[other]['rmse'] / ramsey[best]['rmse']) ** 2:.3f}"
                                   for other in ("bayes_risk", "static_schedule") if other in ramsey)
                lines.append(f"- {label}, `ramsey-T2-10`: `{name}` MSE / best heuristic (`{best}`) MSE = "
                             f"{ratio:.3f} ± {se:.3f} (target: <= 0.7); {beside}.")
    return lines


def page_body(saved: dict[str, Any]) -> str:
    """The Markdown body of docs/resource-tasks.md from the saved results (:func:`evaluate_tasks` at two seed sets
    and :func:`figure_curves`)."""
    results, check, learned = saved["results"], saved["check"], saved["learned"]
    parts = ["""The resource tasks: each probe chooses how much resource it spends, passes through the phase
(`MultiPassMZ-v0`) or a qubit's evolution time (`Ramsey-v0`), up to a budget. Their posteriors are exact and
their limits computed ([docs/design.md §17](design.md)); the agents are the field's heuristics, the greedy
Bayes-risk and information-gain rules and a trained static schedule beside a learned policy
(`baselines/resource_agents.py`, `baselines/resource_learning.py`). RMSE is the root mean squared error
of the final estimate (wrapped on the circle), with its standard error; `x pi/N` divides it by the
pi-corrected Heisenberg limit `pi / N_total`.""", "", "## Tasks and their limits", "",
             "| task | env | kwargs | Heisenberg `pi/N` | SQL `1/sqrt(N)` | best Fisher rate `1/sqrt(N F*)` |",
             "|---|---|---|---|---|---|"]
    for task, per_agent in results.items():
        env_id, kwargs = task_kwargs(task)
        limits = next(iter(per_agent.values()))["limits"]
        parts.append(f"| `{task}` | `{env_id}` | `{kwargs}` | {limits['heisenberg']:.4g} | {limits['sql']:.4g} | "
                     f"{limits['fisher_rate']:.4g} |")
    for label, table in (("protocol seed", results), ("check seed", check)):
        for task, per_agent in table.items():
            parts += ["", f"## `{task}` ({label} {next(iter(per_agent.values()))['seed']}, "
                          f"{next(iter(per_agent.values()))['n_episodes']} episodes)", "",
                      "| agent | RMSE | RMSE x N / pi | MSE | probes per episode |", "|---|---|---|---|---|"]
            parts += [_row(name, r, task.startswith("multipass")) for name, r in per_agent.items()]
    parts += ["", "## Targets", "", *targets_text(results, learned, "protocol seed"),
              *targets_text(check, learned, "check seed")]
    parts += ["", "## RMSE x N / pi against N", "",
              "![RMSE x N_total / pi against N_total on MultiPassMZ-v0 (lossless), one curve per agent, with the "
              "standard quantum limit and the pi-corrected Heisenberg limit (1)](figures/resource-heisenberg.png)", "",
              "| agent | " + " | ".join(f"N = {p['budget']}" for p in next(iter(saved["curves"].values()))) + " |",
              "|---|" + "---|" * len(next(iter(saved["curves"].values())))]
    for name, points in saved["curves"].items():
        parts.append(f"| `{name}` | " + " | ".join(f"{p['ratio']:.2f} ± {p['se']:.2f}" for p in points) + " |")
    return "\n".join(parts) + "\n"


def figure(curves: dict[str, list[dict[str, float]]]) -> Any:
    """The field's figure: ``RMSE x N / pi`` against ``N`` (log axes), one curve per agent, the SQL and HL lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    budgets = [p["budget"] for p in next(iter(curves.values()))]
    ax.plot(budgets, [sql_ratio(b) for b in budgets], "k--", label="standard quantum limit 1/sqrt(N)")
    ax.axhline(1.0, color="k", label="Heisenberg limit pi/N")
    for name, points in curves.items():
        ax.errorbar([p["budget"] for p in points], [p["ratio"] for p in points], [p["se"] for p in points],
                    marker="o", capsize=2, label=name)
    ax.set(xscale="log", yscale="log", xlabel="N_total (passes)", ylabel="RMSE x N_total / pi",
           title="MultiPassMZ-v0, lossless")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
