"""Adversarial rollouts (``-m slow``): over 10^7 vector-env steps of every variant under hostile policies.

Each variant runs as native vector envs of many rows, each row under one of :data:`POLICIES`
(extreme, alternating, just-inside-the-edge, tiny, random and estimate-chasing actions). After every
reset and step the rollout must keep every promise of the env card: no NaN or infinity, observations
inside the observation space, controls inside the control range, and a consistent info (``qloss`` is
the squared error of ``estimate`` against ``true_phase``, ``probes_used`` counts the probes,
``outcome`` is an outcome or -1 after a reset, the estimate lies in the box, the truth holds for the
whole episode, ``terminated`` exactly at ``n_probes`` and ``truncated`` never).

The steps per run (:data:`RUNS`) are budgeted by speed: the resampling filter's per-row work and the
table and network updates are slow, fixed grids without resampling fast. The test prints the steps and
seconds of every run (``pytest -m slow -s``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from variant_cases import FOURARM, GENERAL, MZ, VARIANTS, TwoPhaseUserModel

from interferometer_gym.envs.engine import REWARDS

EDGE = float(np.nextafter(np.float32(1), np.float32(0)))  # the largest float32 below 1
TINY = float(np.finfo(np.float32).smallest_subnormal)


@dataclass(frozen=True)
class Policy:
    """Actions ``(rows, k)`` from the step index, the rows' current estimates and a generator."""

    name: str
    act: Callable[[int, np.ndarray, Any, np.random.Generator], np.ndarray]


def _constant(value: float) -> Callable[..., np.ndarray]:
    return lambda step, estimate, family, rng: np.full(estimate.shape, value)


def _chase(offset: float) -> Callable[..., np.ndarray]:
    """The action whose control puts the device at ``theta = phi - estimate + offset`` (wrapped into the range)."""

    def act(step: int, estimate: np.ndarray, family: Any, rng: np.random.Generator) -> np.ndarray:
        width = family.control_high - family.control_low
        control = family.control_low + np.mod(offset - estimate - family.control_low, width)
        return np.clip(2 * (control - family.control_low) / width - 1, -1, 1)

    return act


POLICIES = (
    Policy("plus_one", _constant(1.0)),
    Policy("minus_one", _constant(-1.0)),
    Policy("zero", _constant(0.0)),
    Policy("just_below_one", _constant(EDGE)),
    Policy("just_above_minus_one", _constant(-EDGE)),
    Policy("tiny", _constant(TINY)),
    Policy("alternating", lambda step, estimate, family, rng: np.full(estimate.shape, 1.0 - 2.0 * (step % 2))),
    Policy("bang_bang", lambda step, estimate, family, rng: rng.choice([-1.0, 1.0], estimate.shape)),
    Policy("random", lambda step, estimate, family, rng: rng.uniform(-1, 1, estimate.shape)),
    Policy("chase_estimate", _chase(0.0)),
    Policy("chase_quadrature", _chase(np.pi / 2)),
)


@dataclass(frozen=True)
class Run:
    """A native vector env of a variant (:data:`~variant_cases.VARIANTS`) and extra kwargs, for ``env_steps`` env steps
    (rounded up to whole vector steps of ``num_envs`` rows)."""

    label: str
    env_steps: int
    num_envs: int
    n_probes: int
    autoreset: AutoresetMode = AutoresetMode.NEXT_STEP
    kwargs: dict[str, Any] = field(default_factory=dict)


#: A small fixed particle grid (n ** k particles) by env id.
GRID = {env_id: {"particles": "grid", "n_particles": n} for env_id, n in ((MZ, 16), (FOURARM, 27), (GENERAL, 16))}
LOG_OBSERVATION = {"observation": "log", "reward": "log_posterior_mse"}
SAME_STEP = AutoresetMode.SAME_STEP
REWARD_NAMES = sorted(REWARDS)
#: Labels whose particles are the calibration grid (no particle kwargs).
GRID_TABLES = ("mz_half_learned", "fa_learned", "fa_learned_imperfect", "fa_frequency")
FILTER_LABELS = [label for label in VARIANTS if label not in GRID_TABLES and label != "fa_surrogate"]
M = 1_000_000

#: Every variant as configured in VARIANTS (1000 or 200 particles), with few resampling random particles
#: (resampling is frequent then, and per row) and with a small fixed particle grid (fast); raw and log
#: observations, every reward, both autoreset modes. The grid-table updates have their fixed calibration particles only,
#: and with the surrogate network they are the slowest per step.
RUNS: tuple[Run, ...] = (
    *(Run(label, M // 50, 500, 5) for label in FILTER_LABELS),
    *(Run(label, M // 5, 2000, 5, kwargs={"n_particles": 16}) for label in FILTER_LABELS),
    *(Run(label, M // 10, 2000, 4, SAME_STEP, {"n_particles": 8, **LOG_OBSERVATION}) for label in FILTER_LABELS),
    *(Run(label, M, 4000, 9, SAME_STEP if i % 2 else AutoresetMode.NEXT_STEP,
          {**GRID[VARIANTS[label][0]], "reward": REWARD_NAMES[i % len(REWARD_NAMES)]})
      for i, label in enumerate(FILTER_LABELS)),
    Run("mz_half_learned", M, 4000, 5),
    Run("mz_half_learned", M // 5, 2000, 6, SAME_STEP, LOG_OBSERVATION),
    *(Run(label, M // 4, 1000, 5) for label in GRID_TABLES[1:]),
    *(Run(label, M // 8, 1000, 3, SAME_STEP, LOG_OBSERVATION) for label in GRID_TABLES[1:]),
    Run("fa_surrogate", M // 200, 100, 5),
    Run("fa_surrogate", M // 20, 1000, 5, kwargs={"n_particles": 16}),
    Run("fa_surrogate", M // 20, 1000, 4, SAME_STEP, {**GRID[FOURARM], **LOG_OBSERVATION}),
)
MIN_TOTAL_STEPS = 10**7


def make_run_env(run: Run) -> gym.vector.VectorEnv:
    env_id, kwargs = VARIANTS[run.label]
    return gym.make_vec(env_id, num_envs=run.num_envs, vectorization_mode="vector_entry_point",
                        n_probes=run.n_probes, autoreset_mode=run.autoreset, **{**kwargs, **run.kwargs})


class Checker:
    """Tracks each row's episode and checks every reset and step of a native vector env against the env card."""

    def __init__(self, env: gym.vector.VectorEnv, n_probes: int):
        self.env, self.n_probes = env, n_probes
        self.family = env.unwrapped.variant.family
        self.k, self.n_outcomes = self.family.n_phases, self.family.n_outcomes
        space = env.single_observation_space
        self.obs_low, self.obs_high = space.low, space.high
        self.probes = np.zeros(env.num_envs, dtype=np.int64)
        self.truth = np.zeros((env.num_envs, self.k))
        self.finished = np.zeros(env.num_envs, dtype=bool)

    def observations(self, obs: np.ndarray, where: str) -> None:
        assert obs.dtype == np.float32 and obs.shape[-1] == self.obs_low.shape[0], where
        assert np.isfinite(obs).all(), f"{where}: non-finite observation"
        assert ((obs >= self.obs_low) & (obs <= self.obs_high)).all(), f"{where}: observation outside its space"

    def info(self, obs: np.ndarray, info: dict[str, np.ndarray], rows: np.ndarray, probes: np.ndarray,
             where: str) -> None:
        """Consistency of ``info`` (and ``obs``) on ``rows`` whose probe counters should be ``probes``."""
        fam = self.family
        estimate, truth = info["estimate"][rows], info["true_phase"][rows]
        for key in ("estimate", "true_phase", "qloss", "control"):
            assert np.isfinite(info[key][rows]).all(), f"{where}: non-finite {key}"
        assert ((estimate >= fam.low) & (estimate <= fam.high)).all(), f"{where}: estimate outside the box"
        assert ((truth >= fam.low) & (truth <= fam.high)).all(), f"{where}: truth outside the box"
        np.testing.assert_allclose(info["qloss"][rows], ((estimate - truth) ** 2).sum(-1), rtol=1e-12, atol=0,
                                   err_msg=f"{where}: qloss is not the squared error")
        np.testing.assert_array_equal(info["probes_used"][rows], probes, err_msg=f"{where}: probes_used")
        outcome, started = info["outcome"][rows], probes > 0
        assert (outcome[~started] == -1).all(), f"{where}: outcome after a reset is not -1"
        assert ((outcome[started] >= 0) & (outcome[started] < self.n_outcomes)).all(), f"{where}: outcome range"
        control = info["control"][rows]
        assert (control[~started] == 0).all(), f"{where}: control after a reset is not 0"
        assert ((control >= fam.control_low) & (control <= fam.control_high)).all(), f"{where}: control range"
        assert info["belief_fallback"].dtype == np.bool_, where
        np.testing.assert_array_equal(obs[:, self.k], np.float32(probes / self.n_probes), err_msg=where)
        np.testing.assert_allclose(obs[:, :self.k], estimate, rtol=2e-7, atol=2e-7, err_msg=where)

    def reset(self, obs: np.ndarray, info: dict[str, np.ndarray]) -> None:
        rows = np.ones(self.env.num_envs, dtype=bool)
        self.observations(obs, "reset")
        self.info(obs, info, rows, np.zeros(rows.size, dtype=np.int64), "reset")
        self.probes[:], self.truth[:], self.finished[:] = 0, info["true_phase"], False

    def step(self, actions: np.ndarray, obs: np.ndarray, reward: np.ndarray, terminated: np.ndarray,
             truncated: np.ndarray, info: dict[str, np.ndarray]) -> None:
        every = np.ones(self.env.num_envs, dtype=bool)
        self.observations(obs, "step")
        assert np.isfinite(reward).all(), "non-finite reward"
        assert not truncated.any(), "truncated"
        assert all(info[f"_{key}"].all() for key in ("estimate", "qloss", "probes_used")), "info masks"
        fresh = self.finished  # NEXT_STEP: rows that ended last step are reset by this one
        probes = np.where(fresh, 0, self.probes + 1)
        np.testing.assert_array_equal(terminated, probes == self.n_probes, err_msg="terminated")
        assert (reward[fresh] == 0).all(), "reward of an autoreset step"
        same_episode = ~fresh
        if self.env.unwrapped.autoreset_mode == AutoresetMode.SAME_STEP:
            self.same_step_final(terminated, info)
            probes = np.where(terminated, 0, probes)
            same_episode = ~terminated
            self.finished = np.zeros_like(terminated)
        else:
            self.finished = terminated.copy()
        self.info(obs, info, every, probes, "step")
        np.testing.assert_array_equal(info["true_phase"][same_episode], self.truth[same_episode],
                                      err_msg="the truth changed within an episode")
        stepped = probes > 0
        low, high = self.family.control_low, self.family.control_high
        expected = low + (actions + 1.0) * 0.5 * (high - low)
        np.testing.assert_allclose(info["control"][stepped], expected[stepped], rtol=0, atol=1e-12,
                                   err_msg="control is not the affine map of the action")
        self.probes, self.truth = probes, info["true_phase"].copy()

    def same_step_final(self, terminated: np.ndarray, info: dict[str, Any]) -> None:
        """SAME_STEP: the ended episodes' last observation and info, beside the new episodes' first ones."""
        if not terminated.any():
            assert "final_obs" not in info and "final_info" not in info, "final entries without an episode end"
            return
        np.testing.assert_array_equal(info["_final_obs"], terminated)
        final_obs = np.stack(info["final_obs"][terminated]).astype(np.float32)
        self.observations(final_obs, "final_obs")
        final = info["final_info"]
        self.info(final_obs, final, terminated, np.full(terminated.sum(), self.n_probes), "final_info")
        np.testing.assert_array_equal(final["true_phase"][terminated], self.truth[terminated],
                                      err_msg="final truth")


def rollout(run: Run, seed: int) -> int:
    """Step ``run``'s vector env with every policy on its rows, checking each step; returns the env steps."""
    env = make_run_env(run)
    checker = Checker(env, run.n_probes)
    rng = np.random.default_rng(seed)
    family = checker.family
    policy_of_row = np.arange(run.num_envs) % len(POLICIES)
    obs, info = env.reset(seed=seed)
    checker.reset(obs, info)
    n_steps = -(-run.env_steps // run.num_envs)
    for step in range(n_steps):
        estimate = info["estimate"]
        actions = np.empty((run.num_envs, family.n_phases))
        for p, policy in enumerate(POLICIES):
            rows = policy_of_row == p
            actions[rows] = policy.act(step, estimate[rows], family, rng)
        actions = actions.astype(np.float32)
        assert env.action_space.contains(actions), "a policy left the action space"
        obs, reward, terminated, truncated, info = env.step(actions)
        checker.step(actions.astype(float), obs, reward, terminated, truncated, info)
    env.close()
    return n_steps * run.num_envs


class _Hostile(TwoPhaseUserModel):
    """The module's user model, wrong where the second phase exceeds 2.5 (away from the box centre, where the env
    checks one call when it is built)."""

    wrong: Callable[[np.ndarray], np.ndarray] = staticmethod(lambda probs: probs)

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        probs = super().probabilities(theta)
        return np.where(np.asarray(theta)[..., 1:2] > 2.5, self.wrong(probs), probs)


HOSTILE_MODELS = {
    "nan": lambda probs: np.full_like(probs, np.nan),
    "infinite": lambda probs: np.where(probs > 0.2, np.inf, probs),
    "negative": lambda probs: probs * np.array([-1.0, 1.0, 1.0]) + np.array([0.0, 0.0, 2.0]) * probs[..., :1],
    "unnormalised": lambda probs: 1.01 * probs,
}


@pytest.mark.parametrize("wrong", sorted(HOSTILE_MODELS))
def test_hostile_user_models_stop_at_the_first_bad_number_naming_the_method(wrong):
    """A user model wrong in part of the space, under every hostile policy: the rollout keeps every promise of the
    env card up to the first step that reaches the bad region, which is a ``ValueError`` naming the method (never
    a NaN, a frozen estimate or a negative reward)."""
    model = type(f"Hostile_{wrong}", (_Hostile,), {"wrong": staticmethod(HOSTILE_MODELS[wrong])})()
    env = gym.make_vec(GENERAL, num_envs=len(POLICIES), vectorization_mode="vector_entry_point", n_probes=20,
                       model=model, low=0.0, high=np.pi, n_particles=64)
    checker = Checker(env, 20)
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    checker.reset(obs, info)
    with pytest.raises(ValueError, match=f"Hostile_{wrong}.probabilities returned .* at theta = "):
        for step in range(200):
            actions = np.stack([policy.act(step, info["estimate"][p:p + 1], checker.family, rng)[0]
                                for p, policy in enumerate(POLICIES)]).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(actions)
            checker.step(actions.astype(float), obs, reward, terminated, truncated, info)
    env.close()


def test_the_runs_cover_every_variant_and_enough_steps():
    assert {run.label for run in RUNS} == set(VARIANTS)
    assert sum(-(-run.env_steps // run.num_envs) * run.num_envs for run in RUNS) >= MIN_TOTAL_STEPS


@pytest.mark.slow
def test_adversarial_rollouts_keep_every_promise_of_the_env_card():
    per_label: dict[str, list[float]] = {label: [0, 0.0] for label in VARIANTS}
    start = time.perf_counter()
    for i, run in enumerate(RUNS):
        t = time.perf_counter()
        steps = rollout(run, seed=100 + i)
        per_label[run.label][0] += steps
        per_label[run.label][1] += time.perf_counter() - t
    total = sum(steps for steps, _ in per_label.values())
    print(f"\nadversarial rollouts: {total:,} vector-env steps in {time.perf_counter() - start:.0f} s")
    for label, (steps, seconds) in per_label.items():
        print(f"  {label:26s} {steps:>12,} steps {seconds:7.1f} s {steps / seconds:10,.0f} steps/s")
    assert total >= MIN_TOTAL_STEPS
