"""Evaluation of an agent on a tracking task (docs/design.md §18): how closely its estimate follows a drifting truth.

Episodes run through :func:`~.rollouts.rollout_info` (``gymnasium.make_vec`` of the native vector env; episode ``e``
seeded ``seed + e``, from ``EVALUATION_SEED`` upwards, away from training seeds), each from a truth drawn uniformly
in the box by a generator of its own (:func:`tracking_truths`). Each probe's ``info["qloss"]`` is the (wrapped, on a
circle) summed squared error of the estimate against the truth as it is then. The tracking loss of an episode is
the mean of its Qloss over the probes after ``burn_in``; the steady-state tracking MSE is its mean over episodes,
with the standard error over episodes (each episode is one independent draw). The limit beside it is the posterior
Cramer-Rao bound of the walk with the quantum Fisher information (:mod:`interferometer_gym.pcrb`), the predicted
one, ``Tr (J^-1 + Q)``: the env moves the truth after each probe's update, so the Qloss it reports meets the
truth one step of the walk after the estimate was made.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ..drift import check_drift
from ..envs.config import EnvConfig
from ..families import EVALUATION_SEED, TRACKING_TASKS, Family
from ..files import jsonable
from ..pcrb import qfi_recursion, qfi_steady_state
from ..validation import check_int, check_non_negative_int, check_positive_int
from .compat import built_variant, check_agent_variant, resolve_env
from .rollouts import Policy, check_policy, rollout_qloss

__all__ = ["TRACKING_EPISODES", "TRACKING_TRUTHS_STREAM", "TrackingResult", "evaluate_tracking", "tracking_truths"]

#: The truths' generator is ``np.random.default_rng([TRACKING_TRUTHS_STREAM, seed])``: a stream of its own, apart
#: from the episodes' (``seed + e``), so the truths do not replay an episode's outcomes.
TRACKING_TRUTHS_STREAM = 34
#: Episodes per agent and task of the tracking page (docs/tracking.md) and of ``scripts/evaluate.py --env MZTrack-v0``.
TRACKING_EPISODES = 50


@dataclass(frozen=True)
class TrackingResult:
    """An agent's tracking on one env. Per probe (index ``t`` is probe ``t + 1``): ``mse_curve`` (the mean Qloss
    over episodes), ``mse_curve_se`` (its standard error over episodes) and ``pcrb_curve`` (the QFI bound of the
    recursion from the box's prior, :func:`~interferometer_gym.pcrb.qfi_recursion`, predicted). ``steady_mse``: the
    mean over episodes of each episode's mean Qloss over probes ``burn_in + 1 .. n_probes``, ``steady_mse_se`` its
    standard error over episodes; ``pcrb_steady``: the QFI bound's steady state (predicted), None without drift
    (there is none); ``ratio = steady_mse / pcrb_steady`` and ``ratio_se``."""

    env_id: str
    env_kwargs: dict[str, Any]
    agent: str
    n_episodes: int
    n_probes: int
    burn_in: int
    seed: int
    drift: list[float]
    filter_drift: list[float]
    mse_curve: np.ndarray
    mse_curve_se: np.ndarray
    pcrb_curve: np.ndarray
    steady_mse: float
    steady_mse_se: float
    pcrb_steady: float | None
    ratio: float | None
    ratio_se: float | None
    wall_s: float

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict of every field (the curves as lists)."""
        return jsonable(asdict(self))


def tracking_truths(family: Family, n: int, seed: int) -> np.ndarray:
    """``n`` truths uniform in the family's box, shape ``(n, k)``, from their own generator
    (:data:`TRACKING_TRUTHS_STREAM`)."""
    n, seed = check_positive_int("n", n), check_non_negative_int("seed", seed)
    rng = np.random.default_rng([TRACKING_TRUTHS_STREAM, seed])
    return family.low + (family.high - family.low) * rng.random((n, family.n_phases))


def _default_burn_in(config: EnvConfig) -> int:
    if config.task is None:
        raise ValueError(f"burn_in=None takes the tracking task's burn-in, and {config.env_id!r} is none of "
                         f"{sorted(t.env_id for t in TRACKING_TASKS.values())}; give burn_in= (the probes before "
                         f"the tracking loss counts)")
    return TRACKING_TASKS[config.task].burn_in


def evaluate_tracking(agent: Policy, env_id: str, *, n_episodes: int, seed: int = EVALUATION_SEED,
                      burn_in: int | None = None, env_kwargs: dict[str, Any] | None = None,
                      n_probes: int | None = None, batch_size: int = 100,
                      agent_name: str | None = None) -> TrackingResult:
    """Run ``n_episodes`` episodes of ``env_id`` (kwargs ``env_kwargs``; ``n_probes``: the env's own unless given)
    with ``agent`` and return its :class:`TrackingResult`. ``burn_in`` (None: the task's, ``TRACKING_TASKS``) is
    the number of probes left out of the steady state, ``0 <= burn_in < n_probes``. The agent is checked against
    the env as :func:`~.evaluator.evaluate` checks it; an agent with ``bind(env)`` is bound to each vector env."""
    check_policy(agent)
    n_episodes = check_int("n_episodes (a standard error needs two)", n_episodes, low=2)
    seed = check_int("seed (evaluation seeds; training uses smaller ones)", seed, low=EVALUATION_SEED)
    config, env_kwargs = resolve_env(agent, env_id, env_kwargs)  # resolved once: the config travels
    variant, family = built_variant(config, env_kwargs)
    check_agent_variant(agent, config, variant)
    n_probes = config.n_probes if n_probes is None else check_positive_int("n_probes", n_probes)
    burn_in = _default_burn_in(config) if burn_in is None else check_non_negative_int("burn_in", burn_in)
    if burn_in >= n_probes:
        raise ValueError(f"burn_in must be below n_probes ({n_probes}), got {burn_in}: no probe would count")
    drift = check_drift("drift", config.drift, family.n_phases)
    filter_drift = drift if config.filter_drift is None else check_drift("filter_drift", config.filter_drift,
                                                                         family.n_phases)

    start = time.perf_counter()
    truths = tracking_truths(family, n_episodes, seed)
    qloss = rollout_qloss(agent, config, None, truths, 1, seed, n_probes=n_probes,
                          batch_size=batch_size)[:, 0, :]
    wall_s = time.perf_counter() - start

    per_episode = qloss[:, burn_in:].mean(axis=1)
    steady_mse = float(per_episode.mean())
    steady_mse_se = float(per_episode.std(ddof=1) / math.sqrt(n_episodes))
    pcrb_steady = qfi_steady_state(family, drift).predicted if drift.all() else None
    metadata = getattr(agent, "metadata", None) or {}
    return TrackingResult(
        env_id=config.env_id, env_kwargs=jsonable(env_kwargs),
        agent=str(agent_name or metadata.get("name") or type(agent).__name__), n_episodes=n_episodes,
        n_probes=n_probes, burn_in=burn_in, seed=seed, drift=drift.tolist(), filter_drift=filter_drift.tolist(),
        mse_curve=qloss.mean(axis=0), mse_curve_se=qloss.std(axis=0, ddof=1) / math.sqrt(n_episodes),
        pcrb_curve=qfi_recursion(family, drift, n_probes).predicted, steady_mse=steady_mse,
        steady_mse_se=steady_mse_se, pcrb_steady=pcrb_steady,
        ratio=None if pcrb_steady is None else steady_mse / pcrb_steady,
        ratio_se=None if pcrb_steady is None else steady_mse_se / pcrb_steady, wall_s=wall_s)
