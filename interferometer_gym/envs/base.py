"""The env classes: ``Interferometer-v0`` (any model) and the machinery its presets ``MZ-v0`` / ``FourArm-v0`` share."""

from __future__ import annotations

import inspect
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..families import Family, custom_family, family_spec
from ..physics import InterferometerModel
from .engine import EstimationEngine, observation_bounds
from .variants import make_variant

__all__ = ["InterferometerEnv", "InterferometerVectorEnv"]


def check_kwargs(cls: type, unknown: dict[str, Any]) -> None:
    """Raise ``TypeError`` listing the valid kwargs when ``unknown`` is not empty."""
    if unknown:
        valid = [p for p in inspect.signature(cls.__init__).parameters if p not in ("self", "kwargs", "num_envs")]
        raise TypeError(f"{cls.__name__} got unknown kwarg(s) {sorted(unknown)}; valid kwargs: {valid}")


def user_family(model: InterferometerModel | None, low: Any, high: Any, control_low: Any, control_high: Any) -> Family:
    """The :class:`Family` of ``Interferometer-v0``'s kwargs, or a clear error when one is missing."""
    missing = [name for name, value in (("model", model), ("low", low), ("high", high)) if value is None]
    if missing:
        raise TypeError(f"Interferometer-v0 needs {missing}: model= an InterferometerModel instance and the "
                        f"estimation box low=, high= (numbers or one per phase)")
    return custom_family(model, low, high, control_low, control_high)


class _Spaces:
    """Spaces and variant construction common to the single and vector classes.

    ``family_name`` names the shipped family of a preset class (``MZEnv``, ``FourArmEnv``); the general
    classes build their family from a user model instead.
    """

    family_name: ClassVar[str | None] = None
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def _preset_family(self, phase_range: str | None = None) -> Family:
        return family_spec(self.family_name).at(phase_range)

    def _setup(self, n_envs: int, n_probes: int, render_mode: str | None, family: Family,
               variant_kwargs: dict[str, Any]) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.variant = make_variant(family, **variant_kwargs)
        self.engine = EstimationEngine(self.variant, n_envs, n_probes)
        self.n_probes = int(n_probes)
        k = self.variant.family.n_phases
        low, high = observation_bounds(self.variant)
        self._single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self._single_action_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)

    @property
    def bound(self) -> float:
        """Quantum Cramér-Rao bound per probe (``Tr F_Q^-1``); the bound after N probes is ``bound / N``.

        Raises ``NotImplementedError`` for a model without ``quantum_fisher_information``.
        """
        return self.variant.family.bound


class InterferometerEnv(_Spaces, gym.Env):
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
    ``Box(float32, (k + 1 + k (k + 1) / 2,))``: the estimate (posterior mean, within the box), probes
    used / n_probes (0 to 1), and the upper triangle of the posterior covariance row by row (variances
    0 to ``width_i^2 / 4``, covariances within ``+-width_i width_j / 4``). Values are rounded to float32
    and kept within these bounds.

    ## Action Space
    ``Box(-1, 1, (k,), float32)``, mapped affinely onto the control range ``[control_low, control_high]``
    (action -1 is ``control_low``). A NaN, infinite, out-of-range or wrongly shaped action raises ``ValueError``.

    ## Rewards
    ``Tr Cov_before - Tr Cov_after``: the undiscounted return of an episode is ``Tr Cov_0 - Tr Cov_N``.

    ## Starting State
    The truth is drawn uniformly from the box with ``self.np_random``, or fixed by
    ``reset(options={"true_phase": phi})``. The belief starts from the uniform prior.

    ## Episode End
    ``terminated`` after ``n_probes`` outcomes; ``truncated`` is always False.

    ## Info
    ``true_phase``, ``estimate``, ``qloss`` (``sum_i (estimate_i - true_i)^2``), ``outcome`` (-1 after
    reset), ``probes_used``, ``control`` (the control phases of the last probe), ``belief_fallback``
    (True when the last outcome had zero likelihood at every particle and was ignored).

    ## Arguments
    - ``model`` (required): an instance of an ``InterferometerModel`` subclass; its class attributes are
      checked when the env is built (``n_phases >= 1``, ``n_outcomes >= 2``, one label per outcome).
    - ``low``, ``high`` (required): the estimation box, numbers (every phase) or one per phase, ``low < high``.
    - ``control_low``, ``control_high`` (``-pi``, ``pi``): the control range, numbers or one per phase.
    - ``n_probes`` (100): probes per episode.
    - ``update`` (``"likelihood"``): the model's own likelihood (compiled kernels for the shipped models,
      the model's NumPy ``probabilities`` otherwise); ``"device"``: the device's likelihood; the learned
      updates need ``update_options={"data": CalibrationData}`` recorded for the model's family name.
    - ``device`` (``"ideal"``): outcomes from the model itself, or a ``Device`` object with the model's
      phases and outcomes (``"imperfect"`` exists only for the shipped families).
    - ``n_particles`` (1000), ``particles`` (``"random"`` or ``"grid"``), ``resample`` (None: Liu-West for
      random particles, off for a grid), ``update_options``, ``render_mode`` (``None`` or ``"rgb_array"``).

    ## Version History
    - v0: initial version.
    """

    def __init__(self, model: InterferometerModel | None = None, *, low: Any = None, high: Any = None,
                 control_low: Any = -np.pi, control_high: Any = np.pi, n_probes: int = 100,
                 update: str = "likelihood", device: Any = "ideal", n_particles: int = 1000,
                 particles: str = "random", resample: bool | None = None,
                 update_options: dict[str, Any] | None = None, render_mode: str | None = None, **kwargs: Any):
        check_kwargs(type(self), kwargs)
        self._init_single(user_family(model, low, high, control_low, control_high), n_probes, render_mode,
                          {"update": update, "device": device, "n_particles": n_particles, "particles": particles,
                           "resample": resample, "update_options": update_options})

    def _init_single(self, family: Family, n_probes: int, render_mode: str | None,
                     variant_kwargs: dict[str, Any]) -> None:
        self._setup(1, n_probes, render_mode, family, variant_kwargs)
        self.observation_space = self._single_observation_space
        self.action_space = self._single_action_space
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        truth = options.pop("true_phase", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; valid: ['true_phase']")
        self.engine.reset_rows([0], [self.np_random], [truth])
        self._needs_reset = False
        return self.engine.observations()[0], self.engine.row_info(0)

    def step(self, action: Any):
        if self._needs_reset:
            raise RuntimeError("call reset() before step(), and again after an episode ends")
        action = np.asarray(action, dtype=float)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}")
        rewards, terminated = self.engine.step(action[None], [self.np_random])
        self._needs_reset = bool(terminated[0])
        return self.engine.observations()[0], float(rewards[0]), bool(terminated[0]), False, self.engine.row_info(0)

    def render(self):
        if self.render_mode == "rgb_array":
            from ..render import render_belief

            return render_belief(self.engine, 0)
        return None


class InterferometerVectorEnv(_Spaces, VectorEnv):
    """Native batched version of :class:`InterferometerEnv` (same kwargs plus ``num_envs``): ``num_envs``
    episodes share one particle-filter call per step.

    Env ``i`` draws from its own generator, seeded ``seed + i`` (as Gymnasium's ``SyncVectorEnv``
    seeds its copies), so a run equals stepping ``num_envs`` single envs bit for bit. Finished envs
    reset on the next ``step`` (autoreset mode ``NEXT_STEP``); that step returns reward 0.
    """

    metadata: ClassVar[dict[str, Any]] = {**_Spaces.metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, model: InterferometerModel | None = None, *, low: Any = None,
                 high: Any = None, control_low: Any = -np.pi, control_high: Any = np.pi, n_probes: int = 100,
                 update: str = "likelihood", device: Any = "ideal", n_particles: int = 1000,
                 particles: str = "random", resample: bool | None = None,
                 update_options: dict[str, Any] | None = None, render_mode: str | None = None, **kwargs: Any):
        check_kwargs(type(self), kwargs)
        self._init_vector(num_envs, user_family(model, low, high, control_low, control_high), n_probes, render_mode,
                          {"update": update, "device": device, "n_particles": n_particles, "particles": particles,
                           "resample": resample, "update_options": update_options})

    def _init_vector(self, num_envs: int, family: Family, n_probes: int, render_mode: str | None,
                     variant_kwargs: dict[str, Any]) -> None:
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self._setup(self.num_envs, n_probes, render_mode, family, variant_kwargs)
        self.single_observation_space = self._single_observation_space
        self.single_action_space = self._single_action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._started = False

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, (int, np.integer)) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"expected {self.num_envs} seeds, got {len(seeds)}")
            self.rngs = [gym.utils.seeding.np_random(s)[0] if s is not None else self.rngs[i]
                         for i, s in enumerate(seeds)]
        options = dict(options or {})
        truths = options.pop("true_phase", None)
        if options:
            raise ValueError(f"unknown reset option(s) {sorted(options)}; valid: ['true_phase']")
        if truths is None:
            truths = [None] * self.num_envs
        else:
            truths = np.asarray(truths, dtype=float)
            k = self.variant.family.n_phases
            if truths.shape in ((k,), ()):
                truths = np.broadcast_to(truths.reshape(k), (self.num_envs, k))
            if truths.shape != (self.num_envs, k):
                raise ValueError(f"true_phase must have shape ({k},) or ({self.num_envs}, {k}), got {truths.shape}")
        self.engine.reset_rows(range(self.num_envs), self.rngs, list(truths))
        self._autoreset[:] = False
        self._started = True
        return self.engine.observations(), self.engine.batch_info()

    def step(self, actions: Any):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        engine = self.engine
        controls = engine.controls_from_actions(actions)  # validate before touching any state
        done_rows = np.flatnonzero(self._autoreset)
        active = ~self._autoreset
        if done_rows.size:
            engine.reset_rows(done_rows, self.rngs, [None] * done_rows.size)
        rewards, terminated = engine.step(controls, self.rngs, active=active, validated=True)
        self._autoreset = terminated.copy()
        truncated = np.zeros(self.num_envs, dtype=bool)
        return engine.observations(), rewards, terminated, truncated, engine.batch_info()

    def render(self):
        if self.render_mode == "rgb_array":
            from ..render import render_belief

            return tuple(render_belief(self.engine, b) for b in range(self.num_envs))
        return None
