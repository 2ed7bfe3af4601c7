"""A server for lab control software in any language, and its Python client: TCP with JSON lines.

Transport: one TCP connection at a time (single client, requests handled in order), each message one JSON
object on one line (UTF-8, ``\\n``-terminated, at most :data:`MAX_LINE_BYTES`), each request answered by
exactly one reply line. TCP and JSON are in every language's standard library (Python, C, LabVIEW, MATLAB's
``tcpclient``, ...), so the lab side needs no new dependency; ZeroMQ REQ/REP would give the same pattern at
the cost of a library on both sides. Both ends set ``TCP_NODELAY`` (no Nagle delay on small messages).
The server binds to ``127.0.0.1`` unless given another host. The protocol is in docs/lab.md
(docs/design.md §15):

- ``{"op": "hello"}``: the session: env id, phases, outcomes and their labels, probes, probes used.
- ``{"op": "next"}``: ``{"probe": n, "controls": [...]}``, the control phases (radians) of probe ``n``; the
  same until that probe is recorded.
- ``{"op": "record", "probe": n, "outcome": d}``: books outcome ``d`` of probe ``n`` (logged and fsynced
  before the reply), replies with the new state and ``"next"``, the next probe's controls (null at the end).
- ``{"op": "state"}``: estimate, covariance, probes used, log evidence, finished.
- ``{"op": "shutdown"}``: replies, then the server closes the log and stops.

Every reply has ``"ok"``: true, or false with ``"error"`` (the message) and ``"type"`` (the exception's
name; ``OSError`` when the log could not be written, after which the session refuses further records and
must be resumed from its log). A malformed message (not JSON, not an object, an unknown op, a missing or
unknown field, a bad outcome) or one out of order (a record before ``next``, a probe number that is not the
next probe's) gets an error reply and changes nothing; the connection stays open (but for a line over the
limit, after which the server closes the connection: it cannot tell where the next message starts).
"""

from __future__ import annotations

import json
import socket
from typing import Any

from ..loading import parse_json
from .session import _JSON_ENCODER, LabSession

__all__ = ["DEFAULT_HOST", "MAX_LINE_BYTES", "OPS", "PROTOCOL_VERSION", "LabClient", "LabServer",
           "LabServerError"]

#: The protocol's version, in the ``hello`` reply.
PROTOCOL_VERSION = 1
#: Where the server listens unless told otherwise: loopback only.
DEFAULT_HOST = "127.0.0.1"
#: The longest message line (bytes, newline included) either side accepts.
MAX_LINE_BYTES = 65536
#: Each op and the fields its request must have (besides ``"op"``); no other field is accepted.
OPS: dict[str, tuple[str, ...]] = {"hello": (), "next": (), "record": ("probe", "outcome"), "state": (),
                                   "shutdown": ()}


class LabServerError(RuntimeError):
    """An error reply from the server: ``kind`` is the server-side exception's name."""

    def __init__(self, message: str, kind: str):
        super().__init__(f"{kind}: {message}")
        self.kind = kind


def _state(session: LabSession) -> dict[str, Any]:
    return {"probes_used": session.probes_used, "estimate": session.estimate.tolist(),
            "covariance": session.covariance.tolist(),
            "log_evidence": None if session.log_evidence == -float("inf") else session.log_evidence,
            "finished": session.finished}


class LabServer:
    """Serves one :class:`LabSession` over TCP (see the module docstring for the protocol).

    ``port=0`` picks a free port (:attr:`address` says which). :meth:`serve` handles clients one after the
    other until a ``shutdown`` request.
    """

    def __init__(self, session: LabSession, host: str = DEFAULT_HOST, port: int = 0):
        if not isinstance(host, str):
            raise TypeError(f"host must be a string, got {host!r}")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port must be an integer in [0, 65535], got {port!r}")
        self.session = session
        self._socket = socket.create_server((host, port))
        self.address: tuple[str, int] = self._socket.getsockname()[:2]
        self._stopping = False

    def handle(self, line: bytes) -> dict[str, Any]:
        """The reply to one request line; a bad request gets an error reply and changes nothing."""
        try:
            return {"ok": True, **self._reply(line)}
        except (ValueError, TypeError, RuntimeError, OSError) as err:  # OSError: the log could not be written
            return {"ok": False, "error": str(err), "type": type(err).__name__}

    def _reply(self, line: bytes) -> dict[str, Any]:
        try:
            text = line.decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError("a message must be UTF-8 text") from None
        message = parse_json(text, "the message")
        if not isinstance(message, dict):
            raise ValueError(f"a message must be a JSON object with an 'op', got {text.strip()[:80]!r}")
        op = message.get("op")
        if op not in OPS:
            raise ValueError(f"unknown op {op!r}; valid: {sorted(OPS)}")
        fields = set(message) - {"op"}
        missing, unknown = set(OPS[op]) - fields, fields - set(OPS[op])
        if missing or unknown:
            raise ValueError(f"op {op!r} takes the fields {list(OPS[op])}; missing {sorted(missing)}, "
                             f"unknown {sorted(unknown)}")
        session = self.session
        if op == "hello":
            variant = session.env.variant
            return {"protocol": PROTOCOL_VERSION, "env_id": session.env_id, "n_phases": session.n_phases,
                    "n_outcomes": session.n_outcomes, "outcome_labels": list(variant.family.outcome_labels),
                    "n_probes": session.n_probes, "probes_used": session.probes_used, "finished": session.finished,
                    "control_low": variant.family.control_low.tolist(),
                    "control_high": variant.family.control_high.tolist()}
        if op == "next":
            return self._next()
        if op == "record":
            probe = message["probe"]
            session.check_recording()
            session.check_outcome(message["outcome"])  # a bad outcome is named before the probe number
            expected = session.probes_used + 1
            if isinstance(probe, bool) or not isinstance(probe, int) or probe != expected:
                raise ValueError(f"probe {probe!r} is not the next probe, {expected} "
                                 f"({session.probes_used} recorded)")
            record = session.record(message["outcome"])
            return {"probe": record["probe"], **_state(session),
                    "next": None if session.finished else self._next()}
        if op == "state":
            return _state(session)
        self._stopping = True  # shutdown
        return {}

    def _next(self) -> dict[str, Any]:
        controls = self.session.next_controls()
        return {"probe": self.session.probes_used + 1, "controls": controls.tolist()}

    def serve(self) -> None:
        """Handle clients one at a time until a ``shutdown`` request; then close the socket and the log."""
        try:
            while not self._stopping:
                connection, _ = self._socket.accept()
                with connection:
                    self._serve_client(connection)
        finally:
            self._socket.close()
            self.session.close()

    def _serve_client(self, connection: socket.socket) -> None:
        connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        reader = connection.makefile("rb")
        while not self._stopping:
            line = reader.readline(MAX_LINE_BYTES)
            if not line:
                return  # the client left
            if not line.endswith(b"\n"):
                if len(line) >= MAX_LINE_BYTES:
                    reply = {"ok": False, "type": "ValueError",
                             "error": f"a message line is longer than {MAX_LINE_BYTES} bytes; closing the connection"}
                    connection.sendall(json.dumps(reply).encode() + b"\n")
                return  # over the limit, or the client left mid-line
            connection.sendall(_JSON_ENCODER.encode(self.handle(line)).encode() + b"\n")

    def close(self) -> None:
        """Close the listening socket (a server that never served)."""
        self._socket.close()


class LabClient:
    """A client of :class:`LabServer`: one method per op; an error reply raises :class:`LabServerError`."""

    def __init__(self, port: int, host: str = DEFAULT_HOST, timeout: float = 30.0):
        self._socket = socket.create_connection((host, port), timeout=timeout)
        self._socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._reader = self._socket.makefile("rb")

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        """Send ``{"op": op, **fields}`` and return the reply (without ``"ok"``)."""
        self._socket.sendall(json.dumps({"op": op, **fields}).encode() + b"\n")
        return self._read()

    def send_line(self, line: bytes) -> dict[str, Any]:
        """Send raw bytes as one message (for testing malformed messages) and return the reply."""
        self._socket.sendall(line if line.endswith(b"\n") else line + b"\n")
        return self._read()

    def _read(self) -> dict[str, Any]:
        line = self._reader.readline(MAX_LINE_BYTES)
        if not line.endswith(b"\n"):
            raise ConnectionError("the server closed the connection" if not line else "a reply line was cut short")
        reply = json.loads(line)
        if not reply.pop("ok"):
            raise LabServerError(reply["error"], reply["type"])
        return reply

    def hello(self) -> dict[str, Any]:
        return self.request("hello")

    def next_controls(self) -> dict[str, Any]:
        """``{"probe": n, "controls": [...]}`` of the next probe."""
        return self.request("next")

    def record(self, probe: int, outcome: int) -> dict[str, Any]:
        """Book ``outcome`` of probe ``probe``; the reply holds the state and ``"next"`` (the next controls)."""
        return self.request("record", probe=probe, outcome=outcome)

    def state(self) -> dict[str, Any]:
        return self.request("state")

    def shutdown(self) -> dict[str, Any]:
        return self.request("shutdown")

    def close(self) -> None:
        self._reader.close()
        self._socket.close()

    def __enter__(self) -> LabClient:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
