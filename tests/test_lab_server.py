"""The lab server and session against hostile input (docs/lab.md §5, docs/design.md §15): each case gets a clear
reply or error and changes nothing."""

from __future__ import annotations

import json
import math
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from interferometer_gym import __version__
from interferometer_gym.analysis.cli import run_command
from interferometer_gym.lab import LabSession, LogMismatchError, read_log
from interferometer_gym.lab.__main__ import main
from interferometer_gym.lab.server import ERROR_TYPES, MAX_LINE_BYTES, LabClient, LabServer, LabServerError

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def served(tmp_path):
    """A server of a 3-probe random session in a thread, its idle timeout 1 s; yields (server, port, log)."""
    log = tmp_path / "log.jsonl"
    server = LabServer(LabSession.start("random", "FourArm-v1", {"n_probes": 3}, log=log), idle_timeout=1.0)
    thread = threading.Thread(target=server.serve, daemon=True)
    thread.start()
    yield server, server.address[1], log
    if thread.is_alive():
        with LabClient(server.address[1], timeout=10) as client:
            client.shutdown()
        thread.join(10)
    assert not thread.is_alive()


def raw_request(client: LabClient, line: bytes) -> dict:
    """The reply to ``line`` as sent, ``"ok"`` included (LabClient raises on an error reply)."""
    client._socket.sendall(line + b"\n")
    return json.loads(client._reader.readline())


def unchanged(client: LabClient, probe: dict) -> None:
    assert client.state()["probes_used"] == 0 and client.next_controls() == probe


@pytest.mark.parametrize("line, kind, message", [
    (b'{"op": "record", "probe": 1, "outcome": 5, "outcome": 1}', "ValueError",
     r"key\(s\) \['outcome'\] more than once"),
    (b'{"op": "next", "op": "shutdown"}', "ValueError", "more than once"),
    (b"not json", "ValueError", "the message is not valid JSON"),
    (b"", "ValueError", "not valid JSON"),
    (b'{"op": "record", "probe": 1, "outcome": NaN}', "ValueError", "NaN is not a JSON number"),
    (b'{"op": "record", "probe": 1, "outcome": 1e999}', "ValueError", "out of the float range"),
    (b"[" * 30000 + b"]" * 30000, "ValueError", "nested too deeply"),
    (b'{"op": "record", "probe": "1", "outcome": 3}', "TypeError", r"probe \(the probe number\) must be an integer"),
    (b'{"op": "record", "probe": 1.0, "outcome": 3}', "TypeError", "probe .* must be an integer"),
    (b'{"op": "record", "probe": true, "outcome": 3}', "TypeError", "probe .* must be an integer"),
    (b'{"op": "record", "probe": -1, "outcome": 3}', "ValueError", r"probe -1 is not the next probe, 1 \(0 recorded\)"),
    (b'{"op": "record", "probe": 2, "outcome": 3}', "ValueError", "probe 2 is not the next probe, 1"),
    (b'{"op": ["next"]}', "ValueError", r"unknown op \['next'\]; valid"),
    (b'{"op": {"a": 1}}', "ValueError", "unknown op"),
    (b'{"op": null}', "ValueError", "unknown op None"),
    (b'{"probe": 1}', "ValueError", "unknown op None"),
    (b'"next"', "ValueError", "must be a JSON object"),
    (b"\xff\xfe", "ValueError", "UTF-8"),
])
def test_a_bad_message_gets_a_documented_error_reply_and_changes_nothing(served, line, kind, message):
    _, port, log = served
    with LabClient(port, timeout=10) as client:
        probe = client.next_controls()
        reply = raw_request(client, line)
        assert reply["ok"] is False and reply["type"] == kind and reply["type"] in ERROR_TYPES
        assert re.search(message, reply["error"]), reply["error"]
        unchanged(client, probe)
    assert read_log(log)[1] == []


def test_a_second_client_gets_a_busy_reply_and_an_idle_client_is_disconnected(served):
    _, port, _ = served
    first = LabClient(port, timeout=10)
    assert first.hello()["probes_used"] == 0
    started = time.monotonic()
    with LabClient(port, timeout=10) as second:  # while the first one idles
        with pytest.raises(LabServerError, match="ServerBusy: the server is serving another client"):
            second.hello()
    assert time.monotonic() - started < 0.9  # at once, not after the first one's idle timeout
    time.sleep(1.3)  # the first client's idle timeout (1 s) passes
    line = first._reader.readline()
    assert json.loads(line)["type"] == "IdleTimeout" and "no request for 1 s" in json.loads(line)["error"]
    assert first._reader.readline() == b""  # then closed
    first.close()
    with LabClient(port, timeout=10) as third:  # the next client is served
        assert third.hello()["probes_used"] == 0
        time.sleep(0.5)
        assert third.state()["probes_used"] == 0  # a request restarts the idle clock
        time.sleep(0.6)
        assert third.state()["probes_used"] == 0


@pytest.mark.parametrize("bad", [0, -1.0, math.nan, math.inf, True, "10"])
def test_the_idle_timeout_is_validated(tmp_path, bad):
    session = LabSession.start("random", "MZ-v1", {"n_probes": 2}, log=tmp_path / "log.jsonl")
    with pytest.raises((TypeError, ValueError), match=r"idle_timeout \(seconds\) must be a finite number > 0"):
        LabServer(session, idle_timeout=bad)
    session.close()


def test_a_client_that_leaves_mid_line_or_unread_changes_nothing_and_the_next_is_served(served):
    _, port, log = served
    with LabClient(port, timeout=10) as client:
        probe = client.next_controls()
        client._socket.sendall(b'{"op": "record", "probe": 1, "outc')  # and leaves mid-line
    with LabClient(port, timeout=10) as client:
        unchanged(client, probe)
        client._socket.sendall(b'{"op": "state"}\n{"op": "hello"}\n{"op": "next"}\n')  # pipelined: in order
        replies = [json.loads(client._reader.readline()) for _ in range(3)]
        assert "estimate" in replies[0] and "protocol" in replies[1] and replies[2]["controls"] == probe["controls"]
        client._socket.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        client._socket.sendall(b'{"op": "state"}\n' * 200)
    # closed with SO_LINGER 0: a reset while the server is sending; it goes on with the next client
    with LabClient(port, timeout=10) as client:
        unchanged(client, probe)
        with pytest.raises((ConnectionError, LabServerError), match=r"longer than|closed"):
            client.send_line(b"x" * (MAX_LINE_BYTES + 10))  # a line over the limit: a reply, then closed
    with LabClient(port, timeout=10) as client:
        unchanged(client, probe)
        assert client.record(1, 4)["probes_used"] == 1
    assert [r["outcome"] for r in read_log(log)[1]] == [4]


def test_serve_listens_before_it_creates_the_log(tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    taken = socket.create_server(("127.0.0.1", 0))
    serve = ["serve", "--agent", "random", "--env", "MZ-v1", "--log", str(log)]
    try:
        assert run_command(lambda: main([*serve, "--port", str(taken.getsockname()[1])])) == 2
    finally:
        taken.close()
    assert re.search(r"cannot listen on 127\.0\.0\.1:\d+: .*in use; another server\? choose another port",
                     capsys.readouterr().err)
    assert not log.exists()  # so that a retry on another port is not refused
    assert run_command(lambda: main([*serve, "--port", "0", "--host", "no.such.host.invalid"])) == 2
    assert "cannot listen on no.such.host.invalid:0" in capsys.readouterr().err
    for flags, message in ((["--port", "70000"], r"--port: must be an integer in \[0, 65535\], got 70000"),
                           (["--port", "0", "--durability", "fast"], "--durability: durability must be 'record'"),
                           (["--port", "0", "--durability", "0ms"], r"X in \[1, 60000\]"),
                           (["--port", "0", "--idle-timeout", "0"], "--idle-timeout: must be a finite number > 0"),
                           (["--port", "0", "--idle-timeout", "nan"], "--idle-timeout: must be a finite number > 0")):
        with pytest.raises(SystemExit):  # argparse: exit status 2, before anything is made
            main([*serve, *flags])
        assert re.search(message, capsys.readouterr().err)
    assert not log.exists()


def test_the_exists_errors_name_what_works_and_a_log_of_another_version_is_refused(tmp_path, capsys):
    log = tmp_path / "run.jsonl"
    with LabSession.start("random", "MZ-v1", {"n_probes": 3}, log=log) as session:
        session.next_controls()
        session.record(1)
    for error in (lambda: LabSession.start("random", "MZ-v1", log=log),):
        with pytest.raises(FileExistsError, match="never replaced; resume its session") as info:
            error()
        assert "overwrite" not in str(info.value)
    assert run_command(lambda: main(["serve", "--agent", "random", "--env", "MZ-v1", "--log", str(log),
                                     "--port", "0"])) == 2
    err = capsys.readouterr().err
    assert "serve --resume" in err and "overwrite" not in err
    lines = log.read_text().splitlines()
    header = json.loads(lines[0])
    log.write_text("\n".join([json.dumps({**header, "package_version": "0.0.9"}), *lines[1:]]) + "\n")
    with pytest.raises(LogMismatchError, match=rf"package version 0\.0\.9 \(this is {re.escape(__version__)}\)"):
        LabSession.resume(log)
    log.write_text("\n".join([json.dumps({**header, "package_version": 1}), *lines[1:]]) + "\n")
    with pytest.raises(ValueError, match="package_version must be a string"):
        LabSession.resume(log)


def test_a_second_session_on_the_same_log_is_refused(tmp_path):
    log = tmp_path / "run.jsonl"
    first = LabSession.start("random", "MZ-v1", {"n_probes": 3}, log=log)
    with pytest.raises(BlockingIOError, match="open in another session"):
        LabSession.resume(log)
    first.next_controls()
    first.record(0)
    first.close()
    assert LabSession.resume(log).probes_used == 1


def test_sigterm_closes_the_log_and_says_how_to_resume(tmp_path):
    log = tmp_path / "run.jsonl"
    process = subprocess.Popen([sys.executable, "-m", "interferometer_gym.lab", "serve", "--agent", "random",
                                "--env", "MZ-v1", "--log", str(log), "--port", "0"], cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = int(re.search(r":(\d+) ", process.stdout.readline()).group(1))
        with LabClient(port, timeout=30) as client:
            step = client.next_controls()
            for outcome in (0, 1):
                step = client.record(step["probe"], outcome)["next"]
        process.send_signal(signal.SIGTERM)
        out, _ = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 143
    assert "terminated (SIGTERM) after 2 probes, log closed; continue with serve --resume" in out
    resumed = LabSession.resume(log)
    assert resumed.probes_used == 2 and "after probe 2 of" in resumed.resume_note
    resumed.close()
