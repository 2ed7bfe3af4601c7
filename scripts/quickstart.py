"""The README's main job: a shipped agent on FourArm-v1 against random feedback, in under a minute.

1. One episode with the shipped CEM agent: the estimate against the truth as probes come in.
2. A short evaluation (the first truths of the ``core`` protocol, a few repetitions each) of the agent and
   of random feedback with ``interferometer_gym.evaluation.evaluate``; a table of Qloss over the bound.
3. A plot of ``N x Qloss / bound`` against ``N`` (1 is the quantum Cramér-Rao bound), written to
   ``quickstart.png`` (``--out`` picks another path; an existing file is replaced only with ``--overwrite``).

Usage: ``python scripts/quickstart.py [--truths 50] [--repetitions 10] [--agent cem] [--out quickstart.png]
[--overwrite]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

import interferometer_gym  # noqa: F401  (registers the env ids)
from baselines import RandomAgent, load_agent
from interferometer_gym.analysis.cli import EVALUATION_SEED_ARG, POSITIVE_INT, run_command
from interferometer_gym.evaluation import EVALUATION_SEED, agent_env_kwargs, evaluate, protocol_truths
from interferometer_gym.files import check_output, save_figure

ENV_ID = "FourArm-v1"
SHOW_AT = (1, 10, 30, 100)


def show_episode(agent: Any, truth: np.ndarray, seed: int) -> None:
    """Run one episode with ``agent`` at a fixed truth, in the modes it acts in, and print the estimate as probes
    come in."""
    env = gym.make(f"interferometer_gym:{ENV_ID}", **agent_env_kwargs(agent, ENV_ID))
    obs, info = env.reset(seed=seed, options={"true_phase": truth})
    print(f"One episode of {ENV_ID} with the shipped agent, truth phi = {np.round(truth, 3)}:")
    terminated = False
    while not terminated:
        action, _ = agent.predict(obs, deterministic=True)
        obs, _, terminated, _, info = env.step(action)
        if info["probes_used"] in SHOW_AT:
            print(f"  N = {info['probes_used']:3d}: estimate {np.round(info['estimate'], 3)}, "
                  f"Qloss {info['qloss']:.4f} (bound 2.5/N = {env.unwrapped.bound / info['probes_used']:.4f})")
    env.close()


def print_table(results: dict[str, dict[str, Any]]) -> None:
    """Qloss over the bound at N = 10, 30, 100 for each agent."""
    ns = sorted(int(n) for n in next(iter(results.values()))["summary"])
    print(f"\nQloss / bound (2.5/N) on {ENV_ID}, first {next(iter(results.values()))['n_truths']} core truths "
          f"x {next(iter(results.values()))['repetitions']} repetitions:")
    print(f"  {'agent':<16}" + "".join(f"{'median N=' + str(n):>14}" for n in ns)
          + "".join(f"{'mean N=' + str(n):>16}" for n in ns))
    for name, res in results.items():
        s = res["summary"]
        print(f"  {name:<16}" + "".join(f"{s[str(n)]['paper_metric_over_bound']:>14.2f}" for n in ns)
              + "".join(f"{s[str(n)]['strict_mean_over_bound']:>9.2f} ± {s[str(n)]['strict_mean_over_bound_se']:.2f}"
                        for n in ns))
    print("  (median: mean over truths of the median over repetitions, the paper's figure; mean: over all runs,"
          " ± its standard error)")


def plot(results: dict[str, dict[str, Any]], path: Path, overwrite: bool) -> None:
    """``N x Qloss / bound`` against ``N`` for each agent: median (solid) and mean (dashed)."""
    fig, ax = plt.subplots(figsize=(5.6, 3.8), dpi=110)
    for name, res in results.items():
        curves = res["curves"]
        line, = ax.plot(curves["n"], curves["paper_metric_over_bound"], label=f"{name}, median")
        ax.plot(curves["n"], curves["strict_mean_over_bound"], "--", color=line.get_color(), label=f"{name}, mean")
    ax.axhline(1.0, color="k", lw=1, label="QCRB (2.5/N)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("probes N")
    ax.set_ylabel("N x Qloss / 2.5")
    ax.set_title(f"{ENV_ID}: shipped agent vs random feedback", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        save_figure(fig, path, overwrite=overwrite)  # atomically
    finally:
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agent", default="cem", help="shipped agent name for load_agent (default: cem)")
    parser.add_argument("--truths", type=POSITIVE_INT, default=50,
                        help="first core truths to use (default: 50, at most 100)")
    parser.add_argument("--repetitions", type=POSITIVE_INT, default=10,
                        help="episodes per truth (default: 10, at most 30)")
    parser.add_argument("--seed", type=EVALUATION_SEED_ARG, default=EVALUATION_SEED,
                        help="evaluation seed (default: %(default)s)")
    parser.add_argument("--out", type=Path, default=Path("quickstart.png"), help="plot path (default: %(default)s)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    args = parser.parse_args(argv)

    check_output(args.out, args.overwrite)  # before the work: an existing file or a bad folder fails now
    start = time.perf_counter()
    agent = load_agent(args.agent, ENV_ID)
    show_episode(agent, protocol_truths(ENV_ID, "core")[0], args.seed)

    random_agent = RandomAgent(gym.make(f"interferometer_gym:{ENV_ID}").action_space, seed=args.seed)
    results = {}
    for name, candidate in ((f"shipped {args.agent}", agent), ("random feedback", random_agent)):
        results[name] = evaluate(candidate, ENV_ID, protocol="core", agent_name=name, seed=args.seed,
                                 n_truths=args.truths, repetitions=args.repetitions)
    print_table(results)
    plot(results, args.out, args.overwrite)
    print(f"\nwrote {args.out} in {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(run_command(main))
