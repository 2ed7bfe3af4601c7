"""Single-env and native vector-env classes shared by ``MZ-v0`` and ``FourArm-v0``."""

from __future__ import annotations

import inspect
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..beliefs import BeliefView
from .engine import EstimationEngine, observation_bounds
from .variants import make_variant

__all__ = ["InterferometerEnv", "InterferometerVectorEnv"]


def check_kwargs(cls: type, unknown: dict[str, Any]) -> None:
    """Raise ``TypeError`` listing the valid kwargs when ``unknown`` is not empty."""
    if unknown:
        valid = [p for p in inspect.signature(cls.__init__).parameters if p not in ("self", "kwargs", "num_envs")]
        raise TypeError(f"{cls.__name__} got unknown kwarg(s) {sorted(unknown)}; valid kwargs: {valid}")


class _Spaces:
    """Spaces and variant construction common to the single and vector classes."""

    family_name: str
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 4}

    def _setup(self, n_envs: int, n_probes: int, render_mode: str | None, variant_kwargs: dict[str, Any]) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; valid: {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.variant = make_variant(self.family_name, **variant_kwargs)
        self.engine = EstimationEngine(self.variant, n_envs, n_probes)
        self.n_probes = int(n_probes)
        k = self.variant.family.n_phases
        low, high = observation_bounds(self.variant)
        self._single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self._single_action_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)

    @property
    def belief(self) -> BeliefView:
        """Read-only view of the particle filter (particles, weights, proxy, family; never the truth), for
        belief-aware agents; through wrappers as ``env.unwrapped.belief``."""
        return self.engine.belief.view(self.variant.family)

    @property
    def bound(self) -> float:
        """Quantum Cramér-Rao bound per probe (``Tr F_Q^-1``); the bound after N probes is ``bound / N``."""
        return self.variant.family.bound


class InterferometerEnv(_Spaces, gym.Env):
    """Base of the single envs; the env cards are the docstrings of the subclasses."""

    def __init__(self, *, n_probes: int = 100, render_mode: str | None = None, **variant_kwargs: Any):
        self._setup(1, n_probes, render_mode, variant_kwargs)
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
    """Native batched version: ``num_envs`` episodes share one particle-filter call per step.

    Env ``i`` draws from its own generator, seeded ``seed + i`` (as Gymnasium's ``SyncVectorEnv``
    seeds its copies), so a run equals stepping ``num_envs`` single envs bit for bit. Finished envs
    reset on the next ``step`` (autoreset mode ``NEXT_STEP``); that step returns reward 0.
    """

    metadata: ClassVar[dict[str, Any]] = {**_Spaces.metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, n_probes: int = 100, render_mode: str | None = None,
                 **variant_kwargs: Any):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        self.num_envs = int(num_envs)
        self._setup(self.num_envs, n_probes, render_mode, variant_kwargs)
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
