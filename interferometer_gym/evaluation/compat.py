"""Which envs the evaluator runs and which agents act on them: an env id and kwargs resolved once into the
:class:`~interferometer_gym.envs.config.EnvConfig` that the evaluation reads (:func:`resolve_env`), the variant of
an env, the acting modes an agent's ``metadata`` records, and the check that an agent was made for the env it is
evaluated on."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from ..envs.config import ACTING_MODES, EnvConfig, check_agent_fits, env_config_of_id, env_kind
from ..families import FAMILY_SPECS, Family, bare_env_id
from ..files import jsonable
from ..validation import check_mapping

#: The env kwargs the evaluator sets itself, which ``env_kwargs`` may not set.
EVALUATOR_KWARGS = ("n_probes", "render_mode")


def resolve_env(agent: Any, env_id: str | EnvConfig, env_kwargs: dict[str, Any] | None = None
                ) -> tuple[EnvConfig, dict[str, Any]]:
    """``(config, env_kwargs)``: the env ``agent`` is evaluated on, resolved once. ``env_id`` is checked
    (:func:`check_interferometer_env`) and parsed into the config of ``env_kwargs`` completed with the acting modes
    the agent records (:func:`agent_env_kwargs`); that config is what travels (the truth set, the variant, the agent
    check and the rollouts' envs read it). ``env_kwargs`` are those kwargs as given, with the modes: what the results
    record. ``env_kwargs`` may not set :data:`EVALUATOR_KWARGS`. A config already resolved is returned as it is
    (it takes no ``env_kwargs``), with the kwargs that differ from their defaults."""
    if isinstance(env_id, EnvConfig):
        config = _config_of(env_id, env_kwargs)
        return config, config.given()
    env_kwargs = check_mapping("env_kwargs", env_kwargs)
    for reserved in EVALUATOR_KWARGS:
        if reserved in env_kwargs:
            raise ValueError(f"env_kwargs must not set {reserved!r}; the evaluator sets it (use n_probes=)")
    config = _config_of(env_id, env_kwargs)
    modes = _added_modes(agent, env_kwargs, lambda: config.kind)
    return (config.updated(**modes) if modes else config), {**env_kwargs, **modes}


def describe_variant(env: str | EnvConfig, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Build the env once and describe it: ``update``, ``device``, ``phase_range``, ``bound`` (None for a
    model without quantum Fisher information), ``circular`` (circular statistics, docs/design.md §16),
    ``env_kwargs``, ``info`` (what the variant says about
    itself, e.g. which learned model it loaded) and the :data:`ACTING_MODES` (``observation``, ``action``).
    ``env`` is an env id (with ``env_kwargs``, recorded as given) or a resolved :class:`EnvConfig` (recorded by
    the kwargs that differ from their defaults)."""
    config = _config_of(env, env_kwargs)
    return built_variant(config, config.given() if isinstance(env, EnvConfig) else dict(env_kwargs or {}))[0]


def _config_of(env: str | EnvConfig, env_kwargs: dict[str, Any] | None) -> EnvConfig:
    """The config of ``env``: an id checked and resolved with ``env_kwargs``, or a config, which takes none."""
    if isinstance(env, EnvConfig):
        if env_kwargs:
            raise ValueError(f"a resolved EnvConfig takes no env_kwargs (got {sorted(env_kwargs)}); set them with "
                             f"config.updated(...)")
        return env
    check_interferometer_env(env, env_kwargs)
    return env_config_of_id(env, **check_mapping("env_kwargs", env_kwargs))


def built_variant(config: EnvConfig, env_kwargs: dict[str, Any]) -> tuple[dict[str, Any], Family]:
    """:func:`describe_variant` of ``config`` (recording ``env_kwargs``) and the variant's family: the env is
    built once, from the config, and closed."""
    env = gym.make(config.env_id, **config.given()).unwrapped
    try:
        variant = env.variant
        try:
            bound = variant.family.bound
        except NotImplementedError:  # a user model without quantum Fisher information: evaluate() says so
            bound = None
        return {
            "update": variant.update,
            "device": variant.device_name,
            "phase_range": variant.family.phase_range,
            "bound": bound,
            "circular": variant.circular,
            "env_kwargs": jsonable(env_kwargs),
            "info": jsonable(variant.info),
            **{mode: getattr(env.engine, mode) for mode in ACTING_MODES},
        }, variant.family
    finally:
        env.close()


def check_interferometer_env(env_id: str, env_kwargs: dict[str, Any] | None = None) -> None:
    """Raise ``ValueError`` unless ``env_id`` (with or without the ``"interferometer_gym:"`` prefix) is registered
    for an interferometer_gym env (its entry point an ``InterferometerEnv``), the only envs the evaluator can run,
    and ``env_kwargs`` do not make it a resource env (``Interferometer-v1`` with a ``ResourceModel``: that is
    ``evaluate_resource``'s); checked before any env is built. An id that is not registered raises Gymnasium's own
    error naming it."""
    from ..envs.base import InterferometerEnv
    from ..resource_families import ResourceModel

    if isinstance(env_kwargs, Mapping) and isinstance(env_kwargs.get("model"), ResourceModel):  # else checked later
        raise ValueError(f"{env_id!r} with a ResourceModel is a resource env (its probes choose their resource): "
                         f"evaluate it with interferometer_gym.evaluation.evaluate_resource")
    if not isinstance(env_id, str):
        raise TypeError(f"env_id must be a string, got {env_id!r} ({type(env_id).__name__})")
    entry_point = gym.spec(bare_env_id(env_id)).entry_point
    creator = load_env_creator(entry_point) if isinstance(entry_point, str) else entry_point
    if not (isinstance(creator, type) and issubclass(creator, InterferometerEnv)):
        shipped = sorted(spec.env_id for spec in FAMILY_SPECS.values())
        name = getattr(creator, "__name__", repr(creator))
        raise ValueError(f"{env_id!r} makes a {name}, not an interferometer_gym env; the evaluator runs the "
                         f"estimation envs {shipped} and 'Interferometer-v0' (a user model)")


def agent_env_kwargs(agent: Any, env_id: str, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """``env_kwargs`` completed with the acting modes (:data:`ACTING_MODES`) that the agent's ``metadata`` records
    and ``env_kwargs`` does not set, where they differ from the env's defaults: the env kwargs of the env the
    agent acts in (an agent trained on ``gym.make(id, observation="log", action="relative")`` is evaluated on
    that env). A mode that ``env_kwargs`` sets is kept; one that conflicts with the metadata is refused by
    :func:`check_agent_variant`.
    """
    env_kwargs = check_mapping("env_kwargs", env_kwargs)
    return {**env_kwargs, **_added_modes(agent, env_kwargs, lambda: env_kind(env_id))}


def _added_modes(agent: Any, env_kwargs: dict[str, Any], kind: Callable[[], str]) -> dict[str, Any]:
    """The acting modes :func:`agent_env_kwargs` adds: those the metadata records, ``env_kwargs`` leaves unset and
    the defaults of the env kind (``kind()``, asked only when the metadata records a mode) differ from."""
    metadata = getattr(agent, "metadata", None) or {}
    recorded = {mode: metadata[mode] for mode in ACTING_MODES
                if metadata.get(mode) is not None and mode not in env_kwargs}
    if not recorded:
        return {}
    defaults = EnvConfig.defaults(kind())
    return {mode: value for mode, value in recorded.items() if value != defaults[mode]}


def check_agent_variant(agent: Any, env_id: str | EnvConfig, variant: dict[str, Any]) -> None:
    """Raise ``ValueError`` when the agent's ``metadata`` names a different env id, update, device, phase range
    or acting mode (:data:`ACTING_MODES`) than ``variant`` (:func:`describe_variant`) describes: the one check of
    an agent against an env, :func:`~interferometer_gym.envs.config.check_agent_fits`, on the keys that refuse.

    Env ids compare without the ``"interferometer_gym:"`` prefix and without their version (an agent of
    ``FourArm-v0`` acts on ``FourArm-v1``, whose spaces, physics and kwargs are the same; only the filter's
    defaults differ). Keys missing from the metadata (or set to None) are not checked: such an agent claims no
    training variant. A mode missing from ``variant`` (a description without modes) is not checked either.
    ``env_id`` is an id or a resolved :class:`EnvConfig` (its ``env_id``).
    """
    env_id = env_id.env_id if isinstance(env_id, EnvConfig) else env_id
    described = {"env_id": env_id, **{key: variant.get(key) for key in ("update", "device", "phase_range",
                                                                        *ACTING_MODES)}}
    check_agent_fits(getattr(agent, "metadata", None) or {}, described)
