"""Analogues of the paper's Figs. 2a, 2c, 6a-d and Supplementary Fig. 1, their claims checked, ``docs/reproduction.md``.

Every number comes from the run: rollouts by ``interferometer_gym.evaluation.rollout_qloss`` on the
shipped protocol truths, metrics by ``summarise_curves``, standard errors over truths by
``se_over_truths``. The page puts each claim of the paper beside the measurement and says where they
differ. :func:`reproduce` runs the panels and writes the page (``scripts/reproduce_paper.py``); the
agents (zero and random feedback, the shipped CEM agents) come from an agent factory.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np

from ..evaluation import EVALUATION_SEED, OUTLIER_FACTOR, PROTOCOLS, summary_probes
from ..files import all_or_none, check_output, save_figure, write_page
from .cli import AgentFactory
from .reproduction_runs import (
    DEFAULT_PARTICLES,
    RUNS,
    SCALES,
    SHIPPED,
    AgentSpec,
    Claim,
    Curve,
    Figure,
    Reproduction,
    Run,
    Scale,
    grid_run,
    grid_text,
    in_box,
)

__all__ = ["RUNS", "SCALES", "AgentSpec", "Claim", "Figure", "Reproduction", "Scale", "figures", "reproduce"]

DOC_NAME = "reproduction.md"
FIGURE_PREFIX = "repro-"


# -- claims -------------------------------------------------------------------------------------
STAT_NAMES = {"paper_metric": "median", "strict_mean": "mean"}


def fmt_ratios(repro: Reproduction, runs: dict[str, Run], statistic: str, n: int) -> str:
    """``label value ± standard error`` of ``statistic`` / bound at ``n`` probes for each run, as text."""
    n = min(n, repro.last_n)
    key = f"{statistic}_over_bound"
    values = ", ".join(f"{label} {repro.value(run, key, n):.2f} ± {repro.error(run, key, n):.2f}"
                       for label, run in runs.items())
    return f"{STAT_NAMES[statistic]} Qloss / bound at N = {n}: {values}"


def verdict(difference: float, error: float) -> str:
    """``agrees`` when ``difference < 0`` by more than two standard errors, ``differs`` when ``> 0`` by as much."""
    if difference < -2 * error:
        return "agrees"
    return "differs" if difference > 2 * error else "inconclusive"


def better(repro: Reproduction, first: Run, second: Run, statistic: str, n: int, factor: float = 1.0,
           second_statistic: str | None = None) -> str:
    """Whether ``first`` has a smaller ``statistic`` than ``factor`` x that of ``second`` at ``n`` probes."""
    other = second_statistic or statistic
    difference = repro.value(first, statistic, n) - factor * repro.value(second, other, n)
    error = np.hypot(repro.error(first, statistic, n), factor * repro.error(second, other, n))
    return verdict(difference, float(error))


def below(repro: Reproduction, run: Run, statistic: str, n: int, limit: float) -> str:
    """Whether ``statistic`` / bound of ``run`` at ``n`` probes is below ``limit``."""
    key = f"{statistic}_over_bound"
    return verdict(repro.value(run, key, n) - limit, repro.error(run, key, n))


def all_of(*verdicts: str) -> str:
    """``differs`` if any differs, ``agrees`` if all agree, else ``inconclusive``."""
    if "differs" in verdicts:
        return "differs"
    return "agrees" if all(v == "agrees" for v in verdicts) else "inconclusive"


def decreasing(repro: Reproduction, runs: list[Run], statistic: str, n: int) -> str:
    """Whether ``statistic`` falls from each run to the next."""
    return all_of(*(better(repro, later, earlier, statistic, n) for earlier, later in itertools.pairwise(runs)))


def comparison(figure: str, paper: str, repro: Reproduction, runs: dict[str, Run], first: str, second: str,
               statistic: str, n: int, factor: float = 1.0, note: str = "") -> Claim:
    """The claim "``first`` has a smaller ``statistic`` than ``factor`` x ``second``", measured on ``runs``."""
    scaled = second if factor == 1.0 else f"{factor:g} x {second}"
    return Claim(figure, paper, fmt_ratios(repro, runs, statistic, n),
                 better(repro, runs[first], runs[second], statistic, n, factor=factor),
                 f"{first} < {scaled} ({STAT_NAMES[statistic]})", note)


#: Why a trained policy may not beat random feedback here.
RL_NOTE = ("Random controls are already informative on this device, and the fixed grid of the NN update (10 points "
           "per axis in the box) limits how narrow the posterior can get, a floor that no feedback removes (see "
           "[agents](agents.md) and the [leaderboard](leaderboard.md)).")

#: "Close to": within this factor. "Approaches the bound": below this many times the bound. A fix
#: (feedback) must at least divide the error by FIX_FACTOR.
CLOSE_FACTOR = 1.5
FIX_FACTOR = 2.0


def claims_2a(repro: Reproduction, fig: Figure) -> list[Claim]:
    lhd, nn, approx = (RUNS[k] for k in ("mz-half-likelihood-zero", "mz-half-learned-zero", "mz-half-frequency-zero"))
    n = repro.last_n
    r = SHIPPED["mz-half-ideal"].repetitions
    return [
        comparison("2a", "With only r = 10 repetitions per grid point the NN update estimates considerably better "
                   "than the frequency approximation of the same data.",
                   repro, {"likelihood": lhd, "NN": nn, "approx": approx}, "NN", "approx", "strict_mean", n, note=
                   f"Raw frequencies from r = {r} are coarse (multiples of 1/{r}, many exact zeros and ones); "
              "where they "
              "tie with the NN, the NN's smoothing over neighbouring grid points has not helped at this N."),
        Claim("2a", "With c = 0 on [0, pi] the likelihood update converges to the shot-noise limit 1/N "
              "(approached from below: the prior is restricted to [0, pi]).",
              fmt_ratios(repro, {"likelihood": lhd}, "strict_mean", n),
              below(repro, lhd, "strict_mean", n, CLOSE_FACTOR), f"likelihood < {CLOSE_FACTOR} x bound",
              "Near phi = 0 and phi = pi the Fisher information of c = 0 vanishes; truths there converge slowly "
              "and lift the mean above 1/N at finite N."),
    ]


def claims_2c(repro: Reproduction, fig: Figure) -> list[Claim]:
    keys = ("mz-full-likelihood-random", "mz-full-learned-random", "mz-full-likelihood-zero", "mz-full-learned-zero")
    lhd_r, nn_r, lhd_0, nn_0 = (RUNS[k] for k in keys)
    cem = RUNS["mz-full-likelihood-cem"]
    n = repro.last_n
    return [
        comparison("2c", "With random feedback, the NN update performs close to the likelihood update on [0, 2 pi).",
                   repro, {"likelihood": lhd_r, "NN": nn_r}, "NN", "likelihood", "strict_mean", n, CLOSE_FACTOR, note=
                   "A few outlier runs dominate a mean (see the outlier rates below), and the fixed NN grid (spacing "
                   f"{SHIPPED['mz-full-ideal'].grid.step:.3f} rad) limits the error once the posterior is narrower "
                   "than a grid cell."),
        Claim("2c", "Without feedback the estimate on [0, 2 pi) does not converge (phi and 2 pi - phi give the same "
              "outcomes); random feedback fixes it.",
              fmt_ratios(repro, {"likelihood, c = 0": lhd_0, "NN, c = 0": nn_0, "likelihood, random": lhd_r,
                                 "NN, random": nn_r}, "strict_mean", n),
              all_of(better(repro, lhd_r, lhd_0, "strict_mean", n, factor=1 / FIX_FACTOR),
                     better(repro, nn_r, nn_0, "strict_mean", n, factor=1 / FIX_FACTOR)),
              f"random < c = 0 / {FIX_FACTOR:g}, for both updates"),
        comparison("2c", "(ours) A trained feedback policy does better than random feedback (likelihood update).",
                   repro, {"CEM": cem, "random": lhd_r}, "CEM", "random", "strict_mean", n, note=
                   "On one phase, random feedback already disambiguates phi from 2 pi - phi, which leaves a trained "
                   "policy little to gain; a few outlier runs dominate the random-feedback mean and its standard "
                   "error (see the outlier rates below)."),
    ]


def claims_6a(repro: Reproduction, fig: Figure) -> list[Claim]:
    rl = RUNS["fa-likelihood-cem"]
    n = repro.last_n
    rate = repro.value(rl, "outlier_rate", n)
    return [
        Claim("6a", "With the exact likelihood, the RL agent's median Qloss approaches the QCRB 2.5/N.",
              fmt_ratios(repro, {"RL": rl}, "paper_metric", n),
              below(repro, rl, "paper_metric", n, CLOSE_FACTOR), f"median < {CLOSE_FACTOR} x bound",
              "What limits the trained policies is in [agents](agents.md)."),
        Claim("6a", "The mean lies above the median: the error distribution has fat tails (outlier runs).",
              fmt_ratios(repro, {"RL": rl}, "strict_mean", n)
              + f"; runs over {OUTLIER_FACTOR:g} x bound: {100 * rate:.1f} %",
              better(repro, rl, rl, "paper_metric", n, second_statistic="strict_mean"), "median < mean"),
    ]


def claims_6b(repro: Reproduction, fig: Figure) -> list[Claim]:
    lhd, nn, nn_rand, edge = (RUNS[k] for k in ("fa-likelihood-cem", "fa-learned-cem", "fa-learned-random",
                                                 "fa-learned-random-paper-truths"))
    n = repro.last_n
    return [
        comparison("6b", "RL with the NN update stays close to RL with the exact likelihood; the remaining gap comes "
                   "from the coarse grid (N_phi / 2 = 10 points per axis in [0, pi]).",
                   repro, {"likelihood + RL": lhd, "NN + RL": nn}, "NN + RL", "likelihood + RL", "paper_metric", n,
                   CLOSE_FACTOR, note=
                   f"Our NN update uses the shipped grid ({grid_text('fourarm-ideal')}: "
              f"{in_box('fourarm-ideal')} fixed "
              f"particles in the box, spacing {SHIPPED['fourarm-ideal'].grid.step:.2f} rad); a posterior narrower "
              "than a grid cell cannot be represented, so the gap grows with N."),
        Claim("6b", "With the same NN update, RL feedback clearly beats random feedback.",
              "; ".join(fmt_ratios(repro, {"NN + RL": nn, "NN + random": nn_rand}, "paper_metric", m)
                        for m in summary_probes(n)),
              better(repro, nn, nn_rand, "paper_metric", n), f"NN + RL < NN + random at N = {n}",
              RL_NOTE),
        comparison("6b", "(ours) Truths near the edges of the box are hard for the fixed-grid NN update: the "
                   "paper's range (0, pi]^3 gives a larger Qloss than the core range [0.3, pi - 0.3]^3.",
                   repro, {"core truths": nn_rand, "(0, pi]^3 truths": edge}, "core truths", "(0, pi]^3 truths",
                   "paper_metric", n, note=
                   "A few truths near the edges have a very large Qloss: they dominate the average and its standard "
                   "error."),
    ]


def claims_6c(repro: Reproduction, fig: Figure) -> list[Claim]:
    n = repro.last_n
    return [
        Claim("6c", "More grid points in the NN training give better estimates.",
              fmt_ratios(repro, {curve.label: curve.run for curve in fig.curves}, "paper_metric", n),
              decreasing(repro, [curve.run for curve in fig.curves], "paper_metric", n),
              "each larger grid < the smaller one",
              "Our grids cover the full period [-pi, pi)^3 and the feedback is random over [-pi, 0]^3; the paper's "
              "panel used [0, pi] grids with feedback chosen knowing the truth."),
    ]


def claims_6d(repro: Reproduction, fig: Figure) -> list[Claim]:
    nn_rl, nn_rand, approx, mismatched = (RUNS[k] for k in ("chip-learned-cem", "chip-learned-random",
                                                             "chip-frequency-cem", "chip-likelihood-cem"))
    n = repro.last_n
    return [
        comparison("6d", "On the device, NN update + RL beats random feedback with the same NN update.",
                   repro, {"NN + RL": nn_rl, "NN + random": nn_rand}, "NN + RL", "NN + random", "paper_metric", n, note=
                   RL_NOTE),
        comparison("6d", "On the device, the NN update beats the frequency approximation of the same grid.",
                   repro, {"NN + RL": nn_rl, "approx + RL": approx}, "NN + RL", "approx + RL", "paper_metric", n, note=
                   f"With r = {SHIPPED['fourarm-imperfect'].repetitions} per grid point the frequencies are already "
                   "accurate; the NN's advantage is largest with few repetitions (Fig. 2a)."),
        comparison("6d", "(ours) A model of the ideal device is a wrong model of the chip: the learned update beats "
                   "the mismatched ideal likelihood.",
                   repro, {"NN + RL": nn_rl, "ideal model + RL": mismatched}, "NN + RL", "ideal model + RL",
                   "strict_mean", n, note=
                   "The chip's imperfections are small; the ideal model's error is then below the NN's grid error."),
    ]


def claims_supp1(repro: Reproduction, fig: Figure) -> list[Claim]:
    nn_curves = [curve for curve in fig.curves if curve.label.startswith("NN")]
    n = repro.last_n
    what = "grid points" if fig.name == "supp1a" else "repetitions per grid point"
    return [
        Claim(fig.name, f"More {what} in the training set give a smaller Qloss.",
              fmt_ratios(repro, {curve.label: curve.run for curve in fig.curves}, "strict_mean", n),
              decreasing(repro, [curve.run for curve in nn_curves], "strict_mean", n),
              f"each NN with more {what} < the one with fewer",
              "Once the NN posterior is accurate, more data stops helping: the grid spacing and the random "
              "feedback set the floor."),
    ]


# -- the figures ---------------------------------------------------------------------------------
def figures(scale: Scale) -> dict[str, Figure]:
    """The paper's panels at this scale (Figs. 6c and Supp. 1 depend on the grids of the scale)."""
    reference_r = scale.reference_repetitions
    by_points = {points: grid_run(points, reference_r) for points in scale.grid_points}
    by_repetitions = {r: grid_run(scale.grid_points[-1], r) for r in scale.grid_repetitions}
    figs = [
        Figure("2a", "Fig. 2a: Mach-Zehnder on [0, pi], c = 0", (
            "Averaged Qloss over 30 repetitions of 100 phases in [0, pi], control c = 0: full knowledge of the "
            "probabilities (green), NN posterior (blue) and occurrence frequencies (yellow), both from r = 10 "
            "measurements at each of N_phi = 100 grid points."),
            [Curve("likelihood", RUNS["mz-half-likelihood-zero"], "strict_mean"),
             Curve(f"NN ({grid_text('mz-half-ideal')})", RUNS["mz-half-learned-zero"], "strict_mean"),
             Curve("approx (frequencies)", RUNS["mz-half-frequency-zero"], "strict_mean")],
            claims_2a),
        Figure("2c", "Fig. 2c: Mach-Zehnder on [0, 2 pi), with and without random feedback", (
            "Averaged Qloss over 30 repetitions of 100 phases in [0.3, 2 pi - 0.3]: likelihood and NN update "
            "without feedback and with a random feedback after each probe."),
            [Curve("likelihood, random feedback", RUNS["mz-full-likelihood-random"], "strict_mean"),
             Curve("NN, random feedback", RUNS["mz-full-learned-random"], "strict_mean"),
             Curve("likelihood, shipped CEM agent (ours)", RUNS["mz-full-likelihood-cem"], "strict_mean"),
             Curve("likelihood, c = 0", RUNS["mz-full-likelihood-zero"], "strict_mean"),
             Curve("NN, c = 0", RUNS["mz-full-learned-zero"], "strict_mean")],
            claims_2c),
        Figure("6a", "Fig. 6a: four-arm interferometer, RL with the exact likelihood", (
            "Ideal device, explicit model for the Bayesian update, RL feedback: mean (orange) and median (red) "
            "over 30 repetitions, averaged over 100 triplets in (0, pi]^3; QCRB 2.5/N dashed."),
            [Curve("RL, median over repetitions", RUNS["fa-likelihood-cem"], "paper_metric"),
             Curve("RL, mean", RUNS["fa-likelihood-cem"], "strict_mean")],
            claims_6a),
        Figure("6b", "Fig. 6b: NN update vs likelihood, RL vs random feedback", (
            "Median Qloss averaged over 100 triplets: explicit posterior + RL (red), NN posterior trained on "
            "simulated data + RL (magenta), NN posterior + random feedback (blue)."),
            [Curve("likelihood + RL", RUNS["fa-likelihood-cem"]),
             Curve("NN + RL", RUNS["fa-learned-cem"]),
             Curve("NN + random feedback", RUNS["fa-learned-random"]),
             Curve("NN + random feedback, truths in (0, pi]^3", RUNS["fa-learned-random-paper-truths"])],
            claims_6b),
        Figure("6c", "Fig. 6c: effect of the grid size N_phi", (
            "Ideal device, NN update trained on grids of N_phi = 10, 15, 20 points per axis over [0, pi], "
            "feedback restricted so that phi_true + c stays in (0, pi]."),
            [Curve(f"NN, N_phi = {points}, random feedback", run) for points, run in by_points.items()],
            claims_6c,
            notes=("Our grids span the full period [-pi, pi)^3 (the env's controls need it), so N_phi points per "
                   "axis put N_phi / 2 points per axis in the estimation box; the feedback is random over the "
                   "whole control range.")),
        Figure("6d", "Fig. 6d: the imperfect chip as the experiment", (
            "Experimental results: NN update + RL (magenta), random feedback instead of RL (blue), frequencies "
            "instead of the NN (green); the magenta line is a simulation with the real device's likelihood."),
            [Curve("NN + RL", RUNS["chip-learned-cem"]),
             Curve("NN + random feedback", RUNS["chip-learned-random"]),
             Curve("approx (frequencies) + RL", RUNS["chip-frequency-cem"]),
             Curve("ideal model (mismatched) + RL", RUNS["chip-likelihood-cem"]),
             Curve("chip's true likelihood + RL (reference)", RUNS["chip-device-cem"])],
            claims_6d,
            notes=("The 'experiment' is the simulated imperfect chip (`device=\"imperfect\"`: unbalanced couplers, "
                   "phase offsets, partial distinguishability, crosstalk, probabilistic number resolution); the "
                   "NN and the frequencies are built from its shipped calibration grid "
                   f"({grid_text('fourarm-imperfect')}), "
                   "outcomes are sampled from the chip itself. The RL agent is the shipped CEM agent trained on "
                   "the chip with its NN update (as the paper trained on the experimental grid). The "
                   "mismatched ideal-model line is ours, not the paper's.")),
        Figure("supp1a", "Supplementary Fig. 1a: effect of the training-set size N_phi", (
            "Qloss against N for NN updates trained on grids of different size (N_phi = 10, 15, 20)."),
            [Curve(f"NN, N_phi = {points}", run, "strict_mean") for points, run in by_points.items()]
            + [Curve(f"likelihood ({DEFAULT_PARTICLES} particles)", RUNS["fa-likelihood-random"], "strict_mean")],
            claims_supp1,
            notes="Random feedback throughout; the same NN runs as Fig. 6c, shown as the mean over all runs."),
        Figure("supp1b", "Supplementary Fig. 1b: effect of the repetitions r per grid point", (
            "Qloss against N for NN updates trained with different measurement statistics r."),
            [Curve(f"NN, r = {r}", run, "strict_mean") for r, run in by_repetitions.items()],
            claims_supp1,
            notes=f"Grid N_phi = {scale.grid_points[-1]} per axis over [-pi, pi)^3, random feedback."),
    ]
    return {fig.name: fig for fig in figs}


# -- output ----------------------------------------------------------------------------------------
def plot_figure(repro: Reproduction, fig: Figure, path: Path, overwrite: bool = False) -> None:
    """Qloss against N (log-log) for every curve, ± one standard error shaded, with the bound ``bound / N`` dashed."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure as PlotFigure

    fig_ = PlotFigure(figsize=(5.6, 4.0), dpi=110)
    FigureCanvasAgg(fig_)
    ax = fig_.subplots()
    bound = None
    for curve in fig.curves:
        metrics = repro.evaluate(curve.run)
        value, error = metrics[curve.statistic], repro.errors[curve.run.key][curve.statistic]
        line, = ax.loglog(metrics["n"], value, label=curve.label, lw=1.6)
        ax.fill_between(metrics["n"], np.maximum(value - error, value * 1e-3), value + error,
                        color=line.get_color(), alpha=0.15, lw=0)
        bound = repro.bounds[curve.run.key]
    n = np.arange(1, repro.last_n + 1)
    ax.loglog(n, bound / n, "k--", lw=1.2, label=f"bound {bound:g}/N")
    ax.set_xlabel("probes N")
    ax.set_ylabel("Qloss")
    ax.set_title(fig.title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig_.tight_layout()
    save_figure(fig_, path, overwrite, create_parent=True)


def metrics_table(repro: Reproduction, fig: Figure) -> list[str]:
    """Markdown rows: each curve's metrics over the bound at N = 10, 30, 100 and its outlier rate."""
    ns = list(summary_probes(repro.last_n)) or [repro.last_n]
    head = ", ".join(f"N = {n}" for n in ns)
    lines = [f"| curve | shown | median / bound ({head}) | mean / bound ({head}) | outliers at N = {ns[-1]} |",
             "|---|---|---|---|---|"]
    for curve in fig.curves:
        m = repro.evaluate(curve.run)
        med = ", ".join(f"{m['paper_metric_over_bound'][n - 1]:.2f}" for n in ns)
        mean = ", ".join(f"{m['strict_mean_over_bound'][n - 1]:.2f}" for n in ns)
        lines.append(f"| {curve.label} | {STAT_NAMES[curve.statistic]} | {med} | {mean} | "
                     f"{100 * m['outlier_rate'][ns[-1] - 1]:.1f} % |")
    return lines


def write_doc(repro: Reproduction, figs: list[Figure], out_dir: Path, command: str, wall_time: float,
              overwrite: bool = False) -> Path:
    """Write ``reproduction.md``: the claims table, then each figure with its runs and metrics."""
    scale = repro.scale
    intro = (
        f"Command: `{command}`. Scale `{scale.name}`: {scale.n_truths} of the "
        f"{PROTOCOLS['paper']['n_truths']} shipped protocol truths, {scale.repetitions} repetitions each, "
        f"{scale.n_probes} probes per episode (the paper: 100 truths x 30 repetitions); evaluation seed {repro.seed} "
        "(episode e seeded seed + e, disjoint from training seeds). "
        "NN posteriors trained here (Fig. 6c, Supp. Fig. 1) use ideal grids drawn with "
        f"`np.random.default_rng([seed, N_phi, r])` and training seed {repro.seed}. Wall time "
        f"{wall_time / 60:.1f} min on this machine (2 shared CPU cores). MZ truths: Fig. 2a uniform in (0, pi], "
        "Fig. 2c in [0.3, 2 pi - 0.3]; FourArm truths uniform in [0.3, pi - 0.3]^3 (the `core` protocol of "
        "[protocol.md](protocol.md), as on the [leaderboard](leaderboard.md); the paper drew them in (0, pi]^3, "
        "and one run of Fig. 6b shows what that changes). "
        "Rollouts by `interferometer_gym.evaluation.rollout_qloss`, metrics by "
        "`summarise_curves`: *median* = the paper's figure of merit (mean over truths of the median over "
        f"repetitions), *mean* = mean over all runs; outliers = runs with Qloss > {OUTLIER_FACTOR:g} x bound."
    )
    verdicts = (
        "Values are given ± one standard error over truths (the spread of the per-truth metric, "
        "`se_over_truths`; the leaderboard's ± is another one, over the repetitions with the truths held "
        "fixed). A claim "
        "*agrees* when our numbers support it by more than two standard errors, *differs* when they contradict "
        "it by as much, and is *not confirmed* when the difference is within two standard errors; where it is not "
        "an agreement, a likely cause is named."
    )
    lines = [
        intro, "",
        "## The paper's claims beside our measurements", "", verdicts, "",
        "| figure | the paper | our measurement | verdict |",
        "|---|---|---|---|",
    ]
    for fig in figs:
        for claim in fig.results:
            cause = f"; a likely cause: {claim.note}" if claim.note else ""
            verdicts = {"agrees": "agrees", "inconclusive": f"**not confirmed** (within two standard errors){cause}"}
            verdict = verdicts.get(claim.verdict, f"**differs**{cause}")
            lines.append(f"| [{claim.figure}](#{anchor(fig)}) | {claim.paper} | {claim.measured} "
                         f"(tested: {claim.test}) | {verdict} |")
    for fig in figs:
        image = figure_path(Path("."), fig).as_posix()
        lines += ["", f"## {fig.title}", "", f"![{fig.title.split(':')[0]}]({image})", "",
                  f"**The paper:** {fig.paper_caption}", ""]
        if fig.notes:
            lines += [f"**Here:** {fig.notes}", ""]
        lines += ["Runs:", ""]
        seen = set()
        for curve in fig.curves:
            if curve.run.key not in seen:
                seen.add(curve.run.key)
                lines.append(f"- `{curve.run.key}`: {curve.run.description} "
                             f"({repro.run_times[curve.run.key]:.0f} s).")
        lines += ["", *metrics_table(repro, fig)]
    path = out_dir / DOC_NAME
    write_page(path, "Paper reproduction", "\n".join(lines), "scripts/reproduce_paper.py", overwrite,
               note="Regenerate with `python scripts/reproduce_paper.py --overwrite`.")
    return path


def anchor(fig: Figure) -> str:
    """GitHub's anchor of a figure's section heading."""
    text = "".join(ch for ch in fig.title.lower() if ch.isalnum() or ch in " -_")
    return text.replace(" ", "-")


def figure_path(out_dir: Path, fig: Figure) -> Path:
    name = fig.name if fig.name.startswith("supp") else f"fig{fig.name}"
    return out_dir / "figures" / f"{FIGURE_PREFIX}{name}.png"


def reproduce(figure_names: list[str] | None, out_dir: Path, agent_factory: AgentFactory, quick: bool = False,
              seed: int = EVALUATION_SEED, command: str = "python scripts/reproduce_paper.py",
              overwrite: bool = False, backend: str = "local",
              num_workers: int | None = None) -> tuple[Path, list[Figure]]:
    """Run the panels ``figure_names`` (None: all), write their figures and ``reproduction.md`` under ``out_dir``.

    Every output is checked before any run (an existing file is replaced only with ``overwrite``).
    Returns the page's path and the figures, each with its checked claims in ``results``.
    """
    scale = SCALES["quick" if quick else "full"]
    available = figures(scale)
    names = list(available) if figure_names is None else figure_names
    unknown = [n for n in names if n not in available]
    if unknown or not names or len(set(names)) != len(names):
        given = "no figure" if not names else f"unknown figure(s) {unknown}" if unknown else f"a figure twice {names}"
        raise ValueError(f"--figures names {given}; valid: {','.join(available)} (comma-separated, each once)")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    selected = [available[n] for n in names]
    for path in [out_dir / DOC_NAME] + [figure_path(out_dir, fig) for fig in selected]:
        check_output(path, overwrite, create_parent=True)
    start = time.perf_counter()
    repro = Reproduction(scale, seed, agent_factory, backend=backend, num_workers=num_workers)
    with all_or_none():  # the page and its figures land together, or none does
        for fig in selected:
            print(f"{fig.title}", flush=True)
            for curve in fig.curves:
                repro.evaluate(curve.run)
            fig.results = fig.claims(repro, fig)
            plot_figure(repro, fig, figure_path(out_dir, fig), overwrite)
        page = write_doc(repro, selected, out_dir, command, time.perf_counter() - start, overwrite)
    return page, selected
