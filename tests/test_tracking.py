"""The tracking evaluator (interferometer_gym/evaluation/tracking.py, docs/design.md §18): its per-probe curve and
steady-state tracking MSE from the rollouts' Qloss, their standard errors over episodes, the PCRB beside them,
determinism with a seed, and bad input."""

from __future__ import annotations

import json
import math

import gymnasium as gym
import numpy as np
import pytest
from scripting import assert_clean_error, run_script

from interferometer_gym.analysis.tracking_tasks import static_ratio
from interferometer_gym.evaluation import (
    EVALUATION_SEED,
    evaluate_tracking,
    rollout_qloss,
    tracking_truths,
)
from interferometer_gym.families import FAMILY_SPECS, TRACKING_TASKS, tracking_task
from interferometer_gym.pcrb import qfi_recursion, qfi_steady_state


class SweepAgent:
    """Controls that sweep the fringe: probe ``t``'s action ``(t * 0.37 mod 2) - 1`` on every phase, whatever the
    belief (enough to track a phase; the test is of the evaluator, not of the agent)."""

    def __init__(self, n_phases=1):
        self.n_phases, self.t = n_phases, 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        if episode_start is not None and np.all(episode_start):
            self.t = 0
        self.t += 1
        action = (self.t * 0.37) % 2.0 - 1.0
        return np.full((obs.shape[0], self.n_phases), action, dtype=np.float32), state


def _static(env_id="MZ-v2", **options):
    options = {"n_episodes": 6, "n_probes": 40, "burn_in": 10, **options}
    return evaluate_tracking(SweepAgent(), env_id, **options)


def test_the_curves_and_the_steady_state_are_the_rollouts_qloss():
    result = _static()
    family = FAMILY_SPECS["MZ"].at("full")
    truths = tracking_truths(family, 6, EVALUATION_SEED)
    qloss = rollout_qloss(SweepAgent(), "MZ-v2", None, truths, 1, EVALUATION_SEED, n_probes=40)[:, 0, :]
    assert result.mse_curve.shape == result.mse_curve_se.shape == result.pcrb_curve.shape == (40,)
    np.testing.assert_array_equal(result.mse_curve, qloss.mean(axis=0))
    np.testing.assert_allclose(result.mse_curve_se, qloss.std(axis=0, ddof=1) / math.sqrt(6), rtol=1e-12)
    per_episode = qloss[:, 10:].mean(axis=1)  # probes 11..40 of each episode
    assert result.steady_mse == pytest.approx(per_episode.mean(), rel=1e-12)
    # the standard error over episodes, by hand
    deviations = per_episode - per_episode.mean()
    assert result.steady_mse_se == pytest.approx(math.sqrt((deviations**2).sum() / 5 / 6), rel=1e-12)


def test_a_static_env_has_the_static_bound_and_no_steady_state():
    result = _static()
    family = FAMILY_SPECS["MZ"].at("full")
    np.testing.assert_array_equal(result.pcrb_curve, qfi_recursion(family, 0.0, 40).predicted)
    assert result.pcrb_curve[-1] == pytest.approx(family.bound / 40, rel=0.1)
    assert result.pcrb_steady is None and result.ratio is None and result.ratio_se is None
    assert result.drift == [0.0] and result.filter_drift == [0.0]
    assert result.mse_curve[-1] < result.mse_curve[0] / 4  # a still phase is learnt


def test_the_result_is_deterministic_with_its_seed():
    first, again = _static(), _static()
    np.testing.assert_array_equal(first.mse_curve, again.mse_curve)
    assert first.steady_mse == again.steady_mse
    other = _static(seed=EVALUATION_SEED + 100)
    assert other.steady_mse != first.steady_mse
    assert _static(batch_size=4).steady_mse == first.steady_mse  # batching changes nothing


def test_to_dict_is_json():
    record = json.loads(json.dumps(_static().to_dict()))
    assert record["env_id"] == "MZ-v2" and len(record["mse_curve"]) == 40 and record["burn_in"] == 10
    assert record["agent"] == "SweepAgent"


@pytest.mark.parametrize("task", sorted(t.env_id for t in TRACKING_TASKS.values()))
def test_a_tracking_task_reports_its_pcrb(task):
    env = gym.make(task).unwrapped
    family, drift = env.variant.family, env.config.drift
    env.close()
    agent = SweepAgent(family.n_phases)
    result = evaluate_tracking(agent, task, n_episodes=3, n_probes=30, burn_in=10)
    steady = qfi_steady_state(family, drift)
    assert result.pcrb_steady == steady.predicted
    assert result.ratio == pytest.approx(result.steady_mse / steady.predicted, rel=1e-14)
    assert result.ratio_se == pytest.approx(result.steady_mse_se / steady.predicted, rel=1e-14)
    assert result.burn_in == 10
    burn_in = tracking_task(task).burn_in  # burn_in=None: the task's
    assert evaluate_tracking(agent, task, n_episodes=2, n_probes=burn_in + 1).burn_in == burn_in


@pytest.mark.parametrize("options, error, message", [
    ({"n_episodes": 1}, ValueError, "n_episodes"),
    ({"burn_in": 40}, ValueError, "burn_in must be below n_probes"),
    ({"burn_in": -1}, ValueError, "burn_in"),
    ({"burn_in": None}, ValueError, "give burn_in="),
    ({"seed": 3}, ValueError, "seed"),
    ({"env_kwargs": {"n_probes": 5}}, ValueError, "n_probes"),
    ({"n_probes": 0}, ValueError, "n_probes"),
])
def test_bad_input_is_refused(options, error, message):
    with pytest.raises(error, match=message):
        _static(**options)


def test_an_agent_without_predict_is_refused():
    with pytest.raises(TypeError, match="predict"):
        evaluate_tracking(object(), "MZ-v2", n_episodes=2, burn_in=0)


def test_the_static_ratio_and_its_delta_method_se():
    ratio, se = static_ratio({"steady_mse": 0.3, "steady_mse_se": 0.03}, {"steady_mse": 0.1, "steady_mse_se": 0.005})
    assert ratio == pytest.approx(3.0, rel=1e-14)
    assert se == pytest.approx(3.0 * math.sqrt(0.1**2 + 0.05**2), rel=1e-14)


@pytest.mark.slow  # a fresh interpreter and every agent on both tasks: runs in CI's slow step (.ci/run)
def test_page_script_quick_run_writes_all_three_files(tmp_path):
    result = run_script("tracking_tasks.py", "--quick", "--out-dir", tmp_path, "--agents", "random", "fisher_greedy",
                        "--sweep", "MZTrack-v0:0.05")
    assert result.returncode == 0, result.stderr[-3000:]
    page = (tmp_path / "tracking.md").read_text()
    assert "## Targets" in page and "static filter (`" in page and "at other drifts" in page
    assert (tmp_path / "figures" / "tracking.png").stat().st_size > 0
    saved = json.loads((tmp_path / "tracking.json").read_text())
    assert set(saved["results"]) == set(saved["check"]) == {t.env_id for t in TRACKING_TASKS.values()}
    entry = saved["results"]["MZTrack-v0"]
    assert set(entry["agents"]) == {"random", "fisher_greedy"} and entry["static"]["env_kwargs"] == {
        "filter_drift": 0.0}
    assert "mse_curve" in entry["agents"][entry["best"]] and saved["sweeps"]["MZTrack-v0"][0]["drift"] == 0.05
    again = run_script("tracking_tasks.py", "--results", tmp_path / "tracking.json", "--out-dir", tmp_path,
                       "--overwrite")
    assert again.returncode == 0, again.stderr[-3000:]
    assert (tmp_path / "tracking.md").read_text() == page
    assert_clean_error(run_script("tracking_tasks.py", "--quick", "--out-dir", tmp_path), "overwrite")


def test_page_script_refuses_a_bad_sweep(tmp_path):
    assert_clean_error(run_script("tracking_tasks.py", "--sweep", "MZ-v0:0.1", "--out-dir", tmp_path), "--sweep")
    assert_clean_error(run_script("tracking_tasks.py", "--sweep", "MZTrack-v0:-1", "--out-dir", tmp_path), "drift")
    assert not list(tmp_path.iterdir())


def test_evaluate_script_runs_the_tracking_protocol_and_writes_its_result(tmp_path):
    """``scripts/evaluate.py --env MZTrack-v0``: the result ``evaluate_tracking`` gives for the same agent, episodes
    and seed, written once (no overwrite without asking); the probe-count flags it cannot honour are refused."""
    from baselines.registry import resolve_agent

    out = tmp_path / "track.json"
    args = ("--env", "MZTrack-v0", "--agent", "fisher-greedy", "--n-truths", "2", "--n-probes", "205", "--out", out)
    result = run_script("evaluate.py", *args)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "steady-state tracking MSE" in result.stdout
    saved = json.loads(out.read_text())
    variant = {"update": "likelihood", "device": "ideal", "phase_range": "full"}
    agent = resolve_agent("fisher-greedy", "MZTrack-v0", variant, {}, seed=0, n_probes=205)
    expected = evaluate_tracking(agent, "MZTrack-v0", n_episodes=2, env_kwargs=variant, n_probes=205,
                                 agent_name="fisher-greedy").to_dict()
    for key in ("env_id", "env_kwargs", "n_episodes", "n_probes", "burn_in", "seed", "drift", "agent"):
        assert saved[key] == expected[key], key
    np.testing.assert_allclose(saved["mse_curve"], expected["mse_curve"], rtol=1e-12)
    assert saved["steady_mse"] == pytest.approx(expected["steady_mse"], rel=1e-12)
    assert saved["ratio"] == pytest.approx(expected["ratio"], rel=1e-12)
    before = out.read_bytes()
    assert_clean_error(run_script("evaluate.py", *args), "overwrite")
    assert_clean_error(run_script("evaluate.py", *args[:4], "--own-truths", "3", "--out", tmp_path / "b.json"),
                       "--own-truths")
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["track.json"]
