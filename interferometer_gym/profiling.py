"""Speed of the native vector env per update variant, and where its step spends the time.

Measurement code for ``scripts/benchmark.py`` and for profiling by hand:

- :func:`vector_rates`: env-steps per second of several variants measured side by side (repeats
  interleaved across variants, so a busy spell on the shared machine hits them all alike);
- :func:`kernel_rates`: the same for each variant's likelihood kernel alone (``proxy.evaluate`` on the
  env's own cloud), in env-steps per second, the ceiling its env step could reach;
- :func:`stage_times`: the step split into stages (outcome sampling, likelihood, Bayes update and
  moments, Liu-West, observation, info dict) by timing the engine's calls;
- :func:`profile_table`: rates and stages as a Markdown table (:func:`stage_table` for rates measured
  elsewhere).

A variant is a dict of env kwargs; its optional ``"env_id"`` key (default ``"FourArm-v0"``) names the env.

    python -m interferometer_gym.profiling            # prints the table for the default variants
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["PROFILED_VARIANTS", "kernel_rates", "make_vector_env", "one_env_stage_table", "profile_table",
           "stage_table", "stage_times", "vector_rates"]

#: Variants profiled by default: label -> FourArm env kwargs.
PROFILED_VARIANTS: dict[str, dict[str, Any]] = {
    "likelihood, ideal": {"update": "likelihood", "device": "ideal"},
    "likelihood, imperfect chip": {"update": "likelihood", "device": "imperfect"},
    "surrogate (network), imperfect chip": {"update": "surrogate", "device": "imperfect",
                                            "update_options": {"evaluation": "network"}},
    "device oracle, imperfect chip": {"update": "device", "device": "imperfect"},
    "surrogate (table), imperfect chip": {"update": "surrogate", "device": "imperfect"},
}

#: Stages of :func:`stage_times`, in step order.
STAGES = ("outcome sampling", "likelihood", "Bayes update + moments", "Liu-West", "observation", "info dict",
          "rest of step")


def make_vector_env(n_envs: int, n_particles: int, env_id: str = "FourArm-v0", **kwargs: Any) -> gym.vector.VectorEnv:
    """The native vector env of ``env_id`` with ``n_envs`` envs of ``n_particles`` particles."""
    return gym.make_vec(f"interferometer_gym:{env_id}", num_envs=n_envs, vectorization_mode="vector_entry_point",
                        n_particles=n_particles, **kwargs)


def _random_actions(n_steps: int, env: gym.vector.VectorEnv, seed: int) -> np.ndarray:
    shape = (n_steps, env.num_envs, env.single_action_space.shape[0])
    return np.random.default_rng(seed).uniform(-1.0, 1.0, shape).astype(np.float32)


def vector_rates(variants: dict[str, dict[str, Any]], n_envs: int = 64, n_particles: int = 1000, n_steps: int = 200,
                 repeats: int = 5, seed: int = 0,
                 clock: Callable[[], float] = time.perf_counter) -> dict[str, list[float]]:
    """Env-steps per second of each variant, ``repeats`` passes of ``n_steps`` random steps each.

    ``clock`` is wall time by default; ``time.process_time`` gives the rate per second of this
    process's CPU time, which other jobs on a shared machine dilute less.

    Passes are interleaved across variants (variant 1, 2, ..., then again), after one untimed warm-up
    pass each, so that the ratios between variants compare like with like on a shared machine.
    """
    envs = {label: make_vector_env(n_envs, n_particles, **kw) for label, kw in variants.items()}
    actions = {label: _random_actions(n_steps, env, seed) for label, env in envs.items()}
    for env in envs.values():
        env.reset(seed=seed)
    rates: dict[str, list[float]] = {label: [] for label in envs}
    for i in range(repeats + 1):
        for label, env in envs.items():
            start = clock()
            for action in actions[label]:
                env.step(action)
            if i:
                rates[label].append(n_steps * n_envs / (clock() - start))
    for env in envs.values():
        env.close()
    return rates


def kernel_rates(variants: dict[str, dict[str, Any]], n_envs: int = 64, n_particles: int = 1000, n_calls: int = 200,
                 repeats: int = 5, seed: int = 0,
                 clock: Callable[[], float] = time.perf_counter) -> dict[str, list[float]]:
    """Env-steps per second each variant's likelihood kernel alone would allow, ``repeats`` passes of ``n_calls``.

    One call is the env's ``proxy.evaluate`` on its own prepared cloud (after a reset: ``n_envs``
    clouds of the variant's particles, a fixed grid for the table updates) at random controls and
    outcomes; it counts ``n_envs`` env steps. Passes are interleaved across variants, as in
    :func:`vector_rates`.
    """
    rng = np.random.default_rng(seed)
    calls = {}
    for label, kw in variants.items():
        env = make_vector_env(n_envs, n_particles, **kw)
        env.reset(seed=seed)
        engine = env.unwrapped.engine
        family, proxy, prepared = engine.variant.family, engine.belief.proxy, engine.belief.prepared
        controls = family.control_low + (family.control_high - family.control_low) * rng.random(
            (n_envs, family.n_phases))
        outcomes = rng.integers(0, family.n_outcomes, n_envs)
        calls[label] = (proxy.evaluate, prepared, controls, outcomes)
        env.close()
    rates: dict[str, list[float]] = {label: [] for label in calls}
    for i in range(repeats + 1):  # the first pass is warm-up
        for label, (evaluate, prepared, controls, outcomes) in calls.items():
            start = clock()
            for _ in range(n_calls):
                evaluate(prepared, controls, outcomes)
            if i:
                rates[label].append(n_calls * n_envs / (clock() - start))
    return rates


class _Timer:
    """Accumulates the wall time of the calls it wraps, per stage."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    def wrap(self, stage: str, call: Callable[..., Any]) -> Callable[..., Any]:
        self.seconds.setdefault(stage, 0.0)

        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return call(*args, **kwargs)
            finally:
                self.seconds[stage] += time.perf_counter() - start

        return timed


def stage_times(variant: dict[str, Any], n_envs: int = 64, n_particles: int = 1000, n_steps: int = 200,
                seed: int = 0) -> dict[str, float]:
    """Microseconds per vector step spent in each of :data:`STAGES`, plus ``"step"`` (the whole step).

    The stages are timed by wrapping the engine's device, proxy, filter and output calls on the
    instance (the wrappers cost well under a microsecond per call). "Bayes update + moments" is
    ``ParticleFilter.update`` minus the likelihood and Liu-West inside it.
    """
    env = make_vector_env(n_envs, n_particles, **variant)
    env.reset(seed=seed)
    engine = env.unwrapped.engine
    belief, device = engine.belief, engine.variant.device
    timer = _Timer()
    device.draw = timer.wrap("outcome sampling", device.draw)
    belief.proxy.evaluate_into = timer.wrap("likelihood", belief.proxy.evaluate_into)
    belief._liu_west = timer.wrap("Liu-West", belief._liu_west)
    belief.update = timer.wrap("filter update", belief.update)
    engine.observations = timer.wrap("observation", engine.observations)
    engine.batch_info = timer.wrap("info dict", engine.batch_info)
    actions = _random_actions(n_steps, env, seed)
    for action in actions[: n_steps // 4]:  # warm-up (compilation, caches)
        env.step(action)
    timer.seconds = dict.fromkeys(timer.seconds, 0.0)
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    total = time.perf_counter() - start
    env.close()
    s = timer.seconds
    stages = {
        "outcome sampling": s["outcome sampling"],
        "likelihood": s["likelihood"],
        "Bayes update + moments": s["filter update"] - s["likelihood"] - s["Liu-West"],
        "Liu-West": s["Liu-West"],
        "observation": s["observation"],
        "info dict": s["info dict"],
    }
    stages["rest of step"] = total - sum(stages.values())
    stages["step"] = total
    return {name: 1e6 * value / n_steps for name, value in stages.items()}


def profile_table(variants: dict[str, dict[str, Any]] | None = None, n_envs: int = 64, n_particles: int = 1000,
                  n_steps: int = 200, repeats: int = 5, seed: int = 0,
                  clock: Callable[[], float] = time.perf_counter) -> str:
    """Markdown: env-steps/s (median of repeats, and the ratio to the first variant) and the stage split."""
    variants = PROFILED_VARIANTS if variants is None else variants
    rates = vector_rates(variants, n_envs, n_particles, n_steps, repeats, seed, clock)
    return stage_table(variants, rates, n_envs, n_particles, n_steps, seed, clock)


def stage_table(variants: dict[str, dict[str, Any]], rates: dict[str, list[float]], n_envs: int = 64,
                n_particles: int = 1000, n_steps: int = 200, seed: int = 0,
                clock: Callable[[], float] = time.perf_counter) -> str:
    """:func:`profile_table` for ``rates`` from :func:`vector_rates` (same sizes and ``clock``); measures the stages."""
    medians = {label: float(np.median(rates[label])) for label in variants}
    # ratio per repeat (same pass), then the median
    first = next(iter(variants))
    ratios = {label: float(np.median(np.array(rates[label]) / np.array(rates[first]))) for label in variants}
    stages = {label: stage_times(kw, n_envs, n_particles, n_steps, seed) for label, kw in variants.items()}
    per = "CPU" if clock is time.process_time else "wall"
    lines = [f"Native vector env, {n_envs} envs x {n_particles} particles, random actions; env-steps per second of "
             f"{per} time: median of {len(rates[first])} interleaved passes of {n_steps} steps; stages in "
             f"microseconds of wall time per vector step.", "",
             "| variant | env-steps/s | vs " + first + " | " + " | ".join(STAGES) + " | step |",
             "|---" * (len(STAGES) + 4) + "|"]
    for label in variants:
        cells = [f"{stages[label][name]:,.0f}" for name in (*STAGES, "step")]
        lines.append(f"| {label} | {medians[label]:,.0f} | {ratios[label]:.2f}x | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def one_env_stage_table(variant: dict[str, Any], n_particles: int = 1000, n_steps: int = 2000, seed: int = 0) -> str:
    """Markdown: :func:`stage_times` of the engine with one env (the vector env class with ``num_envs=1``:
    the single env's engine work, plus the vector env's own info masks in "rest of step")."""
    stages = stage_times(variant, 1, n_particles, n_steps, seed)
    title = f"One env, {n_particles} particles, {n_steps} random steps; microseconds of wall time per step."
    return "\n".join([title, "", "| " + " | ".join((*STAGES, "step")) + " |", "|---" * (len(STAGES) + 1) + "|",
                      "| " + " | ".join(f"{stages[name]:,.1f}" for name in (*STAGES, "step")) + " |"])


def _main(argv: Iterable[str] | None = None) -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cpu", action="store_true", help="rates per second of CPU time instead of wall time")
    parser.add_argument("--variants", nargs="*", help="labels of PROFILED_VARIANTS (default: all)")
    args = parser.parse_args(argv)
    variants = {label: PROFILED_VARIANTS[label] for label in args.variants} if args.variants else None
    clock = time.process_time if args.cpu else time.perf_counter
    print(profile_table(variants, n_steps=args.steps, repeats=args.repeats, clock=clock))


if __name__ == "__main__":
    _main()
