"""MZ-v2: circular statistics on MZ's full range (docs/design.md §16).

The compiled kernels against the NumPy reference (``interferometer_gym.circular``), the exact grid posterior (the claim
that an even grid of ``N > n + 1`` points gives the circular moments exactly), the env's filter against an exact
posterior computed independently, the invariance of every loss under a rotation of the truth with the controls
turned back (the settings ``phi + c`` unchanged), the wrapping Liu-West move, and clear errors. The env contract
(checkers, pickling, determinism, vector == single) runs MZ-v2 through ``tests/test_envs.py`` and
``tests/test_vector_parity.py``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from interferometer_gym.analysis.exact_posterior import exact_estimates
from interferometer_gym.beliefs import ParticleFilter
from interferometer_gym.circular import (
    TWO_PI,
    circular_mean,
    into_period,
    period_point,
    row_circular_moments,
    wrap,
    wrapped,
    wrapped_squared_error,
    wrapped_squared_errors,
    wrapped_variance,
)
from interferometer_gym.families import ENV_VERSIONS, FAMILY_SPECS
from interferometer_gym.likelihoods import ModelLikelihood
from interferometer_gym.physics import MachZehnder


def test_compiled_twins_equal_the_numpy_reference():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-30, 30, 500), [np.pi, -np.pi, 0.0, TWO_PI, -1e-17, 3 * np.pi]])
    np.testing.assert_array_equal([wrapped(v) for v in x], wrap(x))
    for low in (0.0, -1.0, 2.5):
        np.testing.assert_array_equal([period_point(v, low) for v in x], into_period(x, low))
    for _ in range(20):
        phases = into_period(rng.normal(rng.uniform(0, TWO_PI), rng.uniform(0.01, 3.0), (200, 1)))
        w = rng.random(200)
        w /= w.sum()
        mean, cov = np.empty(1), np.empty((1, 1))
        phasors = np.stack([np.cos(phases), np.sin(phases)], axis=-1)
        row_circular_moments(w, phases, np.zeros(1), phasors, mean, cov)
        reference = circular_mean(w, phases[:, 0])
        assert abs(wrap(mean[0] - reference)) < 1e-12 and 0.0 <= mean[0] < TWO_PI
        assert cov[0, 0] == pytest.approx(wrapped_variance(w, phases[:, 0], mean[0]), rel=1e-12, abs=1e-15)
    estimate, truth = rng.uniform(0, TWO_PI, (50, 2)), rng.uniform(0, TWO_PI, (50, 2))
    out = np.empty(50)
    wrapped_squared_errors(estimate, truth, out)
    np.testing.assert_allclose(out, wrapped_squared_error(estimate, truth).sum(axis=1), rtol=1e-14)


def mz_first_moment(n_grid: int, controls: np.ndarray, outcomes: np.ndarray, visibility: float) -> complex:
    """``E e^{i phi}`` of the MZ posterior on an even grid of ``n_grid`` cell centres of ``[0, 2 pi)``."""
    phi = TWO_PI * (np.arange(n_grid) + 0.5) / n_grid
    p0 = 0.5 * (1 + visibility * np.cos(phi[None] + controls[:, None]))
    w = np.prod(np.where(outcomes[:, None] == 0, p0, 1 - p0), axis=0)
    return complex(np.sum(w * np.exp(1j * phi)) / np.sum(w))


@pytest.mark.parametrize("n", [3, 6, 12])
def test_an_even_grid_of_n_plus_2_points_gives_the_exact_circular_mean_after_n_probes(n):
    # the posterior after n probes is a trigonometric polynomial of degree n, its product with e^{i phi} one of
    # degree n + 1; an even grid of N points sums every harmonic below N exactly, so N >= n + 2 is exact
    rng = np.random.default_rng(n)
    controls, outcomes = rng.uniform(-np.pi, np.pi, n), rng.integers(0, 2, n)
    exact = mz_first_moment(20_000, controls, outcomes, 0.9)
    assert abs(mz_first_moment(n + 2, controls, outcomes, 0.9) - exact) < 1e-13
    assert abs(mz_first_moment(n + 1, controls, outcomes, 0.9) - exact) > 1e-9  # one point fewer is not


def run_env(env_id: str, truth: float, actions: np.ndarray, seed: int = 5, **kwargs) -> dict[str, np.ndarray]:
    env = gym.make(env_id, n_probes=len(actions), **kwargs)
    obs, info = env.reset(seed=seed, options={"true_phase": [truth]})
    record = {key: [] for key in ("estimate", "qloss", "control", "outcome", "obs", "reward")}
    for action in actions:
        obs, reward, _, _, info = env.step(np.array([action], dtype=np.float32))
        for key in ("estimate", "control"):
            record[key].append(info[key][0])
        record["qloss"].append(info["qloss"])
        record["outcome"].append(info["outcome"])
        record["obs"].append(obs)
        record["reward"].append(reward)
    return {key: np.array(value) for key, value in record.items()}


@pytest.mark.parametrize("truth", [0.02, 3.0, TWO_PI - 0.05])
def test_the_v2_filter_is_the_exact_posterior(truth):
    rng = np.random.default_rng(int(truth * 100))
    run = run_env("MZ-v2", truth, rng.uniform(-1, 1, 60), visibility=0.95)
    exact = exact_estimates(run["control"][None], run["outcome"][None], 0.0, TWO_PI, True, 0.95, n_grid=8192)[0]
    assert np.max(np.abs(wrap(run["estimate"] - exact))) < 1e-9
    np.testing.assert_allclose(run["qloss"], wrapped_squared_error(exact, truth), rtol=1e-7, atol=1e-15)
    # the observed spread: the posterior's mean squared wrapped distance to its circular mean, computed here
    phi = TWO_PI * (np.arange(8192) + 0.5) / 8192
    p0 = 0.5 * (1 + 0.95 * np.cos(phi[None] + run["control"][:, None]))
    w = np.prod(np.where(run["outcome"][:, None] == 0, p0, 1 - p0), axis=0)
    assert run["obs"][-1][2] == pytest.approx(wrapped_variance(w, phi, exact[-1]), rel=1e-5)


def test_rotating_the_truth_with_the_controls_turned_back_leaves_every_loss_unchanged():
    # the device sees phi + c: the truth turned by s and the controls by -s (the same settings, the same outcomes)
    # is the same experiment turned by s; on v2 every loss is the same, on v1 (Euclidean) it is not
    rng = np.random.default_rng(3)
    actions = (rng.integers(-512, 512, 40) / 1024).astype(np.float32)  # dyadic: actions - delta are exact
    delta = np.float32(0.25)  # the shift s = delta pi of the truth
    for reward in ("log_qloss", "log_posterior_mse", "trace"):
        base = run_env("MZ-v2", 0.1, actions, reward=reward)
        turned = run_env("MZ-v2", 0.1 + float(delta) * np.pi, actions - delta, reward=reward)
        np.testing.assert_array_equal(base["outcome"], turned["outcome"])
        np.testing.assert_allclose(turned["qloss"], base["qloss"], rtol=1e-7, atol=1e-14)
        # the uniform prior has no circular mean (its first moment is 0: the estimate at reset is the argument of
        # rounding noise), so a first reward that reads the truth is the one that may differ
        first = 0 if reward == "trace" else 1
        np.testing.assert_allclose(turned["reward"][first:], base["reward"][first:], rtol=1e-6, atol=1e-9)
        assert np.max(np.abs(wrap(turned["estimate"] - base["estimate"] - float(delta) * np.pi))) < 1e-9
    # near the ends of the box: the Euclidean metric of v1 changes under the same turn, the circular one does not
    base = run_env("MZ-v1", 0.05, actions, particles="grid")
    turned = run_env("MZ-v1", 0.05 + float(delta) * np.pi, actions - delta, particles="grid")
    assert np.max(np.abs(turned["qloss"] - base["qloss"])) > 0.1


def test_the_circular_liu_west_move_wraps_across_the_ends_of_the_box():
    rng = np.random.default_rng(1)
    proxy = ModelLikelihood(MachZehnder())
    pf = ParticleFilter(proxy, [0.0], [TWO_PI], 2, 400, resample="soft_liu_west", circular=True)
    # a posterior peaked at the box's ends (0 = 2 pi) in row 0, in the middle in row 1
    for b, centre in ((0, 0.0), (1, np.pi)):
        cloud = into_period(rng.normal(centre, 0.3, (1, 400, 1)))
        pf.reset([b], cloud)
    before = pf.mean.copy()
    pf.weights[:] = rng.random((2, 400)) ** 8  # a degenerate cloud: the next update resamples
    pf.weights /= pf.weights.sum(axis=1, keepdims=True)
    pf.update(np.zeros((2, 1)), np.zeros(2, dtype=np.int64), [np.random.default_rng(i) for i in range(2)])
    assert np.all((pf.particles >= 0.0) & (pf.particles < TWO_PI))
    assert np.all(pf.ess > 200)  # resampled
    near_ends = np.minimum(pf.particles[0, :, 0], TWO_PI - pf.particles[0, :, 0])
    assert np.mean(pf.particles[0, :, 0] < 1.0) > 0.2 and np.mean(pf.particles[0, :, 0] > TWO_PI - 1.0) > 0.2
    assert np.max(near_ends) < 2.0  # the peak stayed one peak across the ends, not smeared over the box
    assert np.all(np.abs(wrap(pf.mean[:, 0] - before[:, 0])) < 0.5)
    assert np.all(pf.covariance[:, 0, 0] < 0.5)  # the wrapped spread: Euclidean, row 0 would be about pi^2


def test_v2_is_circular_only_on_the_full_range_and_the_half_range_is_v1():
    for phase_range, circular in (("full", True), ("half", False)):
        env = gym.make("MZ-v2", phase_range=phase_range).unwrapped
        assert env.variant.circular is circular and env.engine.belief.circular is circular
    half_v1, half_v2 = (run_env(env_id, 1.0, np.linspace(-1, 1, 30), phase_range="half") for env_id in
                        ("MZ-v1", "MZ-v2"))
    for key in half_v1:
        np.testing.assert_array_equal(half_v1[key], half_v2[key])
    full = gym.make("MZ-v2").unwrapped.variant
    assert full.fixed_particles is not None and full.resample is None and full.n_particles == 1000
    assert ENV_VERSIONS[2].circular and not ENV_VERSIONS[1].circular
    assert FAMILY_SPECS["MZ"].versions == (0, 1, 2) and FAMILY_SPECS["FourArm"].versions == (0, 1)


def test_bad_input_gets_a_clear_error():
    env = gym.make("MZ-v2")
    with pytest.raises(ValueError, match="one period"):
        env.reset(options={"true_phase": [TWO_PI]})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan], dtype=np.float32))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(gym.error.Error, match="FourArm"):
        gym.make("FourArm-v2")
    with pytest.raises(ValueError, match="one period"):
        ParticleFilter(ModelLikelihood(MachZehnder()), [0.0], [np.pi], 1, 10, circular=True)


def test_the_evaluation_of_mz_v2_reports_the_wrapped_qloss_and_the_holevo_variance(tmp_path):
    from interferometer_gym.circular import holevo_variance_of_errors
    from interferometer_gym.evaluation import (
        CIRCULAR_CURVES,
        evaluate,
        load_results,
        protocol_truths,
        rollout_info,
        save_results,
    )

    class Alternate:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.where(obs[:, 1:2] * 100 % 2 < 1, 0.5, -0.5).astype(np.float32), None

    sizes = {"n_truths": 4, "repetitions": 3, "n_probes": 12}
    results = evaluate(Alternate(), "MZ-v2", **sizes)
    assert set(CIRCULAR_CURVES) <= set(results["curves"]) and results["env"] == "MZ-v2"
    save_results(results, tmp_path / "v2.json")
    assert load_results(tmp_path / "v2.json")["curves"]["holevo_variance"] == results["curves"]["holevo_variance"]
    runs = rollout_info(Alternate(), "MZ-v2", {}, protocol_truths("MZ-v2", "core")[:4], 3, 10**6, n_probes=12,
                        keys=("qloss", "estimate", "true_phase"))
    error = runs["estimate"][..., -1, 0] - runs["true_phase"][..., -1, 0]
    assert results["curves"]["strict_mean"][-1] == pytest.approx(np.mean(wrap(error) ** 2), rel=1e-12)
    assert results["curves"]["holevo_variance"][-1] == pytest.approx(
        holevo_variance_of_errors(runs["estimate"][..., -1, 0], runs["true_phase"][..., -1, 0]), rel=1e-9)
    assert not set(CIRCULAR_CURVES) & set(evaluate(Alternate(), "MZ-v1", **sizes)["curves"])


def test_exact_posterior_script_prints_the_a_b_and_refuses_what_it_cannot_compute():
    from scripting import assert_clean_error, run_script

    result = run_script("exact_posterior.py", "--env", "MZ-v2", "--n-truths", "2", "--repetitions", "2")
    assert result.returncode == 0, result.stderr[-2000:]
    row = result.stdout.strip().splitlines()[-1]
    assert row.startswith("| MZ-v2, core (4) |") and row.endswith("| 0 (0.0%) |"), row  # the grid is exact
    assert_clean_error(run_script("exact_posterior.py", "--env", "MZ-v2", "--env-kwargs", '{"particles": "sobol"}',
                                  "--n-truths", "2", "--repetitions", "2"), "particles")
    from interferometer_gym.analysis.exact_posterior import exact_posterior_ab

    class Zero:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(obs), 1), dtype=np.float32), None

    with pytest.raises(ValueError, match="ideal Mach-Zehnder"):
        exact_posterior_ab(Zero(), "MZ-v2", {"device": "imperfect"}, n_truths=2, repetitions=2)
