"""The agent interface shared by every baseline, and the simple agents (random, zero control).

Every agent answers ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``
as a stable-baselines3 policy does, for one observation ``(obs_dim,)`` or a batch ``(n, obs_dim)``,
so SB3's ``evaluate_policy`` and ``interferometer_gym.evaluation`` take any of them. Every agent
carries ``metadata`` (the env it was made for, seed, training budget, package version) and is
saved by one mechanism, :meth:`Agent.save`: an ``.npz`` file of its arrays next to a ``.json`` file
of its metadata. :func:`baselines.load_agent` reads them back.
"""

from __future__ import annotations

import importlib
import json
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

import interferometer_gym
from interferometer_gym.envs.config import EnvConfig, check_agent_fits, env_kind
from interferometer_gym.evaluation import ACTING_MODES, jsonable
from interferometer_gym.families import Family
from interferometer_gym.files import atomic_files
from interferometer_gym.loading import FileFormatError, open_npz, read_json
from interferometer_gym.validation import check_positive_int, check_seed
from interferometer_gym.variant import Variant

from .catalog import PROBE, agent_entry

__all__ = [
    "MODE_KEYS",
    "Agent",
    "RandomAgent",
    "ZeroAgent",
    "agent_class",
    "check_public_inputs",
    "controls_from_actions",
    "env_metadata",
    "metadata_path",
    "native_env",
    "observation_dim",
    "restore_rng",
    "rng_state_array",
    "variant_kwargs",
]

#: Metadata keys that say which env variant an agent was made for; loading checks them.
VARIANT_KEYS = ("env_id", "update", "device", "phase_range")
#: Metadata keys of the env's modes an agent acted in (env kwargs of the same names): the evaluator refuses
#: another observation or action mode (``interferometer_gym.evaluation.ACTING_MODES``); the reward mode (the one
#: it was trained with) is recorded but not compared (the evaluation reads the Qloss).
MODE_KEYS = (*ACTING_MODES, "reward")


#: Network inputs and action maps of the policy networks before they acted on the env's own modes alone:
#: metadata key -> the one value that meant "the env's observation / action as it is" (older saved agents
#: record it; any other value names a retired private input).
RETIRED_INPUTS = {"features": "raw", "action_map": "absolute"}


def check_public_inputs(metadata: dict[str, Any]) -> None:
    """``ValueError`` for an agent saved by an earlier version whose network read retired private inputs
    (:data:`RETIRED_INPUTS`) instead of the env's ``observation=`` and ``action=`` modes."""
    retired = {key: metadata[key] for key, public in RETIRED_INPUTS.items() if metadata.get(key, public) != public}
    if retired:
        raise ValueError(f"this agent was trained on retired private inputs {retired}; the policy networks now act "
                         f"on the env's own modes: retrain it with env kwargs (e.g. observation='log_clock', "
                         f"action='relative')")


def native_env(env: Any) -> Any:
    """The interferometer env (single or native vector) under any wrappers; ``TypeError`` otherwise."""
    inner = getattr(env, "unwrapped", env)
    if not hasattr(inner, "variant") or not isinstance(inner.variant, Variant):
        raise TypeError(f"expected an interferometer_gym env (MZ-v0 or FourArm-v0), got {env!r}")
    return inner


def env_metadata(env: Any, **extra: Any) -> dict[str, Any]:
    """Metadata naming the env variant of ``env``: env id, update, device, phase range, spaces, the env's
    ``observation``, ``action`` and ``reward`` modes (the ones the agent must be evaluated with), and
    ``env_kwargs``: the env's config kwargs that differ from their defaults (:meth:`EnvConfig.to_dict`).

    ``extra`` entries (seed, budget, ...) are added. The phase range is recorded for every family
    (FourArm has only ``"half"``), so the identity check
    (:func:`~interferometer_gym.envs.config.check_agent_fits`) is uniform.
    """
    inner = native_env(env)
    variant = inner.variant
    spec = getattr(inner, "spec", None) or getattr(env, "spec", None)
    if spec is None:
        raise TypeError(f"{env!r} has no spec; make it with gymnasium.make or gymnasium.make_vec")
    meta = {
        "env_id": spec.id,
        "family": variant.family.name,
        "update": variant.update,
        "device": variant.device_name,
        "phase_range": variant.family.phase_range,
        "n_particles": variant.n_particles,
        "n_probes": inner.n_probes,
        **{mode: getattr(inner.engine, mode) for mode in MODE_KEYS},
        "env_kwargs": inner.config.to_dict()["env_kwargs"],
        "package_version": interferometer_gym.__version__,
    }
    meta.update(extra)
    return meta


def variant_kwargs(metadata: dict[str, Any]) -> dict[str, Any]:
    """The env kwargs that rebuild the variant named in ``metadata`` (update, device, phase range)."""
    taken = EnvConfig.names(env_kind(metadata["env_id"]))  # a single-range family has no phase_range kwarg
    return {key: metadata[key] for key in ("update", "device", "phase_range") if key in taken}


def observation_dim(env: Any) -> int:
    """Length of one observation of ``env`` (single or vector env; an interferometer env of either kind)."""
    inner = getattr(env, "unwrapped", env)
    space = getattr(inner, "single_observation_space", inner.observation_space)
    return int(space.shape[0])


def controls_from_actions(family: Family, actions: np.ndarray) -> np.ndarray:
    """The env's affine map of actions in ``[-1, 1]^k`` onto the family's control range."""
    return family.control_low + (np.asarray(actions) + 1.0) * 0.5 * (family.control_high - family.control_low)


def rng_state_array(rng: np.random.Generator) -> np.ndarray:
    """A generator's state as a 0-d string array, for saving with an agent's arrays."""
    return np.array(json.dumps(rng.bit_generator.state))


def restore_rng(rng: np.random.Generator, state: np.ndarray) -> None:
    """Set ``rng`` to a state saved by :func:`rng_state_array`."""
    rng.bit_generator.state = json.loads(str(state))


def metadata_path(path: str | Path) -> Path:
    """The metadata file that belongs to the array file ``path`` (``agent.npz`` -> ``agent.json``)."""
    return Path(path).with_suffix(".json")


def agent_class(name: str, serves: str = PROBE) -> type:
    """The class of the registered agent ``name`` of the envs ``serves`` names (``baselines.catalog``), its module
    imported on first use: an :class:`Agent` subclass on the probe-count envs (saved and loaded by one mechanism);
    on the resource envs, any class with ``name`` and ``predict``."""
    entry = agent_entry(name, serves)
    cls = getattr(importlib.import_module(entry.module), entry.class_name)
    base = Agent if serves == PROBE else object
    if not (isinstance(cls, type) and issubclass(cls, base) and cls.__dict__.get("name") == name):
        kind = "an Agent subclass" if serves == PROBE else "a class"
        raise RuntimeError(f"agent {name!r} is registered as {entry.target}, which is not {kind} "
                           f"with name = {name!r}")
    return cls


class Agent(ABC):
    """Abstract base class: the SB3-style ``predict``, metadata, and saving/loading.

    Subclasses set ``name`` (the name of their entry in ``baselines.catalog.AGENTS``, which saving records and
    loading looks up) and implement the abstract methods :meth:`act` on a batch, :meth:`arrays` (what to save)
    and :meth:`from_arrays` (how to rebuild from it).
    """

    name: ClassVar[str]
    #: Saved arrays that may hold infinities (e.g. unbounded observation bounds); NaN is never allowed.
    may_be_infinite: ClassVar[tuple[str, ...]] = ()

    def __init__(self, obs_dim: int | None, action_dim: int, metadata: dict[str, Any]):
        self.obs_dim = None if obs_dim is None else int(obs_dim)  # None: any observation length (random feedback)
        self.action_dim = int(action_dim)
        self.metadata = {"agent": self.name, "obs_dim": self.obs_dim, "action_dim": self.action_dim,
                         "package_version": interferometer_gym.__version__, **metadata}

    # -- acting -----------------------------------------------------------------------------------
    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions in ``[-1, 1]^k`` (float32) for one observation or a batch; ``state`` is passed through."""
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        if batch.ndim != 2 or (self.obs_dim is not None and batch.shape[1] != self.obs_dim):
            raise ValueError(
                f"{type(self).__name__} expects observations of shape ({self.obs_dim},) or (n, {self.obs_dim}), "
                f"got {obs.shape}"
            )
        actions = np.asarray(self.act(batch, deterministic), dtype=np.float32)
        return (actions[0] if single else actions), state

    @abstractmethod
    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        """Actions ``(n, k)`` in ``[-1, 1]`` for observations ``(n, obs_dim)``."""

    # -- saving -----------------------------------------------------------------------------------
    @abstractmethod
    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays that, with the metadata, rebuild this agent."""

    @classmethod
    @abstractmethod
    def from_arrays(cls, metadata: dict[str, Any], arrays: dict[str, np.ndarray], env: Any = None) -> Agent:
        """Rebuild an agent from saved arrays and metadata (``env`` for agents that need the env's model)."""

    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write ``path`` (``.npz``, arrays) and its ``.json`` metadata file; returns the ``.npz`` path.

        Both files are checked before anything is written (neither may exist unless ``overwrite``) and
        committed together (``interferometer_gym.files.atomic_files``): both land or neither does; a save
        that fails leaves the previous pair (or no pair) in place and no temporary file. The ``.json`` is
        moved into place after the ``.npz``.
        """
        path = Path(path).with_suffix(".npz")
        meta_path = metadata_path(path)
        metadata = json.dumps(jsonable(self.metadata), indent=2, sort_keys=True) + "\n"
        arrays = self.arrays()
        with atomic_files([path, meta_path], overwrite, ["wb", "w"], create_parent=True) as (npz, meta):
            np.savez(npz, **arrays)
            meta.write(metadata)
        return path

    @staticmethod
    def load(path: str | Path, env: Any = None) -> Agent:
        """Read an agent saved by :meth:`save`; ``FileNotFoundError`` or ``ValueError`` name what is wrong.

        Both files are checked on load (``interferometer_gym.loading``): the metadata must be a JSON
        object naming a known agent, the arrays must be plain numbers or strings with no NaN (and no
        infinity outside :attr:`may_be_infinite`), and the agent rebuilt from them must save arrays of
        the same names and shapes (so the shapes fit the metadata). File problems raise
        :class:`~interferometer_gym.loading.FileFormatError` (a ``ValueError``) naming the file.
        """
        path = Path(path)
        if path.suffix == ".zip":
            raise ValueError(f"{path} is a .zip, which is how stable-baselines3 saves a model; this loads the "
                             f"project's agents (a .npz file with a .json beside it): load an SB3 model with "
                             f"baselines.registry.load_sb3({str(path)!r})")
        if path.suffix != ".npz":
            path = path.with_suffix(".npz")
        meta_path = metadata_path(path)
        for p in (path, meta_path):
            if not p.is_file():
                raise FileNotFoundError(f"agent file {p} does not exist (an agent is a .npz file and a .json file)")
        metadata = read_json(meta_path, "agent metadata")
        if not isinstance(metadata, dict):
            raise FileFormatError(f"{meta_path}: agent metadata must be a JSON object, got {type(metadata).__name__}")
        name = metadata.get("agent")
        try:
            cls = agent_class(name if isinstance(name, str) else repr(name))
        except ValueError as err:
            raise FileFormatError(f"{meta_path} names an {err}") from None
        if env is not None:
            check_agent_fits(metadata, env_metadata(env), what=f"agent {path}")
        arrays = _read_agent_arrays(path, cls.may_be_infinite)
        try:
            agent = cls.from_arrays(metadata, arrays, env=env)
            rebuilt = {key: np.shape(value) for key, value in agent.arrays().items()}
        except (ValueError, TypeError, KeyError, IndexError, RuntimeError, gym.error.Error) as err:
            raise FileFormatError(f"{path}: the arrays do not fit the metadata in {meta_path.name} "
                                  f"({type(err).__name__}: {err})") from None
        saved = {key: value.shape for key, value in arrays.items()}
        if rebuilt != saved:
            raise FileFormatError(f"{path}: the arrays do not fit the metadata in {meta_path.name}: the file holds "
                                  f"{saved}, a {name} agent of this metadata saves {rebuilt}")
        return agent

    def __repr__(self) -> str:
        where = "/".join(str(self.metadata.get(k)) for k in VARIANT_KEYS if self.metadata.get(k) is not None)
        return f"{type(self).__name__}({where or 'any env'})"


def _read_agent_arrays(path: Path, may_be_infinite: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Every array of an agent's ``.npz`` file, read with the checks of ``interferometer_gym.loading``."""
    with open_npz(path, "agent") as archive:
        arrays = {key: archive.read(key, finite=key not in may_be_infinite) for key in archive.keys}
        for key in may_be_infinite:
            if key in arrays and arrays[key].dtype.kind == "f" and np.any(np.isnan(arrays[key])):
                raise archive.error(f"{key} contains NaN")
    return arrays


def _action_space_dims(action_space: gym.spaces.Space) -> int:
    if not (isinstance(action_space, gym.spaces.Box) and action_space.shape and len(action_space.shape) == 1
            and np.all(action_space.low == -1.0) and np.all(action_space.high == 1.0)):
        raise TypeError(f"expected the action space Box(-1, 1, (k,)), got {action_space!r}")
    return action_space.shape[0]


class RandomAgent(Agent):
    """Random feedback: actions uniform in ``[-1, 1]^k`` (controls uniform in the control range).

    Draws from its own generator seeded by ``seed``; ``deterministic`` is ignored (the policy is the
    randomness). Saving records the generator state, so a loaded agent continues the same stream.
    Not tied to an env: any env with this action space, in any observation mode (the observations are not read;
    pass ``obs_dim`` to check their length).
    """

    name = "random"

    def __init__(self, action_space: gym.spaces.Space, seed: int | None = None, obs_dim: int | None = None,
                 metadata: dict[str, Any] | None = None):
        k = _action_space_dims(action_space)
        obs_dim = None if obs_dim is None else check_positive_int("obs_dim", obs_dim)
        seed = check_seed("seed", seed)
        super().__init__(obs_dim, k, {"seed": seed, "budget": 0, **(metadata or {})})
        self.rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=(obs.shape[0], self.action_dim))

    def arrays(self) -> dict[str, np.ndarray]:
        return {"rng_state": rng_state_array(self.rng)}

    @classmethod
    def from_arrays(cls, metadata: dict[str, Any], arrays: dict[str, np.ndarray], env: Any = None) -> RandomAgent:
        k = int(metadata["action_dim"])
        agent = cls(gym.spaces.Box(-1.0, 1.0, (k,), dtype=np.float32), metadata.get("seed"),
                    obs_dim=metadata.get("obs_dim"), metadata=metadata)
        restore_rng(agent.rng, arrays["rng_state"])
        return agent


class ZeroAgent(Agent):
    """Zero control: always the action that maps to ``c = 0`` (FourArm: action +1, MZ: action 0).

    Without feedback MZ-v0 on ``[0, 2 pi)`` cannot tell ``phi`` from ``2 pi - phi``; on ``[0, pi]``
    (``phase_range="half"``) ``c = 0`` is fine.
    """

    name = "zero"

    def __init__(self, env: Any = None, *, action: np.ndarray | None = None, metadata: dict[str, Any] | None = None):
        if env is not None:
            inner = native_env(env)
            fam = inner.variant.family
            # invert c = low + (a + 1) / 2 (high - low) (controls_from_actions) at c = 0
            action = 2.0 * (0.0 - fam.control_low) / (fam.control_high - fam.control_low) - 1.0
            metadata = {**env_metadata(env), "seed": None, "budget": 0, **(metadata or {})}
            obs_dim = observation_dim(env)
        elif action is None or metadata is None:
            raise TypeError("ZeroAgent needs an env (or, when loading, the saved action and metadata)")
        else:
            obs_dim = int(metadata["obs_dim"])
        self.action = np.asarray(action, dtype=np.float64).reshape(-1)
        if np.any(np.abs(self.action) > 1.0):
            raise ValueError(f"c = 0 lies outside the control range (action {self.action})")
        super().__init__(obs_dim, self.action.size, metadata)

    def act(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        return np.broadcast_to(self.action, (obs.shape[0], self.action_dim)).copy()

    def arrays(self) -> dict[str, np.ndarray]:
        return {"action": self.action}

    @classmethod
    def from_arrays(cls, metadata: dict[str, Any], arrays: dict[str, np.ndarray], env: Any = None) -> ZeroAgent:
        return cls(action=arrays["action"], metadata=metadata)
