"""The lab loop: an estimation session whose outcomes come from a real device, logged probe by probe.

:class:`LabSession` is the env without a simulated device (docs/design.md §15): it builds the env of any
registered id of this package from its kwargs, swaps the device for the lab (:class:`LabDevice`, whose
outcome is the one the lab reported), asks the agent for the next action from the env's observation and
maps it to control phases exactly as the env does. Each recorded outcome goes through the step of the env's
engine (the same filter update, resampling and generator as the env's ``step``), so a session equals
``gymnasium.make(env_id, **kwargs)`` stepped with the same agent, seed and outcomes.

The log (JSON lines, :data:`LOG_FORMAT`) is self-describing: line 1 is the header (format, package version,
env id, env kwargs, agent spec and its factory, seed, the numerical stack), then one line per probe, handed to the
operating system (one ``write``) before :meth:`LabSession.record` returns and synced to the disk as the session's
durability says (``lab/logfile.py``: by default beside the next decision, before the next record is written).
:meth:`LabSession.resume` rebuilds the session from the header, re-runs the recorded outcomes and checks that each
recorded control and estimate is the recomputed one; :func:`replay` re-runs the recorded controls and outcomes
through another variant.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import importlib
import importlib.metadata
import math
import os
import re
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import llvmlite.binding
import numba
import numpy as np

from .. import __version__
from ..devices import Device
from ..evaluation import ACTING_MODES, agent_env_kwargs, check_agent_variant, check_policy
from ..families import bare_env_id
from ..files import check_output
from ..loading import FileFormatError
from ..validation import check_int, check_mapping, check_non_negative_int
from .drift import DRIFT_ARGUMENTS, LabDrift, check_lab_drift
from .logfile import (
    DEFAULT_DURABILITY,
    JSON_ENCODER,
    LOG_FORMAT,
    RECORD_FIELDS,
    LogWriter,
    check_durability,
    cut_message,
    header_durability,
    log_float,
    loss_window,
    read_log,
    read_log_tail,
    record_line,
    record_time,
)

__all__ = ["DEFAULT_AGENT_FACTORY", "FILE_REFERENCES", "LOG_FORMAT", "RECORD_FIELDS", "REFERENCES", "LabDevice",
           "LabSession", "LogMismatchError", "check_env_id", "decode_env_kwargs", "encode_env_kwargs", "load_factory",
           "numerical_stack", "read_log", "record_line", "replay"]

#: The agent factory a session uses unless told otherwise, named ``module:callable`` so that the log can
#: record it (the package never imports ``baselines``; the name is resolved when a session starts).
DEFAULT_AGENT_FACTORY = "baselines.registry:resolve_agent"
#: The variant kwargs an agent factory takes apart from the other env kwargs (``resolve_agent``'s ``variant``).
_VARIANT_KEYS = ("update", "device", "phase_range")
_CALLABLE = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_][\w.]*")


def _load_calibration(path: str) -> Any:
    from ..calibration import CalibrationData

    return CalibrationData.load(path)


def _load_posterior(path: str) -> Any:
    from ..learned.nn_posterior import NNPosterior

    return NNPosterior.load(path)


def _load_surrogate(path: str) -> Any:
    from ..learned.surrogate import SurrogateLikelihood

    return SurrogateLikelihood.load(path)


def _call(spec: str) -> Any:
    return load_factory(spec, "call reference")()


#: The objects an env kwarg may name in a log: a JSON object with exactly one of these keys, whose value is a
#: string, stands for the object it names: the file kinds (:data:`FILE_REFERENCES`) the object a file holds
#: (``{"calibration_file": "grid.npz"}`` for ``CalibrationData``, e.g. in ``update_options={"data": ...}``);
#: ``{"call": "module:callable"}`` what the callable returns when called with no arguments (e.g. the
#: ``model=`` of ``Interferometer-v0``).
REFERENCES: dict[str, Callable[[str], Any]] = {
    "calibration_file": _load_calibration,
    "posterior_file": _load_posterior,
    "surrogate_file": _load_surrogate,
    "call": _call,
}
#: The references to files; the header records each file's SHA-256, which resume checks.
FILE_REFERENCES = ("calibration_file", "posterior_file", "surrogate_file")


class LogMismatchError(ValueError):
    """A log that the code does not reproduce (another agent, variant, package version, numerical stack or an
    edited log)."""


def numerical_stack() -> dict[str, str]:
    """What a session's floats depend on besides the code and the log: the versions of NumPy, SciPy (the LAPACK
    numba's ``eigh`` calls), numba and torch, and the processor numba compiles for. A log resumes bit for bit
    where they are the same; elsewhere a LAPACK can sign an eigenvector of the filter's move the other way, or a
    processor round differently, and the resampling takes another path (docs/design.md §5.2)."""
    stack = {name: importlib.metadata.version(name) for name in ("numpy", "scipy", "numba", "torch")}
    return {**stack, "cpu": numba.config.CPU_NAME or llvmlite.binding.get_host_cpu_name()}


def _reference(value: Any) -> tuple[str, str] | None:
    """``(kind, text)`` when ``value`` is a reference (:data:`REFERENCES`), else None."""
    if isinstance(value, dict) and len(value) == 1:
        (key, text), = value.items()
        if key in REFERENCES:
            if not isinstance(text, str):
                raise TypeError(f"a {key!r} reference needs a string, got {text!r}")
            return key, text
    return None


def encode_env_kwargs(env_kwargs: dict[str, Any] | None, where: str = "env_kwargs") -> dict[str, Any]:
    """``env_kwargs`` as the log stores them: JSON values only (references, :data:`REFERENCES`, stay as they
    are, file paths made absolute, callables checked); anything else (a ``Device``, a ``CalibrationData``
    object, NaN) raises ``TypeError`` / ``ValueError`` naming the kwarg and the reference form to use instead."""

    def encode(value: Any, name: str) -> Any:
        reference = _reference(value)
        if reference is not None:
            kind, text = reference
            if kind == "call":
                load_factory(text, "call reference")
                return {kind: text}
            return {kind: str(Path(text).resolve())}
        if value is None or isinstance(value, (bool, str)):
            return value
        if isinstance(value, int):
            return int(value)
        if isinstance(value, float):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite to be logged, got {value!r}")
            return value
        if isinstance(value, (list, tuple)):
            return [encode(v, f"{name}[{i}]") for i, v in enumerate(value)]
        if isinstance(value, dict):
            check_mapping(name, value)
            return {key: encode(v, f"{name}[{key!r}]") for key, v in value.items()}
        raise TypeError(f"{name} is a {type(value).__name__}, which a lab log cannot record; give JSON values, "
                        f"and objects as references {{kind: text}} with kind one of {sorted(REFERENCES)} "
                        f"(e.g. update_options={{'data': {{'calibration_file': 'grid.npz'}}}}, "
                        f"model={{'call': 'my_module:make_model'}})")

    return encode(check_mapping(where, env_kwargs), where)


def _file_digests(encoded: Any) -> dict[str, str]:
    """SHA-256 of every file the encoded kwargs reference, by path."""
    digests: dict[str, str] = {}
    stack = [encoded]
    while stack:
        value = stack.pop()
        reference = _reference(value)
        if reference is not None and reference[0] in FILE_REFERENCES:
            path = Path(reference[1])
            if not path.is_file():
                raise FileNotFoundError(f"env kwargs reference {reference[0]} {path}, which does not exist")
            digests[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
        elif isinstance(value, dict):
            stack.extend(value.values())
        elif isinstance(value, list):
            stack.extend(value)
    return digests


def decode_env_kwargs(encoded: dict[str, Any]) -> dict[str, Any]:
    """The env kwargs of logged ones: each reference replaced by the object it names (:data:`REFERENCES`)."""

    def decode(value: Any) -> Any:
        reference = _reference(value)
        if reference is not None:
            return REFERENCES[reference[0]](reference[1])
        if isinstance(value, dict):
            return {key: decode(v) for key, v in value.items()}
        if isinstance(value, list):
            return [decode(v) for v in value]
        return value

    return decode(encoded)


def load_factory(spec: str, what: str = "agent factory") -> Callable[..., Any]:
    """The callable named ``module:callable`` (``what`` names it in errors); for an agent factory, with
    ``resolve_agent``'s signature (docs/design.md §8)."""
    if not isinstance(spec, str) or not _CALLABLE.fullmatch(spec):
        raise ValueError(f"a {what} is named module:callable, got {spec!r}")
    module_name, attribute = spec.split(":")
    try:
        factory: Any = importlib.import_module(module_name)
        for part in attribute.split("."):
            factory = getattr(factory, part)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"cannot load the {what} {spec!r}: {err}") from None
    if not callable(factory):
        raise ValueError(f"the {what} {spec!r} is not callable")
    return factory


def _factory_spec(factory: str | Callable[..., Any]) -> str:
    """The ``module:callable`` name of an agent factory given by name or as a function importable by its name."""
    if isinstance(factory, str):
        load_factory(factory)
        return factory
    spec = f"{getattr(factory, '__module__', '')}:{getattr(factory, '__qualname__', '')}"
    try:
        same = load_factory(spec) is factory
    except ValueError:
        same = False
    if not same:
        raise ValueError(f"agent_factory {factory!r} cannot be named in the log (it is not importable as "
                         f"module:callable); pass its name, e.g. {DEFAULT_AGENT_FACTORY!r}")
    return spec


class LabDevice(Device):
    """The lab as the env's device: :meth:`draw` returns the outcome the lab reported (:attr:`pending`).

    It takes the family, phases and outcomes of the device it stands in for; it draws nothing from the
    generators, so the env's generator serves only the filter (resampling), as in a recorded run.
    """

    def __init__(self, stands_in_for: Device):
        self.family = stands_in_for.family
        self.n_phases, self.n_outcomes = stands_in_for.n_phases, stands_in_for.n_outcomes
        self.name = "lab"
        self.pending: int | None = None

    def probabilities(self, theta: np.ndarray) -> np.ndarray:
        raise TypeError("the lab device has no outcome probabilities: its outcomes come from the lab")

    def draw(self, theta: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        if self.pending is None:
            raise RuntimeError("the lab device was asked for an outcome the lab has not reported")
        return np.array([self.pending] * len(rngs), dtype=np.int64)


def check_env_id(env_id: Any) -> str:
    """``env_id`` when it names a registered env of this package (with or without the ``interferometer_gym:``
    prefix), else ``TypeError`` / ``ValueError``."""
    if not isinstance(env_id, str):
        raise TypeError(f"env_id must be a string, got {env_id!r}")
    try:
        spec = gym.spec(bare_env_id(env_id))
    except gym.error.Error as err:
        raise ValueError(f"unknown env id {env_id!r}: {err}") from None
    if not str(spec.entry_point).startswith("interferometer_gym."):
        raise ValueError(f"{env_id!r} is not an env of interferometer_gym (entry point {spec.entry_point!r})")
    return env_id


#: The env kwargs of a lab's env: a lab has no truth for the env to move, and its belief walks by the session's
#: drift (``lab/drift.py``), not after each probe by the env's (a tracking id's default drift does not apply).
LAB_ENV_DRIFT = {"drift": 0.0, "filter_drift": 0.0}


def _lab_env(env_id: str, env_kwargs: dict[str, Any]) -> tuple[Any, LabDevice]:
    """``gymnasium.make(env_id, **env_kwargs, **LAB_ENV_DRIFT)`` (unwrapped) with the lab as its device; env
    kwargs that name a drift are refused (``ValueError``)."""
    taken = sorted(set(LAB_ENV_DRIFT) & set(env_kwargs))
    if taken:
        raise ValueError(f"env_kwargs {taken}: a lab has no truth for the env to move; give the walk of the "
                         f"session's belief as drift_per_probe= and drift_per_second= instead")
    env = gym.make(check_env_id(env_id), **env_kwargs, **LAB_ENV_DRIFT).unwrapped
    lab = LabDevice(env.variant.device)
    env.variant = dataclasses.replace(env.variant, device=lab)  # the update keeps the proxy the kwargs built
    env.engine.variant = env.variant
    return env, lab


class LabSession:
    """One estimation run on a real device: ask :meth:`next_controls`, probe, :meth:`record` the outcome.

    Make one with :meth:`start` (a new log) or :meth:`resume` (after a crash, from the log). The state is
    :attr:`estimate`, :attr:`covariance`, :attr:`probes_used` and :attr:`log_evidence`; the session ends after
    the env's ``n_probes`` probes (:attr:`finished`).
    """

    def __init__(self, header: dict[str, Any], log_path: Path):
        """Build the session a log header describes, its log not yet open (use :meth:`start` or :meth:`resume`)."""
        self.header = header
        self.log_path = log_path
        self.env_id = check_env_id(header["env_id"])
        if not isinstance(header["agent"], str):
            raise TypeError(f"the agent must be a spec string, got {header['agent']!r}")
        self.seed = check_non_negative_int("the header's seed", header["seed"])
        self.durability = header_durability(header)
        env_kwargs = decode_env_kwargs(check_mapping("the header's env_kwargs", header["env_kwargs"]))
        factory = load_factory(header["agent_factory"])
        variant = {key: env_kwargs[key] for key in _VARIANT_KEYS if isinstance(env_kwargs.get(key), str)}
        rest = {key: value for key, value in env_kwargs.items() if key not in variant}
        self.agent = factory(header["agent"], self.env_id, variant, rest, self.seed)
        check_policy(self.agent)
        self.env_kwargs = agent_env_kwargs(self.agent, self.env_id, env_kwargs)  # the modes the agent acts in
        self.env, self._lab = _lab_env(self.env_id, self.env_kwargs)
        env = self.env
        check_agent_variant(self.agent, self.env_id, {
            "update": env.variant.update, "device": env.variant.device_name,
            "phase_range": env.variant.family.phase_range,
            **{mode: getattr(env.engine, mode) for mode in ACTING_MODES}})
        if callable(getattr(self.agent, "bind", None)):  # belief-aware agents read the session's belief
            self.agent.bind(env)
        #: The walk of the belief between records (``lab/drift.py``): the header's drift.
        self.drift = LabDrift(header.get("drift"), env.variant)
        self.n_probes = env.n_probes
        self.n_phases = env.variant.family.n_phases
        self.n_outcomes = env.variant.proxy.n_outcomes
        self._obs, _ = env.reset(seed=self.seed)
        self._controls: np.ndarray | None = None
        self._log_evidence = 0.0
        self._log: LogWriter | None = None
        self._broken: str | None = None
        #: What :meth:`resume` found (records re-run, a cut-short line removed, the loss window); None after start.
        self.resume_note: str | None = None

    # -- making a session ---------------------------------------------------------------------------
    @classmethod
    def start(cls, agent: str, env_id: str, env_kwargs: dict[str, Any] | None = None, *, log: str | Path,
              seed: int = 0, agent_factory: str | Callable[..., Any] = DEFAULT_AGENT_FACTORY,
              durability: str = DEFAULT_DURABILITY, drift_per_probe: Any = 0.0,
              drift_per_second: Any = 0.0) -> LabSession:
        """A new session writing the new log ``log`` (an existing file is refused: ``FileExistsError``; a log is
        never replaced: resume it, or name a new one).

        ``agent`` is an agent spec as ``agent_factory`` takes it (for ``baselines.registry.resolve_agent``: a
        name such as ``"cem"``, a saved ``.npz``, an SB3 ``.zip`` or ``module:callable``), made for
        ``env_id`` (any registered id of this package) with ``env_kwargs`` (JSON values, objects as references,
        :data:`REFERENCES`) and ``seed`` (the agent's and the env's). ``durability`` says when a record is
        on the disk (``lab/logfile.py``, docs/lab.md): ``"record"`` (each one, synced beside the next decision;
        a crash of the machine loses at most the last record), ``"<X>ms"`` (synced at most every X ms) or
        ``"none"`` (never synced: it survives a crash of the process, not of the machine).
        ``drift_per_probe`` and ``drift_per_second`` (radians per probe and per square root of a second, a
        number or one per phase, ``>= 0``) are the walk the belief takes between records, timed by the
        records' timestamps (``lab/drift.py``, docs/lab.md); 0 (the default): the phases stand still.
        """
        if not isinstance(agent, str):
            raise TypeError(f"agent must be an agent spec string (a name, a path or module:callable) that the "
                            f"log can record, got {type(agent).__name__}")
        try:
            path = check_output(log, overwrite=False)
        except FileExistsError:
            raise FileExistsError(f"the log {log} exists: a lab log is never replaced; resume its session "
                                  f"(LabSession.resume, serve --resume) or name a new log") from None
        drift = check_lab_drift(drift_per_probe, drift_per_second)
        encoded = encode_env_kwargs(env_kwargs)
        header = {"format": LOG_FORMAT, "package_version": __version__, "env_id": env_id, "env_kwargs": encoded,
                  "agent": agent, "agent_factory": _factory_spec(agent_factory),
                  "seed": check_non_negative_int("seed", seed), "durability": check_durability(durability),
                  "files": _file_digests(encoded), "numerics": numerical_stack(), "drift": drift,
                  "started": time.time()}
        session = cls(header, path)
        # completed with the modes the agent acts in (strings)
        header["env_kwargs"] = {**encoded, **{k: v for k, v in session.env_kwargs.items() if k not in encoded}}
        session._open(open(path, "xb", buffering=0))  # unbuffered: each line is one write to the file
        session._log.write(JSON_ENCODER.encode(header))
        if durability != "none":  # the header and the new file's name are on the disk before the first probe
            session._log.sync()
            folder = os.open(path.resolve().parent, os.O_RDONLY)
            try:
                os.fsync(folder)
            finally:
                os.close(folder)
        return session

    def _open(self, file: Any) -> None:
        """Take ``file`` as the log (locked: a second session on the same log is refused)."""
        try:
            fcntl.flock(file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            file.close()
            raise BlockingIOError(f"the log {self.log_path} is open in another session (a server still "
                                  f"running?); stop that one first: two writers would mix their records") from None
        self._log = LogWriter(file, self.durability)

    @classmethod
    def resume(cls, log: str | Path) -> LabSession:
        """The session of ``log`` as it was after its last record, appending to the same log, with the log's
        durability.

        The recorded outcomes are re-run through a fresh session; a recorded control or estimate that
        differs from the recomputed one raises :class:`LogMismatchError` (the log was written by other code,
        another agent or edited), as do a log of another package version and a referenced file whose SHA-256
        changed. A last line cut short by a crash is removed from the file, with a ``UserWarning``;
        :attr:`resume_note` says what was resumed and what a crash can have lost.
        """
        path = Path(log)
        header, records, cut = read_log_tail(path)
        if header["package_version"] != __version__:
            raise LogMismatchError(f"{path}: the log was written by package version {header['package_version']} "
                                   f"(this is {__version__}): resume it with that version, or replay() its "
                                   f"recorded controls and outcomes here")
        changed = [p for p, digest in _file_digests(header["env_kwargs"]).items() if header["files"].get(p) != digest]
        if changed:
            raise LogMismatchError(f"{path}: referenced file(s) {changed} changed since the log was started")
        session = cls(header, path)
        session._rerun(records, f"{path}")
        session._open(open(path, "r+b", buffering=0))
        end = session._log.file.seek(0, os.SEEK_END) - cut
        note = f"resumed {path} after probe {len(records)} of {session.n_probes}"
        if cut:
            os.truncate(path, end)  # locked: no other session writes it
            session._log.sync()
            session._log.file.seek(end)
            warnings.warn(cut_message(path, cut, records) + "; removed it", UserWarning, stacklevel=2)
            note += f"; removed a last line cut short by a crash ({cut} bytes)"
        session.resume_note = (f"{note}. Durability {session.durability!r}: a crash of the machine loses "
                               f"{loss_window(session.durability)}, so a record acknowledged just before a crash "
                               f"can be missing: if the lab holds an outcome for probe {len(records) + 1}, "
                               f"record it again")
        return session

    def _rerun(self, records: list[dict[str, Any]], source: str) -> None:
        if len(records) > self.n_probes:
            raise FileFormatError(f"{source}: {len(records)} probes recorded, more than the env's {self.n_probes}")
        for record in records:
            controls = self.next_controls()
            if controls.tolist() != record["controls"]:
                raise LogMismatchError(self._mismatch(source, record, "controls", record["controls"], controls))
            outcome = check_int(f"{source}: probe {record['probe']}: outcome", record["outcome"], low=0,
                                high=self.n_outcomes - 1)
            self._update(outcome, record_time(record, source))
            if self.estimate.tolist() != record["estimate"]:
                raise LogMismatchError(self._mismatch(source, record, "estimate", record["estimate"], self.estimate))

    def _mismatch(self, source: str, record: dict[str, Any], what: str, recorded: Any, recomputed: Any) -> str:
        text = (f"{source}: probe {record['probe']}: the recorded {what} {recorded} are not the recomputed "
                f"{recomputed.tolist()}")
        written, here = self.header.get("numerics"), numerical_stack()
        if written is not None and written != here:
            differ = ", ".join(f"{name} {written.get(name)} (here {here[name]})" for name in here
                               if written.get(name) != here[name])
            return (f"{text}; the log was written with {differ}: a session resumes bit for bit only on the numerical "
                    f"stack and processor that wrote it (another LAPACK or processor can round the filter's move "
                    f"differently); resume it there, or replay() its recorded controls and outcomes here")
        return (f"{text}; the log was written by package version {self.header['package_version']} "
                f"(this is {__version__}) with agent {self.header['agent']!r}, or it was edited")

    # -- the loop -----------------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        """True after ``n_probes`` recorded outcomes."""
        return self.probes_used >= self.n_probes

    def next_controls(self) -> np.ndarray:
        """The control phases (radians, shape ``(k,)``) to set for the next probe; the same until :meth:`record`."""
        if self._controls is None:
            if self.finished:
                raise RuntimeError(f"the session has used its {self.n_probes} probes; it is finished")
            action, _ = self.agent.predict(self._obs[None], deterministic=True)
            action = np.asarray(action, dtype=np.float64).reshape(1, self.n_phases)
            self._controls = self.env.engine.controls_from_actions(action)[0]  # the env's map, checked
        return self._controls.copy()

    def check_outcome(self, outcome: Any) -> int:
        """``outcome`` as an int in ``[0, n_outcomes)``, else ``ValueError``: a bad outcome is a bad value
        from the lab whatever its type (NaN, 2.5, True, "3", out of range), so one exception type covers it."""
        try:
            return check_int("outcome", outcome, low=0, high=self.n_outcomes - 1)
        except TypeError as err:
            raise ValueError(str(err)) from None

    def check_recording(self) -> None:
        """``RuntimeError`` unless the session can record: its log is open, it has probes left and no log
        write has failed (then it stopped: resume it from its log)."""
        if self._broken:
            raise RuntimeError(f"the session stopped: {self._broken}; resume it from its log")
        if self._log is None:
            raise RuntimeError("the session is closed")
        if self.finished:
            raise RuntimeError(f"the session has used its {self.n_probes} probes; it is finished")

    def record(self, outcome: Any) -> dict[str, Any]:
        """Book the outcome of the probe at :meth:`next_controls`: update the belief and append the log line
        (written to the file before this returns; on the disk as :attr:`durability` says: by default, synced
        beside the next decision, and before the next record is written). Returns the line's record.

        A bad outcome (:meth:`check_outcome`), a call before :meth:`next_controls` or after the last probe
        raises and changes nothing.
        """
        self.check_recording()
        outcome = self.check_outcome(outcome)
        if self._controls is None:
            raise RuntimeError("record() before next_controls(): ask for the controls, set them, then probe")
        controls, now = self._controls, time.time()
        self._update(outcome, now)
        belief = self.env.engine.belief
        # a dict display, the RECORD_FIELDS in order (tests/test_lab.py checks them): dict(zip(...)) costs 0.7 us more
        record = {"probe": self.probes_used, "controls": controls.tolist(), "outcome": outcome,
                  "estimate": belief.mean[0].tolist(), "covariance": belief.covariance[0].tolist(),
                  "log_evidence": log_float(self._log_evidence), "time": now}
        try:
            self._log.write(record_line(record))
        except (OSError, ValueError) as err:  # a full disk, a closed or vanished file, a non-finite estimate
            self._broken = f"writing probe {record['probe']} to {self.log_path} failed ({err})"
            raise
        return record

    def _update(self, outcome: int, timestamp: float) -> None:
        """The belief's walk since the last record (:attr:`drift`, to the record's ``timestamp``), then the env
        engine's step at the pending controls with the lab's outcome (the env's own step: the same filter update
        and generator); the log evidence grows by the log of the filter's normaliser."""
        engine = self.env.engine
        self.drift.step(engine.belief, self.env.np_random, timestamp)
        self._lab.pending = outcome
        try:  # what the env's step does with these controls, without mapping the action a second time
            engine.step(self._controls[None], [self.env.np_random], validated=True)
        finally:
            self._lab.pending = None
        self._obs = engine.observations()[0]
        self._log_evidence += float(engine.belief.log_evidence[0])  # the filter's record of its normaliser
        self._controls = None

    def close(self) -> None:
        """Sync the log (unless the durability is ``"none"``) and close it; the session's state stays readable."""
        if self._log is not None:
            log, self._log = self._log, None
            log.close()

    def __enter__(self) -> LabSession:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- state --------------------------------------------------------------------------------------
    @property
    def estimate(self) -> np.ndarray:
        """The posterior mean, shape ``(k,)`` (radians)."""
        return self.env.engine.belief.mean[0].copy()

    @property
    def covariance(self) -> np.ndarray:
        """The posterior covariance, shape ``(k, k)``."""
        return self.env.engine.belief.covariance[0].copy()

    @property
    def probes_used(self) -> int:
        """Outcomes recorded so far."""
        return int(self.env.engine.probes_used[0])

    @property
    def log_evidence(self) -> float:
        """``sum_t log sum_m w_m(t-1) L(d_t | x_m + c_t)``, the log of the product of the filter's normalisers
        (``L`` the update's likelihood values): the log marginal likelihood of the outcomes for a normalised
        likelihood (likelihood, surrogate, device, frequency updates); -inf once an outcome had zero
        likelihood at every particle."""
        return self._log_evidence


def replay(log: str | Path, **overrides: Any) -> dict[str, np.ndarray]:
    """Re-run a log's recorded controls and outcomes offline through the env its header names, with env
    kwargs ``overrides`` (e.g. ``update="learned"``; JSON values or file references) and the header's drift
    (``lab/drift.py``: the belief's walk between records, timed by their timestamps), unless ``overrides``
    name ``drift_per_probe`` or ``drift_per_second`` (e.g. 0: the static filter on the same probes).

    Returns arrays over the probes: ``controls`` ``(N, k)``, ``outcomes`` ``(N,)``, ``estimate`` ``(N, k)``,
    ``covariance`` ``(N, k, k)`` and ``log_evidence`` ``(N,)`` (cumulative) of the replay, and
    ``recorded_estimate`` ``(N, k)`` from the log. Without overrides the estimates are the log's bit for bit.
    No agent is needed: the controls are the recorded ones.
    """
    header, records = read_log(log)
    drift = header.get("drift")  # checked by LabDrift; an older log's (None) is static
    given = {key: overrides.pop(name) for key, name in DRIFT_ARGUMENTS.items() if name in overrides}
    if given:
        checked = check_lab_drift(*(given.get(key, 0.0) for key in DRIFT_ARGUMENTS))
        drift = {**(drift if isinstance(drift, dict) else check_lab_drift(0.0, 0.0)),
                 **{key: checked[key] for key in given}}
    env_kwargs = decode_env_kwargs({**header["env_kwargs"], **encode_env_kwargs(overrides, "overrides")})
    env, lab = _lab_env(header["env_id"], env_kwargs)
    walk = LabDrift(drift, env.variant)
    env.reset(seed=header["seed"])
    engine, belief = env.engine, env.engine.belief
    k = env.variant.family.n_phases
    n = len(records)
    out = {"controls": np.empty((n, k)), "outcomes": np.empty(n, dtype=np.int64), "estimate": np.empty((n, k)),
           "covariance": np.empty((n, k, k)), "log_evidence": np.empty(n),
           "recorded_estimate": np.array([r["estimate"] for r in records], dtype=float).reshape(n, k)}
    total = 0.0
    for t, record in enumerate(records):
        controls = np.asarray(record["controls"], dtype=np.float64)
        if controls.shape != (k,) or not np.isfinite(controls).all():
            raise FileFormatError(f"{log}: probe {t + 1}: controls must be {k} finite numbers")
        outcome = check_int(f"probe {t + 1} outcome", record["outcome"], low=0, high=belief.proxy.n_outcomes - 1)
        walk.step(belief, env.np_random, record_time(record, str(log)))
        lab.pending = outcome
        engine.step(controls[None], [env.np_random], validated=True)
        total += float(belief.log_evidence[0])
        out["controls"][t], out["outcomes"][t] = controls, outcome
        out["estimate"][t], out["covariance"][t], out["log_evidence"][t] = belief.mean[0], belief.covariance[0], total
    env.close()
    return out
