"""QInfer adapter: the compatibility fixes stay inside qinfer; the native filter equals qinfer.SMCUpdater."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy
import scipy.integrate
import scipy.linalg

from interferometer_gym.beliefs import ParticleFilter, uniform_particles
from interferometer_gym.likelihoods import ModelLikelihood
from interferometer_gym.physics import FourArmInterferometer, MachZehnder
from interferometer_gym.qinfer_adapter import (
    QInferFourArmModel,
    QInferInterferometerModel,
    QInferMZModel,
    import_qinfer,
    qinfer,
    qinfer_updater,
)


def qinfer_model_for(model) -> QInferInterferometerModel:
    return QInferMZModel(model.visibility) if isinstance(model, MachZehnder) else QInferFourArmModel()


def test_fixes_leave_numpy_and_scipy_alone():
    assert import_qinfer() is qinfer
    assert not hasattr(np, "int") and not hasattr(np, "float")
    if tuple(int(x) for x in scipy.__version__.split(".")[:2]) >= (1, 14):  # the alias was set for the import only
        assert not hasattr(scipy.integrate, "cumtrapz")
        assert qinfer.distributions.cumtrapz is scipy.integrate.cumulative_trapezoid
    else:  # SciPy still has cumtrapz: no alias was set
        assert qinfer.distributions.cumtrapz is scipy.integrate.cumtrapz
    assert qinfer.resamplers.la is not scipy.linalg
    assert scipy.linalg.sqrtm.__module__.startswith("scipy.")


def test_domains_work_without_numpy_aliases():
    assert qinfer.RealDomain().dtype is float
    np.testing.assert_array_equal(qinfer.IntegerDomain(min=0, max=3).values, [0, 1, 2, 3])
    assert qinfer.MultinomialDomain(n_meas=2, n_elements=3).values.shape == (6,)
    np.testing.assert_array_equal(QInferFourArmModel().domain(None).values, np.arange(10))


def test_old_sqrtm_interface_without_deprecation_warning():
    cov = np.array([[2.0, 0.3], [0.3, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        root, error = qinfer.resamplers.la.sqrtm(cov, disp=False)
        np.testing.assert_allclose(qinfer.resamplers.la.sqrtm(cov), root)
    np.testing.assert_allclose(root @ root, cov, atol=1e-12)
    assert 0.0 <= error < 1e-20
    assert qinfer.resamplers.la.sqrtm(np.full((2, 2), np.nan), disp=False)[1] == np.inf


@pytest.mark.parametrize("qmodel", [QInferMZModel(0.8), QInferFourArmModel()], ids=repr)
def test_model_likelihood_is_the_physics(qmodel):
    rng = np.random.default_rng(0)
    k = qmodel.n_modelparams
    phases = rng.uniform(0, np.pi, (7, k))
    controls = rng.uniform(-np.pi, 0, (4, k))
    outcomes = np.arange(qmodel.n_outcomes(None))
    like = qmodel.likelihood(outcomes, phases, qmodel.expparams(controls))
    assert like.shape == (len(outcomes), 7, 4)
    probs = qmodel.physics_model.probabilities(phases[None] + controls[:, None])  # (E, M, D)
    np.testing.assert_array_equal(like, probs.transpose(2, 1, 0))
    np.testing.assert_array_equal(qmodel.likelihood(2 % len(outcomes), phases, qmodel.expparams(controls[0])),
                                  probs[:1, :, 2 % len(outcomes)].T[None])
    with pytest.raises(ValueError, match="outcomes must lie"):
        qmodel.likelihood(np.array([len(outcomes)]), phases, qmodel.expparams(controls))
    with pytest.raises(ValueError, match="controls"):
        qmodel.expparams(np.zeros((2, k + 1)))


def test_models_valid_in_the_box():
    fourarm = QInferFourArmModel()
    np.testing.assert_array_equal(
        fourarm.are_models_valid(np.array([[0.0, 1.0, np.pi], [0.5, -0.01, 1.0], [0.5, 1.0, np.pi + 0.01]])),
        [True, False, False])
    np.testing.assert_array_equal(QInferMZModel().are_models_valid(np.array([[0.0], [6.0], [2 * np.pi + 0.1]])),
                                  [True, True, False])
    np.testing.assert_array_equal(QInferMZModel(phase_range="half").are_models_valid(np.array([[3.0], [3.2]])),
                                  [True, False])
    with pytest.raises(ValueError, match="phase_range"):
        QInferMZModel(phase_range="quarter")


def test_native_filter_equals_smc_updater(ideal_model, draw_observations):
    """Batch of 3 rows with their own particles and outcomes against one SMCUpdater per row (no resampling)."""
    n_envs, n_particles = 3, 400
    rng = np.random.default_rng(21)
    qmodel = qinfer_model_for(ideal_model)
    low, high = qmodel.family.low, qmodel.family.high
    particles = np.stack([uniform_particles(rng, low, high, n_particles) for _ in range(n_envs)])
    truths = uniform_particles(rng, low, high, n_envs)
    controls, outcomes = draw_observations(ideal_model, truths, 40, rng)
    pf = ParticleFilter(ModelLikelihood(ideal_model), low, high, n_envs, n_particles, resample=False)
    pf.reset(range(n_envs), particles)
    updaters = [qinfer_updater(qmodel, particles[b]) for b in range(n_envs)]
    log_evidence = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qinfer.ApproximationWarning)  # "small n_ess" notes; no resampling here
        for c, d in zip(controls, outcomes, strict=True):
            pf.update(c, d)
            log_evidence.append(pf.log_evidence.copy())
            for b, updater in enumerate(updaters):
                updater.update(int(d[b]), qmodel.expparams(c[b]))
    for b, updater in enumerate(updaters):
        assert updater.resample_count == 0
        # info["log_evidence"]: the log of QInfer's normalisation record, step by step
        np.testing.assert_allclose(np.array(log_evidence)[:, b], np.log(np.ravel(updater.normalization_record)),
                                   rtol=1e-10)
        np.testing.assert_array_equal(updater.particle_locations, particles[b])
        np.testing.assert_allclose(pf.weights[b], updater.particle_weights, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(pf.mean[b], updater.est_mean(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(pf.covariance[b], updater.est_covariance_mtx(), rtol=1e-9, atol=1e-12)


def test_impossible_outcome_matches_qinfer_skip():
    """V = 1: outcome 1 at theta = 0 is impossible; both filters ignore it and go on alike."""
    model, qmodel = MachZehnder(1.0), QInferMZModel(1.0)
    particles = np.array([[0.0], [2 * np.pi]])
    pf = ParticleFilter(ModelLikelihood(model), [0.0], [2 * np.pi], 1, 2, resample=False)
    pf.reset([0], particles[None])
    updater = qinfer_updater(qmodel, particles, weights=np.array([0.5, 0.5]))
    fallbacks = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", qinfer.ApproximationWarning)
        for control, outcome in [(0.0, 1), (0.3, 0), (0.0, 1), (1.0, 1)]:
            fallbacks.append(pf.update(np.array([[control]]), np.array([outcome]))[0])
            updater.update(outcome, qmodel.expparams([control]))
            np.testing.assert_allclose(pf.weights[0], updater.particle_weights, rtol=1e-12)
    assert fallbacks == [True, False, True, False]


def test_qinfer_liu_west_resampler_runs_in_the_box():
    """Fix 3 in use: qinfer's own resampler (its global-RNG draws; the checks do not depend on them)."""
    qmodel = QInferFourArmModel()
    rng = np.random.default_rng(4)
    truth = np.array([[0.4, 2.0, 2.9]])
    particles = uniform_particles(rng, qmodel.family.low, qmodel.family.high, 2000)
    updater = qinfer_updater(qmodel, particles, resample=True)
    fourarm = FourArmInterferometer()
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for _ in range(30):
            control = -np.pi * rng.random(3)
            probs = fourarm.probabilities(truth + control)[0]
            count = updater.resample_count
            updater.update(int(rng.choice(10, p=probs / probs.sum())), qmodel.expparams(control))
            assert np.all(qmodel.are_models_valid(updater.particle_locations))
            if updater.resample_count > count:
                np.testing.assert_allclose(updater.particle_weights, 1.0 / 2000)
    assert updater.resample_count >= 2


def test_updater_rejects_bad_particles_and_weights():
    qmodel = QInferMZModel()
    with pytest.raises(ValueError, match="particles"):
        qinfer_updater(qmodel, np.zeros((5, 2)))
    with pytest.raises(ValueError, match="weights"):
        qinfer_updater(qmodel, np.zeros((5, 1)), weights=-np.ones(5))
