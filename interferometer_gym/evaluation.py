"""The evaluation protocol: shipped truths, batched rollouts, metrics and the results JSON.

Protocols (``docs/design.md`` §7, documented in ``docs/protocol.md``):

- ``core``: 100 truths, 30 repetitions each, N = 100 probes. FourArm truths uniform in
  ``[0.3, pi - 0.3]^3``; MZ truths uniform in ``[0.3, pi - 0.3]`` (``phase_range="half"``) or
  ``[0.3, 2 pi - 0.3]`` (``phase_range="full"``).
- ``paper``: the same sizes with truths uniform in ``(0, pi]^3`` (MZ half: ``(0, pi]``; MZ full keeps the
  paper's Fig. 2c range ``[0.3, 2 pi - 0.3]``).

The truths are drawn once from :data:`TRUTHS_SEED` by :func:`generate_truths` and shipped in
``interferometer_gym/data/truths/truths.json`` (written by ``scripts/make_truths.py``). Evaluation
episodes are seeded from :data:`EVALUATION_SEED` upwards (episode ``e`` gets ``seed + e``); training
code uses seeds below it, so evaluation never replays a training episode. The truth ranges, the
margin and the seed boundary live in the family table, :mod:`interferometer_gym.families`.

Any env, ``Interferometer-v0`` with a user model included, is evaluated with truths passed
explicitly (``evaluate(..., truths=...)``, e.g. from :func:`draw_truths`, uniform in the box less
:data:`CORE_MARGIN`).

Library code: ``interferometer_gym`` never imports ``baselines``; an agent is any :class:`Policy`, an object
with ``predict(obs, state=None, episode_start=None, deterministic=True) -> (actions, state)``, an optional
``metadata`` dict (``env_id``, ``update``, ``device``, ``phase_range``: an agent made for another env is
refused, :func:`check_agent_variant`; ``observation``, ``action``: the modes its episodes run in,
:func:`agent_env_kwargs`) and an optional ``bind(env)``
method, which the rollouts call with each vector env they create (belief-aware agents read
``env.belief`` through it).
"""

from __future__ import annotations

import inspect
import json
import math
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import jsonschema
import numpy as np
from gymnasium.envs.registration import load_env_creator

from . import __version__
from .distributed import check_backend
from .families import CORE_MARGIN, EVALUATION_SEED, FAMILY_SPECS, Family, bare_env_id, family_of_env, unversioned_id
from .files import check_output, write_text
from .loading import read_json
from .validation import (
    check_array,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_mapping,
    check_non_negative_int,
    check_positive_int,
    check_seed,
)

__all__ = [
    "ACTING_MODES",
    "CORE_MARGIN",
    "EVALUATION_SEED",
    "OUTLIER_FACTOR",
    "PROTOCOLS",
    "RESULTS_SCHEMA",
    "REWARD_KEY",
    "SCHEMA_VERSION",
    "SUMMARY_PROBES",
    "TRUTHS_SEED",
    "TRUTH_SETS",
    "VARIANT_FIELDS",
    "Policy",
    "TruthSet",
    "agent_env_kwargs",
    "check_agent_variant",
    "check_interferometer_env",
    "check_policy",
    "describe_variant",
    "draw_truths",
    "evaluate",
    "generate_truths",
    "jsonable",
    "load_results",
    "policy_actions",
    "protocol_truths",
    "results_to_json",
    "rollout_info",
    "rollout_qloss",
    "save_results",
    "se_over_truths",
    "se_repetitions_truths_fixed",
    "summarise_curves",
    "truth_set_key",
    "truths_path",
    "validate_results",
]

@runtime_checkable
class Policy(Protocol):
    """What the evaluator accepts: an object with a stable-baselines3-style ``predict``.

    ``baselines`` agents, SB3 models (``PPO``, ...) and their policies all qualify. ``observation`` is a
    batch ``(n, obs_dim)``; the returned actions have shape ``(n, k)`` in the action space ``[-1, 1]^k``.
    """

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]: ...


def policy_actions(agent: Any, obs: np.ndarray, state: Any, episode_start: np.ndarray) -> tuple[Any, Any]:
    """``agent.predict(obs, state=state, episode_start=episode_start, deterministic=True)``, checked to be the
    pair ``(actions, state)`` an SB3-style ``predict`` returns; else ``TypeError`` saying what came back.
    (The env checks the actions themselves: shape, range, real numbers.)"""
    result = agent.predict(obs, state=state, episode_start=episode_start, deterministic=True)
    if not (isinstance(result, tuple) and len(result) == 2):
        what = (f"an array of shape {np.shape(result)} (return (actions, None): the actions and the policy state)"
                if isinstance(result, np.ndarray) else
                f"a {len(result)}-tuple" if isinstance(result, tuple) else f"{result!r} ({type(result).__name__})")
        raise TypeError(f"{type(agent).__name__}.predict must return a pair (actions, state), as an SB3 policy's "
                        f"predict does; it returned {what}")
    actions, state = result
    if actions is None:
        raise TypeError(f"{type(agent).__name__}.predict returned (None, state); the actions must be an array of "
                        f"shape (n_envs, k)")
    return np.asarray(actions), state


def check_policy(agent: Any) -> None:
    """Raise ``TypeError`` unless ``agent`` is a :class:`Policy` (has a callable ``predict``)."""
    if not isinstance(agent, Policy) or not callable(agent.predict):
        raise TypeError(f"the agent must have an SB3-style method predict(observation, state=None, "
                        f"episode_start=None, deterministic=True) -> (actions, state); got {type(agent).__name__}")


#: Published seed of the shipped truths.
TRUTHS_SEED = 20_240_531
#: Protocol sizes: truths, repetitions per truth, probes per episode.
PROTOCOLS: dict[str, dict[str, int]] = {
    "core": {"n_truths": 100, "repetitions": 30, "n_probes": 100},
    "paper": {"n_truths": 100, "repetitions": 30, "n_probes": 100},
}
#: Probe counts at which the results summarise the curves.
SUMMARY_PROBES = (10, 30, 100)
#: A run is an outlier when its Qloss exceeds this many times the bound.
OUTLIER_FACTOR = 10.0
# Views of the family table kept for the scripts until they read it directly (interferometer_gym.families).

TRUTHS_FILE = "truths.json"
VARIANT_FIELDS = ("update", "device", "phase_range", "env_kwargs", "info")
METRICS = ("paper_metric", "strict_mean", "paper_metric_over_bound", "strict_mean_over_bound", "outlier_rate",
           "strict_mean_se", "strict_mean_over_bound_se")
#: Version of the results JSON layout; 2 added the standard errors of the strict mean.
SCHEMA_VERSION = 2


# -- truths ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TruthSet:
    """How one shipped truth set is drawn: ``n`` points uniform per axis in an interval.

    ``interval="[)"`` draws ``low + (high - low) u``; ``"(]"`` draws ``high - (high - low) u`` with
    ``u`` uniform in ``[0, 1)``, so the paper's box ``(0, pi]`` excludes 0 exactly. ``stream`` picks the
    generator ``np.random.default_rng([TRUTHS_SEED, stream])``, so each set is reproducible on its own.
    """

    env_id: str
    phase_range: str
    protocol: str
    low: float
    high: float
    interval: str
    stream: int
    n_truths: int = 100

    @property
    def n_phases(self) -> int:
        return family_of_env(self.env_id).at(self.phase_range).n_phases


def truth_set_key(env_id: str, protocol: str, phase_range: str | None = None) -> str:
    """Key of a truth set, ``"<env_id>/<phase_range>/<protocol>"``; ``None`` means the env's default range.

    Every version of a preset id shares its truths (``FourArm-v1``'s are ``FourArm-v0``'s). An env without shipped
    truths (``Interferometer-v0``, any other id) raises ``ValueError`` saying to pass truths.
    """
    shipped = sorted(env_id for spec in FAMILY_SPECS.values() for env_id in spec.env_ids)
    if not isinstance(env_id, str) or bare_env_id(env_id) not in shipped:
        raise ValueError(f"{env_id!r} has no shipped truth set (those exist for {shipped}); pass truths= explicitly, "
                         f"e.g. truths=draw_truths(env.unwrapped.variant.family, 100, seed=0) (uniform in the box "
                         f"less the core margin)")
    spec = family_of_env(env_id)
    check_choice("protocol", protocol, PROTOCOLS)
    return f"{spec.env_id}/{spec.at(phase_range).phase_range}/{protocol}"


def _truth_sets() -> dict[str, TruthSet]:
    """The core and paper truth sets of every family and phase range of the table."""
    sets = []
    for spec in FAMILY_SPECS.values():
        for name, box in spec.phase_ranges.items():
            core_stream, paper_stream = box.streams
            sets.append(TruthSet(spec.env_id, name, "core", box.low + CORE_MARGIN, box.high - CORE_MARGIN, "[)",
                                 core_stream))
            sets.append(TruthSet(spec.env_id, name, "paper", *box.paper_truths, paper_stream))
    return {truth_set_key(s.env_id, s.protocol, s.phase_range): s for s in sorted(sets, key=lambda s: s.stream)}


#: Every shipped truth set by key.
TRUTH_SETS: dict[str, TruthSet] = _truth_sets()


def generate_truths(key: str, seed: int = TRUTHS_SEED) -> np.ndarray:
    """Draw the truth set ``key`` (see :data:`TRUTH_SETS`) from ``seed``: shape ``(n_truths, k)``."""
    if key not in TRUTH_SETS:
        raise ValueError(f"unknown truth set {key!r}; valid: {sorted(TRUTH_SETS)}")
    spec = TRUTH_SETS[key]
    u = np.random.default_rng([seed, spec.stream]).random((spec.n_truths, spec.n_phases))
    width = spec.high - spec.low
    return spec.low + width * u if spec.interval == "[)" else spec.high - width * u


def truths_path() -> Path:
    """Path of the shipped truths file."""
    return Path(str(resources.files("interferometer_gym") / "data" / "truths" / TRUTHS_FILE))


@lru_cache(maxsize=1)
def _shipped_truths() -> dict[str, Any]:
    path = truths_path()
    if not path.exists():
        raise FileNotFoundError(f"shipped truths {path} are missing; run scripts/make_truths.py")
    return read_json(path, "truths")


def protocol_truths(env_id: str, protocol: str, phase_range: str | None = None) -> np.ndarray:
    """The shipped truths of a protocol, shape ``(100, k)`` (a fresh copy)."""
    key = truth_set_key(env_id, protocol, phase_range)
    data = _shipped_truths()
    if key not in data["sets"]:
        raise ValueError(f"truth set {key!r} is not in the shipped file {truths_path()}")
    return np.array(data["sets"][key]["truths"], dtype=float)


def draw_truths(family: Family, n_truths: int, seed: int, margin: float = CORE_MARGIN) -> np.ndarray:
    """``n_truths`` truths uniform in the family's box shrunk by ``margin`` on each side, shape ``(n_truths, k)``.

    The truths of any env (``env.unwrapped.variant.family``), a user model's included.
    """
    n_truths = check_positive_int("n_truths", n_truths)
    low, high = family.truth_box(margin, "margin")
    return low + (high - low) * np.random.default_rng(check_seed("seed", seed)).random((n_truths, family.n_phases))


# -- rollouts -------------------------------------------------------------------------------------
#: :func:`rollout_info`'s key for the step reward (the env's ``reward=`` mode), recorded beside info entries.
REWARD_KEY = "reward"


def _make_vector_env(env_id: str, num_envs: int, n_probes: int, env_kwargs: dict[str, Any]) -> gym.vector.VectorEnv:
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point",
                        n_probes=n_probes, **env_kwargs)


def rollout_qloss(
    agent: Policy,
    env_id: str,
    env_kwargs: dict[str, Any] | None,
    truths: np.ndarray,
    repetitions: int,
    seed: int,
    n_probes: int = 100,
    batch_size: int = 500,
    progress: bool = False,
    backend: str = "local",
    num_workers: int | None = None,
) -> np.ndarray:
    """Run ``repetitions`` episodes per truth with the agent;
    return Qloss of shape ``(n_truths, repetitions, n_probes)``.

    Episode ``e = truth_index * repetitions + repetition`` is seeded ``seed + e``, so the result does
    not depend on ``batch_size`` (the native vector env steps rows independently). ``qloss[..., t]``
    is ``info["qloss"]`` after probe ``t + 1``. :func:`rollout_info` records other ``info`` keys too.
    ``backend="ray"`` splits the episodes over ``num_workers`` Ray tasks with the same result (see
    :func:`rollout_info`).
    """
    return rollout_info(agent, env_id, env_kwargs, truths, repetitions, seed, n_probes=n_probes,
                        batch_size=batch_size, progress=progress, backend=backend, num_workers=num_workers)["qloss"]


def rollout_info(
    agent: Policy,
    env_id: str,
    env_kwargs: dict[str, Any] | None,
    truths: np.ndarray,
    repetitions: int,
    seed: int,
    n_probes: int = 100,
    batch_size: int = 500,
    progress: bool = False,
    keys: Sequence[str] = ("qloss",),
    backend: str = "local",
    num_workers: int | None = None,
) -> dict[str, np.ndarray]:
    """The episodes of :func:`rollout_qloss`, recording the step ``info`` entries named in ``keys``.

    Returns ``{key: array of shape (n_truths, repetitions, n_probes, *entry shape)}``, where index
    ``t`` holds ``info[key]`` after probe ``t + 1`` (e.g. ``"control"``, ``"outcome"``, ``"estimate"``);
    the key ``"reward"`` (:data:`REWARD_KEY`, not an info entry) records the step's reward instead.

    ``backend="ray"`` runs chunks of truths as ``num_workers`` Ray tasks (``None``: one per CPU of the
    cluster), each episode with its own seed, so the arrays are the local ones bit for bit
    (:func:`interferometer_gym.distributed.rollout_on_ray`); the agent must be picklable.
    """
    check_policy(agent)
    check_backend(backend, num_workers)
    check_interferometer_env(env_id)
    env_kwargs = agent_env_kwargs(agent, env_id, env_kwargs)  # the modes the agent acts in (ACTING_MODES)
    for reserved in ("n_probes", "render_mode"):
        if reserved in env_kwargs:
            raise ValueError(f"env_kwargs must not set {reserved!r}; the evaluator sets it (use n_probes=)")
    truths = check_array("truths", truths)
    if truths.ndim == 1:
        truths = truths[:, None]
    if truths.ndim != 2 or truths.shape[0] == 0:
        raise ValueError(f"truths must have shape (n_truths, k) with n_truths >= 1, got {truths.shape}")
    repetitions, n_probes, batch_size = (check_positive_int(name, value) for name, value in
                                         (("repetitions", repetitions), ("n_probes", n_probes),
                                          ("batch_size", batch_size)))
    seed = check_non_negative_int("seed", seed)
    check_bool("progress", progress)
    keys = tuple(keys)
    if not keys or not all(isinstance(key, str) for key in keys):
        raise ValueError(f"keys must be a non-empty sequence of info key names, got {keys!r}")
    if backend == "ray":
        from .distributed import rollout_on_ray

        return rollout_on_ray(rollout_info, agent, env_id, env_kwargs, truths, repetitions, seed, num_workers,
                              progress=progress, n_probes=n_probes, batch_size=batch_size, keys=keys)

    n_truths = truths.shape[0]
    n_episodes = n_truths * repetitions
    records: dict[str, np.ndarray] = {}  # allocated at the first step, when the entries' shapes are known
    envs: dict[int, gym.vector.VectorEnv] = {}  # one env per batch size (the last batch may be smaller)
    starts = range(0, n_episodes, batch_size)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_episodes * n_probes, unit="probe", unit_scale=True, desc=f"{env_id} rollouts")
    try:
        for start in starts:
            episodes = np.arange(start, min(start + batch_size, n_episodes))
            size = episodes.size
            if size not in envs:
                envs[size] = _make_vector_env(env_id, size, n_probes, env_kwargs)
            env = envs[size]
            if callable(getattr(agent, "bind", None)):  # belief-aware agents read the env they act in
                agent.bind(env)
            obs, _ = env.reset(seed=[int(seed + e) for e in episodes],
                               options={"true_phase": truths[episodes // repetitions]})
            state, episode_start = None, np.ones(size, dtype=bool)
            for t in range(n_probes):
                actions, state = policy_actions(agent, obs, state, episode_start)
                obs, rewards, terminated, _, info = env.step(actions)
                for key in keys:
                    if key != REWARD_KEY and key not in info:
                        raise ValueError(f"unknown info key {key!r}; the env's step info has {sorted(info)} "
                                         f"(and {REWARD_KEY!r}: the reward)")
                    value = np.asarray(rewards if key == REWARD_KEY else info[key])
                    if key not in records:
                        records[key] = np.empty((n_episodes, n_probes, *value.shape[1:]), dtype=value.dtype)
                    records[key][episodes, t] = value
                episode_start = np.zeros(size, dtype=bool)
                if bar is not None:
                    bar.update(size)
            if not np.all(terminated):
                raise RuntimeError("episodes did not terminate after n_probes probes")
    finally:
        for env in envs.values():
            env.close()
        if bar is not None:
            bar.close()
    return {key: value.reshape(n_truths, repetitions, *value.shape[1:]) for key, value in records.items()}


# -- metrics --------------------------------------------------------------------------------------
def summarise_curves(qloss: np.ndarray, bound: float) -> dict[str, np.ndarray]:
    """Per-N metrics of a Qloss array ``(n_truths, repetitions, n_probes)``; ``bound`` is ``Tr F_Q^-1``.

    Returns arrays of length ``n_probes`` (index ``t`` is N = t + 1): ``paper_metric`` (mean over truths
    of the median over repetitions), ``strict_mean`` (mean over all runs), both divided by the bound
    ``bound / N`` (``*_over_bound``), ``outlier_rate`` (fraction of runs with Qloss > 10 x bound / N), and
    ``strict_mean_se``, ``strict_mean_over_bound_se``: the standard error of the strict mean with the
    truths held fixed (they are a shipped set; the evaluation seed varies only the repetitions),
    ``sqrt(sum_i s_i^2 / R) / T`` with ``s_i^2`` the sample variance (ddof=1) over the ``R`` repetitions
    of truth ``i`` and ``T`` the number of truths.

    With one repetition (``R = 1``) the spread within a truth cannot be told apart from the spread
    over truths, so the SE is pooled over all runs, ``std(runs, ddof=1) / sqrt(T)``: conservative, as it
    also counts the truth-to-truth variance. With a single run in all (``T = R = 1``) the SE is
    undefined and is NaN; :func:`evaluate` refuses such a protocol, so results files never hold it.
    """
    qloss = np.asarray(qloss, dtype=float)
    if qloss.ndim != 3 or 0 in qloss.shape:
        raise ValueError(f"qloss must have shape (n_truths, repetitions, n_probes), all >= 1; got {qloss.shape}")
    if not np.all(np.isfinite(qloss)):
        raise ValueError("qloss contains NaN or infinite values")
    bound = check_float("bound", bound, low=0.0, low_open=True)
    n = np.arange(1, qloss.shape[2] + 1)
    bound_n = bound / n
    paper = np.median(qloss, axis=1).mean(axis=0)
    strict = qloss.mean(axis=(0, 1))
    strict_se = se_repetitions_truths_fixed(qloss)
    return {
        "n": n,
        "paper_metric": paper,
        "strict_mean": strict,
        "paper_metric_over_bound": paper / bound_n,
        "strict_mean_over_bound": strict / bound_n,
        "outlier_rate": (qloss > OUTLIER_FACTOR * bound_n).mean(axis=(0, 1)),
        "strict_mean_se": strict_se,
        "strict_mean_over_bound_se": strict_se / bound_n,
    }


def se_repetitions_truths_fixed(qloss: np.ndarray) -> np.ndarray:
    """Standard error of the strict mean ``qloss.mean(axis=(0, 1))`` per N with the truths held fixed.

    ``qloss`` has shape ``(n_truths, repetitions, n_probes)``. This is the leaderboard's "± SE" and the
    results files' ``strict_mean_se``: the truths are a shipped set and only the repetitions are random,
    so ``sqrt(sum_i s_i^2 / R) / T`` with ``s_i^2`` the sample variance over the ``R`` repetitions of truth
    ``i``; with one repetition it is pooled over all runs (the rule is in :func:`summarise_curves`).
    Compare :func:`se_over_truths`, which treats the truths as a sample.
    """
    n_truths, repetitions = qloss.shape[:2]
    if repetitions > 1:
        return np.sqrt(qloss.var(axis=1, ddof=1).sum(axis=0) / repetitions) / n_truths
    if n_truths > 1:  # one run per truth: pooled over all runs, which also counts the spread over truths
        return qloss[:, 0].std(axis=0, ddof=1) / np.sqrt(n_truths)
    return np.full(qloss.shape[2], np.nan)  # one run: no spread to estimate (np.std would warn and give NaN)


def se_over_truths(per_truth: np.ndarray) -> np.ndarray:
    """Standard error of the mean over truths (axis 0) of a per-truth metric: ``std(ddof=1) / sqrt(T)``.

    The truths are treated as a sample, so the spread from truth to truth counts: what a claim about
    the average over truths of a metric (e.g. the paper's median over repetitions) can be trusted to.
    ``docs/reproduction.md`` shows this one. Compare :func:`se_repetitions_truths_fixed`.
    """
    per_truth = np.asarray(per_truth, dtype=float)
    if per_truth.ndim < 1 or per_truth.shape[0] < 2:
        raise ValueError(f"a standard error over truths needs at least 2 truths, got shape {per_truth.shape}")
    return per_truth.std(axis=0, ddof=1) / np.sqrt(per_truth.shape[0])


# -- variants and agents --------------------------------------------------------------------------
def jsonable(value: Any) -> Any:
    """A JSON-serialisable, deterministic copy: numpy values become Python ones, objects their names."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return getattr(value, "name", None) or type(value).__name__


#: The env kwargs of the modes an agent acts in: an agent whose metadata records one of them reads (or
#: emits) another layout than an env in a different mode, so the evaluator refuses it (:func:`check_agent_variant`).
#: The ``reward`` mode is not among them: the evaluation reads the Qloss, never the reward.
ACTING_MODES = ("observation", "action")


def describe_variant(env_id: str, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Build the env once and describe it: ``update``, ``device``, ``phase_range``, ``bound`` (None for a
    model without quantum Fisher information), ``env_kwargs``, ``info`` (what the variant says about
    itself, e.g. which learned model it loaded) and the :data:`ACTING_MODES` (``observation``, ``action``)."""
    check_interferometer_env(env_id)
    env_kwargs = dict(env_kwargs or {})
    env = gym.make(env_id, **env_kwargs).unwrapped
    try:
        variant = env.variant
        try:
            bound = variant.family.bound
        except NotImplementedError:  # a user model without quantum Fisher information: evaluate() says so
            bound = None
        return {
            "update": variant.update,
            "device": variant.device_name,
            "phase_range": variant.family.phase_range,
            "bound": bound,
            "env_kwargs": jsonable(env_kwargs),
            "info": jsonable(variant.info),
            **{mode: getattr(env.engine, mode) for mode in ACTING_MODES},
        }
    finally:
        env.close()


def check_interferometer_env(env_id: str) -> None:
    """Raise ``ValueError`` unless ``env_id`` (with or without the ``"interferometer_gym:"`` prefix) is registered
    for an interferometer_gym env (its entry point an ``InterferometerEnv``), the only envs the evaluator can run;
    checked before any env is built. An id that is not registered raises Gymnasium's own error naming it."""
    from .envs.base import InterferometerEnv

    if not isinstance(env_id, str):
        raise TypeError(f"env_id must be a string, got {env_id!r} ({type(env_id).__name__})")
    entry_point = gym.spec(bare_env_id(env_id)).entry_point
    creator = load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point
    if not (isinstance(creator, type) and issubclass(creator, InterferometerEnv)):
        shipped = sorted(spec.env_id for spec in FAMILY_SPECS.values())
        name = getattr(creator, "__name__", repr(creator))
        raise ValueError(f"{env_id!r} makes a {name}, not an interferometer_gym env; the evaluator runs the "
                         f"estimation envs {shipped} and 'Interferometer-v0' (a user model)")


def agent_env_kwargs(agent: Any, env_id: str, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """``env_kwargs`` completed with the acting modes (:data:`ACTING_MODES`) that the agent's ``metadata`` records
    and ``env_kwargs`` does not set, where they differ from the env's defaults: the env kwargs of the env the
    agent acts in (an agent trained on ``gym.make(id, observation="log", action="relative")`` is evaluated on
    that env). A mode that ``env_kwargs`` sets is kept; one that conflicts with the metadata is refused by
    :func:`check_agent_variant`.
    """
    env_kwargs = check_mapping("env_kwargs", env_kwargs)
    metadata = getattr(agent, "metadata", None) or {}
    recorded = {mode: metadata[mode] for mode in ACTING_MODES
                if metadata.get(mode) is not None and mode not in env_kwargs}
    if not recorded:
        return env_kwargs
    defaults = inspect.signature(load_env_creator(gym.spec(bare_env_id(env_id)).entry_point)).parameters
    return {**env_kwargs, **{mode: value for mode, value in recorded.items() if value != defaults[mode].default}}


def check_agent_variant(agent: Any, env_id: str, variant: dict[str, Any]) -> None:
    """Raise ``ValueError`` when the agent's ``metadata`` names a different env id, update, device, phase range
    or acting mode (:data:`ACTING_MODES`) than ``variant`` (:func:`describe_variant`) describes.

    Env ids compare without the ``"interferometer_gym:"`` prefix and without their version
    (:func:`~.families.unversioned_id`: an agent of ``FourArm-v0`` acts on ``FourArm-v1``, whose spaces, physics
    and kwargs are the same; only the filter's defaults differ). Keys missing from the metadata (or set to
    None) are not checked: such an agent claims no training variant. A mode missing from ``variant``
    (a description without modes) is not checked either.
    """
    metadata = getattr(agent, "metadata", None) or {}
    recorded = dict(metadata)
    if isinstance(recorded.get("env_id"), str):  # another version of the same env is that env
        same = unversioned_id(recorded["env_id"]) == unversioned_id(env_id)
        recorded["env_id"] = bare_env_id(env_id if same else recorded["env_id"])
    expected = {"env_id": bare_env_id(env_id), **{k: variant[k] for k in ("update", "device", "phase_range")},
                **{k: variant[k] for k in ACTING_MODES if k in variant}}
    mismatches = [
        f"{key}: trained for {recorded[key]!r}, evaluated on {value!r}"
        for key, value in expected.items()
        if recorded.get(key) is not None and recorded[key] != value
    ]
    if mismatches:
        raise ValueError("agent was trained for a different env or variant (" + "; ".join(mismatches) + "); "
                         "evaluate it on the env it was made for (env kwargs update=, device=, phase_range=, "
                         "observation=, action=)")


# -- the protocol ---------------------------------------------------------------------------------
def evaluate(
    agent: Policy,
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    protocol: str = "core",
    *,
    agent_name: str | None = None,
    seed: int = EVALUATION_SEED,
    n_truths: int | None = None,
    repetitions: int | None = None,
    n_probes: int | None = None,
    batch_size: int = 500,
    progress: bool = False,
    truths: np.ndarray | None = None,
    backend: str = "local",
    num_workers: int | None = None,
) -> dict[str, Any]:
    """Evaluate an agent with a protocol and return the results dict (schema :data:`RESULTS_SCHEMA`).

    ``n_truths`` (the first truths of the shipped set), ``repetitions`` and ``n_probes`` shrink the
    protocol for quick checks; the results record the sizes used and the leaderboard shows them.
    ``env_kwargs`` are the env's variant kwargs (``update``, ``device``, ``phase_range``, ...); the acting
    modes the agent's metadata records complete them (:func:`agent_env_kwargs`) and are recorded with them.
    ``backend="ray"`` with ``num_workers`` runs the episodes on Ray (same results; see :func:`rollout_info`).
    ``truths`` (shape ``(n, k)``) replaces the shipped truth set, e.g. for ``Interferometer-v0`` with a
    user model (see :func:`draw_truths`); the metrics need the model's bound (``quantum_fisher_information``).
    """
    check_policy(agent)  # before building the env
    check_backend(backend, num_workers)
    check_interferometer_env(env_id)
    check_int("seed (evaluation seeds; training uses smaller ones)", seed, low=EVALUATION_SEED)
    sizes = dict(PROTOCOLS[check_choice("protocol", protocol, PROTOCOLS)])
    if truths is not None:
        truths = check_array("truths", truths)
        sizes["n_truths"] = len(truths)
    for name, value in (("n_truths", n_truths), ("repetitions", repetitions), ("n_probes", n_probes)):
        if value is not None:
            sizes[name] = check_int(name, value, low=1, high=sizes[name])
    if sizes["n_truths"] * sizes["repetitions"] < 2:
        raise ValueError("the protocol needs at least two runs (n_truths x repetitions >= 2): "
                         "a single run has no standard error to report")
    env_kwargs = agent_env_kwargs(agent, env_id, env_kwargs)  # the modes the agent acts in (ACTING_MODES)
    variant = describe_variant(env_id, env_kwargs)
    if variant["bound"] is None:
        raise ValueError(f"{env_id}: the model has no quantum_fisher_information(), so there is no bound to report "
                         f"the metrics against; implement it, or use rollout_qloss for the raw Qloss")
    check_agent_variant(agent, env_id, variant)
    if truths is None:
        truths = protocol_truths(env_id, protocol, variant["phase_range"])
    truths = truths[: sizes["n_truths"]]

    start = time.perf_counter()
    qloss = rollout_qloss(agent, env_id, env_kwargs, truths, sizes["repetitions"], seed,
                          n_probes=sizes["n_probes"], batch_size=batch_size, progress=progress, backend=backend,
                          num_workers=num_workers)
    wall_time = time.perf_counter() - start

    curves = summarise_curves(qloss, variant["bound"])
    summary = {str(n): {m: float(curves[m][n - 1]) for m in METRICS} for n in SUMMARY_PROBES if n <= sizes["n_probes"]}
    metadata = jsonable(getattr(agent, "metadata", None) or {})
    name = agent_name or metadata.get("name") or type(agent).__name__
    return {
        "schema_version": SCHEMA_VERSION,
        "env": bare_env_id(env_id),
        "variant": {k: variant[k] for k in VARIANT_FIELDS},
        "agent": {"name": str(name), "metadata": metadata},
        "protocol": protocol,
        "seeds": {"truths": TRUTHS_SEED, "evaluation": int(seed)},
        **sizes,
        "bound": variant["bound"],
        "outlier_factor": OUTLIER_FACTOR,
        "curves": {key: value.tolist() for key, value in curves.items()},
        "summary": summary,
        "wall_time_s": wall_time,
        "package_version": __version__,
    }


# -- results files --------------------------------------------------------------------------------
_NUMBER_LIST = re.compile(r"\[\s*((?:-?[0-9][0-9.eE+-]*,?\s*)+)\]")
_NUMBERS = {"type": "array", "items": {"type": "number"}, "minItems": 1}
_POSITIVE_INT = {"type": "integer", "minimum": 1}
_SUMMARY_ENTRY = {
    "type": "object",
    "required": list(METRICS),
    "properties": {m: {"type": "number", "minimum": 0} for m in METRICS},
    "additionalProperties": False,
}

#: JSON schema of a results file (documented in docs/protocol.md).
RESULTS_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "interferometer_gym evaluation results",
    "type": "object",
    "required": ["schema_version", "env", "variant", "agent", "protocol", "seeds", "n_truths", "repetitions",
                 "n_probes", "bound", "outlier_factor", "curves", "summary", "wall_time_s", "package_version"],
    "additionalProperties": False,
    "properties": {
        "schema_version": {"const": SCHEMA_VERSION},
        "env": {"enum": sorted(env_id for spec in FAMILY_SPECS.values() for env_id in spec.env_ids)},
        "variant": {
            "type": "object",
            "required": list(VARIANT_FIELDS),
            "additionalProperties": False,
            "properties": {
                "update": {"type": "string", "minLength": 1},
                "device": {"type": "string", "minLength": 1},
                "phase_range": {"enum": ["half", "full"]},
                "env_kwargs": {"type": "object"},
                "info": {"type": "object"},
            },
        },
        "agent": {
            "type": "object",
            "required": ["name", "metadata"],
            "additionalProperties": False,
            "properties": {"name": {"type": "string", "minLength": 1}, "metadata": {"type": "object"}},
        },
        "protocol": {"enum": sorted(PROTOCOLS)},
        "seeds": {
            "type": "object",
            "required": ["truths", "evaluation"],
            "additionalProperties": False,
            "properties": {"truths": {"type": "integer"},
                           "evaluation": {"type": "integer", "minimum": EVALUATION_SEED}},
        },
        "n_truths": _POSITIVE_INT,
        "repetitions": _POSITIVE_INT,
        "n_probes": _POSITIVE_INT,
        "bound": {"type": "number", "exclusiveMinimum": 0},
        "outlier_factor": {"type": "number", "exclusiveMinimum": 0},
        "curves": {
            "type": "object",
            "required": ["n", *METRICS],
            "additionalProperties": False,
            "properties": {"n": {"type": "array", "items": _POSITIVE_INT, "minItems": 1},
                           **{m: _NUMBERS for m in METRICS}},
        },
        "summary": {
            "type": "object",
            "propertyNames": {"enum": [str(n) for n in SUMMARY_PROBES]},
            "additionalProperties": _SUMMARY_ENTRY,
        },
        "wall_time_s": {"type": "number", "minimum": 0},
        "package_version": {"type": "string"},
    },
}


def validate_results(results: Any, source: str = "results") -> None:
    """Raise ``ValueError`` naming the first problem when ``results`` does not follow :data:`RESULTS_SCHEMA`.

    Beyond the schema: every curve has ``n_probes`` entries, ``curves["n"]`` is ``1..n_probes``, every
    number is finite and every curve value non-negative, and the summary holds exactly the probe counts of
    :data:`SUMMARY_PROBES` up to ``n_probes``.
    """
    version = results.get("schema_version", SCHEMA_VERSION) if isinstance(results, dict) else SCHEMA_VERSION
    if version != SCHEMA_VERSION:
        # checked first: an older file fails many fields, and its version says why
        raise ValueError(f"{source} is not a valid results file: schema_version is {version!r}, this version of "
                         f"interferometer_gym reads schema_version {SCHEMA_VERSION}; evaluate the agent again "
                         "(scripts/make_results.py --overwrite-stale re-evaluates invalid files)")
    validator = jsonschema.Draft202012Validator(RESULTS_SCHEMA)
    error = jsonschema.exceptions.best_match(validator.iter_errors(results))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or "(top level)"
        raise ValueError(f"{source} is not a valid results file: at {where}: {error.message}")
    where = _non_finite(results)
    if where is not None:
        raise ValueError(f"{source} is not a valid results file: at {where}: NaN or infinity (not valid JSON)")
    n_probes = results["n_probes"]
    for key, curve in results["curves"].items():
        if len(curve) != n_probes:
            raise ValueError(f"{source}: curves/{key} has {len(curve)} entries, expected n_probes = {n_probes}")
        bad = [i for i, value in enumerate(curve) if value < 0]
        if bad:
            raise ValueError(f"{source}: curves/{key} holds {len(bad)} negative values (first at index {bad[0]}: "
                             f"{curve[bad[0]]})")
    if results["curves"]["n"] != list(range(1, n_probes + 1)):
        raise ValueError(f"{source}: curves/n must be 1..{n_probes}")
    expected = sorted(str(n) for n in SUMMARY_PROBES if n <= n_probes)
    if sorted(results["summary"]) != expected:
        raise ValueError(f"{source}: summary must hold N = {expected}, got {sorted(results['summary'])}")


def _non_finite(value: Any, where: str = "") -> str | None:
    """Path (``a/b/3``) of the first NaN or infinite number in a JSON-like value, or None."""
    if isinstance(value, float):
        return None if math.isfinite(value) else where or "(top level)"
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        found = _non_finite(item, f"{where}/{key}" if where else str(key))
        if found is not None:
            return found
    return None


def results_to_json(results: dict[str, Any]) -> str:
    """The results as indented JSON text, each list of numbers (a curve) on one line."""
    text = json.dumps(results, indent=1, allow_nan=False)  # bare NaN / Infinity are not JSON
    return _NUMBER_LIST.sub(lambda m: "[" + ", ".join(m.group(1).split()).replace(",,", ",") + "]", text) + "\n"


def save_results(results: dict[str, Any], path: str | Path, overwrite: bool = False) -> Path:
    """Validate and write a results file, atomically (``files.write_text``); refuses to replace an existing
    file unless ``overwrite``. A failed write leaves the old file (or no file) in place."""
    path = Path(path)
    validate_results(results, source="results to save")
    check_output(path, overwrite, create_parent=True)
    return write_text(path, results_to_json(results), overwrite, create_parent=True)


def load_results(path: str | Path) -> dict[str, Any]:
    """Read and validate a results file."""
    path = Path(path)
    results = read_json(path, "results")
    validate_results(results, source=str(path))
    return results
