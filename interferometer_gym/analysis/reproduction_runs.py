"""The runs of the paper reproduction: their scales, what a figure is made of, the shipped runs and
:class:`Reproduction`, which evaluates each run once (rollouts by ``rollout_qloss`` on the shipped protocol
truths, metrics by ``summarise_curves``, standard errors over truths by ``se_over_truths``).
:mod:`.reproduction` checks the paper's claims on them and writes the page.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..calibration import collect, regular_grid
from ..devices import IdealDevice
from ..distributed import check_backend
from ..envs.config import EnvConfig
from ..evaluation import describe_variant, protocol_truths, rollout_qloss, se_over_truths, summarise_curves
from ..families import family_spec
from ..learned import NNPosterior
from ..learned.builders import SHIPPED_SETS
from ..learned.table import grid_points_in_box
from ..physics import FourArmInterferometer
from .cli import AgentFactory

__all__ = ["RUNS", "SCALES", "AgentSpec", "Claim", "Curve", "Figure", "Reproduction", "Run", "Scale", "grid_run"]


# -- scale of a run -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Scale:
    """How big a run is: truths, repetitions, probes, and the calibration grids of Figs. 6c / Supp. 1."""

    name: str
    n_truths: int
    repetitions: int  # episodes per truth
    n_probes: int
    grid_points: tuple[int, ...]  # N_phi per axis of the FourArm NN grids (Fig. 6c, Supp. 1a)
    grid_repetitions: tuple[int, ...]  # r per grid point (Supp. 1b)
    reference_repetitions: int  # r of the grids of Fig. 6c and Supp. 1a
    nn_epochs: int | None  # None: the NN's default training (the paper's 60 epochs)
    batch_size: int = 500


SCALES = {
    "full": Scale("full", n_truths=100, repetitions=30, n_probes=100, grid_points=(10, 15, 20),
                  grid_repetitions=(10, 100, 1000), reference_repetitions=1000, nn_epochs=None),
    "quick": Scale("quick", n_truths=3, repetitions=2, n_probes=12, grid_points=(4, 6),
                   grid_repetitions=(10, 100), reference_repetitions=100, nn_epochs=2, batch_size=64),
}


# -- what a figure is made of ---------------------------------------------------------------------
@dataclass(frozen=True)
class Run:
    """One evaluation: an env variant, an agent, a truth set. ``key`` names it (runs are shared by figures)."""

    key: str
    env_id: str
    env_kwargs: Callable[[Reproduction], dict[str, Any]]
    agent: AgentSpec
    protocol: str
    phase_range: str | None = None
    description: str = ""


@dataclass(frozen=True)
class Curve:
    """A line on a figure: a run and the statistic shown (``paper_metric`` = median over repetitions)."""

    label: str
    run: Run
    statistic: str = "paper_metric"


@dataclass
class Claim:
    """A claim of the paper, our measurement, and whether they agree."""

    figure: str
    paper: str
    measured: str
    verdict: str  # "agrees", "differs" or "inconclusive" (within two standard errors)
    test: str  # what was compared
    note: str = ""  # why they may differ (shown when they do)


@dataclass
class Figure:
    """A panel of the paper: its curves, what it shows, and how its claims are checked."""

    name: str
    title: str
    paper_caption: str
    curves: list[Curve]
    claims: Callable[[Reproduction, Figure], list[Claim]]
    notes: str = ""
    results: list[Claim] = field(default_factory=list)


# -- agents ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AgentSpec:
    """An agent by name (``zero``, ``random``, or a shipped one like ``cem``) and the variant it was trained for."""

    name: str
    variant: dict[str, Any] = field(default_factory=dict)


ZERO, RANDOM = AgentSpec("zero"), AgentSpec("random")


def shipped_agent(name: str, **variant: Any) -> AgentSpec:
    """The shipped pretrained agent ``name`` for the env variant ``variant``."""
    return AgentSpec(name, variant)


def fixed(**kwargs: Any) -> Callable[[Reproduction], dict[str, Any]]:
    return lambda repro: dict(kwargs)


# -- the run ---------------------------------------------------------------------------------------
class Reproduction:
    """Runs the figures, caching each evaluation so figures that share a run compute it once.

    ``agent_factory(name, env_id, variant, env_kwargs, seed)`` makes each run's agent (the signature of
    ``baselines.registry.resolve_agent``); simple agents get the evaluation seed. ``backend="ray"`` runs the
    rollouts on Ray (:func:`~interferometer_gym.evaluation.rollout_info`): the same numbers for agents without a
    random generator of their own; random feedback draws differently per task, so keep ``"local"`` to reproduce
    the committed page.
    """

    def __init__(self, scale: Scale, seed: int, agent_factory: AgentFactory, progress: bool = True,
                 backend: str = "local", num_workers: int | None = None):
        check_backend(backend, num_workers)
        self.backend, self.num_workers = backend, num_workers
        self.scale = scale
        self.agent_factory = agent_factory
        self.seed = seed
        self.progress = progress
        self.metrics: dict[str, dict[str, np.ndarray]] = {}
        self.errors: dict[str, dict[str, np.ndarray]] = {}  # se_over_truths of each metric
        self.run_times: dict[str, float] = {}
        self.bounds: dict[str, float] = {}
        self.cache: dict[Any, Any] = {}  # calibration grids and trained posteriors built on the fly

    def evaluate(self, run: Run) -> dict[str, np.ndarray]:
        """Per-N metrics of a run (``summarise_curves``), computed once."""
        if run.key not in self.metrics:
            start = time.perf_counter()
            env_kwargs = run.env_kwargs(self)
            bound = describe_variant(run.env_id, env_kwargs)["bound"]
            truths = protocol_truths(run.env_id, run.protocol, run.phase_range)[: self.scale.n_truths]
            agent = self.agent_factory(run.agent.name, run.env_id, run.agent.variant, env_kwargs, self.seed)
            qloss = rollout_qloss(agent, run.env_id, env_kwargs, truths, self.scale.repetitions, self.seed,
                                  n_probes=self.scale.n_probes, batch_size=self.scale.batch_size,
                                  backend=self.backend, num_workers=self.num_workers)
            self.metrics[run.key] = summarise_curves(qloss, bound)
            # Each truth's own metrics: their spread over truths gives the standard error of the average.
            per_truth = [summarise_curves(qloss[i:i + 1], bound) for i in range(qloss.shape[0])]
            self.errors[run.key] = {key: se_over_truths(np.stack([m[key] for m in per_truth]))
                                    for key in self.metrics[run.key] if key != "n"}
            self.bounds[run.key] = bound
            self.run_times[run.key] = time.perf_counter() - start
            if self.progress:
                print(f"  {run.key}: {self.run_times[run.key]:.1f} s", flush=True)
        return self.metrics[run.key]

    def value(self, run: Run, statistic: str, n: int) -> float:
        """A metric of a run at ``n`` probes (clamped to the run's last probe in quick runs)."""
        curve = self.evaluate(run)[statistic]
        return float(curve[min(n, len(curve)) - 1])

    def error(self, run: Run, statistic: str, n: int) -> float:
        """Standard error over truths of :meth:`value` (:func:`~interferometer_gym.evaluation.se_over_truths`)."""
        self.evaluate(run)
        curve = self.errors[run.key][statistic]
        return float(curve[min(n, len(curve)) - 1])

    @property
    def last_n(self) -> int:
        return self.scale.n_probes

    def learned_kwargs(self, points: int, repetitions: int) -> dict[str, Any]:
        """FourArm env kwargs with an NN posterior trained here on an ideal grid (built once per run).

        The grid is ``points`` per axis over ``[-pi, pi)^3``, ``repetitions`` outcomes per point, drawn
        with ``np.random.default_rng([seed, points, repetitions])``; the network is trained with ``seed``.
        """
        key = ("nn", points, repetitions)
        if key not in self.cache:
            settings = regular_grid(points, -np.pi, np.pi, 3, endpoint=False)
            rng = np.random.default_rng([self.seed, points, repetitions])
            data = collect(IdealDevice(FourArmInterferometer()), settings, repetitions, rng, progress=False,
                           metadata={"seed": [self.seed, points, repetitions]})
            epochs = {} if self.scale.nn_epochs is None else {"epochs": self.scale.nn_epochs}
            self.cache[key] = NNPosterior.train(data, seed=self.seed, progress=False, **epochs)
        return {"update": "learned", "update_options": {"posterior": self.cache[key]}}


# -- what the shipped data are (descriptions are built from them, not typed) --------------------
SHIPPED = {s.name: s for s in SHIPPED_SETS}
#: Default particle count of the likelihood update (the env kwarg ``n_particles``).
DEFAULT_PARTICLES = EnvConfig.defaults("FourArm")["n_particles"]


def pi_text(x: float) -> str:
    """``x`` as a multiple of pi, e.g. ``-pi``, ``0``, ``2 pi``."""
    k = x / np.pi
    return "0" if k == 0 else {1: "pi", -1: "-pi"}.get(int(k), f"{k:g} pi") if float(k).is_integer() else f"{x:.3g}"


def grid_text(name: str) -> str:
    """``N_phi = 20 per axis over [-pi, pi)^3, r = 1000`` for the shipped set ``name``."""
    s = SHIPPED[name]
    k = s.grid.n_phases
    power = "" if k == 1 else f"^{k}"
    interval = f"[{pi_text(s.low)}, {pi_text(s.high)}{')' if s.periodic else ']'}{power}"
    return f"N_phi = {s.points_per_axis}{'' if k == 1 else ' per axis'} over {interval}, r = {s.repetitions}"


def in_box(name: str) -> int:
    """How many points of the shipped grid ``name`` lie in the FourArm estimation box (the NN update's particles)."""
    family = family_spec("FourArm").at()
    return len(grid_points_in_box(SHIPPED[name].grid, family.low, family.high))


LIKELIHOOD = f"exact likelihood ({DEFAULT_PARTICLES} particles, Liu-West)"


# -- the runs ------------------------------------------------------------------------------------
def mz_run(key: str, update: str, agent: Callable, phase_range: str, protocol: str, description: str) -> Run:
    return Run(key, "MZ-v0", fixed(phase_range=phase_range, update=update), agent, protocol, phase_range, description)


def fourarm_run(key: str, env_kwargs: Callable[[Reproduction], dict[str, Any]], agent: Callable,
                description: str, protocol: str = "core") -> Run:
    """FourArm runs use the ``core`` truths, uniform in [0.3, pi - 0.3]^3 (the paper's (0, pi]^3 is ``paper``)."""
    return Run(key, "FourArm-v0", env_kwargs, agent, protocol, None, description)


#: The shipped CEM agent trained on the imperfect chip with its NN update (the paper trained on the device's grid).
CHIP_AGENT = shipped_agent("cem", update="learned", device="imperfect")

RUNS = {
    run.key: run
    for run in [
        mz_run("mz-half-likelihood-zero", "likelihood", ZERO, "half", "paper",
               f"MZ-v0 on [0, pi], {LIKELIHOOD}, c = 0"),
        mz_run("mz-half-learned-zero", "learned", ZERO, "half", "paper",
               f"MZ-v0 on [0, pi], NN posterior from the shipped grid ({grid_text('mz-half-ideal')}), c = 0"),
        mz_run("mz-half-frequency-zero", "frequency", ZERO, "half", "paper",
               "MZ-v0 on [0, pi], raw frequencies of the same grid (the paper's 'approx'), c = 0"),
        mz_run("mz-full-likelihood-zero", "likelihood", ZERO, "full", "core",
               "MZ-v0 on [0, 2 pi), exact likelihood, no feedback (c = 0)"),
        mz_run("mz-full-likelihood-random", "likelihood", RANDOM, "full", "core",
               "MZ-v0 on [0, 2 pi), exact likelihood, random feedback"),
        mz_run("mz-full-likelihood-cem", "likelihood", shipped_agent("cem", phase_range="full"), "full", "core",
               "MZ-v0 on [0, 2 pi), exact likelihood, shipped CEM agent (beyond the paper's panel)"),
        mz_run("mz-full-learned-zero", "learned", ZERO, "full", "core",
               f"MZ-v0 on [0, 2 pi), NN posterior from the shipped grid ({grid_text('mz-full-ideal')}), no feedback"),
        mz_run("mz-full-learned-random", "learned", RANDOM, "full", "core",
               "MZ-v0 on [0, 2 pi), NN posterior, random feedback"),
        fourarm_run("fa-likelihood-cem", fixed(), shipped_agent("cem"),
                    f"FourArm-v0, {LIKELIHOOD}, shipped CEM agent"),
        fourarm_run("fa-likelihood-random", fixed(), RANDOM,
                    f"FourArm-v0, {LIKELIHOOD}, random feedback"),
        fourarm_run("fa-learned-cem", fixed(update="learned"), shipped_agent("cem", update="learned"),
                    f"FourArm-v0, NN posterior from the shipped ideal grid ({grid_text('fourarm-ideal')}; its "
                    f"{in_box('fourarm-ideal')} points in the box are the particles), shipped CEM agent trained on it"),
        fourarm_run("fa-learned-random", fixed(update="learned"), RANDOM,
                    "FourArm-v0, NN posterior from the shipped ideal grid, random feedback"),
        fourarm_run("fa-learned-random-paper-truths", fixed(update="learned"), RANDOM,
                    "FourArm-v0, NN posterior from the shipped ideal grid, random feedback, truths uniform in "
                    "(0, pi]^3 (the paper's range, the `paper` protocol)", protocol="paper"),
        fourarm_run("chip-learned-cem", fixed(update="learned", device="imperfect"), CHIP_AGENT,
                    "FourArm-v0 on the imperfect chip, NN posterior from the chip's shipped grid, "
                    "the shipped CEM agent "
                    "trained on that NN update and the chip"),
        fourarm_run("chip-learned-random", fixed(update="learned", device="imperfect"), RANDOM,
                    "FourArm-v0 on the imperfect chip, NN posterior from the chip's grid, random feedback"),
        fourarm_run("chip-frequency-cem", fixed(update="frequency", device="imperfect"), CHIP_AGENT,
                    "FourArm-v0 on the imperfect chip, raw frequencies of the chip's grid ('approx'), the same CEM "
                    "agent as the NN + RL run"),
        fourarm_run("chip-device-cem", fixed(update="device", device="imperfect"), shipped_agent("cem"),
                    f"FourArm-v0 on the imperfect chip, the chip's own likelihood (an oracle: infinite calibration; "
                    f"{DEFAULT_PARTICLES} particles, Liu-West), the shipped CEM agent of the likelihood update"),
        fourarm_run("chip-likelihood-cem", fixed(device="imperfect"), shipped_agent("cem"),
                    "FourArm-v0 on the imperfect chip, the ideal model's likelihood (mismatched), "
                    "the shipped CEM agent "
                    "of the likelihood update"),
    ]
}


#: The shipped ideal FourArm grid (N_phi per axis, r): its NN posterior is reused rather than retrained.
SHIPPED_FOURARM = (SHIPPED["fourarm-ideal"].points_per_axis, SHIPPED["fourarm-ideal"].repetitions)


def grid_run(points: int, repetitions: int) -> Run:
    """FourArm, NN posterior trained on an ideal grid of ``points`` per axis and ``repetitions`` per point,
    random feedback.

    The shipped grid's run is :data:`RUNS` ``"fa-learned-random"`` (the same recipe, trained once for the package).
    """
    if (points, repetitions) == SHIPPED_FOURARM:
        return RUNS["fa-learned-random"]
    return fourarm_run(
        f"fa-grid{points}-r{repetitions}-random",
        lambda repro: repro.learned_kwargs(points, repetitions),
        RANDOM,
        f"FourArm-v0, NN posterior trained here on an ideal grid of N_phi = {points} points per axis over "
        f"[-pi, pi)^3, r = {repetitions}, random feedback",
    )
