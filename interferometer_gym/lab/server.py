"""A server for lab control software in any language, and its Python client: TCP with JSON lines.

Transport: one TCP connection at a time (single client, requests handled in order; a client that connects
while another is served gets a ``ServerBusy`` reply and is disconnected; a client silent for the idle
timeout, :data:`DEFAULT_IDLE_TIMEOUT` unless told otherwise, gets an ``IdleTimeout`` line and is
disconnected, so that the next one can connect), each message one JSON object on one line (UTF-8,
``\\n``-terminated, at most :data:`MAX_LINE_BYTES`), each request answered by exactly one reply line. TCP and
JSON are in every language's standard library (Python, C, LabVIEW, MATLAB's ``tcpclient``, ...), so the lab
side needs no new dependency; ZeroMQ REQ/REP would give the same pattern at the cost of a library on both
sides. Both ends set ``TCP_NODELAY`` (no Nagle delay on small messages). The server binds to ``127.0.0.1``
unless given another host. The protocol is in docs/lab.md (docs/design.md §15):

- ``{"op": "hello"}``: the session: env id, phases, outcomes and their labels, probes, probes used.
- ``{"op": "next"}``: ``{"probe": n, "controls": [...]}``, the control phases (radians) of probe ``n``; the
  same until that probe is recorded.
- ``{"op": "record", "probe": n, "outcome": d}``: books outcome ``d`` of probe ``n`` (logged before the
  reply, on the disk as the session's durability says), replies with the new state and ``"next"``, the
  next probe's controls (null at the end).
- ``{"op": "state"}``: estimate, covariance, probes used, log evidence, finished.
- ``{"op": "shutdown"}``: replies, then the server closes the log and stops.

Every reply has ``"ok"``: true, or false with ``"error"`` (the message) and ``"type"``, one of
:data:`ERROR_TYPES` (``OSError`` when the log could not be written, after which the session refuses further
records and must be resumed from its log). A malformed message (not JSON, not an object, a key named twice,
an unknown op, a missing or unknown field, a bad probe number or outcome) or one out of order (a record
before ``next``, a probe number that is not the next probe's) gets an error reply and changes nothing; the
connection stays open (but for a line over the limit, after which the server closes the connection: it
cannot tell where the next message starts).
"""

from __future__ import annotations

import errno
import json
import os
import selectors
import socket
import time
from typing import Any

from ..loading import parse_json
from ..validation import check_float, check_int
from .logfile import JSON_ENCODER
from .session import LabSession

__all__ = ["DEFAULT_HOST", "DEFAULT_IDLE_TIMEOUT", "ERROR_TYPES", "MAX_LINE_BYTES", "OPS", "PROTOCOL_VERSION",
           "LabClient", "LabServer", "LabServerError", "check_idle_timeout", "listen"]

#: The protocol's version, in the ``hello`` reply.
PROTOCOL_VERSION = 1
#: Where the server listens unless told otherwise: loopback only.
DEFAULT_HOST = "127.0.0.1"
#: The longest message line (bytes, newline included) either side accepts.
MAX_LINE_BYTES = 65536
#: Each op and the fields its request must have (besides ``"op"``); no other field is accepted.
OPS: dict[str, tuple[str, ...]] = {"hello": (), "next": (), "record": ("probe", "outcome"), "state": (),
                                   "shutdown": ()}
#: Seconds a client may stay silent before the server disconnects it (so that a client that hung or left without
#: closing does not lock the others out); a lab that waits longer between probes reconnects, or sets it higher.
DEFAULT_IDLE_TIMEOUT = 300.0
#: The ``"type"`` of an error reply: the kinds of error a request can meet (a more specific error is reported as
#: the one of these it is, e.g. a message that is not JSON as ``ValueError``), then the server's own two.
ERROR_TYPES = ("TypeError", "ValueError", "RuntimeError", "OSError", "ServerBusy", "IdleTimeout")
_REQUEST_ERRORS = (TypeError, ValueError, RuntimeError, OSError)
#: Seconds a disconnected client's socket is kept to read what it still sends (so that closing it with unread
#: data does not reset the connection before the client has read its last line).
_LINGER = 1.0
#: Seconds a connection made while a client is served waits before its ``ServerBusy`` reply: the client served
#: may have just closed (its end of stream can reach the server after the next client's connection).
_BUSY_GRACE = 0.1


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


def listen(host: str = DEFAULT_HOST, port: int = 0) -> socket.socket:
    """A socket listening on ``host:port`` (``port=0``: any free port); ``OSError`` naming the address when it
    cannot (a port in use, an address this machine does not have). ``serve`` listens before it creates the
    log, so that a bad port leaves no log behind."""
    if not isinstance(host, str):
        raise TypeError(f"host must be a string, got {host!r}")
    port = check_int("port", port, low=0, high=65535)
    try:
        return socket.create_server((host, port))
    except OSError as err:
        hint = "; another server? choose another port, or 0 for any free one" if err.errno == errno.EADDRINUSE else ""
        reason = os.strerror(err.errno) if err.errno else str(err)  # not create_server's own "(while attempting...)"
        raise OSError(err.errno, f"cannot listen on {host}:{port}: {reason}{hint}") from None


def check_idle_timeout(seconds: Any) -> float:
    """``seconds`` as a positive finite float (the idle timeout), else ``TypeError`` / ``ValueError``."""
    return check_float("idle_timeout (seconds)", seconds, 0.0, low_open=True)


def _error(kind: str, message: str) -> bytes:
    return JSON_ENCODER.encode({"ok": False, "error": message, "type": kind}).encode() + b"\n"


class LabServer:
    """Serves one :class:`LabSession` over TCP (see the module docstring for the protocol).

    ``port=0`` picks a free port (:attr:`address` says which); ``listener``, a socket from :func:`listen`,
    replaces ``host`` and ``port``. :meth:`serve` handles one client at a time until a ``shutdown`` request,
    answers another that connects meanwhile with a ``ServerBusy`` reply, and disconnects a client silent for
    ``idle_timeout`` seconds.
    """

    def __init__(self, session: LabSession, host: str = DEFAULT_HOST, port: int = 0, *,
                 idle_timeout: float = DEFAULT_IDLE_TIMEOUT, listener: socket.socket | None = None):
        self.idle_timeout = check_idle_timeout(idle_timeout)
        self.session = session
        self._socket = listen(host, port) if listener is None else listener
        self.address: tuple[str, int] = self._socket.getsockname()[:2]
        self._stopping = False

    def handle(self, line: bytes) -> dict[str, Any]:
        """The reply to one request line; a bad request gets an error reply and changes nothing."""
        try:
            return {"ok": True, **self._reply(line)}
        except _REQUEST_ERRORS as err:  # OSError: the log could not be written
            kind = next(error for error in _REQUEST_ERRORS if isinstance(err, error)).__name__
            return {"ok": False, "error": str(err), "type": kind}

    def _reply(self, line: bytes) -> dict[str, Any]:
        try:
            text = line.decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError("a message must be UTF-8 text") from None
        message = parse_json(text, "the message", unique_keys=True)
        if not isinstance(message, dict):
            raise ValueError(f"a message must be a JSON object with an 'op', got {text.strip()[:80]!r}")
        op = message.get("op")
        if not isinstance(op, str) or op not in OPS:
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
            session.check_recording()
            session.check_outcome(message["outcome"])  # a bad outcome is named before the probe number
            probe, expected = check_int("probe (the probe number)", message["probe"]), session.probes_used + 1
            if probe != expected:
                raise ValueError(f"probe {probe} is not the next probe, {expected} ({session.probes_used} recorded)")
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
        """Handle clients one at a time until a ``shutdown`` request; then close the sockets and the log."""
        selector = selectors.DefaultSelector()
        selector.register(self._socket, selectors.EVENT_READ)
        client: socket.socket | None = None
        buffer, last = bytearray(), 0.0
        leaving: dict[socket.socket, float] = {}  # disconnected clients, read until they close or _LINGER passes
        waiting: dict[socket.socket, float] = {}  # new connections while a client is served, until _BUSY_GRACE

        def dismiss(connection: socket.socket, reply: bytes = b"") -> None:
            try:
                connection.sendall(reply)
                connection.shutdown(socket.SHUT_WR)
            except OSError:  # the client left already
                pass
            if connection is not client:  # the client is registered already
                selector.register(connection, selectors.EVENT_READ)
            leaving[connection] = time.monotonic() + _LINGER

        def drop(connection: socket.socket) -> None:
            leaving.pop(connection, None)
            selector.unregister(connection)
            connection.close()

        try:
            while not self._stopping:
                now = time.monotonic()
                deadlines = [*leaving.values(), *waiting.values(),
                             *([last + self.idle_timeout] if client is not None else [])]
                events = selector.select(max(0.0, min(deadlines) - now) if deadlines else None)
                now = time.monotonic()
                for connection in [c for c, deadline in leaving.items() if deadline <= now]:
                    drop(connection)
                if client is not None and now >= last + self.idle_timeout and client not in leaving:
                    dismiss(client, _error("IdleTimeout", f"no request for {self.idle_timeout:g} s: the server "
                                                          f"closed this connection so that another client can "
                                                          f"connect; reconnect to go on"))
                    client = None
                for key, _ in events:
                    connection = key.fileobj
                    if connection is self._socket:
                        waiting[self._socket.accept()[0]] = now + _BUSY_GRACE
                        continue
                    try:
                        data = connection.recv(MAX_LINE_BYTES)
                    except OSError:  # reset by the client
                        data = b""
                    if connection in leaving:
                        if not data:
                            drop(connection)
                        continue
                    last = now
                    if not data or not self._serve_lines(connection, buffer, data):
                        if data and not self._stopping:  # a line over the limit
                            dismiss(connection, _error("ValueError", f"a message line is longer than "
                                                                     f"{MAX_LINE_BYTES} bytes; closing the "
                                                                     f"connection"))
                        else:  # the client left (a partial line is dropped) or the reply could not be sent
                            drop(connection)
                        client = None
                if client is None and waiting:  # the first to come is served
                    client = next(iter(waiting))
                    del waiting[client]
                    buffer, last = bytearray(), now
                    client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    selector.register(client, selectors.EVENT_READ)
                for connection in [c for c, deadline in waiting.items() if deadline <= now]:
                    del waiting[connection]
                    dismiss(connection, _error("ServerBusy", "the server is serving another client (one at a "
                                                             "time); try again when it disconnects"))
        finally:
            for key in list(selector.get_map().values()):
                if key.fileobj is not self._socket:
                    key.fileobj.close()
            for connection in waiting:
                connection.close()
            selector.close()
            self._socket.close()
            self.session.close()

    def _serve_lines(self, connection: socket.socket, buffer: bytearray, data: bytes) -> bool:
        """Answer every whole request line in ``buffer`` + ``data``, in order; False when the connection is to
        be closed (a line over :data:`MAX_LINE_BYTES`, a reply that could not be sent, a shutdown)."""
        buffer += data
        start = 0
        while not self._stopping:
            end = buffer.find(b"\n", start)
            if end < 0 or end + 1 - start > MAX_LINE_BYTES:  # a partial line, or one over the limit
                break
            try:
                connection.sendall(JSON_ENCODER.encode(self.handle(bytes(buffer[start:end + 1]))).encode() + b"\n")
            except OSError:  # the client left without reading its reply
                return False
            start = end + 1
        del buffer[:start]
        return not self._stopping and b"\n" not in buffer and len(buffer) < MAX_LINE_BYTES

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
