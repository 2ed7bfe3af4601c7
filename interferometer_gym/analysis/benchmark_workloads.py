"""The benchmark's workloads and one measurement run of them: the update kernel against plain NumPy and QInfer,
env stepping per variant, the experiment-design and Fisher kernels, the agents (what :mod:`.benchmark`
measures and reports; its module docstring lists the rows).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np

from .. import likelihoods
from ..beliefs import ParticleFilter, uniform_particles
from ..design import expected_posterior_trace, expected_posterior_trace_from_amplitudes, information_gain
from ..evaluation import evaluate
from ..families import family_spec
from ..likelihoods import ModelLikelihood
from ..physics import FOURARM_PHASOR_PAIRS, FourArmInterferometer
from ..profiling import kernel_rates, vector_rates
from .leaderboard import AGENTS

FAMILY = family_spec("FourArm").at()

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
#: v1's learned update: the NN posterior read at a moving cloud of 1000 particles (v0: the calibration grid).
VARIANT_ROWS["FourArm-v1 learned, ideal"] = {"env_id": "FourArm-v1", "update": "learned"}
REFERENCE_ROW = next(iter(VARIANT_ROWS))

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
