"""The leaderboard: its page and figure from ``results/*.json`` only, and the driver that fills ``results/``.

:func:`build` writes ``docs/leaderboard.md`` and its figure (``scripts/leaderboard.py``). Every results
file is validated against the results schema (``interferometer_gym.evaluation.RESULTS_SCHEMA``) and must
agree with itself (its summary recomputed from its curves); an invalid file stops the build with its
name, and two files holding the same results stop it with both names. One table per env, variant and
protocol (entries on a reduced protocol in a second table of their own), ranked by the strict mean Qloss
over the bound at the largest N (the honest figure: the paper's median-based metric hides outliers);
the ± is :func:`~interferometer_gym.evaluation.se_repetitions_truths_fixed`. A resource env's results
(``MultiPassMZ-v0``, ``Ramsey-v0``) go to a section per protocol task (``evaluation.resource.TASKS``) with the task's
limits, computed by ``env.unwrapped.limits(N)``, ranked by RMSE.
:func:`make_results` evaluates every leaderboard entry (``scripts/make_results.py``): :data:`VARIANTS` x
:data:`AGENTS`, and :data:`RESOURCE_AGENTS` on every resource task.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from .. import RESOURCE_ENV_IDS
from ..evaluation import (
    PROTOCOLS,
    SUMMARY_PROBES,
    VARIANT_FIELDS,
    agent_env_kwargs,
    describe_variant,
    evaluate,
    jsonable,
    load_results,
    save_results,
    validate_results,
)
from ..evaluation.resource import ACTING_KWARGS, RESOURCE_PROTOCOLS, TASKS, resource_results
from ..files import atomic_files, check_output, figure_format, page_text, write_text
from ..loading import FileFormatError, read_json
from .cli import AgentFactory, default_results_path, results_table

__all__ = ["AGENTS", "MISSING", "RESOURCE_AGENTS", "VARIANTS", "Refused", "ResourceAgentFactory", "build",
           "check_page_paths", "check_results_folder", "entry_status", "is_reduced", "is_stale", "load_all",
           "make_results", "recorded_sizes", "resource_entry_status", "task_limits"]

VARIANT_KEYS = ("update", "device", "phase_range")

SUBMIT = """## How to submit an entry

1. Train an agent with a `predict(obs, state=None, episode_start=None, deterministic=True)` method and a
   `metadata` dict naming the env and variant it was trained for (`env_id`, `update`, `device`,
   `phase_range`), using training seeds below 10**6 (evaluation uses 10**6 and up).
2. Evaluate it with the full protocol (see [the protocol](protocol.md)), for example
   `python scripts/evaluate.py --agent path/to/agent --env FourArm-v0 --update likelihood --protocol core
   --out results/<your_name>.json`. Do not shrink the protocol (`--n-truths`, `--repetitions`,
   `--n-probes`) for a submission: the table shows the sizes used. On a resource task, e.g.
   `python scripts/evaluate.py --env MultiPassMZ-v0 --agent path/to/policy.npz --out results/<your_name>.json`
   (the `resource` protocol; the file records the task its env kwargs make).
3. Run `python scripts/leaderboard.py --overwrite` to rebuild this page and the figure, and open a pull request with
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


def check_results_folder(results_dir: str | Path) -> Path:
    """``results_dir`` as a ``Path`` when it is a folder, else ``FileNotFoundError`` / ``NotADirectoryError``."""
    results_dir = Path(results_dir)
    if results_dir.exists() and not results_dir.is_dir():
        raise NotADirectoryError(f"results folder {results_dir} is a file, not a folder")
    if not results_dir.is_dir():
        raise FileNotFoundError(f"results folder {results_dir} does not exist")
    return results_dir


def load_all(results_dir: Path) -> list[tuple[Path, dict]]:
    """Every ``*.json`` in ``results_dir``, validated (each summary recomputed from its curves), sorted by name.

    Two files holding the same run (same env, variant, protocol, agent and curves: a copy, whatever its
    name or layout) raise ``ValueError`` naming both, rather than being ranked as two entries.
    """
    entries, seen = [], {}
    for path in sorted(results_dir.glob("*.json")):
        results = load_results(path)
        run = json.dumps([group_key(results), results["agent"], results["curves"]] if not is_resource(results) else
                         [results["env"], results["env_kwargs"], results["agent"], results["squared_errors"]],
                         sort_keys=True)
        if run in seen:
            raise ValueError(f"{seen[run]} and {path} hold the same results (agent {results['agent']['name']!r}, "
                             "the same curves): remove one of them")
        seen[run] = path
        entries.append((path, results))
    return entries


def is_resource(results: dict) -> bool:
    """Whether ``results`` are a resource env's (``evaluation.resource.resource_results``)."""
    return results["env"] in RESOURCE_ENV_IDS


def extra_settings(results: dict) -> str:
    """Env kwargs beyond the variant (e.g. particle count), shown beside the agent."""
    extra = {k: v for k, v in results["variant"]["env_kwargs"].items() if k not in VARIANT_KEYS}
    return ", ".join(f"{k}={v}" for k, v in sorted(extra.items())) or "-"


def is_reduced(results: dict) -> bool:
    """Whether ``results`` used fewer truths, repetitions or probes (a resource env's: episodes) than its protocol
    (a quick check)."""
    if is_resource(results):
        return results["n_episodes"] != RESOURCE_PROTOCOLS[results["protocol"]]["n_episodes"]
    full = PROTOCOLS[results["protocol"]]
    return any(results[key] != full[key] for key in ("n_truths", "repetitions", "n_probes"))


def protocol_size(results: dict) -> str:
    size = f"{results['n_truths']}x{results['repetitions']}x{results['n_probes']}"
    return size + (" (reduced)" if is_reduced(results) else "")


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
                  link(path, out_dir)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def link(path: Path, out_dir: Path) -> str:
    """A results file's link from the page in ``out_dir``."""
    return f"[{path.name}]({Path(os.path.relpath(path, out_dir)).as_posix()})"


# -- the resource tasks' sections ------------------------------------------------------------------------------
RESOURCE_INTRO = """## Resource tasks

The resource envs' probes choose how much resource they spend, passes through the phase or a qubit's
evolution time, up to a budget N ([the resource tasks](resource-tasks.md); [the resource
protocol](protocol.md#the-resource-protocol)). One section per task, with the task's limits at its budget,
computed by `env.unwrapped.limits(N)`: the pi-corrected Heisenberg limit `pi / N`, the standard quantum limit
`1 / sqrt(N)` and `1 / sqrt(N F*)`, the asymptotic bound of the best Fisher information per unit resource
(asymptotic: at a finite budget an estimate that also uses the prior may come below it). Columns: the RMSE
of the final estimate (wrapped on a circle) ± its standard error (delta method, over the episodes), and the
RMSE over `pi / N` and over `1 / sqrt(N F*)`; ranked by RMSE. *settings*: the acting modes the agent ran in,
and the task a learned policy was trained on where it is another."""


def resource_limits(env_id: str, env_kwargs: dict[str, Any]) -> tuple[float, dict[str, float]]:
    """``(budget, limits)`` of the resource env ``gymnasium.make(env_id, **env_kwargs)``, computed by the env."""
    env = gym.make(env_id, **env_kwargs)
    budget = float(env.unwrapped.engine.budget)
    limits = {key: float(value) for key, value in env.unwrapped.limits(budget).items()}
    env.close()
    return budget, limits


def task_limits(task: str) -> tuple[float, dict[str, float]]:
    """``(budget, limits)`` of the protocol task ``task`` (``evaluation.resource.TASKS``)."""
    return resource_limits(*TASKS[task])


def _task_settings(results: dict) -> dict[str, Any]:
    """The env kwargs of a resource results file that say which task it is (its acting modes aside)."""
    return {k: v for k, v in results["env_kwargs"].items() if k not in ACTING_KWARGS}


def resource_group_key(results: dict) -> tuple[int, str]:
    """A resource results file's section: its protocol task (in :data:`TASKS` order), else its env and kwargs."""
    if results["task"] is not None:
        return 0, f"{list(TASKS).index(results['task']):03d} {results['task']}"
    return 1, f"{results['env']} {json.dumps(_task_settings(results), sort_keys=True)}"


def resource_table(entries: list[tuple[Path, dict]], out_dir: Path) -> list[str]:
    """One resource section's table, ranked by RMSE."""
    header = ["rank", "agent", "settings", "RMSE ± SE", "RMSE x N / pi ± SE", "RMSE / Fisher-rate limit",
              "probes per episode", "episodes", "wall time (s)", "results"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    ranked = sorted(entries, key=lambda e: (e[1]["rmse"], e[1]["agent"]["name"]))
    for rank, (path, res) in enumerate(ranked, start=1):
        settings = [f"{k}={v}" for k, v in sorted(res["env_kwargs"].items()) if k in ACTING_KWARGS]
        trained_on = res["agent"]["metadata"].get("task")
        if trained_on is not None and trained_on != res["task"]:
            settings.append(f"trained on {trained_on}")
        episodes = f"{res['n_episodes']}" + (" (reduced)" if is_reduced(res) else "")
        cells = [str(rank), res["agent"]["name"], ", ".join(settings) or "-",
                 f"{res['rmse']:.4g} ± {res['rmse_se']:.2g}",
                 f"{res['rmse_over_heisenberg']:.3f} ± {res['rmse_over_heisenberg_se']:.3f}",
                 f"{res['rmse'] / res['limits']['fisher_rate']:.3f}", f"{res['mean_probes']:.1f}", episodes,
                 f"{res['wall_time_s']:.1f}", link(path, out_dir)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def resource_sections(groups: dict[tuple[int, str], list[tuple[Path, dict]]], out_dir: Path) -> list[str]:
    """The resource sections of the page: per task its limits (computed now; a file whose recorded limits differ
    is refused, naming it) and its tables (a reduced run's on their own)."""
    lines = [RESOURCE_INTRO, ""] if groups else []
    for _, entries in sorted(groups.items()):
        first = entries[0][1]
        env_id, task = first["env"], first["task"]
        kwargs = TASKS[task][1] if task is not None else _task_settings(first)
        budget, limits = resource_limits(env_id, kwargs)
        for path, res in entries:
            recorded = res["limits"]
            if res["budget"] != budget or any(not np.isclose(recorded[k], v, rtol=1e-9, atol=0) for k, v in
                                              limits.items()):
                raise ValueError(f"{path}: its budget and limits ({res['budget']:g}, {recorded}) are not those the "
                                 f"env computes now ({budget:g}, {limits}): re-evaluate it "
                                 "(scripts/make_results.py --overwrite-stale)")
        title = f"### Resource task `{task}`: {env_id}" if task is not None else f"### {env_id}"
        lines += [f"{title} `{kwargs}`, protocol `{first['protocol']}`", "",
                  f"Limits at N = {budget:g} (`env.unwrapped.limits(N)`): `pi / N` = {limits['heisenberg']:.4g}, "
                  f"`1 / sqrt(N)` = {limits['sql']:.4g}, `1 / sqrt(N F*)` = {limits['fisher_rate']:.4g}.", ""]
        full = [entry for entry in entries if not is_reduced(entry[1])]
        reduced = [entry for entry in entries if is_reduced(entry[1])]
        if full:
            lines += [*resource_table(full, out_dir), ""]
        if reduced:
            lines += [REDUCED_NOTE, "", *resource_table(reduced, out_dir), ""]
    return lines


def plot(groups: dict[tuple, list[tuple[Path, dict]]]) -> Any:
    """The figure (a matplotlib ``Figure``): one panel per group, N x Qloss / bound against N, strict mean solid,
    paper metric dashed."""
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
    for ax, (key, entries) in zip(axes, groups.items(), strict=False):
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
    return fig


INTRO = """Columns: Qloss summed over the phases, divided by the quantum Cramér-Rao bound
(`2.5 / N` for FourArm, `1 / N` for MZ) at N = 10, 30, 100 probes. *paper* is the paper's figure of merit
(mean over truths of the median over repetitions), *strict* the mean over all runs; tables are ranked by
the strict figure at the largest N. *outliers*: fraction of runs with Qloss > 10 x bound. Every results
file is validated against the results schema. The ± after the strict figure is its standard error over
the repetitions with the truths held fixed (`se_repetitions_truths_fixed`: the truths are a shipped set);
differences smaller than about two standard errors are not resolved. See [the protocol](protocol.md).

The bound is the ideal device's for every device. On `device="imperfect"`, the simulated chip, it bounds
nothing: the chip detects only part of its bunched two-photon events (`bunched_efficiency` in
`devices.make_chip`) and counts each detected event as one probe (post-selection: a lost pair costs no
probe), so one of its probes can carry more information than the ideal quantum bound allows. An agent
that probes where pairs are lost gains from that: Fisher-greedy, which reads the chip's Fisher information
from its surrogate, leads the v1 learned chip section so. Those sections rank agents on the chip; their
figures are not distances to a bound."""


#: Above a group's table of entries evaluated on a reduced protocol.
REDUCED_NOTE = ("Reduced protocol (quick checks with fewer truths, repetitions or probes), ranked on their own: "
                "not comparable with the full protocol's ranks.")


def check_page_paths(out: Path, figure: Path | None, overwrite: bool) -> None:
    """Refuse, before any work, a page and figure that could not be written: each through
    :func:`~interferometer_gym.files.check_output`, the figure's suffix a format matplotlib writes
    (:func:`~interferometer_gym.files.figure_format`), and not both the same file."""
    check_output(out, overwrite, create_parent=True)
    if figure is not None:
        check_output(figure, overwrite, create_parent=True)
        figure_format(figure)
        if Path(figure).resolve() == Path(out).resolve():
            raise ValueError(f"--figure and --out name the same file, {out}: give the figure its own name")


def build(results_dir: Path, out: Path, figure: Path, overwrite: bool = False) -> tuple[str, Path | None]:
    """Write the leaderboard page and, when there are results, its figure; return the page text and the figure.

    Both paths are checked (:func:`~interferometer_gym.files.check_output`) before anything is written, and
    the two are committed together (:func:`~interferometer_gym.files.atomic_files`, the figure first): both
    are replaced or neither is.
    """
    out, figure = Path(out), Path(figure)
    groups: dict[tuple, list[tuple[Path, dict]]] = defaultdict(list)
    resource_groups: dict[tuple[int, str], list[tuple[Path, dict]]] = defaultdict(list)
    for path, res in load_all(Path(results_dir)):
        if is_resource(res):
            resource_groups[resource_group_key(res)].append((path, res))
        else:
            groups[group_key(res)].append((path, res))
    groups = dict(sorted(groups.items()))
    check_page_paths(out, figure if groups else None, overwrite)
    lines = [INTRO, ""]
    if groups:
        lines += [f"![N x Qloss / bound against N]({Path(os.path.relpath(figure, out.parent)).as_posix()})", ""]
    elif not resource_groups:
        lines += ["No results yet.", ""]
    for key, entries in groups.items():
        env, update, device, phase_range, protocol = key
        title = f"## {env}: update `{update}`, device `{device}`, phase range `{phase_range}`, protocol `{protocol}`"
        lines += [title, ""]
        full = [entry for entry in entries if not is_reduced(entry[1])]
        reduced = [entry for entry in entries if is_reduced(entry[1])]
        if full:
            lines += [*table(full, out.parent), ""]
        if reduced:  # fewer truths, repetitions or probes: not comparable with the full protocol's ranks
            lines += [REDUCED_NOTE, "", *table(reduced, out.parent), ""]
    lines += resource_sections(resource_groups, out.parent)
    lines.append(SUBMIT)
    text = page_text("Leaderboard", "\n".join(lines), "scripts/leaderboard.py",
                     note="Built from `results/*.json` only.")
    if not groups:
        write_text(out, text, overwrite, create_parent=True)
        return text, None
    fig = plot(groups)
    with atomic_files([figure, out], overwrite, ["wb", "w"], create_parent=True) as (figure_file, page_file):
        fig.savefig(figure_file, format=figure_format(figure))
        page_file.write(text)
    return text, figure


# -- filling results/ -----------------------------------------------------------------------------
#: The leaderboard variants: (env id, variant kwargs as passed to the env and to load_agent).
VARIANTS = [
    ("FourArm-v0", {"update": "likelihood", "device": "ideal"}),
    ("FourArm-v0", {"update": "learned", "device": "ideal"}),
    ("FourArm-v0", {"update": "learned", "device": "imperfect"}),  # the paper's "experiment": NN update on a chip
    ("FourArm-v0", {"update": "likelihood", "device": "imperfect"}),  # the ideal model, mismatched to the chip
    ("MZ-v0", {"update": "likelihood", "device": "ideal", "phase_range": "full"}),
    ("MZ-v0", {"update": "likelihood", "device": "ideal", "phase_range": "half"}),
    # v1, the ids to benchmark on: the robust filter, and the learned updates on a moving cloud
    ("FourArm-v1", {"update": "likelihood", "device": "ideal"}),
    ("FourArm-v1", {"update": "learned", "device": "ideal"}),
    ("FourArm-v1", {"update": "learned", "device": "imperfect"}),
    ("MZ-v1", {"update": "likelihood", "device": "ideal", "phase_range": "full"}),
]
#: Agent names, resolved by the agent factory (simple baselines and shipped trained agents).
AGENTS = ["random", "zero", "fisher-greedy", "bayes-risk", "info-gain", "cem", "ppo"]
#: The resource envs' agents, evaluated on every protocol task (``evaluation.resource.TASKS``).
RESOURCE_AGENTS = ["random", "higgins-berry", "sigma-inverse", "pgh", "exp-sparse", "bayes-risk", "info-gain",
                   "static-schedule", "cem", "ppo"]
#: ``factory(name, env_id, env_kwargs) -> (agent factory, agent metadata, env kwargs)``: the signature of
#: ``baselines.registry.resolve_resource_agent`` (the package never imports ``baselines``).
ResourceAgentFactory = Callable[[str, str, dict[str, Any]], tuple[Callable[[Any, int], Any], dict, dict]]


#: What :func:`entry_status` says of an existing results file: keep it, or why it would be replaced.
CURRENT, STALE, INVALID, UNREADABLE = "current", "stale", "invalid", "unreadable"
#: The status :func:`make_results` with ``check_only`` gives an entry whose agent is available and has no file yet.
MISSING = "missing"


def _file_status(path: Path) -> tuple[str, str, Any]:
    """``(status, why, data)`` of a results file as a file: :data:`UNREADABLE` or :data:`INVALID` with the error,
    else :data:`CURRENT` and its data (whose entry decides whether it is stale)."""
    try:
        data = read_json(path, "results")
    except (OSError, ValueError) as err:
        return UNREADABLE, str(err), None
    try:
        validate_results(data, source=str(path))
    except ValueError as err:
        return INVALID, str(err), None
    return CURRENT, "", data


def entry_status(path: Path, agent: object, env_id: str, variant: dict) -> tuple[str, str]:
    """``(status, why)`` of the results file ``path`` of an entry: :data:`CURRENT` (``why`` empty),
    :data:`STALE` (valid, but made with another agent's metadata or another build of the variant: ``why``
    says which), :data:`INVALID` (JSON, but not a valid results file, e.g. an older ``schema_version``:
    the validation error) or :data:`UNREADABLE` (not readable as JSON: the read or parse error)."""
    status, why, data = _file_status(path)
    if status != CURRENT:
        return status, why
    if data["agent"]["metadata"] != jsonable(getattr(agent, "metadata", None) or {}):
        return STALE, "made with another agent (its metadata differ from the agent's now)"
    described = describe_variant(env_id, agent_env_kwargs(agent, env_id, variant))  # as evaluate() records it
    changed = [k for k in VARIANT_FIELDS if data["variant"][k] != described[k]]
    if changed:
        return STALE, f"made with another build of the variant ({', '.join(f'variant/{k}' for k in changed)} differ)"
    return CURRENT, ""


def resource_entry_status(path: Path, metadata: dict, env_id: str, env_kwargs: dict) -> tuple[str, str]:
    """:func:`entry_status` of a resource entry: stale when made with another agent's ``metadata``, other env
    kwargs, or where the env computes another budget or other limits now."""
    status, why, data = _file_status(path)
    if status != CURRENT:
        return status, why
    if data["agent"]["metadata"] != jsonable(metadata):
        return STALE, "made with another agent (its metadata differ from the agent's now)"
    if data["env_kwargs"] != jsonable(env_kwargs):
        return STALE, f"made with other env kwargs ({data['env_kwargs']}, not {jsonable(env_kwargs)})"
    budget, limits = resource_limits(env_id, env_kwargs)
    if data["budget"] != budget or any(not np.isclose(data["limits"][k], v, rtol=1e-9, atol=0)
                                       for k, v in limits.items()):
        return STALE, "the env computes another budget or other limits now"
    return CURRENT, ""


def is_stale(path: Path, agent: object, env_id: str, variant: dict) -> bool:
    """Whether a valid results file was made with another agent (metadata) or build of the variant.

    A file that is not a valid results file is not "stale": it raises ``ValueError`` (a
    :class:`~interferometer_gym.loading.FileFormatError` when it is unreadable) with the reason;
    :func:`entry_status` tells the cases apart without raising.
    """
    status, why = entry_status(path, agent, env_id, variant)
    if status in (INVALID, UNREADABLE):
        raise (FileFormatError if status == UNREADABLE else ValueError)(why)
    return status == STALE


def recorded_sizes(path: Path) -> dict[str, int]:
    """``n_truths``, ``repetitions``, ``n_probes`` (a resource env's: ``n_episodes``) of a results file of any schema
    version ({} if unreadable)."""
    try:
        data = read_json(path, "results")
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict):
        return {}
    return {k: data[k] for k in ("n_truths", "repetitions", "n_probes", "n_episodes") if isinstance(data.get(k), int)}


class Refused(NamedTuple):
    """An existing results file :func:`make_results` did not replace: its path, status and why."""

    path: Path
    status: str
    why: str

    def __str__(self) -> str:
        return f"{self.path}: {self.status}: {self.why}"


class _Entry(NamedTuple):
    """One leaderboard entry for :func:`make_results`: its results file, how its agent is had (raising when it
    cannot be), whether a file is current for that agent, and how it is evaluated at given sizes."""

    out: Path
    agent: Callable[[], Any]
    status: Callable[[Path, Any], tuple[str, str]]
    run: Callable[[Any, dict[str, int]], dict[str, Any]]


def _probe_entries(agent_factory: AgentFactory, results_dir: Path, protocol: str,
                   agents: Sequence[str]) -> list[_Entry]:
    def entry(env_id: str, variant: dict, name: str) -> _Entry:
        return _Entry(default_results_path(env_id, variant, name, protocol, results_dir),
                      lambda: agent_factory(name, env_id, variant, {}, 0),
                      lambda out, agent: entry_status(out, agent, env_id, variant),
                      lambda agent, sizes: evaluate(agent, env_id, variant, protocol, agent_name=name,
                                                    progress=sys.stderr.isatty(), **sizes))

    return [entry(env_id, variant, name) for env_id, variant in VARIANTS for name in agents]


def _resource_entries(resource_factory: ResourceAgentFactory, results_dir: Path,
                      agents: Sequence[str]) -> list[_Entry]:
    def entry(task: str, name: str) -> _Entry:
        env_id, kwargs = TASKS[task]
        return _Entry(default_results_path(task, {}, name, "resource", results_dir),
                      lambda: resource_factory(name, env_id, kwargs),
                      lambda out, agent: resource_entry_status(out, agent[1], env_id, agent[2]),
                      lambda agent, sizes: resource_results(agent[0], env_id, agent[2], agent_name=name,
                                                            agent_metadata=agent[1], **sizes))

    return [entry(task, name) for task in TASKS for name in agents]


def make_results(agent_factory: AgentFactory, results_dir: Path, protocol: str = "core", only: str | None = None,
                 overwrite: bool = False, overwrite_stale: bool = False, agents: Sequence[str] = tuple(AGENTS),
                 resource_factory: ResourceAgentFactory | None = None, resource_agents: Sequence[str] = tuple(
                     RESOURCE_AGENTS), check_only: bool = False) -> tuple[list[Path], list[str], list[Refused]]:
    """Evaluate every :data:`VARIANTS` x ``agents`` entry into ``results_dir`` (``scripts/make_results.py`` passes
    the agents of the ``baselines`` registry) and, given a ``resource_factory``, every resource task
    (``evaluation.resource.TASKS``) x ``resource_agents`` entry with the ``resource`` protocol
    (``<task>_<agent>_resource.json``); return ``(written, unavailable, refused)``.

    A missing file is evaluated and written. An existing file is never replaced unless asked: a current one
    (:func:`entry_status`, :func:`resource_entry_status`) is kept; a stale, invalid or unreadable one is kept too
    and listed in ``refused`` (path, status, why). With ``overwrite_stale`` those are re-evaluated at the sizes they
    recorded (a reduced entry stays reduced; an unreadable file records none: the full protocol) and replaced; with
    ``overwrite`` every existing file is re-evaluated with the full protocol and replaced. Every file is
    written atomically (``save_results``). ``agent_factory`` is ``baselines.registry.resolve_agent``'s
    signature, ``resource_factory`` ``resolve_resource_agent``'s; an agent they cannot provide (``KeyError``,
    ``ValueError``, ``TypeError``, ``FileNotFoundError``, ``NotImplementedError``) is listed as unavailable with
    the reason. With ``check_only`` nothing is evaluated or written: every entry that is not current is listed in
    ``refused``, a missing file as :data:`MISSING` (``scripts/make_results.py --check``; a test holds the shipped
    ``results/`` to it).
    """
    if check_only and (overwrite or overwrite_stale):
        raise ValueError("check_only evaluates nothing; it does not go with overwrite or overwrite_stale")
    results_dir = check_results_folder(results_dir)
    entries = _probe_entries(agent_factory, results_dir, protocol, agents)
    if resource_factory is not None:
        entries += _resource_entries(resource_factory, results_dir, resource_agents)
    names = [entry.out.name for entry in entries]
    if only is not None and not any(only in name for name in names):
        raise ValueError(f"--only {only!r} is in no entry's results file name (of {len(names)}, e.g. {names[0]}: "
                         "<env>_<update>_<device>[_<phase range>]_<agent>_<protocol>.json, "
                         "<task>_<agent>_resource.json)")
    unavailable, written, refused = [], [], []
    for entry in entries:
        out = entry.out
        if only and only not in out.name:
            continue
        try:
            agent = entry.agent()
        except (KeyError, ValueError, TypeError, FileNotFoundError, NotImplementedError) as err:
            unavailable.append(f"{out.name}: {type(err).__name__}: {err}")
            print(f"unavailable {out.name}: {err}")
            continue
        sizes: dict[str, int] = {}
        exists = os.path.lexists(out)
        if check_only and not exists:
            refused.append(Refused(out, MISSING, "no results file yet"))
            print(f"missing: {out}")
            continue
        if exists and not overwrite:
            status, why = entry.status(out, agent)
            if status == CURRENT:
                print(f"keep {out}")
                continue
            if not overwrite_stale:  # check_only comes here too
                refused.append(Refused(out, status, why))
                print(f"not replaced ({status}; --overwrite-stale or --overwrite to replace): {out}: {why}")
                continue
            sizes = recorded_sizes(out)  # a reduced entry stays reduced
        start = time.perf_counter()
        results = entry.run(agent, sizes)
        save_results(results, out, overwrite=exists)  # an existing file only when asked (above)
        print(results_table(results))
        print(f"wrote {out} ({time.perf_counter() - start:.0f} s)\n")
        written.append(out)
    return written, unavailable, refused
