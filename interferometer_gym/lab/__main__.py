"""``python -m interferometer_gym.lab``: serve a lab session to lab control software, or plot a log.

Examples::

    python -m interferometer_gym.lab serve --agent cem --env FourArm-v1 --log run.jsonl --port 5555
    python -m interferometer_gym.lab serve --resume --log run.jsonl --port 5555   # after a crash
    python -m interferometer_gym.lab plot run.jsonl --out run.png

``serve`` listens first (a port in use fails before the log is created), prints ``listening on HOST:PORT``
once it accepts connections (``--port 0``: a free port), then serves one client at a time until a
``shutdown`` request, or SIGTERM or Ctrl-C, which close the log (protocol: docs/lab.md). Agents are resolved by
``--agent-factory`` (``module:callable``, default ``baselines.registry:resolve_agent``: a simple agent's
name, cem, ppo, a saved ``.npz``, an SB3 ``.zip`` or ``module:callable``); ``--resume`` takes the agent, env
and seed from the log.
"""

from __future__ import annotations

import argparse
import signal
import sys

from ..analysis.cli import NON_NEGATIVE_INT, run_command
from ..loading import parse_json
from ..validation import check_float, check_int, cli_type
from .logfile import DEFAULT_DURABILITY, check_durability
from .server import DEFAULT_HOST, DEFAULT_IDLE_TIMEOUT, LabServer, listen
from .session import DEFAULT_AGENT_FACTORY, LabSession

PORT = cli_type(check_int, int, 0, 65535)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m interferometer_gym.lab", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    serve = commands.add_parser("serve", help="serve a lab session over TCP (JSON lines)")
    serve.add_argument("--agent", help="agent spec (a name, a .npz or SB3 .zip path, module:callable)")
    serve.add_argument("--env", help="env id, e.g. FourArm-v1")
    serve.add_argument("--env-kwargs", default=None, help='env kwargs as JSON, e.g. \'{"n_probes": 200}\'')
    serve.add_argument("--log", required=True, help="the session's log (JSON lines); a new file unless --resume")
    serve.add_argument("--seed", type=NON_NEGATIVE_INT, default=None, help="seed of the env and the agent (0)")
    serve.add_argument("--agent-factory", default=None,
                       help=f"module:callable resolving --agent (default {DEFAULT_AGENT_FACTORY})")
    serve.add_argument("--durability", type=cli_type(lambda _, text: check_durability(text), str), default=None,
                       help=f"when a record is on the disk: 'record' (each, synced beside the next decision; "
                            f"default {DEFAULT_DURABILITY!r}), '<X>ms' (synced at most every X ms) or 'none' "
                            f"(docs/lab.md)")
    for unit in ("probe", "second"):
        serve.add_argument(f"--drift-per-{unit}", default=None,
                           help=f"the walk of the belief per {unit if unit == 'probe' else 'sqrt(second)'} "
                                f"(radians; a number or a JSON list, one per phase; default 0: docs/lab.md)")
    serve.add_argument("--resume", action="store_true", help="continue the session of an existing --log")
    serve.add_argument("--host", default=DEFAULT_HOST, help=f"address to bind (default {DEFAULT_HOST}: loopback)")
    serve.add_argument("--port", type=PORT, required=True, help="TCP port (0: any free port)")
    serve.add_argument("--idle-timeout", type=cli_type(check_float, float, 0.0, low_open=True),
                       default=DEFAULT_IDLE_TIMEOUT,
                       help=f"seconds a client may stay silent before it is disconnected (default "
                            f"{DEFAULT_IDLE_TIMEOUT:g})")
    plot = commands.add_parser("plot", help="plot a log: the estimate, and N x loss against the bound")
    plot.add_argument("log")
    plot.add_argument("--out", required=True, help="image file (.png, .pdf, ...)")
    plot.add_argument("--truth", default=None, help="the true phases as a JSON list, if known (a simulated chip)")
    plot.add_argument("--overwrite", action="store_true")
    return parser.parse_args(argv)


def make_session(args: argparse.Namespace) -> LabSession:
    """The session ``serve`` serves: resumed from ``--log``, or started from the agent and env flags."""
    if args.resume:
        settings = (("--agent", args.agent), ("--env", args.env), ("--env-kwargs", args.env_kwargs),
                    ("--seed", args.seed), ("--agent-factory", args.agent_factory),
                    ("--durability", args.durability), ("--drift-per-probe", args.drift_per_probe),
                    ("--drift-per-second", args.drift_per_second))
        given = [flag for flag, value in settings if value is not None]
        if given:
            raise ValueError(f"--resume takes the session's settings from the log; drop {given}")
        return LabSession.resume(args.log)
    if args.agent is None or args.env is None:
        raise ValueError("serve needs --agent and --env (or --resume)")
    env_kwargs = parse_json(args.env_kwargs or "{}", "--env-kwargs")
    if not isinstance(env_kwargs, dict):
        raise ValueError("--env-kwargs must be a JSON object")
    drift = {name: 0.0 if text is None else parse_json(text, flag) for name, flag, text in (
        ("drift_per_probe", "--drift-per-probe", args.drift_per_probe),
        ("drift_per_second", "--drift-per-second", args.drift_per_second))}
    return LabSession.start(args.agent, args.env, env_kwargs, log=args.log, seed=args.seed or 0,
                            agent_factory=args.agent_factory or DEFAULT_AGENT_FACTORY,
                            durability=args.durability or DEFAULT_DURABILITY, **drift)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.command == "plot":
        from .plot import plot_log  # matplotlib: only for this command

        truth = None if args.truth is None else parse_json(args.truth, "--truth")
        plot_log(args.log, args.out, truth=truth, overwrite=args.overwrite)
        print(f"wrote {args.out}")
        return 0
    listener = listen(args.host, args.port)  # before the log exists: a bad or busy port leaves none
    try:
        session = make_session(args)
    except BaseException:
        listener.close()
        raise
    server = LabServer(session, idle_timeout=args.idle_timeout, listener=listener)
    host, port = server.address
    signal.signal(signal.SIGTERM, _terminate)  # what `kill` and service managers send: close the log, then exit
    print(f"listening on {host}:{port} (log {session.log_path}, {session.probes_used} probes recorded)", flush=True)
    if session.resume_note:  # after the line that clients wait for
        print(session.resume_note, flush=True)
    try:
        server.serve()  # closes the log however it ends
    except KeyboardInterrupt as stop:
        print(f"{stop.args[0] if stop.args else 'interrupted'} after {session.probes_used} probes, log closed; "
              f"continue with serve --resume --log {session.log_path}", flush=True)
        return 143 if stop.args else 130
    return 0


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt("terminated (SIGTERM)")


if __name__ == "__main__":
    sys.exit(run_command(main))
