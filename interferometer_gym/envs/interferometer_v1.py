"""``Interferometer-v1``'s classes: a user's ``InterferometerModel`` makes the probe-count env (``InterferometerEnv``
at v1, the robust filter), a user's ``ResourceModel`` the resource env of that model (``UserResourceEnv``,
docs/design.md §17): ``gymnasium.make`` and ``make_vec`` of the one id dispatch on the model's type."""

from __future__ import annotations

import textwrap
from typing import Any

from ..physics import InterferometerModel
from ..resource_families import ResourceModel
from .base import InterferometerEnv, InterferometerVectorEnv, vector_card
from .config import USER_MODEL, EnvConfig
from .resource_config import ResourceConfig, resource_arguments_card
from .resource_envs import UserResourceEnv, UserResourceVectorEnv

__all__ = ["InterferometerV1Env", "InterferometerV1VectorEnv"]


#: What ``Interferometer-v1``'s card says of a ``ResourceModel`` (after its Description), and its version entry.
RESOURCE_MODEL_CARD = """## A model that chooses its resource (v1)
``model=`` may instead be an instance of a subclass of ``interferometer_gym.resource_families.ResourceModel``: a
probe that also chooses how much resource it spends (a photon's passes through the phase, a qubit's evolution time;
docs/own-interferometer.md §6). ``gymnasium.make`` and ``make_vec`` then give the resource env of that model
(``UserResourceEnv``, ``UserResourceVectorEnv``), as ``MultiPassMZ-v0`` and ``Ramsey-v0`` are the resource envs of
theirs: the same engine, exact posterior (the Fourier series on a circle, a grid on a box), observation, action
``(r, c)``, reward, info, episode end, ``env.unwrapped.limits(total)`` (from the model's Fisher information per
unit resource) and agents (the resource agents of ``baselines.make_agent``; ``evaluate_resource``); the cards of
those two describe them. The model declares its outcomes (``outcome_labels``, ``lost``: the outcome that carries
no information), the ``resources`` a budget may count (``"passes"``, ``"time"``, ``"shots"``, its default first),
whether the multiplier is whole (``integer``), its prior box ``[low, high]`` or circle (``circular``) and the
multipliers ``r_min`` to ``r_max`` the action maps to, and implements ``fringe(r) -> (a, b)``, ``P(d | phi, r, c) =
a_d(r) + b_d(r) cos(r phi + c)``: the declarations and the fringe are checked when the env is built, the fringe
again at every step (``ValueError`` naming the class and what is wrong). It takes these kwargs instead of those
under Arguments (a kwarg of the other kind of model raises ``TypeError`` naming it):

{arguments}

"""
RESOURCE_MODEL_VERSION = ("- v1 (2026-12-25): ``model=`` may be a ``ResourceModel`` (see \"A model that chooses its "
                          "resource\"); with an\n  ``InterferometerModel`` every number is as before.\n")


def _v1_card(card: str) -> str:
    """``Interferometer-v1``'s card: v0's with the section on a ``ResourceModel`` and its version entry."""
    section = RESOURCE_MODEL_CARD.format(arguments=resource_arguments_card(USER_MODEL))
    card = card.replace("    ## Observation Space", textwrap.indent(section, "    ") + "    ## Observation Space", 1)
    return card.replace("    ## Version History\n", "    ## Version History\n" + textwrap.indent(
        RESOURCE_MODEL_VERSION, "    "), 1)


def _resource_env_of(model: Any, kwargs: dict[str, Any]) -> bool:
    """Whether ``Interferometer-v1``'s ``model`` makes a resource env (a ``ResourceModel``) rather than a probe-count
    env; ``TypeError`` for a model of neither kind or a kwarg that only the other kind takes."""
    if model is None:
        return False  # InterferometerEnv names the missing model
    if not isinstance(model, (InterferometerModel, ResourceModel)):
        raise TypeError(f"model must be an instance of a subclass of interferometer_gym.physics.InterferometerModel "
                        f"(a probe of fixed cost, n_probes per episode) or interferometer_gym.resource_families."
                        f"ResourceModel (a probe that chooses its resource, a budget per episode), got "
                        f"{type(model).__name__}")
    resource = isinstance(model, ResourceModel)
    resource_kwargs = {f.name for f in ResourceConfig.settings(USER_MODEL)}
    probe_kwargs = set(EnvConfig.names(USER_MODEL))
    mine, theirs = (resource_kwargs, probe_kwargs) if resource else (probe_kwargs, resource_kwargs)
    other = sorted((set(kwargs) & theirs) - mine)
    if other:
        kind, other_kind = ("a ResourceModel", "an InterferometerModel")[::1 if resource else -1]
        raise TypeError(f"Interferometer-v1 with {kind} ({type(model).__name__}) takes no {other}: they are kwargs "
                        f"of {other_kind}; valid kwargs: {sorted(mine)}")
    return resource


class InterferometerV1Env(InterferometerEnv):
    __doc__ = _v1_card(InterferometerEnv.__doc__)
    version = 1

    def __new__(cls, model: Any = None, **kwargs: Any) -> Any:
        """A ``ResourceModel`` makes the resource env of that model (see its card); anything else this env."""
        if _resource_env_of(model, kwargs):
            return UserResourceEnv(model=model, **kwargs)
        return super().__new__(cls)


class InterferometerV1VectorEnv(InterferometerVectorEnv):
    __doc__ = vector_card(InterferometerV1Env)
    version = 1

    def __new__(cls, num_envs: int = 1, model: Any = None, **kwargs: Any) -> Any:
        if _resource_env_of(model, kwargs):
            return UserResourceVectorEnv(num_envs, model=model, **kwargs)
        return super().__new__(cls)
