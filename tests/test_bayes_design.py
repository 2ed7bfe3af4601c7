"""Experiment design on the particle cloud: outcome probabilities at candidates, the Bayes risk and the
information gain against brute force and QInfer, the belief view and bind hook, and the two agents."""

from __future__ import annotations

from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import interferometer_gym  # noqa: F401  (registers the ids)
from baselines import load_agent, make_agent
from baselines.bayes_design import BayesRiskAgent, InfoGainAgent, structured_controls
from interferometer_gym.calibration import GridSpec
from interferometer_gym.design import (
    expected_posterior_trace,
    expected_posterior_trace_from_amplitudes,
    information_gain,
)
from interferometer_gym.envs.variants import FAMILIES
from interferometer_gym.evaluation import rollout_info
from interferometer_gym.learned import TableLikelihood
from interferometer_gym.likelihoods import LikelihoodProxy, ModelLikelihood
from interferometer_gym.physics import FourArmInterferometer, MachZehnder
from interferometer_gym.qinfer_adapter import QInferFourArmModel, QInferMZModel, qinfer_updater


def random_cloud(model, rng, n_envs=3, n_particles=40, n_candidates=6):
    k = model.n_phases
    particles = rng.uniform(0.0, np.pi, (n_envs, n_particles, k))
    controls = rng.uniform(-np.pi, 0.0, (n_envs, n_candidates, k))
    weights = rng.random((n_envs, n_particles)) ** 3  # uneven, as after some updates
    return particles, controls, weights / weights.sum(axis=1, keepdims=True)


def model_probabilities(model, particles, controls):
    """``(B, K, D, M)`` by the NumPy model."""
    return model.probabilities(particles[:, None] + controls[:, :, None]).transpose(0, 1, 3, 2)


def brute_force_trace(probs, weights, particles):
    """``E_d Tr Cov`` by forming every hypothetical posterior (raw second moments, no centring)."""
    out = np.empty(probs.shape[:2])
    for b, j in np.ndindex(*out.shape):
        total = 0.0
        for d in range(probs.shape[2]):
            joint = weights[b] * probs[b, j, d]
            evidence = joint.sum()
            if evidence > 0:
                post = joint / evidence
                mean = post @ particles[b]
                total += evidence * (post @ (particles[b] ** 2).sum(axis=1) - mean @ mean)
        out[b, j] = total
    return out


def brute_force_information(probs, weights):
    out = np.empty(probs.shape[:2])
    for b, j in np.ndindex(*out.shape):
        p = probs[b, j]  # (D, M)
        marginal = p @ weights[b]
        with np.errstate(divide="ignore", invalid="ignore"):
            h_marginal = -np.sum(np.where(marginal > 0, marginal * np.log(marginal), 0.0))
            h_conditional = -np.sum(weights[b] * np.sum(np.where(p > 0, p * np.log(p), 0.0), axis=0))
        out[b, j] = h_marginal - h_conditional
    return out


# -- outcome probabilities at candidates ------------------------------------------------------------
@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
@pytest.mark.parametrize("model", [FourArmInterferometer(), MachZehnder(0.9), MachZehnder(1.0)], ids=repr)
def test_compiled_outcome_probabilities_equal_the_model_and_the_default(model):
    particles, controls, _ = random_cloud(model, np.random.default_rng(0))
    proxy = ModelLikelihood(model)
    assert proxy.compiled
    probs = proxy.outcome_probabilities(particles, controls)
    reference = model_probabilities(model, particles, controls)
    assert probs.shape == (3, 6, model.n_outcomes, 40) and probs.flags.c_contiguous
    np.testing.assert_allclose(probs, reference, rtol=0, atol=1e-13)
    default = LikelihoodProxy.outcome_probabilities(proxy, particles, controls)  # through prepare/evaluate
    np.testing.assert_allclose(default, reference, rtol=0, atol=1e-13)
    buffer = np.empty_like(probs)
    assert proxy.outcome_probabilities(particles, controls, out=buffer) is buffer
    np.testing.assert_array_equal(buffer, probs)
    with pytest.raises(ValueError, match="out must be"):
        proxy.outcome_probabilities(particles, controls, out=np.empty(probs.shape, np.float32))


def test_table_outcome_probabilities_normalise_the_shipped_posterior():
    env = gym.make("FourArm-v0", update="learned")
    proxy = env.unwrapped.variant.proxy
    rng = np.random.default_rng(1)
    particles = env.unwrapped.variant.fixed_particles[None, rng.choice(1000, 30)]
    controls = rng.uniform(-np.pi, 0.0, (1, 4, 3))
    probs = proxy.outcome_probabilities(particles, controls)
    np.testing.assert_allclose(probs.sum(axis=2), 1.0, atol=1e-12)
    raw = proxy(particles + controls[:, 2:3], np.array([5]))  # the table read at one candidate, one outcome
    totals = sum(proxy(particles + controls[:, 2:3], np.array([d])) for d in range(10))
    np.testing.assert_allclose(probs[0, 2, 5], (raw / totals)[0], atol=1e-12)


@pytest.mark.parametrize("interpolation", ["nearest", "linear"])
@pytest.mark.parametrize(("k", "periodic"), [(3, True), (1, True), (2, False)])
def test_compiled_table_outcome_probabilities_equal_the_default(interpolation, k, periodic):
    grid = GridSpec(k, 6, -np.pi, np.pi, periodic)
    rng = np.random.default_rng(k)
    table = rng.random((4, grid.n_points)) ** 2
    table[:, : grid.n_points // 3] = 0.0  # settings where every outcome reads 0 give 0
    proxy = TableLikelihood(table, grid, interpolation)
    particles = rng.uniform(-4.0, 4.0, (3, 50, k))  # beyond a non-periodic grid's ends too
    controls = rng.uniform(-np.pi, 0.0, (3, 7, k))
    default = LikelihoodProxy.outcome_probabilities(proxy, particles, controls)  # per candidate and outcome
    assert np.any(default.sum(axis=2) == 0) and np.any(default.sum(axis=2) > 0)
    buffer = np.empty_like(default)
    assert proxy.outcome_probabilities(particles, controls, out=buffer) is buffer
    np.testing.assert_allclose(buffer, default, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(proxy.outcome_probabilities(particles[1:2], controls[1:2]), buffer[1:2])  # row alone
    with pytest.raises(ValueError, match="controls must have shape"):
        proxy.outcome_probabilities(particles, controls[:2])


@pytest.mark.parametrize("update", ["surrogate", "device"])
def test_overrides_equal_the_default(update):
    env = gym.make("FourArm-v0", update=update, device="imperfect")
    proxy = env.unwrapped.variant.proxy
    particles, controls, _ = random_cloud(FourArmInterferometer(), np.random.default_rng(2), 2, 20, 3)
    np.testing.assert_allclose(proxy.outcome_probabilities(particles, controls),
                               LikelihoodProxy.outcome_probabilities(proxy, particles, controls), atol=1e-6)


def test_outcome_probabilities_refuse_bad_shapes():
    proxy = ModelLikelihood(FourArmInterferometer())
    with pytest.raises(ValueError, match="particles must have shape"):
        proxy.outcome_probabilities(np.zeros((2, 5, 2)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="controls must have shape"):
        proxy.outcome_probabilities(np.zeros((2, 5, 3)), np.zeros((1, 3, 3)))
    with pytest.raises(ValueError, match="finite"):
        proxy.outcome_probabilities(np.zeros((2, 5, 3)), np.full((2, 3, 3), np.nan))


# -- the two utilities --------------------------------------------------------------------------
@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
@pytest.mark.parametrize("model", [FourArmInterferometer(), MachZehnder(1.0)], ids=repr)
def test_utilities_equal_brute_force(model):
    particles, controls, weights = random_cloud(model, np.random.default_rng(3))
    probs = ModelLikelihood(model).outcome_probabilities(particles, controls)
    np.testing.assert_allclose(expected_posterior_trace(probs, weights, particles),
                               brute_force_trace(probs, weights, particles), rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(information_gain(probs, weights, particles), brute_force_information(probs, weights),
                               rtol=1e-10, atol=1e-13)
    np.testing.assert_array_equal(information_gain(probs, weights, particles, work=np.empty_like(probs)),
                                  information_gain(probs, weights, particles))
    # several weight vectors per cloud (the lookahead's posteriors) = one call per vector
    stacked = np.stack([weights, weights[:, ::-1]], axis=1)
    both = expected_posterior_trace(probs, stacked, particles)
    np.testing.assert_array_equal(both[:, 0], expected_posterior_trace(probs, weights, particles))
    np.testing.assert_allclose(both[:, 1], brute_force_trace(probs, weights[:, ::-1], particles), rtol=1e-10)


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_trace_from_amplitudes_equals_the_trace_of_the_probabilities():
    model = FourArmInterferometer()
    proxy = ModelLikelihood(model)
    particles, controls, weights = random_cloud(model, np.random.default_rng(5))
    features, gains = proxy.amplitude_factors(particles, controls)
    assert features.shape == (3, 10, 40) and gains.shape == (3, 6, 10, 10)
    amplitudes = np.einsum("bjdp,bpm->bjdm", gains, features)  # the factorisation itself
    np.testing.assert_allclose(np.abs(amplitudes) ** 2, model_probabilities(model, particles, controls), atol=1e-13)
    stacked = np.stack([weights, weights[:, ::-1]], axis=1)
    probs = proxy.outcome_probabilities(particles, controls)
    np.testing.assert_allclose(expected_posterior_trace_from_amplitudes(features, gains, stacked, particles),
                               expected_posterior_trace(probs, stacked, particles), rtol=1e-12, atol=1e-15)
    # a narrow cloud (late in an episode): the moment matrices keep full relative accuracy
    narrow = 1.2 + 1e-3 * np.random.default_rng(6).standard_normal((3, 40, 3))
    features, gains = proxy.amplitude_factors(narrow, controls)
    np.testing.assert_allclose(expected_posterior_trace_from_amplitudes(features, gains, weights, narrow),
                               brute_force_trace(proxy.outcome_probabilities(narrow, controls), weights, narrow),
                               rtol=1e-8)
    with pytest.raises(ValueError, match="gains must have shape"):
        expected_posterior_trace_from_amplitudes(features, gains[:, :, :, :5], weights, narrow)
    with pytest.raises(ValueError, match="weights must have shape"):
        expected_posterior_trace_from_amplitudes(features, gains, weights[:, :5], narrow)


@pytest.mark.parametrize("update,device,kwargs", [("device", "imperfect", {}), ("learned", "ideal", {}),
                                                   ("likelihood", "ideal", {"env": "MZ-v0"})])
def test_only_the_ideal_fourarm_likelihood_has_amplitude_factors(update, device, kwargs):
    env = gym.make(kwargs.get("env", "FourArm-v0"), update=update, device=device)
    proxy = env.unwrapped.variant.proxy
    k = proxy.n_phases
    assert proxy.amplitude_factors(np.zeros((1, 4, k)), np.zeros((1, 2, k))) is None


def test_information_gain_with_impossible_outcomes():
    """MZ with V = 1 at theta = 0 or pi: P = 0 exactly for one outcome (0 log 0 = 0)."""
    particles = np.array([[[0.0], [np.pi], [np.pi / 2]]])
    controls = np.array([[[0.0], [np.pi / 2]]])
    weights = np.array([[0.5, 0.25, 0.25]])
    probs = ModelLikelihood(MachZehnder(1.0)).outcome_probabilities(particles, controls)
    assert np.any(probs == 0.0)
    np.testing.assert_allclose(information_gain(probs, weights, particles), brute_force_information(probs, weights),
                               atol=1e-15)


@pytest.mark.parametrize("qmodel,model", [(QInferFourArmModel(), FourArmInterferometer()),
                                          (QInferMZModel(1.0), MachZehnder(1.0))], ids=["FourArm", "MZ"])
def test_expected_trace_equals_qinfer_bayes_risk(qmodel, model):
    particles, controls, weights = random_cloud(model, np.random.default_rng(4), n_envs=1, n_particles=200,
                                                n_candidates=5)
    probs = ModelLikelihood(model).outcome_probabilities(particles, controls)
    ours = expected_posterior_trace(probs, weights, particles)[0]
    updater = qinfer_updater(qmodel, particles[0], weights[0])
    np.testing.assert_array_equal(qmodel.Q, np.ones(model.n_phases))  # QInfer's loss matrix: the identity
    theirs = [updater.bayes_risk(qmodel.expparams(c)) for c in controls[0]]
    np.testing.assert_allclose(ours, np.ravel(theirs), rtol=0, atol=1e-9)
    factors = ModelLikelihood(model).amplitude_factors(particles, controls)
    if factors is not None:  # the four-arm model's moment path, on the same cloud
        np.testing.assert_allclose(expected_posterior_trace_from_amplitudes(*factors, weights, particles)[0],
                                   np.ravel(theirs), rtol=0, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_particles=st.integers(2, 30), spread=st.floats(1e-3, 1.0))
def test_probe_reduces_variance_and_information_is_bounded(seed, n_particles, spread):
    """Law of total variance: ``0 <= E_d Tr Cov(phi | d) <= Tr Cov(phi)``; ``0 <= I <= log D``."""
    rng = np.random.default_rng(seed)
    model = FourArmInterferometer()
    particles = 1.5 + spread * rng.standard_normal((1, n_particles, 3))
    controls = rng.uniform(-np.pi, 0.0, (1, 4, 3))
    weights = rng.random((1, n_particles)) + 1e-3
    weights /= weights.sum()
    probs = ModelLikelihood(model).outcome_probabilities(particles, controls)
    mean = weights[0] @ particles[0]
    prior_trace = weights[0] @ ((particles[0] - mean) ** 2).sum(axis=1)
    trace = expected_posterior_trace(probs, weights, particles)
    assert np.all(trace >= -1e-12 * prior_trace) and np.all(trace <= prior_trace * (1 + 1e-9) + 1e-15)
    gain = information_gain(probs, weights, particles)
    assert np.all(gain >= -1e-12) and np.all(gain <= np.log(model.n_outcomes) + 1e-12)


def test_utilities_refuse_bad_input():
    probs = np.full((1, 2, 2, 3), 0.5)
    particles = np.zeros((1, 3, 1))
    with pytest.raises(ValueError, match="weights must have shape"):
        expected_posterior_trace(probs, np.ones((1, 4)), particles)
    with pytest.raises(ValueError, match="non-negative"):
        information_gain(probs, np.array([[1.0, -1.0, 0.5]]), particles)
    with pytest.raises(ValueError, match="particles must have shape"):
        expected_posterior_trace(probs, np.ones((1, 3)), np.zeros((1, 2, 1)))


# -- the belief view and bind --------------------------------------------------------------------
def test_belief_view_is_read_only_and_current():
    env = gym.make("FourArm-v0", n_probes=5)  # wrapped: the view is reached through unwrapped
    env.reset(seed=0)
    env.step(env.action_space.sample())
    view = env.unwrapped.belief
    filt = env.unwrapped.engine.belief
    assert view.particles.shape == (1, 1000, 3) and view.weights.shape == (1, 1000)
    np.testing.assert_array_equal(view.particles, filt.particles)
    np.testing.assert_array_equal(view.mean, filt.mean)
    assert view.proxy is filt.proxy and view.family is env.unwrapped.variant.family
    for array in (view.particles, view.weights, view.mean, view.covariance):
        with pytest.raises(ValueError, match="read-only"):
            array[...] = 0.0
    assert filt.weights.flags.writeable  # the filter itself is untouched
    assert not hasattr(view, "true_phase")
    with pytest.raises(AttributeError):
        view.weights = np.zeros(3)  # frozen


def test_vector_env_belief_and_rollouts_bind_the_agent():
    envs = gym.make_vec("FourArm-v0", num_envs=3, vectorization_mode="vector_entry_point", n_probes=4)
    envs.reset(seed=0)
    assert envs.unwrapped.belief.particles.shape == (3, 1000, 3)

    class Recorder:
        bound: ClassVar[list[int]] = []  # shared by the instances, read on the class below

        def bind(self, env):
            self.bound.append(env.unwrapped.belief.weights.shape[0])

        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((obs.shape[0], 3), np.float32), state

    rollout_info(Recorder(), "FourArm-v0", None, np.full((5, 3), 1.0), 1, 10**6, n_probes=2, batch_size=2)
    assert Recorder.bound == [2, 2, 1]  # one bind per batch, with that batch's env


# -- the agents ------------------------------------------------------------------------------------
def episode_actions(agent, env, seed, n_steps):
    agent.bind(env)
    obs, _ = env.reset(seed=seed)
    actions = []
    for _ in range(n_steps):
        action, _ = agent.predict(obs)
        actions.append(action)
        obs, *_ = env.step(action)
    return np.array(actions)


@pytest.mark.parametrize("cls", [BayesRiskAgent, InfoGainAgent])
def test_seeded_determinism_and_the_control_box(cls):
    env = gym.make("FourArm-v0", n_probes=6)
    first = episode_actions(cls(env, n_candidates=8, seed=5), env, 1, 6)
    again = episode_actions(cls(env, n_candidates=8, seed=5), env, 1, 6)
    other = episode_actions(cls(env, n_candidates=8, seed=6), env, 1, 6)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    assert first.dtype == np.float32 and np.all(np.abs(first) <= 1.0)


def test_structured_candidates_lie_in_the_control_box():
    rng = np.random.default_rng(7)
    for key in (("FourArm", "half"), ("MZ", "full")):
        family = FAMILIES[key]
        k = family.n_phases
        estimate = rng.uniform(family.low, family.high, (50, k))
        std = rng.uniform(0.0, 2.0, (50, k))
        controls = structured_controls(estimate, std, rng.integers(0, 100, 50), np.array([0.5, 4.0]), family)
        assert controls.shape == (50, 5, k)
        assert np.all(controls >= family.control_low) and np.all(controls <= family.control_high)
        inside = np.all(np.abs(-estimate - family.control_low - 0.5 * (family.control_high - family.control_low))
                        <= 0.5 * (family.control_high - family.control_low), axis=1)
        np.testing.assert_allclose(controls[inside, 0], -estimate[inside])  # the first is c = -estimate


def test_batch_equals_single():
    """Structured candidates only (no random draws): a vector env's actions equal single envs' bit for bit."""
    envs = gym.make_vec("FourArm-v0", num_envs=3, vectorization_mode="vector_entry_point", n_probes=5)
    agent = BayesRiskAgent(envs, n_candidates=0)
    obs, _ = envs.reset(seed=10)
    batch = []
    for _ in range(5):
        actions, _ = agent.predict(obs)
        batch.append(actions)
        obs, *_ = envs.step(actions)
    env = gym.make("FourArm-v0", n_probes=5)
    for i in range(3):
        single = episode_actions(BayesRiskAgent(env, n_candidates=0), env, 10 + i, 5)
        np.testing.assert_array_equal(single, np.array(batch)[:, i])


def test_two_step_lookahead_equals_brute_force():
    env = gym.make("MZ-v0", n_probes=3)
    agent = BayesRiskAgent(env, n_candidates=3, lookahead=2, lookahead_candidates=2, seed=0)
    model = MachZehnder(1.0)
    particles, controls, weights = random_cloud(model, np.random.default_rng(8), n_envs=2, n_particles=15,
                                                n_candidates=5)
    probs = model_probabilities(model, particles, controls)
    one = expected_posterior_trace(probs, weights, particles)
    two = agent._two_step(ModelLikelihood(model), particles, weights, controls, one)
    for b in range(2):
        top = np.argsort(one[b], kind="stable")[:2]
        assert np.all(np.isinf(np.delete(two[b], top)))
        for j in top:
            value = 0.0
            for d in range(2):
                joint = weights[b] * probs[b, j, d]
                post = joint / joint.sum()
                value += joint.sum() * brute_force_trace(probs[b:b + 1], post[None], particles[b:b + 1]).min()
            np.testing.assert_allclose(two[b, j], value, rtol=1e-10)


def test_fourarm_scores_take_the_moment_path_and_equal_the_probability_path():
    """BayesRiskAgent on the ideal four-arm likelihood scores through the amplitude factors, one step
    and two; the scores equal those of the probabilities (CloudDesignAgent.score_chunk)."""
    env = gym.make("FourArm-v0", n_probes=4)
    model = FourArmInterferometer()
    proxy = ModelLikelihood(model)
    particles, controls, weights = random_cloud(model, np.random.default_rng(9), n_envs=2, n_particles=30,
                                                n_candidates=5)
    for lookahead in (1, 2):
        agent = BayesRiskAgent(env, n_candidates=3, lookahead=lookahead, lookahead_candidates=2, seed=0)
        belief = type("Belief", (), {"particles": particles, "weights": weights, "proxy": proxy})()
        fast = agent.scores(belief, controls)
        agent.score_chunk = lambda *a, agent=agent: super(BayesRiskAgent, agent).score_chunk(*a)
        np.testing.assert_allclose(fast, agent.scores(belief, controls), rtol=1e-12)


def test_mz_full_range_resolves_the_mirror_ambiguity():
    """On [0, 2 pi) the twins phi and 2 pi - phi give the same data at c = 0; the agent tells them apart."""
    truths = np.array([[1.0], [2 * np.pi - 1.0], [2.5], [2 * np.pi - 2.5]])
    agent = make_agent("bayes_risk", gym.make("MZ-v0"), seed=0)
    info = rollout_info(agent, "MZ-v0", {"phase_range": "full"}, truths, 3, 10**6, n_probes=40,
                        keys=("estimate", "true_phase"))
    estimate, truth = info["estimate"][:, :, -1, 0], info["true_phase"][:, :, -1, 0]
    # the twins are 2 |pi - phi| >= 1.28 apart for these truths; the QCRB std at N = 40 is 0.16
    assert np.all(np.abs(estimate - truth) < 0.6), estimate
    assert np.all(np.abs(estimate - truth) < np.abs(estimate - (2 * np.pi - truth))), estimate


def test_saving_continues_the_stream(tmp_path):
    env = gym.make("FourArm-v0", n_probes=3)
    agent = make_agent("info_gain", env, seed=3)
    episode_actions(agent, env, 0, 2)
    path = agent.save(tmp_path / "agent.npz")
    loaded = load_agent(path, env=env)
    assert isinstance(loaded, InfoGainAgent) and loaded.metadata == agent.metadata
    np.testing.assert_array_equal(episode_actions(loaded, env, 1, 3), episode_actions(agent, env, 1, 3))


@pytest.mark.parametrize("update", ["learned", "frequency", "surrogate", "device"])
def test_every_update_variant_can_be_designed_for(update):
    env = gym.make("FourArm-v0", update=update, n_probes=2)
    actions = episode_actions(make_agent("bayes_risk", env, seed=0), env, 0, 2)
    assert np.all(np.abs(actions) <= 1.0)


def test_bad_kwargs_and_misuse_have_clear_errors():
    env = gym.make("FourArm-v0", n_probes=2)
    for kwargs, match in (({"n_candidates": -1}, "n_candidates"), ({"n_candidates": 2.5}, "n_candidates"),
                          ({"offsets": (1.0, -2.0)}, "offsets"), ({"lookahead": 3}, "lookahead"),
                          ({"lookahead_candidates": 0}, "lookahead_candidates")):
        with pytest.raises(ValueError, match=match):
            BayesRiskAgent(env, **kwargs)
    with pytest.raises(ValueError, match="Bayes risk only"):
        InfoGainAgent(env, lookahead=2)
    with pytest.raises(ValueError, match="family"):
        BayesRiskAgent(env).bind(gym.make("MZ-v0"))
    agent = BayesRiskAgent(env)
    envs = gym.make_vec("FourArm-v0", num_envs=2, vectorization_mode="vector_entry_point", n_probes=2)
    obs, _ = envs.reset(seed=0)
    with pytest.raises(ValueError, match="bind"):
        agent.predict(obs)  # bound to the single env, given the vector env's observations
