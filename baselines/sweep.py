"""Training sweeps on Ray Tune: a grid or random search over CEM or PPO training configs x seeds.

Each trial trains one agent into its own run folder, ``<out>/runs/<config id>-seed<seed>/``, holding
what a training run holds (``config.json``, ``log.csv``, ``agent.npz`` + ``agent.json``; CEM also
``checkpoint.npz``), then plays the validation episodes (:class:`ValidationProtocol`: truths in the
``core`` box, episode seeds from the training range, never the evaluation seeds) and writes
``validation.json``. :func:`run_sweep` ranks the configs by the mean over seeds of the strict mean
Qloss / bound at the last probe and writes ``summary.json`` and ``summary.md``. A trial that fails is
reported in the summary with its error; the others go on.

Ray is imported only when a sweep runs (the ``ray`` extra). ``scripts/sweep.py`` is the command line.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from interferometer_gym.distributed import init_ray
from interferometer_gym.evaluation import (
    CORE_MARGIN,
    EVALUATION_SEED,
    curve_summary,
    draw_truths,
    jsonable,
    rollout_qloss,
    summarise_curves,
)
from interferometer_gym.families import family_spec
from interferometer_gym.files import AtomicFile, atomic_files, check_output, write_text

from .agents import Agent, variant_kwargs
from .cem import CEMConfig, check_training_seed, train_cem
from .ppo import PPOConfig, train_ppo

__all__ = [
    "AGENT_CONFIGS",
    "RANDOM_DISTRIBUTIONS",
    "SEARCHES",
    "TRIAL_KEYS",
    "CSVLog",
    "ValidationProtocol",
    "agent_config",
    "check_sweep",
    "rank_configs",
    "run_sweep",
    "summary_table",
    "train_run",
    "trial_configs",
    "validate_agent",
]

#: Training config class of each agent a sweep can train.
AGENT_CONFIGS = {"cem": CEMConfig, "ppo": PPOConfig}
#: Trial keys besides the config fields: the training budget in env steps (probes).
TRIAL_KEYS = ("budget",)
#: Config fields a trial may not set: they follow from the budget and the env's probes (as in scripts/train.py).
DERIVED_FIELDS = {"cem": ("iterations",), "ppo": ("total_timesteps", "n_steps")}
SEARCHES = ("grid", "random")
#: Distributions a random search draws from, besides a list of choices: ``{"uniform": [low, high]}`` etc.
RANDOM_DISTRIBUTIONS: dict[str, Callable[[np.random.Generator, float, float], Any]] = {
    "uniform": lambda rng, low, high: float(rng.uniform(low, high)),
    "loguniform": lambda rng, low, high: float(np.exp(rng.uniform(np.log(low), np.log(high)))),
    "randint": lambda rng, low, high: int(rng.integers(low, high + 1)),  # both ends included
}
#: The metric that ranks trials (lower is better): strict mean Qloss / bound at the last probe.
METRIC = "strict_mean_over_bound"


@dataclass(frozen=True)
class ValidationProtocol:
    """Validation episodes (the defaults of ``scripts/validate_agents.py``): ``n_truths`` truths uniform in the
    ``core`` box (generator ``truth_seed``), ``repetitions`` each, episode seeds from ``seed`` upwards, all
    below the evaluation seeds."""

    n_truths: int = 300
    repetitions: int = 10
    truth_seed: int = 123
    seed: int = 900_000

    def __post_init__(self) -> None:
        for name in ("n_truths", "repetitions"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"validation {name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.seed, int) or self.seed < 0 or \
                self.seed + self.n_truths * self.repetitions > EVALUATION_SEED:
            raise ValueError(f"validation episode seeds {self.seed} + {self.n_truths} x {self.repetitions} must stay "
                             f"below {EVALUATION_SEED} (the evaluation seeds)")


def agent_config(agent: str, params: Mapping[str, Any], n_probes: int) -> CEMConfig | PPOConfig:
    """The training config of one trial: ``params`` holds config fields and ``budget`` (env steps).

    CEM runs ``max(1, budget // (population x episodes x n_probes))`` iterations; PPO rolls out whole
    episodes (``n_steps = n_probes``) for ``budget`` steps with minibatches of a quarter of a rollout
    unless ``batch_size`` is given. ``ValueError`` names unknown or derived keys.
    """
    if agent not in AGENT_CONFIGS:
        raise ValueError(f"unknown agent {agent!r}; a sweep trains {sorted(AGENT_CONFIGS)}")
    cls = AGENT_CONFIGS[agent]
    names = {f.name for f in fields(cls)}
    allowed = (names - set(DERIVED_FIELDS[agent])) | set(TRIAL_KEYS)
    unknown = set(params) - allowed
    if unknown:
        raise ValueError(f"unknown {agent} trial key(s) {sorted(unknown)}; valid: {sorted(allowed)} "
                         f"({', '.join(DERIVED_FIELDS[agent])} follow from the budget)")
    budget = params.get("budget", 2_000_000 if agent == "cem" else 200_000)
    if not isinstance(budget, (int, np.integer)) or budget < 1:
        raise ValueError(f"budget must be an integer >= 1 (env steps), got {budget!r}")
    values = {k: v for k, v in params.items() if k in names}
    if agent == "cem":
        config = CEMConfig(**values)
        config.iterations = max(1, int(budget) // (config.population * config.episodes * n_probes))
        config.validate()
        return config
    config = PPOConfig(**values, n_steps=n_probes, total_timesteps=int(budget))
    if "batch_size" not in params:
        config.batch_size = config.num_envs * n_probes // 4
    return config


def trial_configs(space: Mapping[str, Any], search: str = "grid", num_samples: int = 1,
                  sample_seed: int = 0) -> list[dict[str, Any]]:
    """The configs a sweep trains (each with every seed).

    ``grid``: every combination of the value lists in ``space``, in order. ``random``: ``num_samples``
    draws from ``numpy.random.default_rng(sample_seed)``, each key from its list of choices or from a
    distribution ``{"uniform" | "loguniform" | "randint": [low, high]}`` (:data:`RANDOM_DISTRIBUTIONS`).
    """
    if search not in SEARCHES:
        raise ValueError(f"unknown search {search!r}; valid: {list(SEARCHES)}")
    if not isinstance(space, Mapping) or not space:
        raise ValueError(f"the search space must be a non-empty mapping of key -> values, got {space!r}")
    for key, values in space.items():
        if isinstance(values, list):
            if not values:
                raise ValueError(f"search space key {key!r} has an empty list of values")
        elif search == "grid" or not _is_distribution(values):
            need = "a list of values" if search == "grid" else \
                f"a list of values or one of {sorted(RANDOM_DISTRIBUTIONS)}: [low, high]"
            raise ValueError(f"search space key {key!r} must be {need}, got {values!r}")
    if search == "grid":
        return [dict(zip(space, combo, strict=True)) for combo in itertools.product(*space.values())]
    if not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"num_samples must be an integer >= 1, got {num_samples!r}")
    rng = np.random.default_rng(sample_seed)
    return [{key: _draw(rng, values) for key, values in space.items()} for _ in range(num_samples)]


def _is_distribution(values: Any) -> bool:
    return isinstance(values, Mapping) and len(values) == 1 and next(iter(values)) in RANDOM_DISTRIBUTIONS and \
        isinstance(next(iter(values.values())), list) and len(next(iter(values.values()))) == 2


def _draw(rng: np.random.Generator, values: Any) -> Any:
    if isinstance(values, list):
        return values[int(rng.integers(len(values)))]
    (name, (low, high)), = values.items()
    return RANDOM_DISTRIBUTIONS[name](rng, low, high)


class CSVLog:
    """``log.csv``: one row per training iteration (CEM generation or PPO rollout), written atomically.

    The rows go to a temporary file beside ``path`` (``.log.csv.<random>.tmp``, an
    ``interferometer_gym.files.AtomicFile``), flushed row by row so that it can be followed while training
    runs; :meth:`close` moves it onto ``path`` (``close(commit=False)``, after a failed run, removes it and
    leaves ``path`` as it was). ``path`` is checked at once: an existing file only with ``overwrite``. As a
    context manager: closed on leaving, committed unless the block raised.
    """

    def __init__(self, path: Path, overwrite: bool = False):
        self.file = AtomicFile(path, overwrite, "w", newline="")
        self.writer: csv.DictWriter | None = None

    def __call__(self, row: dict[str, Any]) -> None:
        if self.writer is None:
            self.writer = csv.DictWriter(self.file, fieldnames=list(row))
            self.writer.writeheader()
        self.writer.writerow(row)
        self.file.flush()

    def close(self, commit: bool = True) -> None:
        """Move the log into place (``commit``) or remove it; a second call does nothing."""
        if self.file.done:
            return
        if commit:
            self.file.commit()
        else:
            self.file.discard()

    def __enter__(self) -> CSVLog:
        return self

    def __exit__(self, kind: Any, *rest: Any) -> None:
        self.close(commit=kind is None)


#: The files of a run folder written by :func:`train_run` (``validation.json`` is the sweep trial's).
RUN_FILES = ("config.json", "log.csv", "checkpoint.npz", "checkpoint.json", "agent.npz", "agent.json")


def train_run(out: Path, agent: str, env_id: str, env_kwargs: dict[str, Any], config: CEMConfig | PPOConfig,
              seed: int, overwrite: bool = False, extra: dict[str, Any] | None = None) -> Agent:
    """Train ``agent`` with ``config`` into the run folder ``out``: ``config.json`` first, ``log.csv`` as it
    trains (moved into place when training ends), CEM's ``checkpoint.npz`` + ``.json`` after every
    generation, and ``agent.npz`` + ``agent.json`` at the end.

    Every file is written atomically (``interferometer_gym.files``). ``extra`` entries are added to
    ``config.json``. Refuses a folder holding any of :data:`RUN_FILES` unless ``overwrite``, before
    training. A run that fails leaves no ``log.csv`` of its own (an old one is kept) and no agent.
    """
    seed = check_training_seed(seed)
    out = Path(out)
    for name in RUN_FILES:  # before anything is written or trained
        check_output(out / name, overwrite, create_parent=True)
    write_text(out / "config.json", json.dumps(jsonable(
        {"agent": agent, "env": env_id, "seed": seed, "env_kwargs": env_kwargs, "agent_config": asdict(config),
         **(extra or {})}), indent=2) + "\n", overwrite, create_parent=True)
    with CSVLog(out / "log.csv", overwrite) as log:  # in place if training succeeds, removed if it fails
        if agent == "cem":
            trained = train_cem(env_id, env_kwargs, config, seed=seed, callback=log,
                                checkpoint=lambda current: current.save(out / "checkpoint.npz", overwrite=True))
        else:
            trained = train_ppo(env_id, env_kwargs, config, seed=seed, callback=log)
    trained.save(out / "agent.npz", overwrite=overwrite)
    return trained


def validate_agent(agent: Agent, protocol: ValidationProtocol) -> dict[str, Any]:
    """The agent's curves on the validation episodes, on the variant it was trained for (a JSON-ready dict)."""
    meta = agent.metadata
    family = family_spec(meta["family"]).at(meta["phase_range"])
    truths = draw_truths(family, protocol.n_truths, seed=protocol.truth_seed, margin=CORE_MARGIN)
    n_probes = int(meta["n_probes"])
    qloss = rollout_qloss(agent, meta["env_id"], variant_kwargs(meta), truths, protocol.repetitions, protocol.seed,
                          n_probes=n_probes)
    curves = summarise_curves(qloss, family.bound)
    return jsonable({
        "env": meta["env_id"], "variant": variant_kwargs(meta), "agent": meta.get("agent"),
        "validation": asdict(protocol), "n_probes": n_probes, "bound": family.bound,
        "score": {"metric": METRIC, "n": n_probes, "value": float(curves[METRIC][-1])},
        "summary": curve_summary(curves),
        "curves": curves,
    })


def _trial(params: dict[str, Any], agent: str, env_id: str, env_kwargs: dict[str, Any], runs: Path,
           validation: ValidationProtocol, overwrite: bool) -> None:
    """One Tune trial: train into its run folder, validate, report the score."""
    from ray import tune

    trial, seed = params["trial"], params["seed"]
    config = agent_config(agent, trial["config"], env_kwargs["n_probes"])
    run = runs / f"{trial['config_id']}-seed{seed}"
    check_output(run / "validation.json", overwrite, create_parent=True)  # before training, not after it
    trained = train_run(run, agent, env_id, env_kwargs, config, seed, overwrite=overwrite, extra={"sweep": trial})
    result = validate_agent(trained, validation)
    write_text(run / "validation.json", json.dumps(result, indent=1) + "\n", overwrite)
    tune.report({"score": result["score"]["value"], "run": str(run)})


def check_sweep(agent: str, env_id: str, configs: Sequence[Mapping[str, Any]], seeds: Sequence[int],
                out: str | Path, env_kwargs: dict[str, Any], overwrite: bool = False) -> list[int]:
    """Refuse a sweep :func:`run_sweep` could not finish, before Ray starts: returns the seeds, checked.

    Every config's keys and values (:func:`agent_config`), distinct training seeds, the env and its kwargs
    (one env is made), and the summary files (:func:`~interferometer_gym.files.check_output`).
    """
    if not configs:
        raise ValueError("a sweep needs at least one config")
    seeds = [check_training_seed(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"a sweep needs distinct training seeds, got {seeds!r}")
    for config in configs:  # bad keys fail here, before any trial starts
        agent_config(agent, config, env_kwargs.get("n_probes", 100))
    gym.make(env_id, **env_kwargs).close()  # an unknown update or device fails here, not in every trial
    for name in ("summary.json", "summary.md"):  # before any trial, not after them
        check_output(Path(out) / name, overwrite, create_parent=True)
    return seeds


def run_sweep(
    agent: str,
    env_id: str,
    configs: Sequence[Mapping[str, Any]],
    seeds: Sequence[int],
    out: str | Path,
    env_kwargs: dict[str, Any] | None = None,
    validation: ValidationProtocol | None = None,
    cpus_per_trial: float = 1.0,
    overwrite: bool = False,
) -> list[dict[str, Any]]:
    """Train every config (:func:`trial_configs`) with every seed as Ray Tune trials, validate, rank.

    ``env_kwargs`` must hold ``n_probes`` (default 100) and the variant (``update``, ``device``, ...).
    Writes ``<out>/runs/c<i>-seed<s>/`` per trial, Tune's own records in ``<out>/tune/``, and
    ``<out>/summary.json`` + ``<out>/summary.md``; returns :func:`rank_configs`'s rows. Failed trials
    are listed with their error; the sweep itself fails only when it cannot start.
    """
    env_kwargs = {"n_probes": 100, **(env_kwargs or {})}
    validation = validation or ValidationProtocol()
    configs = [dict(c) for c in configs]
    seeds = check_sweep(agent, env_id, configs, seeds, out, env_kwargs, overwrite)
    out = Path(out).resolve()
    if overwrite and (out / "tune").exists():
        import shutil

        shutil.rmtree(out / "tune")  # Tune refuses to start an experiment over an old one

    init_ray()
    import ray
    from ray import tune

    cluster_cpus = ray.cluster_resources().get("CPU", 0)
    if cpus_per_trial > cluster_cpus:  # Tune would wait for a free slot forever
        raise ValueError(f"cpus_per_trial (--cpus-per-trial) is {cpus_per_trial:g}, more than the cluster's "
                         f"{cluster_cpus:g} CPUs: no trial could start")

    trainable = tune.with_resources(
        tune.with_parameters(_trial, agent=agent, env_id=env_id, env_kwargs=env_kwargs, runs=out / "runs",
                             validation=validation, overwrite=overwrite),
        {"cpu": cpus_per_trial})
    ids = [f"c{i}" for i in range(len(configs))]
    tuner = tune.Tuner(
        trainable,
        param_space={"trial": tune.grid_search([{"config_id": i, "config": c}
                                                for i, c in zip(ids, configs, strict=True)]),
                     "seed": tune.grid_search(seeds)},
        tune_config=tune.TuneConfig(metric="score", mode="min", reuse_actors=True),
        run_config=tune.RunConfig(name="tune", storage_path=str(out), verbose=0,
                                  failure_config=tune.FailureConfig(max_failures=0)),
    )
    trials = []
    for result in tuner.fit():
        trials.append({"config_id": result.config["trial"]["config_id"], "seed": result.config["seed"],
                       "score": None if result.error else result.metrics.get("score"),
                       "error": None if result.error is None else _error_line(result.error)})
    trials.sort(key=lambda t: (ids.index(t["config_id"]), seeds.index(t["seed"])))
    rows = rank_configs(dict(zip(ids, configs, strict=True)), trials)
    summary = json.dumps(jsonable(
        {"agent": agent, "env": env_id, "env_kwargs": env_kwargs, "seeds": seeds, "validation": asdict(validation),
         "metric": f"{METRIC} at N = {env_kwargs['n_probes']}", "ranking": rows, "trials": trials}), indent=1) + "\n"
    # the table, then the JSON (the sweep's record of completion), both or neither
    with atomic_files([out / "summary.md", out / "summary.json"], overwrite, "w", create_parent=True) as (md, js):
        md.write(summary_table(rows, env_kwargs["n_probes"]) + "\n")
        js.write(summary)
    return rows


def _error_line(error: BaseException) -> str:
    """The root cause of a trial's error in one line (Tune wraps the trial's exception)."""
    cause = getattr(error, "cause", None) or error.__cause__ or error
    text = f"{type(cause).__name__}: {cause}".strip().splitlines()
    return text[0] if text else type(cause).__name__


def rank_configs(configs: Mapping[str, Mapping[str, Any]], trials: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per config, best (lowest mean score over its finished seeds) first; configs with no finished
    trial last. ``spread`` is the sample standard deviation over seeds (NaN with one seed)."""
    rows = []
    for config_id, config in configs.items():
        mine = [t for t in trials if t["config_id"] == config_id]
        scores = [float(t["score"]) for t in mine if t["error"] is None and t["score"] is not None]
        rows.append({
            "config_id": config_id, "config": dict(config),
            "mean": float(np.mean(scores)) if scores else math.nan,
            "spread": float(np.std(scores, ddof=1)) if len(scores) > 1 else math.nan,
            "scores": {str(t["seed"]): t["score"] for t in mine},
            "failed": {str(t["seed"]): t["error"] for t in mine if t["error"] is not None},
        })
    rows.sort(key=lambda r: (math.isnan(r["mean"]), r["mean"]))
    for rank, row in enumerate(rows, 1):
        row["rank"] = rank
    return rows


def summary_table(rows: Sequence[Mapping[str, Any]], n_probes: int) -> str:
    """The ranking as a Markdown table: mean and spread over seeds of strict mean Qloss / bound at N = n_probes."""
    header = (f"| rank | config | strict mean / bound at N = {n_probes}: mean over seeds | spread (std) | per seed "
              "| failed |")
    lines = [header, "| ---: | --- | ---: | ---: | --- | --- |"]
    for row in rows:
        config = ", ".join(f"{k}={v}" for k, v in row["config"].items())
        per_seed = ", ".join(f"{seed}: {'-' if s is None else f'{s:.3f}'}" for seed, s in row["scores"].items())
        failed = "; ".join(f"seed {seed}: {error}" for seed, error in row["failed"].items()) or "-"
        lines.append(f"| {row['rank']} | {row['config_id']}: {config} | {row['mean']:.3f} | {row['spread']:.3f} "
                     f"| {per_seed} | {failed} |")
    return "\n".join(lines)
