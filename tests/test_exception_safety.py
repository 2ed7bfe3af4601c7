"""Issue 21, item 4: a reset() or step() that raises changes nothing (docs/design.md §6.5).

A user model, device or likelihood proxy raises once, at a call chosen by hypothesis; the exception
propagates, the env (engine, belief, generators, autoreset bookkeeping) is exactly as it was before the call,
and the run, retrying that call, equals bit for bit a run that never failed: single and vector envs, every
autoreset mode.
"""

from __future__ import annotations

import copy
from typing import Any
from unittest import mock

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import interferometer_gym  # noqa: F401  (registers the ids)
from interferometer_gym.devices import Device, IdealDevice
from interferometer_gym.envs.engine import EstimationEngine, runs_outside_code
from interferometer_gym.envs.variants import UPDATE_BUILDERS
from interferometer_gym.learned.surrogate import SurrogateLikelihood
from interferometer_gym.likelihoods import LikelihoodProxy, ModelLikelihood, inverse_cdf, row_uniforms
from interferometer_gym.physics import MachZehnder
from interferometer_gym.variant import Variant

BOX = {"low": 0.0, "high": np.pi}
EPISODE = {"n_particles": 40, "n_probes": 4}  # few particles: frequent resampling; short episodes: autoresets


class Blown(RuntimeError):
    """The one failure a :class:`Fuse` raises."""


class Fuse:
    """Counts the calls of the instrumented methods once armed and raises :class:`Blown` at call ``fail_at`` (once)."""

    def __init__(self, fail_at: int | None = None):
        self.fail_at, self.calls, self.armed = fail_at, 0, False

    def tick(self) -> None:
        if not self.armed:
            return
        self.calls += 1
        if self.calls == self.fail_at:
            raise Blown(f"failure at call {self.calls}")


class FlakyMZ(MachZehnder):
    """A user model: the MZ whose ``probabilities`` (the device's draw and the likelihood) may blow the fuse."""

    fuse: Fuse

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        self.fuse.tick()
        return super().probabilities(theta)


class FlakyDevice(Device):
    """A user device that draws its uniforms, then may blow the fuse (the generators have moved by then)."""

    family, n_phases, n_outcomes = "MZ", 1, 2

    def __init__(self, fuse: Fuse):
        self.fuse, self.model = fuse, MachZehnder(0.9)

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        return self.model.probabilities(theta)

    def draw(self, theta: np.ndarray, rngs: Any) -> np.ndarray:
        uniforms = row_uniforms(rngs)
        self.fuse.tick()
        return inverse_cdf(self.probabilities(theta), uniforms)


class FlakyProxy(LikelihoodProxy):
    """A user proxy whose ``prepare`` (a reset's and a resampling's particles) may blow the fuse."""

    def __init__(self, model: MachZehnder, fuse: Fuse):
        self.inner, self.fuse = ModelLikelihood(model), fuse
        self.n_phases, self.n_outcomes = model.n_phases, model.n_outcomes

    def __call__(self, theta: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
        return self.inner(theta, outcomes)

    def prepare(self, particles: np.ndarray) -> Any:
        self.fuse.tick()
        return particles


def build_flaky_update(family, device, options, *, n_particles):
    """``update="flaky"``: the :class:`FlakyProxy` of the family's model, resampling on."""
    return Variant(family, "flaky", "", device, FlakyProxy(family.ideal_model(), options["fuse"]), n_particles,
                   None, True)


def make_env(component: str, fuse: Fuse, num_envs: int | None, mode: str):
    """``Interferometer-v0`` (``num_envs=None``: the single env) whose ``component`` may blow ``fuse``."""
    kwargs: dict[str, Any] = {**BOX, **EPISODE, "model": MachZehnder(0.9)}
    if component == "model":
        kwargs["model"] = FlakyMZ(0.9)
        kwargs["model"].fuse = fuse
    elif component == "device":
        kwargs["device"] = FlakyDevice(fuse)
    else:
        kwargs.update(update="flaky", update_options={"fuse": fuse})
    with mock.patch.dict(UPDATE_BUILDERS, {"flaky": build_flaky_update}):
        if num_envs is None:  # Gymnasium's env checker would take a failed first reset as done
            env = gym.make("Interferometer-v0", disable_env_checker=True, **kwargs)
        else:
            env = gym.make_vec("Interferometer-v0", num_envs=num_envs, vectorization_mode="vector_entry_point",
                               autoreset_mode=mode, **kwargs)
    fuse.armed = True
    return env


def state_of(env) -> dict[str, Any]:
    """Everything a reset or step may change, copied (and the identity of the arrays the belief view reads)."""
    inner = env.unwrapped
    engine, belief = inner.engine, inner.engine.belief
    arrays = {name: getattr(belief, name) for name in ("particles", "weights", "mean", "covariance", "ess")}
    arrays |= {name: getattr(engine, name) for name in ("true_phase", "probes_used", "last_outcome",
                                                         "last_fallback", "control", "_measure")}
    prepared = belief._prepared
    state = {name: value.copy() for name, value in arrays.items()}
    state["identity"] = [id(value) for value in arrays.values()]
    state["prepared"] = [part.copy() for part in (prepared if isinstance(prepared, tuple) else (prepared,))]
    for name in inner.CALL_STATE:
        value = getattr(inner, name)
        if name in ("rngs", "_np_random"):
            value = None if value is None else [rng.bit_generator.state for rng in np.atleast_1d(value)]
        state[name] = value.copy() if isinstance(value, np.ndarray) else value
    return state


def assert_same(a: Any, b: Any, where: str = "") -> None:
    """``a`` and ``b`` equal bit for bit (nested dicts, sequences and arrays)."""
    assert type(a) is type(b), where
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        if a.dtype == object:
            assert_same(list(a), list(b), where)
        else:
            assert a.tobytes() == b.tobytes(), where
    else:
        assert a == b, where


def drive(env, num_envs: int | None, mode: str, n_calls: int, seed: int) -> tuple[list[Any], int]:
    """``n_calls`` calls (a seeded reset first; a reset after an episode ends where the env needs one), each call
    that raises :class:`Blown` checked to have changed nothing, then made again. Returns the outputs and how many
    calls raised."""
    rng = np.random.default_rng(seed)
    outputs, failures = [], 0
    call: tuple[str, dict[str, Any]] = ("reset", {"seed": seed})
    for _ in range(n_calls):
        before = state_of(env)
        method = getattr(env, call[0])
        try:
            out = method(**call[1])
        except Blown:
            failures += 1
            assert_same(state_of(env), before, "state after the failed call")
            out = method(**call[1])
        outputs.append(out)
        shape = (1,) if num_envs is None else (num_envs, 1)
        terminated = out[2] if call[0] == "step" else np.zeros(shape[:-1], dtype=bool)
        if num_envs is None and terminated:
            call = ("reset", {})
        elif num_envs is not None and mode == "Disabled" and terminated.any():
            call = ("reset", {"options": {"reset_mask": terminated.copy()}})
        else:
            call = ("step", {"action" if num_envs is None else "actions": rng.uniform(-1.0, 1.0, shape)})
    return outputs, failures


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(component=st.sampled_from(["model", "device", "proxy"]), num_envs=st.sampled_from([None, 3]),
       mode=st.sampled_from(["NextStep", "SameStep", "Disabled"]), seed=st.integers(0, 2**16), data=st.data())
def test_a_call_that_raises_changes_nothing(component, num_envs, mode, seed, data):
    n_calls = 14
    clean = Fuse()
    expected, _ = drive(make_env(component, clean, num_envs, mode), num_envs, mode, n_calls, seed)
    fail_at = data.draw(st.integers(1, clean.calls), label="fail_at")
    outputs, failures = drive(make_env(component, Fuse(fail_at), num_envs, mode), num_envs, mode, n_calls, seed)
    assert failures == 1
    assert_same(outputs, expected, "outputs")


@pytest.mark.parametrize("num_envs", [None, 3])
def test_a_failed_seeded_reset_keeps_the_generators(num_envs):
    """The proxy raises in the first reset, and in a later seeded one: the env keeps the generators it had (none
    before the first reset: a single env then still refuses step()), and the retried reset equals a clean one."""
    env = make_env("proxy", Fuse(1), num_envs, "NextStep")
    with pytest.raises(Blown):
        env.reset(seed=3)
    if num_envs is None:
        assert env.unwrapped._np_random is None
        with pytest.raises(RuntimeError, match="call reset"):
            env.step(np.zeros(1))
    assert_same(env.reset(seed=3), make_env("proxy", Fuse(), num_envs, "NextStep").reset(seed=3))
    fuse = env.unwrapped.engine.belief.proxy.fuse
    fuse.fail_at = fuse.calls + 1
    before = state_of(env)
    with pytest.raises(Blown):
        env.reset(seed=4)
    assert_same(state_of(env), before)


def test_only_steps_that_run_outside_code_take_a_snapshot():
    """The package's compiled steps save nothing; a user model, device or subclass of a shipped class, given or
    held by one of ours, makes the engine snapshot every step."""
    class MyMZ(MachZehnder):
        pass

    assert not gym.make("FourArm-v0").unwrapped.engine.snapshot_steps
    assert not gym.make("MZ-v0", device="imperfect", update="device").unwrapped.engine.snapshot_steps
    assert not gym.make("Interferometer-v0", model=MachZehnder(), **BOX).unwrapped.engine.snapshot_steps
    class MySurrogate(SurrogateLikelihood):
        pass

    mine = copy.copy(gym.make("MZ-v0", update="surrogate").unwrapped.variant.proxy.surrogate)
    mine.__class__ = MySurrogate
    assert not gym.make("MZ-v0", update="surrogate").unwrapped.engine.snapshot_steps
    for env in (gym.make("Interferometer-v0", model=MyMZ(), **BOX),
                gym.make("MZ-v0", device=IdealDevice(MyMZ())),
                gym.make("MZ-v0", device=FlakyDevice(Fuse()), update="device"),
                gym.make("MZ-v0", update="surrogate", update_options={"surrogate": mine})):  # held by the table
        assert env.unwrapped.engine.snapshot_steps
        assert runs_outside_code(env.unwrapped.variant)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_every_array_a_call_writes_is_saved_by_a_checkpoint(mode):
    """An engine or filter array that reset() or step() changes is in ``EstimationEngine.ROW_STATE`` or
    ``ParticleFilter.STATE``, or is the particles (saved as rows move), the measure (saved by reference) or a
    scratch buffer: a new piece of state cannot be left out of the rollback unnoticed."""
    envs = gym.make_vec("FourArm-v0", num_envs=3, vectorization_mode="vector_entry_point", autoreset_mode=mode,
                        n_particles=40, n_probes=2)
    engine = envs.unwrapped.engine
    owners = {"engine": (engine, set(engine.ROW_STATE) | {"_measure", "_obs", "_floored_std"}),
              "belief": (engine.belief, set(engine.belief.STATE) | {"particles", "_likelihood", "_work"})}
    before = {(who, name): value.copy() for who, (obj, _) in owners.items() for name, value in vars(obj).items()
              if isinstance(value, np.ndarray)}
    envs.reset(seed=0)
    for _ in range(5):  # episodes end and restart
        envs.step(np.zeros((3, 3)))
    written = {key for key, value in before.items() if not np.array_equal(getattr(owners[key[0]][0], key[1]), value)}
    assert written, "nothing changed: the check would be empty"
    assert {(who, name) for who, name in written if name not in owners[who][1]} == set()


@pytest.mark.parametrize("num_envs", [None, 3])
def test_an_interrupted_compiled_step_asks_for_a_reset(num_envs, monkeypatch):
    """A step of the package's own code takes no snapshot; cut short after it changed the env (an interrupt
    arriving as the compiled update returns), the env refuses to step before a reset, and the reset is a clean
    one."""
    kwargs = {"n_particles": 40, "n_probes": 4}
    env = gym.make("FourArm-v0", **kwargs) if num_envs is None else \
        gym.make_vec("FourArm-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    assert not env.unwrapped.engine.snapshot_steps
    env.reset(seed=5)
    action = np.zeros(3 if num_envs is None else (num_envs, 3))
    step = EstimationEngine.step

    def interrupted(self, *args, **kwargs):
        step(self, *args, **kwargs)
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(EstimationEngine, "step", interrupted)
        with pytest.raises(KeyboardInterrupt):
            env.step(action)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(action)
    fresh = gym.make("FourArm-v0", **kwargs) if num_envs is None else \
        gym.make_vec("FourArm-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    assert_same(env.reset(seed=6), fresh.reset(seed=6))
    assert_same(env.step(action), fresh.step(action))
