"""Evaluation protocol: shipped truths, rollouts, metrics, results schema, leaderboard."""

from __future__ import annotations

import copy
import json
import math
import statistics
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from interferometer_gym.evaluation import (
    EVALUATION_SEED,
    SCHEMA_VERSION,
    TRUTHS_SEED,
    agent_env_kwargs,
    evaluate,
    generate_truths,
    load_results,
    protocol_truths,
    rollout_info,
    rollout_qloss,
    save_results,
    summarise_curves,
    validate_results,
)

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).parent / "fixtures"
TINY = {"n_truths": 2, "repetitions": 3, "n_probes": 12}


class TrackingAgent:
    """A deterministic, observation-dependent policy: control ``c = -estimate / 2`` (FourArm)."""

    def __init__(self, **metadata):
        self.metadata = metadata or {"env_id": "FourArm-v0", "update": "likelihood", "device": "ideal"}

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        control = -0.5 * np.asarray(obs)[..., :3]  # in [-pi/2, 0]
        return (2.0 * (control + np.pi) / np.pi - 1.0).astype(np.float32), state


# -- truths ---------------------------------------------------------------------------------------
def test_truths_lie_in_the_protocol_boxes():
    core = protocol_truths("FourArm-v0", "core")
    assert core.shape == (100, 3) and core.min() >= 0.3 and core.max() <= math.pi - 0.3
    paper = protocol_truths("FourArm-v0", "paper")
    assert paper.shape == (100, 3) and paper.min() > 0.0 and paper.max() <= math.pi
    mz_full = protocol_truths("MZ-v0", "core")  # MZ default phase range is full
    assert mz_full.shape == (100, 1) and mz_full.min() >= 0.3 and mz_full.max() <= 2 * math.pi - 0.3
    assert mz_full.max() > math.pi  # really uses the full range
    mz_half = protocol_truths("MZ-v0", "core", "half")
    assert mz_half.min() >= 0.3 and mz_half.max() <= math.pi - 0.3
    assert not np.array_equal(generate_truths("MZ-v0/half/core", seed=TRUTHS_SEED + 1), mz_half)


@pytest.mark.parametrize("args", [("CartPole-v1", "core"), ("FourArm-v0", "fast"), ("FourArm-v0", "core", "full")])
def test_protocol_truths_rejects_unknown_names(args):
    with pytest.raises(ValueError, match=r"unknown|has no shipped truth set"):
        protocol_truths(*args)


# -- metrics --------------------------------------------------------------------------------------
def test_summarise_curves_matches_direct_computation():
    qloss = np.array([[[4.0, 1.0], [1.0, 0.5], [2.0, 30.0]],
                      [[1.0, 0.25], [3.0, 0.5], [8.0, 0.1]]])  # (2 truths, 3 reps, 2 probes)
    bound = 2.0
    curves = summarise_curves(qloss, bound)
    np.testing.assert_array_equal(curves["n"], [1, 2])
    paper = np.array([(2.0 + 3.0) / 2, (1.0 + 0.25) / 2])  # medians per truth, then mean
    strict = np.array([19.0 / 6, 32.35 / 6])
    np.testing.assert_allclose(curves["paper_metric"], paper)
    np.testing.assert_allclose(curves["strict_mean"], strict)
    np.testing.assert_allclose(curves["paper_metric_over_bound"], paper / np.array([2.0, 1.0]))
    np.testing.assert_allclose(curves["strict_mean_over_bound"], strict / np.array([2.0, 1.0]))
    # outliers: Qloss > 10 x bound / N = 20 (N = 1), 10 (N = 2)
    np.testing.assert_allclose(curves["outlier_rate"], [0.0, 1.0 / 6])


@settings(max_examples=25, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 4), st.integers(1, 5), st.integers(1, 6)),
              elements=st.floats(0.0, 100.0, allow_subnormal=False)), st.floats(0.1, 10.0))
def test_summarise_curves_properties(qloss, bound):
    curves = summarise_curves(qloss, bound)
    n = np.arange(1, qloss.shape[2] + 1)
    np.testing.assert_allclose(curves["strict_mean"], qloss.reshape(-1, qloss.shape[2]).mean(axis=0))
    np.testing.assert_allclose(curves["strict_mean_over_bound"] * bound / n, curves["strict_mean"])
    assert np.all((curves["outlier_rate"] >= 0) & (curves["outlier_rate"] <= 1))
    assert np.all(curves["paper_metric"] <= qloss.max(axis=(0, 1)) + 1e-12)


def test_strict_mean_se_matches_direct_computation():
    """SE with the truths fixed: sqrt(sum_i s_i^2 / R) / T, s_i^2 the sample variance of truth i's repetitions."""
    qloss = np.random.default_rng(7).exponential(size=(5, 4, 3)) ** 2  # heavy-tailed, like Qloss
    bound = 2.5
    curves = summarise_curves(qloss, bound)
    n_truths, repetitions, n_probes = qloss.shape
    for t in range(n_probes):
        variances = [statistics.variance(qloss[i, :, t]) for i in range(n_truths)]
        expected = math.sqrt(sum(variances) / repetitions) / n_truths
        assert curves["strict_mean_se"][t] == pytest.approx(expected, rel=1e-12)
        assert curves["strict_mean_over_bound_se"][t] == pytest.approx(expected * (t + 1) / bound, rel=1e-12)


def test_strict_mean_se_with_one_repetition_pools_all_runs_and_is_nan_for_a_single_run():
    qloss = np.random.default_rng(8).random((4, 1, 3))
    pooled = summarise_curves(qloss, 1.0)["strict_mean_se"]
    expected = [statistics.stdev(qloss[:, 0, t]) / math.sqrt(4) for t in range(3)]
    np.testing.assert_allclose(pooled, expected, rtol=1e-12)
    single = summarise_curves(qloss[:1], 1.0)
    assert np.all(np.isnan(single["strict_mean_se"])) and np.all(np.isnan(single["strict_mean_over_bound_se"]))
    np.testing.assert_array_equal(single["strict_mean"], qloss[0, 0])  # the other metrics stay defined
    with pytest.raises(ValueError, match="at least two runs"):
        evaluate(TrackingAgent(), "FourArm-v0", {"n_particles": 16}, "core", n_truths=1, repetitions=1, n_probes=2)


@settings(max_examples=25, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 4), st.integers(2, 5), st.integers(1, 4)),
              elements=st.floats(0.0, 100.0, allow_subnormal=False)), st.floats(0.1, 10.0), st.integers(0, 2**32 - 1))
def test_strict_mean_se_properties(qloss, scale, seed):
    se = summarise_curves(qloss, 1.0)["strict_mean_se"]
    assert np.all(se >= 0)
    # permuting the repetitions of each truth (the evaluation seed's part) changes nothing
    rng = np.random.default_rng(seed)
    permuted = np.stack([qloss[i, rng.permutation(qloss.shape[1])] for i in range(qloss.shape[0])])
    np.testing.assert_allclose(summarise_curves(permuted, 1.0)["strict_mean_se"], se, rtol=1e-9, atol=1e-12)
    # the SE has the units of Qloss
    np.testing.assert_allclose(summarise_curves(scale * qloss, 1.0)["strict_mean_se"], scale * se,
                               rtol=1e-9, atol=1e-12)
    # repetitions that all agree leave no uncertainty, however different the truths are
    same = np.repeat(qloss[:, :1], qloss.shape[1], axis=1)
    np.testing.assert_allclose(summarise_curves(same, 1.0)["strict_mean_se"], 0.0, atol=1e-9)  # mean's rounding


def test_summarise_curves_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        summarise_curves(np.ones((3, 4)), 1.0)
    with pytest.raises(ValueError, match="NaN"):
        summarise_curves(np.full((1, 1, 2), np.nan), 1.0)
    with pytest.raises(ValueError, match="bound"):
        summarise_curves(np.ones((1, 1, 2)), 0.0)


# -- rollouts and the protocol --------------------------------------------------------------------
def test_rollout_is_batch_independent_and_equals_single_envs():
    truths = protocol_truths("FourArm-v0", "core")[:2]
    kwargs = {"n_particles": 64}
    agent = TrackingAgent()
    a = rollout_qloss(agent, "FourArm-v0", kwargs, truths, 2, EVALUATION_SEED, n_probes=6, batch_size=4)
    b = rollout_qloss(agent, "FourArm-v0", kwargs, truths, 2, EVALUATION_SEED, n_probes=6, batch_size=3)
    assert a.shape == (2, 2, 6)
    np.testing.assert_array_equal(a, b)
    # episode e = truth * repetitions + repetition is a single env seeded EVALUATION_SEED + e
    env = gym.make("FourArm-v0", n_probes=6, **kwargs)
    obs, _ = env.reset(seed=EVALUATION_SEED + 3, options={"true_phase": truths[1]})
    single = []
    for _ in range(6):
        obs, _, _, _, info = env.step(agent.predict(obs)[0])
        single.append(info["qloss"])
    np.testing.assert_array_equal(a[1, 1], single)


def test_rollout_info_records_the_step_info_of_the_same_episodes():
    truths = protocol_truths("FourArm-v0", "core")[:2]
    kwargs = {"n_particles": 64}
    rec = rollout_info(TrackingAgent(), "FourArm-v0", kwargs, truths, 2, EVALUATION_SEED, n_probes=5,
                       batch_size=3, keys=("qloss", "control", "outcome", "estimate"))
    assert rec["control"].shape == rec["estimate"].shape == (2, 2, 5, 3) and rec["outcome"].shape == (2, 2, 5)
    np.testing.assert_array_equal(rec["qloss"], rollout_qloss(TrackingAgent(), "FourArm-v0", kwargs, truths, 2,
                                                              EVALUATION_SEED, n_probes=5))
    np.testing.assert_allclose(rec["qloss"], ((rec["estimate"] - truths[:, None, None]) ** 2).sum(-1))
    assert rec["outcome"].dtype.kind == "i" and rec["outcome"].min() >= 0 and rec["outcome"].max() <= 9
    assert np.all((rec["control"] >= -np.pi) & (rec["control"] <= 0))
    with pytest.raises(ValueError, match="unknown info key 'posterior'"):
        rollout_info(TrackingAgent(), "FourArm-v0", kwargs, truths, 1, EVALUATION_SEED, n_probes=2, keys=("posterior",))


def test_same_evaluation_twice_gives_identical_json():
    runs = [evaluate(TrackingAgent(), "FourArm-v0", {"n_particles": 64}, "core", **TINY) for _ in range(2)]
    for run in runs:
        validate_results(run)
        assert run.pop("wall_time_s") >= 0
    assert json.dumps(runs[0], sort_keys=True) == json.dumps(runs[1], sort_keys=True)
    assert runs[0]["seeds"] == {"truths": TRUTHS_SEED, "evaluation": EVALUATION_SEED}
    assert runs[0]["variant"] == {"update": "likelihood", "device": "ideal", "phase_range": "half",
                                  "env_kwargs": {"n_particles": 64}, "info": {}}
    assert sorted(runs[0]["summary"]) == ["10"] and len(runs[0]["curves"]["strict_mean"]) == 12
    assert runs[0]["schema_version"] == SCHEMA_VERSION and runs[0]["summary"]["10"]["strict_mean_over_bound_se"] > 0


def test_evaluation_seeds_are_disjoint_from_training_seeds():
    with pytest.raises(ValueError, match=r"10\*\*6|1000000"):
        evaluate(TrackingAgent(), "FourArm-v0", {"n_particles": 64}, "core", seed=123, **TINY)


@pytest.mark.parametrize("env_id, env_kwargs, metadata, field", [
    ("FourArm-v0", {}, {"env_id": "MZ-v0"}, "env_id"),
    ("FourArm-v0", {}, {"env_id": "FourArm-v0", "update": "learned"}, "update"),
    ("FourArm-v0", {}, {"env_id": "FourArm-v0", "device": "imperfect"}, "device"),
    ("MZ-v0", {"phase_range": "half"}, {"env_id": "MZ-v0", "phase_range": "full"}, "phase_range"),
    ("FourArm-v0", {"observation": "raw"}, {"env_id": "FourArm-v0", "observation": "log"}, "observation"),
    ("FourArm-v0", {"observation": "log"}, {"observation": "raw"}, "observation"),
    ("FourArm-v0", {"action": "relative"}, {"env_id": "FourArm-v0", "action": "absolute"}, "action"),
    ("interferometer_gym:FourArm-v0", {}, {"env_id": "interferometer_gym:MZ-v0"}, "env_id"),
])
def test_evaluator_refuses_agent_trained_for_another_variant(env_id, env_kwargs, metadata, field):
    with pytest.raises(ValueError, match=f"made for a different env or variant.*{field}"):
        evaluate(TrackingAgent(**metadata), env_id, {"n_particles": 16, **env_kwargs}, "core", **TINY)


def test_an_agent_of_one_env_version_is_evaluated_on_another():
    """A v0 agent acts on the v1 id (same spaces, physics and kwargs); the results record the id evaluated and pass
    the schema; an agent of another family is still refused on either version."""
    results = evaluate(TrackingAgent(env_id="FourArm-v0"), "FourArm-v1", {"n_particles": 16}, "core", **TINY)
    validate_results(results)
    assert results["env"] == "FourArm-v1"
    with pytest.raises(ValueError, match="env_id: made for 'MZ-v0', env has 'FourArm-v1'"):
        evaluate(TrackingAgent(env_id="MZ-v0"), "FourArm-v1", {"n_particles": 16}, "core", **TINY)


def test_evaluator_takes_the_gym_make_id_and_any_reward_mode():
    """The prefixed id of ``gym.make`` is the bare id of the metadata; the reward mode is not an acting mode."""
    agent = TrackingAgent(env_id="FourArm-v0", update="likelihood", observation="raw", action="absolute",
                          reward="log_trace")
    results = evaluate(agent, "interferometer_gym:FourArm-v0", {"n_particles": 16}, "core", **TINY)
    assert results["env"] == "FourArm-v0"


class RelativeAgent(TrackingAgent):
    """Acts in the log observation and relative action modes: always the offset +1 std."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        assert np.asarray(obs)[..., 4].min() < 0  # log sd(phi1): the raw layout has the variance there
        return np.ones((len(obs), 3), dtype=np.float32), state


def test_the_evaluator_builds_the_env_in_the_modes_the_agent_acts_in():
    modes = {"observation": "log", "action": "relative"}
    agent = RelativeAgent(env_id="FourArm-v0", reward="log_trace", **modes)
    assert agent_env_kwargs(agent, "FourArm-v0", {"n_particles": 16}) == {"n_particles": 16, **modes}
    results = evaluate(agent, "FourArm-v0", {"n_particles": 16}, "core", **TINY)
    assert results["variant"]["env_kwargs"] == {"n_particles": 16, **modes}
    assert results == evaluate(agent, "FourArm-v0", {"n_particles": 16, **modes}, "core", **TINY) | {
        "wall_time_s": results["wall_time_s"]}
    default_modes = TrackingAgent(env_id="FourArm-v0", observation="raw", action="absolute")
    assert agent_env_kwargs(default_modes, "FourArm-v0", {}) == {}  # the env's defaults are not spelled out
    with pytest.raises(ValueError, match="observation: made for 'log', env has 'raw'"):
        evaluate(agent, "FourArm-v0", {"n_particles": 16, "observation": "raw"}, "core", **TINY)


def test_evaluate_rejects_bad_protocol_sizes():
    with pytest.raises(ValueError, match="unknown protocol"):
        evaluate(TrackingAgent(), "FourArm-v0", protocol="quick")
    with pytest.raises(ValueError, match="repetitions"):
        evaluate(TrackingAgent(), "FourArm-v0", repetitions=31)
    with pytest.raises(ValueError, match="n_probes"):
        rollout_qloss(TrackingAgent(), "FourArm-v0", {"n_probes": 5}, np.ones((1, 3)), 1, EVALUATION_SEED)


# -- results files --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fixture_results():
    return load_results(FIXTURES / "fourarm_zero.json")


@pytest.mark.parametrize("mutate, message", [
    (lambda r: r.pop("curves"), "'curves' is a required property"),
    (lambda r: r["summary"]["100"].update(strict_mean="low"), "summary/100/strict_mean"),
    (lambda r: r.update(protocol="fast"), "at protocol"),
    (lambda r: r["seeds"].update(evaluation=5), "seeds/evaluation"),
    (lambda r: r["curves"]["paper_metric"].pop(), "curves/paper_metric has 99 entries"),
    (lambda r: r["summary"].pop("30"), "summary must hold"),
    (lambda r: r["summary"]["10"].pop("strict_mean_se"), "'strict_mean_se' is a required property"),
    (lambda r: r["curves"]["strict_mean_over_bound_se"].pop(), "curves/strict_mean_over_bound_se has 99 entries"),
])
def test_schema_rejects_malformed_results(fixture_results, mutate, message):
    broken = copy.deepcopy(fixture_results)
    mutate(broken)
    with pytest.raises(ValueError, match=message):
        validate_results(broken)


def test_schema_version_1_files_are_rejected_naming_the_version(tmp_path, fixture_results):
    old = copy.deepcopy(fixture_results)  # a version 1 file: no standard errors
    old["schema_version"] = 1
    for entry in (old["curves"], *old["summary"].values()):
        del entry["strict_mean_se"], entry["strict_mean_over_bound_se"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    with pytest.raises(ValueError, match=f"old.json is not a valid results file: schema_version is 1, .*"
                                         f"reads schema_version {SCHEMA_VERSION}"):
        load_results(tmp_path / "old.json")


def test_results_files_validate_on_write_and_read(tmp_path, fixture_results):
    path = save_results(fixture_results, tmp_path / "ok.json")
    assert load_results(path) == fixture_results
    with pytest.raises(FileExistsError, match="overwrite"):
        save_results(fixture_results, path)
    broken = dict(fixture_results, env="CartPole-v1")
    with pytest.raises(ValueError, match="results to save"):
        save_results(broken, tmp_path / "broken.json")
    (tmp_path / "bad.json").write_text(json.dumps(broken))
    with pytest.raises(ValueError, match=r"bad\.json is not a valid results file: at env"):
        load_results(tmp_path / "bad.json")
    (tmp_path / "garbage.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_results(tmp_path / "garbage.json")


def test_a_user_models_results_round_trip_into_the_leaderboard(tmp_path):
    """Results of a user model through Interferometer-v0 save, load and rank like a preset's."""
    from baselines import ZeroAgent
    from interferometer_gym.analysis.leaderboard import build
    from interferometer_gym.evaluation import draw_truths
    from interferometer_gym.physics import MachZehnder

    kwargs = {"model": MachZehnder(0.9), "low": 0.0, "high": np.pi}
    env = gym.make("Interferometer-v0", **kwargs)
    truths = draw_truths(env.unwrapped.variant.family, 2, seed=0)
    results = evaluate(ZeroAgent(env), "Interferometer-v0", kwargs, truths=truths, repetitions=2,
                       n_probes=10, agent_name="zero-user")
    env.close()
    assert (results["env"], results["variant"]["phase_range"]) == ("Interferometer-v0", "custom")
    path = save_results(results, tmp_path / "results" / "user.json")
    assert load_results(path) == json.loads(json.dumps(results))
    text, figure = build(tmp_path / "results", tmp_path / "lb.md", tmp_path / "lb.png")
    assert "## Interferometer-v0: update `likelihood`, device `ideal`, phase range `custom`, protocol `core`" in text
    assert "| 1 | zero-user |" in text and figure.exists()


@pytest.mark.parametrize("env_id, phase_range, problem", [
    ("Interferometer-v1", "my range", None),  # a user model's range has any name
    ("MZ-v1", "half", None),
    ("FourArm-v0", "full", "at variant/phase_range: 'full' is not one of \\['half'\\]"),  # no such FourArm range
    ("MZ-v0", "custom", "at variant/phase_range: 'custom' is not one of \\['full', 'half'\\]"),
    ("Interferometer-v0", "", "at variant/phase_range"),
    ("Interferometer-v9", "custom", "at env"),
])
def test_the_schema_holds_shipped_ids_to_their_phase_ranges_and_user_models_to_none(fixture_results, env_id,
                                                                                      phase_range, problem):
    results = copy.deepcopy(fixture_results)
    results["env"], results["variant"]["phase_range"] = env_id, phase_range
    if problem is None:
        validate_results(results)
    else:
        with pytest.raises(ValueError, match=problem):
            validate_results(results)


# -- the evaluator's inputs (issue 21, item 6) --------------------------------------------------------------
def test_interferometer_v0_without_truths_says_to_pass_truths():
    """It used to say "unknown env id" for an env id that exists."""
    from baselines import RandomAgent
    from interferometer_gym.physics import MachZehnder

    kwargs = {"model": MachZehnder(0.9), "low": 0.0, "high": np.pi}
    agent = RandomAgent(gym.make("Interferometer-v0", **kwargs).action_space, seed=0)
    with pytest.raises(ValueError, match=r"'Interferometer-v0' has no shipped truth set \(those exist for "
                                         r"\['FourArm-v0', 'FourArm-v1', 'MZ-v0', 'MZ-v1', 'MZ-v2'\]\); pass truths= "
                                         r"explicitly, e\.g\. truths=draw_truths\("):
        evaluate(agent, "Interferometer-v0", kwargs, repetitions=2, n_probes=3)


def test_a_non_interferometer_env_id_is_an_error_saying_so():
    """It used to be an AttributeError ('CartPoleEnv' object has no attribute 'variant')."""
    agent = TrackingAgent(env_id="CartPole-v1", observation="log")  # a mode the CartPole signature lacks
    message = r"'CartPole-v1' makes a CartPoleEnv, not an interferometer_gym env; the evaluator runs"
    with pytest.raises(ValueError, match=message):
        evaluate(agent, "CartPole-v1", n_truths=2, repetitions=1, n_probes=3)
    with pytest.raises(ValueError, match=message):
        rollout_qloss(agent, "CartPole-v1", {}, np.zeros((2, 4)), 1, EVALUATION_SEED, n_probes=3)


class ReturnsThis:
    def __init__(self, result):
        self.result = result

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.result(obs)


@pytest.mark.parametrize("result, message", [
    (lambda obs: None, r"returned None \(NoneType\)"),
    (lambda obs: np.zeros((obs.shape[0], 3)), r"returned an array of shape \(2, 3\) \(return \(actions, None\)"),
    (lambda obs: (np.zeros((obs.shape[0], 3)), None, None), "returned a 3-tuple"),
    (lambda obs: (None, None), r"returned \(None, state\)"),
])
def test_predict_must_return_actions_and_state(result, message):
    """``None`` or a bare array used to give "cannot unpack"."""
    with pytest.raises(TypeError, match=f"ReturnsThis.predict .*{message}"):
        rollout_qloss(ReturnsThis(result), "FourArm-v0", {}, protocol_truths("FourArm-v0", "core")[:2], 1,
                      EVALUATION_SEED, n_probes=2)
    ok = ReturnsThis(lambda obs: (np.zeros((obs.shape[0], 3)), None))
    assert rollout_qloss(ok, "FourArm-v0", {}, protocol_truths("FourArm-v0", "core")[:2], 1, EVALUATION_SEED,
                         n_probes=2).shape == (2, 1, 2)
