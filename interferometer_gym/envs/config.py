"""The env config: every env kwarg declared once, with its default, its check, its card line and its role.

:class:`EnvConfig` is a frozen dataclass in the spirit of gymnax's ``EnvParams``: one field per env kwarg.
The env classes take their kwargs through :meth:`EnvConfig.of` (unknown kwargs and bad values are refused
there, each error naming the kwarg); their signatures and the ``## Arguments`` section of their cards are
generated from it; an agent's metadata is compared with an env by one function, :func:`agent_mismatches`,
which reads each field's ``agent_check``. An env version is a set of defaults
(:data:`~interferometer_gym.families.ENV_VERSIONS`: what ``resample=None`` picks), the same fields at every
version.

Roles: ``"variant"`` (the physics, the device and the filter: the user model and its box, the phase range, the
update, the device, the particles), ``"acting"`` (what the agent sees and how its action maps to controls:
an agent acts in the modes it was trained in) and ``"episode"`` (length, reward, truths, resources).
"""

from __future__ import annotations

import inspect
import re
import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from functools import partial
from typing import Any, ClassVar

from ..beliefs import check_resample
from ..calibration import CalibrationData
from ..devices import Device
from ..drift import DRIFT_CARD, check_drift
from ..families import (
    CUSTOM_RANGE,
    FAMILY_SPECS,
    TRACKING_TASKS,
    bare_env_id,
    check_model,
    env_version,
    family_of_env,
    tracking_task,
    unversioned_id,
    versioned_id,
)
from ..files import jsonable
from ..validation import check_array, check_choice, check_float, check_int, check_mapping, check_positive_int
from ..variant import CALIBRATION, PARTICLES
from .actions import ACTIONS
from .engine import MAX_MEMORY_BYTES, MAX_PROBES, OBSERVATIONS, REWARDS, SIZE_CARD, TRUTH_MARGIN_CARD
from .variants import DEVICE_BUILDERS, RESAMPLE_CARD, UPDATE_BUILDERS, UPDATE_CARD, VARIANT_DEFAULTS

__all__ = ["ACTING_MODES", "AGENT_CHECKS", "ENV_KINDS", "ROLES", "USER_MODEL", "EnvConfig", "agent_mismatches",
           "arguments_card", "check_agent_fits", "env_config_of_id", "env_kind", "setting", "signature"]

#: The roles of the env kwargs (see the module docstring).
ROLES = ("variant", "acting", "episode")
#: What a difference between an agent's metadata and the env does, per field (``agent_check``): ``"refuse"``
#: (the agent was made for another env: ``ValueError``), ``"warn"`` (it runs, with a ``UserWarning``), or None
#: (not compared: the reward, the filter's size, the truths' margin, resources).
AGENT_CHECKS = ("refuse", "warn", None)
#: The env kind of ``Interferometer-v*`` (a user model); the others are the shipped family names.
USER_MODEL = "Interferometer"
#: Every env kind: the shipped families and the user model.
ENV_KINDS = (*FAMILY_SPECS, USER_MODEL)


def setting(default: Any, role: str, doc: str, check: Callable[[str, Any], Any] | None = None, *,
            only: tuple[str, ...] | None = None, agent_check: str | None = None, shown: str | None = None,
            card: str | None = None) -> Any:
    """A field of :class:`EnvConfig`: its ``default``, ``role`` (:data:`ROLES`), card line ``doc`` (the text after
    ``- ``name`` (default):``), ``check(name, value)`` (raises naming the kwarg; None values of a field whose
    default is None are not checked), the env kinds that take it (``only``; None: every kind), how a difference
    from an agent's metadata is treated (``agent_check``, :data:`AGENT_CHECKS`), how the card shows the default
    (``shown``) and, for a field whose card entry is a shared section, that section (``card``, replacing the line).
    """
    if role not in ROLES or agent_check not in AGENT_CHECKS:
        raise ValueError(f"role {role!r} or agent_check {agent_check!r} is not one of {ROLES} / {AGENT_CHECKS}")
    return field(default=default, metadata={"role": role, "doc": doc, "check": check, "only": only,
                                            "agent_check": agent_check, "shown": shown, "card": card})


def _check_optional_choice(name: str, value: Any, valid: tuple[str, ...]) -> Any:
    return value if value is None else check_choice(name, value, valid)


def _check_model(name: str, value: Any) -> Any:
    return check_model(value)


def _check_device(name: str, value: Any) -> Any:
    """A device name (:data:`~.variants.DEVICE_BUILDERS`), a Device or a recording (its fit to the family is
    checked when the variant is built)."""
    return value if isinstance(value, (Device, CalibrationData)) else check_choice(name, value, DEVICE_BUILDERS)


def _check_resample(name: str, value: Any) -> Any:
    return check_resample(value)


def _check_drift(name: str, value: Any) -> Any:
    """A number or one per phase (the shape against the phases is checked when the engine is built)."""
    check_drift(name, value)
    return value


def _one_of(default: str, names: Any) -> str:
    """``"default"``, ``"a"`` or ``"b"``: how a card lists the values of a kwarg (its default first)."""
    quoted = [f"``\"{name}\"``" for name in (default, *sorted(set(names) - {default}))]
    return " or ".join([", ".join(quoted[:-1]), quoted[-1]] if len(quoted) > 1 else quoted)


MZ_ONLY = ("MZ",)
MZ_RANGES = tuple(FAMILY_SPECS["MZ"].phase_ranges)
USER_ONLY = (USER_MODEL,)


@dataclass(frozen=True, kw_only=True)
class EnvConfig:
    """The kwargs of one env, checked, with every default filled in (fields its kind does not take are None).

    ``kind`` is the family name (``"MZ"``, ``"FourArm"``) or :data:`USER_MODEL`; ``version`` the env version
    (:data:`~interferometer_gym.families.ENV_VERSIONS`). Build it with :meth:`of`; :meth:`kwargs` gives the env
    kwargs back, :meth:`to_dict` a JSON-able record of them.
    """

    kind: str
    version: int = 0
    #: The tracking task (``families.TRACKING_TASKS``) whose id this env has, or None: the family's own id.
    task: str | None = None

    model: Any = setting(None, "variant", "an instance of an ``InterferometerModel`` subclass; its class attributes "
                         "are checked when the env is built (``n_phases >= 1``, ``n_outcomes >= 2``, "
                         "``outcome_labels`` one distinct non-empty string per outcome), and what its methods return "
                         "wherever it enters, on every call (``probabilities``: shape ``(..., n_outcomes)``, finite, "
                         "``>= 0``, summing to 1 within ``1e-6``; ``quantum_fisher_information``: a finite, "
                         "symmetric, positive definite ``(k, k)`` matrix): a ``ValueError`` names the class and "
                         "method (``docs/own-interferometer.md``).", _check_model, only=USER_ONLY, shown="required")
    low: Any = setting(None, "variant", "the estimation box's lower end, a number (every phase) or one per phase, "
                       "below ``high``.", partial(check_array, finite=True), only=USER_ONLY, shown="required")
    high: Any = setting(None, "variant", "the estimation box's upper end.", partial(check_array, finite=True),
                        only=USER_ONLY, shown="required")
    control_low: Any = setting(-3.141592653589793, "variant", "the control range's lower end, a number or one per "
                               "phase.", partial(check_array, finite=True), only=USER_ONLY, shown="``-pi``")
    control_high: Any = setting(3.141592653589793, "variant", "the control range's upper end.",
                                partial(check_array, finite=True), only=USER_ONLY, shown="``pi``")
    n_probes: int = setting(100, "episode", "probes per episode (at most ``2**63 - 1``: the probe counters are "
                            "int64).", partial(check_int, low=1, high=MAX_PROBES), agent_check="warn")
    phase_range: str | None = setting(FAMILY_SPECS["MZ"].default_range, "variant", "``\"full\"`` = ``[0, 2 pi)`` "
                                      "(one period: ``2 pi`` is the phase 0 and lies outside), ``\"half\"`` = "
                                      "``[0, pi]``.", partial(check_choice, valid=MZ_RANGES), only=MZ_ONLY,
                                      agent_check="refuse")
    reward: str = setting("trace", "episode", _one_of("trace", REWARDS) + " (see Rewards; ``\"log_trace\"`` is "
                          "recommended for training).",
                          partial(check_choice, valid=REWARDS))  # not compared: the evaluation reads the Qloss
    observation: str = setting("raw", "acting", _one_of("raw", OBSERVATIONS)
                               + " (see Observation Space; ``\"log\"`` or ``\"log_clock\"`` is recommended for "
                               "training).",
                               partial(check_choice, valid=OBSERVATIONS), agent_check="refuse")
    action: str = setting("absolute", "acting", _one_of("absolute", ACTIONS)
                          + " (see Action Space; ``\"relative\"`` is recommended for training).",
                          partial(check_choice, valid=ACTIONS), agent_check="refuse")
    truth_margin: float = setting(0.0, "episode", "", partial(check_float, low=0.0), card=TRUTH_MARGIN_CARD)
    update: str = setting(VARIANT_DEFAULTS["update"], "variant", "", partial(check_choice, valid=UPDATE_BUILDERS),
                          agent_check="refuse", card={None: UPDATE_CARD.split("\n- ``device``")[0], USER_MODEL: (
                              "- ``update`` (``\"likelihood\"``): the model's own likelihood (compiled kernels for "
                              "the shipped models,\n  the model's NumPy ``probabilities`` otherwise); ``\"device\"``: "
                              "the device's likelihood; the learned\n  updates need ``update_options={\"data\": "
                              "CalibrationData}`` recorded for the model's family name.")})
    device: Any = setting(VARIANT_DEFAULTS["device"], "variant", "", _check_device, agent_check="refuse", card={
        None: "- ``device``" + UPDATE_CARD.split("\n- ``device``")[1],
        USER_MODEL: "- ``device`` (``\"ideal\"``): outcomes from the model itself, or a ``Device`` object with the "
                    "model's\n  phases and outcomes (``\"imperfect\"`` exists only for the shipped families)."})
    visibility: float = setting(VARIANT_DEFAULTS["visibility"], "variant", "fringe visibility ``V`` of the ideal "
                                "device and model.", partial(check_float, low=0.0, high=1.0), only=MZ_ONLY)
    n_particles: int = setting(VARIANT_DEFAULTS["n_particles"], "variant", "particles of the filter (at least 2; a "
                               "cube for ``particles=\"grid\"`` on more than one phase).", partial(check_int, low=2))
    particles: str | None = setting(None, "variant", "``\"random\"``, drawn from the prior; ``\"grid\"``, a fixed "
                                    "grid of cell centres; or, for ``update=\"learned\"`` and ``\"frequency\"``, "
                                    "``\"calibration\"``, the calibration grid's points in the box, fixed. None: the "
                                    "update's own, ``\"random\"``, but for those two the version's (``\"calibration"
                                    "\"`` on v0, the paper; ``\"random\"`` on v1 and v2), and for the others "
                                    "``\"grid\"`` (the exact posterior) on ``MZ-v2``'s circle.",
                                    partial(_check_optional_choice, valid=(*PARTICLES, CALIBRATION)))
    resample: bool | str | None = setting(None, "variant", "", _check_resample, card=RESAMPLE_CARD)
    update_options: dict[str, Any] | None = setting(None, "variant", "extra options of the update variant.",
                                                    check_mapping)
    max_memory_bytes: int = setting(MAX_MEMORY_BYTES, "episode", "", check_positive_int, card=SIZE_CARD)
    drift: Any = setting(0.0, "episode", "", _check_drift, agent_check="warn",
                         card=DRIFT_CARD.split("\n- ``filter_drift``")[0])
    filter_drift: Any = setting(None, "variant", "", _check_drift,
                                card="- ``filter_drift``" + DRIFT_CARD.split("\n- ``filter_drift``")[1])
    render_mode: str | None = setting(None, "episode", "``None`` or ``\"rgb_array\"`` (the posterior's marginals, "
                                      "the estimate and the truth).",
                                      partial(_check_optional_choice, valid=("rgb_array",)))

    #: The fields that are not env kwargs.
    IDENTITY: ClassVar[tuple[str, ...]] = ("kind", "version", "task")

    @classmethod
    def settings(cls, kind: str) -> tuple[Any, ...]:
        """The ``dataclasses.Field`` of every env kwarg that an env of ``kind`` takes, in signature order."""
        check_choice("env kind", kind, ENV_KINDS)
        return tuple(f for f in fields(cls) if f.name not in cls.IDENTITY
                     and (f.metadata["only"] is None or kind in f.metadata["only"]))

    @classmethod
    def names(cls, kind: str) -> list[str]:
        """The env kwargs of ``kind``."""
        return [f.name for f in cls.settings(kind)]

    @classmethod
    def defaults(cls, kind: str, task: str | None = None) -> dict[str, Any]:
        """Every env kwarg of ``kind`` with its default (a tracking ``task``'s where it sets one)."""
        defaults = {f.name: f.default for f in cls.settings(kind)}
        return defaults if task is None else defaults | TRACKING_TASKS[task].defaults()

    @classmethod
    def of(cls, kind: str, version: int = 0, *, owner: str | None = None, task: str | None = None,
           **kwargs: Any) -> EnvConfig:
        """The config of an env of ``kind`` at ``version`` built with ``kwargs``: an unknown kwarg raises
        ``TypeError`` listing the valid ones (``owner`` names the class in the message), a bad value the error of
        its field's check, naming it. ``task``: a tracking task on ``kind`` at ``version``
        (``families.TRACKING_TASKS``), whose defaults replace the fields' (docs/design.md §18)."""
        versioned_id(kind, version)  # a known version
        if task is not None and (TRACKING_TASKS[task].family, TRACKING_TASKS[task].version) != (kind, version):
            raise ValueError(f"tracking task {task!r} runs on {TRACKING_TASKS[task].family} "
                             f"v{TRACKING_TASKS[task].version}, not {kind} v{version}")
        defaults = cls.defaults(kind, task)
        settings = cls.settings(kind)
        valid = [f.name for f in settings]
        unknown = sorted(set(kwargs) - set(valid))
        if unknown:
            raise TypeError(f"{owner or kind} got unknown kwarg(s) {unknown}; valid kwargs: {valid}")
        for f in settings:
            check = f.metadata["check"]
            if f.name in kwargs and check is not None and not (kwargs[f.name] is None and f.default is None):
                check(f.name, kwargs[f.name])
        taken = {f.name: kwargs.get(f.name, defaults[f.name]) for f in settings}
        others = {f.name: None for f in fields(cls) if f.name not in cls.IDENTITY and f.name not in taken}
        return cls(kind=kind, version=version, task=task, **taken, **others)

    @property
    def env_id(self) -> str:
        """The env id of this config: ``"FourArm-v1"``, a tracking task's ``"MZTrack-v0"``."""
        return versioned_id(self.kind, self.version) if self.task is None else TRACKING_TASKS[self.task].env_id

    def updated(self, **kwargs: Any) -> EnvConfig:
        """This config with ``kwargs`` set, each checked as :meth:`of` checks it (its kind, version and task are
        kept: no env id is parsed again)."""
        return EnvConfig.of(self.kind, self.version, task=self.task, **{**self.given(), **kwargs})

    def kwargs(self) -> dict[str, Any]:
        """The env kwargs of this config (every kwarg its kind takes)."""
        return {name: getattr(self, name) for name in self.names(self.kind)}

    def given(self) -> dict[str, Any]:
        """The env kwargs that differ from their defaults (what a user passed to rebuild this env)."""
        defaults = self.defaults(self.kind, self.task)
        return {name: value for name, value in self.kwargs().items() if not _same(value, defaults[name])}

    def description(self) -> dict[str, Any]:
        """What an agent's metadata is compared with (:func:`agent_mismatches`): the env id and every kwarg that
        has an ``agent_check``, as the env resolves it (a device object by its name; the phase range of a family
        with one range, which takes no ``phase_range``)."""
        described = {"env_id": self.env_id}
        for f in fields(self):
            if f.name in self.IDENTITY or f.metadata["agent_check"] is None:
                continue
            value = getattr(self, f.name)
            described[f.name] = value if isinstance(value, str) or value is None else jsonable(value)
        if described["phase_range"] is None:
            one_range = CUSTOM_RANGE if self.kind == USER_MODEL else FAMILY_SPECS[self.kind].default_range
            described["phase_range"] = one_range
        return described

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able record: the env id and every kwarg that differs from its default (objects by name)."""
        return {"env_id": self.env_id, "env_kwargs": {name: jsonable(value) for name, value in self.given().items()}}


def _same(value: Any, default: Any) -> bool:
    """``value`` is the default itself (same type and value: ``True`` is not 1)."""
    return value is default or (type(value) is type(default) and value == default)


def env_kind(env_id: str) -> str:
    """The config kind of ``env_id`` (with or without the ``"interferometer_gym:"`` prefix): ``"FourArm"``."""
    bare = bare_env_id(env_id)
    return USER_MODEL if unversioned_id(bare) == USER_MODEL else family_of_env(bare).name


def env_config_of_id(env_id: str, **kwargs: Any) -> EnvConfig:
    """The config of ``gymnasium.make(env_id, **kwargs)`` without building the env (``env_id`` with or without
    the ``"interferometer_gym:"`` prefix; a tracking task's, on its family and version)."""
    task = tracking_task(env_id)
    if task is not None:
        return EnvConfig.of(task.family, task.version, task=task.name, **kwargs)
    return EnvConfig.of(env_kind(env_id), env_version(env_id), **kwargs)


def signature(kind: str, *, vector: bool = False, task: str | None = None) -> inspect.Signature:
    """The signature of an env class of ``kind`` (its ``__init__`` takes ``**kwargs``; this shows the config):
    keyword-only kwargs with their defaults; the user model's ``model`` may be passed by position, after
    ``num_envs`` for a vector env."""
    keyword = inspect.Parameter.KEYWORD_ONLY
    positional = inspect.Parameter.POSITIONAL_OR_KEYWORD
    params = [inspect.Parameter("num_envs", positional, default=1)] if vector else []
    defaults = EnvConfig.defaults(kind, task)
    for f in EnvConfig.settings(kind):
        params.append(inspect.Parameter(f.name, positional if f.name == "model" else keyword, default=defaults[f.name]))
    if vector:
        from gymnasium.vector import AutoresetMode

        params.append(inspect.Parameter("autoreset_mode", keyword, default=AutoresetMode.NEXT_STEP))
    return inspect.Signature(params)


def arguments_card(kind: str, task: str | None = None) -> str:
    """The list of env kwargs in the ``## Arguments`` section of the card of an env of ``kind`` (with a tracking
    ``task``'s defaults), from the config."""
    lines = []
    changed = {} if task is None else TRACKING_TASKS[task].defaults()
    for f in EnvConfig.settings(kind):
        card = f.metadata["card"]
        if isinstance(card, dict):
            card = card.get(kind, card[None])
        if card is not None:
            if f.name in changed:  # the card's own line, with the task's default
                card = re.sub(rf"^- ``{f.name}`` \([^)]*\)", f"- ``{f.name}`` ({changed[f.name]!r})", card)
            lines.append(card.rstrip())
            continue
        default = changed.get(f.name, f.default)
        shown = (f.metadata["shown"] if f.name not in changed else None) or \
            (f"``{default!r}``" if isinstance(default, str) else repr(default))
        shown = shown.replace("'", '"')
        lines.append(textwrap.fill(f"- ``{f.name}`` ({shown}): {f.metadata['doc']}", 116,
                                   subsequent_indent="  ", break_on_hyphens=False, break_long_words=False))
    return "\n".join(lines)


#: The env kwargs of the modes an agent acts in (role ``"acting"``): an agent whose metadata records one of them
#: reads (or emits) another layout than an env in a different mode, so it is refused there, and the evaluator runs
#: its episodes in the modes it records. The ``reward`` is not among them: the evaluation reads the Qloss.
ACTING_MODES = tuple(f.name for f in fields(EnvConfig) if f.metadata.get("role") == "acting")


def check_agent_fits(metadata: dict[str, Any], env: dict[str, Any], what: str = "agent") -> list[str]:
    """Raise ``ValueError`` listing the refused differences between an agent's ``metadata`` and ``env``
    (:func:`agent_mismatches`); return the warned ones. ``what`` names the agent in the message."""
    refused, warned = agent_mismatches(metadata, env)
    if refused:
        raise ValueError(f"{what} was made for a different env or variant ({'; '.join(refused)}); use it on the env "
                         f"it was made for (env kwargs update=, device=, phase_range=, observation=, action=)")
    return warned


def agent_mismatches(metadata: dict[str, Any], env: dict[str, Any]) -> tuple[list[str], list[str]]:
    """``(refused, warned)``: what differs between the env an agent's ``metadata`` records and ``env`` (the same
    keys, as the env resolves them: ``env_id``, ``update``, ``device`` by name, ``phase_range``, the acting modes,
    ``n_probes``), each as ``"key: made for X, env has Y"``. A key is compared by its field's ``agent_check``;
    the env id refuses another id, compared without prefix and version, and warns on another version (the
    versions of an id share spaces, physics and kwargs, so an agent of ``FourArm-v0`` acts on ``FourArm-v1``,
    but their filters' defaults differ: it was not trained there). Keys missing from either side (or None) are
    not compared: such an agent claims nothing about them."""
    checks = {"env_id": "refuse", **{f.name: f.metadata["agent_check"] for f in fields(EnvConfig)
                                     if f.name not in EnvConfig.IDENTITY}}
    refused: list[str] = []
    warned: list[str] = []
    for key, check in checks.items():
        have, want = metadata.get(key), env.get(key)
        if check is None or have is None or want is None:
            continue
        if key == "env_id" and unversioned_id(have) == unversioned_id(want):
            check = "warn"  # another version of the same id: it acts there, but was not trained there
            have, want = bare_env_id(have), bare_env_id(want)
        if have != want:
            (refused if check == "refuse" else warned).append(f"{key}: made for {have!r}, env has {want!r}")
    return refused, warned

