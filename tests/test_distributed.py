"""The Ray backend: bit-identical rollouts and CEM agents against the local run, the split, clear errors.

The Ray tests start one local Ray with 2 CPUs for the module (skipped when Ray is not installed).
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import threading

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from baselines import load_agent
from baselines.agents import Agent
from baselines.cem import CEMConfig, train_cem
from baselines.sweep import ValidationProtocol, agent_config, run_sweep
from interferometer_gym.distributed import _put, check_backend, init_ray, split_range
from interferometer_gym.evaluation import evaluate, protocol_truths, rollout_info, rollout_qloss

ENV = "FourArm-v0"
SEED = 10**6


@pytest.fixture(scope="module")
def ray_session():
    ray = pytest.importorskip("ray")
    with pytest.MonkeyPatch.context() as patch:
        patch.delenv("RAY_ADDRESS", raising=False)  # always a fresh local cluster of 2 CPUs, never a user's one
        started = not ray.is_initialized()
        if started:
            ray.init(num_cpus=2, include_dashboard=False)
        yield ray
        if started:
            ray.shutdown()


@pytest.fixture(scope="module")
def cem_agent():
    return load_agent("cem", ENV)


@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
def test_importing_the_package_leaves_ray_out():
    code = ("import sys, interferometer_gym, interferometer_gym.evaluation, interferometer_gym.distributed, baselines, "
            "baselines.cem, baselines.sweep, interferometer_gym.integrations.rllib; "
            "assert 'ray' not in sys.modules, 'ray was imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


@given(st.integers(1, 500), st.integers(1, 50))
def test_split_range_covers_the_range_in_near_equal_contiguous_chunks(n, parts):
    chunks = split_range(n, parts)
    assert len(chunks) == min(n, parts)
    assert chunks[0][0] == 0 and chunks[-1][1] == n
    assert all(a[1] == b[0] for a, b in itertools.pairwise(chunks))
    sizes = [b - a for a, b in chunks]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1
    assert sizes == sorted(sizes, reverse=True)  # the longer chunks first


@pytest.mark.parametrize(("n", "parts"), [(0, 2), (3, 0), (2.5, 1), (3, None)])
def test_split_range_refuses_bad_sizes(n, parts):
    with pytest.raises(ValueError, match="split_range needs integers"):
        split_range(n, parts)


@pytest.mark.parametrize(("backend", "num_workers", "message"), [
    ("dask", None, "unknown backend 'dask'"),
    ("ray", 0, "num_workers must be an integer >= 1"),
    ("ray", 1.5, "num_workers must be an integer >= 1"),
    ("ray", True, "num_workers must be an integer >= 1"),
    ("local", 2, "needs backend='ray'"),
])
def test_bad_backend_or_worker_count_is_refused_before_any_work(backend, num_workers, message, cem_agent):
    with pytest.raises(ValueError, match=message):
        check_backend(backend, num_workers)
    with pytest.raises(ValueError, match=message):
        evaluate(cem_agent, ENV, n_truths=2, repetitions=1, n_probes=3, backend=backend, num_workers=num_workers)
    with pytest.raises(ValueError, match=message):
        train_cem(ENV, {"n_probes": 3}, CEMConfig(population=20, episodes=1, iterations=1), backend=backend,
                  num_workers=num_workers)


def test_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    with pytest.raises(ImportError, match=r'pip install -e "\.\[ray\]"'):
        init_ray()


def test_num_cpus_with_ray_address_is_refused(monkeypatch):
    pytest.importorskip("ray")
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6379")
    with pytest.raises(ValueError, match="num_cpus sizes a local cluster"):
        init_ray(num_cpus=2)


@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
@pytest.mark.parametrize("num_workers", [1, 2, 3, 7])  # 7 > the 5 truths: one chunk per truth
def test_ray_rollouts_are_bit_identical_to_local(num_workers, ray_session, cem_agent):
    truths = protocol_truths(ENV, "core")[:5]
    keys = ("qloss", "control", "estimate")
    local = rollout_info(cem_agent, ENV, {}, truths, 3, SEED, n_probes=12, batch_size=4, keys=keys)
    on_ray = rollout_info(cem_agent, ENV, {}, truths, 3, SEED, n_probes=12, batch_size=4, keys=keys,
                          backend="ray", num_workers=num_workers)
    assert sorted(on_ray) == sorted(local)
    for key in keys:
        assert on_ray[key].dtype == local[key].dtype
        np.testing.assert_array_equal(on_ray[key], local[key])
    qloss = rollout_qloss(cem_agent, ENV, {}, truths, 3, SEED, n_probes=12, backend="ray", num_workers=num_workers)
    np.testing.assert_array_equal(qloss, local["qloss"])


def test_ray_evaluation_gives_the_local_results(ray_session, cem_agent):
    sizes = {"n_truths": 4, "repetitions": 2, "n_probes": 30}
    local = evaluate(cem_agent, ENV, **sizes)
    on_ray = evaluate(cem_agent, ENV, **sizes, backend="ray", num_workers=2)
    assert on_ray["curves"] == local["curves"]
    assert {k: v for k, v in on_ray.items() if k != "wall_time_s"} == {k: v for k, v in local.items()
                                                                      if k != "wall_time_s"}


def test_ray_evaluation_with_default_worker_count(ray_session, cem_agent):
    truths = protocol_truths(ENV, "core")[:3]
    local = rollout_qloss(cem_agent, ENV, {}, truths, 2, SEED, n_probes=5)
    np.testing.assert_array_equal(rollout_qloss(cem_agent, ENV, {}, truths, 2, SEED, n_probes=5, backend="ray"), local)


class UnpicklableAgent:
    """An agent holding a lock, which cannot be pickled (with the wrapped agent's metadata: the evaluator runs it
    in the env modes the agent acts in)."""

    def __init__(self, agent):
        self.agent, self.lock, self.metadata = agent, threading.Lock(), agent.metadata

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return self.agent.predict(obs, state, episode_start, deterministic)


def test_unpicklable_agent_gets_a_clear_error(ray_session, cem_agent):
    agent = UnpicklableAgent(cem_agent)
    truths = protocol_truths(ENV, "core")[:2]
    rollout_qloss(agent, ENV, {}, truths, 1, SEED, n_probes=3)  # fine locally
    with pytest.raises(TypeError, match=r"agent \(UnpicklableAgent\) cannot be pickled to ship to Ray workers"):
        rollout_qloss(agent, ENV, {}, truths, 1, SEED, n_probes=3, backend="ray", num_workers=2)


def test_a_broken_ray_install_is_not_called_an_unpicklable_value():
    """Ray's serialiser imports its own dependencies (pyarrow, which may need another NumPy): their ImportError is
    Ray's, not the value's, and passes through as it is; a pickling failure is named as such."""

    class FailingRay:
        def __init__(self, error: Exception):
            self.error = error

        def put(self, value):
            raise self.error

    with pytest.raises(ImportError, match=r"^pyarrow requires NumPy 2\.0 or newer, found 1\.26\.4$"):
        _put(FailingRay(ImportError("pyarrow requires NumPy 2.0 or newer, found 1.26.4")), object(), "agent")
    with pytest.raises(TypeError, match=r"the agent \(int\) cannot be pickled to ship to Ray workers: no;"):
        _put(FailingRay(TypeError("no")), 1, "agent")


@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
@pytest.mark.parametrize("num_workers", [3])  # 20 candidates in shares of 7, 7, 6
def test_ray_cem_trains_the_local_agent(num_workers, ray_session):
    config = CEMConfig(population=20, episodes=2, iterations=3)
    env_kwargs = {"n_probes": 8, "observation": "log_clock", "action": "relative", "truth_margin": 0.3}
    rows_local, rows_ray = [], []
    local = train_cem(ENV, env_kwargs, config, seed=5, callback=rows_local.append)
    on_ray = train_cem(ENV, env_kwargs, config, seed=5, callback=rows_ray.append, backend="ray",
                       num_workers=num_workers)
    np.testing.assert_array_equal(on_ray.params, local.params)
    assert [{k: v for k, v in r.items() if k != "wall_s"} for r in rows_ray] == \
        [{k: v for k, v in r.items() if k != "wall_s"} for r in rows_local]
    assert {k: v for k, v in on_ray.metadata.items() if k != "wall_s"} == \
        {k: v for k, v in local.metadata.items() if k != "wall_s"}


TINY_CEM = {"population": 20, "episodes": 2, "budget": 1200}  # 3 generations of 10-probe episodes
TINY_VALIDATION = ValidationProtocol(n_truths=4, repetitions=2)


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_cem_sweep_end_to_end(ray_session, tmp_path):
    configs = [{**TINY_CEM, "sigma0": 0.3}, {**TINY_CEM, "sigma0": 0.6}]
    rows = run_sweep("cem", ENV, configs, [1, 2], tmp_path, {"n_probes": 10}, TINY_VALIDATION)
    assert [r["rank"] for r in rows] == [1, 2] and rows[0]["mean"] <= rows[1]["mean"]
    assert all(not r["failed"] and len(r["scores"]) == 2 for r in rows)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["trials"]) == 4 and summary["ranking"] == json.loads(json.dumps(rows))
    assert "| 1 | " in (tmp_path / "summary.md").read_text()
    for config_id, config in (("c0", configs[0]), ("c1", configs[1])):
        for seed in (1, 2):
            run = tmp_path / "runs" / f"{config_id}-seed{seed}"
            assert {"config.json", "log.csv", "agent.npz", "agent.json", "checkpoint.npz", "validation.json"} <= \
                {p.name for p in run.iterdir()}
            validation = json.loads((run / "validation.json").read_text())
            row = next(r for r in rows if r["config_id"] == config_id)
            assert validation["score"]["value"] == row["scores"][str(seed)]
            # the run folder holds the agent a plain local training run gives
            local = train_cem(ENV, {"n_probes": 10}, agent_config("cem", config, 10), seed=seed)
            np.testing.assert_array_equal(Agent.load(run / "agent.npz").params, local.params)
    with pytest.raises(FileExistsError, match=r"summary\.json exists"):
        run_sweep("cem", ENV, configs, [1, 2], tmp_path, {"n_probes": 10}, TINY_VALIDATION)


def test_bad_config_is_refused_before_any_trial(ray_session, tmp_path):
    """A config the CEM validators refuse stops the sweep before Tune starts (failures inside a running trial
    are reported per seed instead: tests/test_sweep.py ranks such rows last)."""
    with pytest.raises(ValueError, match="sigma0"):
        run_sweep("cem", ENV, [{**TINY_CEM, "sigma0": -1.0}, TINY_CEM], [1], tmp_path, {"n_probes": 10},
                  TINY_VALIDATION)
    assert not (tmp_path / "summary.json").exists() and not (tmp_path / "runs").exists()


def test_ray_benchmark_times_three_ways_with_equal_curves(ray_session, cem_agent):
    from interferometer_gym.analysis.ray_benchmark import WAYS, measure, report

    logged = []
    measured = measure(cem_agent, ENV, runs=1, sizes={"n_truths": 4, "repetitions": 2, "n_probes": 5},
                       log=logged.append)
    (row,) = measured["runs"]
    assert all(row[way] > 0 for way in WAYS) and row["speedup"] == row["local"] / row["ray"]
    assert len(logged) == 1 and "speed-up" in logged[0]
    page = report(measured, "cem")
    assert "| median |" in page and "reduced to" in page


def test_ray_benchmark_script_refuses_an_existing_page_before_measuring(tmp_path):
    from scripting import assert_clean_error, run_script

    page = tmp_path / "page.md"
    page.write_text("kept")
    assert_clean_error(run_script("benchmark_ray.py", "--quick", "--out", page), "exists")
    assert page.read_text() == "kept"
