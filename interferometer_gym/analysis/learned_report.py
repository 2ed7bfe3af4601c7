"""Learned updates against the likelihood, on the ideal device and a chip: ``docs/learned-updates.md``.

For FourArm on the ideal device and on the project's imperfect chip (``device="imperfect"``), every
update variant is run with random feedback on the ``core`` truths (``docs/protocol.md``) through
``interferometer_gym.evaluation.rollout_qloss``; the page gets Qloss against N (figure and tables at
N = 10, 30, 100), the targets checked on these numbers, and the accuracy of the shipped networks
(total variation to the true likelihood, held-out cross-entropy). A second section repeats the paper's
Fig. 2a setting (MZ on [0, pi], c = 0, r = 10). :func:`learned_report` does it all
(``scripts/learned_report.py``, which also sets one BLAS thread: the surrogate's batched matmuls are small).
"""

from __future__ import annotations

import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from ..calibration import collect
from ..envs.variants import named_device
from ..evaluation import protocol_truths, rollout_qloss, summarise_curves, summary_probes
from ..families import family_spec
from ..files import all_or_none, check_output, save_figure, write_page
from ..learned import NNPosterior, exact_posterior, total_variation
from ..learned.builders import SHIPPED_SETS, load_shipped_data, load_shipped_posterior, load_shipped_surrogate
from ..learned.nn_posterior import cross_entropy
from .cli import AgentFactory

__all__ = ["FOURARM_VARIANTS", "MZ_VARIANTS", "learned_report", "page_paths"]

AGENT_SEED, EPISODE_SEED = 7, 500_000

#: (label, env kwargs) per device; the first entry of each device is the reference likelihood.
#: The table updates as ``-v1`` runs them (``families.ENV_VERSIONS``), on this page's ``-v0`` ids: 1000 particles
#: drawn from the prior, read by linear interpolation, soft systematic Liu-West resampling.
V1_CLOUD = {"update": "learned", "particles": "random", "resample": "soft_liu_west"}

FOURARM_VARIANTS = {
    "ideal": [
        ("likelihood (true = ideal model)", {"update": "likelihood"}),
        ("likelihood, fixed 1000-point grid", {"update": "likelihood", "particles": "grid"}),
        ("NN posterior (nearest, paper)", {"update": "learned"}),
        ("NN posterior (linear)", {"update": "learned", "update_options": {"interpolation": "linear"}}),
        ("NN posterior, moving cloud (v1's default)", V1_CLOUD),
        ("frequencies, raw (paper's approx)", {"update": "frequency"}),
        ("frequencies, smoothed (alpha = 1)", {"update": "frequency", "update_options": {"smoothing": 1.0}}),
        ("surrogate", {"update": "surrogate"}),
    ],
    "imperfect": [
        ("true likelihood (oracle)", {"update": "device"}),
        ("ideal-model likelihood (mismatched)", {"update": "likelihood"}),
        ("NN posterior (nearest, paper)", {"update": "learned"}),
        ("NN posterior (linear)", {"update": "learned", "update_options": {"interpolation": "linear"}}),
        ("NN posterior, moving cloud (v1's default)", V1_CLOUD),
        ("frequencies, raw (paper's approx)", {"update": "frequency"}),
        ("frequencies, smoothed (alpha = 1)", {"update": "frequency", "update_options": {"smoothing": 1.0}}),
        ("surrogate", {"update": "surrogate"}),
    ],
}
MZ_VARIANTS = [
    ("likelihood, fixed 100-point grid", {"update": "likelihood", "particles": "grid", "n_particles": 100}),
    ("NN posterior (nearest, paper)", {"update": "learned"}),
    ("frequencies, raw (paper's approx)", {"update": "frequency"}),
    ("frequencies, smoothed (alpha = 1)", {"update": "frequency", "update_options": {"smoothing": 1.0}}),
    ("surrogate", {"update": "surrogate"}),
]


def run_variants(env_id: str, variants, device: str, truths: np.ndarray, repetitions: int, n_probes: int,
                 agent_factory, extra: dict) -> dict[str, dict]:
    results = {}
    for label, kwargs in variants:
        env_kwargs = {**extra, **kwargs, "device": device}
        start = time.perf_counter()
        qloss = rollout_qloss(agent_factory(), env_id, env_kwargs, truths, repetitions, EPISODE_SEED,
                              n_probes=n_probes, batch_size=500)
        bound = gym.make(env_id, **env_kwargs).unwrapped.bound
        results[label] = {**summarise_curves(qloss, bound), "seconds": time.perf_counter() - start}
        print(f"  {env_id} {device:9s} {label:40s} strict mean x N / bound at N={n_probes}: "
              f"{results[label]['strict_mean_over_bound'][-1]:.2f} ({results[label]['seconds']:.0f} s)", flush=True)
    return results


def table(results: dict[str, dict], report_n: tuple[int, ...]) -> str:
    head = "N = " + ", ".join(str(n) for n in report_n)
    lines = [f"| update | paper metric / bound ({head}) | strict mean / bound ({head}) "
             f"| outliers at N = {report_n[-1]} |",
             "|---|---|---|---|"]
    for label, res in results.items():
        paper = ", ".join(f"{res['paper_metric_over_bound'][n - 1]:.2f}" for n in report_n)
        strict = ", ".join(f"{res['strict_mean_over_bound'][n - 1]:.2f}" for n in report_n)
        lines.append(f"| {label} | {paper} | {strict} | {100 * res['outlier_rate'][report_n[-1] - 1]:.1f}% |")
    return "\n".join(lines)


def accuracy_lines(quick: bool) -> tuple[list[str], dict[str, float]]:
    """Accuracy of the shipped networks against the truth (simulated devices): table lines, surrogate TV by set."""
    lines = [("| shipped set | NN: training s | NN held-out cross-entropy (exact) | TV(P_NN(.\\|d), exact) | "
              "surrogate TV to true likelihood (random settings) | raw frequencies TV (grid) |"),
             "|---|---|---|---|---|---|"]
    surrogate_tv = {}
    for spec in SHIPPED_SETS:
        if quick and spec.grid.n_phases > 1:  # quick: the one-phase sets only
            continue
        data = load_shipped_data(spec.name)
        device = named_device(family_spec(spec.family).at(spec.phase_range), spec.device)
        held_out = collect(device, data.settings, spec.repetitions, np.random.default_rng(spec.seed + 10_000),
                           progress=False)
        truth = device.probabilities(data.settings)
        posterior, surrogate = load_shipped_posterior(spec.name), load_shipped_surrogate(spec.name)
        exact = exact_posterior(truth)
        weights = data.counts.sum(axis=0) / data.counts.sum()
        tv_nn = float(np.dot(weights, total_variation(posterior.posterior(), exact)))
        rng = np.random.default_rng(spec.seed + 20_000)
        grid = data.grid
        theta = grid.low + (grid.high - grid.low) * rng.random((20000, grid.n_phases))
        tv_sur = total_variation(surrogate.probabilities(theta), device.probabilities(theta)).mean()
        tv_freq = total_variation(data.frequencies, truth).mean()
        surrogate_tv[spec.name] = float(tv_sur)
        lines.append(
            f"| {spec.name} (N_phi={grid.points_per_axis}, r={spec.repetitions}) | "
            f"{posterior.metadata['training']['seconds']:.0f} | {posterior.cross_entropy(held_out):.4f} "
            f"({cross_entropy(exact, held_out.counts):.4f}) | {tv_nn:.4f} | {tv_sur:.4f} | {tv_freq:.4f} |")
    return lines, surrogate_tv


def training_benchmark(name: str) -> tuple[float, bool]:
    """Retrain the shipped NN posterior ``name`` from its shipped data and seed: ``(seconds, identical weights)``."""
    shipped = load_shipped_posterior(name)
    spec = next(s for s in SHIPPED_SETS if s.name == name)
    start = time.perf_counter()
    again = NNPosterior.train(load_shipped_data(name), seed=spec.seed, progress=False)
    seconds = time.perf_counter() - start
    same = all(np.array_equal(a, b)
               for a, b in zip(again.weights + again.biases, shipped.weights + shipped.biases, strict=False))
    return seconds, same


def figure(panels: list[tuple[str, dict[str, dict], float]], path: Path, overwrite: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4.5), squeeze=False)
    labels = list(dict.fromkeys(label for _, results, _ in panels for label in results))
    colours = {label: plt.cm.tab10(i % 10) for i, label in enumerate(labels)}  # one colour per update everywhere
    for ax, (title, results, bound) in zip(axes[0], panels, strict=True):
        n = next(iter(results.values()))["n"]
        for label, res in results.items():
            ax.loglog(n, res["strict_mean"], label=label, color=colours[label])
        ax.loglog(n, bound / n, "k--", label=f"bound {bound:g}/N")
        ax.set_title(title)
        ax.set_xlabel("probes N")
        ax.set_ylabel("Qloss (strict mean)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        save_figure(fig, path, overwrite, create_parent=True, dpi=110)
    finally:
        plt.close(fig)


def page_paths(out_dir: str | Path) -> tuple[Path, Path]:
    """The page and its figure under ``out_dir``."""
    return Path(out_dir) / "learned-updates.md", Path(out_dir) / "figures" / "learned-updates.png"


def learned_report(agent_factory: AgentFactory, out_dir: str | Path, quick: bool = False, repetitions: int = 10,
                   overwrite: bool = False) -> Path:
    """Run every variant, write ``learned-updates.md`` and its figure under ``out_dir``; returns the page path.

    ``agent_factory`` makes the feedback (``random`` on FourArm, seed :data:`AGENT_SEED`; ``zero`` on MZ),
    with ``baselines.registry.resolve_agent``'s signature. Both files are checked before any run.
    """
    page_path, figure_path = page_paths(out_dir)
    for path in (page_path, figure_path):
        check_output(path, overwrite, create_parent=True)
    n_truths, reps, n_probes = (10, 2, 30) if quick else (100, repetitions, 100)
    report_n = summary_probes(n_probes)
    start = time.perf_counter()

    fourarm_truths = protocol_truths("FourArm-v0", "core")[:n_truths]
    fourarm = {device: run_variants("FourArm-v0", variants, device, fourarm_truths, reps, n_probes,
                                    lambda: agent_factory("random", "FourArm-v0", {}, {}, AGENT_SEED), {})
               for device, variants in FOURARM_VARIANTS.items()}
    mz_truths = protocol_truths("MZ-v0", "core", phase_range="half")[:n_truths]
    mz = run_variants("MZ-v0", MZ_VARIANTS, "ideal", mz_truths, reps, n_probes,
                      lambda: agent_factory("zero", "MZ-v0", {"phase_range": "half"}, {}, 0), {"phase_range": "half"})


    ideal, chip = fourarm["ideal"], fourarm["imperfect"]
    last = n_probes - 1
    ref = ideal["likelihood (true = ideal model)"]["strict_mean"][last]
    nn_ratio = ideal["NN posterior (nearest, paper)"]["strict_mean"][last] / ref
    grid_ratio = ideal["NN posterior (nearest, paper)"]["strict_mean"][last] / \
        ideal["likelihood, fixed 1000-point grid"]["strict_mean"][last]
    mismatched = chip["ideal-model likelihood (mismatched)"]["strict_mean"][last]
    bench_name = "mz-half-ideal" if quick else "fourarm-ideal"
    bench_seconds, bench_same = training_benchmark(bench_name)
    bench_classes = load_shipped_posterior(bench_name).grid.n_points
    bench_events = int(load_shipped_data(bench_name).counts.sum())
    checks = [
        (f"- NN training ({bench_name}: {bench_classes} classes, {bench_events} events, 60 epochs x 256 "
         f"minibatches), retrained now from the shipped data and seed: **{bench_seconds:.0f} s** (target < 120 s: "
         f"{'met' if bench_seconds < 120 else 'NOT met'}); weights identical to the shipped network: "
         f"{'yes' if bench_same else 'no'}."),
        (f"- Ideal device, N = {n_probes}: NN posterior / likelihood (strict mean) = **{nn_ratio:.2f}** "
        f"(target <= 1.5: {'met' if nn_ratio <= 1.5 else 'NOT met'}); against the likelihood on a fixed "
        f"1000-point grid: {grid_ratio:.2f}."),
    ]
    accuracy, surrogate_tv = accuracy_lines(quick)
    for spec in SHIPPED_SETS:
        if spec.name in surrogate_tv and spec.repetitions == 1000:
            tv = surrogate_tv[spec.name]
            checks.append(f"- Surrogate {spec.name} (r = 1000): mean TV to the true likelihood {tv:.4f} "
                          f"(target < 0.02: {'met' if tv < 0.02 else 'NOT met'}).")
    for label in ("NN posterior (nearest, paper)", "NN posterior (linear)", "surrogate"):
        value = chip[label]["strict_mean"][last]
        checks.append(f"- Imperfect chip, N = {n_probes}: {label} strict mean {value:.4f} vs mismatched ideal-model "
                      f"likelihood {mismatched:.4f}: {'beats it' if value < mismatched else 'does NOT beat it'}.")

    sections = [
        ("Every run uses random feedback (`baselines.RandomAgent`, seed "
        f"{AGENT_SEED}; MZ: `ZeroAgent`, c = 0) on the `core` truths ([protocol](protocol.md)): {n_truths} truths "
        f"x {reps} repetitions (the protocol's 30 repetitions are cut to {reps} to keep the run to a few minutes on a "
        f"shared 2-core CPU), {n_probes} probes, episode seeds from {EPISODE_SEED}. The learned updates use the "
        "data and networks shipped in the package (`scripts/make_package_data.py`): the NN posterior and the "
        "frequencies on fixed particles, the calibration grid points in the box (FourArm 1000: the ``-v0`` default, "
        "the paper), the surrogate and the likelihoods on 1000 random particles with Liu-West resampling; the row "
        "*moving cloud (v1's default)* is the NN posterior as the ``-v1`` ids run it, on 1000 random particles "
        "that read the table by linear interpolation, with soft systematic Liu-West resampling."),
        "",
        ("Metrics: the paper's (mean over truths of the median over repetitions) and the strict mean over all "
        "runs, both divided by the bound (2.5/N FourArm, 1/N MZ); outliers: runs with Qloss > 10 x bound."),
        "",
        f"![Qloss against N]({figure_path.relative_to(page_path.parent).as_posix()})",
        "",
        "## Targets",
        "",
        *checks,
        "",
        "## How the learned updates work",
        "",
        ("- **Table proxy** (`interferometer_gym.learned.TableLikelihood`): a table `T[d, j]` over the calibration "
        "grid, read at `theta = phi + c` by one periodic lookup, the nearest grid point (paper) or multilinear "
        "interpolation (`update_options={'interpolation': 'linear'}`). The NN posterior is the table "
        "`P_NN(theta_j | d) / p(theta_j)`, the frequency baseline `f[d, j]` (raw, or smoothed "
        "`(counts + alpha) / (r + D alpha)` with `update_options={'smoothing': alpha}`). The particles are the grid "
        "points in the box, fixed, no resampling; `prepare` stores them in grid units, so a probe costs one addition, "
        "one rounding per axis and one table read per particle."),
        ("- **NN posterior** (`NNPosterior.train`): the paper's network (one-hot outcome, 3 x 64 ReLU, He-normal, "
        "softmax over the M grid classes, cross-entropy, Adam 1e-3, 60 epochs of 256 minibatches). The input takes "
        "only D values, so each minibatch of shuffled events is reduced to its D x M table of (outcome, class) "
        "counts and the loss is the count-weighted cross-entropy of D forward passes: the same gradient steps as "
        "on the raw events. The prior solves `p = K p`, `K = A^T F` (A the NN posterior, F the frequencies), reduced "
        "exactly to a D x D eigenproblem."),
        ("- **Surrogate** (`SurrogateLikelihood`): `P(d | theta)` from periodic features (cos, sin of theta and 2 "
        "theta), two tanh layers of 64, softmax over D; count-weighted cross-entropy, full-batch Adam with cosine "
        "decay. Smooth and defined everywhere: it runs on free particles with Liu-West resampling and gives "
        "`fisher_information(theta)` for Fisher-greedy agents."),
        "- **Oracle** (`update=\"device\"`): the device's own likelihood, for reference on simulated devices.",
        "",
        "## FourArm, ideal device",
        "",
        table(ideal, report_n),
        "",
        "## FourArm, imperfect chip (`device=\"imperfect\"`)",
        "",
        ("The true likelihood is the chip's own (`update=\"device\"`, an oracle); the ideal-model likelihood is "
        "what a model-based estimator that ignores the imperfections would use."),
        "",
        table(chip, report_n),
        "",
        "## MZ on [0, pi], c = 0, r = 10 (paper Fig. 2a)",
        "",
        table(mz, report_n),
        "",
        "## Accuracy of the shipped networks",
        "",
        ("NN training time as measured when the data were generated (`NNPosterior.metadata['training']`, one "
        "torch thread, 60 epochs x 256 minibatches); held-out cross-entropy on an independently drawn grid of "
        "the same size (in brackets: the exact posterior's); TV of the NN posterior to the exact posterior, "
        "averaged over outcomes weighted by their frequency; surrogate TV to the true likelihood at 20000 random "
        "settings in the grid range."),
        "",
        *accuracy,
        "",
        f"Wall time of this report: {time.perf_counter() - start:.0f} s.",
        "",
    ]
    command = "python scripts/learned_report.py" + (" --quick" if quick else "")
    fourarm_bound = gym.make("FourArm-v0").unwrapped.bound
    with all_or_none():  # the page and its figure land together, or neither does
        figure([("FourArm, ideal device, random feedback", fourarm["ideal"], fourarm_bound),
                ("FourArm, imperfect chip, random feedback", fourarm["imperfect"], fourarm_bound),
                ("MZ on [0, pi], c = 0 (paper Fig. 2a), r = 10", mz,
                 gym.make("MZ-v0", phase_range="half").unwrapped.bound)],
               figure_path, overwrite)
        write_page(page_path, "Learned updates: NN posterior, frequencies and surrogate", "\n".join(sections),
                   command, overwrite)
    return page_path


