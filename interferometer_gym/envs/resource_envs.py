"""``MultiPassMZ-v0`` and ``Ramsey-v0``: probes that choose their resource (docs/design.md §17); and
``Interferometer-v1`` with a user's ``ResourceModel`` (``UserResourceEnv``, which ``InterferometerV1Env`` makes).

The classes share the Gymnasium loops of every env (``envs/base.py``: ``_SingleLoop``, ``_VectorLoop``) over a
:class:`~.resource_engine.ResourceEngine`; their kwargs are :class:`~.resource_config.ResourceConfig`'s.
"""

from __future__ import annotations

import textwrap
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from ..resource_posterior import FourierPosterior, GridPosterior
from .base import _SingleLoop, _VectorLoop, vector_card
from .config import USER_MODEL
from .resource_config import USER_RESOURCE_ENV_ID, ResourceConfig, resource_arguments_card, resource_signature
from .resource_engine import ResourceEngine, resource_observation_bounds

__all__ = ["MultiPassMZEnv", "MultiPassMZVectorEnv", "RamseyEnv", "RamseyVectorEnv", "ResourceEnv", "UserResourceEnv",
           "UserResourceVectorEnv"]

#: The sections every resource env card ends with.
RESOURCE_CARD_END = """## Episode End
``terminated`` when the budget is spent (exactly: the last probe is capped to what is left; with a time budget and
an ``overhead``, when what is left buys no shot); ``truncated`` is always False.

## Info
``true_phase`` (shape ``(1,)``: the parameter, where the walk has moved it with ``drift``), ``estimate`` (shape
``(1,)``), ``squared_error`` (of the estimate against that truth, wrapped into ``(-pi, pi]`` on a circle),
``holevo_variance`` (the posterior's ``|E e^{i phi}|^-2 - 1`` on a circle, ``inf`` for the uniform prior; its
variance on a box), ``outcome`` (-1 after reset), ``probes_used``, ``resource_used``, ``resource_left``,
``multiplier`` and ``control`` (the last probe's ``r`` and ``c``, after any cap), ``capped`` (the last probe asked
for more than was left and was cut to it), ``log_evidence`` (the log predictive probability of the last outcome:
summed over an episode, the log evidence of the data).

## Limits
``env.unwrapped.limits(total)`` gives the RMSE limits after spending ``total`` (computed by code,
docs/design.md §17): ``"heisenberg"``, the pi-corrected Heisenberg limit ``pi / total``; ``"sql"``, the standard
quantum limit ``1 / sqrt(total)``; ``"fisher_rate"``, ``1 / sqrt(total F*)`` with ``F*`` the best Fisher
information per unit resource, the asymptotic bound with loss or dephasing (e.g. ``Var >= 2e / (T2 T)`` for
exponential dephasing on a time budget). ``env.unwrapped.posterior`` is the exact posterior (read it, never write
it): belief-aware agents use it.

## Arguments
Every kwarg is checked, never coerced: a wrong type raises ``TypeError``, a wrong value ``ValueError``, each
naming the kwarg.

{arguments}

## Version History
- v0 (2026-12-24): the first version.
- v0 (2026-12-25): ``drift`` and ``filter_drift`` (a parameter that walks, per unit resource; docs/design.md §18);
  without them every number is as before."""

#: What both cards say of the observation's ladder and the action.
ACTION_CARD = """``Box(-1, 1, (2,), float32)``. ``a_0`` sets the multiplier on a log scale,
``r = r_min (r_max / r_min)^((a_0 + 1) / 2)`` (rounded to a whole number of passes), ``a_1`` the control phase:
``c = pi a_1`` (``action="absolute"``, the default) or ``c = pi / 2 - r estimate + pi a_1`` wrapped into
``(-pi, pi]`` (``action="relative"``: ``a_1 = 0`` probes the fringe's steepest point at the estimate). A NaN,
infinite, out-of-range or wrongly shaped action raises ``ValueError``, one that is not real
numbers ``TypeError``; nothing is clipped. ``env.unwrapped.engine.actions_of(r, c)`` is the inverse map."""


class _ResourceSpaces:
    """Config, engine and spaces common to the single and vector resource envs; ``family_name`` names the family
    (:data:`~interferometer_gym.resource_families.RESOURCE_FAMILY_SPECS`)."""

    family_name: ClassVar[str | None] = None
    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.family_name is None:  # the family-less bases
            return
        for placeholder, section in (("{card_end}", RESOURCE_CARD_END), ("{action}", ACTION_CARD),
                                     ("{arguments}", resource_arguments_card(cls.family_name))):
            if cls.__doc__ and placeholder in cls.__doc__:
                cls.__doc__ = cls.__doc__.replace(placeholder, textwrap.indent(section.rstrip(), "    ").lstrip())
        cls.__signature__ = resource_signature(cls.family_name, vector=issubclass(cls, VectorEnv))

    def _configure(self, kwargs: dict[str, Any]) -> ResourceConfig:
        user = self.family_name == USER_MODEL
        owner = f"{USER_RESOURCE_ENV_ID} with a ResourceModel" if user else type(self).__name__
        self.config = ResourceConfig.of(self.family_name, owner=owner, **kwargs)
        return self.config

    def _setup(self, n_envs: int, config: ResourceConfig) -> None:
        self.render_mode = None
        self.engine = ResourceEngine(config, n_envs)
        low, high = resource_observation_bounds(config)
        self._single_observation_space = spaces.Box(low, high, dtype=np.float32)
        self._single_action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)

    @property
    def posterior(self) -> FourierPosterior | GridPosterior:
        """The exact posterior of every row (read-only use: belief-aware agents read it; never the truth)."""
        return self.engine.posterior

    def limits(self, total: Any) -> dict[str, np.ndarray]:
        """The RMSE limits after spending ``total`` (see the card's ``## Limits``)."""
        return self.engine.limits(total)


class ResourceEnv(_ResourceSpaces, _SingleLoop, gym.Env):
    """The single resource env; its families are the subclasses :class:`MultiPassMZEnv` and :class:`RamseyEnv`."""

    def __init__(self, **kwargs: Any):
        self._init_single(self._configure(kwargs))

    def render(self):  # no render modes
        return None


class _ResourceVectorEnv(_ResourceSpaces, _VectorLoop, VectorEnv):
    metadata: ClassVar[dict[str, Any]] = {**_ResourceSpaces.metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 **kwargs: Any):
        self._init_vector(num_envs, autoreset_mode, kwargs)

    def render(self):
        return None


class MultiPassMZEnv(ResourceEnv):
    """
    ## Description
    Estimation of a phase ``phi`` on the full circle ``[0, 2 pi)`` (uniform prior) by single photons that each pass
    through it ``k`` times (Higgins et al., Nature 450, 393 (2007)). Each probe chooses ``k`` in ``1..max_passes``
    and a control phase ``c``: ``P(0 | phi, k, c) = T^k (1 + V cos(k phi + c)) / 2``, ``P(1) = T^k (1 - V cos(k phi +
    c)) / 2``, and the photon is lost (outcome 2: it spends its ``k`` passes and carries no information) with
    ``P = 1 - T^k`` (``V`` = ``visibility``, ``T`` = ``transmission`` per pass). The resource is the total number of
    passes, up to ``budget``. With many passes a probe is ``k`` times as sensitive but knows ``k phi`` only modulo
    ``2 pi`` (aliasing): the order of probes matters, and the RMSE can approach the Heisenberg limit ``pi / N``.

    The posterior is exact: a trigonometric polynomial kept as its circular moments ``E e^{i n phi}``
    (docs/design.md §17). The estimate is the circular mean, the loss the wrapped squared error (docs/design.md §16).

    ## Observation Space
    ``Box(float32, (2 + 2 L,))``: ``[resource used / budget, resource left / budget, Re E e^{i m phi} for each m of
    the ladder, then Im E e^{i m phi} for each m]``, the ladder ``m = 1, 2, 4, ...`` up to ``max_passes`` (at most 12
    entries, the largest); every entry lies in ``[0, 1]`` or ``[-1, 1]``. The moment at
    ``m`` tells how well ``m phi`` is known: what a policy needs against aliasing.

    ## Action Space
    {action} Here ``r_min = 1`` and ``r_max = max_passes`` (whatever the budget: a probe
    asking for more than is left is capped).

    ## Rewards
    ``reward="log_spread"`` (the one reward): ``M = log max(1 - |E e^{i phi}|, 1e-12)``, the log circular variance;
    each probe's reward is ``M_before - M_after``, so the return is ``-M_N``.

    ## Starting State
    ``phi`` is drawn uniformly from ``[0, 2 pi)`` with ``self.np_random``, or fixed by
    ``reset(options={"true_phase": [phi]})``. The posterior starts uniform.

    {card_end}
    """

    family_name = "MultiPassMZ"


class RamseyEnv(ResourceEnv):
    """
    ## Description
    Frequency estimation of a dephasing qubit by Ramsey sequences (NV centres, trapped ions, superconducting
    qubits). ``omega`` is uniform in ``omega_range`` (``[0, 1)``). Each shot chooses an evolution time ``t`` in
    ``(0, t_max]`` and a phase ``c``: ``P(0 | omega, t, c) = (1 + exp(-(t / T2)^beta) cos(omega t + c)) / 2`` with
    ``beta`` 1 (``decay="exponential"``) or 2 (``"gaussian"``). The resource is the total evolution time plus a
    per-shot ``overhead`` (``resource="time"``) or the number of shots (``"shots"``), up to ``budget``.
    ``interferometer_gym.resource_families.RAMSEY_PRESETS`` holds the settings of qsensoropt's and Fiderer et al.'s
    NV-centre examples (``1/T2`` in {0, 0.01, 0.1}; 24 / 128 / 512 shots or a total time of 128 / 1024 / 2560).

    The posterior is a grid of ``n_grid`` cell centres, fine enough to resolve the fastest fringe (docs/design.md
    §17); the estimate is its mean, the loss the squared error. The ``true_phase`` reset option and info entry hold
    ``omega``.

    ## Observation Space
    ``Box(float32, (4 + 2 L,))``: ``[resource used / budget, resource left / budget, 2 (mean - low) / width - 1,
    log(std / width), Re E e^{i t (omega - mean)} for each t of the ladder, then the Im parts]``, the ladder
    ``t = t_max / 2^l`` down to ``t_min`` (at most 12, ascending). The log std is floored at ``log 1e-6``.

    ## Action Space
    {action} Here ``r = t``, from ``t_min`` to ``t_max``.

    ## Rewards
    ``reward="log_spread"`` (the one reward): ``M = log max(Var omega, 1e-12)``; each shot's reward is
    ``M_before - M_after``.

    ## Starting State
    ``omega`` is drawn uniformly from ``omega_range`` with ``self.np_random``, or fixed by
    ``reset(options={"true_phase": [omega]})``. The posterior starts uniform.

    {card_end}
    """

    family_name = "Ramsey"


class UserResourceEnv(ResourceEnv):
    """``gymnasium.make("interferometer_gym:Interferometer-v1", model=M)`` for ``M`` an instance of a user subclass of
    ``interferometer_gym.resource_families.ResourceModel``: the resource env of that model, as ``MultiPassMZ-v0`` and
    ``Ramsey-v0`` are of theirs (the same engine, exact posterior, observation, action, rewards, info, limits and
    agents; docs/design.md §17, docs/own-interferometer.md §6). Its card is ``Interferometer-v1``'s
    (docs/envs/Interferometer-v1.md, section "A model that chooses its resource").

    ## Arguments
    {arguments}
    """

    family_name = USER_MODEL


def _vector_class(single: type) -> type:
    name = single.__name__.removesuffix("Env") + "VectorEnv"
    card = vector_card(single).replace("one particle-filter call per step", "one compiled posterior update per step")
    return type(name, (_ResourceVectorEnv,), {"family_name": single.family_name, "__doc__": card,
                                              "__module__": single.__module__})


MultiPassMZVectorEnv = _vector_class(MultiPassMZEnv)
RamseyVectorEnv = _vector_class(RamseyEnv)
UserResourceVectorEnv = _vector_class(UserResourceEnv)
