"""Benchmark: the FourArm Bayes-update kernel against plain NumPy and QInfer, and env stepping speed.

Measures, all in one run (numba compilation and warm-up excluded, medians of repeats):

1. the FourArm likelihood update (``ModelLikelihood.evaluate`` + the weight update and moments of
   ``ParticleFilter.update``, resampling off) in particle-updates per second, for the project's
   kernels, for a plain NumPy implementation of the same formula, and for ``qinfer.SMCUpdater``
   (through ``interferometer_gym.qinfer_adapter``) on the same particles, controls and outcomes;
2. ``FourArm-v0`` single-env ``step()`` per second (``gymnasium.make``, 1000 particles, Liu-West);
3. native vector env (``gymnasium.make_vec``, 64 envs x 1000 particles) env-steps per second;
4. every variant of :data:`VARIANT_ROWS` (each update and device, MZ, and FourArm-v1): single-env steps per
   second, vector env-steps per second and its likelihood kernel alone
   (:func:`~interferometer_gym.profiling.kernel_rates`), vector passes and kernel passes each
   interleaved across variants; the fraction of the kernel's rate the env step reaches;
5. the experiment-design kernels of the Bayes-risk and information-gain agents
   (:mod:`interferometer_gym.design`) on the agents' default candidate count;
6. the Fisher information the Fisher-greedy agent asks for at every probe (every candidate of every
   env): the compiled four-arm kernel, the NumPy model it is tested against, the tabulated surrogate's;
7. one reduced core-protocol evaluation per agent of the leaderboard (episodes per second);
8. the per-stage profile of :data:`~interferometer_gym.profiling.PROFILED_VARIANTS`, and of the first row
   with one env, once.

:func:`run` measures the whole set several times; :func:`benchmark_record` keeps it and :func:`benchmark_body`
renders it as the first sections of ``docs/performance.md`` (``scripts/benchmark.py``). Set
``OPENBLAS_NUM_THREADS=1`` before NumPy is imported for the numbers of the page (the script does): on a
shared 2-core machine OpenBLAS threads competing for the cores stall the small matmuls of the NumPy and
QInfer references by milliseconds, which would flatter the ratios.
"""

from __future__ import annotations

import datetime
import os
import platform
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numba
import numpy as np

import interferometer_gym

from .. import likelihoods
from ..profiling import PROFILED_VARIANTS, one_env_stage_table, stage_table, vector_rates
from .benchmark_workloads import (
    AGENT_PROTOCOL,
    QUICK_ROWS,
    REFERENCE_ROW,
    VARIANT_ROWS,
    UpdateWorkload,
    agent_rates,
    check_same_posterior,
    derive,
    design_kernel_rates,
    fisher_kernel_rates,
    measure,
    measured_agents,
    measured_rows,
    summarise,
    variant_rates,
)
from .resource_benchmark import RESOURCE_TARGETS, derive_resource, resource_rates
from .tracking_benchmark import TRACKING_TARGETS, derive_tracking, tracking_rates

__all__ = [
    "AGENT_PROTOCOL",
    "RECORD_KEYS",
    "TARGETS",
    "VARIANT_ROWS",
    "VARIANT_TARGETS",
    "agent_rates",
    "agents_table",
    "benchmark_body",
    "benchmark_record",
    "design_kernel_rates",
    "design_table",
    "fisher_kernel_rates",
    "fisher_table",
    "machine_info",
    "results_table",
    "run",
    "runs_table",
    "step_profile",
    "summarise",
    "targets_table",
    "variant_rates",
    "variants_table",
]


#: The speed targets of the update kernel and the envs: (key, description, threshold).
TARGETS = [
    ("kernel_rate", "update kernel (64 x 1000), particle-updates/s", 25e6),
    ("numpy_ratio", "kernel / plain NumPy", 10.0),
    ("qinfer_ratio", "kernel / QInfer", 20.0),
    ("single_rate", "FourArm-v0 single env, steps/s", 10_000.0),
    ("vector_rate", "vector env 64 x 1000, env-steps/s", 30_000.0),
]


#: The targets of the variant rows (``benchmark_workloads.VARIANT_ROWS``): (key, description, threshold).
VARIANT_TARGETS = [
    ("fraction/likelihood, ideal", "likelihood env step / its kernel's rate", 0.35),
    ("single/likelihood, ideal", "likelihood single env, steps/s", 15_000.0),
    ("vs_reference/surrogate (network), imperfect chip", "surrogate (network) / likelihood env-steps/s", 0.4),
    ("vs_reference/surrogate (table), imperfect chip", "surrogate (table) / likelihood env-steps/s", 0.4),
    ("vs_reference/device oracle, imperfect chip", "device oracle / likelihood env-steps/s", 0.4),
    # the robust filter of v1 may cost at most 1.3x v0's vector step
    ("vs_reference/FourArm-v1 likelihood, ideal", "FourArm-v1 / FourArm-v0 env-steps/s", 1 / 1.3),
]




# -- report ---------------------------------------------------------------------------------------
def machine_info() -> dict[str, str]:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    from interferometer_gym.qinfer_adapter import import_qinfer

    qinfer = import_qinfer()  # with its compatibility fixes
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": f"{cpu}, {os.cpu_count()} cores",
        "python": platform.python_version(),
        "numpy": f"{np.__version__} (BLAS threads: OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')})",
        "numba": f"{numba.__version__} ({numba.config.NUMBA_NUM_THREADS} threads)",
        "gymnasium": gym.__version__,
        "qinfer": getattr(qinfer, "__version__", "?"),
        "interferometer_gym": interferometer_gym.__version__,
    }


def step_profile(quick: bool) -> str:
    """The per-stage profile of :data:`~interferometer_gym.profiling.PROFILED_VARIANTS` (short passes; quick:
    of :data:`QUICK_ROWS`)."""
    n_steps, repeats = (5, 1) if quick else (40, 3)
    variants = {label: VARIANT_ROWS[label] for label in QUICK_ROWS} if quick else PROFILED_VARIANTS
    rates = vector_rates(variants, 64, 1000, n_steps, repeats)
    one_env = one_env_stage_table(VARIANT_ROWS[REFERENCE_ROW], 1000, 50 if quick else 2000)
    return f"{stage_table(variants, rates, 64, 1000, n_steps)}\n\nThe `{REFERENCE_ROW}` step of one env:\n\n{one_env}"


def rate(x: float) -> str:
    return f"{x / 1e6:.2f} M" if x >= 1e6 else f"{x:,.0f}"


def results_table(s: dict[str, float]) -> str:
    rows = [
        ("FourArm update, 1 x 1000 particles", "particle-updates/s", rate(s["kernel_single_rate"]),
         rate(s["numpy_single_rate"]), rate(s["qinfer_single_rate"]),
         f"{s['numpy_single_ratio']:.1f}x / {s['qinfer_single_ratio']:.0f}x"),
        ("FourArm update, 64 x 1000 particles", "particle-updates/s", rate(s["kernel_batch_rate"]),
         rate(s["numpy_batch_rate"]), rate(s["qinfer_batch_rate"]),
         f"{s['numpy_ratio']:.1f}x / {s['qinfer_ratio']:.0f}x"),
    ]
    lines = ["| workload | unit | this package | plain NumPy | QInfer | ratio (vs NumPy / vs QInfer) |",
             "|---|---|---|---|---|---|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    lines += [
        "",
        "| env | unit | per second of wall time | per second of CPU time |",
        "|---|---|---|---|",
        (f"| `FourArm-v0` single env (`gymnasium.make`, 1000 particles, Liu-West) | steps/s "
         f"| {rate(s['single_rate'])} | {rate(s['single_cpu_rate'])} |"),
        (f"| `FourArm-v0` native vector env, 64 x 1000 particles | env-steps/s "
         f"| {rate(s['vector_rate'])} | {rate(s['vector_cpu_rate'])} |"),
        "",
        "| kernel variant, 64 x 1000 particles | particle-updates/s |",
        "|---|---|",
        f"| serial loop over envs | {rate(s['kernel_batch_serial_rate'])} |",
        f"| threaded loop over envs (numba `prange`) | {rate(s['kernel_batch_threaded_rate'])} |",
    ]
    return "\n".join(lines)


def variants_table(s: dict[str, float]) -> str:
    """Every variant: single env, vector env, its kernel alone, the fraction of it, the ratio to the reference row."""
    lines = [f"| variant | single env, steps/s (wall / CPU) | vector env, env-steps/s | kernel alone, env-steps/s "
             f"| env step / kernel | vector vs {REFERENCE_ROW} |", "|---|---|---|---|---|---|"]
    for label in measured_rows(s):
        lines.append(f"| {label} | {rate(s[f'single/{label}'])} / {rate(s[f'single_cpu/{label}'])} "
                     f"| {rate(s[f'vector/{label}'])} | {rate(s[f'kernel/{label}'])} "
                     f"| {s[f'fraction/{label}']:.2f} | {s[f'vs_reference/{label}']:.2f}x |")
    return "\n".join(lines)


def design_table(s: dict[str, float]) -> str:
    """The experiment-design kernels against the FourArm update kernel (both per particle and setting)."""
    rows = (("outcome probabilities (`ModelLikelihood.outcome_probabilities`, 10 outcomes)", "design_probs"),
            ("Bayes risk (`design.expected_posterior_trace`)", "design_trace"),
            ("information gain (`design.information_gain`)", "design_information"),
            ("Bayes risk from moment matrices, probabilities never formed (`ModelLikelihood.amplitude_factors` + "
             "`design.expected_posterior_trace_from_amplitudes`)", "design_trace_amplitudes"))
    lines = ["| kernel, 64 clouds x 41 candidates x 1000 particles | candidate-particles/s | vs update kernel |",
             "|---|---|---|"]
    lines += [f"| {label} | {rate(s[key])} | {s[key] / s['kernel_batch_rate']:.2f} |" for label, key in rows]
    return "\n".join(lines)


def fisher_table(s: dict[str, float]) -> str:
    """The Fisher information of Fisher-greedy's candidates: compiled, NumPy (the reference), tabulated surrogate."""
    rows = (("compiled four-arm model (`ModelLikelihood.fisher_information`)", "fisher_model"),
            ("NumPy model (`FourArmInterferometer.fisher_information`, the reference)", "fisher_numpy"),
            ("tabulated surrogate (`TabulatedSurrogate.fisher_information`, learned variants)", "fisher_table"))
    lines = [f"| Fisher information, {s['fisher_envs']:.0f} envs x {s['fisher_candidates']:.0f} candidates in one call "
             "| settings/s | vs NumPy |",
             "|---|---|---|"]
    lines += [f"| {label} | {rate(s[key])} | {s[key] / s['fisher_numpy']:.1f}x |" for label, key in rows if key in s]
    return "\n".join(lines)


def agents_table(s: dict[str, float]) -> str:
    """Episodes per second of each agent's reduced evaluation, and the fraction of the likelihood kernel's rate."""
    lines = ["| agent | episodes/s | env-steps/s | env step / kernel |", "|---|---|---|---|"]
    lines += [f"| {name} | {s[f'agent/{name}']:,.1f} | {rate(s[f'agent_steps/{name}'])} "
              f"| {s[f'agent_fraction/{name}']:.3f} |" for name in measured_agents(s)]
    return "\n".join(lines)


def shown(key: str, value: float) -> str:
    """A target quantity as the tables show it: a ratio (``...ratio``, ``vs_...``), a fraction, or a rate."""
    if key.endswith("ratio") or key.startswith("vs_"):
        return f"{value:.2f}x" if value < 10 else f"{value:.1f}x"
    return f"{value:.2f}" if key.startswith("fraction/") else rate(value)


def runs_table(derived: list[dict[str, float]], targets: list[tuple[str, str, float]] = TARGETS) -> str:
    """The target quantities of each run, to show the spread behind the medians (those it measured)."""
    targets = [target for target in targets if target[0] in derived[0]]
    lines = ["| run | " + " | ".join(label for _, label, _ in targets) + " |",
             "|---|" + "---|" * len(targets)]
    for i, run in enumerate(derived, start=1):
        lines.append(f"| {i} | " + " | ".join(shown(key, run[key]) for key, _, _ in targets) + " |")
    return "\n".join(lines)


def targets_table(s: dict[str, float], targets: list[tuple[str, str, float]] = TARGETS) -> str:
    lines = ["| target | required | measured | met |", "|---|---|---|---|"]
    for key, label, threshold in (target for target in targets if target[0] in s):
        value = s[key]
        lines.append(f"| {label} | >= {shown(key, threshold)} | {shown(key, value)} "
                     f"| {'yes' if value >= threshold else 'NO'} |")
    return "\n".join(lines)


#: The keys of a saved benchmark record (:func:`benchmark_record`), what :func:`benchmark_body` reads.
RECORD_KEYS = ("derived", "machine", "max_diff", "loads", "profile", "elapsed_s")


def benchmark_record(derived: list[dict[str, float]], info: dict[str, str], max_diff: float, loads: list[str],
                     profile: str, elapsed: float) -> dict[str, Any]:
    """What :func:`run` measured, with the machine (:func:`machine_info`) and the wall time, as the JSON-ready dict
    that ``docs/performance.json`` keeps and :func:`benchmark_body` renders (the page is rewritten from it when
    another section of the page is measured again, ``interferometer_gym.lab.latency.write_performance_page``)."""
    return {"derived": derived, "machine": info, "max_diff": float(max_diff), "loads": list(loads),
            "profile": profile, "elapsed_s": float(elapsed)}


def benchmark_body(record: dict[str, Any]) -> str:
    """The benchmark's sections of the performance page, from a :func:`benchmark_record`."""
    derived, info, max_diff = record["derived"], record["machine"], record["max_diff"]
    loads, profile = record["loads"], record["profile"]
    s, n_runs = summarise(derived), len(derived)
    machine = "\n".join(f"- {key}: {value}" for key, value in info.items())
    body = f"""## Machine

{machine}
- load average (1 min) at the start of each run: {', '.join(loads)}

The machine is shared with other jobs, so timings are noisy: the whole measurement was run
{n_runs} times; each number is the median over those runs (for two runs, their mean) of the median
over repeats within a run. Each ratio is computed within one run, from workloads measured side by
side, and then the median over runs is taken. Targets are judged on wall time;
the env table also gives the rate per second of this process's CPU time, which the other jobs do
not dilute (the closer the two columns, the quieter the machine was).

## Targets: update kernel and envs

{targets_table(s)}

Per run:

{runs_table(derived)}

## Targets: every variant

{targets_table(s, VARIANT_TARGETS)}

Per run:

{runs_table(derived, VARIANT_TARGETS)}

## Targets: resource tasks

{targets_table(s, RESOURCE_TARGETS) if "vs_resource/MultiPassMZ-v0" in s else "Not measured in this run."}

The vector env step of each resource task against ``MZ-v1``'s, and with drift against without, 64 envs each, the same
seeded random actions, passes interleaved (`interferometer_gym.analysis.resource_benchmark`); the decision of the
greedy Bayes-risk agent on a single env over whole episodes.

## Targets: tracking tasks

{targets_table(s, TRACKING_TARGETS) if TRACKING_TARGETS[0][0] in s else "Not measured in this run."}

The vector env step of each tracking task against the same task with ``drift=0`` (a still truth, a filter that does
not diffuse), 64 envs each, the same seeded random actions, passes interleaved
(`interferometer_gym.analysis.tracking_benchmark`).

## Results

{results_table(s)}

## Every variant

{variants_table(s)}

## Experiment-design kernels (Bayes-risk and information-gain agents)

{design_table(s)}

## Fisher-greedy kernel

{fisher_table(s)}

## Agent evaluations

FourArm-v0 likelihood (ideal), core protocol reduced to {AGENT_PROTOCOL[False]['n_truths']} truths x
{AGENT_PROTOCOL[False]['repetitions']} repetition x {AGENT_PROTOCOL[False]['n_probes']} probes (one batch of
{AGENT_PROTOCOL[False]['n_truths']} envs), 1000 particles; the kernel is that of the `{REFERENCE_ROW}` row.

{agents_table(s)}

## Profile of the env step

{profile}

Where the likelihood env step goes. The stages are those of `EstimationEngine.step`:
*likelihood* is the proxy's compiled kernel (`evaluate_into`), *Bayes update + moments* the compiled
weight update with the ESS, mean and covariance (three passes over the particles whose sums keep
their left-to-right order, so that the rollouts stay bit-identical) plus the filter's Python, and
*Liu-West* the rows that resampled: per row one compiled call (the covariance root, `M + 1`
exponentials and `3 M` normals from the row's generator, the multinomial merge and the moves with
their redraws), then the cos/sin of the moved particles (`prepare_rows`) and their moments. Passing a
generator into a compiled call costs numba about 15 microseconds (its type and its bit generator's
ctypes interface are looked up on every call). The likelihood, the Bayes update and the draws and
cos/sin of the resampled rows are fixed by bit identity (the same numbers in the same order): in the
vector env they are most of the step, so they, not the Python around them, bound *env step / kernel*
(the Bayes update alone costs about what the likelihood does). *Rest of step* is what remains: the
action check and map, the finished-row test, the outcome draw's uniforms, the reward, the vector env's
autoreset and info masks. In the single env the
Python around the kernels (the Gymnasium wrappers, the action's checks, the info dict) is the larger
share; checks run once at the env's boundary (docs/design.md §6.1).

## What is measured

- **Update kernel**: one Bayes update of every cloud from uniform weights: the likelihood of each
  env's outcome at `phi + c` for every particle (`ModelLikelihood.evaluate`), the weight update and
  renormalisation, the ESS and the posterior mean and covariance (`ParticleFilter.update` with
  resampling off, Python call overhead included). Numba compilation and warm-up calls are excluded;
  each repeat starts from the same uniform weights.
- **Plain NumPy**: the same formula written the ordinary way (complex phasors `exp(1j theta)`, the ten
  phasor products, a matmul with the outcome's amplitude coefficients, `|A|^2`, normalisation, mean and
  covariance by `einsum`); it agrees with the kernel to {max_diff:.1e} (largest difference of weights x M,
  mean or covariance).
- **QInfer**: `qinfer.SMCUpdater.update` (resampling off) plus `est_mean` and `est_covariance_mtx` on
  the same particles, controls and outcomes, through `interferometer_gym.qinfer_adapter` (a
  `FiniteOutcomeModel` evaluating the project's NumPy physics); one updater per cloud, updated in turn.
- **Single env**: `gymnasium.make("interferometer_gym:FourArm-v0")` with its default wrappers,
  1000 random particles, Liu-West resampling, random actions, resets at episode ends included.
- **Vector env**: `gymnasium.make_vec(..., num_envs=64, vectorization_mode="vector_entry_point")`,
  random actions, autoresets included.
- **Every variant**: each row of the table is one env variant (`update`, `device`; MZ-v0 for the
  last); single env as above (200 steps), vector env 64 x 1000 particles (20 steps a pass) (the table updates
  `learned` and `frequency` use their fixed calibration grid as particles), random actions. *Kernel
  alone* is the variant's likelihood (`proxy.evaluate` on the env's prepared cloud at random controls
  and outcomes), counted as 64 env steps per call: the rate an env step would reach if it did nothing
  else; *env step / kernel* is the fraction of it the vector env reaches. Vector passes, and kernel
  passes, are interleaved across the variants (`interferometer_gym.profiling.vector_rates`,
  `kernel_rates`); the ratio to the first row is taken per pass.
- **Experiment-design kernels**: the compiled utilities of `interferometer_gym.design` on 64 clouds of
  1000 particles with uniform weights and 41 candidate controls (the agents' default: the current
  estimate, 8 offsets, 32 random), from outcome probabilities computed beforehand (their cost is the
  first row); *vs update kernel* divides by the FourArm update's particle-updates/s above.
- **Fisher-greedy kernel**: the classical Fisher information at every candidate control of every env
  in one call (random FourArm settings), as `baselines.greedy.FisherGreedyAgent` asks for it at each
  probe: the compiled kernel of the ideal model, the NumPy formula it is tested against
  (`tests/test_fast_paths.py`, to 1e-12), and the tabulated surrogate's interpolated Fisher information
  (`learned` and `frequency` updates; shipped ideal set, its Fisher tables built beforehand).
- **Agent evaluations**: `interferometer_gym.evaluation.evaluate` of each leaderboard agent (the
  shipped CEM and PPO policies included) at the reduced sizes above; the time is the evaluation's own
  `wall_time_s` (building the agent excluded); *env step / kernel* divides its env-steps/s by the
  likelihood kernel's.
- **Profile**: `interferometer_gym.profiling.stage_table` on its `PROFILED_VARIANTS`, and
  `one_env_stage_table` on the first row with one env, measured once after the runs (short passes: a
  coarse split, not a rate to quote).
- **Kernel variants**: the kernels loop over envs serially below
  `likelihoods.PARALLEL_MIN_PARTICLES` = {likelihoods.PARALLEL_MIN_PARTICLES:,} particles per batch and with
  numba threads above it; on this shared 2-core machine starting the threads costs more than it saves
  at these sizes (and a busy core stalls a threaded call for a scheduler time slice).
"""
    return body


def run(quick: bool, n_runs: int, seed: int, agent_factory: Callable[..., object],
        resource_factory: Callable[..., object] | None = None) -> tuple[list[dict[str, float]], list[str], float, str]:
    """Check the kernel against the NumPy reference, measure ``n_runs`` times, then profile the step once.

    Returns (derived runs, loads, max diff, profile table); ``agent_factory`` as for :func:`agent_rates`;
    ``resource_factory`` (``factory(name, env, seed)``), when given, adds the resource tasks' rates
    (:func:`~.resource_benchmark.resource_rates`) and the tracking tasks' (:func:`~.tracking_benchmark.tracking_rates`)
    to every run.
    """
    max_diff = check_same_posterior(UpdateWorkload(8, 1000, seed))
    if max_diff > 1e-9:
        raise RuntimeError(f"kernel and NumPy reference disagree by {max_diff:.2e}; not benchmarking")
    derived, loads = [], []
    for i in range(n_runs):
        loads.append(f"{os.getloadavg()[0]:.2f}")
        print(f"run {i + 1}/{n_runs} ...", flush=True)
        measured = measure(quick, seed, agent_factory)
        if resource_factory is not None:
            measured.update(resource_rates(resource_factory, quick, seed))
            measured.update(tracking_rates(quick, seed))
        derived.append({**derive(measured), **derive_resource(measured), **derive_tracking(measured)})
    print("profile ...", flush=True)
    profile = step_profile(quick)
    return derived, loads, max_diff, profile
