"""Finding agents: saved files by path, shipped pretrained agents by name, simple agents by name (the names are
those of the agent registry, ``baselines.catalog``: an env's kind, :func:`env_tier`, picks its table).

Pretrained agents live in ``baselines/pretrained/`` as ``<agent>-<env id>-<update>-<device>-<phase range>.npz``
plus the ``.json`` metadata written by :meth:`Agent.save` (``scripts/train.py`` produced them; the
commands are in ``docs/agents.md``).
"""

from __future__ import annotations

import importlib
import json
import pickle
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym

import interferometer_gym
from interferometer_gym.envs.config import (
    USER_MODEL,
    EnvConfig,
    agent_mismatches,
    check_agent_fits,
    env_config_of_id,
)
from interferometer_gym.envs.resource_config import ResourceConfig
from interferometer_gym.evaluation import ACTING_MODES, jsonable
from interferometer_gym.evaluation.resource import ACTING_KWARGS, resource_config, task_of
from interferometer_gym.families import ENV_ID_PREFIX, bare_env_id, env_version, unversioned_id
from interferometer_gym.files import atomic_files
from interferometer_gym.loading import FileFormatError, read_json

from .agents import Agent, agent_class, env_metadata, native_env
from .catalog import CALLABLE_PATTERN, PROBE, RESOURCE, AgentEntry, agent_entry, agent_names

__all__ = [
    "PRETRAINED_DIR",
    "SB3_CLASSES",
    "OutsidePolicy",
    "agent_for",
    "agent_label",
    "check_known_modes",
    "env_id_of",
    "env_tier",
    "list_pretrained",
    "load_agent",
    "load_callable",
    "load_sb3",
    "make_agent",
    "mismatch_warning",
    "pretrained_path",
    "resolve_agent",
    "resolve_resource_agent",
    "resolve_variant",
    "save_sb3",
    "sb3_class_of",
    "sb3_training_env",
]

PRETRAINED_DIR = Path(__file__).parent / "pretrained"


def env_tier(env_id: str) -> str:
    """The kind of env ``env_id`` is (with or without the ``"interferometer_gym:"`` prefix): ``catalog.RESOURCE``
    for a resource env (``interferometer_gym.RESOURCE_ENV_IDS``), else ``catalog.PROBE``."""
    return RESOURCE if bare_env_id(env_id) in interferometer_gym.RESOURCE_ENV_IDS else PROBE


def env_id_of(env: Any) -> str:
    """The bare env id of ``env`` (single or vector; through wrappers): a resource env's from its config, another's
    from its Gymnasium spec, or for an env made without Gymnasium its class name (which names no resource env)."""
    inner = getattr(env, "unwrapped", env)
    config = getattr(inner, "config", None)
    if isinstance(config, ResourceConfig):
        return config.env_id
    spec = getattr(inner, "spec", None) or getattr(env, "spec", None)
    return bare_env_id(spec.id) if spec is not None else type(inner).__name__


def agent_for(name: str, env_id: str, tier: str | None = None) -> AgentEntry:
    """The entry of the agent ``name`` that serves ``env_id`` (of the kind ``tier``, by default its id's: an
    ``Interferometer-v1`` env of a user's ``ResourceModel`` is a resource env); ``ValueError`` naming the env and the
    agents that serve it when ``name`` serves the other kind of env or none."""
    try:
        return agent_entry(name, tier or env_tier(env_id))
    except ValueError as err:
        raise ValueError(f"{bare_env_id(env_id)}: {err}") from None


def resolve_variant(env_id: str, **variant: Any) -> dict[str, Any]:
    """``env_id``, ``update``, ``device``, ``phase_range`` with the env's own defaults filled in.

    ``env_id`` is spelled as for ``gymnasium.make``: ``"FourArm-v0"`` or ``"interferometer_gym:FourArm-v0"``;
    the resolved ``env_id`` is the bare one (what agents' metadata records). The id is parsed once, into its config.
    """
    return _variant_of(env_config_of_id(_known_env_id(env_id)), **variant)


def _known_env_id(env_id: Any) -> str:
    """The bare ``env_id`` of an env with shipped agents (the versioned and tracking ids), else ``ValueError``."""
    env_id = bare_env_id(env_id) if isinstance(env_id, str) else env_id
    known = (*interferometer_gym.VERSIONED_ENV_IDS, *interferometer_gym.TRACKING_ENV_IDS)
    if env_id in interferometer_gym.REGISTERED_ENV_IDS and env_id not in known:  # a user's model: nothing shipped
        raise ValueError(f"{env_id} (a user's model) has no shipped agents to check a saved one against; give the env "
                         f"instead, load_agent(path, env=env), or no env id: load_agent(path) for a probe-count agent, "
                         f"baselines.resource_learning.load_resource_policy(path) for a policy trained on a "
                         f"ResourceModel")
    if env_id not in known:
        raise ValueError(f"unknown env id {env_id!r}; valid: {list(known)} "
                         f"(or with the prefix {ENV_ID_PREFIX!r})")
    return env_id


def _variant_of(config: EnvConfig, **variant: Any) -> dict[str, Any]:
    """:func:`resolve_variant` of an env id already resolved into its ``config`` (``variant`` set on it)."""
    unknown = set(variant) - {"update", "device", "phase_range"}
    if unknown:
        raise TypeError(f"unknown variant kwarg(s) {sorted(unknown)}; valid: ['device', 'phase_range', 'update']")
    taken = {key: value for key, value in variant.items() if key in EnvConfig.names(config.kind)}
    config = config.updated(**taken) if taken else config
    resolved = {key: config.description()[key] for key in ("env_id", "update", "device", "phase_range")}
    resolved.update(variant)  # a phase_range given to a family with one range names no shipped file
    if not isinstance(resolved["device"], str):
        raise TypeError(f"pretrained agents are named by a device name, got {resolved['device']!r}")
    return resolved


def pretrained_path(agent: str, env_id: str, **variant: Any) -> Path:
    """Where the shipped ``agent`` for this env variant lives (the file may not exist): the agent trained on this
    version of the id, else on the latest earlier version that has one (the versions of an id share spaces,
    physics and kwargs, so an agent trained on ``FourArm-v0`` acts on ``FourArm-v1``; its metadata names the
    version it was trained on)."""
    return _pretrained_path(agent, resolve_variant(env_id, **variant))


def _pretrained_path(agent: str, resolved: dict[str, Any]) -> Path:
    """:func:`pretrained_path` of a variant already resolved (:func:`resolve_variant`)."""
    name, version = unversioned_id(resolved["env_id"]), env_version(resolved["env_id"])
    paths = [PRETRAINED_DIR / f"{agent}-{name}-v{n}-{resolved['update']}-{resolved['device']}-"
                              f"{resolved['phase_range']}.npz" for n in range(version, -1, -1)]
    return next((path for path in paths if path.is_file()), paths[0])


def list_pretrained() -> list[str]:
    """Stems of the shipped pretrained agents."""
    return sorted(p.stem for p in PRETRAINED_DIR.glob("*.npz"))


def load_agent(name_or_path: str | Path, env_id: str | None = None, env: Any = None, **variant: Any) -> Agent:
    """A saved agent (a path to its ``.npz``) or a shipped pretrained one (``"cem"``/``"ppo"`` + env id + variant).

    ``load_agent("cem", "FourArm-v0")`` (or ``"interferometer_gym:FourArm-v0"``, as for ``gymnasium.make``),
    ``load_agent("cem", "FourArm-v0", update="learned")``,
    ``load_agent("runs/cem/agent.npz", "FourArm-v0")``. With ``env_id`` (and variant kwargs), a
    saved agent made for another env or variant raises ``ValueError``. On a resource env
    (``load_agent("cem", "MultiPassMZ-v0")``) the shipped policy of ``baselines/pretrained/resource/`` trained on
    it (the variant kwarg ``task`` names a protocol task where several are shipped), or a saved one by path; with
    ``env`` a resource env (a user's ``ResourceModel`` included), the one for that env (:func:`_resource_policy`).
    """
    text = str(name_or_path)
    config = getattr(getattr(env, "unwrapped", env), "config", None)
    if env_id is None and not variant and isinstance(config, ResourceConfig):
        return _resource_policy(text, config)
    if env_id is not None and env_tier(env_id) == RESOURCE:
        return _load_resource_agent(text, bare_env_id(env_id), **variant)
    # the id and variant resolved once: the shipped file's name and the agent's check read it
    return _load_probe_agent(text, None if env_id is None else resolve_variant(env_id, **variant), env)


def _load_probe_agent(text: str, resolved: dict[str, Any] | None, env: Any) -> Agent:
    """:func:`load_agent` on a probe-count env whose variant is ``resolved`` (:func:`resolve_variant`; None: no env
    id, no check)."""
    trained, simple = agent_names(trained=True, serves=PROBE), agent_names(trained=False)
    if text in trained:
        if resolved is None:
            raise ValueError(f"load_agent({text!r}) needs an env id, e.g. load_agent({text!r}, 'FourArm-v0')")
        path = _pretrained_path(text, resolved)
        if not path.is_file():
            raise FileNotFoundError(f"no pretrained {text!r} agent for {resolved}; shipped: {list_pretrained()}")
    elif text in simple:
        raise ValueError(f"{text!r} needs no training and has no file; use make_agent({text!r}, env)")
    elif Path(text).suffix or Path(text).parent != Path(".") or Path(text).with_suffix(".npz").exists():
        path = Path(text)  # looks like a path: Agent.load names a missing file
    else:
        raise ValueError(f"unknown agent {text!r}: give a path to a saved agent (.npz), a pretrained agent "
                         f"{trained} with an env id, or see make_agent for {simple}")
    agent = Agent.load(path, env=env)
    if resolved is not None:
        check_agent_fits(agent.metadata, resolved, what=f"agent {path}")
    return agent


def _load_resource_agent(text: str, env_id: str, **variant: Any) -> Any:
    """``load_agent`` on the resource env ``env_id``: the shipped trained agent ``text`` (of the protocol task
    ``task``, where several are shipped) or a saved policy by path."""
    from .resource_learning import load_resource_policy, shipped_resource_policy

    if set(variant) - {"task"}:
        raise TypeError(f"unknown variant kwarg(s) {sorted(set(variant) - {'task'})} for the resource env {env_id}; "
                        "valid: ['task']")
    if text in agent_names(trained=True, serves=RESOURCE):
        return shipped_resource_policy(text, env_id, variant.get("task"))
    if not Path(text).suffix and Path(text).parent == Path("."):  # a name, not a path
        agent_for(text, env_id)  # an unknown name, or one of the other envs: the error names those of env_id
        raise ValueError(f"{text!r} needs no training and has no file; use make_agent({text!r}, env)")
    return load_resource_policy(text, env_id)


def make_agent(name: str, env: Any, seed: int = 0) -> Any:
    """Any registered agent by name for ``env``, from the agents of its kind (:func:`agent_for`): a simple one built
    for it (random, zero, fisher_greedy, bayes_risk, info_gain, ...; on a resource env random, higgins_berry,
    sigma_inverse, pgh, exp_sparse, bayes_risk: the entry's ``build``, else ``cls(env, seed=seed)``) or the
    shipped trained one of the env's variant (on a resource env, of its task)."""
    env_id = env_id_of(env)
    resource = isinstance(getattr(getattr(env, "unwrapped", env), "config", None), ResourceConfig)
    entry = agent_for(name, env_id, RESOURCE if resource else None)
    if entry.trained and entry.serves == RESOURCE:
        return _shipped_policy_for(name, env)
    if entry.trained:  # the variant of the env's own config: its id is not parsed again
        return _load_probe_agent(name, _variant_of(native_env(env).config), env)
    cls = agent_class(name, entry.serves)
    return entry.build(cls, env, seed) if entry.build is not None else cls(env, seed=seed)


def _resource_policy(text: str, config: ResourceConfig) -> Any:
    """The trained resource policy ``text`` names for an env of ``config``: the shipped one of its protocol task,
    else the one of its env id (a policy acts at any budget through its observation), or a saved one by path (on a
    user's ``ResourceModel``, only a saved one, trained on a model of that class)."""
    from .resource_learning import check_shipped_for, load_resource_policy

    if text in agent_names(trained=True, serves=RESOURCE):
        check_shipped_for(config, text)
    elif config.kind == USER_MODEL:
        policy = load_resource_policy(text, config.env_id)
        trained_on, model = policy.metadata.get("env_kwargs", {}).get("model"), type(config.model).__name__
        if trained_on != model:
            raise ValueError(f"{text} was trained on the model {trained_on!r}, this env's model is {model!r}")
        return policy
    try:
        return load_agent(text, config.env_id, task=task_of(config))
    except FileNotFoundError:
        if text not in agent_names(trained=True, serves=RESOURCE):
            raise
        return load_agent(text, config.env_id)


def _acting_modes(policy: Any) -> dict[str, Any]:
    """The acting modes (``action``, ``observation``, ``reward``) a resource policy was trained in."""
    return {key: value for key, value in policy.metadata.get("env_kwargs", {}).items() if key in ACTING_KWARGS}


def _shipped_policy_for(name: str, env: Any) -> Any:
    """The shipped resource policy ``name`` for ``env`` (:func:`_resource_policy`); ``ValueError`` when ``env`` acts
    in other modes than the policy was trained in."""
    config = env.unwrapped.config
    policy = _resource_policy(name, config)
    trained_in = _acting_modes(policy)
    differ = {key: getattr(config, key) for key, value in trained_in.items() if getattr(config, key) != value}
    if differ:
        raise ValueError(f"the shipped {name!r} of {config.env_id} acts with {trained_in}, this env has {differ}: "
                         f"make the env with {trained_in}")
    space = getattr(env, "single_observation_space", env.observation_space)
    if space.shape[-1] != policy.metadata["obs_dim"]:
        raise ValueError(f"the shipped {name!r} of {config.env_id} reads {policy.metadata['obs_dim']} observation "
                         f"entries, this env has {space.shape[-1]} (its max_passes, t_min or t_max set the ladder): "
                         f"it was trained with {policy.metadata['env_kwargs']}")
    return policy


def resolve_resource_agent(name_or_path: str | Path, env_id: str, env_kwargs: dict[str, Any] | None = None
                           ) -> tuple[Callable[[Any, int], Any], dict[str, Any], dict[str, Any]]:
    """What a command line names on a resource env, for ``evaluate_resource``: ``(factory, metadata, env_kwargs)``.

    ``factory(env, seed)`` builds a simple agent (:func:`make_agent`; ``-`` and ``_`` alike) on each batch's
    vector env (the belief-aware agents read that env's posterior), or returns the trained policy: shipped (of the
    env's protocol task, else of its env id) or saved (a path to its ``.npz``). ``metadata`` is the trained
    policy's, ``{"agent": name}`` for a simple agent, with what a class that has ``built_from(config)`` says it is
    built from on the env (the static schedule: its shipped schedule), so that a result made from other shipped
    parameters is stale; ``env_kwargs`` are those given with the acting modes the policy was trained in filled in
    (another mode given is refused: it would score the policy wrongly).
    """
    env_kwargs, text = dict(env_kwargs or {}), str(name_or_path)
    name = text.replace("-", "_")
    if name in agent_names() and not agent_for(name, env_id).trained:
        built_from = getattr(agent_class(name, RESOURCE), "built_from", None)
        metadata = {"agent": name, **(built_from(resource_config(env_id, env_kwargs)) if built_from else {})}
        return (lambda env, seed: make_agent(name, env, seed)), metadata, env_kwargs
    if text.endswith(".zip") or CALLABLE_PATTERN.fullmatch(text):
        raise ValueError(f"{bare_env_id(env_id)} is a resource env: give a registered agent "
                         f"({agent_names(serves=RESOURCE)}) or a saved resource policy (.npz); SB3 models and "
                         "module:callable agents are evaluated on the probe-count envs only")
    policy = _resource_policy(name if name in agent_names() else text, resource_config(env_id, env_kwargs))
    trained_in = _acting_modes(policy)
    clash = {key: env_kwargs[key] for key in trained_in if key in env_kwargs and env_kwargs[key] != trained_in[key]}
    if clash:
        raise ValueError(f"{text} acts with {trained_in}; --env-kwargs sets {clash}, which would score it wrongly")
    return (lambda env, seed: policy), policy.metadata, {**env_kwargs, **trained_in}


#: stable-baselines3 algorithms whose saved models :func:`load_sb3` loads (DDPG models load as TD3).
SB3_CLASSES = ("A2C", "PPO", "SAC", "TD3")


class OutsidePolicy:
    """An agent from outside the project (an SB3 model, a user object) with the evaluator's interface.

    ``predict`` is the wrapped policy's, called with ``deterministic`` fixed at construction
    (``False``: sampled actions, whatever the caller asks; the evaluator asks for deterministic ones);
    ``metadata`` is what is known of its training env (empty when nothing is), so the evaluator and
    :func:`mismatch_warning` check it like a project agent's.
    """

    def __init__(self, policy: Any, metadata: dict[str, Any] | None = None, deterministic: bool = True):
        if not callable(getattr(policy, "predict", None)):
            raise TypeError(f"an agent needs a predict(obs, state, episode_start, deterministic) method; "
                            f"{type(policy).__name__} has none")
        self.policy = policy
        self.metadata = dict(metadata or {})
        self.deterministic = bool(deterministic)

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        return self.policy.predict(obs, state=state, episode_start=episode_start, deterministic=self.deterministic)


def sb3_class_of(path: str | Path) -> str:
    """The SB3 algorithm (:data:`SB3_CLASSES`) that saved the model ``path``, from the hyperparameters in its data."""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is not a stable-baselines3 model (.zip with a 'data' entry): {err}") from None
    # keys that only one algorithm saves
    for key, algorithm in (("clip_range", "PPO"), ("target_entropy", "SAC"), ("policy_delay", "TD3"),
                           ("normalize_advantage", "A2C")):
        if key in data:
            return algorithm
    raise ValueError(f"cannot tell which SB3 algorithm saved {path}; name it (sb3_class, --sb3-class: "
                     f"one of {list(SB3_CLASSES)})")


def sb3_training_env(vec_env: Any) -> Any:
    """The interferometer env under an SB3 ``VecEnv`` (through ``VecMonitor``, ``VecNormalize``, ... and the bridge
    ``GymnasiumVecEnv``, or the first env of a ``DummyVecEnv``), for :func:`~baselines.agents.env_metadata`."""
    while hasattr(vec_env, "venv"):  # SB3's VecEnvWrapper
        vec_env = vec_env.venv
    inner = getattr(vec_env, "envs", None)
    if isinstance(inner, list) and inner:  # DummyVecEnv: every env is the same variant
        return inner[0]
    return vec_env if inner is None else inner  # the bridge holds the Gymnasium vector env


def _vec_normalize_path(path: Path) -> Path:
    """Where :func:`save_sb3` keeps a model's ``VecNormalize`` statistics: ``model.vecnormalize.pkl``."""
    return path.with_suffix(".vecnormalize.pkl")


def save_sb3(model: Any, path: str | Path, env: Any = None, overwrite: bool = False, **extra: Any) -> Path:
    """Save the SB3 ``model`` as ``path`` (``.zip``) with the metadata of the env it was trained on beside it
    (``.json``, :func:`~baselines.agents.env_metadata`: env id, variant, modes, ``n_probes``; ``extra`` entries
    added), and its ``VecNormalize`` statistics when it trains through one (``.vecnormalize.pkl``); all land or
    none does, and none replaces a file without ``overwrite``. Returns the ``.zip`` path.

    ``env``: the env the model was trained on (a ``gym.make`` or ``gym.make_vec`` env); None: the model's own,
    found under SB3's wrappers (:func:`sb3_training_env`). ``scripts/evaluate.py --agent path`` (and
    :func:`resolve_agent`) then checks the env it is evaluated on and runs the episodes in the model's modes.
    """
    path = Path(path).with_suffix(".zip")
    env = sb3_training_env(model.get_env()) if env is None else env
    if env is None:
        raise ValueError("the model has no env (loaded without one?): pass the env it was trained on, env=")
    metadata = json.dumps(jsonable(env_metadata(env, sb3_class=type(model).__name__, **extra)), indent=2,
                          sort_keys=True) + "\n"
    normalize = model.get_vec_normalize_env()
    paths = [path, *([_vec_normalize_path(path)] if normalize is not None else []), path.with_suffix(".json")]
    with atomic_files(paths, overwrite, ["wb"] * (len(paths) - 1) + ["w"], create_parent=True) as files:
        model.save(files[0])
        if normalize is not None:
            pickle.dump(normalize, files[1])  # SB3's own format (VecNormalize.save), without its env
        files[-1].write(metadata)
    return path


class _NormalizedObservations:
    """An SB3 model acting on observations normalised by the ``VecNormalize`` statistics it was trained with."""

    def __init__(self, model: Any, normalize: Any):
        self.model, self.normalize = model, normalize

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True):
        return self.model.predict(self.normalize.normalize_obs(obs), state=state, episode_start=episode_start,
                                  deterministic=deterministic)


def load_sb3(path: str | Path, sb3_class: str | None = None, deterministic: bool = True) -> OutsidePolicy:
    """An SB3 model saved as ``path`` (``.zip``), loaded by its algorithm ``sb3_class`` (detected when None).

    The metadata is the JSON file beside it with the same stem (``model.json`` for ``model.zip``, as
    :func:`save_sb3` and ``scripts/train.py`` write it), or empty; ``VecNormalize`` statistics saved by
    :func:`save_sb3` (``model.vecnormalize.pkl``) normalise the observations the model acts on.
    A file SB3 cannot read raises ``ValueError`` naming it.
    """
    import stable_baselines3

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no SB3 model at {path}")
    sb3_class = sb3_class or sb3_class_of(path)
    if sb3_class not in SB3_CLASSES:
        raise ValueError(f"unknown SB3 class {sb3_class!r}; valid: {list(SB3_CLASSES)}")
    try:
        model = getattr(stable_baselines3, sb3_class).load(path, device="cpu")
    except Exception as err:  # SB3 and torch raise many kinds on a damaged file; none names it
        raise ValueError(f"cannot load {path} as an SB3 {sb3_class} model ({type(err).__name__}: {err})") from None
    sidecar = path.with_suffix(".json")
    metadata = read_json(sidecar, "agent metadata") if sidecar.is_file() else {}
    if not isinstance(metadata, dict):
        raise FileFormatError(f"{sidecar}: agent metadata must be a JSON object, got {type(metadata).__name__}")
    policy: Any = model
    if _vec_normalize_path(path).is_file():
        with open(_vec_normalize_path(path), "rb") as file:
            # the user's own file, read as SB3's VecNormalize.load reads it
            policy = _NormalizedObservations(model, pickle.load(file))
        metadata = {**metadata, "vec_normalize": _vec_normalize_path(path).name}
    return OutsidePolicy(policy, {"sb3_class": sb3_class, **metadata}, deterministic=deterministic)


def check_known_modes(agent: OutsidePolicy, where: str, env_kwargs: dict[str, Any]) -> None:
    """``ValueError`` when neither an SB3 model's metadata nor ``env_kwargs`` say which acting modes
    (observation, action) it acts in: the env's defaults would score it in modes it never saw, without a word
    (the observation has the same length in every mode)."""
    unknown = [mode for mode in ACTING_MODES if agent.metadata.get(mode) is None and mode not in env_kwargs]
    if unknown:
        sidecar = Path(where).with_suffix(".json")
        raise ValueError(f"{where}: nothing says which {' and '.join(unknown)} mode the model acts in ({sidecar} "
                         f"is missing), and the env's defaults would score it wrongly without a word; save the model "
                         f"with baselines.save_sb3(model, {where!r}) (it writes {sidecar.name} beside it), or give "
                         f"its modes, e.g. --env-kwargs '{{\"observation\": \"log\", \"action\": \"relative\"}}'")


def load_callable(spec: str, deterministic: bool = True) -> OutsidePolicy:
    """The agent that ``module:callable`` returns when called with no arguments (an object with ``predict``)."""
    if not CALLABLE_PATTERN.fullmatch(spec):
        raise ValueError(f"expected module:callable, got {spec!r}")
    module_name, attribute = spec.split(":")
    try:
        factory = getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"cannot load agent {spec!r}: {err}") from None
    policy = factory()
    if not callable(getattr(policy, "predict", None)):
        # a bad command-line agent: ValueError, which the scripts report in one line
        raise ValueError(f"agent {spec!r} returned a {type(policy).__name__}, which has no predict method")
    return OutsidePolicy(policy, getattr(policy, "metadata", None), deterministic=deterministic)


def agent_label(name_or_path: str | Path) -> str:
    """The name a results entry gets by default: an agent's name, or for a file its run folder's name.

    A file in the current folder or among the shipped agents is named by its stem; ``module:callable`` by
    the callable.
    """
    text = str(name_or_path)
    if CALLABLE_PATTERN.fullmatch(text):
        return text.split(":")[1]
    path = Path(text)
    if not path.suffix and not path.with_suffix(".npz").exists():
        return text
    folder = path.resolve().parent
    return path.stem if folder in (Path.cwd(), PRETRAINED_DIR.resolve()) else folder.name


def mismatch_warning(metadata: dict[str, Any], env_id: str, env_kwargs: dict[str, Any],
                     n_probes: int | None = None) -> str | None:
    """What differs between the env an agent's ``metadata`` records and the env it is evaluated on, or None.

    Compared: the variant (env id and its version, update, device, phase range), ``n_probes`` and the acting
    modes (observation, action; the reward is not compared); ``env_kwargs`` are the evaluated env's kwargs (the
    env's defaults fill the rest, and the acting modes the metadata records, which the evaluator runs the episodes in:
    ``interferometer_gym.evaluation.agent_env_kwargs``). Keys the metadata lacks are not compared.
    """
    return _config_mismatch(metadata, env_config_of_id(env_id, **env_kwargs), env_kwargs, n_probes)


def _config_mismatch(metadata: dict[str, Any], config: EnvConfig, env_kwargs: dict[str, Any],
                     n_probes: int | None) -> str | None:
    """:func:`mismatch_warning` of an env already resolved into its ``config`` (made with ``env_kwargs``)."""
    # the evaluator runs the episodes in the acting modes the metadata records, unless env_kwargs set them
    acting = {mode: metadata[mode] for mode in ACTING_MODES
              if metadata.get(mode) is not None and mode not in env_kwargs}
    evaluated = (config.updated(**acting) if acting else config).description()
    if n_probes is not None:
        evaluated["n_probes"] = n_probes
    refused, warned = agent_mismatches(metadata, evaluated)
    if not refused and not warned:
        return None
    return "the agent was made for another env: " + "; ".join(refused + warned)


def resolve_agent(name_or_path: str | Path, env_id: str, variant: dict[str, Any] | None = None,
                  env_kwargs: dict[str, Any] | None = None, seed: int = 0, *, sb3_class: str | None = None,
                  n_probes: int | None = None, deterministic: bool = True) -> Any:
    """The agent a command line names: a simple agent made for the env, a shipped or saved trained one, or
    an outside one.

    ``name_or_path`` is a simple agent (``random``, ``zero``, ``fisher-greedy``; ``-`` and ``_`` alike), built
    by :func:`make_agent` on ``gym.make(env_id, **variant, **env_kwargs)`` with ``seed``; an SB3 model
    (a ``.zip``, :func:`load_sb3` with ``sb3_class`` and ``deterministic``; refused when neither its metadata nor
    ``env_kwargs`` say which modes it acts in, :func:`check_known_modes`); ``module:callable``
    (:func:`load_callable`); otherwise a pretrained name or a path, loaded by :func:`load_agent` for
    ``env_id`` and the ``variant`` kwargs (``update``, ``device``, ``phase_range``) it must have been
    trained for. A trained or outside agent whose metadata names another ``n_probes``, variant or mode
    than the evaluated env gets a ``UserWarning`` (:func:`mismatch_warning`).
    """
    variant, env_kwargs = dict(variant or {}), dict(env_kwargs or {})
    text = str(name_or_path)
    if env_tier(env_id) == RESOURCE:
        raise ValueError(f"{bare_env_id(env_id)} is a resource env, whose agents are built on the evaluator's own "
                         "vector env: use resolve_resource_agent")
    simple = text.replace("-", "_")
    if simple in agent_names() and not agent_for(simple, env_id).trained:  # the error names the env's agents
        return make_agent(simple, gym.make(env_id, **{**variant, **env_kwargs}), seed=seed)
    trained = not text.endswith(".zip") and not CALLABLE_PATTERN.fullmatch(text)
    # The id resolved once; the agent is the variant's (a shipped file is named by it), the env it is evaluated on
    # may differ (env_kwargs: e.g. another device), which the warning compares.
    base = env_config_of_id(_known_env_id(env_id) if trained else env_id)
    evaluated = {**variant, **env_kwargs}  # an env kwarg may repeat a variant kwarg (the last one counts)
    config = base.updated(**evaluated) if evaluated else base
    if text.endswith(".zip"):
        agent: Any = load_sb3(text, sb3_class, deterministic=deterministic)
        check_known_modes(agent, text, env_kwargs)
    elif not trained:
        agent = load_callable(text, deterministic=deterministic)
    else:
        agent = _load_probe_agent(text, _variant_of(base, **variant), None)
    message = _config_mismatch(getattr(agent, "metadata", None) or {}, config, evaluated, n_probes)
    if message:
        warnings.warn(f"{text}: {message}", UserWarning, stacklevel=2)
    return agent
