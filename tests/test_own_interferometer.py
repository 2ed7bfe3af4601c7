"""``Interferometer-v0``: any user model as an env, its docs page run end to end, and the family table."""

from __future__ import annotations

import json
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import interferometer_gym
from baselines import FisherGreedyAgent, RandomAgent
from interferometer_gym.evaluation import TRUTH_SETS, draw_truths, evaluate, generate_truths
from interferometer_gym.families import (
    CORE_MARGIN,
    FAMILIES,
    FAMILY_SPECS,
    bound_of,
    custom_family,
    family_of_env,
    family_spec,
)
from interferometer_gym.physics import FourArmInterferometer, InterferometerModel, MachZehnder

PAGE = Path(__file__).resolve().parents[1] / "docs" / "own-interferometer.md"
PYTHON_BLOCK = re.compile(r"```python\n(.*?)```", re.DOTALL)


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_the_docs_page_runs_end_to_end(tmp_path, monkeypatch):
    """Every python block of docs/own-interferometer.md, in order, in one namespace (in a fresh folder: it saves a
    policy); the page asserts that random feedback comes within 3x the bound at N = 100 (strict mean Qloss), and in
    its section 6 that a user's ResourceModel makes a resource env whose Bayes-risk agent beats random, and that a
    policy trained on it comes back by path."""
    blocks = PYTHON_BLOCK.findall(PAGE.read_text())
    assert len(blocks) >= 5
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile("\n".join(blocks), str(PAGE), "exec"), namespace)
    results = namespace["results"]
    assert results["random"]["summary"]["100"]["strict_mean_over_bound"] < 3
    assert results["random"]["bound"] == 3.0 and results["random"]["env"] == "Interferometer-v0"
    assert type(namespace["qubit_env"].unwrapped).__name__ == "UserResourceEnv"
    assert namespace["qubit_runs"]["bayes_risk"]["rmse"] < namespace["qubit_runs"]["random"]["rmse"]
    assert json.loads((tmp_path / "qubit_cem.json").read_text())["env_kwargs"]["model"] == "NoisyQubit"


class Halves(InterferometerModel):
    """A one-phase, two-outcome user model with probabilities only."""

    name, n_phases, n_outcomes, outcome_labels = "Halves", 1, 2, ("a", "b")

    def probabilities(self, theta):
        p = 0.5 * (1 + 0.8 * np.cos(np.asarray(theta)[..., 0]))
        return np.stack([p, 1 - p], axis=-1)


def make_user_env(**kwargs):
    return gym.make("Interferometer-v0", **{"model": Halves(), "low": 0.0, "high": np.pi, **kwargs})


def test_a_model_without_probabilities_is_a_type_error():
    class NoProbabilities(InterferometerModel):
        name, n_phases, n_outcomes, outcome_labels = "X", 1, 2, ("0", "1")

    with pytest.raises(TypeError, match="probabilities"):
        NoProbabilities()


@pytest.mark.parametrize("attrs, message", [
    ({"n_phases": 0}, "n_phases must be an integer >= 1"),
    ({"n_outcomes": 1}, "n_outcomes must be an integer >= 2"),
    ({"outcome_labels": ("a",)}, "outcome_labels must be a sequence of n_outcomes = 2"),
    ({"name": ""}, "name must be a non-empty string"),
])
def test_bad_class_attributes_are_named_when_the_env_is_built(attrs, message):
    bad = type("Bad", (Halves,), attrs)
    with pytest.raises(ValueError, match=message):
        make_user_env(model=bad())


@pytest.mark.parametrize("kwargs, error, message", [
    ({"model": None}, TypeError, r"needs \['model'\]"),
    ({"model": MachZehnder}, TypeError, "must be an instance"),
    ({"high": None}, TypeError, r"needs \['high'\]"),
    ({"low": [0.0, 0.0]}, ValueError, r"low must be a number or an array of shape \(1,\)"),
    ({"low": np.pi}, ValueError, "low must be below high"),
    ({"control_high": np.nan}, ValueError, "control_high must be finite"),
    ({"control_low": 1.0, "control_high": 0.0}, ValueError, "control_low must be below control_high"),
    ({"phase_range": "half"}, TypeError, "unknown kwarg"),
])
def test_bad_user_env_kwargs_raise_naming_the_problem(kwargs, error, message):
    with pytest.raises(error, match=message):
        make_user_env(**kwargs)


def test_bad_probabilities_are_caught_when_the_env_is_built():
    class WrongShape(Halves):
        def probabilities(self, theta):
            return np.full((*np.shape(theta)[:-1], 3), 1 / 3)

    class Unnormalised(Halves):
        def probabilities(self, theta):
            return 2 * super().probabilities(theta)

    with pytest.raises(ValueError, match=r"WrongShape\.probabilities returned shape \(1, 3\) .* must return shape "
                                         r"\(\.\.\., n_outcomes\) = \(1, 2\)"):
        make_user_env(model=WrongShape())
    with pytest.raises(ValueError, match="sum to 1"):
        make_user_env(model=Unnormalised())


def test_scalars_broadcast_and_the_box_and_controls_reach_the_spaces():
    env = gym.make("Interferometer-v0", model=FourArmInterferometer(), low=0.1, high=[1.0, 2.0, 3.0],
                   control_low=-1.0, control_high=0.5)
    family = env.unwrapped.variant.family
    np.testing.assert_array_equal(family.low, [0.1] * 3)
    np.testing.assert_array_equal(env.observation_space.high[:3], np.float32([1.0, 2.0, 3.0]))
    env.reset(seed=0)
    *_, info = env.step(np.array([-1.0, 1.0, 0.0], dtype=np.float32))
    np.testing.assert_allclose(info["control"], [-1.0, 0.5, -0.25])


def test_the_shipped_model_as_a_user_model_equals_the_preset_bit_for_bit():
    """FourArm-v0 is a preset of the same machinery: the same model and box through Interferometer-v0."""
    spec = family_spec("FourArm")
    family = spec.at()
    preset = gym.make("FourArm-v0", n_probes=15)
    general = gym.make("Interferometer-v0", model=FourArmInterferometer(), low=family.low, high=family.high,
                       control_low=spec.control_low, control_high=spec.control_high, n_probes=15)
    actions = np.random.default_rng(3).uniform(-1, 1, (15, 3)).astype(np.float32)
    for env in (preset, general):
        env.reset(seed=5)
    for action in actions:
        a, b = preset.step(action), general.step(action)
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1] == b[1]
    assert preset.unwrapped.bound == general.unwrapped.bound == 2.5


def test_a_model_without_qfi_has_no_bound_and_the_evaluator_says_so():
    env = make_user_env()
    with pytest.raises(NotImplementedError, match="quantum_fisher_information"):
        _ = env.unwrapped.bound
    truths = draw_truths(env.unwrapped.variant.family, 2, seed=0)
    agent = RandomAgent(env.action_space, seed=0)
    with pytest.raises(ValueError, match="no quantum_fisher_information"):
        evaluate(agent, "Interferometer-v0", {"model": Halves(), "low": 0.0, "high": np.pi}, truths=truths,
                 repetitions=2, n_probes=10)


def test_fisher_greedy_without_gradients_names_the_missing_method():
    env = make_user_env()
    agent = FisherGreedyAgent(env, n_candidates=4)
    obs, _ = env.reset(seed=0)
    with pytest.raises(NotImplementedError, match="probability_gradients"):
        agent.predict(obs)


def test_draw_truths_stays_inside_the_box_less_the_margin():
    family = custom_family(Halves(), 0.0, 2.0, -1.0, 1.0)
    truths = draw_truths(family, 500, seed=1)
    assert truths.shape == (500, 1) and truths.min() >= CORE_MARGIN and truths.max() <= 2.0 - CORE_MARGIN
    np.testing.assert_array_equal(truths, draw_truths(family, 500, seed=1))
    with pytest.raises(ValueError, match="leaves no room"):
        draw_truths(family, 5, seed=0, margin=1.0)
    with pytest.raises(ValueError, match="n_truths"):
        draw_truths(family, 0, seed=0)


# -- the family table -------------------------------------------------------------------------------
def test_the_bound_is_computed_from_the_qfi_and_equals_the_published_values_exactly():
    assert FAMILIES[("FourArm", "half")].bound == 2.5  # Tr F_Q^-1 = 2.4999999999999956 before rounding
    assert FAMILIES[("MZ", "full")].bound == FAMILIES[("MZ", "half")].bound == 1.0
    assert abs(FourArmInterferometer().qcrb() - 2.5) < 1e-12


def test_the_table_drives_registration_and_the_truth_sets():
    assert interferometer_gym.ENV_IDS == tuple(spec.env_id for spec in FAMILY_SPECS.values())
    for spec in FAMILY_SPECS.values():
        assert family_of_env(spec.env_id) is spec and family_of_env(f"interferometer_gym:{spec.env_id}") is spec
        env = gym.make(spec.env_id)
        assert env.unwrapped.variant.family.phase_range == spec.default_range
        assert env.unwrapped.bound == bound_of(spec.model_factory())
        for name in spec.phase_ranges:
            assert f"{spec.env_id}/{name}/core" in TRUTH_SETS and f"{spec.env_id}/{name}/paper" in TRUTH_SETS
    assert sorted(s.stream for s in TRUTH_SETS.values()) == list(range(len(TRUTH_SETS)))
    with pytest.raises(ValueError, match="unknown env id"):
        family_of_env("Nope-v0")
    with pytest.raises(ValueError, match="unknown family"):
        family_spec("Nope")


def test_every_version_of_an_id_names_the_same_family_and_the_same_truths():
    from interferometer_gym.envs.variants import make_variant
    from interferometer_gym.evaluation import protocol_truths
    from interferometer_gym.families import ENV_VERSIONS, env_class_name, env_version, unversioned_id, versioned_id

    for spec in FAMILY_SPECS.values():
        assert spec.env_ids == tuple(f"{spec.name}-v{v}" for v in spec.versions) and spec.env_ids[0] == spec.env_id
        assert set(spec.versions) <= set(ENV_VERSIONS) and spec.versions[:2] == (0, 1)
        for version, env_id in zip(spec.versions, spec.env_ids, strict=True):
            assert family_of_env(env_id) is spec and env_version(f"interferometer_gym:{env_id}") == version
            assert unversioned_id(f"interferometer_gym:{env_id}") == spec.name == unversioned_id(env_id)
            assert type(gym.make(env_id).unwrapped).__name__ == env_class_name(spec.name, version)
            np.testing.assert_array_equal(protocol_truths(env_id, "core"), protocol_truths(spec.env_id, "core"))
    assert versioned_id("Interferometer", 1) == "Interferometer-v1" and unversioned_id("Nope-v9") == "Nope-v9"
    for bad in ("FourArm", "FourArm-v9", "FourArm-vx"):
        with pytest.raises(ValueError, match="names no version"):
            env_version(bad)
    with pytest.raises(ValueError, match="unknown env version 7"):
        versioned_id("FourArm", 7)
    # v2 changes only a box that is one period of the phase: MZ has it, FourArm and a user model do not
    assert FAMILY_SPECS["MZ"].env_ids[-1] == "MZ-v2" and "FourArm-v2" not in gym.registry
    for name in ("FourArm", "Interferometer"):
        with pytest.raises(ValueError, match=f"{name} has no env version 2"):
            versioned_id(name, 2)
    with pytest.raises(ValueError, match="unknown env version True"):
        make_variant("FourArm", version=True)


def test_core_truths_keep_the_margin_inside_the_box():
    for key, truth_set in TRUTH_SETS.items():
        if truth_set.protocol == "core":
            family = family_of_env(truth_set.env_id).at(truth_set.phase_range)
            truths = generate_truths(key)
            assert truths.min() >= family.low.min() + CORE_MARGIN and truths.max() <= family.high.max() - CORE_MARGIN


def test_one_seed_boundary():
    """The training/evaluation seed boundary is one constant: no module writes 10**6 (or 1000000) itself."""
    import ast
    from pathlib import Path

    from interferometer_gym import evaluation, families

    assert evaluation.EVALUATION_SEED is families.EVALUATION_SEED
    root = Path(__file__).resolve().parents[1]
    offenders = []
    for path in [*root.glob("interferometer_gym/**/*.py"), *root.glob("baselines/**/*.py"), *root.glob("scripts/*.py")]:
        if path.name == "families.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            literal = (isinstance(node, ast.Constant) and type(node.value) is int and node.value == 10**6) or (
                isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow)
                and getattr(node.left, "value", None) == 10 and getattr(node.right, "value", None) == 6)
            if literal:
                offenders.append(f"{path.relative_to(root)}:{node.lineno}")
    assert not offenders, f"seed boundary written outside families.EVALUATION_SEED: {offenders}"


@settings(max_examples=50, deadline=None)
@given(st.floats(-10, 10), st.floats(0.01, 10), st.floats(-10, 10), st.floats(0.01, 10))
def test_custom_family_broadcasts_scalars_and_keeps_arrays(low, width, control_low, control_width):
    """Per-phase arrays come back as given; a scalar fills every phase (here of a three-phase model)."""
    family = custom_family(FourArmInterferometer(), [low, low - 1, low], low + width, control_low,
                           control_low + control_width)
    np.testing.assert_array_equal(family.low, [low, low - 1, low])
    np.testing.assert_array_equal(family.high, [low + width] * 3)
    np.testing.assert_array_equal(family.control_low, [control_low] * 3)
    np.testing.assert_array_equal(family.control_high, [control_low + control_width] * 3)
    assert family.n_phases == 3 and family.phase_range == "custom"


def test_families_are_value_objects():
    """``FamilySpec.at`` builds a new object per call; equal families compare equal and hash alike."""
    from interferometer_gym.families import family_spec

    first, second = family_spec("FourArm").at(), family_spec("FourArm").at()
    assert first is not second and first == second and hash(first) == hash(second)
    assert family_spec("MZ").at("full") != family_spec("MZ").at("half")
    assert custom_family(MachZehnder(), 0.0, 1.0, -1.0, 1.0) != custom_family(MachZehnder(), 0.0, 1.0, -1.0, 1.0)


# -- a user model's numbers are checked where they enter (issue 21, item 5) ------------------------------------
class WithQFI(Halves):
    """Halves with the right bound (F_Q = 1), for the QFI cases to override."""

    name = "WithQFI"

    def quantum_fisher_information(self):
        return np.ones((1, 1))


def run_episode(model, n_probes=60, truth=2.5):
    env = make_user_env(model=model, n_probes=n_probes)
    env.reset(seed=0, options={"true_phase": [truth]})
    for action in np.linspace(-1, 1, n_probes):
        *_, info = env.step(np.array([action], dtype=np.float32))
    return info


def beyond(theta, value, fallback):
    """``value`` where the phase exceeds 2 (away from the box centre pi / 2, where the env checks once)."""
    return np.where(np.asarray(theta)[..., :1] > 2.0, value, fallback)


def test_nan_away_from_the_box_centre_is_an_error_naming_the_method():
    """It used to freeze the estimate with reward 0 and no error."""
    class NaNBeyond(Halves):
        def probabilities(self, theta):
            return beyond(theta, np.nan, super().probabilities(theta))

    with pytest.raises(ValueError, match=r"NaNBeyond\.probabilities returned NaN or infinite values at theta = \["):
        run_episode(NaNBeyond())


def test_negative_probabilities_are_an_error_naming_the_method():
    """They used to give a negative reward."""
    class Overdriven(Halves):
        def probabilities(self, theta):
            p = 0.5 * (1 + 1.5 * np.cos(np.asarray(theta)[..., 0]))
            return np.stack([p, 1 - p], axis=-1)

    with pytest.raises(ValueError, match=r"Overdriven\.probabilities returned a negative probability \(-0\.\d+\)"):
        run_episode(Overdriven())


def test_probabilities_not_summing_to_one_are_an_error_at_any_setting():
    class Leaky(Halves):
        def probabilities(self, theta):
            return super().probabilities(theta) * beyond(theta, 0.9, 1.0)

    with pytest.raises(ValueError, match=r"Leaky\.probabilities returned probabilities summing to 0\.9, not 1 "
                                         r"\(tolerance 1e-06\) at theta = \[.*\] \(setting \d+ of 1000\)"):
        run_episode(Leaky())


def test_a_wrong_shape_for_a_batch_of_settings_is_an_error_naming_the_method():
    """Right for one setting (what the env checks when built), wrong for the particle filter's batch."""
    class Flat(Halves):
        def probabilities(self, theta):
            probs = super().probabilities(theta)
            return probs if np.ndim(theta) < 3 else probs.reshape(-1, 2)

    with pytest.raises(ValueError, match=r"Flat\.probabilities returned shape \(1000, 2\) for settings theta of "
                                         r"shape \(1, 1000, 1\); it must return shape \(\.\.\., n_outcomes\) = "
                                         r"\(1, 1000, 2\)"):
        run_episode(Flat())


@pytest.mark.parametrize("returned, message", [
    (None, "returned None"),
    ("complex", "must return real numbers, got complex numbers"),
    ("bool", "must return real numbers, got bools"),
    ("ragged", "not a rectangular array of numbers"),
])
def test_probabilities_that_are_not_real_arrays_are_errors_naming_the_method(returned, message):
    class Odd(Halves):
        def probabilities(self, theta):
            probs = super().probabilities(theta)
            if returned is None or np.ndim(theta) < 3:  # fine at the build check, odd in the filter
                return probs if returned is not None else None
            return {"complex": probs + 0j, "bool": probs > 0.5, "ragged": [[1.0], [0.5, 0.5]]}[returned]

    with pytest.raises(ValueError, match=f"Odd.probabilities .*{message}"):
        run_episode(Odd())


def test_rounding_within_the_tolerances_is_accepted_and_read_as_zero():
    """Float32 probabilities and a value a hair below 0 are accepted; the negative one reaches the filter as 0."""
    from interferometer_gym.likelihoods import PROBABILITY_NEGATIVE_TOLERANCE, check_model_probabilities

    class Float32(Halves):
        def probabilities(self, theta):
            return super().probabilities(theta).astype(np.float32)

    assert np.isfinite(run_episode(Float32())["qloss"])
    theta = np.zeros((1, 1))
    checked = check_model_probabilities(Halves(), np.array([[1.0 + PROBABILITY_NEGATIVE_TOLERANCE / 2,
                                                             -PROBABILITY_NEGATIVE_TOLERANCE / 2]]), theta)
    assert checked[0, 1] == 0.0
    with pytest.raises(ValueError, match="negative probability"):
        check_model_probabilities(Halves(), np.array([[1.0 + 1e-9, -1e-9]]), theta)


def test_a_models_own_likelihood_is_checked_too():
    class OwnLikelihood(Halves):
        def likelihood(self, theta, outcome):
            return np.full(np.shape(theta)[:-1], 1.5)

    with pytest.raises(ValueError, match=r"OwnLikelihood\.likelihood returned 1\.5 at theta = .*; a likelihood must "
                                         r"be a finite probability in \[0, 1\]"):
        run_episode(OwnLikelihood())


@pytest.mark.parametrize("grads, message", [
    (lambda g: g[..., 0], r"returned shape \(1, 4, 2\) .* must return shape \(\.\.\., n_outcomes, n_phases\) = "
                          r"\(1, 4, 2, 1\)"),
    (lambda g: g * np.nan, "returned NaN or infinite values at theta"),
])
def test_probability_gradients_are_checked_where_fisher_greedy_reads_them(grads, message):
    class Graded(Halves):
        def probability_gradients(self, theta):
            dp = -0.4 * np.sin(np.asarray(theta)[..., 0])
            return grads(np.stack([dp, -dp], axis=-1)[..., None])

    env = make_user_env(model=Graded())
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match=f"Graded.probability_gradients {message}"):
        FisherGreedyAgent(env, n_candidates=4).predict(obs)


def test_good_gradients_give_the_numpy_fisher_information():
    class Graded(Halves):
        def probability_gradients(self, theta):
            dp = -0.4 * np.sin(np.asarray(theta)[..., 0])
            return np.stack([dp, -dp], axis=-1)[..., None]

    env = make_user_env(model=Graded())
    theta = np.linspace(0.1, 3.0, 7)[:, None]
    np.testing.assert_array_equal(env.unwrapped.variant.fisher_information(theta),
                                  Graded().fisher_information(theta))


@pytest.mark.parametrize("qfi, message", [
    (np.eye(2), r"returned shape \(2, 2\); a model with n_phases = 1 needs shape \(1, 1\)"),  # used to give bound 2.0
    (np.full((1, 1), np.nan), "returned NaN or infinite values"),  # used to give bound NaN
    (np.zeros((1, 1)), r"not positive definite \(eigenvalues \[0\.0\]\)"),  # used to be a bare LinAlgError
    (-np.ones((1, 1)), "not positive definite"),
    (np.ones((1, 1)) * 1j, "must return real numbers, got complex numbers"),
    (None, "returned None"),
])
def test_a_bad_quantum_fisher_information_is_an_error_naming_the_method(qfi, message):
    class BadQFI(WithQFI):
        def quantum_fisher_information(self):
            return qfi

    env = make_user_env(model=BadQFI())  # the env builds (the bound is asked for later)
    with pytest.raises(ValueError, match=f"BadQFI.quantum_fisher_information .*{message}"):
        _ = env.unwrapped.bound
    with pytest.raises(ValueError, match=f"BadQFI.quantum_fisher_information .*{message}"):
        evaluate(RandomAgent(env.action_space, seed=0), "Interferometer-v0",
                 {"model": BadQFI(), "low": 0.0, "high": np.pi}, truths=[[1.0], [2.0]], repetitions=1, n_probes=3)


def test_an_asymmetric_or_singular_two_phase_qfi_is_an_error():
    from interferometer_gym.physics import check_quantum_fisher_information

    class TwoPhase(InterferometerModel):
        name, n_phases, n_outcomes, outcome_labels = "TwoPhase", 2, 2, ("a", "b")
        matrix = np.eye(2)

        def probabilities(self, theta):
            return Halves().probabilities(theta)

        def quantum_fisher_information(self):
            return self.matrix

    model = TwoPhase()
    np.testing.assert_array_equal(check_quantum_fisher_information(model), np.eye(2))
    model.matrix = np.array([[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ValueError, match=r"TwoPhase\.quantum_fisher_information returned a matrix that is not symm"):
        model.qcrb()
    model.matrix = np.ones((2, 2))  # one combination of the phases unmeasured
    with pytest.raises(ValueError, match="not positive definite"):
        bound_of(model)


def test_integer_outcome_labels_are_refused():
    """``outcome_labels=(0, 1)`` used to be accepted (str() would have made names of them)."""
    for labels, error, message in [((0, 1), TypeError, r"got \(0, 1\): 0 is not a string"),
                                   (("a", "a"), ValueError, r"got \['a'\] more than once"),
                                   (("a", ""), ValueError, "got an empty label"),
                                   ("ab", TypeError, "sequence of n_outcomes = 2 distinct non-empty strings")]:
        bad = type("Labelled", (Halves,), {"outcome_labels": labels})
        with pytest.raises(error, match=f"Labelled.outcome_labels.*{message}"):
            make_user_env(model=bad())


def test_the_checks_change_no_number_of_a_good_user_model():
    """A subclass of the four-arm model is a user model (checked, NumPy path): it still equals the preset's
    likelihood to rounding, and the env runs."""
    class MyFourArm(FourArmInterferometer):
        pass

    env = gym.make("Interferometer-v0", model=MyFourArm(), low=0.0, high=np.pi, n_probes=20, n_particles=200)
    env.reset(seed=1)
    for _ in range(20):
        *_, info = env.step(env.action_space.sample())
    assert np.isfinite(info["qloss"]) and env.unwrapped.bound == 2.5
