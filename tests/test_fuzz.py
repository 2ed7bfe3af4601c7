"""Fuzzing the envs' inputs (issue 12): actions, env kwargs and reset options of every variant.

Each input either works or raises ``TypeError``/``ValueError`` naming the argument; after a refused
call the env goes on exactly as a control env that never saw it (same observations, rewards, infos).
The envs are built once per module (the learned variants load networks); every example resets the
env under test and its control with the same seed first, so examples do not depend on each other.
"""

from __future__ import annotations

import inspect
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import load_env_creator
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from interferometer_gym.envs import FourArmVectorEnv, InterferometerVectorEnv, MZVectorEnv
from interferometer_gym.physics import MachZehnder

N_PROBES = 6
N_ENVS = 3
USER = {"model": MachZehnder(0.9), "low": 0.0, "high": np.pi}

#: name -> (env id, kwargs, vector?): every update variant, the general env and two native vector envs.
VARIANTS: dict[str, tuple[str, dict[str, Any], bool]] = {
    "mz-likelihood": ("MZ-v0", {"n_particles": 32}, False),
    "mz-learned-half": ("MZ-v0", {"update": "learned", "phase_range": "half"}, False),
    "mz-frequency": ("MZ-v0", {"update": "frequency"}, False),
    "fourarm-likelihood-grid": ("FourArm-v0", {"n_particles": 27, "particles": "grid"}, False),
    "fourarm-learned": ("FourArm-v0", {"update": "learned"}, False),
    "fourarm-frequency": ("FourArm-v0", {"update": "frequency", "update_options": {"smoothing": 0.5}}, False),
    "fourarm-surrogate": ("FourArm-v0", {"update": "surrogate", "n_particles": 32}, False),
    "fourarm-device-imperfect": ("FourArm-v0", {"update": "device", "device": "imperfect", "n_particles": 32}, False),
    "interferometer": ("Interferometer-v0", {**USER, "n_particles": 32}, False),
    "fourarm-vector": ("FourArm-v0", {"n_particles": 32, "observation": "log"}, True),
    "mz-learned-vector": ("MZ-v0", {"update": "learned", "autoreset_mode": "SameStep"}, True),
}

# data_too_large: the list strategies overrun Hypothesis's example buffer now and then (how often depends on its
# version); an overrun example is dropped and another drawn, which is harmless here
FUZZ = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def build(name: str) -> Any:
    env_id, kwargs, vector = VARIANTS[name]
    if vector:
        return gym.make_vec(env_id, num_envs=N_ENVS, vectorization_mode="vector_entry_point", n_probes=N_PROBES,
                            **kwargs)
    return gym.make(env_id, n_probes=N_PROBES, **kwargs)


@pytest.fixture(scope="module", params=sorted(VARIANTS))
def pair(request) -> tuple[Any, Any]:
    """The env under test and its control, built once per module."""
    return build(request.param), build(request.param)


def batch_shape(env: Any) -> tuple[int, ...]:
    return env.action_space.shape


def valid_action(env: Any) -> np.ndarray:
    return np.full(batch_shape(env), 0.25)


def assert_same_step(env: Any, control: Any) -> None:
    """One valid step of both envs gives the same result, entry by entry."""
    got, want = env.step(valid_action(env)), control.step(valid_action(control))
    for a, b in zip(got[:4], want[:4], strict=True):
        np.testing.assert_array_equal(a, b)
    assert got[4].keys() == want[4].keys()
    for key in ("true_phase", "estimate", "qloss", "outcome", "probes_used"):
        np.testing.assert_array_equal(got[4][key], want[4][key], err_msg=key)
    assert env.observation_space.contains(got[0]), got[0]


def start(env: Any, control: Any, seed: int) -> None:
    for e in (env, control):
        e.reset(seed=seed)
        e.step(valid_action(e))


def refused(error: Exception, names: tuple[str, ...]) -> None:
    assert isinstance(error, (TypeError, ValueError)), repr(error)
    assert any(name in str(error) for name in names), (names, str(error))


# -- actions ---------------------------------------------------------------------------------------
SCALARS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1.0, 1.0), st.integers(-2, 2),
                    st.booleans(), st.none(), st.complex_numbers(max_magnitude=1.0), st.text(max_size=3),
                    st.just(object()))
DTYPES = st.sampled_from([np.float64, np.float32, np.float16, np.int64, np.int8, np.uint8, np.bool_, np.complex128,
                          np.dtype("U3")])


def actions(shape: tuple[int, ...]) -> st.SearchStrategy:
    shapes = st.sampled_from([shape, (), shape[-1:], (*shape[:-1], shape[-1] + 1), (1, *shape), (0,)])
    return st.one_of(
        arrays(np.float64, st.just(shape), elements=st.floats(-1.0, 1.0)),  # valid
        arrays(DTYPES, shapes),
        shapes.flatmap(lambda s: st.lists(SCALARS, min_size=int(np.prod(s)), max_size=int(np.prod(s)))),
        SCALARS,
    )


@FUZZ
@given(data=st.data(), seed=st.integers(0, 2**32 - 1))
def test_fuzzed_actions_work_or_are_refused_naming_action(pair, data, seed):
    env, control = pair
    start(env, control, seed)
    action = data.draw(actions(batch_shape(env)), label="action")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning would mean a silently dropped imaginary part
        try:
            env.step(action)
        except (TypeError, ValueError) as error:
            refused(error, ("action",))
        else:
            control.step(action)
    assert_same_step(env, control)


# -- reset options ---------------------------------------------------------------------------------
def truths(k: int, n: int) -> st.SearchStrategy:
    shapes = st.sampled_from([(), (k,), (n, k), (k + 1,), (n + 1, k), (1, k)])
    return st.one_of(arrays(np.float64, shapes, elements=st.floats(-0.5, 7.0)),
                     arrays(DTYPES, shapes), st.lists(SCALARS, max_size=k + 1), SCALARS)


def masks(n: int) -> st.SearchStrategy:
    return st.one_of(arrays(np.bool_, st.sampled_from([(n,), (n + 1,), ()])),
                     arrays(np.int64, (n,), elements=st.integers(0, 1)),
                     st.lists(st.booleans(), min_size=n, max_size=n), SCALARS)


def seeds(n: int) -> st.SearchStrategy:
    return st.one_of(st.none(), st.integers(-3, 2**40), st.floats(), st.booleans(), st.text(max_size=3),
                     st.lists(st.one_of(st.none(), st.integers(-1, 10), st.floats(0, 2)), min_size=n - 1,
                              max_size=n + 1))


@FUZZ
@given(data=st.data(), first=st.integers(0, 2**32 - 1))
def test_fuzzed_resets_work_or_are_refused_and_leave_the_env_as_it_was(pair, data, first):
    env, control = pair
    start(env, control, first)
    k = env.unwrapped.variant.family.n_phases if hasattr(env, "unwrapped") else env.variant.family.n_phases
    n = getattr(env, "num_envs", 1)
    options = data.draw(st.one_of(
        st.none(), st.text(max_size=3), st.lists(st.integers(), max_size=2),
        st.fixed_dictionaries({}, optional={"true_phase": truths(k, n), "reset_mask": masks(n),
                                            "bogus": st.integers()}),
    ), label="options")
    seed = data.draw(seeds(n), label="seed")
    try:
        env.reset(seed=seed, options=options)
    except (TypeError, ValueError) as error:
        refused(error, ("seed", "options", "true_phase", "reset_mask", "reset option"))
    else:
        control.reset(seed=seed, options=options)
    assert_same_step(env, control)


# -- env kwargs ------------------------------------------------------------------------------------
VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 70), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=4),
    st.sampled_from(["grid", "random", "likelihood", "learned", "frequency", "surrogate", "device", "ideal",
                     "imperfect", "half", "full", "raw", "log", "trace", "log_qloss", "rgb_array", "human", "NextStep",
                     "Disabled"]),
    st.lists(st.integers(0, 3), max_size=3), st.dictionaries(st.sampled_from(["smoothing", "x", "evaluation"]),
                                                             st.one_of(st.floats(0, 1), st.text(max_size=2))),
    st.just(np.nan), st.just(1 + 2j),
)
ENV_CLASSES = {"MZ-v0": MZVectorEnv, "FourArm-v0": FourArmVectorEnv,
               "Interferometer-v0": InterferometerVectorEnv}
FIXED_PARTICLES = ("learned", "frequency")


def kwarg_names(env_id: str) -> list[str]:
    names = list(inspect.signature(ENV_CLASSES[env_id]).parameters)  # the config's kwargs (envs.config)
    return [*names, "bogus_kwarg"]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
@pytest.mark.parametrize("env_id", sorted(ENV_CLASSES))
def test_fuzzed_env_kwargs_build_a_working_env_or_are_refused_naming_the_kwarg(env_id, data):
    fuzzed = data.draw(st.dictionaries(st.sampled_from(kwarg_names(env_id)), VALUES, min_size=1, max_size=2),
                       label="kwargs")
    kwargs: dict[str, Any] = {"n_probes": 3, **(USER if env_id == "Interferometer-v0" else {}), **fuzzed}
    if "n_particles" not in fuzzed and kwargs.get("update") not in FIXED_PARTICLES:
        kwargs["n_particles"] = 27  # small, and a cube for particles="grid"
    vector = data.draw(st.booleans(), label="vector")
    try:
        if vector:  # the single env refuses the vector kwargs num_envs and autoreset_mode as unknown
            num_envs = kwargs.pop("num_envs", 2)
            env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
        elif kwargs.get("render_mode") not in (None, "rgb_array"):
            # gym.make handles render modes itself before the env sees them (HumanRendering for "human", its own
            # AttributeError for a mode that is not a string), so the env's own check is fuzzed on the class
            env = load_env_creator(gym.spec(env_id).entry_point)(**kwargs)
        else:
            env = gym.make(env_id, **kwargs)
    except (TypeError, ValueError) as error:
        names = tuple(fuzzed) + tuple(repr(v) for v in fuzzed.values() if isinstance(v, str))
        refused(error, names)
        return
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(np.zeros(env.action_space.shape))
    assert env.observation_space.contains(obs)


# -- what a user model returns (issue 21, item 5) ----------------------------------------------------------
class ThreeOutcomes(MachZehnder):
    """A stand-in user model: two phases, three outcomes (its methods are never called here)."""

    name, n_phases, n_outcomes, outcome_labels = "ThreeOutcomes", 2, 3, ("a", "b", "c")


def model_outputs(shape: tuple[int, ...]) -> st.SearchStrategy:
    """Good probabilities (rows of a Dirichlet draw), and hostile ones: any dtype, shape and values."""
    good = arrays(np.float64, shape, elements=st.floats(0.01, 1.0)).map(lambda a: a / a.sum(-1, keepdims=True))
    shapes = st.sampled_from([shape, shape[:-1], (*shape[:-1], shape[-1] + 1), (1, *shape), ()])
    return st.one_of(good, arrays(np.float64, shapes, elements=st.floats(allow_nan=True, allow_infinity=True)),
                     arrays(DTYPES, shapes), st.lists(SCALARS, max_size=4), SCALARS)


@settings(max_examples=200, deadline=None)
@given(data=st.data(), batch=st.sampled_from([(1,), (4,), (2, 5)]))
def test_model_probabilities_are_accepted_as_probabilities_or_refused_naming_the_method(data, batch):
    from interferometer_gym.likelihoods import PROBABILITY_SUM_TOLERANCE, check_model_probabilities

    model = ThreeOutcomes()
    theta = np.zeros((*batch, 2))
    returned = data.draw(model_outputs((*batch, 3)), label="returned")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            probs = check_model_probabilities(model, returned, theta)
        except ValueError as error:
            assert str(error).startswith("ThreeOutcomes.probabilities "), str(error)
            return
    assert probs.dtype == np.float64 and probs.shape == (*batch, 3)
    assert np.isfinite(probs).all() and (probs >= 0).all()
    assert np.abs(probs.sum(-1) - 1).max() <= PROBABILITY_SUM_TOLERANCE


@pytest.mark.parametrize("rows", [[[6e307, 6e307, 6e307]], [[1.7e308, 1.7e308, -1.0]]])
def test_huge_finite_probabilities_are_refused_without_an_overflow_warning(rows):
    """The sum of huge finite values overflows to inf: read as a sum off 1, not raised as a RuntimeWarning
    (a case hypothesis found on the oldest stack)."""
    from interferometer_gym.likelihoods import check_model_probabilities
    from interferometer_gym.physics import first_bad_row

    probs = np.array(rows)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert first_bad_row(probs, 1e-9, 1e-12) == 0
        with pytest.raises(ValueError, match=r"^ThreeOutcomes\.probabilities returned "):
            check_model_probabilities(ThreeOutcomes(), probs, np.zeros((1, 2)))


@settings(max_examples=200, deadline=None)
@given(returned=st.one_of(arrays(np.float64, st.sampled_from([(2, 2), (1, 1), (3, 3), (2,), ()]),
                                 elements=st.one_of(st.floats(-2, 2), st.sampled_from([np.nan, np.inf, 0.0]))),
                          arrays(DTYPES, st.sampled_from([(2, 2), (2,)])), SCALARS))
def test_a_qfi_gives_a_positive_finite_bound_or_is_refused_naming_the_method(returned):
    from interferometer_gym.physics import check_quantum_fisher_information

    class Returns(ThreeOutcomes):
        def quantum_fisher_information(self):
            return returned

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            bound = Returns().qcrb()
        except ValueError as error:
            assert str(error).startswith("Returns.quantum_fisher_information "), str(error)
            return
    assert np.isfinite(bound) and bound > 0
    np.testing.assert_array_equal(check_quantum_fisher_information(Returns()), np.asarray(returned, dtype=float))
