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

:func:`run` measures the whole set several times, :func:`write_doc` writes ``docs/performance.md``
(``scripts/benchmark.py``). Set ``OPENBLAS_NUM_THREADS=1`` before NumPy is imported for the numbers of
the page (the script does): on a shared 2-core machine OpenBLAS threads competing for the cores stall
the small matmuls of the NumPy and QInfer references by milliseconds, which would flatter the ratios.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import gymnasium as gym
import numba
import numpy as np

import interferometer_gym

from .. import likelihoods
from ..beliefs import ParticleFilter, uniform_particles
from ..design import expected_posterior_trace, expected_posterior_trace_from_amplitudes, information_gain
from ..evaluation import evaluate
from ..families import family_spec
from ..files import write_page
from ..likelihoods import ModelLikelihood
from ..physics import FOURARM_PHASOR_PAIRS, FourArmInterferometer
from ..profiling import PROFILED_VARIANTS, kernel_rates, one_env_stage_table, stage_table, vector_rates
from .leaderboard import AGENTS

__all__ = [
    "AGENT_PROTOCOL",
    "TARGETS",
    "VARIANT_ROWS",
    "VARIANT_TARGETS",
    "agent_rates",
    "agents_table",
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
    "write_doc",
]

FAMILY = family_spec("FourArm").at()

#: Targets of issue 2: (key, description, threshold).
TARGETS = [
    ("kernel_rate", "update kernel (64 x 1000), particle-updates/s", 25e6),
    ("numpy_ratio", "kernel / plain NumPy", 10.0),
    ("qinfer_ratio", "kernel / QInfer", 20.0),
    ("single_rate", "FourArm-v0 single env, steps/s", 10_000.0),
    ("vector_rate", "vector env 64 x 1000, env-steps/s", 30_000.0),
]


#: Env rows: label -> variant (env kwargs; ``env_id`` FourArm-v0 unless given). Every update on both
#: FourArm devices, and MZ. The first row is the reference of the ratios.
VARIANT_ROWS: dict[str, dict] = {
    f"{update}{suffix}, {device_label}": {"update": update, "device": device, **extra}
    for update, suffix, extra in (("likelihood", "", {}), ("learned", "", {}), ("frequency", "", {}),
                                  ("surrogate", " (network)", {"update_options": {"evaluation": "network"}}),
                                  ("surrogate", " (table)", {}),
                                  ("device", " oracle", {}))
    for device, device_label in (("ideal", "ideal"), ("imperfect", "imperfect chip"))
}
VARIANT_ROWS["MZ likelihood, ideal"] = {"env_id": "MZ-v0"}
#: The robust filter of the -v1 ids (soft systematic Liu-West), against the first row (v0's multinomial Liu-West).
VARIANT_ROWS["FourArm-v1 likelihood, ideal"] = {"env_id": "FourArm-v1"}
REFERENCE_ROW = next(iter(VARIANT_ROWS))

#: Targets of issue 14: (key, description, threshold) on the rows above.
VARIANT_TARGETS = [
    ("fraction/likelihood, ideal", "likelihood env step / its kernel's rate", 0.35),
    ("single/likelihood, ideal", "likelihood single env, steps/s", 15_000.0),
    ("vs_reference/surrogate (network), imperfect chip", "surrogate (network) / likelihood env-steps/s", 0.4),
    ("vs_reference/surrogate (table), imperfect chip", "surrogate (table) / likelihood env-steps/s", 0.4),
    ("vs_reference/device oracle, imperfect chip", "device oracle / likelihood env-steps/s", 0.4),
    # issue 23: the v1 vector step at most 1.3x v0's
    ("vs_reference/FourArm-v1 likelihood, ideal", "FourArm-v1 / FourArm-v0 env-steps/s", 1 / 1.3),
]

#: What ``--quick`` measures of the rows above and of the agents: a smoke run of each code path kind in a few
#: seconds (the networks, tables and trained policies cost seconds to build, and are left out).
QUICK_ROWS = (REFERENCE_ROW, "device oracle, imperfect chip", "MZ likelihood, ideal")
QUICK_AGENTS = ("random", "zero", "fisher-greedy")

#: Envs x candidate controls of the Fisher-information rows (the Fisher-greedy agent's 128 candidates): full and quick.
FISHER_SIZES = {False: (64, 128), True: (8, 128)}

#: The agent rows' reduced core protocol (FourArm likelihood, ideal): full and quick sizes.
AGENT_PROTOCOL = {False: {"n_truths": 32, "repetitions": 1, "n_probes": 100},
                  True: {"n_truths": 4, "repetitions": 1, "n_probes": 5}}


# -- workloads ------------------------------------------------------------------------------------
class UpdateWorkload:
    """Particles, controls and outcomes of one Bayes update of ``n_envs`` clouds of ``n_particles``."""

    def __init__(self, n_envs: int, n_particles: int, seed: int):
        rng = np.random.default_rng(seed)
        self.n_envs, self.n_particles = n_envs, n_particles
        self.particles = uniform_particles(rng, FAMILY.low, FAMILY.high, n_envs * n_particles).reshape(
            n_envs, n_particles, FAMILY.n_phases
        )
        self.controls = FAMILY.control_low + (FAMILY.control_high - FAMILY.control_low) * rng.random(
            (n_envs, FAMILY.n_phases)
        )
        self.outcomes = rng.integers(0, FAMILY.n_outcomes, n_envs)

    @property
    def size(self) -> int:
        return self.n_envs * self.n_particles


def median_seconds(call: Callable[[], None], before: Callable[[], None], repeats: int, warmup: int = 3) -> float:
    """Median wall time of ``call()``, each timed alone after an untimed ``before()``."""
    times = []
    for i in range(warmup + repeats):
        before()
        start = time.perf_counter()
        call()
        elapsed = time.perf_counter() - start
        if i >= warmup:
            times.append(elapsed)
    return float(np.median(times))


def project_kernel_seconds(work: UpdateWorkload, repeats: int, parallel: bool | None = None) -> float:
    """One ``ParticleFilter.update`` (resampling off) from uniform weights.

    ``parallel`` forces the threaded (True) or serial (False) kernels; None keeps the default choice.
    """
    belief = ParticleFilter(ModelLikelihood(FourArmInterferometer()), FAMILY.low, FAMILY.high, work.n_envs,
                            work.n_particles, resample=False)
    belief.reset(range(work.n_envs), work.particles)
    uniform = belief.weights.copy()

    def restore() -> None:
        belief.weights[:] = uniform

    saved = likelihoods.PARALLEL_MIN_PARTICLES
    if parallel is not None:
        likelihoods.PARALLEL_MIN_PARTICLES = 0 if parallel else sys.maxsize
    try:
        return median_seconds(lambda: belief.update(work.controls, work.outcomes), restore, repeats)
    finally:
        likelihoods.PARALLEL_MIN_PARTICLES = saved


class NumpyUpdate:
    """The same Bayes update written the ordinary NumPy way: complex phasors, matmul, normalisation."""

    def __init__(self, work: UpdateWorkload):
        self.work = work
        self.coef = FourArmInterferometer().amplitude_coefficients
        self.first, self.second = (np.array(m) for m in zip(*FOURARM_PHASOR_PAIRS, strict=True))
        self.weights = np.full((work.n_envs, work.n_particles), 1.0 / work.n_particles)

    def __call__(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        work = self.work
        theta = work.particles + work.controls[:, None, :]
        e = np.concatenate([np.ones((*theta.shape[:-1], 1)), np.exp(1j * theta)], axis=-1)
        products = e[..., self.first] * e[..., self.second]  # (B, M, 10)
        amplitude = (products @ self.coef[work.outcomes][:, :, None])[..., 0]
        likelihood = amplitude.real**2 + amplitude.imag**2
        weights = self.weights * likelihood
        weights /= weights.sum(axis=1, keepdims=True)
        mean = np.einsum("bm,bmk->bk", weights, work.particles)
        centred = work.particles - mean[:, None, :]
        cov = np.einsum("bm,bmi,bmj->bij", weights, centred, centred)
        return weights, mean, cov


def numpy_seconds(work: UpdateWorkload, repeats: int) -> float:
    return median_seconds(NumpyUpdate(work), lambda: None, repeats)


def qinfer_seconds(work: UpdateWorkload, repeats: int) -> float:
    """``qinfer.SMCUpdater.update`` + its mean and covariance, one updater per cloud, clouds in turn."""
    from interferometer_gym.qinfer_adapter import QInferFourArmModel, qinfer_updater

    model = QInferFourArmModel()
    updaters = [qinfer_updater(model, work.particles[b]) for b in range(work.n_envs)]
    expparams = [model.expparams(work.controls[b]) for b in range(work.n_envs)]

    def restore() -> None:
        for updater in updaters:
            updater.particle_weights[:] = 1.0 / work.n_particles

    def update_all() -> None:
        for updater, ep, d in zip(updaters, expparams, work.outcomes, strict=True):
            updater.update(int(d), ep, check_for_resample=False)
            updater.est_mean()
            updater.est_covariance_mtx()

    return median_seconds(update_all, restore, repeats, warmup=1)


def check_same_posterior(work: UpdateWorkload) -> float:
    """Largest weight difference between the project's kernel and the NumPy version (a sanity check)."""
    belief = ParticleFilter(ModelLikelihood(FourArmInterferometer()), FAMILY.low, FAMILY.high, work.n_envs,
                            work.n_particles, resample=False)
    belief.reset(range(work.n_envs), work.particles)
    belief.update(work.controls, work.outcomes)
    weights, mean, cov = NumpyUpdate(work)()
    return float(max(np.abs(belief.weights - weights).max() * work.n_particles, np.abs(belief.mean - mean).max(),
                     np.abs(belief.covariance - cov).max()))


def env_steps_per_second(n_steps: int, repeats: int, seed: int, env_id: str = "FourArm-v0",
                         **kwargs: object) -> tuple[float, float]:
    """``env_id`` (with variant ``kwargs``) via ``gymnasium.make``, random actions, resets at episode ends.

    Returns steps per second of wall time and of this process's CPU time (the gap shows how much
    the other jobs on the machine took).
    """
    env = gym.make(f"interferometer_gym:{env_id}", **kwargs)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (n_steps, *env.action_space.shape)).astype(np.float32)
    env.reset(seed=seed)
    wall, cpu = [], []
    for i in range(repeats + 1):  # the first pass is warm-up
        start, start_cpu = time.perf_counter(), time.process_time()
        for action in actions:
            _, _, terminated, _, _ = env.step(action)
            if terminated:
                env.reset()
        if i:
            wall.append(n_steps / (time.perf_counter() - start))
            cpu.append(n_steps / (time.process_time() - start_cpu))
    env.close()
    return float(np.median(wall)), float(np.median(cpu))


def vector_steps_per_second(n_envs: int, n_steps: int, repeats: int, seed: int) -> tuple[float, float]:
    """Native vector env via ``gymnasium.make_vec``; env-steps per second (wall, CPU), ``n_envs`` per call."""
    envs = gym.make_vec("interferometer_gym:FourArm-v0", num_envs=n_envs, vectorization_mode="vector_entry_point")
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (n_steps, n_envs, 3)).astype(np.float32)
    envs.reset(seed=seed)
    wall, cpu = [], []
    for i in range(repeats + 1):
        start, start_cpu = time.perf_counter(), time.process_time()
        for action in actions:
            envs.step(action)
        if i:
            wall.append(n_steps * n_envs / (time.perf_counter() - start))
            cpu.append(n_steps * n_envs / (time.process_time() - start_cpu))
    envs.close()
    return float(np.median(wall)), float(np.median(cpu))


def design_kernel_rates(n_envs: int, n_particles: int, n_candidates: int, repeats: int, seed: int) -> dict[str, float]:
    """Candidate-particles per second of the Bayes-risk and information-gain kernels (outcome probabilities given).

    ``n_envs`` FourArm clouds with uniform weights; ``outcome_probabilities`` of the ideal model at
    ``n_candidates`` random controls per cloud is computed once (and timed as ``"design_probs"``).
    ``"design_trace_amplitudes"`` is the whole Bayes risk through the moment matrices (factors included).
    """
    rng = np.random.default_rng(seed)
    work = UpdateWorkload(n_envs, n_particles, seed)
    proxy = ModelLikelihood(FourArmInterferometer())
    controls = FAMILY.control_low + (FAMILY.control_high - FAMILY.control_low) * rng.random(
        (n_envs, n_candidates, FAMILY.n_phases))
    probs = proxy.outcome_probabilities(work.particles, controls)
    weights = np.full((n_envs, n_particles), 1.0 / n_particles)
    scratch = np.empty_like(probs)
    size = n_envs * n_candidates * n_particles
    calls = {
        "design_probs": lambda: proxy.outcome_probabilities(work.particles, controls, out=scratch),
        "design_trace": lambda: expected_posterior_trace(probs, weights, work.particles),
        "design_information": lambda: information_gain(probs, weights, work.particles, work=scratch),
        "design_trace_amplitudes": lambda: expected_posterior_trace_from_amplitudes(
            *proxy.amplitude_factors(work.particles, controls), weights, work.particles),
    }
    return {key: size / median_seconds(call, lambda: None, repeats) for key, call in calls.items()}


def fisher_kernel_rates(n_envs: int, n_candidates: int, repeats: int, seed: int, table: bool) -> dict[str, float]:
    """Settings per second of the classical Fisher information at ``n_envs x n_candidates`` random FourArm settings
    in one call, as the Fisher-greedy agent asks for it: the compiled kernel (``ModelLikelihood``), the NumPy
    model it is tested against and, with ``table``, the tabulated surrogate of the learned variants (its
    Fisher tables built beforehand, outside the timing)."""
    theta = np.random.default_rng(seed).uniform(-np.pi, np.pi, (n_envs, n_candidates, FAMILY.n_phases))
    model = FourArmInterferometer()
    calls = {"fisher_model": ModelLikelihood(model).fisher_information, "fisher_numpy": model.fisher_information}
    if table:
        from ..learned.builders import load_shipped_surrogate, tabulated

        surrogate = tabulated(load_shipped_surrogate("fourarm-ideal"))
        surrogate.fisher_tables  # noqa: B018  (built on first use: here, not in the timing)
        calls["fisher_table"] = surrogate.fisher_information
    size = n_envs * n_candidates
    return {key: size / median_seconds(lambda call=call: call(theta), lambda: None, repeats, warmup=1)
            for key, call in calls.items()}


def agent_rates(agent_factory: Callable[..., object], sizes: dict[str, int],
                agents: Sequence[str] = AGENTS) -> dict[str, float]:
    """Episodes per second of each leaderboard agent's evaluation on FourArm likelihood (ideal), ``sizes`` of core.

    ``agent_factory`` has ``baselines.registry.resolve_agent``'s signature (``baselines`` imports this
    package, never the reverse). The time is the evaluation's own (``wall_time_s``), agent building excluded.
    """
    n_episodes = sizes["n_truths"] * sizes["repetitions"]
    rates = {}
    for name in agents:
        agent = agent_factory(name, "FourArm-v0", {}, {}, 0)
        results = evaluate(agent, "FourArm-v0", {}, "core", agent_name=name, **sizes)
        rates[f"agent/{name}"] = n_episodes / results["wall_time_s"]
    return rates


def variant_rates(rows: dict[str, dict], quick: bool, seed: int) -> dict[str, float]:
    """Single env, vector env and kernel rates of each row (label -> variant; medians of repeats)."""
    repeats, n_steps = (1, 5) if quick else (3, 20)
    reference = next(iter(rows))
    r: dict[str, float] = {}
    for label, variant in rows.items():
        r[f"single/{label}"], r[f"single_cpu/{label}"] = env_steps_per_second(50 if quick else 200, repeats, seed,
                                                                             **variant)
    for key, rates in (("vector", vector_rates(rows, 64, 1000, n_steps, repeats, seed)),
                       ("kernel", kernel_rates(rows, 64, 1000, n_steps, repeats, seed))):
        for label, values in rates.items():
            r[f"{key}/{label}"] = float(np.median(values))
            if key == "vector":  # per-pass ratio to the reference row, then the median
                r[f"vs_reference/{label}"] = float(np.median(np.array(values) / np.array(rates[reference])))
    return r


# -- one measurement run --------------------------------------------------------------------------
def measure(quick: bool, seed: int, agent_factory: Callable[..., object]) -> dict[str, float]:
    reps = 5 if quick else 30
    small = UpdateWorkload(1, 1000, seed)
    batch = UpdateWorkload(64, 1000, seed + 1)
    r: dict[str, float] = {}
    r["kernel_single_s"] = project_kernel_seconds(small, reps * 20)
    r["kernel_batch_s"] = project_kernel_seconds(batch, reps)
    r["kernel_batch_serial_s"] = project_kernel_seconds(batch, reps, parallel=False)
    r["kernel_batch_threaded_s"] = project_kernel_seconds(batch, reps, parallel=True)
    r["numpy_single_s"] = numpy_seconds(small, reps * 4)
    r["numpy_batch_s"] = numpy_seconds(batch, max(3, reps // 3))
    r["qinfer_single_s"] = qinfer_seconds(small, reps)
    r["qinfer_batch_s"] = qinfer_seconds(batch, 1 if quick else 3)
    r["single_rate"], r["single_cpu_rate"] = env_steps_per_second(1000 if quick else 10_000, 1 if quick else 3, seed)
    r["vector_rate"], r["vector_cpu_rate"] = vector_steps_per_second(64, 30 if quick else 300, 1 if quick else 3, seed)
    rows = {label: VARIANT_ROWS[label] for label in QUICK_ROWS} if quick else VARIANT_ROWS
    r.update(variant_rates(rows, quick, seed))
    r.update(design_kernel_rates(8 if quick else 64, 1000, 41, reps, seed))
    r["fisher_envs"], r["fisher_candidates"] = FISHER_SIZES[quick]
    r.update(fisher_kernel_rates(*FISHER_SIZES[quick], 1 if quick else 3, seed, table=not quick))
    r.update(agent_rates(agent_factory, AGENT_PROTOCOL[quick], QUICK_AGENTS if quick else AGENTS))
    r["agent_probes"] = AGENT_PROTOCOL[quick]["n_probes"]
    return r


def measured_rows(run: dict[str, float]) -> list[str]:
    """The :data:`VARIANT_ROWS` labels a run measured (all, or :data:`QUICK_ROWS`), in table order."""
    return [label for label in VARIANT_ROWS if f"vector/{label}" in run]


def measured_agents(run: dict[str, float]) -> list[str]:
    return [name for name in AGENTS if f"agent/{name}" in run]


def derive(run: dict[str, float]) -> dict[str, float]:
    """Rates and ratios of one run (ratios only ever compare workloads measured in the same run)."""
    n_small, n_batch = 1000, 64 * 1000
    d = dict(run)
    for name in ("kernel", "numpy", "qinfer"):
        d[f"{name}_single_rate"] = n_small / run[f"{name}_single_s"]
        d[f"{name}_batch_rate"] = n_batch / run[f"{name}_batch_s"]
    d["kernel_batch_serial_rate"] = n_batch / run["kernel_batch_serial_s"]
    d["kernel_batch_threaded_rate"] = n_batch / run["kernel_batch_threaded_s"]
    d["kernel_rate"] = d["kernel_batch_rate"]
    d["numpy_ratio"] = d["kernel_batch_rate"] / d["numpy_batch_rate"]
    d["qinfer_ratio"] = d["kernel_batch_rate"] / d["qinfer_batch_rate"]
    d["numpy_single_ratio"] = d["kernel_single_rate"] / d["numpy_single_rate"]
    d["qinfer_single_ratio"] = d["kernel_single_rate"] / d["qinfer_single_rate"]
    for label in measured_rows(run):
        d[f"fraction/{label}"] = run[f"vector/{label}"] / run[f"kernel/{label}"]
    for name in measured_agents(run):  # an episode is n_probes env steps
        d[f"agent_steps/{name}"] = run[f"agent/{name}"] * run["agent_probes"]
        d[f"agent_fraction/{name}"] = d[f"agent_steps/{name}"] / run[f"kernel/{REFERENCE_ROW}"]
    return d


def summarise(derived: list[dict[str, float]]) -> dict[str, float]:
    """Median over runs of every rate and ratio."""
    return {key: float(np.median([run[key] for run in derived])) for key in derived[0]}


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


def write_doc(path: Path, derived: list[dict[str, float]], info: dict[str, str], max_diff: float,
              loads: list[str], profile: str, elapsed: float, overwrite: bool = False) -> str:
    """Write the performance page (replacing a file only with ``overwrite``); returns its text."""
    s, n_runs = summarise(derived), len(derived)
    machine = "\n".join(f"- {key}: {value}" for key, value in info.items())
    body = f"""Rerun with `python scripts/benchmark.py --overwrite`; `--quick` is a smoke test that writes nothing,
`--out PATH` writes elsewhere, `--runs N` sets the number of measurement runs. The lab loop's
per-probe decision time is on its own page, [lab latency](lab-latency.md) (`scripts/benchmark_latency.py`).

## Machine

{machine}
- load average (1 min) at the start of each run: {', '.join(loads)}

The machine is shared with other jobs, so timings are noisy: the whole measurement was run
{n_runs} times; each number is the median over those runs (for two runs, their mean) of the median
over repeats within a run. Each ratio is computed within one run, from workloads measured side by
side, and then the median over runs is taken. Targets are judged on wall time;
the env table also gives the rate per second of this process's CPU time, which the other jobs do
not dilute (the closer the two columns, the quieter the machine was).

## Targets (issue 2)

{targets_table(s)}

Per run:

{runs_table(derived)}

## Targets (issue 14)

{targets_table(s, VARIANT_TARGETS)}

Per run:

{runs_table(derived, VARIANT_TARGETS)}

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

Where the likelihood env step goes (issue 14). The stages are those of `EstimationEngine.step`:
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
    note = f"Measured on {info['date']}: every number below comes from that run ({elapsed:.0f} s)."
    return write_page(path, "Performance", body, "python scripts/benchmark.py", overwrite, note=note)


def run(quick: bool, n_runs: int, seed: int,
        agent_factory: Callable[..., object]) -> tuple[list[dict[str, float]], list[str], float, str]:
    """Check the kernel against the NumPy reference, measure ``n_runs`` times, then profile the step once.

    Returns (derived runs, loads, max diff, profile table); ``agent_factory`` as for :func:`agent_rates`.
    """
    max_diff = check_same_posterior(UpdateWorkload(8, 1000, seed))
    if max_diff > 1e-9:
        raise RuntimeError(f"kernel and NumPy reference disagree by {max_diff:.2e}; not benchmarking")
    derived, loads = [], []
    for i in range(n_runs):
        loads.append(f"{os.getloadavg()[0]:.2f}")
        print(f"run {i + 1}/{n_runs} ...", flush=True)
        derived.append(derive(measure(quick, seed, agent_factory)))
    print("profile ...", flush=True)
    profile = step_profile(quick)
    return derived, loads, max_diff, profile
