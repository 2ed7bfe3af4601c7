"""The env contract of MZ, FourArm and Interferometer at their versions (docs/design.md §6, issue 2): checkers,
seeding, pickling, vector == single bit for bit, reward telescoping, input validation, observation layout, info keys,
and a short estimation run against the bound.

Engineers adding a variant append ``(env id, kwargs)`` to :data:`ENV_CASES`; every test below that
takes ``case`` then covers it.
"""

from __future__ import annotations

import pickle
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from test_resource_envs import CASES as RESOURCE_CASES

import interferometer_gym
from interferometer_gym.circular import wrap
from interferometer_gym.physics import InterferometerModel, MachZehnder


class TwoMZ(InterferometerModel):
    """A user model for Interferometer-v0: two Mach-Zehnders read together (outcome 2 d_1 + d_2), no QFI."""

    name = "TwoMZ"
    n_phases = 2
    n_outcomes = 4
    outcome_labels = ("00", "01", "10", "11")

    def probabilities(self, theta):
        mz = MachZehnder(0.95)
        first, second = mz.probabilities(theta[..., :1]), mz.probabilities(theta[..., 1:])
        return (first[..., :, None] * second[..., None, :]).reshape((*first.shape[:-1], 4))


#: (registered id, kwargs) of every configuration the contract tests cover.
ENV_CASES: list[tuple[str, dict]] = [
    ("MZ-v0", {}),
    ("MZ-v0", {"phase_range": "half"}),
    ("FourArm-v0", {}),
    ("FourArm-v0", {"particles": "grid", "n_particles": 512}),
    ("Interferometer-v0", {"model": TwoMZ(), "low": 0.0, "high": [np.pi, 2.0], "control_low": -1.0,
                           "control_high": [1.0, 2.0]}),
    # v1: the robust filter (soft systematic Liu-West) by default
    ("MZ-v1", {}),
    ("FourArm-v1", {}),
    ("Interferometer-v1", {"model": TwoMZ(), "low": 0.0, "high": [np.pi, 2.0]}),
    # v2: circular statistics on MZ's full range, the exact grid posterior by default (docs/design.md §16); a
    # cloud whose Liu-West move wraps; the half range, no circle, as on v1
    ("MZ-v2", {}),
    ("MZ-v2", {"particles": "random"}),
    ("MZ-v2", {"phase_range": "half"}),
    # drift (docs/design.md §18): the tracking tasks (a circle's exact grid, a cloud, a box's grid), a walk on a
    # family's own id and on a user model's box, one std per phase
    ("MZTrack-v0", {}),
    ("MZTrack-v0", {"particles": "random"}),
    ("FourArmTrack-v0", {}),
    ("FourArmTrack-v0", {"particles": "grid", "n_particles": 512, "drift": 0.05}),
    ("MZ-v1", {"drift": 0.05, "phase_range": "half"}),
    ("Interferometer-v1", {"model": TwoMZ(), "low": 0.0, "high": [np.pi, 2.0], "drift": [0.05, 0.01],
                           "filter_drift": 0.02}),
]

CASE_IDS = [f"{env_id}-{'-'.join(f'{k}={v}' for k, v in kw.items()) or 'default'}" for env_id, kw in ENV_CASES]
cases = pytest.mark.parametrize("case", ENV_CASES, ids=CASE_IDS)

#: A short episode keeps the rollout tests fast; resampling still happens within it.
SHORT = 12


def make(case: tuple[str, dict], **extra) -> gym.Env:
    env_id, kwargs = case
    return gym.make(env_id, **{**kwargs, **extra})


def random_actions(env_space: gym.spaces.Box, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, (n, *env_space.shape)).astype(np.float32)


def rollout(env: gym.Env, actions: np.ndarray, seed: int | None) -> list:
    """Observations, rewards, flags and infos of one reset + steps; resets again after an episode ends."""
    obs, info = env.reset(seed=seed)
    record = [(obs, info)]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        record.append((obs, reward, terminated, truncated, info))
        if terminated:
            record.append(env.reset())
    return record


def assert_same(a, b) -> None:
    """Exact equality of nested tuples/dicts/arrays (bit for bit for floats)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            assert_same(x, y)
    else:
        np.testing.assert_array_equal(a, b)


def card_info_keys(env: gym.Env) -> set[str]:
    """The ``info`` keys named in the ``## Info`` section of the env card (class docstring)."""
    doc = type(env.unwrapped).__doc__
    section = doc.split("## Info", 1)[1].split("##", 1)[0]
    return set(re.findall(r"``(\w+)``", section))


# -- registration and checkers ----------------------------------------------------------------------
def test_every_registered_id_is_covered():
    ours = {env_id for env_id, spec in gym.registry.items() if str(spec.entry_point).startswith("interferometer_gym")}
    resource = set(interferometer_gym.RESOURCE_ENV_IDS)  # covered by tests/test_resource_envs.py
    assert ours == {*interferometer_gym.VERSIONED_ENV_IDS, *interferometer_gym.GENERAL_ENV_IDS, *resource,
                    *interferometer_gym.TRACKING_ENV_IDS}
    assert {case[0] for case in ENV_CASES} >= set(interferometer_gym.TRACKING_ENV_IDS)
    assert {*interferometer_gym.ENV_IDS, interferometer_gym.GENERAL_ENV_ID} < ours  # v0, the paper's
    assert ours - resource <= {env_id for env_id, _ in ENV_CASES}
    assert resource <= {env_id for env_id, _ in RESOURCE_CASES}


def test_make_with_module_prefix_and_vector_entry_point():
    env = gym.make("interferometer_gym:FourArm-v0")
    assert env.unwrapped.bound == pytest.approx(2.5)
    envs = gym.make_vec("interferometer_gym:MZ-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(envs.unwrapped, interferometer_gym.envs.MZVectorEnv)
    assert envs.unwrapped.bound == pytest.approx(1.0)


@cases
def test_gymnasium_check_env_without_warnings(case):
    env = make(case).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env)


@cases
def test_sb3_check_env_without_warnings(case):
    env = make(case).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)


@cases
def test_full_episode_through_make_wrappers_without_warnings(case):
    env = make(case, n_probes=SHORT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        record = rollout(env, random_actions(env.action_space, SHORT, 0), seed=3)
    assert record[SHORT][2] is True  # terminated after n_probes outcomes
    assert all(step[3] is False for step in record[1:SHORT + 1])  # never truncated


# -- seeding, pickling, vector == single -------------------------------------------------------------
@cases
def test_same_seed_same_rollout(case):
    env_a, env_b = make(case, n_probes=SHORT), make(case, n_probes=SHORT)
    actions = random_actions(env_a.action_space, SHORT + 3, 1)
    assert_same(rollout(env_a, actions, seed=7), rollout(env_b, actions, seed=7))


@cases
def test_different_seeds_differ(case):
    env = make(case, n_probes=SHORT)
    (_, info_a), (_, info_b) = env.reset(seed=1), env.reset(seed=2)
    assert not np.array_equal(info_a["true_phase"], info_b["true_phase"])


@cases
def test_pickle_mid_episode_continues_identically(case):
    env = make(case, n_probes=SHORT)
    actions = random_actions(env.action_space, SHORT + 1, 2)
    env.reset(seed=11)
    for action in actions[:5]:
        env.step(action)
    copy = pickle.loads(pickle.dumps(env))
    rest = actions[5:SHORT]  # to the end of the episode, then an unseeded reset and one more step
    original = [env.step(a) for a in rest] + [env.reset(), env.step(actions[-1])]
    restored = [copy.step(a) for a in rest] + [copy.reset(), copy.step(actions[-1])]
    assert_same(original, restored)


def row_info(info: dict, i: int) -> dict:
    """Row ``i`` of a vector env's info, after checking that every entry's ``_key`` mask has that row."""
    assert all(info[f"_{key}"][i] for key in info if not key.startswith("_"))
    return {key: value[i] for key, value in info.items() if not key.startswith("_")}


def assert_vector_equals_single(case: tuple[str, dict], n_envs: int, n_probes: int, seed: int) -> None:
    """A full episode, then the autoreset step and a few steps of the next episode."""
    env_id, kwargs = case
    n_steps = n_probes + 4
    envs = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", n_probes=n_probes, **kwargs)
    singles = [make(case, n_probes=n_probes) for _ in range(n_envs)]
    actions = random_actions(envs.single_action_space, n_steps * n_envs, seed).reshape(n_steps, n_envs, -1)

    obs, info = envs.reset(seed=seed)
    for i, env in enumerate(singles):
        single_obs, single_info = env.reset(seed=seed + i)
        assert_same(obs[i], single_obs)
        assert_same(row_info(info, i), single_info)
    needs_reset = [False] * n_envs
    for t in range(n_steps):
        obs, rewards, terminated, truncated, info = envs.step(actions[t])
        for i, env in enumerate(singles):
            if needs_reset[i]:  # the vector env resets this row now (NEXT_STEP autoreset)
                single_obs, single_info = env.reset()
                single_reward, single_terminated = 0.0, False
            else:
                single_obs, single_reward, single_terminated, _, single_info = env.step(actions[t, i])
            needs_reset[i] = single_terminated
            assert_same(obs[i], single_obs)
            assert rewards[i] == single_reward
            assert terminated[i] == single_terminated and not truncated[i]
            assert_same(row_info(info, i), single_info)
        if t == n_probes - 1:
            assert terminated.all()
        if t == n_probes:  # the autoreset step: fresh episodes
            assert (info["probes_used"] == 0).all() and (rewards == 0).all()


@cases
def test_vector_env_equals_single_envs_bit_for_bit(case):
    assert_vector_equals_single(case, n_envs=3, n_probes=SHORT, seed=20)


def test_vector_env_equals_single_envs_over_a_default_fourarm_episode():
    """100 probes, 1000 particles, Liu-West resampling many times in every row."""
    assert_vector_equals_single(("FourArm-v0", {}), n_envs=4, n_probes=100, seed=31)


@pytest.mark.parametrize("env_id", ["FourArm-v1", "MZ-v1"])
def test_vector_env_equals_single_envs_over_a_default_v1_episode(env_id):
    """100 probes, 1000 particles, soft systematic Liu-West resampling at most steps of every row."""
    assert_vector_equals_single((env_id, {}), n_envs=3, n_probes=100, seed=32)


@pytest.mark.parametrize("family", ["FourArm", "MZ"])
def test_v1_is_v0_with_the_robust_resampler_and_nothing_else(family):
    """The v1 id's only change is the default ``resample``: v0 with ``resample="soft_liu_west"`` is v1 bit for bit,
    v0 itself is not (its multinomial draws differ), and ``resample=True`` on v1 gives v0."""
    v0, v1 = f"{family}-v0", f"{family}-v1"
    actions = random_actions(gym.make(v0).action_space, 40, 4)
    runs = {name: rollout(gym.make(env_id, n_probes=30, **kwargs), actions, seed=5) for name, (env_id, kwargs) in
            {"v1": (v1, {}), "v0_soft": (v0, {"resample": "soft_liu_west"}), "v0": (v0, {}),
             "v1_true": (v1, {"resample": True})}.items()}
    assert_same(runs["v1"], runs["v0_soft"])
    assert_same(runs["v1_true"], runs["v0"])
    assert not np.array_equal(runs["v1"][30][0], runs["v0"][30][0])
    assert gym.make(v1).unwrapped.variant.resample == "soft_liu_west"
    assert gym.make(v1, particles="grid", n_particles=1000 if family == "FourArm" else 100).unwrapped.variant.resample \
        is None  # a grid does not resample by default on any version


@pytest.mark.parametrize("update", ["learned", "frequency"])
def test_v1s_table_updates_are_v0s_on_a_moving_cloud(update):
    """For the calibration-table updates v1 also changes what ``particles=None`` means: v0 with
    ``particles="random", resample="soft_liu_west"`` is v1 bit for bit; v0 itself keeps the grid's points."""
    actions = random_actions(gym.make("FourArm-v0").action_space, 40, 6)
    v1 = rollout(gym.make("FourArm-v1", update=update, n_probes=30), actions, seed=2)
    v0_cloud = rollout(gym.make("FourArm-v0", update=update, n_probes=30, particles="random",
                                resample="soft_liu_west"), actions, seed=2)
    assert_same(v1, v0_cloud)
    assert gym.make("FourArm-v0", update=update).unwrapped.variant.fixed_particles is not None


def test_log_evidence_info_is_the_log_normaliser_of_the_cloud_before_the_step():
    """A 6-particle MZ-v1 cloud: ``info["log_evidence"]`` is ``log sum_m w_m P(outcome | particle_m + control)``
    with the weights and particles the belief held before the step (resampling or not), computed here."""
    env = gym.make("MZ-v1", n_particles=6, n_probes=SHORT)
    model = MachZehnder()
    _, info = env.reset(seed=3)
    assert info["log_evidence"] == 0.0
    for action in random_actions(env.action_space, SHORT, 5):
        belief = env.unwrapped.belief
        particles, weights = belief.particles[0].copy(), belief.weights[0].copy()
        _, _, _, _, info = env.step(action)
        probs = model.probabilities(particles + info["control"])[:, info["outcome"]]
        assert info["log_evidence"] == pytest.approx(np.log(weights @ probs), rel=1e-12)


def test_vector_env_seed_list_and_true_phase_options():
    envs = gym.make_vec("FourArm-v0", num_envs=2, vectorization_mode="vector_entry_point")
    truths = np.array([[0.5, 1.0, 1.5], [2.0, 2.5, 3.0]])
    _, info = envs.reset(seed=[4, 9], options={"true_phase": truths})
    np.testing.assert_array_equal(info["true_phase"], truths)
    single = gym.make("FourArm-v0")
    _, single_info = single.reset(seed=9, options={"true_phase": truths[1]})
    np.testing.assert_array_equal(info["estimate"][1], single_info["estimate"])
    with pytest.raises(ValueError, match="expected 2 seeds"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="true_phase must have shape"):
        envs.reset(options={"true_phase": np.ones((3, 3))})


# -- reward and observation --------------------------------------------------------------------------
@cases
def test_return_equals_trace_drop(case):
    env = make(case, n_probes=SHORT)
    belief = env.unwrapped.engine.belief
    env.reset(seed=5)
    trace_0 = np.trace(belief.covariance[0])
    total = 0.0
    for action in random_actions(env.action_space, SHORT, 4):
        _, reward, terminated, _, _ = env.step(action)
        total += reward
    assert terminated
    assert total == pytest.approx(trace_0 - np.trace(belief.covariance[0]), abs=1e-12)


@cases
def test_observation_layout_matches_belief(case):
    env = make(case, n_probes=SHORT)
    belief = env.unwrapped.engine.belief
    k = env.unwrapped.variant.family.n_phases
    iu = np.triu_indices(k)
    obs, info = env.reset(seed=6)
    for step, action in enumerate(random_actions(env.action_space, SHORT, 5), start=1):
        obs, _, _, _, info = env.step(action)
        assert obs.dtype == np.float32 and obs.shape == (2 * k + 1 + k * (k - 1) // 2,)
        assert env.observation_space.contains(obs)
        np.testing.assert_allclose(obs[:k], belief.mean[0], rtol=1e-6, atol=1e-6)
        assert obs[k] == np.float32(step / SHORT)
        np.testing.assert_allclose(obs[k + 1:], belief.covariance[0][iu], rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(info["estimate"], belief.mean[0])


@cases
def test_info_has_the_keys_of_the_env_card(case):
    env = make(case, n_probes=SHORT)
    _, info = env.reset(seed=8)
    card_keys = card_info_keys(env)
    assert {"true_phase", "estimate", "qloss", "outcome", "probes_used"} <= card_keys
    assert set(info) == card_keys
    assert info["outcome"] == -1 and info["probes_used"] == 0
    _, _, _, _, info = env.step(env.action_space.sample())
    assert set(info) == card_keys
    error = info["estimate"] - info["true_phase"]
    if env.unwrapped.variant.circular:  # the wrapped squared error (docs/design.md §16)
        error = wrap(error)
    assert info["qloss"] == pytest.approx(np.sum(error**2))
    assert 0 <= info["outcome"] < env.unwrapped.variant.family.n_outcomes
    assert info["probes_used"] == 1 and info["belief_fallback"] is False


# -- input validation --------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["MZ-v0", "FourArm-v0"])
def test_bad_actions_raise_value_error_naming_the_problem(env_id):
    env = gym.make(env_id).unwrapped
    k = env.action_space.shape[0]
    env.reset(seed=0)
    bad = {
        "NaN": np.full(k, np.nan),
        "infinite": np.full(k, np.inf),
        r"\[-1, 1\]": np.full(k, 1.5),
        "shape": np.zeros(k + 1),
    }
    for message, action in bad.items():
        with pytest.raises(ValueError, match=message):
            env.step(action)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((1, k)))
    # nothing was consumed by the rejected actions
    assert env.engine.probes_used[0] == 0


def test_bad_vector_actions_raise_before_any_state_changes():
    envs = gym.make_vec("FourArm-v0", num_envs=2, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    before = envs.unwrapped.engine.belief.weights.copy()
    bad_actions = {"NaN": np.full((2, 3), np.nan), "shape": np.zeros(3), r"\[-1, 1\]": -np.full((2, 3), 2.0)}
    for message, action in bad_actions.items():
        with pytest.raises(ValueError, match=message):
            envs.step(action)
    np.testing.assert_array_equal(envs.unwrapped.engine.belief.weights, before)
    assert envs.unwrapped.engine.probes_used.tolist() == [0, 0]


def test_step_before_reset_and_after_the_end_raise():
    env = gym.make("MZ-v0", n_probes=1).unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1))
    env.reset(seed=0)
    env.step(np.zeros(1))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1))


@pytest.mark.parametrize("env_id", ["MZ-v0", "FourArm-v0"])
def test_unknown_kwarg_lists_the_valid_ones(env_id):
    with pytest.raises(TypeError, match=r"unknown kwarg.*n_probes.*update.*device"):
        gym.make(env_id, n_prob=10)
    with pytest.raises(TypeError, match=r"unknown kwarg.*n_particles"):
        gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", particle=10)


def test_fourarm_has_no_phase_range():
    with pytest.raises(TypeError, match="phase_range"):
        gym.make("FourArm-v0", phase_range="full")


@pytest.mark.parametrize(
    "env_id, kwarg, value, listed",
    [
        ("FourArm-v0", "update", "magic", "likelihood"),
        ("MZ-v0", "update", "magic", "likelihood"),
        ("FourArm-v0", "device", "perfect", "ideal"),
        ("MZ-v0", "device", 3, "ideal"),
        ("FourArm-v0", "particles", "sobol", "grid"),
        ("MZ-v0", "particles", "sobol", "random"),
        ("MZ-v0", "phase_range", "quarter", "full"),
    ],
)
def test_unknown_variant_value_lists_the_valid_ones(env_id, kwarg, value, listed):
    with pytest.raises(ValueError, match=rf"{kwarg}.*valid.*{listed}"):
        gym.make(env_id, **{kwarg: value})


def test_unknown_render_mode_lists_the_valid_ones():
    # constructed directly: gym.make would warn about the mode (or wrap "human") before the env sees it
    with pytest.raises(ValueError, match=r"render_mode.*valid.*rgb_array"):
        interferometer_gym.envs.MZEnv(render_mode="ansi")
    with pytest.raises(ValueError, match=r"render_mode.*valid.*rgb_array"):
        interferometer_gym.envs.FourArmVectorEnv(2, render_mode="human")


@pytest.mark.parametrize("kwargs, message", [
    ({"n_particles": 1}, "n_particles"),
    ({"n_particles": 100.5}, "n_particles"),
    ({"particles": "grid", "n_particles": 1001}, "n_particles"),
    ({"n_probes": 0}, "n_probes"),
    ({"update_options": {"smoothing": 1}}, "options"),
])
def test_bad_numeric_kwargs_raise(kwargs, message):
    with pytest.raises((TypeError, ValueError), match=message):  # TypeError: a float where an int belongs
        gym.make("FourArm-v0", **kwargs)


# -- the truth ----------------------------------------------------------------------------------------
@cases
def test_true_phase_option_fixes_the_truth(case):
    env = make(case, n_probes=SHORT)
    k = env.action_space.shape[0]
    truth = np.linspace(0.4, 1.2, k)
    _, info = env.reset(seed=1, options={"true_phase": truth})
    np.testing.assert_array_equal(info["true_phase"], truth)
    drift = env.unwrapped.engine.drift  # a drifting truth starts there and walks (docs/design.md §18)
    for action in random_actions(env.action_space, 3, 0):
        before = info["true_phase"]
        _, _, _, _, info = env.step(action)
        if drift is None:
            np.testing.assert_array_equal(info["true_phase"], truth)
        else:
            assert np.all(info["true_phase"] != before) and np.all(np.abs(info["true_phase"] - before) < 8 * drift)
    _, info = env.reset(seed=1)  # without the option the truth is drawn again
    assert not np.array_equal(info["true_phase"], truth)


@pytest.mark.parametrize("env_id", ["MZ-v0", "FourArm-v0"])
def test_bad_true_phase_raises(env_id):
    env = gym.make(env_id)
    k = env.action_space.shape[0]
    for truth, message in [(np.full(k, -0.1), "outside"), (np.full(k, 7.0), "outside"),
                           (np.full(k, np.nan), "finite"), (np.zeros(k + 1), "shape")]:
        with pytest.raises(ValueError, match=message):
            env.reset(options={"true_phase": truth})
    with pytest.raises(ValueError, match="true_phase"):
        env.reset(options={"truth": np.zeros(k)})


def test_mz_true_phase_is_an_array_like_an_action():
    """A number is refused as a truth as it is as an action (shape (1,)), for the single and the vector env."""
    env = gym.make("MZ-v0")
    _, info = env.reset(seed=0, options={"true_phase": [1.25]})
    np.testing.assert_array_equal(info["true_phase"], [1.25])
    with pytest.raises(ValueError, match=r"true_phase must have shape \(1,\).*got shape \(\) \(a number: pass "
                                         r"\[1.25\]"):
        env.reset(seed=0, options={"true_phase": 1.25})
    with pytest.raises(ValueError, match=r"action must have shape \(1,\), got \(\)"):
        env.step(0.5)
    envs = gym.make_vec("MZ-v0", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match=r"true_phase must have shape \(1,\) \(one truth for every env\)"):
        envs.reset(seed=0, options={"true_phase": 1.25})


def test_mz_full_box_excludes_two_pi():
    """MZ's full range is [0, 2 pi): 2 pi is the phase 0, outside the box; just below it and 0 are inside."""
    env = gym.make("MZ-v0")
    with pytest.raises(ValueError, match=r"true_phase \[6.28318531\] lies outside the estimation box \[0, 6.28319\); "
                                         r"the box is one period"):
        env.reset(seed=0, options={"true_phase": [2 * np.pi]})
    for inside in (0.0, np.nextafter(2 * np.pi, 0.0)):
        _, info = env.reset(seed=0, options={"true_phase": [inside]})
        assert info["true_phase"][0] == inside
    half = gym.make("MZ-v0", phase_range="half")  # [0, pi] keeps both ends
    half.reset(seed=0, options={"true_phase": [np.pi]})


# -- estimation works ---------------------------------------------------------------------------------
def test_fourarm_random_feedback_strict_mean_qloss_near_the_bound():
    """48 truths in [0.3, pi - 0.3]^3, random controls, likelihood update: strict-mean Qloss at
    N = 100 below 3 x 2.5 / N (random feedback reaches about 1.8 x the bound)."""
    n_truths, n_probes = 48, 100
    envs = gym.make_vec("FourArm-v0", num_envs=n_truths, vectorization_mode="vector_entry_point")
    rng = np.random.default_rng(2024)
    truths = rng.uniform(0.3, np.pi - 0.3, (n_truths, 3))
    envs.reset(seed=100, options={"true_phase": truths})
    for _ in range(n_probes):
        _, _, terminated, _, info = envs.step(rng.uniform(-1.0, 1.0, (n_truths, 3)))
    assert terminated.all()
    np.testing.assert_array_equal(info["true_phase"], truths)
    bound = envs.unwrapped.bound / n_probes
    strict_mean = info["qloss"].mean()
    assert strict_mean < 3 * bound, f"strict-mean Qloss {strict_mean:.4f} = {strict_mean / bound:.2f} x bound"


def test_threaded_kernels_of_a_large_batch_equal_the_serial_ones(monkeypatch):
    """Big batches run the threaded kernels (``likelihoods.PARALLEL_MIN_PARTICLES``): still bit for bit."""
    from interferometer_gym import likelihoods

    monkeypatch.setattr(likelihoods, "PARALLEL_MIN_PARTICLES", 2000)  # the vector env threads, single envs do not
    assert_vector_equals_single(("FourArm-v0", {}), n_envs=3, n_probes=SHORT, seed=40)
    assert_vector_equals_single(("MZ-v0", {}), n_envs=3, n_probes=SHORT, seed=41)
