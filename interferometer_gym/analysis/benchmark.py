"""Benchmark: the FourArm Bayes-update kernel against plain NumPy and QInfer, and env stepping speed.

Measures, all in one run (numba compilation and warm-up excluded, medians of repeats):

1. the FourArm likelihood update (``ModelLikelihood.evaluate`` + the weight update and moments of
   ``ParticleFilter.update``, resampling off) in particle-updates per second, for the project's
   kernels, for a plain NumPy implementation of the same formula, and for ``qinfer.SMCUpdater``
   (through ``interferometer_gym.qinfer_adapter``) on the same particles, controls and outcomes;
2. ``FourArm-v0`` single-env ``step()`` per second (``gymnasium.make``, 1000 particles, Liu-West);
3. native vector env (``gymnasium.make_vec``, 64 envs x 1000 particles) env-steps per second.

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
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numba
import numpy as np

import interferometer_gym

from .. import likelihoods
from ..beliefs import ParticleFilter, uniform_particles
from ..families import family_spec
from ..files import write_page
from ..likelihoods import ModelLikelihood
from ..physics import FOURARM_PHASOR_PAIRS, FourArmInterferometer

__all__ = [
    "TARGETS",
    "machine_info",
    "results_table",
    "run",
    "runs_table",
    "summarise",
    "targets_table",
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
        self.first, self.second = (np.array(m) for m in zip(*FOURARM_PHASOR_PAIRS))
        self.weights = np.full((work.n_envs, work.n_particles), 1.0 / work.n_particles)

    def __call__(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        work = self.work
        theta = work.particles + work.controls[:, None, :]
        e = np.concatenate([np.ones(theta.shape[:-1] + (1,)), np.exp(1j * theta)], axis=-1)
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
        for updater, ep, d in zip(updaters, expparams, work.outcomes):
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


def env_steps_per_second(n_steps: int, repeats: int, seed: int) -> tuple[float, float]:
    """``FourArm-v0`` via ``gymnasium.make``, random actions, resets at episode ends.

    Returns steps per second of wall time and of this process's CPU time (the gap shows how much
    the other jobs on the machine took).
    """
    env = gym.make("interferometer_gym:FourArm-v0")
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (n_steps, 3)).astype(np.float32)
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


# -- one measurement run --------------------------------------------------------------------------
def measure(quick: bool, seed: int) -> dict[str, float]:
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
    return r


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
    import qinfer  # noqa: F401  (imported by the adapter with its compatibility fixes)

    return {
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": f"{cpu}, {os.cpu_count()} cores",
        "python": platform.python_version(),
        "numpy": f"{np.__version__} (BLAS threads: OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')})",
        "numba": f"{numba.__version__} ({numba.config.NUMBA_NUM_THREADS} threads)",
        "gymnasium": gym.__version__,
        "qinfer": getattr(sys.modules.get("qinfer"), "__version__", "?"),
        "interferometer_gym": interferometer_gym.__version__,
    }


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


def runs_table(derived: list[dict[str, float]]) -> str:
    """The target quantities of each run, to show the spread behind the medians."""
    lines = ["| run | " + " | ".join(label for _, label, _ in TARGETS) + " |",
             "|---|" + "---|" * len(TARGETS)]
    for i, run in enumerate(derived, start=1):
        cells = [f"{run[key]:.1f}x" if key.endswith("ratio") else rate(run[key]) for key, _, _ in TARGETS]
        lines.append(f"| {i} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def targets_table(s: dict[str, float]) -> str:
    lines = ["| target | required | measured | met |", "|---|---|---|---|"]
    for key, label, threshold in TARGETS:
        value = s[key]
        shown = f"{value:.1f}x" if key.endswith("ratio") else rate(value)
        required = f">= {threshold:.0f}x" if key.endswith("ratio") else f">= {rate(threshold)}"
        lines.append(f"| {label} | {required} | {shown} | {'yes' if value >= threshold else 'NO'} |")
    return "\n".join(lines)


def write_doc(path: Path, derived: list[dict[str, float]], info: dict[str, str], max_diff: float,
              loads: list[str], elapsed: float, overwrite: bool = False) -> str:
    """Write the performance page (replacing a file only with ``overwrite``); returns its text."""
    s, n_runs = summarise(derived), len(derived)
    machine = "\n".join(f"- {key}: {value}" for key, value in info.items())
    body = f"""Rerun with `python scripts/benchmark.py --overwrite`; `--quick` is a smoke test that writes nothing,
`--out PATH` writes elsewhere, `--runs N` sets the number of measurement runs.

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

## Results

{results_table(s)}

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
- **Kernel variants**: the kernels loop over envs serially below
  `likelihoods.PARALLEL_MIN_PARTICLES` = {likelihoods.PARALLEL_MIN_PARTICLES:,} particles per batch and with
  numba threads above it; on this shared 2-core machine starting the threads costs more than it saves
  at these sizes (and a busy core stalls a threaded call for a scheduler time slice).
"""
    note = f"Measured on {info['date']}: every number below comes from that run ({elapsed:.0f} s)."
    return write_page(path, "Performance", body, "python scripts/benchmark.py", overwrite, note=note)


def run(quick: bool, n_runs: int, seed: int) -> tuple[list[dict[str, float]], list[str], float]:
    """Check the kernel against the NumPy reference, then measure ``n_runs`` times: (derived runs, loads, max diff)."""
    max_diff = check_same_posterior(UpdateWorkload(8, 1000, seed))
    if max_diff > 1e-9:
        raise RuntimeError(f"kernel and NumPy reference disagree by {max_diff:.2e}; not benchmarking")
    derived, loads = [], []
    for i in range(n_runs):
        loads.append(f"{os.getloadavg()[0]:.2f}")
        print(f"run {i + 1}/{n_runs} ...", flush=True)
        derived.append(derive(measure(quick, seed)))
    return derived, loads, max_diff
