"""Devices: the imperfect chips (every knob), make_chip, the recorded-data device, and their use in the envs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import interferometer_gym  # noqa: F401  (registers the envs)
from interferometer_gym.calibration import CalibrationData, RecordedDevice, collect, regular_grid
from interferometer_gym.devices import (
    CHIP_SEED,
    IdealDevice,
    ImperfectChip,
    ImperfectMZ,
    make_chip,
    quarter_unitary,
)
from interferometer_gym.physics import FOURARM_OUTCOME_PAIRS, FourArmInterferometer, MachZehnder, balanced_quarter

PI = np.pi
IDEAL_FOURARM_KNOBS = {"etas": np.full((2, 4), 0.5), "quarter_offsets": np.zeros((2, 4)), "arm_offsets": np.zeros(3),
                       "indistinguishability": 1.0, "crosstalk": np.eye(3), "bunched_efficiency": 1.0}


@pytest.fixture(scope="module")
def settings() -> np.ndarray:
    return np.random.default_rng(0).uniform(-PI, PI, (500, 3))


def total_variation(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    return 0.5 * np.abs(p - q).sum(axis=-1)


def reference_probabilities(chip: ImperfectChip, theta: np.ndarray) -> np.ndarray:
    """Brute force from the full 4x4 unitary: permanents for bosons, summed probabilities for distinguishable."""
    effective = theta @ chip.crosstalk.T + chip.arm_offsets
    first, second = chip.quarters
    probs = np.empty((*theta.shape[:-1], 10))
    for b, phases in enumerate(effective):
        u = second @ np.diag(np.exp(1j * np.r_[0.0, phases])) @ first
        for d, (k, m) in enumerate(FOURARM_OUTCOME_PAIRS):
            sym = 2.0 if k == m else 1.0
            bosonic = abs(u[k, 2] * u[m, 3] + u[k, 3] * u[m, 2]) ** 2 / sym
            classical = (abs(u[k, 2] * u[m, 3]) ** 2 + abs(u[k, 3] * u[m, 2]) ** 2) / sym
            x = chip.indistinguishability
            probs[b, d] = (x * bosonic + (1 - x) * classical) * (chip.bunched_efficiency if k == m else 1.0)
    return probs / probs.sum(axis=-1, keepdims=True)


# -- quarters and the ideal limit -----------------------------------------------------------------
def test_balanced_couplers_reproduce_the_ideal_quarter():
    np.testing.assert_allclose(quarter_unitary(np.full(4, 0.5), np.zeros(4)), balanced_quarter(), atol=1e-15)
    q = quarter_unitary(np.array([0.4, 0.55, 0.6, 0.45]), np.array([0.1, -0.2, 0.3, 0.0]))
    np.testing.assert_allclose(q @ q.conj().T, np.eye(4), atol=1e-14)
    assert np.abs(q - balanced_quarter()).max() > 0.05


def test_ideal_knobs_equal_the_ideal_device(settings):
    ideal = IdealDevice(FourArmInterferometer()).probabilities(settings)
    np.testing.assert_allclose(ImperfectChip().probabilities(settings), ideal, atol=1e-12, rtol=0)
    chip = make_chip(CHIP_SEED, **IDEAL_FOURARM_KNOBS)
    np.testing.assert_allclose(chip.probabilities(settings), ideal, atol=1e-12, rtol=0)
    mz = make_chip(CHIP_SEED, family="MZ", visibility=1.0, phase_offset=0.0, control_gain=1.0)
    np.testing.assert_allclose(mz.probabilities(settings[:, :1]), MachZehnder().probabilities(settings[:, :1]),
                               atol=1e-12, rtol=0)


# -- the published chip ---------------------------------------------------------------------------
def test_chip_probabilities_are_normalised_and_match_brute_force(settings):
    chip = make_chip(CHIP_SEED)
    probs = chip.probabilities(settings)
    assert probs.shape == (500, 10)
    assert np.all(probs >= 0) and np.all(probs <= 1)
    np.testing.assert_allclose(probs.sum(axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(probs, reference_probabilities(chip, settings), atol=1e-12)
    assert chip.probabilities(settings.reshape(5, 100, 3)).shape == (5, 100, 10)


def test_chip_differs_visibly_from_ideal(settings):
    ideal = FourArmInterferometer().probabilities(settings)
    distance = total_variation(make_chip(CHIP_SEED).probabilities(settings), ideal).mean()
    print(f"published chip (seed {CHIP_SEED}): mean TV distance to the ideal likelihood {distance:.3f}")
    assert distance > 0.05, f"mean TV distance {distance:.3f}"
    mz = make_chip(CHIP_SEED, family="MZ")
    mz_distance = total_variation(mz.probabilities(settings[:, :1]), MachZehnder().probabilities(settings[:, :1]))
    assert mz_distance.mean() > 0.01, f"MZ mean TV distance {mz_distance.mean():.3f}"


def test_make_chip_is_reproducible_from_the_seed(settings):
    a, b, c = make_chip(11), make_chip(11), make_chip(12)
    assert a.params == b.params and a.params["seed"] == 11
    np.testing.assert_array_equal(a.probabilities(settings), b.probabilities(settings))
    assert a.params != c.params
    assert total_variation(a.probabilities(settings), c.probabilities(settings)).mean() > 1e-3
    assert make_chip(11, family="MZ").params == make_chip(11, family="MZ").params


def test_make_chip_knob_distributions():
    knobs = [make_chip(seed).params for seed in range(200)]
    etas = np.array([k["etas"] for k in knobs])
    assert abs(etas.mean() - 0.5) < 0.005 and 0.025 < etas.std() < 0.035
    x = np.array([k["indistinguishability"] for k in knobs])
    assert x.min() >= 0.9 and x.max() <= 0.97
    crosstalk = np.array([k["crosstalk"] for k in knobs])
    np.testing.assert_array_equal(crosstalk[:, np.arange(3), np.arange(3)], 1.0)
    assert 0.025 < crosstalk[:, ~np.eye(3, dtype=bool)].std() < 0.035
    assert 0.08 < np.std([k["arm_offsets"] for k in knobs]) < 0.12
    assert all(k["bunched_efficiency"] == 0.5 for k in knobs)


def test_overrides_change_only_the_named_knob(settings):
    base = make_chip(CHIP_SEED)
    for name, ideal_value in IDEAL_FOURARM_KNOBS.items():
        chip = make_chip(CHIP_SEED, **{name: ideal_value})
        changed = {key for key in base.params if base.params[key] != chip.params[key]}
        assert changed == {name}
        # every knob matters: making it ideal moves the likelihood
        assert total_variation(chip.probabilities(settings), base.probabilities(settings)).mean() > 1e-3, name


def test_single_knobs_act_as_documented(settings):
    ideal = FourArmInterferometer()
    mixing = np.eye(3) + 0.05 * np.array([[0, 1, 0], [1, 0, -1], [0, 2, 0]])
    np.testing.assert_allclose(ImperfectChip(crosstalk=mixing).probabilities(settings),
                               ideal.probabilities(settings @ mixing.T), atol=1e-12)
    offsets = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(ImperfectChip(arm_offsets=offsets).probabilities(settings),
                               ideal.probabilities(settings + offsets), atol=1e-12)
    bunched = np.array([k == m for k, m in FOURARM_OUTCOME_PAIRS])
    weighted = ideal.probabilities(settings) * np.where(bunched, 0.5, 1.0)
    np.testing.assert_allclose(ImperfectChip(bunched_efficiency=0.5).probabilities(settings),
                               weighted / weighted.sum(axis=-1, keepdims=True), atol=1e-12)
    # fully distinguishable photons: no two-photon interference, so no Hong-Ou-Mandel suppression at all
    classical = ImperfectChip(indistinguishability=0.0).probabilities(settings)
    np.testing.assert_allclose(classical.sum(axis=-1), 1.0, atol=1e-12)
    assert total_variation(classical, ideal.probabilities(settings)).mean() > 0.1


def test_chip_input_errors():
    with pytest.raises(ValueError, match="unknown FourArm chip knobs \\['visibility'\\]"):
        make_chip(1, visibility=0.9)
    with pytest.raises(ValueError, match="unknown family"):
        make_chip(1, family="ThreeArm")
    with pytest.raises(TypeError, match="seed"):
        make_chip(1.5)
    with pytest.raises(ValueError, match="etas must lie in"):
        ImperfectChip(etas=np.full((2, 4), 1.5))
    with pytest.raises(ValueError, match="crosstalk must be"):
        ImperfectChip(crosstalk=np.eye(2))
    with pytest.raises(ValueError, match="indistinguishability"):
        ImperfectChip(indistinguishability=1.2)
    with pytest.raises(ValueError, match="bunched_efficiency"):
        ImperfectChip(bunched_efficiency=0.0)
    with pytest.raises(ValueError, match="visibility"):
        ImperfectMZ(visibility=-0.1)
    with pytest.raises(ValueError, match="shape"):
        make_chip(1).probabilities(np.zeros((4, 2)))


def test_imperfect_mz_formula():
    mz = ImperfectMZ(visibility=0.9, phase_offset=0.2, control_gain=1.05)
    theta = np.linspace(-PI, 2 * PI, 50)[:, None]
    expected = 0.5 * (1 + 0.9 * np.cos(1.05 * theta[:, 0] + 0.2))
    np.testing.assert_allclose(mz.probabilities(theta)[:, 0], expected, atol=1e-15)


# -- recorded data --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def recorded_fourarm() -> CalibrationData:
    grid = regular_grid(8, -PI, PI, 3, endpoint=False)
    return collect(make_chip(CHIP_SEED), grid, 200, np.random.default_rng(1), progress=False)


def test_recorded_device_returns_nearest_grid_frequencies(recorded_fourarm):
    data, device = recorded_fourarm, RecordedDevice(recorded_fourarm)
    assert data.metadata["device_params"] == make_chip(CHIP_SEED).params  # the truth travels with the data
    assert (device.family, device.n_phases, device.n_outcomes) == ("FourArm", 3, 10)
    rng = np.random.default_rng(2)
    rows = rng.integers(0, data.n_settings, 300)
    jitter = rng.uniform(-0.45, 0.45, (300, 3)) * data.grid.step
    np.testing.assert_array_equal(device.probabilities(data.settings[rows] + jitter), data.frequencies[rows])
    # periodic wrap: turns of 2 pi, and a setting just below pi is the grid point -pi
    np.testing.assert_array_equal(device.probabilities(data.settings[rows] + 2 * PI), data.frequencies[rows])
    np.testing.assert_array_equal(device.probabilities(np.full((1, 3), PI - 0.01)), data.frequencies[:1])
    outcomes = device.sample(data.settings[:4], [np.random.default_rng(i) for i in range(4)])
    assert outcomes.shape == (4,) and np.all((outcomes >= 0) & (outcomes < 10))


def test_recorded_device_non_periodic_grid_and_errors():
    grid = regular_grid(100, 0.0, PI, 1, endpoint=True)
    data = collect(IdealDevice(MachZehnder()), grid, 10, np.random.default_rng(0), progress=False)
    device = RecordedDevice(data)
    np.testing.assert_array_equal(device.probabilities(np.array([[-0.5], [PI + 0.5]])), data.frequencies[[0, 99]])
    with pytest.raises(ValueError, match="shape"):
        device.probabilities(np.zeros((3, 3)))
    with pytest.raises(TypeError, match="CalibrationData"):
        RecordedDevice(data.frequencies)
    with pytest.raises(ValueError, match="family 'MZ'"):
        gym.make("FourArm-v0", device=data)


# -- in the envs ----------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["FourArm-v0", "MZ-v0"])
def test_envs_accept_the_imperfect_chip(env_id):
    env = gym.make(env_id, device="imperfect", n_probes=5, n_particles=200)
    assert env.unwrapped.variant.device.params == make_chip(CHIP_SEED, family=env.unwrapped.family_name).params
    obs, info = env.reset(seed=3)
    for _ in range(5):
        obs, reward, terminated, _, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and np.isfinite(reward)
    assert terminated and info["probes_used"] == 5


def test_env_accepts_calibration_data(recorded_fourarm):
    env = gym.make("FourArm-v0", device=recorded_fourarm, n_probes=3, n_particles=200)
    variant = env.unwrapped.variant
    assert isinstance(variant.device, RecordedDevice) and variant.device_name == "recorded"
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(3, dtype=np.float32))
    assert 0 <= info["outcome"] < 10 and np.isfinite(reward)


def test_device_and_proxy_bases_are_abstract():
    """A Device must implement probabilities, a LikelihoodProxy __call__: instantiating without is a TypeError."""
    from interferometer_gym.devices import Device
    from interferometer_gym.likelihoods import LikelihoodProxy

    class NoProbabilities(Device):
        family, n_phases, n_outcomes = "MZ", 1, 2

    class NoCall(LikelihoodProxy):
        n_phases, n_outcomes = 1, 2

    with pytest.raises(TypeError, match="probabilities"):
        NoProbabilities()
    with pytest.raises(TypeError, match="__call__"):
        NoCall()


def test_make_chip_names_the_families_with_a_chip():
    from interferometer_gym.devices import CHIPS

    assert sorted(CHIPS) == ["FourArm", "MZ"]
    with pytest.raises(ValueError, match="unknown family 'Nope'"):
        make_chip(CHIP_SEED, family="Nope")


def test_a_user_model_env_has_no_imperfect_chip():
    from interferometer_gym.families import FAMILY_SPECS
    from interferometer_gym.physics import InterferometerModel

    class Custom(InterferometerModel):
        name, n_phases, n_outcomes, outcome_labels = "Custom", 1, 2, ("0", "1")

        def probabilities(self, theta):
            return MachZehnder().probabilities(theta)

    assert "Custom" not in FAMILY_SPECS
    with pytest.raises(ValueError, match=r"device='imperfect' is the published chip of a shipped family.*'Custom'"):
        gym.make("Interferometer-v0", model=Custom(), low=0.0, high=PI, device="imperfect")
    env = gym.make("Interferometer-v0", model=Custom(), low=0.0, high=PI, device=IdealDevice(MachZehnder()))
    assert env.reset(seed=0)[0].shape == (3,)
