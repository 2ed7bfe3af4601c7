"""``MZTrack-v0`` and ``FourArmTrack-v0``: tracking a drifting phase (docs/design.md §18).

Each is a shipped family at one of its env versions (``families.TRACKING_TASKS``) with a truth that drifts and long
episodes: a subclass of that version's class that names its task, so that its config (``EnvConfig.task``), id,
defaults and card are the task's; the physics, the spaces and the filter are the family's.
"""

from __future__ import annotations

from ..families import FAMILY_SPECS, TRACKING_TASKS
from ..pcrb import qfi_steady_state
from .base import vector_card
from .fourarm import FourArmEnv, FourArmV1Env, FourArmV1VectorEnv
from .mz import MZEnv, MZV2Env, MZV2VectorEnv

__all__ = ["FourArmTrackEnv", "FourArmTrackVectorEnv", "MZTrackEnv", "MZTrackVectorEnv"]


def tracking_card(task_name: str, family_class: type) -> str:
    """The card of a tracking task: its own section, then the card of the family it runs on (filled for the task:
    its arguments' defaults and its version history)."""
    task = TRACKING_TASKS[task_name]
    base = f"{task.family}-v{task.version}"
    limit = qfi_steady_state(FAMILY_SPECS[task.family].at(None), task.drift)
    return f"""
    ## Tracking task
    ``{task.env_id}`` is ``{base}`` with a truth that drifts: after each probe every true phase takes a step of a
    Gaussian random walk of standard deviation ``drift`` (default ``{task.drift}`` rad per probe; wrapped on a circle,
    reflected at the edges of a box), and the filter follows it by the same walk (``filter_drift=None``). Episodes
    have ``n_probes={task.n_probes}`` probes. The metric is the tracking loss: the mean over the probes after a
    burn-in of ``{task.burn_in}`` of ``info["qloss"]``, the squared (wrapped, on a circle) error of the current
    estimate against the current truth. Its limit is the steady state of the posterior Cramer-Rao bound of a random
    walk (Tichavsky, Muravchik, Nehorai, IEEE TSP 46, 1386 (1998)), ``J = (J^-1 + Q)^-1 + F`` with ``Q`` the walk's
    covariance and ``F`` the per-probe quantum Fisher information; for one phase ``J = (F + sqrt(F^2 + 4 F / q)) / 2``.
    The error is measured after the truth's step, so the limit is ``Tr J^-1 + Tr Q``: at the default drift
    ``{limit.predicted:.4g}`` rad^2 (``Tr J^-1 = {limit.bound:.4g}``; ``interferometer_gym.pcrb.qfi_steady_state``,
    docs/tracking.md for the agents against it). ``filter_drift=0`` is the static filter, which ignores the drift
    and loses lock. ``reward="tracking"`` gives each probe minus its tracking loss. Everything below is
    ``{base}``'s card.
    {family_class.card_template}"""


class MZTrackEnv(MZV2Env):
    __doc__ = tracking_card("MZTrack", MZEnv)
    task = "MZTrack"


class FourArmTrackEnv(FourArmV1Env):
    __doc__ = tracking_card("FourArmTrack", FourArmEnv)
    task = "FourArmTrack"


class MZTrackVectorEnv(MZV2VectorEnv):
    __doc__ = vector_card(MZTrackEnv)
    task = "MZTrack"


class FourArmTrackVectorEnv(FourArmV1VectorEnv):
    __doc__ = vector_card(FourArmTrackEnv)
    task = "FourArmTrack"
