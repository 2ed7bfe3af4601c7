"""Drift in the lab (docs/design.md §15, §18; docs/lab.md): the simulated chip's phases walk, a session's belief walks
by the time between its records, and resume and replay recompute that walk bit for bit."""

from __future__ import annotations

import json
import os
import runpy
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from baselines.registry import resolve_agent
from interferometer_gym.devices import ImperfectMZ, make_chip
from interferometer_gym.drift import reflect_into
from interferometer_gym.lab import LabSession, LogMismatchError, read_log, replay
from interferometer_gym.lab.latency import drift_run, drift_summary
from interferometer_gym.lab.plot import plot_tracking
from interferometer_gym.pcrb import scalar_recursion as pcrb_information
from interferometer_gym.pcrb import scalar_steady_state as pcrb_steady_state

ROOT = Path(__file__).resolve().parents[1]

FOURARM_BOX = (0.0, np.pi)


class FakeClock:
    """A clock that moves only when told (seconds)."""

    def __init__(self, start: float = 1000.0):
        self.now = start

    def __call__(self) -> float:
        return self.now


def wrapped(x):
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def test_the_chip_walks_per_probe_with_the_drifts_variance_and_wraps_on_the_circle():
    chip = make_chip(3, "MZ", drift=0.05)
    chip.set_phases([6.2])
    rng = np.random.default_rng(0)
    phases = []
    for _ in range(8000):
        chip.probe([0.3], rng)
        phases.append(chip.phases[0])
    phases = np.array(phases)
    steps = wrapped(np.diff(phases))
    assert np.all((phases >= 0) & (phases < 2 * np.pi))  # wrapped into [0, 2 pi)
    assert np.any(np.abs(np.diff(phases)) > np.pi)  # it did cross 0 / 2 pi
    # the variance of a step within 3 standard errors (a chi-square with 8000 degrees of freedom)
    assert abs(np.var(steps) / 0.05**2 - 1) < 3 * np.sqrt(2 / steps.size)
    assert abs(np.mean(steps)) < 4 * 0.05 / np.sqrt(steps.size)


def test_the_chip_reflects_in_a_box_and_draws_its_steps_after_the_outcome_from_the_probes_generator():
    drift = np.array([0.3, 0.05, 0.8])
    chip = make_chip(5, drift=drift)
    same = make_chip(5)
    chip.set_phases([3.1, 0.05, 1.5])
    rng, twin = np.random.default_rng(4), np.random.default_rng(4)
    expected = np.array([3.1, 0.05, 1.5])
    for _ in range(200):
        controls = twin.uniform(-np.pi, 0.0, 3)
        assert rng.uniform(-np.pi, 0.0, 3).tolist() == controls.tolist()
        outcome = chip.probe(controls, rng)
        assert chip.probed_phases.tolist() == expected.tolist()
        assert outcome == int(same.sample((expected + controls)[None], [twin])[0])  # the outcome's uniform first
        expected = reflect_into(expected + drift * twin.standard_normal((1, 3))[0], *FOURARM_BOX)
        np.testing.assert_allclose(chip.phases, expected, rtol=0, atol=1e-12)
        expected = chip.phases
    assert np.all((expected >= 0) & (expected <= np.pi))


def test_a_drift_per_second_steps_by_the_clock_between_probes():
    clock = FakeClock()
    chip = ImperfectMZ(visibility=0.9, drift_per_second=0.2, clock=clock)
    chip.set_phases([3.0])
    rng = np.random.default_rng(1)
    steps, waits = [], np.random.default_rng(2).exponential(0.5, 5000)
    before = chip.phases[0]
    for wait in waits:
        clock.now += wait
        chip.probe([0.0], rng)
        steps.append(wrapped(chip.probed_phases[0] - before))
        before = chip.probed_phases[0]
        assert chip.phases[0] == before  # no per-probe step
    normalised = np.array(steps) / (0.2 * np.sqrt(waits))
    assert abs(np.var(normalised) - 1) < 3 * np.sqrt(2 / waits.size)
    chip.probe([0.0], rng)  # a clock that did not move: no step
    assert chip.probed_phases[0] == before


def test_drift_zero_is_the_static_chip_bit_for_bit():
    for family in ("FourArm", "MZ"):
        static, zero = make_chip(7, family), make_chip(7, family, drift=0.0, drift_per_second=[0.0] * static_k(family))
        assert zero.params == static.params and not zero.drifting
        settings = np.random.default_rng(0).uniform(-1, 3, (50, static.n_phases))
        a, b = np.random.default_rng(9), np.random.default_rng(9)
        assert zero.sample(settings, [a] * 50).tolist() == static.sample(settings, [b] * 50).tolist()
        zero.set_phases(np.full(static.n_phases, 1.0))
        controls = np.full(static.n_phases, -0.5)
        assert zero.probe(controls, a) == int(static.sample(np.full((1, static.n_phases), 0.5), [b])[0])
        assert zero.phases.tolist() == [1.0] * static.n_phases and a.random() == b.random()


def static_k(family: str) -> int:
    return {"FourArm": 3, "MZ": 1}[family]


@pytest.mark.parametrize("kwargs, error, match", [
    ({"drift": -0.1}, ValueError, r"drift must be >= 0"),
    ({"drift": float("nan")}, ValueError, r"drift must be finite"),
    ({"drift_per_second": [0.1, 0.2]}, ValueError, r"drift_per_second must be a number or one per phase, shape \(3,\)"),
    ({"drift": "fast"}, TypeError, r"drift"),
    ({"clock": 5.0}, TypeError, r"clock must be a callable"),
])
def test_a_bad_drift_on_the_chip_names_the_argument(kwargs, error, match):
    with pytest.raises(error, match=match):
        make_chip(7, **kwargs)


def test_a_drifting_chip_refuses_what_it_cannot_do_and_a_failed_call_changes_nothing():
    chip = make_chip(7, "MZ", drift=0.1)
    with pytest.raises(TypeError, match=r"drifts: it holds its own true phases.*env's drift= kwarg"):
        chip.sample(np.zeros((1, 1)), [np.random.default_rng(0)])
    with pytest.raises(RuntimeError, match=r"set_phases"):
        chip.probe([0.0], np.random.default_rng(0))
    chip.set_phases([1.0])
    for bad, match in (([7.0], r"outside the box"), ([2 * np.pi], r"outside the box"), ([1.0, 2.0], r"shape \(1,\)")):
        with pytest.raises(ValueError, match=match):
            chip.set_phases(bad)
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    with pytest.raises(ValueError, match=r"controls must have shape \(1,\)"):
        chip.probe([0.0, 1.0], rng)
    assert chip.phases.tolist() == [1.0] and rng.bit_generator.state == state and chip.probed_phases is None


def drifting_session(path, env_id, chip, n, seed=0, **drift):
    """A session of ``n`` probes of ``chip`` (``n_probes = 2 n``), its log open, and the truths of its probes."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # MZ-v1 is out of date
        session = LabSession.start("fisher_greedy", env_id, {"n_probes": 2 * n, "visibility": chip.visibility},
                                   log=path, seed=seed, durability="none", **drift)
    rng, truths = np.random.default_rng(seed + 1), []
    for _ in range(n):
        outcome = chip.probe(session.next_controls(), rng)
        truths.append(chip.probed_phases)
        session.record(outcome)
    return session, np.array(truths)


def ideal_mz(**drift):
    return make_chip(2024, "MZ", phase_offset=0.0, control_gain=1.0, **drift)


@pytest.mark.parametrize("env_id", ["MZ-v1", "MZ-v2"])  # a moving cloud (draws), an exact grid (draws nothing)
def test_a_drifting_session_resumes_and_replays_bit_for_bit_from_its_timestamps(tmp_path, env_id):
    chip = ideal_mz(drift_per_second=2.0, drift=0.01)
    chip.set_phases([1.0])
    drift = {"drift_per_probe": 0.01, "drift_per_second": 2.0}
    session, _ = drifting_session(tmp_path / "log.jsonl", env_id, chip, 60, **drift)
    state = (session.estimate.tolist(), session.covariance.tolist(), session.next_controls().tolist(),
             session.env.np_random.bit_generator.state)
    session.close()
    header, records = read_log(tmp_path / "log.jsonl")
    assert header["drift"] == {"per_probe": 0.01, "per_second": 2.0}
    times = np.array([r["time"] for r in records])
    assert np.all(np.diff(times) > 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        resumed = LabSession.resume(tmp_path / "log.jsonl")  # re-runs every record and checks it bit for bit
    assert (resumed.estimate.tolist(), resumed.covariance.tolist(), resumed.next_controls().tolist(),
            resumed.env.np_random.bit_generator.state) == state
    resumed.close()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        same = replay(tmp_path / "log.jsonl")
        static = replay(tmp_path / "log.jsonl", drift_per_probe=0.0, drift_per_second=0.0)
        per_probe = replay(tmp_path / "log.jsonl", drift_per_second=0.0)  # the per-probe walk alone
    assert np.array_equal(same["estimate"], same["recorded_estimate"])
    assert not np.array_equal(static["estimate"], same["estimate"])
    assert not np.array_equal(per_probe["estimate"], same["estimate"])
    assert not np.array_equal(per_probe["estimate"], static["estimate"])
    # the walk follows the timestamps: a record whose time is moved recomputes another belief
    lines = (tmp_path / "log.jsonl").read_text().splitlines()
    edited = json.loads(lines[30])
    edited["time"] += 0.5
    lines[30] = json.dumps(edited)
    (tmp_path / "edited.jsonl").write_text("\n".join(lines) + "\n")
    with warnings.catch_warnings(), pytest.raises(LogMismatchError, match="probe 30"):
        warnings.simplefilter("ignore")
        LabSession.resume(tmp_path / "edited.jsonl")


def test_a_static_session_records_no_drift_and_an_older_log_without_it_is_static(tmp_path):
    chip = ideal_mz()
    chip.set_phases([2.0])
    session, _ = drifting_session(tmp_path / "log.jsonl", "MZ-v2", chip, 10)
    session.close()
    lines = (tmp_path / "log.jsonl").read_text().splitlines()
    header = json.loads(lines[0])
    assert header["drift"] == {"per_probe": 0.0, "per_second": 0.0}
    del header["drift"]
    (tmp_path / "old.jsonl").write_text("\n".join([json.dumps(header), *lines[1:]]) + "\n")
    LabSession.resume(tmp_path / "old.jsonl").close()
    assert np.array_equal(*(lambda r: (r["estimate"], r["recorded_estimate"]))(replay(tmp_path / "old.jsonl")))


@pytest.mark.parametrize("env_id, env_kwargs, drift, error, match", [
    ("MZ-v2", {}, {"drift_per_second": -1.0}, ValueError, r"drift_per_second must be >= 0"),
    ("MZ-v2", {}, {"drift_per_probe": float("nan")}, ValueError, r"drift_per_probe must be finite"),
    ("MZ-v2", {}, {"drift_per_probe": [0.1, 0.1]}, ValueError, r"drift_per_probe must be a number or one per phase"),
    ("FourArm-v1", {}, {"drift_per_second": [[0.1]]}, ValueError, r"drift_per_second must be a number or one"),
    ("FourArm-v0", {"update": "learned"}, {"drift_per_probe": 0.01}, ValueError,
     r"drift_per_probe: the 'learned' update's belief is fixed at its calibration grid's points"),
    ("MZ-v2", {"drift": 0.01}, {}, ValueError, r"env_kwargs \['drift'\].*drift_per_probe= and drift_per_second="),
])
def test_a_bad_session_drift_names_the_argument_and_makes_no_log(tmp_path, env_id, env_kwargs, drift, error, match):
    with pytest.raises(error, match=match):
        LabSession.start("random", env_id, env_kwargs, log=tmp_path / "log.jsonl", **drift)
    assert not (tmp_path / "log.jsonl").exists()


def test_a_drift_on_a_grid_env_follows_a_drifting_chip_where_the_static_filter_loses_it(tmp_path):
    """The belief's walk keeps the truth inside its posterior; the static filter's collapses and loses it."""
    coverage = {}
    for name, drift in (("drift", 0.02), ("static", 0.0)):
        chip = ideal_mz(drift=0.02)
        chip.set_phases([1.0])
        session, truths = drifting_session(tmp_path / f"{name}.jsonl", "MZ-v2", chip, 1500, drift_per_probe=drift)
        session.close()
        _, records = read_log(tmp_path / f"{name}.jsonl")
        errors = wrapped(np.array([r["estimate"][0] for r in records]) - truths[:, 0])
        std = np.sqrt([r["covariance"][0][0] for r in records])
        coverage[name] = float(np.mean(np.abs(errors[100:]) <= 3 * std[100:]))
    assert coverage["drift"] >= 0.97 and coverage["static"] <= 0.8, coverage


def test_the_pcrb_steady_state_is_the_fixed_point_of_the_recursion():
    for fisher, q in ((1.0, 1e-4), (0.9, 2.5e-6), (0.3, 0.05)):
        information = pcrb_information(fisher, np.full(200_000 if q < 1e-5 else 20_000, q))
        assert information[0] == fisher and np.all(np.diff(information) >= 0)  # from a flat prior, rising
        assert information[-1] == pytest.approx(pcrb_steady_state(fisher, q), rel=1e-9)
        j = pcrb_steady_state(fisher, q)
        assert 1.0 / (1.0 / j + q) + fisher == pytest.approx(j, rel=1e-12)


def test_the_drift_run_measures_both_sessions_and_draws_them(tmp_path, monkeypatch):
    run = drift_run(resolve_agent, 200, tmp_path, 1.0, durability="none", block=50)
    summary = drift_summary(run, burn_in=50)
    for name in ("drift", "static"):
        part = run[name]
        assert part["truth"].shape == part["estimate"].shape == part["seconds"].shape == (200,)
        assert 0.0 <= summary[name]["inside_3_std"] <= 1.0 and summary[name]["mse"] > 0
    assert read_log(tmp_path / "drift-drift.jsonl")[0]["drift"] == {"per_probe": 0.0, "per_second": 1.0}
    assert read_log(tmp_path / "drift-static.jsonl")[0]["drift"] == {"per_probe": 0.0, "per_second": 0.0}
    assert summary["latency_ratio"] > 0 and summary["pcrb_blocks"].shape == (4,)
    assert summary["pcrb_run"] > summary["pcrb_steady"] * 0.5
    plot_tracking(run, summary, tmp_path / "drift.png")
    assert (tmp_path / "drift.png").stat().st_size > 0
    with pytest.raises(FileExistsError):
        plot_tracking(run, summary, tmp_path / "drift.png")
    # the script sets OPENBLAS_NUM_THREADS for its own run; restored after this test, so that later tests'
    # subprocesses inherit the suite's BLAS threads (as in test_lab.py)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    script = runpy.run_path(str(ROOT / "scripts" / "benchmark_latency.py"), run_name="benchmark_latency")
    with pytest.raises(FileExistsError, match=r"drift\.png exists"):
        script["main"](["--drift", "--figure", str(tmp_path / "drift.png")])


@pytest.mark.slow
def test_the_benchmark_scripts_drift_run(tmp_path):
    """``scripts/benchmark_latency.py --drift --quick``: prints the table and, with --figure, draws it."""
    result = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark_latency.py"), "--drift", "--quick",
                             "--drift-probes", "1000", "--log-dir", str(tmp_path), "--durability", "none",
                             "--figure", str(tmp_path / "drift.png")], capture_output=True, text=True, cwd=ROOT,
                            timeout=600)
    assert result.returncode == 0, result.stderr
    assert "| drift |" in result.stdout and "| static |" in result.stdout and (tmp_path / "drift.png").exists()


def test_serve_takes_the_drift_and_resume_takes_it_from_the_log(tmp_path, capsys):
    from interferometer_gym.analysis.cli import run_command
    from interferometer_gym.lab.__main__ import main, make_session, parse_args

    log = tmp_path / "served.jsonl"
    serve = ["serve", "--port", "0", "--log", str(log), "--agent", "random", "--env", "MZ-v2"]
    assert run_command(lambda: main([*serve, "--drift-per-second", "-0.5"])) == 2
    assert "drift_per_second must be >= 0" in capsys.readouterr().err and not log.exists()
    session = make_session(parse_args([*serve, "--drift-per-probe", "[0.01]", "--drift-per-second", "0.2"]))
    session.close()
    assert read_log(log)[0]["drift"] == {"per_probe": [0.01], "per_second": 0.2}
    resume = ["serve", "--port", "0", "--log", str(log), "--resume", "--drift-per-second", "0.1"]
    assert run_command(lambda: main(resume)) == 2
    assert "drop ['--drift-per-second']" in capsys.readouterr().err


def test_a_tracking_ids_env_drift_does_not_apply_in_the_lab_only_the_sessions(tmp_path):
    """MZTrack-v0's truth drifts in simulation; a lab has no truth, and its belief walks by the session's drift."""
    static = LabSession.start("random", "MZTrack-v0", {"n_probes": 5}, log=tmp_path / "static.jsonl")
    assert static.env.engine.drift is None and static.env.engine.belief_walk is None and not static.drift.drifting
    static.close()
    with pytest.raises(ValueError, match=r"env_kwargs \['filter_drift'\]"):
        replay(tmp_path / "static.jsonl", filter_drift=0.01)
    walking = LabSession.start("random", "MZTrack-v0", {"n_probes": 5}, log=tmp_path / "walking.jsonl",
                               drift_per_probe=0.01)
    assert walking.env.engine.belief_walk is None and walking.drift.drifting
    walking.close()
