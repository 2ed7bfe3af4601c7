"""The lab loop (docs/design.md §15): LabSession equals the env, its log resumes and replays, the server."""

from __future__ import annotations

import gc
import json
import math
import os
import re
import runpy
import signal
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from baselines.registry import resolve_agent
from interferometer_gym.analysis.benchmark import RECORD_KEYS
from interferometer_gym.calibration import collect, regular_grid
from interferometer_gym.devices import Device, make_chip
from interferometer_gym.lab import LabSession, LogMismatchError, latency, read_log, replay
from interferometer_gym.lab.latency import (
    claim_text,
    latency_record,
    latency_result,
    measure,
    read_performance_results,
    targets_table,
    write_performance_page,
)
from interferometer_gym.lab.plot import plot_log
from interferometer_gym.lab.server import MAX_LINE_BYTES, LabClient, LabServer, LabServerError
from interferometer_gym.lab.session import RECORD_FIELDS, numerical_stack, record_line
from interferometer_gym.learned import NNPosterior
from interferometer_gym.loading import FileFormatError

ROOT = Path(__file__).resolve().parents[1]


class ReplayedDevice(Device):
    """A recorded device: returns the given outcomes in order and draws nothing from the generators."""

    def __init__(self, outcomes, family: str, n_phases: int, n_outcomes: int):
        self.outcomes, self.family, self.n_phases, self.n_outcomes = list(outcomes), family, n_phases, n_outcomes
        self.name = "replayed"

    def probabilities(self, theta):
        raise TypeError("a replayed device has no probabilities")

    def draw(self, theta, rngs):
        return np.array([self.outcomes.pop(0)])


def run_session(path, agent, env_id, env_kwargs, outcomes, seed=0, **start):
    """Controls and estimates of a session fed ``outcomes``, and the session (log closed)."""
    controls, estimates = [], []
    with LabSession.start(agent, env_id, env_kwargs, log=path, seed=seed, **start) as session:
        for outcome in outcomes:
            controls.append(session.next_controls())
            session.record(int(outcome))
            estimates.append(session.estimate)
    return np.array(controls), np.array(estimates), session


@pytest.mark.parametrize("env_id, agent, family, k, n_outcomes", [
    ("FourArm-v0", "cem", "FourArm", 3, 10),
    ("FourArm-v0", "ppo", "FourArm", 3, 10),
    ("FourArm-v0", "bayes_risk", "FourArm", 3, 10),
    ("MZ-v0", "fisher_greedy", "MZ", 1, 2),
])
def test_session_equals_the_env_with_a_recorded_device(tmp_path, env_id, agent, family, k, n_outcomes):
    outcomes = np.random.default_rng(5).integers(0, n_outcomes, 15)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # PPO was trained with another reward mode
        controls, estimates, session = run_session(tmp_path / "log.jsonl", agent, env_id, {"n_probes": 15},
                                                   outcomes, seed=3)
        kwargs = {**session.env_kwargs, "device": ReplayedDevice(outcomes, family, k, n_outcomes)}
        policy = resolve_agent(agent, env_id, {}, {"n_probes": 15}, 3)
    env = gym.make(env_id, **kwargs)
    if hasattr(policy, "bind"):
        policy.bind(env)
    obs, _ = env.reset(seed=3)
    for t in range(15):
        action, _ = policy.predict(obs[None], deterministic=True)
        obs, _, terminated, _, info = env.step(np.asarray(action, dtype=np.float64).reshape(k))
        np.testing.assert_array_equal(info["control"], controls[t])
        np.testing.assert_array_equal(info["estimate"], estimates[t])
    assert terminated and session.finished and session.probes_used == 15
    assert math.isfinite(session.log_evidence) and session.log_evidence < 0


def test_next_controls_are_idempotent_and_bad_outcomes_change_nothing(tmp_path):
    path = tmp_path / "log.jsonl"
    session = LabSession.start("random", "FourArm-v0", {"n_probes": 3}, log=path)
    with pytest.raises(RuntimeError, match="before next_controls"):
        session.record(1)
    first = session.next_controls()
    np.testing.assert_array_equal(session.next_controls(), first)
    assert np.all((first >= -np.pi) & (first <= 0.0))  # radians in the FourArm control range
    size, estimate = path.stat().st_size, session.estimate
    for bad in (10, -1, 2.5, float("nan"), True, "3", None):
        with pytest.raises(ValueError, match="outcome"):
            session.record(bad)
        assert session.probes_used == 0 and path.stat().st_size == size
        np.testing.assert_array_equal(session.estimate, estimate)
        np.testing.assert_array_equal(session.next_controls(), first)
    for outcome in (np.int64(4), 0, 9):
        session.next_controls()
        session.record(outcome)
    assert session.finished
    with pytest.raises(RuntimeError, match="finished"):
        session.next_controls()
    with pytest.raises(RuntimeError, match="finished"):
        session.record(0)
    session.close()
    header, records = read_log(path)
    assert header["agent"] == "random" and header["env_id"] == "FourArm-v0" and header["seed"] == 0
    assert [r["outcome"] for r in records] == [4, 0, 9] and records[0]["controls"] == first.tolist()
    assert all(tuple(r) == RECORD_FIELDS for r in records)  # the keys, in the line's order
    with pytest.raises(FileExistsError):
        LabSession.start("random", "FourArm-v0", {"n_probes": 3}, log=path)


def test_start_refuses_what_a_log_cannot_record(tmp_path):
    chip = make_chip(7)
    with pytest.raises(TypeError, match=r"env_kwargs\['device'\] is a ImperfectChip.*calibration_file"):
        LabSession.start("random", "FourArm-v0", {"device": chip}, log=tmp_path / "a.jsonl")
    with pytest.raises(TypeError, match="agent spec"):
        LabSession.start(object(), "FourArm-v0", log=tmp_path / "a.jsonl")
    with pytest.raises(ValueError, match="module:callable"):
        LabSession.start("random", "FourArm-v0", log=tmp_path / "a.jsonl", agent_factory=lambda *a: None)
    with pytest.raises(ValueError, match="not an env of interferometer_gym"):
        LabSession.start("random", "CartPole-v1", log=tmp_path / "a.jsonl")
    with pytest.raises(ValueError, match="unknown env id 'Nope-v0'"):
        LabSession.start("random", "Nope-v0", log=tmp_path / "a.jsonl")
    assert not (tmp_path / "a.jsonl").exists()
    prefixed = LabSession.start("random", "interferometer_gym:MZ-v0", {"n_probes": 2}, log=tmp_path / "b.jsonl")
    prefixed.next_controls()
    prefixed.record(1)
    prefixed.close()
    assert LabSession.resume(tmp_path / "b.jsonl").probes_used == 1


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(crash=st.integers(0, 12), seed=st.integers(0, 3))
def test_a_crash_at_any_probe_loses_nothing(tmp_path_factory, crash, seed):
    folder = tmp_path_factory.mktemp("crash")
    outcomes = np.random.default_rng(seed).integers(0, 10, 12)
    controls, estimates, full = run_session(folder / "full.jsonl", "cem", "FourArm-v0", {"n_probes": 12}, outcomes,
                                            seed=seed)
    crashed = LabSession.start("cem", "FourArm-v0", {"n_probes": 12}, log=folder / "crash.jsonl", seed=seed)
    for outcome in outcomes[:crash]:
        crashed.next_controls()
        crashed.record(int(outcome))
    if crash < 12:
        crashed.next_controls()  # asked for, never recorded
    del crashed  # no close: what a killed process leaves (the SIGKILL itself: tests/test_lab_durability.py)
    gc.collect()  # its file closed, as the kill closes it
    resumed = LabSession.resume(folder / "crash.jsonl")
    assert resumed.probes_used == crash
    for t in range(crash, 12):
        np.testing.assert_array_equal(resumed.next_controls(), controls[t])
        resumed.record(int(outcomes[t]))
        np.testing.assert_array_equal(resumed.estimate, estimates[t])
    assert resumed.log_evidence == full.log_evidence
    resumed.close()
    strip = [{k: v for k, v in r.items() if k != "time"} for r in read_log(folder / "crash.jsonl")[1]]
    assert strip == [{k: v for k, v in r.items() if k != "time"} for r in read_log(folder / "full.jsonl")[1]]


def test_resume_reports_and_removes_a_cut_line_and_refuses_an_edited_log(tmp_path):
    path = tmp_path / "log.jsonl"
    outcomes = [3, 1, 4, 1]
    _, estimates, _ = run_session(path, "random", "FourArm-v0", {"n_probes": 6}, outcomes)
    whole = path.read_text()
    with open(path, "a") as handle:
        handle.write('{"probe": 5, "controls": [-1.0')  # a crash mid-write
    with pytest.warns(UserWarning, match=r"left out a last line cut short by a crash \(30 bytes.*probe 5"):
        assert len(read_log(path)[1]) == 4
    assert path.read_text() != whole  # reading changes nothing
    with pytest.warns(UserWarning, match="probe 5.*removed it"):
        session = LabSession.resume(path)
    assert path.read_text() == whole and session.probes_used == 4
    assert "after probe 4 of 6; removed a last line cut short by a crash (30 bytes)" in session.resume_note
    np.testing.assert_array_equal(session.estimate, estimates[-1])
    session.next_controls()
    session.record(2)  # the session stays usable
    session.close()
    lines = path.read_text().splitlines()
    record = json.loads(lines[2])
    record["controls"][0] += 1e-3
    path.write_text("\n".join([*lines[:2], json.dumps(record), *lines[3:]]) + "\n")
    with pytest.raises(LogMismatchError, match="probe 2: the recorded controls"):
        LabSession.resume(path)
    record = json.loads(lines[3])
    record["outcome"] = 10
    path.write_text("\n".join([*lines[:3], json.dumps(record)]) + "\n")
    with pytest.raises(ValueError, match="probe 3: outcome must be an integer in"):
        LabSession.resume(path)
    path.write_text(lines[0] + "\n" + "not json\n")
    with pytest.raises(FileFormatError, match="line 2"):
        LabSession.resume(path)


def test_the_header_records_the_numerical_stack_and_a_mismatch_names_what_differs(tmp_path):
    path = tmp_path / "log.jsonl"
    run_session(path, "random", "FourArm-v0", {"n_probes": 6}, [3, 1, 4, 1])
    lines = path.read_text().splitlines()
    header = json.loads(lines[0])
    assert header["numerics"] == numerical_stack()
    assert set(header["numerics"]) == {"numpy", "scipy", "numba", "torch", "cpu"}

    def write(header, records):
        path.write_text("\n".join([json.dumps(header), *records]) + "\n")

    header["numerics"] = {**header["numerics"], "scipy": "0.0.1"}  # a version no machine has
    write(header, lines[1:])
    LabSession.resume(path).close()  # written elsewhere, but its numbers reproduce here: it resumes
    edited = json.loads(lines[3])
    edited["estimate"][0] += 1e-12
    write(header, [lines[1], lines[2], json.dumps(edited), lines[4]])
    with pytest.raises(LogMismatchError, match=r"probe 3: the recorded estimate .* written with scipy 0\.0\.1 "
                                               r"\(here .*resume it there, or replay"):
        LabSession.resume(path)
    del header["numerics"]  # a log from before the stack was recorded
    write(header, lines[1:])
    LabSession.resume(path).close()
    write(header, [lines[1], lines[2], json.dumps(edited), lines[4]])
    with pytest.raises(LogMismatchError, match="written by package version"):
        LabSession.resume(path)
    header["numerics"] = ["numpy"]
    write(header, lines[1:])
    with pytest.raises(FileFormatError, match="numerics"):
        LabSession.resume(path)


finite = st.floats(allow_nan=False, allow_infinity=False)


@given(k=st.integers(1, 4), data=st.data())
def test_a_record_line_is_the_json_of_its_record_and_reads_back_bit_for_bit(k, data):
    vector = st.lists(finite, min_size=k, max_size=k)
    record = {"probe": data.draw(st.integers(1, 10**6)), "controls": data.draw(vector),
              "outcome": data.draw(st.integers(0, 100)), "estimate": data.draw(vector),
              "covariance": data.draw(st.lists(vector, min_size=k, max_size=k)),
              "log_evidence": data.draw(st.none() | finite), "time": data.draw(finite)}
    line = record_line(record)
    read = json.loads(line)
    assert read == record and list(read) == list(record) and "\n" not in line
    for field in ("controls", "estimate", "covariance", "log_evidence", "time"):  # the same doubles, signed zeros too
        if record[field] is not None:
            assert np.array(read[field], float).tobytes() == np.array(record[field], float).tobytes()


@pytest.mark.parametrize("field, value", [("estimate", [math.nan, 0.0]), ("controls", [0.0, math.inf]),
                                          ("log_evidence", math.nan), ("time", -math.inf)])
def test_a_record_line_refuses_a_number_json_cannot_hold(field, value):
    record = {"probe": 1, "controls": [0.0, 1.0], "outcome": 0, "estimate": [0.5, 0.5],
              "covariance": [[1.0, 0.0], [0.0, 1.0]], "log_evidence": None, "time": 1.0, field: value}
    with pytest.raises(ValueError, match="probe 1: a non-finite number cannot be logged"):
        record_line(record)


def test_replay_reproduces_the_log_and_reruns_it_with_another_update(tmp_path):
    path = tmp_path / "log.jsonl"
    outcomes = np.random.default_rng(2).integers(0, 10, 10)
    controls, estimates, session = run_session(path, "cem", "FourArm-v0", {"n_probes": 10}, outcomes, seed=1)
    same = replay(path)
    np.testing.assert_array_equal(same["estimate"], estimates)
    np.testing.assert_array_equal(same["recorded_estimate"], estimates)
    np.testing.assert_array_equal(same["controls"], controls)
    assert same["log_evidence"][-1] == session.log_evidence
    learned = replay(path, update="learned")
    np.testing.assert_array_equal(learned["controls"], controls)
    assert not np.array_equal(learned["estimate"], estimates)
    assert np.isfinite(learned["estimate"]).all()


def test_a_learned_update_from_the_users_calibration_file(tmp_path):
    grid = regular_grid(16, 0.0, 2 * np.pi, 1, endpoint=False)
    data = collect(make_chip(7, "MZ"), grid, 200, np.random.default_rng(1), progress=False)
    data.save(tmp_path / "grid.npz")
    NNPosterior.train(data, epochs=2, batches_per_epoch=4, hidden=(8,), progress=False).save(tmp_path / "nn.npz")
    learned = {"update": "learned", "update_options": {"posterior": {"posterior_file": str(tmp_path / "nn.npz")}},
               "n_probes": 4}
    _, estimates, _ = run_session(tmp_path / "nn.jsonl", "random", "MZ-v0", learned, [1, 0, 0, 1])
    resumed = LabSession.resume(tmp_path / "nn.jsonl")
    np.testing.assert_array_equal(resumed.estimate, estimates[-1])
    resumed.close()
    kwargs = {"update": "frequency", "update_options": {"data": {"calibration_file": str(tmp_path / "grid.npz")}},
              "n_probes": 6}
    _, estimates, _ = run_session(tmp_path / "log.jsonl", "random", "MZ-v0", kwargs, [0, 1, 1, 0])
    header, _ = read_log(tmp_path / "log.jsonl")
    assert list(header["files"]) == [str((tmp_path / "grid.npz").resolve())]
    resumed = LabSession.resume(tmp_path / "log.jsonl")
    np.testing.assert_array_equal(resumed.estimate, estimates[-1])
    resumed.close()
    collect(make_chip(8, "MZ"), grid, 200, np.random.default_rng(1), progress=False).save(tmp_path / "grid.npz",
                                                                                           overwrite=True)
    with pytest.raises(LogMismatchError, match="changed"):
        LabSession.resume(tmp_path / "log.jsonl")


def test_plot_log(tmp_path):
    run_session(tmp_path / "log.jsonl", "random", "MZ-v0", {"n_probes": 8}, [0, 1] * 4)
    plot_log(tmp_path / "log.jsonl", tmp_path / "plot.png", truth=[1.0])
    assert (tmp_path / "plot.png").stat().st_size > 1000
    with pytest.raises(FileExistsError):
        plot_log(tmp_path / "log.jsonl", tmp_path / "plot.png")
    with pytest.raises(ValueError, match="truth must hold 1"):
        plot_log(tmp_path / "log.jsonl", tmp_path / "other.png", truth=[1.0, 2.0])


def test_the_server_answers_malformed_and_out_of_order_messages_and_changes_nothing(tmp_path):
    session = LabSession.start("random", "FourArm-v0", {"n_probes": 2}, log=tmp_path / "log.jsonl")
    server = LabServer(session)
    assert server.address[0] == "127.0.0.1"
    thread = threading.Thread(target=server.serve, daemon=True)
    thread.start()
    with LabClient(server.address[1], timeout=10) as client:
        hello = client.hello()
        assert (hello["n_phases"], hello["n_outcomes"], hello["probes_used"]) == (3, 10, 0)
        with pytest.raises(LabServerError, match="RuntimeError: record\\(\\) before next_controls"):
            client.record(1, 0)
        probe = client.next_controls()
        assert probe["probe"] == 1 and client.next_controls() == probe
        bad_lines = [b"not json", b"[1, 2]", b'{"op": "fly"}', b'{"op": "record", "probe": 1}',
                     b'{"op": "state", "extra": 1}', b'{"op": "record", "probe": 1, "outcome": 10}',
                     b'{"op": "record", "probe": 1, "outcome": NaN}', b'{"op": "record", "probe": 1, "outcome": 2.5}',
                     b'{"op": "record", "probe": 2, "outcome": 3}', b'{"op": "record", "probe": true, "outcome": 3}',
                     b"\xff\xfe", b'{"op": "record", "probe": 1, "outcome": "3"}']
        for line in bad_lines:
            with pytest.raises(LabServerError):
                client.send_line(line)
            state = client.state()
            assert state["probes_used"] == 0 and client.next_controls() == probe
        reply = client.record(1, 3)
        assert reply["probe"] == 1 and reply["next"]["probe"] == 2 and not reply["finished"]
        reply = client.record(2, 9)
        assert reply["finished"] and reply["next"] is None
        with pytest.raises(LabServerError, match="finished"):
            client.next_controls()
        with pytest.raises((ConnectionError, LabServerError)):
            client.send_line(b"x" * (MAX_LINE_BYTES + 10))
    with LabClient(server.address[1], timeout=10) as client:  # the next client
        assert client.state()["probes_used"] == 2
        client.shutdown()
    thread.join(10)
    assert not thread.is_alive()
    assert [r["outcome"] for r in read_log(tmp_path / "log.jsonl")[1]] == [3, 9]


def start_server(*args: str) -> tuple[subprocess.Popen, int]:
    process = subprocess.Popen([sys.executable, "-m", "interferometer_gym.lab", "serve", "--port", "0", *args],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = process.stdout.readline()
    match = re.match(r"listening on 127\.0\.0\.1:(\d+) ", line)
    if not match:
        process.kill()
        raise AssertionError(f"no server: {line!r} {process.stderr.read()[-2000:]}")
    return process, int(match.group(1))


def test_a_chip_drives_the_server_over_loopback_through_a_kill_and_a_resume(tmp_path):
    """1000 probes of the imperfect chip, played by this process; the server is SIGKILLed at probe 400."""
    log, n_probes, truth = tmp_path / "run.jsonl", 1000, np.array([0.6, 1.7, 2.5])
    chip, rng = make_chip(2024), np.random.default_rng(0)
    process, port = start_server("--agent", "cem", "--env", "FourArm-v0", "--env-kwargs",
                                 json.dumps({"n_probes": n_probes}), "--seed", "4", "--log", str(log),
                                 "--durability", "none")
    outcomes, controls = [], []
    try:
        client = LabClient(port, timeout=30)
        probe = client.next_controls()
        while probe["probe"] <= n_probes:
            outcome = int(chip.sample((truth + np.array(probe["controls"]))[None], [rng])[0])
            if probe["probe"] == 400:  # send it, then kill the server before the reply is read
                client._socket.sendall(json.dumps({"op": "record", "probe": 400, "outcome": outcome}).encode() + b"\n")
                os.kill(process.pid, signal.SIGKILL)
                process.wait(10)
                client.close()
                process, port = start_server("--resume", "--log", str(log))  # the settings come from the log
                client = LabClient(port, timeout=30)
                state = client.state()
                assert state["probes_used"] in (399, 400)
                if state["probes_used"] == 399:  # the kill came first: the outcome was never logged
                    assert client.next_controls() == probe
                    reply = client.record(400, outcome)
                else:
                    reply = {**state, "next": client.next_controls()}
            else:
                reply = client.record(probe["probe"], outcome)
            outcomes.append(outcome)
            controls.append(probe["controls"])
            if reply["finished"]:
                break
            probe = reply["next"]
        assert reply["probes_used"] == n_probes
        client.shutdown()
        process.wait(20)
        assert process.returncode == 0
    finally:
        if process.poll() is None:
            process.kill()
    recorded = read_log(log)[1]
    assert [r["outcome"] for r in recorded] == outcomes and [r["controls"] for r in recorded] == controls
    _, estimates, _ = run_session(tmp_path / "uninterrupted.jsonl", "cem", "FourArm-v0", {"n_probes": n_probes},
                                  outcomes, seed=4, durability="none")
    np.testing.assert_array_equal([r["estimate"] for r in recorded], estimates)
    assert np.sum((estimates[-1] - truth) ** 2) < 0.5  # the chip's phases are found, roughly


def test_the_command_line_refuses_a_bad_serve_and_plots_a_log(tmp_path, capsys):
    from interferometer_gym.analysis.cli import run_command
    from interferometer_gym.lab.__main__ import main

    serve = ["serve", "--port", "0", "--log", str(tmp_path / "x.jsonl"), "--agent", "cem"]
    assert run_command(lambda: main(serve)) == 2
    assert "needs --agent and --env" in capsys.readouterr().err
    assert not (tmp_path / "x.jsonl").exists()
    resume = ["serve", "--port", "0", "--log", str(tmp_path / "x.jsonl"), "--resume", "--seed", "3"]
    assert run_command(lambda: main(resume)) == 2
    assert "drop ['--seed']" in capsys.readouterr().err
    run_session(tmp_path / "log.jsonl", "random", "MZ-v0", {"n_probes": 4}, [0, 1, 0, 1])
    main(["plot", str(tmp_path / "log.jsonl"), "--out", str(tmp_path / "log.png"), "--truth", "[1.0]"])
    assert (tmp_path / "log.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert run_command(lambda: main(["plot", str(tmp_path / "log.jsonl"), "--out", str(tmp_path / "log.png")])) == 2
    assert "exists" in capsys.readouterr().err


@pytest.mark.slow
def test_lab_page_runs(tmp_path, monkeypatch):
    """docs/lab.md, all its Python blocks as one script, as printed."""
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "lab.md").read_text(), re.DOTALL)
    assert len(blocks) == 5
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    namespace: dict = {}
    exec(compile("\n".join(blocks), "docs/lab.md", "exec"), namespace)  # runs the docs' example
    assert namespace["session"].finished and (tmp_path / "run.png").exists()
    assert namespace["reply"]["probes_used"] == 100 and namespace["server"].returncode == 0


def test_the_latency_benchmark_measures_and_writes_its_part_of_the_performance_page(tmp_path, monkeypatch):
    result = measure(resolve_agent, 5, tmp_path, agents=("random", "ppo"), updates=("learned",), rounds=2,
                     progress=False)
    assert set(result["rows"]) == {("random", "learned", "in process"), ("random", "learned", "socket")}
    assert result["skipped"] == {("ppo", "learned"): "no shipped agent"}
    assert set(result["rows"][("random", "learned", "socket")]) == {"default", "compute"}  # side by side
    for row in result["rows"][("random", "learned", "socket")].values():
        assert row["n"] == 10 and 0 < row["median"] <= row["p99"] and row["cpu_median"] > 0
        assert len(row["round_medians"]) == 2 and min(row["round_medians"]) <= row["p99"]
        assert len(row["round_p99s"]) == 2 and all(map(float.__le__, row["round_medians"], row["round_p99s"]))
    assert result["fsync"]["n"] == 400 and result["fsync_folder"] == str(tmp_path.resolve())
    assert result["file_system"] == latency.file_system(tmp_path) != ""
    assert {kind: stats["n"] for kind, stats in result["bare_syncs"].items()} == {"fdatasync": 400,
                                                                                "fdatasync_preallocated": 400}
    record = latency_record(result, 1.0, {"date": "2026-12-22 02:00 UTC", "cpu": "a CPU"})
    assert latency_result(json.loads(json.dumps(record))) == result  # the saved record reads back
    page = tmp_path / "performance.md"
    text = write_performance_page(page, False, latency=record)
    assert text.startswith("# Performance\n\n*Generated by `python scripts/benchmark.py --overwrite` and "
                           "`python scripts/benchmark_latency.py --overwrite`; do not edit by hand. Measured: the "
                           "latency part on 2026-12-22 02:00 UTC (1 s).*")
    assert "*The benchmark part was not measured for this page: run `python scripts/benchmark.py" in text
    assert "## Lab loop: decision time per probe" in text and "- cpu: a CPU" in text
    assert "| random | learned | socket |" in text and "| ppo | learned | - | no shipped agent |" in text
    assert "bare write + fsync of one log line" in text and "load average" in text and "met with fdatasync" in text
    assert claim_text(result) == "" and "The paper's point" not in text  # no Bayes-risk row to compare with
    assert read_performance_results(tmp_path / "performance.json") == {"latency": record}
    # the other part is kept from the saved results; nothing is replaced without overwrite
    benchmark = {key: None for key in RECORD_KEYS} | {"machine": {"date": "2026-12-21 01:00 UTC"}, "elapsed_s": 9.0}
    with pytest.raises(FileExistsError, match=r"performance\.md exists"):
        write_performance_page(page, False, latency=record)
    with pytest.raises(ValueError, match="unknown performance page parts"):
        write_performance_page(page, True, latencies=record)
    saved = {"benchmark": benchmark, "latency": record}
    (tmp_path / "performance.json").write_text(json.dumps(saved))
    rendered = []  # the benchmark's renderer, given the saved part (its own test: tests/test_benchmark.py)
    monkeypatch.setitem(latency.PERFORMANCE_PARTS, "benchmark",
                        (RECORD_KEYS, lambda r: rendered.append(r) or "## The benchmark", "python x.py"))
    text = write_performance_page(page, True, latency={**record, "elapsed_s": 2.0})
    assert rendered == [benchmark] and "## The benchmark" in text
    assert ("Measured: the benchmark part on 2026-12-21 01:00 UTC (9 s); the latency part on 2026-12-22 02:00 UTC "
            "(2 s)") in text
    assert read_performance_results(tmp_path / "performance.json")["benchmark"] == benchmark
    (tmp_path / "performance.json").write_text(json.dumps({"latency": {"rows": []}}))
    with pytest.raises(FileFormatError, match="the latency results lack machine"):
        read_performance_results(tmp_path / "performance.json")
    with pytest.raises(ValueError, match="rounds"):
        measure(resolve_agent, 5, tmp_path, agents=("random",), rounds=0, progress=False)
    targeted = {"median": 120.0, "p99": 400.0, "round_medians": [130.0, 90.0], "round_p99s": [500.0, 280.0]}
    assert "| cem | likelihood | in process | p99 | <= 300 | 400 | no | 280 |" in targets_table(
        {"rows": {("cem", "likelihood", "in process"): {"compute": targeted}}})  # all rounds judged; the quietest shown
    assert latency.default_path_limit({"fsync": {"median": 200.0}}, {"compute": targeted}) == 230.0
    assert latency.default_path_limit({"fsync": {"median": 50.0}}, {"compute": targeted}) == 150.0
    rows = {("bayes_risk", "likelihood", "in process"): {"compute": {"median": 600.0}},
            ("cem", "likelihood", "in process"): {"compute": {"median": 100.0}},
            ("ppo", "likelihood", "in process"): {"compute": {"median": 150.0}}}
    assert ("with the likelihood update, CEM 100 us and PPO 150 us against 600 us for Bayes-risk (6.0x and 4.0x "
            "faster)") in " ".join(claim_text({"rows": rows}).split())
    assert list(tmp_path.glob("*.jsonl")) == [] and list(tmp_path.glob(".benchmark-latency-*")) == []  # removed
    # the script sets OPENBLAS_NUM_THREADS for its own run; monkeypatch restores it after this test, so that later
    # tests' subprocesses inherit the suite's BLAS threads (another thread count signs an eigenvector otherwise)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    script = runpy.run_path(str(ROOT / "scripts" / "benchmark_latency.py"), run_name="benchmark_latency")
    with pytest.raises(FileExistsError, match=r"performance\.md exists"):  # refused before measuring
        script["main"](["--out", str(page)])


class AlternatingPolicy:
    """An outside agent (``module:callable``) for MZ-v0 with 6 probes: action 0.5, then -0.5, alternating."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        probes_used = np.rint(obs[:, 1] * 6)  # the observation: estimate, probes used / n_probes, variance
        return np.where(probes_used % 2 == 0, 0.5, -0.5)[:, None].astype(np.float32), state


def make_alternating_policy() -> AlternatingPolicy:
    return AlternatingPolicy()


def test_outside_agents_an_sb3_zip_and_a_module_callable(tmp_path):
    from stable_baselines3 import PPO

    from baselines import save_sb3

    env = gym.make("MZ-v0", n_probes=6)
    # saved with the metadata of its env: a .zip whose modes nothing records is refused (baselines.save_sb3)
    save_sb3(PPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0, device="cpu"), tmp_path / "model.zip")
    for agent in (str(tmp_path / "model.zip"), "test_lab:make_alternating_policy"):
        log = tmp_path / f"{Path(agent).stem.replace(':', '-')}.jsonl"
        controls, estimates, _ = run_session(log, agent, "MZ-v0", {"n_probes": 6}, [0, 1, 1, 0, 1, 0])
        assert read_log(log)[0]["agent"] == agent
        np.testing.assert_array_equal(replay(log)["estimate"], estimates)
        resumed = LabSession.resume(log)
        np.testing.assert_array_equal(resumed.estimate, estimates[-1])
        resumed.close()
    np.testing.assert_array_equal(controls[:, 0], np.where(np.arange(6) % 2 == 0, np.pi / 2, -np.pi / 2))


@pytest.mark.parametrize("update", ["likelihood", "frequency", "surrogate"])
def test_log_evidence_is_the_log_predictive_probability_of_each_outcome(tmp_path, update):
    session = LabSession.start("random", "FourArm-v0", {"update": update, "n_probes": 3}, log=tmp_path / "log.jsonl")
    total = 0.0
    for outcome in (2, 7, 4):
        controls = session.next_controls()
        belief = session.env.engine.belief
        theta = belief.particles + controls
        predictive = [float(belief.weights[0] @ belief.proxy(theta, np.array([d]))[0]) for d in range(10)]
        assert math.isclose(sum(predictive), 1.0, rel_tol=1e-9)  # a probability over the outcomes
        session.record(outcome)
        total += math.log(predictive[outcome])
        assert math.isclose(session.log_evidence, total, rel_tol=1e-12)
    session.close()


def test_a_failed_log_write_stops_the_session_and_resume_restores_the_logged_state(tmp_path):
    class FullDisk:
        def write(self, text):
            raise OSError(28, "No space left on device")

    path = tmp_path / "log.jsonl"
    session = LabSession.start("random", "MZ-v0", {"n_probes": 5}, log=path, durability="none")
    session.next_controls()
    session.record(1)
    logged, controls = session.estimate, session.next_controls()
    session._log.file = FullDisk()
    with pytest.raises(OSError, match="No space"):
        session.record(0)
    with pytest.raises(RuntimeError, match="stopped: writing probe 2"):
        session.record(0)
    server = LabServer(session)  # over the socket: error replies, and the server keeps answering
    assert server.handle(b'{"op": "record", "probe": 2, "outcome": 0}')["type"] == "RuntimeError"
    assert server.handle(b'{"op": "state"}')["ok"]
    server.close()
    resumed = LabSession.resume(path)
    assert resumed.probes_used == 1
    np.testing.assert_array_equal(resumed.estimate, logged)
    np.testing.assert_array_equal(resumed.next_controls(), controls)
    resumed.close()


def test_interferometer_v0_with_its_model_given_as_a_call_reference(tmp_path):
    model = {"call": "interferometer_gym.physics:MachZehnder"}
    kwargs = {"model": model, "low": 0.0, "high": 3.0, "n_probes": 4}
    _, estimates, _ = run_session(tmp_path / "log.jsonl", "random", "Interferometer-v0", kwargs, [0, 1, 1, 0])
    assert read_log(tmp_path / "log.jsonl")[0]["env_kwargs"]["model"] == model
    resumed = LabSession.resume(tmp_path / "log.jsonl")
    np.testing.assert_array_equal(resumed.estimate, estimates[-1])
    resumed.close()
    with pytest.raises(ValueError, match="cannot load the call reference 'no_such_module:f'"):
        LabSession.start("random", "Interferometer-v0", {**kwargs, "model": {"call": "no_such_module:f"}},
                         log=tmp_path / "other.jsonl")
