"""The env classes: ``Interferometer-v0`` (any model) and the machinery its presets ``MZ-v0`` / ``FourArm-v0`` share."""

from __future__ import annotations

import inspect
import textwrap
from typing import Any, ClassVar, NoReturn

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..beliefs import BeliefView
from ..families import Family, custom_family, family_spec, versions_of
from ..physics import InterferometerModel
from ..validation import check_array, check_choice, check_mapping, check_positive_int, check_seed
from .actions import ACTIONS_CARD
from .config import USER_MODEL, EnvConfig, arguments_card, signature
from .engine import CLOCK_CARD, INFO_CARD, REWARDS_CARD, EstimationEngine, check_engine_size, observation_bounds
from .variants import TRACKING_VERSION_CARD, make_variant, particles_default, versions_card

__all__ = ["AUTORESET_MODES", "InterferometerEnv", "InterferometerVectorEnv", "masked_info", "vector_card",
           "vector_class", "vector_section", "versioned_class"]


def user_family(model: InterferometerModel | None, low: Any, high: Any, control_low: Any, control_high: Any) -> Family:
    """The :class:`Family` of ``Interferometer-v0``'s kwargs, or a clear error when one is missing."""
    missing = [name for name, value in (("model", model), ("low", low), ("high", high)) if value is None]
    if missing:
        raise TypeError(f"Interferometer-v0 needs {missing}: model= an InterferometerModel instance and the "
                        f"estimation box low=, high= (numbers or one per phase)")
    return custom_family(model, low, high, control_low, control_high)


class _Atomic:
    """``with _Atomic(env, rngs):``: when the block raises, the env (its attributes ``env.CALL_STATE``), its engine
    and the generators ``rngs`` are put back as they were before it, and the exception propagates; otherwise the
    block's changes stay. ``snapshot=False`` saves nothing (a step of the package's own code, which raises nothing
    once the inputs are checked: ``engine.snapshot_steps``, docs/design.md §6.5); should such a step still be cut
    short (an interrupt, ``MemoryError``), the env refuses to step again before a reset (``env.cut_short()``)."""

    __slots__ = ("env", "saved")

    def __init__(self, env: Any, rngs: list[np.random.Generator], snapshot: bool = True):
        self.env, self.saved = env, None
        if snapshot:
            self.saved = {name: _copied(getattr(env, name)) for name in env.CALL_STATE}
            env.engine.checkpoint(rngs)

    def __enter__(self) -> _Atomic:
        return self

    def __exit__(self, exc_type: Any, exc: Any, traceback: Any) -> None:
        if self.saved is None:
            if exc_type is not None:
                self.env.cut_short()
            return
        if exc_type is None:
            self.env.engine.commit()
            return
        self.env.engine.rollback()
        for name, value in self.saved.items():
            setattr(self.env, name, value)


def _copied(value: Any) -> Any:
    return value.copy() if isinstance(value, (np.ndarray, list)) else value


#: The last sections of every env card (``{card_end}``), the same for every family.
CARD_END = """## Episode End
``terminated`` after ``n_probes`` outcomes; ``truncated`` is always False.

## Info
{info}

## Arguments
Every kwarg is checked, never coerced (``True`` is not 1, ``"no"`` is not False): a wrong type raises
``TypeError``, a wrong value ``ValueError``, each naming the kwarg.

{arguments}

## Version History
{versions}"""

#: The config fields that :func:`~.variants.make_variant` takes (those of the env's kind).
VARIANT_KWARGS = ("update", "device", "visibility", "n_particles", "particles", "resample", "update_options")


class _Spaces:
    """Spaces and variant construction common to the single and vector classes.

    ``family_name`` names the shipped family of a preset class (``MZEnv``, ``FourArmEnv``); the general
    classes build their family from a user model instead. ``version`` is the env version of the class's id
    (``families.ENV_VERSIONS``; the ``V1`` classes of the ``-v1`` ids set 1): it sets the defaults.
    """

    card_template: ClassVar[str] = ""
    family_name: ClassVar[str | None] = None
    version: ClassVar[int] = 0
    #: The tracking task (``families.TRACKING_TASKS``) of a tracking class (``MZTrackEnv``), or None.
    task: ClassVar[str | None] = None
    # A plain class dict: gym.make reads it from the class (Gymnasium before 1.3 refuses anything else), and for
    # render_mode="human" wraps an "rgb_array" env in its HumanRendering (a pygame window), as for any such env.
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Fill the shared sections of an env card: ``{card_end}`` becomes :data:`CARD_END` (whose placeholders are
        filled next), ``{rewards}`` :data:`~.engine.REWARDS_CARD`, ``{actions}`` :data:`~.actions.ACTIONS_CARD`,
        ``{info}`` :data:`~.engine.INFO_CARD`, ``{clock}`` :data:`~.engine.CLOCK_CARD`, ``{versions}``
        :func:`~.variants.versions_card` of the family's versions, ``{arguments}`` the env kwargs of the config
        (:func:`~.config.arguments_card`); and give the class the config's signature (:func:`~.config.signature`)."""
        super().__init_subclass__(**kwargs)
        if cls.__doc__ and "{card_end}" in cls.__doc__:
            cls.card_template = cls.__doc__  # unfilled: a tracking task's card is built on its family's
        versions = versions_card(versions_of(cls.env_kind())) if cls.task is None else TRACKING_VERSION_CARD
        for placeholder, section in (("{card_end}", CARD_END), ("{rewards}", REWARDS_CARD),
                                     ("{actions}", ACTIONS_CARD), ("{info}", INFO_CARD), ("{clock}", CLOCK_CARD),
                                     ("{versions}", versions),
                                     ("{arguments}", arguments_card(cls.env_kind(), cls.task))):
            if cls.__doc__ and placeholder in cls.__doc__:
                cls.__doc__ = cls.__doc__.replace(placeholder, textwrap.indent(section.rstrip(), "    ").lstrip())
        cls.__signature__ = signature(cls.env_kind(), vector=issubclass(cls, VectorEnv), task=cls.task)

    @classmethod
    def env_kind(cls) -> str:
        """The :class:`~.config.EnvConfig` kind of this class: its family name, or the user model's."""
        return cls.family_name or USER_MODEL

    def _configure(self, kwargs: dict[str, Any]) -> Family:
        """Check the env kwargs into ``self.config`` (:class:`~.config.EnvConfig`) and return the env's family."""
        self.config = config = EnvConfig.of(self.env_kind(), self.version, owner=type(self).__name__, task=self.task,
                                            **kwargs)
        if self.family_name is None:
            return user_family(config.model, config.low, config.high, config.control_low, config.control_high)
        return family_spec(self.family_name).at(config.phase_range)

    def _setup(self, n_envs: int, family: Family) -> None:
        """Build the variant and the engine of ``n_envs`` episodes from ``self.config``."""
        config = self.config
        self.render_mode = config.render_mode
        # a grid of n_particles is built with the variant: its size first; the engine checks the size of the
        # particles the variant has
        if particles_default(family, config.update, config.particles, self.version) == "grid":
            check_engine_size(n_envs, int(config.n_particles), family, config.max_memory_bytes,
                              family.circular(self.version))
        variant_kwargs = {name: getattr(config, name) for name in VARIANT_KWARGS if name in config.names(config.kind)}
        self.variant = make_variant(family, **variant_kwargs, version=self.version)
        self.engine = EstimationEngine(self.variant, n_envs, config.n_probes, config.reward, config.observation,
                                       config.action, config.truth_margin, config.max_memory_bytes, config.drift,
                                       config.filter_drift)
        self.n_probes = int(config.n_probes)
        k = self.variant.family.n_phases
        low, high = observation_bounds(self.variant, config.observation)
        self._single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self._single_action_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)

    @property
    def belief(self) -> BeliefView:
        """Read-only view of the particle filter (particles, weights, proxy, family; never the truth), for
        belief-aware agents; through wrappers as ``env.unwrapped.belief``."""
        return self.engine.belief.view(self.variant.family)

    @property
    def bound(self) -> float:
        """Quantum Cramér-Rao bound per probe (``Tr F_Q^-1``); the bound after N probes is ``bound / N``.

        Raises ``NotImplementedError`` for a model without ``quantum_fisher_information``.
        """
        return self.variant.family.bound


class _SingleLoop:
    """The single env's ``reset``/``step``/``render`` over ``self.engine``: any engine with the
    :class:`~.engine.EstimationEngine` interface (``check_true_phases``, ``controls_from_actions``, ``reset_rows``,
    ``step``, ``observations``, ``row_info``, ``batch_info``, the transactions and ``snapshot_steps``), so that every
    env family shares one Gymnasium loop (docs/design.md §6.1)."""

    #: What reset() and step() change besides the engine and the generators' states (restored when they raise).
    CALL_STATE: ClassVar[tuple[str, ...]] = ("_np_random", "_np_random_seed", "_needs_reset")

    def cut_short(self) -> None:
        """After a step that raised half done (nothing to restore): refuse to step before a reset."""
        self._needs_reset = True

    def _init_single(self, family: Any) -> None:
        self._setup(1, family)
        self.observation_space = self._single_observation_space
        self.action_space = self._single_action_space
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        seed = check_seed("seed", seed)  # every argument is checked before any state changes
        options = check_mapping("options", options)
        truth = options.pop("true_phase", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; valid: ['true_phase']")
        truth = None if truth is None else self.engine.check_true_phases(truth)
        with _Atomic(self, [] if self._np_random is None else [self._np_random]):
            super().reset(seed=seed)
            self.engine.reset_rows([0], [self.np_random], [truth])
            self._needs_reset = False
            return self.engine.observations()[0], self.engine.row_info(0)

    def step(self, action: Any):
        if self._needs_reset:
            raise RuntimeError("call reset() before step(), and again after an episode ends")
        action = check_array("action", action, finite=False)  # finiteness and range: engine.controls_from_actions
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}")
        controls = self.engine.controls_from_actions(action[None])  # validate before touching any state
        rngs = [self.np_random]
        with _Atomic(self, rngs, self.engine.snapshot_steps):
            rewards, terminated = self.engine.step(controls, rngs, validated=True)
            self._needs_reset = bool(terminated[0])
            return (self.engine.observations()[0], float(rewards[0]), bool(terminated[0]), False,
                    self.engine.row_info(0))

    def render(self):
        if self.render_mode == "rgb_array":
            from ..render import render_belief

            return render_belief(self.engine, 0)
        return None


class InterferometerEnv(_Spaces, _SingleLoop, gym.Env):
    """
    ## Description
    Adaptive Bayesian estimation of the ``k`` unknown phases ``phi`` of any interferometer model: a
    subclass of ``interferometer_gym.physics.InterferometerModel`` with class attributes ``name``,
    ``n_phases`` (k), ``n_outcomes``, ``outcome_labels`` and a method ``probabilities(theta)`` (shape
    ``(..., n_outcomes)``). Before each probe the agent sets control phases ``c``; the device sees
    ``theta = phi + c`` and returns an outcome drawn from ``probabilities``. A particle filter tracks the
    posterior over the estimation box ``[low, high]``; the estimate is the posterior mean. ``MZ-v0`` and
    ``FourArm-v0`` are presets of this env (their model, box and control range from the family table
    ``interferometer_gym.families``). Optional model methods unlock features: ``probability_gradients``
    gives the classical Fisher information (``update="likelihood"`` Fisher-greedy agents);
    ``quantum_fisher_information`` gives ``env.unwrapped.bound = Tr F_Q^-1`` and the evaluation
    metrics (without it, ``bound`` raises ``NotImplementedError`` naming the method). See
    ``docs/own-interferometer.md`` for a worked example.

    ## Observation Space
    ``Box(float32, (k + 1 + k (k + 1) / 2,))`` in the ``"raw"`` and ``"log"`` layouts (6 more in ``"log_clock"``),
    picked by ``observation=``; ``width_i`` is ``high_i - low_i``. ``"raw"`` (default):

    | index | observation | min | max |
    |---|---|---|---|
    | 0 to k-1 | estimate (posterior mean of phi_i) | low_i | high_i |
    | k | probes used / n_probes | 0 | 1 |
    | k+1 on | upper triangle of the posterior covariance, row by row: Cov[i,i] | 0 | width_i^2 / 4 |
    | | ... and Cov[i,j], i < j | -width_i width_j / 4 | width_i width_j / 4 |

    ``"log"``:

    | index | observation | min | max |
    |---|---|---|---|
    | 0 to k-1 | estimate (posterior mean of phi_i) | low_i | high_i |
    | k | probes used / n_probes | 0 | 1 |
    | k+1 to 2k | log posterior standard deviation of phi_i | log(1e-6 width_i) | log(width_i / 2) |
    | 2k+1 on | posterior correlations Corr[i,j], i < j, row by row | -1 | 1 |

    A standard deviation below ``LOG_FLOOR = 1e-6`` of the box width (``interferometer_gym.envs.engine``)
    is reported at that floor (clipped, so the log stays finite); a correlation with a phase whose variance is
    exactly 0 is 0. Values are rounded to float32 and kept within these bounds.

    {clock}

    ## Action Space
    ``Box(-1, 1, (k,), float32)``, mapped affinely onto the control range ``[control_low, control_high]``
    (action -1 is ``control_low``). A NaN, infinite, out-of-range or wrongly shaped action raises ``ValueError``;
    one that is not real numbers (bools, complex numbers, strings, None) raises ``TypeError``.

    {actions}

    ## Rewards
    {rewards}

    ## Starting State
    The truth is drawn uniformly from the box (less ``truth_margin``, 0 by default) with ``self.np_random``, or
    fixed by ``reset(options={"true_phase": phi})`` (shape ``(k,)``, a number refused as it is as an action). The
    belief starts from the uniform prior over the box.

    {card_end}
    """

    def __init__(self, model: InterferometerModel | None = None, **kwargs: Any):
        self._init_single(self._configure(kwargs if model is None else {"model": model, **kwargs}))


#: Autoreset modes of the native vector env, by their ``AutoresetMode`` value.
AUTORESET_MODES = {mode.value: mode for mode in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP,
                                                  AutoresetMode.DISABLED)}


def check_autoreset_mode(mode: Any) -> AutoresetMode:
    """An ``AutoresetMode`` from the mode itself or its value (``"NextStep"``, ...), or ``ValueError``."""
    check_choice("autoreset_mode", mode.value if isinstance(mode, AutoresetMode) else mode, sorted(AUTORESET_MODES))
    return AUTORESET_MODES[mode.value if isinstance(mode, AutoresetMode) else mode]


def masked_info(info: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, np.ndarray]:
    """``info`` as Gymnasium's vector envs give it: each entry beside its ``_key`` mask of the rows that
    have it (``rows``, boolean), the other rows zero."""
    out: dict[str, np.ndarray] = {}
    every_row = rows.all()
    for key, value in info.items():
        if not every_row:
            value = np.where(rows.reshape(rows.shape + (1,) * (value.ndim - 1)), value, np.zeros_like(value))
        out[key], out[f"_{key}"] = value, rows.copy()
    return out


def vector_section(single: type) -> str:
    """The ``## Vector Env`` section of the env card of the single-env class ``single`` (its native vector env)."""
    return f"""## Vector Env
``{single.__name__.removesuffix("Env")}VectorEnv``, built by ``gymnasium.make_vec(id, num_envs=n,
vectorization_mode="vector_entry_point", **kwargs)``: ``num_envs`` episodes share one particle-filter call
per step. It takes the single env's kwargs plus these:

- ``num_envs`` (1): the number of episodes stepped together.
- ``autoreset_mode`` (``AutoresetMode.NEXT_STEP``): an ``AutoresetMode`` or its value, as ``SyncVectorEnv``
  takes it. ``NEXT_STEP`` (``"NextStep"``): the step after an episode ends resets that env and returns
  its first observation, reward 0, ``terminated`` False and the reset info. ``SAME_STEP``
  (``"SameStep"``): the step that ends an episode resets the env at once and returns the new episode's
  first observation and reset info; ``info["final_obs"]`` (an object array, None where no episode ended)
  and ``info["final_info"]`` (the step info, batched with its masks, zero where no episode ended) hold
  the last ones, masked by ``info["_final_obs"]`` and ``info["_final_info"]``. ``DISABLED``
  (``"Disabled"``): no autoreset; ``reset(options={{"reset_mask": mask}})`` resets the envs where the
  boolean array ``mask`` is True (stepping a finished env raises ``RuntimeError``).

Env ``i`` draws from its own generator, seeded ``seed + i`` by ``reset(seed=seed)`` (a list gives one
seed per env), as Gymnasium's ``SyncVectorEnv`` seeds its copies; in every autoreset mode a run equals
``SyncVectorEnv(autoreset_mode=...)`` over single envs bit for bit: observations, rewards, flags and the
info dict, each entry beside its ``_key`` mask. ``reset(options={{"true_phase": phi}})`` takes one truth of
shape ``(k,)`` for every env or one per env, ``(num_envs, k)``. ``render()`` returns a tuple of frames.

Differences from ``SyncVectorEnv``: Gymnasium's ``make_vec`` refuses ``vector_kwargs`` for a vector entry
point, so ``autoreset_mode`` is a keyword argument like the env kwargs (``make_vec(id, num_envs=n,
vectorization_mode="vector_entry_point", autoreset_mode="SameStep")``); a reset with ``reset_mask``
needs an earlier reset of every env; there are no ``copy`` and ``observation_mode`` arguments
(observations are always fresh arrays, and every env has the same space)."""


def vector_card(single: type) -> str:
    """The docstring of the native vector class of ``single``: its vector section, then the single env's card."""
    card = inspect.cleandoc(single.__doc__ or "")
    return f"{vector_section(single)}\n\n# {single.__name__} (the single env)\n\n{card}"


class _VectorLoop:
    """The native vector env's ``reset``/``step``/``render`` over ``self.engine`` (``num_envs`` rows), for any engine
    with the :class:`~.engine.EstimationEngine` interface, as :class:`_SingleLoop` is for the single env."""

    def _init_vector(self, num_envs: Any, autoreset_mode: Any, kwargs: dict[str, Any]) -> None:
        """Check ``num_envs`` and ``autoreset_mode``, build the engine from the env kwargs, then the spaces."""
        self.num_envs = check_positive_int("num_envs", num_envs)
        self.autoreset_mode = check_autoreset_mode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self._setup(self.num_envs, self._configure(kwargs))
        self.single_observation_space = self._single_observation_space
        self.single_action_space = self._single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        self._finished = np.zeros(self.num_envs, dtype=bool)  # episodes ended and not reset yet
        self._all_rows = np.ones(self.num_envs, dtype=bool)
        self._started = False

    #: What reset() and step() change besides the engine and the generators' states (restored when they raise).
    CALL_STATE: ClassVar[tuple[str, ...]] = ("rngs", "_finished", "_started")

    def cut_short(self) -> None:
        """After a step that raised half done (nothing to restore): refuse to step before a reset of every env."""
        self._started = False

    def _reset_rows(self, reset_mask: Any) -> np.ndarray:
        """The boolean rows a reset covers: every row, or ``reset_mask`` checked as ``SyncVectorEnv`` checks it."""
        if reset_mask is None:
            return self._all_rows
        if not isinstance(reset_mask, np.ndarray) or reset_mask.dtype != np.bool_:
            raise TypeError(f"options['reset_mask'] must be a numpy array of dtype bool, got {reset_mask!r}")
        if reset_mask.shape != (self.num_envs,):
            raise ValueError(f"options['reset_mask'] must have shape ({self.num_envs},), got {reset_mask.shape}")
        if not reset_mask.any():
            raise ValueError("options['reset_mask'] must be True for at least one env")
        if not self._started and not reset_mask.all():
            raise RuntimeError("the first reset() must reset every env (reset_mask all True or absent)")
        return reset_mask.copy()

    def _truths(self, truths: Any) -> list[Any]:
        """One truth (or None: drawn from the prior) per row from the ``true_phase`` reset option."""
        if truths is None:
            return [None] * self.num_envs
        return list(self.engine.check_true_phases(truths, self.num_envs))

    def _seeds(self, seed: Any) -> list[int | None]:
        """One seed (or None) per env from ``reset(seed=)``: None, an int ``s`` (env ``i`` gets ``s + i``) or a list."""
        if seed is None or (isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_))):
            first = check_seed("seed", seed)
            return [None if first is None else first + i for i in range(self.num_envs)]
        if not isinstance(seed, (list, tuple, np.ndarray)):
            raise TypeError(f"seed must be an int, None or a list of ints (one per env), got {seed!r} "
                            f"({type(seed).__name__})")
        if len(seed) != self.num_envs:
            raise ValueError(f"seed: expected {self.num_envs} seeds (one per env), got {len(seed)}")
        return [check_seed(f"seed[{i}]", s) for i, s in enumerate(seed)]

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        options = check_mapping("options", options)  # every argument is checked before any state changes
        truths = self._truths(options.pop("true_phase", None))
        rows = self._reset_rows(options.pop("reset_mask", None))
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; valid: ['reset_mask', 'true_phase']")
        seeds = None if seed is None else self._seeds(seed)
        with _Atomic(self, self.rngs):
            if seeds is not None:
                self.rngs = [gym.utils.seeding.np_random(s)[0] if s is not None and rows[i] else self.rngs[i]
                             for i, s in enumerate(seeds)]
            reset = np.flatnonzero(rows)
            self.engine.reset_rows(reset, self.rngs, [truths[b] for b in reset])
            self._finished[rows] = False
            self._started = True
            return self.engine.observations(), masked_info(self.engine.batch_info(), rows)

    def step(self, actions: Any):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        engine, mode = self.engine, self.autoreset_mode
        controls = engine.controls_from_actions(actions)  # validate before touching any state
        if mode != AutoresetMode.NEXT_STEP and self._finished.any():  # DISABLED (SAME_STEP never leaves one)
            raise RuntimeError(f"envs {np.flatnonzero(self._finished).tolist()} have finished their episodes; "
                               f"with autoreset_mode DISABLED reset them first (reset(options={{'reset_mask': ...}}))")
        with _Atomic(self, self.rngs, engine.snapshot_steps):
            active = None  # every row
            if mode == AutoresetMode.NEXT_STEP:
                done_rows = np.flatnonzero(self._finished)
                if done_rows.size:
                    engine.reset_rows(done_rows, self.rngs, [None] * done_rows.size)
                    active = ~self._finished
            rewards, terminated = engine.step(controls, self.rngs, active=active, validated=True)
            truncated = np.zeros(self.num_envs, dtype=bool)
            if mode == AutoresetMode.SAME_STEP and terminated.any():
                final_obs = np.full(self.num_envs, None, dtype=object)
                last = engine.observations()
                for b in np.flatnonzero(terminated):
                    final_obs[b] = last[b]
                final_info = masked_info(engine.batch_info(), terminated)
                done_rows = np.flatnonzero(terminated)
                engine.reset_rows(done_rows, self.rngs, [None] * done_rows.size)
                info = {"final_obs": final_obs, "_final_obs": terminated.copy(), "final_info": final_info,
                        "_final_info": terminated.copy(), **masked_info(engine.batch_info(), self._all_rows)}
            else:
                self._finished = terminated.copy()
                info = masked_info(engine.batch_info(), self._all_rows)
            return engine.observations(), rewards, terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array":
            from ..render import render_belief

            return tuple(render_belief(self.engine, b) for b in range(self.num_envs))
        return None

    def _needs_the_sb3_bridge(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError(f"{type(self).__name__} is a Gymnasium vector env, not a stable-baselines3 VecEnv: wrap it in "
                        f"interferometer_gym.integrations.sb3.GymnasiumVecEnv (make it with autoreset_mode='SameStep'),"
                        f" e.g. VecMonitor(GymnasiumVecEnv(envs)) (docs/rl-libraries.md)")

    # SB3's VecEnv methods, which its wrappers (VecMonitor, VecNormalize) call on the env they wrap when they are
    # built (get_attr, env_is_wrapped) or step: without them a raw vector env is accepted there and fails at the
    # first step with an AttributeError; with them it fails at once, naming the bridge
    get_attr = env_is_wrapped = step_async = step_wait = _needs_the_sb3_bridge


class InterferometerVectorEnv(_Spaces, _VectorLoop, VectorEnv):
    __doc__ = vector_card(InterferometerEnv)

    metadata: ClassVar[dict[str, Any]] = {**_Spaces.metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, model: InterferometerModel | None = None, *,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP, **kwargs: Any):
        self._init_vector(num_envs, autoreset_mode, kwargs if model is None else {"model": model, **kwargs})


def vector_class(single: type) -> type:
    """The native vector class of the single-env class ``single`` of a shipped family (``FourArmVectorEnv``):
    ``InterferometerVectorEnv`` with its family and its card (:func:`vector_card`)."""
    name = single.__name__.removesuffix("Env") + "VectorEnv"
    return type(name, (InterferometerVectorEnv,), {"family_name": single.family_name, "__doc__": vector_card(single),
                                                   "__module__": single.__module__})


def versioned_class(cls: type, version: int) -> type:
    """The class of env ``version`` of the v0 class ``cls`` (``FourArmEnv`` -> ``FourArmV1Env``): a subclass
    that sets ``version`` and keeps the card, one for every version (its version history says what changed);
    named by ``families.env_class_name``."""
    suffix = "VectorEnv" if issubclass(cls, VectorEnv) else "Env"
    name = f"{cls.__name__.removesuffix(suffix)}V{version}{suffix}"
    return type(name, (cls,), {"version": version, "__doc__": cls.__doc__, "__module__": cls.__module__})
