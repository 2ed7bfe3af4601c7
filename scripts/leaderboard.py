"""Build ``docs/leaderboard.md`` and ``docs/figures/leaderboard.png`` from ``results/*.json`` only.

Usage: ``python scripts/leaderboard.py [--results results] [--out docs/leaderboard.md]
[--figure docs/figures/leaderboard.png]``. Every results file is validated against the results schema
(``interferometer_gym.evaluation.RESULTS_SCHEMA``); an invalid file stops the build with its name.
One table per env, variant and protocol, ranked by the strict mean Qloss over the bound at the
largest N (the honest figure: the paper's median-based metric hides outliers).
"""

from __future__ import annotations

import argparse
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from interferometer_gym.evaluation import PROTOCOLS, SUMMARY_PROBES, load_results

VARIANT_KEYS = ("update", "device", "phase_range")

SUBMIT = """## How to submit an entry

1. Train an agent with a `predict(obs, state=None, episode_start=None, deterministic=True)` method and a
   `metadata` dict naming the env and variant it was trained for (`env_id`, `update`, `device`,
   `phase_range`), using training seeds below 10**6 (evaluation uses 10**6 and up).
2. Evaluate it with the full protocol (see [the protocol](protocol.md)), for example
   `python scripts/evaluate.py --agent path/to/agent --env FourArm-v0 --update likelihood --protocol core
   --out results/<your_name>.json`. Do not shrink the protocol (`--n-truths`, `--repetitions`,
   `--n-probes`) for a submission: the table shows the sizes used.
3. Run `python scripts/leaderboard.py` to rebuild this page and the figure, and open a pull request with
   the results JSON, the regenerated page and figure, and a pointer to the agent (code or weights).
   Never edit this page by hand: it is generated from `results/*.json`.
"""


def group_key(results: dict) -> tuple[str, str, str, str, str]:
    variant = results["variant"]
    return (results["env"], *(variant[k] for k in VARIANT_KEYS), results["protocol"])


def largest_n(results: dict) -> str:
    return max(results["summary"], key=int)


def rank_key(results: dict) -> tuple[float, str]:
    return results["summary"][largest_n(results)]["strict_mean_over_bound"], results["agent"]["name"]


def load_all(results_dir: Path) -> list[tuple[Path, dict]]:
    """Every ``*.json`` in ``results_dir``, validated, sorted by file name."""
    return [(path, load_results(path)) for path in sorted(results_dir.glob("*.json"))]


def extra_settings(results: dict) -> str:
    """Env kwargs beyond the variant (e.g. particle count), shown beside the agent."""
    extra = {k: v for k, v in results["variant"]["env_kwargs"].items() if k not in VARIANT_KEYS}
    return ", ".join(f"{k}={v}" for k, v in sorted(extra.items())) or "-"


def protocol_size(results: dict) -> str:
    size = f"{results['n_truths']}x{results['repetitions']}x{results['n_probes']}"
    full = PROTOCOLS[results["protocol"]]
    reduced = (results["n_truths"], results["repetitions"], results["n_probes"]) != (
        full["n_truths"], full["repetitions"], full["n_probes"])
    return size + (" (reduced)" if reduced else "")


def fmt(row: dict | None, metric: str, with_se: bool = False) -> str:
    """A summary value; ``with_se`` appends ``± <standard error>`` (the summary's ``<metric>_se``)."""
    if row is None:
        return "-"
    return f"{row[metric]:.3f}" + (f" ± {row[metric + '_se']:.3f}" if with_se else "")


def table(entries: list[tuple[Path, dict]], out_dir: Path) -> list[str]:
    header = ["rank", "agent", "settings"]
    header += [f"paper/bound N={n}" for n in SUMMARY_PROBES] + [f"strict/bound ± SE N={n}" for n in SUMMARY_PROBES]
    header += ["outliers N=max", "truths x reps x probes", "wall time (s)", "results"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for rank, (path, res) in enumerate(sorted(entries, key=lambda e: rank_key(e[1])), start=1):
        summary = res["summary"]
        cells = [str(rank), res["agent"]["name"], extra_settings(res)]
        cells += [fmt(summary.get(str(n)), "paper_metric_over_bound") for n in SUMMARY_PROBES]
        cells += [fmt(summary.get(str(n)), "strict_mean_over_bound", with_se=True) for n in SUMMARY_PROBES]
        cells += [fmt(summary[largest_n(res)], "outlier_rate"), protocol_size(res), f"{res['wall_time_s']:.1f}",
                  f"[{path.name}]({Path(os.path.relpath(path, out_dir)).as_posix()})"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def plot(groups: dict[tuple, list[tuple[Path, dict]]], figure: Path) -> None:
    """One panel per group: N x Qloss / bound against N, strict mean solid, paper metric dashed."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    n_panels = max(len(groups), 1)
    cols = min(n_panels, 2)
    rows = int(np.ceil(n_panels / cols))
    fig = Figure(figsize=(6.0 * cols, 4.0 * rows), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False).ravel()
    names = sorted({res["agent"]["name"] for entries in groups.values() for _, res in entries})
    colors = {name: f"C{i % 10}" for i, name in enumerate(names)}  # one colour per agent in every panel
    for ax, (key, entries) in zip(axes, groups.items()):
        for _, res in sorted(entries, key=lambda e: rank_key(e[1])):
            color = colors[res["agent"]["name"]]
            n = res["curves"]["n"]
            strict = np.asarray(res["curves"]["strict_mean_over_bound"])
            se = np.asarray(res["curves"]["strict_mean_over_bound_se"])
            ax.plot(n, strict, color=color, label=res["agent"]["name"])
            ax.fill_between(n, np.maximum(strict - 2 * se, 1e-3), strict + 2 * se, color=color, alpha=0.15, linewidth=0)
            ax.plot(n, res["curves"]["paper_metric_over_bound"], color=color, linestyle="--")
        ax.axhline(1.0, color="black", linewidth=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("N (probes)")
        ax.set_ylabel("N x Qloss / bound")
        ax.set_title("{} {}/{}/{} ({})".format(*key), fontsize=9)
        ax.legend(fontsize=7)
    for ax in axes[len(groups):]:
        ax.set_axis_off()
    fig.text(0.5, 0.005, "solid: strict mean over all runs, band +- 2 standard errors; dashed: paper metric (mean over "
             "truths of the median); black line: the quantum Cramér-Rao bound", ha="center", fontsize=8)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure)


def build(results_dir: Path, out: Path, figure: Path) -> str:
    """Write the leaderboard page and figure; return the page text."""
    groups: dict[tuple, list[tuple[Path, dict]]] = defaultdict(list)
    for path, res in load_all(results_dir):
        groups[group_key(res)].append((path, res))
    groups = dict(sorted(groups.items()))
    lines = [
        "# Leaderboard",
        "",
        "Generated by `scripts/leaderboard.py` from `results/*.json` (validated against the results schema);",
        "do not edit by hand. Columns: Qloss summed over the phases, divided by the quantum Cramér-Rao bound",
        "(`2.5 / N` for FourArm, `1 / N` for MZ) at N = 10, 30, 100 probes. *paper* is the paper's figure of merit",
        "(mean over truths of the median over repetitions), *strict* the mean over all runs; tables are ranked by",
        "the strict figure at the largest N. *outliers*: fraction of runs with Qloss > 10 x bound. The ± after the",
        "strict figure is its standard error over the repetitions with the truths held fixed; differences smaller",
        "than about two standard errors are not resolved. See [the protocol](protocol.md).",
        "",
    ]
    if groups:
        lines += [f"![N x Qloss / bound against N]({Path(os.path.relpath(figure, out.parent)).as_posix()})", ""]
    else:
        lines += ["No results yet.", ""]
    for key, entries in groups.items():
        env, update, device, phase_range, protocol = key
        title = f"## {env}: update `{update}`, device `{device}`, phase range `{phase_range}`, protocol `{protocol}`"
        lines += [title, ""]
        lines += table(entries, out.parent) + [""]
    lines.append(SUBMIT)
    text = "\n".join(lines)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    if groups:
        plot(groups, figure)
    return text


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path("results"), help="folder of results JSON files")
    parser.add_argument("--out", type=Path, default=Path("docs/leaderboard.md"))
    parser.add_argument("--figure", type=Path, default=Path("docs/figures/leaderboard.png"))
    args = parser.parse_args(argv)
    if not args.results.is_dir():
        raise SystemExit(f"results folder {args.results} does not exist")
    build(args.results, args.out, args.figure)
    print(f"wrote {args.out} and {args.figure}")


if __name__ == "__main__":
    main()
