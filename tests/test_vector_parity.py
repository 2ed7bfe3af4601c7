"""The native vector env equals Gymnasium's ``SyncVectorEnv`` over single envs, bit for bit, in every
autoreset mode: observations, rewards, flags and the whole info dict (``_key`` masks, ``final_obs`` and
``final_info`` included), across episode ends, partial resets (``reset_mask``) and the reset options.
Also: what ``make_vec`` passes to the vector entry point, the vector classes' own docstring cards, and
clear errors for a bad ``autoreset_mode`` or ``reset_mask``.
"""

from __future__ import annotations

import pydoc

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import interferometer_gym
from interferometer_gym.envs import FourArmVectorEnv, InterferometerVectorEnv, MZVectorEnv
from interferometer_gym.envs.engine import OBSERVATIONS, REWARDS
from interferometer_gym.physics import MachZehnder

N_PROBES = 4
N_ENVS = 3

#: (env id, kwargs): both families, a user model, and the non-default reward, observation and action modes.
CASES = [
    ("MZ-v0", {}),
    ("FourArm-v0", {"n_particles": 300}),
    ("FourArm-v0", {"n_particles": 300, "reward": "log_posterior_mse", "observation": "log"}),
    ("Interferometer-v0", {"model": MachZehnder(0.9), "low": 0.0, "high": np.pi, "reward": "log_trace",
                           "observation": "log"}),
    ("MZ-v0", {"action": "relative"}),  # controls wrapped onto the whole circle
    ("FourArm-v0", {"n_particles": 300, "action": "relative", "observation": "log"}),  # controls clipped
    ("FourArm-v0", {"n_particles": 300, "truth_margin": 0.3}),  # truths drawn inside the box
    ("MZ-v1", {}),  # the robust filter (soft systematic Liu-West)
    ("FourArm-v1", {"n_particles": 300}),
    ("MZ-v2", {}),  # circular statistics, the exact grid posterior
    ("MZ-v2", {"particles": "random", "n_particles": 100, "reward": "log_posterior_mse", "observation": "log"}),
    ("MZ-v2", {"action": "relative", "reward": "log_qloss"}),
]
CASE_IDS = [f"{env_id}-{kw.get('reward', 'trace')}-{kw.get('observation', 'raw')}-{kw.get('action', 'absolute')}"
            f"-{kw.get('truth_margin', 0)}" for env_id, kw in CASES]
MODES = [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED]


def assert_identical(a, b, where: str = "") -> None:
    """Equality bit for bit of nested dicts/arrays, dtypes included; object arrays element by element."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{where}: keys {sorted(a)} != {sorted(b)}"
        for key in a:
            assert_identical(a[key], b[key], f"{where}/{key}")
    elif isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_identical(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert isinstance(b, np.ndarray) and b.dtype == object and a.shape == b.shape, where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert (x is None) == (y is None), f"{where}[{i}]"
            if x is not None:
                assert_identical(x, y, f"{where}[{i}]")
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype, f"{where}: dtype {a.dtype} != {b.dtype}"
        np.testing.assert_array_equal(a, b, err_msg=where)


def run_script(envs: gym.vector.VectorEnv, mode: AutoresetMode, n_steps: int, seed: int) -> list:
    """Everything ``envs`` returns over a fixed script of resets (full, partial, with a truth) and steps."""
    rng = np.random.default_rng(seed)
    k = envs.single_action_space.shape[0]
    truth = np.full(k, 0.4 * np.pi)
    record = [envs.reset(seed=seed)]
    finished = np.zeros(envs.num_envs, dtype=bool)
    for t in range(n_steps):
        if t == 2:  # staggers the episode ends: rows 0 and 2 restart now, with a fixed truth
            mask = np.array([True, False, True])
            record.append(envs.reset(seed=[seed + 10, seed + 11, None], options={"reset_mask": mask,
                                                                                 "true_phase": truth}))
            finished &= ~mask
        if mode == AutoresetMode.DISABLED and finished.any():
            record.append(envs.reset(options={"reset_mask": finished.copy()}))
        actions = rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32)
        step = envs.step(actions)
        finished = np.asarray(step[2]) | np.asarray(step[3])
        record.append(step)
    return record


@pytest.mark.parametrize("mode", MODES, ids=[m.value for m in MODES])
@pytest.mark.parametrize("case", CASES, ids=CASE_IDS)
def test_native_vector_env_equals_sync_vector_env(case, mode):
    env_id, kwargs = case
    native = gym.make_vec(env_id, num_envs=N_ENVS, vectorization_mode="vector_entry_point", n_probes=N_PROBES,
                          autoreset_mode=mode, **kwargs)
    sync = gym.make_vec(env_id, num_envs=N_ENVS, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode},
                        n_probes=N_PROBES, **kwargs)
    assert native.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"] == mode
    assert native.single_observation_space == sync.single_observation_space
    script = [run_script(env, mode, n_steps=3 * N_PROBES, seed=17) for env in (native, sync)]
    for t, (mine, theirs) in enumerate(zip(*script, strict=False)):
        assert_identical(mine, theirs, f"call {t}")
    steps = [call for call in script[0] if len(call) == 5]
    if mode == AutoresetMode.SAME_STEP:  # the script crosses episode ends in some rows only
        partial = [s[4]["_final_obs"] for s in steps if s[4].get("_final_obs", np.zeros(1)).any()]
        assert any(not mask.all() for mask in partial)


def test_autoreset_mode_accepts_the_enum_and_its_value():
    for mode in MODES:
        for given in (mode, mode.value):
            envs = gym.make_vec("MZ-v0", num_envs=2, vectorization_mode="vector_entry_point", autoreset_mode=given)
            assert envs.unwrapped.autoreset_mode is mode and envs.metadata["autoreset_mode"] is mode
    assert MZVectorEnv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP  # the class default is untouched


@pytest.mark.parametrize("bad", ["same_step", "NEXT_STEP", 1, None])
def test_bad_autoreset_mode_lists_the_valid_ones(bad):
    with pytest.raises(ValueError, match=r"unknown autoreset_mode .*'Disabled', 'NextStep', 'SameStep'"):
        FourArmVectorEnv(2, autoreset_mode=bad)


def test_bad_reset_mask_and_disabled_step_raise_clearly():
    envs = MZVectorEnv(3, n_probes=1, autoreset_mode="Disabled")
    with pytest.raises(RuntimeError, match="first reset"):
        envs.reset(options={"reset_mask": np.array([True, False, False])})
    envs.reset(seed=0)
    with pytest.raises(TypeError, match="dtype bool"):
        envs.reset(options={"reset_mask": [True, False, True]})
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        envs.reset(options={"reset_mask": np.ones(2, dtype=bool)})
    with pytest.raises(ValueError, match="at least one"):
        envs.reset(options={"reset_mask": np.zeros(3, dtype=bool)})
    envs.step(np.zeros((3, 1), dtype=np.float32))
    with pytest.raises(RuntimeError, match=r"envs \[0, 1, 2\] have finished.*reset_mask"):
        envs.step(np.zeros((3, 1), dtype=np.float32))


def test_make_vec_vector_kwargs_are_refused_by_gymnasium_so_autoreset_mode_is_a_kwarg():
    """What the vector card says: Gymnasium does not hand ``vector_kwargs`` to a vector entry point."""
    with pytest.raises(gym.error.Error, match="vector_kwargs"):
        gym.make_vec("FourArm-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     vector_kwargs={"autoreset_mode": "SameStep"})
    envs = gym.make_vec("interferometer_gym:FourArm-v0", num_envs=2, vectorization_mode="vector_entry_point",
                        autoreset_mode="SameStep", reward="log_trace", observation="log")
    assert envs.spec.kwargs["autoreset_mode"] == "SameStep"
    assert envs.unwrapped.engine.reward == "log_trace" and envs.unwrapped.engine.observation == "log"


@pytest.mark.parametrize("cls", [InterferometerVectorEnv, FourArmVectorEnv, MZVectorEnv])
def test_help_on_a_vector_class_gives_its_card(cls):
    text = pydoc.render_doc(cls, renderer=pydoc.plaintext)
    single = cls.__mro__[0].__name__.replace("VectorEnv", "Env")
    for needle in ("autoreset_mode", "SameStep", "final_info", "_key", "SyncVectorEnv", "num_envs",
                   f"# {single}", "## Observation Space", "## Rewards"):
        assert needle in text, f"help({cls.__name__}) lacks {needle!r}"


def test_registered_vector_entry_points_are_the_carded_classes():
    for env_id in (*interferometer_gym.VERSIONED_ENV_IDS, *interferometer_gym.GENERAL_ENV_IDS):
        entry = gym.spec(env_id).vector_entry_point
        cls = getattr(interferometer_gym.envs, entry.split(":")[1])
        assert cls.__doc__.startswith("## Vector Env")


@pytest.mark.parametrize("mode", MODES[:2], ids=[m.value for m in MODES[:2]])
@pytest.mark.parametrize("observation", OBSERVATIONS)
@pytest.mark.parametrize("reward", sorted(REWARDS))
def test_every_reward_and_observation_mode_equals_sync_vector_env(reward, observation, mode):
    kwargs = {"n_probes": N_PROBES, "n_particles": 100, "reward": reward, "observation": observation}
    native = gym.make_vec("FourArm-v0", num_envs=N_ENVS, vectorization_mode="vector_entry_point",
                          autoreset_mode=mode, **kwargs)
    sync = gym.make_vec("FourArm-v0", num_envs=N_ENVS, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": mode}, **kwargs)
    scripts = [run_script(env, mode, 2 * N_PROBES, seed=3) for env in (native, sync)]
    for t, (mine, theirs) in enumerate(zip(*scripts, strict=False)):
        assert_identical(mine, theirs, f"call {t}")
