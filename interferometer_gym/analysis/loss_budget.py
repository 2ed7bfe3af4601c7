"""Where an agent loses to the quantum Cramér-Rao bound: the probes it chose, or the env's filter.

The analysis behind ``scripts/loss_budget.py`` and ``docs/loss-budget.md``. The agent plays the
protocol's episodes (the evaluator's truths and seeds). At N = 10, 30 and 100 :func:`loss_budget`
reports, each divided by the bound ``Tr F_Q^-1 / N``:

- **env filter**: the strict mean Qloss of the env's own estimate (what the leaderboard shows);
- **reference filter**: the strict mean Qloss of a larger Liu-West filter (``--reference-particles``,
  exact model) fed the same controls and outcomes: what the same data are worth to a nearly exact
  Bayesian estimator. The gap between the two is the cost of the env's filter;
- **reference Tr Cov**: that filter's mean posterior variance. For an exact posterior and truths
  drawn from the prior it equals the expected Qloss, so a large gap flags an unconverged reference;
- **probe information**: ``Tr[(sum_t F_C(phi + c_t))^-1]`` at the true phase, the Cramér-Rao bound of
  the probes the agent chose (mean over runs). Its excess over 1 is information lost by probing
  away from the optimal points. Controls chosen from data make this a diagnostic, not a bound.

Beside these, the result's ``health`` (per N) reports the filter's health: the standard errors of both strict
means over runs and ``apart``, the share of runs whose env and reference estimates lie more than
:data:`APART` rad apart (the runs where the env's filter, not the data, decides the error); ``lost_truth``
audits the runs above ``LOST_FACTOR`` times the bound at the last N: in how many the whole history's
log-likelihood favours the truth over the env's estimate (the filter lost the truth) rather than the
estimate (the data themselves mislead).

The device must have a known model (``--device ideal``); the update may be any (``--update learned``
compares the learned update with the exact one on the same data). The env id may be any version
(``FourArm-v1``); ``env_kwargs`` may set ``resample`` (e.g. a v0 agent on ``FourArm-v0`` with
``{"resample": "soft_liu_west"}``, the ``-v1`` filter).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..beliefs import ParticleFilter, uniform_particles
from ..envs.engine import MAX_MEMORY_BYTES, check_engine_size
from ..envs.variants import make_variant
from ..evaluation import (
    EVALUATION_SEED,
    PROTOCOLS,
    SUMMARY_PROBES,
    agent_env_kwargs,
    check_agent_variant,
    describe_variant,
    jsonable,
    protocol_truths,
    rollout_info,
)
from ..families import family_of_env
from ..files import page_text, write_page
from ..loading import FileFormatError, read_json
from ..physics import InterferometerModel
from ..validation import check_positive_int
from .cli import AgentFactory

__all__ = [
    "APART",
    "COLUMNS",
    "LOST_FACTOR",
    "PAGE_ENTRIES",
    "REFERENCE_PARTICLES",
    "filter_health",
    "format_table",
    "history_log_likelihood",
    "loss_budget",
    "lost_truth_audit",
    "page",
    "page_command",
    "page_results",
    "page_results_json",
    "probe_information_bound",
    "read_page_results",
    "reference_filter",
    "write_loss_budget_page",
]

#: The sections of the generated page: (env id, variant kwargs, agent names). On ``-v1`` the agents are the
#: shipped ones, trained on v0 but for the MZ-v1 CEM (an agent of one version acts on every other, docs/design.md
#: §6.2).
PAGE_ENTRIES = [
    ("FourArm-v0", {"update": "likelihood", "device": "ideal"}, ["random", "zero", "fisher-greedy", "cem", "ppo"]),
    ("FourArm-v0", {"update": "learned", "device": "ideal"}, ["random", "cem"]),
    ("MZ-v0", {"update": "likelihood", "device": "ideal", "phase_range": "full"}, ["random", "cem"]),
    ("FourArm-v1", {"update": "likelihood", "device": "ideal"},
     ["random", "zero", "fisher-greedy", "bayes-risk", "cem", "ppo"]),
    ("FourArm-v1", {"update": "learned", "device": "ideal"}, ["random", "cem"]),
    ("MZ-v1", {"update": "likelihood", "device": "ideal", "phase_range": "full"}, ["random", "cem"]),
]
#: The reference filter's particles unless told otherwise.
REFERENCE_PARTICLES = 20_000
#: Runs the reference filter replays at once (its memory is that of an env engine of this many envs).
REFERENCE_BATCH = 250
COLUMNS = ("env_filter", "reference_filter", "reference_trace_cov", "probe_information")
#: Env and reference estimates further apart than this (rad, Euclidean) count in ``health["apart"]``.
APART = 0.2
#: The lost-truth audit covers the runs whose env Qloss exceeds this many times the bound ``Tr F_Q^-1 / N``.
LOST_FACTOR = 10.0


def history_log_likelihood(model: InterferometerModel, phases: np.ndarray, controls: np.ndarray,
                           outcomes: np.ndarray) -> np.ndarray:
    """``sum_t log P(d_t | phases + c_t)`` per run: ``phases`` ``(R, k)``, ``controls`` ``(R, N, k)``, ``outcomes``
    ``(R, N)``; ``-inf`` where an outcome is impossible at those phases."""
    probs = model.probabilities(np.asarray(phases, float)[:, None, :] + controls)  # (R, N, D)
    picked = np.take_along_axis(probs, np.asarray(outcomes)[..., None], axis=-1)[..., 0]
    with np.errstate(divide="ignore"):
        return np.log(picked).sum(axis=1)


def lost_truth_audit(model: InterferometerModel, truths: np.ndarray, estimates: np.ndarray, controls: np.ndarray,
                     outcomes: np.ndarray, qloss: np.ndarray, threshold: float,
                     reference_qloss: np.ndarray) -> dict[str, Any]:
    """For the runs with ``qloss > threshold``: how many there are, in how many the full history's log-likelihood
    favours the truth over the estimate (``truth_favoured``: the filter lost the truth), of those how many the
    reference filter lost as well (``reference_also_lost``: its Qloss on the same data, ``reference_qloss``, above
    the threshold too: a loss a filter 20 times larger shares, not one of the env filter's size alone) and the
    median of ``log L(truth) - log L(estimate)`` over them (``median_log_ratio``; None without such runs)."""
    lost = np.flatnonzero(qloss > threshold)
    if lost.size == 0:
        return {"runs": 0, "truth_favoured": 0, "reference_also_lost": 0, "median_log_ratio": None}
    ratio = (history_log_likelihood(model, truths[lost], controls[lost], outcomes[lost])
             - history_log_likelihood(model, estimates[lost], controls[lost], outcomes[lost]))
    favoured = ratio > 0
    return {"runs": int(lost.size), "truth_favoured": int(np.sum(favoured)),
            "reference_also_lost": int(np.sum(favoured & (reference_qloss[lost] > threshold))),
            "median_log_ratio": float(np.median(ratio))}


def probe_information_bound(model: InterferometerModel, truths: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """``Tr[(sum_{s <= t} F_C(truth + c_s))^-1]`` per run and probe count.

    ``truths`` has shape ``(R, k)``, ``controls`` ``(R, N, k)``; returns ``(R, N)``, ``inf`` where the
    summed information is singular (fewer informative probes than phases).
    """
    truths, controls = np.asarray(truths, float), np.asarray(controls, float)
    if controls.ndim != 3 or truths.shape != (controls.shape[0], controls.shape[2]):
        raise ValueError(f"truths (R, k) and controls (R, N, k) do not match: {truths.shape}, {controls.shape}")
    information = np.cumsum(model.fisher_information(truths[:, None, :] + controls), axis=1)
    eigenvalues = np.linalg.eigvalsh(information)
    tiny = 1e-12 * np.maximum(eigenvalues[..., -1:], 1e-300)
    with np.errstate(divide="ignore"):
        return np.where(eigenvalues > tiny, 1.0 / eigenvalues, np.inf).sum(axis=-1)


def reference_filter(env_id: str, variant: dict[str, Any], n_particles: int, truths: np.ndarray,
                     controls: np.ndarray, outcomes: np.ndarray, seed: int, batch_size: int = REFERENCE_BATCH,
                     visibility: float = 1.0,
                     resample: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Replay controls and outcomes ``(R, N, ...)`` through a particle filter with the exact model.

    Particles drawn from the prior, Liu-West resampling unless ``resample=False`` (then plain importance
    sampling). Run ``r`` draws its particles and moves from ``default_rng([seed, r])``. Returns the
    Qloss and the posterior ``Tr Cov`` after each probe, both ``(R, N)``, and the final estimates ``(R, k)``.
    """
    family = family_of_env(env_id).at(variant.get("phase_range"))
    reference = make_variant(family, update="likelihood", device="ideal", n_particles=n_particles,
                             visibility=visibility)
    fam = reference.family
    n_runs, n_probes = outcomes.shape
    qloss, trace = np.empty((n_runs, n_probes)), np.empty((n_runs, n_probes))
    estimates = np.empty((n_runs, fam.n_phases))
    for start in range(0, n_runs, batch_size):
        runs = np.arange(start, min(start + batch_size, n_runs))
        rngs = [np.random.default_rng([seed, int(r)]) for r in runs]
        belief = ParticleFilter(reference.proxy, fam.low, fam.high, runs.size, n_particles, resample=resample)
        belief.reset(np.arange(runs.size), np.stack([uniform_particles(rng, fam.low, fam.high, n_particles)
                                                     for rng in rngs]))
        for t in range(n_probes):
            belief.update(np.ascontiguousarray(controls[runs, t]), np.ascontiguousarray(outcomes[runs, t]), rngs)
            qloss[runs, t] = ((belief.mean - truths[runs]) ** 2).sum(axis=1)
            trace[runs, t] = belief.covariance.trace(axis1=1, axis2=2)
        estimates[runs] = belief.mean
    return qloss, trace, estimates


def loss_budget(agent: Any, env_id: str, variant: dict[str, Any], env_kwargs: dict[str, Any] | None = None,
                protocol: str = "core", n_truths: int | None = None, repetitions: int | None = None,
                reference_particles: int = REFERENCE_PARTICLES, seed: int = EVALUATION_SEED) -> dict[str, Any]:
    """The four numbers of the module docstring at N = 10, 30, 100 (each over the bound), as a dict."""
    env_kwargs = agent_env_kwargs(agent, env_id, env_kwargs)  # the modes the agent acts in
    described = describe_variant(env_id, {**variant, **env_kwargs})
    if described["device"] != "ideal":
        raise ValueError(f"the loss budget needs a device with a known model (device='ideal'), "
                         f"got device={described['device']!r}")
    check_agent_variant(agent, env_id, described)
    check_positive_int("reference_particles", reference_particles)
    for name, value in (("n_truths", n_truths), ("repetitions", repetitions)):
        if value is not None:  # None: the protocol's
            check_positive_int(name, value)
    sizes = dict(PROTOCOLS[protocol])
    if n_truths is not None and n_truths > sizes["n_truths"]:  # a slice would silently give fewer
        raise ValueError(f"n_truths (--n-truths) must be at most the {protocol} protocol's {sizes['n_truths']} "
                         f"truths, got {n_truths}")
    truths = protocol_truths(env_id, protocol, described["phase_range"])[: n_truths or sizes["n_truths"]]
    reps = repetitions or sizes["repetitions"]
    try:  # the reference filter's batches, before the agent's rollouts rather than after them
        check_engine_size(min(REFERENCE_BATCH, truths.shape[0] * reps), reference_particles,
                          family_of_env(env_id).at(described["phase_range"]), MAX_MEMORY_BYTES)
    except ValueError as err:
        raise ValueError(f"reference_particles (--reference-particles): {err}") from None
    start = time.perf_counter()
    record = rollout_info(agent, env_id, {**variant, **env_kwargs}, truths, reps, seed,
                          n_probes=sizes["n_probes"], keys=("qloss", "control", "outcome", "estimate"))
    rollout_time = time.perf_counter() - start
    run_truths = np.repeat(truths, reps, axis=0)
    controls = record["control"].reshape(run_truths.shape[0], sizes["n_probes"], -1)
    outcomes = record["outcome"].reshape(run_truths.shape[0], sizes["n_probes"])
    visibility = float(env_kwargs.get("visibility", 1.0))
    family = family_of_env(env_id).at(described["phase_range"])
    probe_bound = probe_information_bound(family.ideal_model(visibility), run_truths, controls)
    ref_qloss, ref_trace, ref_estimates = reference_filter(env_id, described, reference_particles, run_truths,
                                                           controls, outcomes, seed, visibility=visibility)
    env_qloss = record["qloss"].reshape(run_truths.shape[0], sizes["n_probes"])
    env_estimates = record["estimate"].reshape(run_truths.shape[0], sizes["n_probes"], -1)[:, -1]
    rows, health = {}, {}
    n_runs = run_truths.shape[0]
    for n in SUMMARY_PROBES:
        if n > sizes["n_probes"]:
            continue
        scale = n / family.bound
        values = (env_qloss, ref_qloss, ref_trace, probe_bound)
        rows[str(n)] = {column: float(v[:, n - 1].mean() * scale) for column, v in zip(COLUMNS, values, strict=True)}
        health[str(n)] = {f"{name}_se": float(v[:, n - 1].std(ddof=1) / np.sqrt(n_runs) * scale) if n_runs > 1
                          else None for name, v in (("env_filter", env_qloss), ("reference_filter", ref_qloss))}
    last = sizes["n_probes"]
    health[str(last)] = {**health.get(str(last), {}),
                         "apart": float(np.mean(np.linalg.norm(env_estimates - ref_estimates, axis=1) > APART))}
    lost = lost_truth_audit(family.ideal_model(visibility), run_truths, env_estimates, controls, outcomes,
                            env_qloss[:, -1], LOST_FACTOR * family.bound / last, ref_qloss[:, -1])
    return {
        "env": env_id,
        "variant": jsonable(described),
        "agent": getattr(agent, "metadata", {}).get("name") or type(agent).__name__,
        "protocol": protocol,
        "n_truths": int(truths.shape[0]),
        "repetitions": int(reps),
        "seed": int(seed),
        "reference_particles": int(reference_particles),
        "budget": rows,
        "health": health,
        "lost_truth": lost,
        "rollout_time_s": rollout_time,
        "wall_time_s": time.perf_counter() - start,
    }


def filter_health(result: dict[str, Any]) -> dict[str, Any]:
    """The filter's health at the last N of a :func:`loss_budget` result: the env filter's strict mean over the
    reference's (``env_over_reference``; None where the budget has no row at that N), the share of runs whose
    estimates are more than :data:`APART` apart (``apart``), and the lost-truth audit's runs above
    :data:`LOST_FACTOR` x the bound (``audited``), split into those whose data favour the truth
    (``filter_caused``: the filter lost it; ``reference_also_lost`` of them the reference lost too) and the
    estimate (``data_caused``)."""
    last = list(result["health"])[-1]
    row, lost = result["budget"].get(last), result["lost_truth"]
    return {"n": int(last), "env_over_reference": None if row is None else row["env_filter"] / row["reference_filter"],
            "apart": result["health"][last]["apart"], "audited": lost["runs"], "filter_caused": lost["truth_favoured"],
            "reference_also_lost": lost["reference_also_lost"], "data_caused": lost["runs"] - lost["truth_favoured"],
            "median_log_ratio": lost["median_log_ratio"]}


def format_table(result: dict[str, Any]) -> str:
    """The budget rows (each over the bound, strict means with their standard errors), then the filter's health."""
    lines = ["    N  env filter (SE)    reference filter (SE)  reference Tr Cov  probe information"]
    for n, row in result["budget"].items():
        se = {key: "" if value is None else f"({value:.3f})" for key, value in result["health"][n].items()
              if key.endswith("_se")}
        lines.append(f"{int(n):5d}  {row['env_filter']:7.3f} {se['env_filter_se']:>9}  "
                     f"{row['reference_filter']:11.3f} {se['reference_filter_se']:>9}  "
                     f"{row['reference_trace_cov']:16.3f}  {row['probe_information']:17.3f}")
    health = filter_health(result)
    lines.append(f"N = {health['n']}: env and reference estimates more than {APART} rad apart in "
                 f"{100 * health['apart']:.2f}% of runs; {health['audited']} runs above "
                 f"{LOST_FACTOR:g}x the bound, in {health['filter_caused']} of them the data favour the truth over "
                 f"the estimate ({health['reference_also_lost']} lost by the reference too; median log-likelihood "
                 f"ratio {health['median_log_ratio']})")
    return "\n".join(lines)


PAGE_TITLE = "Loss budget: probes or filter?"
PAGE_INTRO = """Each agent plays the `{protocol}` protocol's episodes ({n_truths} truths x {repetitions} repetitions,
evaluation seeds from {seed}). Every number is a strict mean (over all runs) divided by the bound
`Tr F_Q^-1 / N`:

- **env filter**: Qloss of the env's own estimate, as on the [leaderboard](leaderboard.md);
- **reference filter**: Qloss of a {reference_particles}-particle Liu-West filter with the exact model,
  fed the same controls and outcomes: what the same data are worth to a nearly exact Bayesian estimator;
- **reference Tr Cov**: that filter's mean posterior variance (for an exact posterior it matches the
  expected Qloss of truths drawn from the prior: a check on the reference);
- **probe information**: `Tr[(sum_t F_C(phi + c_t))^-1]` at the true phase, the Cramér-Rao bound of
  the probes the agent chose. Its excess over 1 is information lost by probing away from the optimal
  points. Adaptive controls depend on the data, so this is a diagnostic, not a bound on the Qloss.

Reading a row: env filter above reference filter is the cost of the env's filter; reference filter
above probe information is what a Bayesian estimator loses on top of the probes' Fisher information
at this N (the bounded prior helps at small N, so it can also be below); probe information above 1 is
the policy's share. On MZ every probe carries unit Fisher information (V = 1), so that column is
1 and the whole excess is the estimator's (the ambiguity of `[0, 2 pi)`). Zero control probes each run
at `theta = phi` only: its mean is dominated by truths near the surface `theta_3 = theta_1 + theta_2`
where the four-arm `F_C` is singular.

Below each section's table, the filter's health at N = {last}: **env ÷ reference**, the env filter's strict
mean over the reference filter's (1 when the env's filter costs nothing on these data); **apart**, the share
of runs whose final env and reference estimates are more than {apart} rad apart (the runs in which the env's
filter, not the data, decides the error); and the lost-truth audit of the runs whose env Qloss is above
{lost_factor:g}x the bound: in how many the whole history's log-likelihood favours the truth over the env's
estimate (**filter-caused**: the data held the truth and the filter lost it; **of which the reference lost too**:
those in which the reference filter, fed the same data, is also above {lost_factor:g}x the bound, a loss that a
filter of {reference_particles} particles shares) and in how many the estimate (**data-caused**: the data
themselves point away from the truth). The estimate is the posterior mean: where
the exact posterior is itself spread (a ridge or several modes), the mean can be less likely than the truth
with no fault of the filter, so a filter-caused count is read beside env ÷ reference and apart, which set
the env's filter against the reference on the same data. The `-v1` sections are the robust filter
(soft systematic Liu-West resampling; for the learned update, a cloud that moves and reads the table by
linear interpolation: docs/design.md §5.2, §6.2) with the shipped agents, which were trained on v0 and act
on v1 unchanged, but for the MZ-v1 CEM, trained on MZ-v1 (docs/agents.md). Regenerate with `python
scripts/loss_budget.py --page docs/loss-budget.md --out docs/loss-budget.json --overwrite` (the loss budgets on
this page took {minutes:.0f} minutes to compute, one agent after another); `docs/loss-budget.json` holds every
number of the page, and `--results docs/loss-budget.json` in place of `--out` writes the page from it without
running the agents.
"""


def page(results: Sequence[tuple[str, dict[str, Any]]], command: str) -> str:
    """The generated docs page: one table per env variant, a row per agent and N."""
    return page_text(PAGE_TITLE, page_body(results), command)


HEALTH_HEADER = ["| agent | env ÷ reference | apart | runs above {lost_factor:g}x the bound | filter-caused "
                 "| of which the reference lost too | data-caused |", "|---|---|---|---|---|---|---|"]
Section = tuple[tuple[str, ...], list[tuple[str, dict[str, Any]]]]


def page_sections(results: Sequence[tuple[str, dict[str, Any]]]) -> list[Section]:
    """The results grouped by env variant (env id, update, device, phase range), in page order."""
    sections: list[Section] = []
    for agent_name, result in results:
        variant = result["variant"]
        key = (result["env"], variant["update"], variant["device"], variant["phase_range"])
        if not sections or sections[-1][0] != key:
            sections.append((key, []))
        sections[-1][1].append((agent_name, result))
    return sections


def health_row(agent_name: str, result: dict[str, Any]) -> str:
    """One row of a section's health table (:func:`filter_health`)."""
    health = filter_health(result)
    ratio = "" if health["env_over_reference"] is None else f"{health['env_over_reference']:.3f}"
    return (f"| {agent_name} | {ratio} | {100 * health['apart']:.2f}% | {health['audited']} | "
            f"{health['filter_caused']} | {health['reference_also_lost']} | {health['data_caused']} |")


def page_body(results: Sequence[tuple[str, dict[str, Any]]]) -> str:
    """The page below its title and generated-by line: per env variant a budget table (a row per agent and N),
    then a health table (a row per agent)."""
    first = results[0][1]
    out = [PAGE_INTRO.format(**first, last=filter_health(first)["n"], apart=APART, lost_factor=LOST_FACTOR,
                             minutes=sum(result["wall_time_s"] for _, result in results) / 60).rstrip()]
    for key, section in page_sections(results):
        out += ["", f"## {key[0]}, update={key[1]}, device={key[2]}, phase range {key[3]}", "",
                "| agent | N | env filter | reference filter | reference Tr Cov | probe information |",
                "|---|---|---|---|---|---|"]
        for agent_name, result in section:
            for n, row in result["budget"].items():
                out.append(f"| {agent_name} | {n} | " + " | ".join(f"{row[c]:.2f}" for c in COLUMNS) + " |")
        out += ["", f"Filter health at N = {filter_health(section[0][1])['n']}:", "",
                *(line.format(lost_factor=LOST_FACTOR) for line in HEALTH_HEADER)]
        out += [health_row(agent_name, result) for agent_name, result in section]
    return "\n".join(out) + "\n"


def page_results(agent_factory: AgentFactory, env_kwargs: dict[str, Any] | None = None, protocol: str = "core",
                 **sizes: Any) -> list[tuple[str, dict[str, Any]]]:
    """:func:`loss_budget` of every :data:`PAGE_ENTRIES` agent (made by ``agent_factory``), in page order."""
    results = []
    for env_id, variant, agents in PAGE_ENTRIES:
        for name in agents:
            agent = agent_factory(name, env_id, variant, dict(env_kwargs or {}), 0)
            result = loss_budget(agent, env_id, variant, env_kwargs, protocol, **sizes)
            print(f"{env_id} {variant} {name} ({result['wall_time_s']:.0f} s)\n{format_table(result)}", flush=True)
            results.append((name, result))
    return results


#: What a saved result's lost-truth audit holds (:func:`lost_truth_audit`).
AUDIT_KEYS = ("runs", "truth_favoured", "reference_also_lost", "median_log_ratio")
#: The keys a saved result needs for the page (:func:`read_page_results`).
PAGE_RESULT_KEYS = ("agent_name", "env", "variant", "protocol", "n_truths", "repetitions", "seed",
                    "reference_particles", "budget", "health", "lost_truth", "wall_time_s")


def page_results_json(results: Sequence[tuple[str, dict[str, Any]]]) -> str:
    """The page's results as JSON (``scripts/loss_budget.py --page ... --out``): a list, each result with its
    ``agent_name``; :func:`read_page_results` reads it back."""
    return json.dumps([{"agent_name": name, **result} for name, result in results], indent=2) + "\n"


def read_page_results(path: str | Path) -> list[tuple[str, dict[str, Any]]]:
    """The ``(agent name, result)`` pairs saved by :func:`page_results_json`, to write the page again without
    running the agents (``--results``); a ``FileFormatError`` names what is missing."""
    data = read_json(path, "loss-budget results")
    if not isinstance(data, list) or not data:
        raise FileFormatError(f"{path}: expected a non-empty list of loss-budget results (the --out of a --page run)")
    pairs = []
    for i, entry in enumerate(data):
        missing = [key for key in PAGE_RESULT_KEYS if key not in entry] if isinstance(entry, dict) else ["a dict"]
        if not missing and not (isinstance(entry["lost_truth"], dict) and set(AUDIT_KEYS) <= set(entry["lost_truth"])):
            missing = [f"lost_truth's {', '.join(AUDIT_KEYS)}"]
        if missing:
            raise FileFormatError(f"{path}: result {i} lacks {', '.join(missing)}")
        pairs.append((entry["agent_name"], {key: value for key, value in entry.items() if key != "agent_name"}))
    return pairs


def page_command(path: str | Path, results: Sequence[tuple[str, dict[str, Any]]],
                 saved: str | Path | None = None) -> str:
    """The command that makes the page of ``results`` at ``path``: the sizes that differ from the defaults added,
    and ``--out saved`` where the results are kept beside the page (the docs page's are in ``docs/loss-budget.json``,
    so that it can be rewritten with ``--results`` without the hour that running its agents takes)."""
    first = results[0][1]
    sizes = PROTOCOLS[first["protocol"]]
    command = f"python scripts/loss_budget.py --page {path}" + ("" if saved is None else f" --out {saved}")
    if first["protocol"] != "core":
        command += f" --protocol {first['protocol']}"
    if (first["n_truths"], first["repetitions"]) != (sizes["n_truths"], sizes["repetitions"]):
        command += f" --n-truths {first['n_truths']} --repetitions {first['repetitions']}"
    if first["reference_particles"] != REFERENCE_PARTICLES:
        command += f" --reference-particles {first['reference_particles']}"
    if first["seed"] != EVALUATION_SEED:
        command += f" --seed {first['seed']}"
    return command


def write_loss_budget_page(path: str | Path, results: Sequence[tuple[str, dict[str, Any]]], command: str,
                           overwrite: bool = False) -> str:
    """Write :func:`page` to ``path`` (replacing a file only with ``overwrite``); returns the text."""
    return write_page(path, PAGE_TITLE, page_body(results), command, overwrite)
