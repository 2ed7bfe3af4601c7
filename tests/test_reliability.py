"""Issue 12, classes 1, 2 and 6: no half-done state after an error, no silent coercion, clear input-type errors.

The examples of the issue, then more of each class; the validators' own properties first.
"""

from __future__ import annotations

import argparse
import inspect
import math
import tracemalloc
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scripting import assert_clean_error, run_script

from baselines.cem import CEMConfig
from baselines.ppo import PPOConfig
from interferometer_gym.envs import FourArmEnv
from interferometer_gym.envs.config import ENV_KINDS, EnvConfig
from interferometer_gym.envs.engine import MAX_MEMORY_BYTES, check_engine_size, engine_bytes
from interferometer_gym.envs.variants import make_variant
from interferometer_gym.evaluation import draw_truths, rollout_qloss
from interferometer_gym.families import family_spec
from interferometer_gym.physics import MachZehnder
from interferometer_gym.validation import (
    check_array,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_mapping,
    check_positive_int,
    check_seed,
    cli_type,
)

FOURARM = "FourArm-v0"
SMALL = {"n_particles": 64, "n_probes": 5}


def make_vec(num_envs: int = 4, env_id: str = FOURARM, **kwargs):
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **{**SMALL, **kwargs})


def engine_state(env) -> dict[str, np.ndarray]:
    """Everything a reset or step may change: truths, beliefs, counters, generators."""
    inner = env.unwrapped if hasattr(env, "unwrapped") else env
    engine = inner.engine
    rngs = inner.rngs if hasattr(inner, "rngs") else [inner.np_random]
    return {"true_phase": engine.true_phase.copy(), "particles": engine.belief.particles.copy(),
            "weights": engine.belief.weights.copy(), "probes_used": engine.probes_used.copy(),
            "rngs": [str(rng.bit_generator.state) for rng in rngs]}


def assert_same_state(before: dict, after: dict) -> None:
    assert before.keys() == after.keys()
    for key, value in before.items():
        np.testing.assert_array_equal(value, after[key], err_msg=key)


# -- the validators ---------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(st.integers(-10**12, 10**12), st.integers(-5, 5))
def test_check_int_keeps_integers_in_range_and_refuses_the_others(value, low):
    if value >= low:
        assert check_int("n", value, low=low) == value and type(check_int("n", np.int64(value), low=low)) is int
    else:
        with pytest.raises(ValueError, match=f"n must be an integer >= {low}"):
            check_int("n", value, low=low)


@pytest.mark.parametrize("value", [True, False, np.bool_(True), 2.0, 1.5, "3", None, [1], np.float64(2.0), 1 + 0j])
def test_check_int_refuses_every_non_integer_naming_the_argument(value):
    with pytest.raises(TypeError, match="n_probes must be an integer"):
        check_positive_int("n_probes", value)


@pytest.mark.parametrize("value", ["no", "False", "True", "", 0, 1, float("nan"), None, [True]])
def test_check_bool_refuses_what_truthiness_would_read(value):
    with pytest.raises(TypeError, match="resample must be True or False"):
        check_bool("resample", value)


def test_check_bool_takes_bools_and_none_where_allowed():
    assert check_bool("x", np.bool_(False)) is False and check_bool("x", True) is True
    assert check_bool("x", None, allow_none=True) is None


@settings(max_examples=60, deadline=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10)))
def test_check_float_accepts_exactly_the_finite_numbers_in_range(value):
    inside = math.isfinite(value) and 0.0 < value <= 1.0
    if inside:
        assert check_float("visibility", value, 0.0, 1.0, low_open=True) == float(value)
    else:
        with pytest.raises(ValueError, match=r"visibility must be a finite number in \(0.0, 1.0\]"):
            check_float("visibility", value, 0.0, 1.0, low_open=True)


@pytest.mark.parametrize("value", [True, "0.5", None, 1j, [0.5], np.array(0.5)])
def test_check_float_refuses_non_numbers(value):
    with pytest.raises(TypeError, match="margin must be a finite number"):
        check_float("margin", value)


@pytest.mark.parametrize("value, kind", [
    ([0.1, 0.2 + 1j], "complex"), ([True, False], "bools"), (["0.1", "0.2"], "strings"),
    ([object(), 1.0], "objects"), ([None, 0.1], "None"),
])
def test_check_array_refuses_what_numpy_would_coerce(value, kind):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning either: refused before any conversion
        with pytest.raises(TypeError, match=f"action must hold.*{kind}"):
            check_array("action", value)


def test_check_array_checks_shape_finiteness_and_raggedness():
    np.testing.assert_array_equal(check_array("x", [1, 2]), [1.0, 2.0])
    with pytest.raises(ValueError, match=r"x must have shape \(3,\)"):
        check_array("x", [1.0, 2.0], shape=(3,))
    with pytest.raises(ValueError, match="x must be finite"):
        check_array("x", [1.0, np.inf])
    with pytest.raises(ValueError, match="x must be a rectangular array"):
        check_array("x", [[1.0], [1.0, 2.0]])


def test_check_choice_mapping_and_seed():
    assert check_choice("reward", "trace", ("trace", "log_trace")) == "trace"
    for bad in ("Trace", None, ["trace"], 1):
        with pytest.raises(ValueError, match=r"unknown reward .*; valid: \['log_trace', 'trace'\]"):
            check_choice("reward", bad, ("trace", "log_trace"))
    assert check_mapping("update_options", None) == {}
    for bad in ("abc", [("a", 1)], 3):
        with pytest.raises(TypeError, match="update_options must be a mapping"):
            check_mapping("update_options", bad)
    with pytest.raises(TypeError, match="keys must be strings"):
        check_mapping("options", {1: 2})
    assert check_seed("seed", None) is None and check_seed("seed", np.uint8(3)) == 3
    for bad, error in ((-1, ValueError), (1.5, TypeError), ("1", TypeError), (True, TypeError)):
        with pytest.raises(error, match="seed must be an integer >= 0"):
            check_seed("seed", bad)


@pytest.mark.parametrize("text, message", [("0", "must be an integer >= 1, got 0"), ("1.5", "must be an integer"),
                                           ("x", "must be an integer, got 'x'"), ("-3", ">= 1")])
def test_cli_type_words_errors_for_argparse(text, message):
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        cli_type(check_positive_int)(text)
    assert cli_type(check_positive_int)("7") == 7
    with pytest.raises(argparse.ArgumentTypeError, match="must be a finite number, got nan"):
        cli_type(check_float, float)("nan")


# -- class 1: an error leaves the object as it was -------------------------------------------------
def test_vector_reset_with_a_bad_truth_in_row_3_leaves_rows_0_to_2_untouched():
    """The issue's example: rows 0-2 used to get the new truth but keep their old belief and counter."""
    envs, control = make_vec(), make_vec()
    for env in (envs, control):
        env.reset(seed=0)
        env.step(np.zeros((4, 3)))
    before = engine_state(envs)
    with pytest.raises(ValueError, match=r"true_phase \[9. 9. 9.\] \(env 3\) lies outside the estimation box"):
        envs.reset(seed=1, options={"true_phase": [[0.5] * 3] * 3 + [[9.0] * 3]})
    assert_same_state(before, engine_state(envs))
    action = np.full((4, 3), 0.3)
    for got, want in zip(envs.step(action), control.step(action), strict=True):
        if isinstance(got, dict):
            assert got.keys() == want.keys() and all(np.array_equal(got[k], want[k]) for k in got)
        else:
            np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("seed, options", [
    (1.5, None), ([1, 2, "3", 4], None), ([1, 2], None), (-1, None), (None, {"reset_mask": [True] * 4}),
    (None, {"reset_mask": np.array([True, False, True])}), (None, {"reset_mask": np.zeros(4, dtype=bool)}),
    (None, {"true_phase": 0.5}), (None, {"true_phase": [[0.5, np.nan, 0.5]] * 4}), (3, {"bogus": 1}),
    (3, "options"), (3, {"true_phase": ["a", "b", "c"]}), (3, {"true_phase": [[0.5] * 3] * 5}),
])
def test_a_refused_vector_reset_changes_nothing(seed, options):
    envs = make_vec()
    envs.reset(seed=0)
    envs.step(np.zeros((4, 3)))
    before = engine_state(envs)
    with pytest.raises((TypeError, ValueError)):
        envs.reset(seed=seed, options=options)
    assert_same_state(before, engine_state(envs))


@pytest.mark.parametrize("seed, options", [
    (5, {"true_phase": [9.0, 9.0, 9.0]}), (5, {"true_phase": 0.5}), (5, {"bogus": 1}), (5, "x"), (1.5, None),
    ("5", None), (-2, None), (True, None), (5, {"true_phase": [0.5, None, 0.5]}),
])
def test_a_refused_single_reset_keeps_the_episode_and_the_generator(seed, options):
    """The issue's example: the single env used to keep its old episode with a reseeded generator."""
    env, control = gym.make(FOURARM, **SMALL), gym.make(FOURARM, **SMALL)
    for e in (env, control):
        e.reset(seed=3)
        e.step(np.zeros(3))
    before = engine_state(env)
    with pytest.raises((TypeError, ValueError)):
        env.reset(seed=seed, options=options)
    assert_same_state(before, engine_state(env))
    got, want = env.step(np.full(3, 0.2)), control.step(np.full(3, 0.2))
    np.testing.assert_array_equal(got[0], want[0])
    assert got[1] == want[1] and got[4]["qloss"] == want[4]["qloss"]


def test_a_refused_step_changes_nothing_in_any_autoreset_mode():
    for mode in ("NextStep", "SameStep", "Disabled"):
        envs = make_vec(autoreset_mode=mode)
        envs.reset(seed=0)
        before = engine_state(envs)
        for bad in (np.full((4, 3), 2.0), np.zeros((3, 3)), np.full((4, 3), 0.1 + 1j), [[None] * 3] * 4):
            with pytest.raises((TypeError, ValueError)):
                envs.step(bad)
            assert_same_state(before, engine_state(envs))


# -- class 2: no silent coercion ---------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, error, name", [
    ({"resample": "no"}, ValueError, "resample"), ({"resample": "False"}, ValueError, "resample"),  # names only
    ({"resample": float("nan")}, TypeError, "resample"), ({"resample": 1}, TypeError, "resample"),
    ({"n_probes": True}, TypeError, "n_probes"), ({"n_probes": 5.0}, TypeError, "n_probes"),
    ({"n_particles": "100"}, TypeError, "n_particles"), ({"n_particles": False}, TypeError, "n_particles"),
    ({"update": "learned", "n_particles": -5}, ValueError, "n_particles"),
    ({"update": "learned", "particles": "bogus"}, ValueError, "particles 'bogus'"),
    ({"update": "learned", "n_particles": 500}, ValueError, "n_particles=500"),
    ({"update": "learned", "particles": "calibration", "resample": True}, ValueError, "resample=True"),
    ({"update": "likelihood", "particles": "calibration"}, ValueError, "particles 'calibration'"),
    ({"update": "frequency", "resample": True}, ValueError, "resample=True"),
    ({"update": "frequency", "resample": False}, ValueError, "resample=False"),
    ({"update_options": "abc"}, TypeError, "update_options must be a mapping"),
    ({"update_options": ["smoothing"]}, TypeError, "update_options must be a mapping"),
    ({"update": "frequency", "update_options": {"smoothing": "0.1"}}, TypeError, "smoothing"),
    ({"update": "learned", "update_options": {"seed": 1.0}}, TypeError, "seed"),
    ({"update": "learned", "update_options": {"interpolation": "cubic"}}, ValueError, "interpolation"),
    ({"reward": "Trace"}, ValueError, "reward"), ({"observation": None}, ValueError, "observation"),
])
def test_fourarm_kwargs_are_checked_never_coerced(kwargs, error, name):
    with pytest.raises(error, match=name):
        gym.make(FOURARM, n_probes=5, **kwargs)


@pytest.mark.parametrize("kwargs, error, name", [
    ({"visibility": "0.9"}, TypeError, "visibility"), ({"visibility": float("nan")}, ValueError, "visibility"),
    ({"visibility": 1.5}, ValueError, "visibility"), ({"visibility": True}, TypeError, "visibility"),
    ({"update": "learned", "device": "imperfect", "visibility": 0.9}, ValueError, "visibility=0.9"),
    ({"phase_range": 1}, ValueError, "phase_range"),
])
def test_mz_kwargs_are_checked_never_coerced(kwargs, error, name):
    with pytest.raises(error, match=name):
        gym.make("MZ-v0", n_probes=5, **kwargs)


@pytest.mark.parametrize("num_envs, error", [(True, TypeError), (2.0, TypeError), ("2", TypeError), (0, ValueError)])
def test_num_envs_is_a_positive_integer(num_envs, error):
    with pytest.raises(error, match="num_envs must be an integer >= 1"):
        make_vec(num_envs)


def test_kwargs_a_variant_uses_are_still_taken():
    assert make_variant("FourArm", update="surrogate", n_particles=27, particles="grid").n_particles == 27
    assert make_variant("MZ", update="likelihood", device="imperfect", visibility=0.9).proxy.model.visibility == 0.9
    learned = make_variant("FourArm", update="learned")
    assert learned.n_particles == 1000 and not learned.resample  # the defaults: the grid, no resampling


@pytest.mark.parametrize("env_id, kwargs", [
    (FOURARM, {"update": "learned"}), (FOURARM, {"update": "frequency"}),
    ("MZ-v0", {"update": "learned", "phase_range": "half"}),
])
def test_the_table_updates_particles_are_the_calibration_grid_or_a_cloud(env_id, kwargs):
    """``particles="random"`` (once ignored silently by the table updates) now moves their cloud: it is taken,
    resampled, and reads the table between grid points; the version's default stays the calibration grid on v0
    (the paper) and is the cloud on v1."""
    calibration = gym.make(env_id, n_probes=5, **kwargs).unwrapped.variant
    assert calibration.fixed_particles is not None and calibration.resample is None
    assert calibration.info["particles"] == "calibration" and calibration.info["interpolation"] == "nearest"
    cloud = gym.make(env_id, n_probes=5, particles="random", n_particles=300, **kwargs).unwrapped.variant
    assert cloud.fixed_particles is None and cloud.n_particles == 300 and cloud.resample == "liu_west"
    assert cloud.info["interpolation"] == "linear"
    v1 = gym.make(env_id.replace("-v0", "-v1"), n_probes=5, **kwargs).unwrapped.variant
    assert v1.fixed_particles is None and v1.resample == "soft_liu_west" and v1.info["particles"] == "random"
    with pytest.raises(ValueError, match=r"does not use the env kwarg\(s\) n_particles=300"):
        gym.make(env_id, n_probes=5, particles="calibration", n_particles=300, **kwargs)


def test_the_envs_defaults_are_make_variants_defaults():
    """make_variant refuses an unused kwarg that differs from its own default: the env config's defaults (what the
    envs pass) must be the same ones."""
    defaults = inspect.signature(make_variant).parameters
    compared = 0
    for kind in ENV_KINDS:
        for name, default in EnvConfig.defaults(kind).items():
            if name in ("update", "device", "n_particles", "particles", "resample", "visibility", "update_options"):
                assert default == defaults[name].default, (kind, name)
                compared += 1
    assert compared == 6 * len(ENV_KINDS) + 1  # visibility: MZ only


@pytest.mark.parametrize("kwargs, name", [({"repetitions": True}, "repetitions"), ({"repetitions": 0}, "repetitions"),
                                          ({"batch_size": 2.0}, "batch_size"), ({"seed": -1}, "seed"),
                                          ({"n_probes": "3"}, "n_probes"), ({"env_kwargs": "abc"}, "env_kwargs"),
                                          ({"truths": [["a"]]}, "truths")])
def test_evaluation_arguments_are_checked(kwargs, name):
    class Still:  # a valid policy, so that only the argument under test is wrong
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(obs), 1), dtype=np.float32), state

    args = {"agent": Still(), "env_id": "MZ-v0", "env_kwargs": {}, "truths": [[0.5]], "repetitions": 1, "seed": 0,
            "n_probes": 2, **kwargs}
    with pytest.raises((TypeError, ValueError), match=name):
        rollout_qloss(**args)


def test_draw_truths_checks_its_arguments():
    family = family_spec("MZ").at("half")
    for kwargs, name in (({"n_truths": True}, "n_truths"), ({"seed": 1.5}, "seed"), ({"margin": "0.1"}, "margin")):
        with pytest.raises((TypeError, ValueError), match=name):
            draw_truths(family, **{"n_truths": 2, "seed": 0, **kwargs})


@pytest.mark.parametrize("config, name", [
    (CEMConfig(population=True), "population"), (CEMConfig(episodes=2.0), "episodes"),
    (CEMConfig(sigma0=float("nan")), "sigma0"), (CEMConfig(extra_std=-1.0), "extra_std"),
    (CEMConfig(elite_fraction="0.1"), "elite_fraction"), (CEMConfig(hidden=0), "hidden"),
    (PPOConfig(num_envs=0), "num_envs"), (PPOConfig(learning_rate=0.0), "learning_rate"),
    (PPOConfig(gamma=1.5), "gamma"), (PPOConfig(use_sde="no"), "use_sde"), (PPOConfig(net_arch=[64, 0]), "net_arch"),
    (PPOConfig(vec_env="adapter"), "vec_env"), (PPOConfig(total_timesteps=-5), "total_timesteps"),
])
def test_baseline_configs_are_checked(config, name):
    with pytest.raises((TypeError, ValueError), match=name):
        config.validate()


@pytest.mark.parametrize("script, args, message", [
    ("train.py", ["--agent", "cem", "--budget", "-5", "--out", "unused"], "--budget: must be an integer >= 1"),
    ("loss_budget.py", ["--n-truths", "0"], "--n-truths: must be an integer >= 1, got 0"),
    ("evaluate.py", ["--agent", "zero", "--repetitions", "1.5"], "--repetitions: must be an integer, got '1.5'"),
])
@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
def test_scripts_refuse_bad_numbers_in_one_line(script, args, message):
    assert_clean_error(run_script(script, *args, timeout=120), message)


def test_a_type_error_from_the_library_is_a_one_line_script_error(tmp_path):
    result = run_script("evaluate.py", "--agent", "zero", "--env-kwargs", '{"n_particles": "x"}', "--out",
                        tmp_path / "r.json", timeout=120)
    assert_clean_error(result, "n_particles must be an integer >= 2, got 'x'")
    assert not (tmp_path / "r.json").exists()


# -- class 6: input types -------------------------------------------------------------------------------
@pytest.mark.parametrize("action, message", [
    (np.array([0.1, 0.2, 0.3 + 1j]), "complex"), ([True, False, True], "bools"), (["0.1", "0.2", "0.3"], "strings"),
    ([object(), 0.1, 0.2], "objects"), ([None, 0.1, 0.2], "None"), ("0.1", "strings"),
])
def test_non_real_actions_are_type_errors_naming_action(action, message):
    env, envs = gym.make(FOURARM, **SMALL), make_vec(1)
    env.reset(seed=0)
    envs.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: refused, not truncated
        with pytest.raises(TypeError, match=f"action must hold .*{message}"):
            env.step(action)
        with pytest.raises(TypeError, match=f"action must hold .*{message}"):
            envs.step([action] if np.ndim(action) else action)


def test_integer_actions_are_real_numbers():
    env = gym.make(FOURARM, **SMALL)
    env.reset(seed=0)
    assert env.step(np.array([0, 1, -1]))[4]["probes_used"] == 1


def test_vector_reset_type_errors_say_what_is_expected():
    envs = make_vec()
    with pytest.raises(TypeError, match=r"seed must be an int, None or a list of ints \(one per env\), got 1.5"):
        envs.reset(seed=1.5)
    with pytest.raises(ValueError, match=r"true_phase must have shape \(3,\) .* or \(4, 3\) \(one per env\)"):
        envs.reset(options={"true_phase": 0.5})
    with pytest.raises(TypeError, match="options must be a mapping"):
        envs.reset(options=[("true_phase", 0.5)])


def test_human_rendering_is_gymnasiums_wrapper_and_the_env_refuses_it_itself():
    """gym.make gives "human" Gymnasium's HumanRendering over the env's "rgb_array" (as for any env without a window
    of its own); without pygame the first reset says so. The env class itself refuses the mode, listing the valid
    ones. (The class metadata is a plain dict, which Gymnasium before 1.3, RLlib's, requires of gym.make.)"""
    from gymnasium.wrappers import HumanRendering

    assert isinstance(FourArmEnv.metadata, dict)
    for env_id in ("FourArm-v0", "MZ-v1"):
        with pytest.warns(UserWarning, match="HumanRendering"):
            env = gym.make(env_id, render_mode="human", n_probes=2)
        assert isinstance(env, HumanRendering) and env.unwrapped.render_mode == "rgb_array"
        try:
            import pygame  # noqa: F401
        except ImportError:
            with pytest.raises(gym.error.DependencyNotInstalled, match="pygame"):
                env.reset(seed=0)
    with pytest.raises(ValueError, match=r"unknown render_mode 'human'; valid: \['rgb_array'\]"):
        FourArmEnv(render_mode="human")
    assert gym.make(FOURARM, render_mode="rgb_array").metadata["render_modes"] == ["rgb_array"]


# -- issue 21, item 3: sizes bounded up front ------------------------------------------------------------------------
@pytest.mark.parametrize("env_id, num_envs, kwargs", [
    (FOURARM, None, {"n_particles": 10**9}),
    ("MZ-v0", None, {"n_particles": 10**9, "particles": "grid"}),  # refused before the grid is built
    (FOURARM, 10**8, {}),
    ("Interferometer-v0", 10**5, {"model": MachZehnder(), "low": 0.0, "high": np.pi, "n_particles": 10**5}),
])
def test_a_huge_env_is_refused_before_anything_is_allocated(env_id, num_envs, kwargs):
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"n_particles=\d+ x num_envs=\d+ .* need about \d+ bytes .* more than "
                                             r"max_memory_bytes=4294967296"):
            if num_envs is None:
                gym.make(env_id, **kwargs)
            else:
                gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2**24  # 16 MB: nothing of the size asked for


def test_max_memory_bytes_sets_the_limit_through_make_and_make_vec():
    """The limit is exactly the estimate's: one byte less refuses, the estimate itself passes; the default refuses
    one particle more than it allows, and a larger limit lets that through."""
    fam = family_spec("FourArm").at()
    need = engine_bytes(2, 100, fam.n_phases, fam.n_outcomes)
    with pytest.raises(ValueError, match=f"need about {need} bytes"):
        make_vec(2, n_particles=100, max_memory_bytes=need - 1)
    assert make_vec(2, n_particles=100, max_memory_bytes=need).unwrapped.engine.belief.particles.shape == (2, 100, 3)
    single = engine_bytes(1, 100, fam.n_phases, fam.n_outcomes)
    with pytest.raises(ValueError, match="max_memory_bytes"):
        gym.make(FOURARM, n_particles=100, max_memory_bytes=single - 1)
    gym.make(FOURARM, n_particles=100, max_memory_bytes=single).reset(seed=0)
    most = max(m for m in range(10**7, 2 * 10**7, 1000) if engine_bytes(1, m, 3, 10) <= MAX_MEMORY_BYTES)
    assert check_engine_size(1, most, fam, MAX_MEMORY_BYTES) == MAX_MEMORY_BYTES
    with pytest.raises(ValueError, match=f"n_particles={most + 1000} x num_envs=1"):
        check_engine_size(1, most + 1000, fam, MAX_MEMORY_BYTES)
    assert check_engine_size(1, most + 1000, fam, 2 * MAX_MEMORY_BYTES) == 2 * MAX_MEMORY_BYTES


def test_a_learned_update_is_sized_by_its_calibration_grid():
    """MZ's learned update has 200 particles (the calibration grid), not the n_particles default of 1000."""
    fam = family_spec("MZ").at()
    need = engine_bytes(3, 200, fam.n_phases, fam.n_outcomes)
    envs = make_vec(3, "MZ-v0", update="learned", n_particles=1000, max_memory_bytes=need)
    assert envs.unwrapped.engine.belief.particles.shape == (3, 200, 1)
    with pytest.raises(ValueError, match=r"n_particles=200 x num_envs=3"):
        make_vec(3, "MZ-v0", update="learned", n_particles=1000, max_memory_bytes=need - 1)


@pytest.mark.parametrize("value, error", [(True, TypeError), ("4GB", TypeError), (2.0**32, TypeError), (0, ValueError)])
def test_max_memory_bytes_is_a_positive_integer(value, error):
    with pytest.raises(error, match="max_memory_bytes must be an integer >= 1"):
        gym.make(FOURARM, max_memory_bytes=value)


def test_n_probes_is_bounded_by_the_int64_probe_counters():
    with pytest.raises(ValueError, match=r"n_probes must be an integer in \[1, 9223372036854775807\]"):
        gym.make(FOURARM, n_probes=2**63)
    env = gym.make(FOURARM, **{**SMALL, "n_probes": 2**63 - 1})
    env.reset(seed=0)
    obs, _, terminated, _, info = env.step(np.zeros(3))
    assert info["probes_used"] == 1 and not terminated and 0.0 < obs[3] < 1e-18


@pytest.mark.parametrize("num_envs, n_particles", [(8, 2000), (1, 20000)])
def test_the_size_estimate_bounds_what_an_env_allocates(num_envs, n_particles):
    """The peak memory of building, resetting and stepping an env (the compiled FourArm kernels, and a user MZ
    model through NumPy) lies under :func:`engine_bytes`."""
    class UserMZ(MachZehnder):
        pass

    def run(env_id: str, size: int, **kwargs: Any) -> None:
        envs = gym.make_vec(env_id, num_envs=num_envs, n_particles=size, vectorization_mode="vector_entry_point",
                            **kwargs)
        envs.reset(seed=0)
        for _ in range(20):
            envs.step(envs.action_space.sample())

    for env_id, kwargs, fam in ((FOURARM, {}, family_spec("FourArm").at()),
                                ("Interferometer-v0", {"model": UserMZ(), "low": 0.0, "high": np.pi},
                                 family_spec("MZ").at()),
                                ("MZ-v2", {}, family_spec("MZ").at()),  # the circle's grid
                                ("MZ-v2", {"particles": "random"}, family_spec("MZ").at())):  # the wrapping move
        run(env_id, 50, **kwargs)  # untraced: the kernels' first compilation or cache load allocates, once
        tracemalloc.start()
        try:
            run(env_id, n_particles, **kwargs)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        circular = env_id == "MZ-v2"
        assert peak <= engine_bytes(num_envs, n_particles, fam.n_phases, fam.n_outcomes, circular), env_id
