"""The config of a resource env (``MultiPassMZ-v0``, ``Ramsey-v0``, and ``Interferometer-v1`` with a user's
:class:`~interferometer_gym.resource_families.ResourceModel`): every kwarg once, with its default, check and card
line (docs/design.md §17), as :class:`~.config.EnvConfig` is for the probe-count families.

:meth:`ResourceConfig.of` refuses an unknown kwarg, one the family does not take, and a bad value, each error naming
the kwarg; the env classes' signatures and the ``## Arguments`` section of their cards are generated from it.
"""

from __future__ import annotations

import inspect
import math
import textwrap
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from functools import cached_property, partial
from typing import Any

from ..drift import check_drift
from ..resource_families import (
    DECAYS,
    RESOURCE_FAMILY_SPECS,
    ResourceFamilySpec,
    ResourceModel,
    check_resource_model,
    resource_family_spec,
)
from ..validation import check_array, check_choice, check_float, check_int
from .config import USER_MODEL

__all__ = ["RESOURCE_ACTIONS", "RESOURCE_KINDS", "RESOURCE_OBSERVATIONS", "RESOURCE_REWARDS", "USER_RESOURCE_ENV_ID",
           "ResourceConfig", "resource_arguments_card", "resource_signature"]

#: Rewards of the resource envs: ``M_before - M_after`` of a measure ``M`` of the posterior.
RESOURCE_REWARDS = ("log_spread",)
#: How the action's second coordinate sets the control phase: ``c = pi a_1`` (``"absolute"``), or an offset from
#: the fringe's steepest point at the estimate, ``c = pi / 2 - r estimate + pi a_1`` (``"relative"``).
RESOURCE_ACTIONS = ("absolute", "relative")
#: Observation layouts of the resource envs (see the env cards).
RESOURCE_OBSERVATIONS = ("moments", "log")

MULTI_PASS = ("MultiPassMZ",)
RAMSEY = ("Ramsey",)
#: The kinds of resource env: the shipped families and a user's model (:data:`~.config.USER_MODEL`).
RESOURCE_KINDS = (*RESOURCE_FAMILY_SPECS, USER_MODEL)
#: The id that makes a user's ``ResourceModel`` an env (``model=``), and its default budget.
USER_RESOURCE_ENV_ID = "Interferometer-v1"
USER_DEFAULT_BUDGET = 1024


def _setting(default: Any, doc: str, check: Callable[[str, Any], Any] | None, only: tuple[str, ...] | None = None,
             shown: str | None = None) -> Any:
    return field(default=default, metadata={"doc": doc, "check": check, "only": only, "shown": shown})


def _check_T2(name: str, value: Any) -> float:
    """A dephasing time: a real number > 0; ``math.inf`` (no dephasing) is allowed."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value == math.inf:
        return math.inf
    return check_float(name, value, low=0.0, low_open=True)


def _check_range(name: str, value: Any) -> tuple[float, float]:
    arr = check_array(name, value, shape=(2,))
    if not arr[0] < arr[1]:
        raise ValueError(f"{name} must be (low, high) with low < high, got {tuple(arr.tolist())}")
    return float(arr[0]), float(arr[1])


def _check_drift(name: str, value: Any) -> float:
    """A drift of the one parameter: a number or shape ``(1,)``, finite, ``>= 0`` (:func:`~..drift.check_drift`)."""
    return float(check_drift(name, value, 1)[0])


def _check_model(name: str, value: Any) -> ResourceModel:
    return check_resource_model(value)


def _positive(name: str, value: Any) -> float:
    return check_float(name, value, low=0.0, low_open=True)


@dataclass(frozen=True, kw_only=True)
class ResourceConfig:
    """The kwargs of one resource env, checked, with every default filled in (those its family does not take are
    None). Build it with :meth:`of`."""

    kind: str
    # a field like the others (a default of None, the check and the card line): not a mutable default
    model: Any = _setting(None, "an instance of a ``ResourceModel`` subclass (docs/own-interferometer.md §6): its "  # noqa: RUF009
                          "declarations (outcomes, lost outcome, resources, whole multipliers, box or circle, "
                          "multiplier range) and its ``fringe`` are checked when the env is built, its fringe again "
                          "wherever it enters.", _check_model, only=(USER_MODEL,),
                          shown="required")
    budget: int | float = _setting(None, "the resource an episode spends (passes, total evolution time with overheads, "
                             "or shots), a number > 0 (an integer for passes and shots). The episode ends exactly "
                             "when it is spent: a probe asking for more than is left is capped to what is left "
                             "(``info[\"capped\"]``).", _positive, shown=str(USER_DEFAULT_BUDGET))
    resource: str = _setting(None, "what the budget counts: ``\"passes\"`` (MultiPassMZ), ``\"time\"`` (Ramsey's "
                             "default: each shot costs its evolution time ``t`` plus ``overhead``) or ``\"shots\"`` "
                             "(each shot costs 1, whatever its ``t``); one of the model's ``resources``.", None,
                             shown="``resources[0]`` of the model")
    reward: str = _setting("log_spread", "``\"log_spread\"``: ``M = log`` of the posterior's spread (the circular "
                           "variance ``1 - |E e^{i phi}|`` on a circle, the variance on a box), floored at "
                           "``1e-12``; each probe's reward is ``M_before - M_after``.",
                           partial(check_choice, valid=RESOURCE_REWARDS))
    action: str = _setting("absolute", "``\"absolute\"``: ``c = pi a_1``; ``\"relative\"``: ``c = pi / 2 - r "
                           "estimate + pi a_1``, an offset from the fringe's steepest point at the current estimate "
                           "(what a policy of the observation alone can learn; recommended for training).",
                           partial(check_choice, valid=RESOURCE_ACTIONS))
    observation: str = _setting("moments", "``\"moments\"``: the real and imaginary parts of the posterior's "
                                "moments at the ladder; ``\"log\"``: for each, ``log(1 - |moment|) / 27.6`` (its "
                                "log circular variance over ``-log 1e-12``) and the cosine and sine of its phase "
                                "relative to the mean's (``arg E e^{i m phi} - m arg E e^{i phi}``), which do not "
                                "change when the truth and the controls rotate together (recommended for "
                                "training). See Observation Space.", partial(check_choice, valid=RESOURCE_OBSERVATIONS))
    max_passes: int = _setting(1024, "the most passes ``k`` one photon may make (``k`` in ``1..max_passes``).",
                               partial(check_int, low=1, high=2**20), only=MULTI_PASS)
    visibility: float = _setting(1.0, "fringe visibility ``V``, in ``(0, 1]``.",
                                 partial(check_float, low=0.0, high=1.0, low_open=True), only=MULTI_PASS)
    transmission: float = _setting(1.0, "probability that the photon survives one pass, in ``(0, 1]``; a lost photon "
                                   "(outcome 2) spends its passes and carries no information.",
                                   partial(check_float, low=0.0, high=1.0, low_open=True), only=MULTI_PASS)
    omega_range: tuple[float, float] = _setting((0.0, 1.0), "the prior box ``(low, high)`` of the frequency "
                                                "``omega`` (uniform).", _check_range, only=RAMSEY)
    T2: float = _setting(math.inf, "the dephasing time, a number > 0 or ``math.inf`` (no dephasing).", _check_T2,
                         only=RAMSEY, shown="``math.inf``")
    decay: str = _setting("exponential", "the dephasing law ``exp(-(t / T2)^beta)``: ``\"exponential\"`` (beta = 1) "
                          "or ``\"gaussian\"`` (beta = 2).", partial(check_choice, valid=DECAYS), only=RAMSEY)
    t_min: float = _setting(1.0, "the shortest evolution time the action maps to, > 0.", _positive, only=RAMSEY)
    t_max: float = _setting(100.0, "the longest evolution time of one shot, > ``t_min``.", _positive, only=RAMSEY)
    overhead: float = _setting(0.0, "time each shot costs besides its evolution (state preparation, read-out), "
                               ">= 0; with ``resource=\"time\"`` only.", partial(check_float, low=0.0),
                               only=(*RAMSEY, USER_MODEL))
    n_grid: int | None = _setting(None, "points of the exact grid posterior; None: the smallest power of two with "
                                  "at least 8 points per fringe of ``t_max`` (a user model's ``r_max``) over the "
                                  "prior box, at least 1024 (docs/design.md §17); a parameter on a box only.",
                                  partial(check_int, low=16, high=2**22), only=(*RAMSEY, USER_MODEL))
    drift: float = _setting(0.0, "the standard deviation of a Gaussian random walk of the parameter (``phi``, or "
                            "``omega``) **per unit resource**: a probe of resource ``r`` (what the budget is charged "
                            "for it: its passes, its evolution time plus ``overhead``, or 1 per shot) moves it by "
                            "``N(0, drift^2 r)``, after the posterior's update, with the row's own generator; a "
                            "number or shape ``(1,)``, ``>= 0``. On MultiPassMZ's circle it wraps, in Ramsey's box "
                            "it reflects at the edges; ``info[\"true_phase\"]`` and the error are the moved truth's. "
                            "``0`` keeps the truth still, bit for bit as without the kwarg (docs/design.md §18).",
                            _check_drift)
    filter_drift: float | None = _setting(None, "the walk the exact posterior assumes (per unit resource, as "
                                          "``drift``): after each probe it is diffused by ``N(0, filter_drift^2 r)`` "
                                          "(exactly on the circle, ``c_n *= exp(-n^2 s^2 / 2)``; by the walk's "
                                          "cell-to-cell kernel on Ramsey's grid). None: ``drift``, the true walk; "
                                          "``0``: a static filter, which ignores the drift and loses lock; another "
                                          "value models a mismatch. The observation, the reward's ``M_after`` and the "
                                          "estimate are the diffused posterior's.", _check_drift)

    @classmethod
    def settings(cls, kind: str) -> tuple[Any, ...]:
        """The fields (env kwargs) an env of ``kind`` takes, in signature order."""
        check_choice("resource env kind", kind, RESOURCE_KINDS)
        return tuple(f for f in fields(cls) if f.name != "kind" and (f.metadata["only"] is None
                                                                     or kind in f.metadata["only"]))

    @classmethod
    def of(cls, kind: str, *, owner: str | None = None, **kwargs: Any) -> ResourceConfig:
        """The checked config of an env of ``kind`` built with ``kwargs``: ``TypeError`` for an unknown kwarg
        (listing the valid ones), the field's error for a bad value, ``ValueError`` for kwargs that do not fit
        together (``t_min >= t_max``, an ``overhead`` without a time budget, a fractional count, ``n_grid`` for a
        model on a circle)."""
        settings = cls.settings(kind)
        valid = [f.name for f in settings]
        unknown = sorted(set(kwargs) - set(valid))
        if unknown:
            raise TypeError(f"{owner or kind} got unknown kwarg(s) {unknown}; valid kwargs: {valid}")
        values = {}
        for f in settings:
            value = kwargs.get(f.name, f.default)
            check = f.metadata["check"]
            if f.name in kwargs and check is not None and value is not None:
                value = check(f.name, value)
            values[f.name] = value
        model = values["model"] if kind == USER_MODEL else resource_family_spec(kind).build(values)
        if model is None:
            raise TypeError(f"{owner or kind} needs model=, an instance of a ResourceModel subclass")
        default_budget = USER_DEFAULT_BUDGET if kind == USER_MODEL else resource_family_spec(kind).default_budget
        values["resource"] = check_choice("resource", values["resource"] or model.resources[0], model.resources)
        values["budget"] = _check_budget(values["resource"], kwargs.get("budget", default_budget))
        if kind == USER_MODEL and model.circular and values["n_grid"] is not None:
            raise ValueError(f"n_grid applies to a parameter on a box; {type(model).__name__} is circular (its exact "
                             f"posterior is the Fourier series of the passes spent)")
        if kind == "Ramsey" and not values["t_min"] < values["t_max"]:
            raise ValueError(f"t_min must be below t_max, got t_min={values['t_min']}, t_max={values['t_max']}")
        if values.get("overhead") and values["resource"] != "time":
            raise ValueError(f"overhead={values['overhead']} applies to resource='time' only (a shot budget "
                             f"counts shots, whatever they cost in time)")
        others = {f.name: None for f in fields(cls) if f.name != "kind" and f.name not in values}
        return cls(kind=kind, **values, **others)

    @cached_property
    def resource_model(self) -> ResourceModel:
        """The env's model: the user's (``model=``), or the family's built from its physics kwargs
        (:meth:`~interferometer_gym.resource_families.ResourceFamilySpec.build`), once."""
        return self.model if self.kind == USER_MODEL else self.spec.build(self.kwargs())

    @property
    def spec(self) -> ResourceFamilySpec:
        """The family-table record of a shipped family (a user model has none: ``ValueError``)."""
        return resource_family_spec(self.kind)

    @property
    def env_id(self) -> str:
        return USER_RESOURCE_ENV_ID if self.kind == USER_MODEL else self.spec.env_id

    def kwargs(self) -> dict[str, Any]:
        """The env kwargs of this config (every kwarg its family takes)."""
        return {f.name: getattr(self, f.name) for f in self.settings(self.kind)}


def _check_budget(resource: str, value: Any) -> int | float:
    """A count (passes, shots) stays an ``int``, so that a config's ``kwargs()`` build the same env again."""
    if resource in ("passes", "shots"):
        return check_int("budget", value, low=1, high=2**40)
    return check_float("budget", value, low=0.0, low_open=True)


def resource_signature(kind: str, *, vector: bool = False) -> inspect.Signature:
    """The signature of a resource env class of ``kind``: its kwargs, keyword-only, with their defaults."""
    keyword = inspect.Parameter.KEYWORD_ONLY
    params = [inspect.Parameter("num_envs", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=1)] if vector else []
    params += [inspect.Parameter(f.name, keyword, default=f.default) for f in ResourceConfig.settings(kind)]
    if vector:
        from gymnasium.vector import AutoresetMode

        params.append(inspect.Parameter("autoreset_mode", keyword, default=AutoresetMode.NEXT_STEP))
    return inspect.Signature(params)


def resource_arguments_card(kind: str) -> str:
    """The ``## Arguments`` list of a resource env's card, from the config."""
    lines = []
    for f in ResourceConfig.settings(kind):
        shown = f.metadata["shown"] or (f"``{f.default!r}``" if isinstance(f.default, str) else repr(f.default))
        lines.append(textwrap.fill(f"- ``{f.name}`` ({shown.replace(chr(39), chr(34))}): {f.metadata['doc']}", 116,
                                   subsequent_indent="  ", break_on_hyphens=False, break_long_words=False))
    return "\n".join(lines)
