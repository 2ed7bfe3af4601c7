"""Gymnasium environments of interferometer_gym, registered on ``import interferometer_gym``.

Each id exists at each of its family's env versions (``families.ENV_VERSIONS``, ``FamilySpec.versions``):
``FourArmEnv`` is ``FourArm-v0``, its subclass ``FourArmV1Env`` (which changes only the class attribute ``version``)
``FourArm-v1``, ``MZV2Env`` ``MZ-v2``; likewise the vector classes. The resource families
(``resource_families.RESOURCE_FAMILY_SPECS``) start at v0: ``MultiPassMZEnv`` is ``MultiPassMZ-v0``, ``RamseyEnv``
``Ramsey-v0``; ``InterferometerV1Env`` (``Interferometer-v1``) makes a ``UserResourceEnv`` of a user's
``ResourceModel`` (``envs/interferometer_v1.py``). The tracking tasks (``families.TRACKING_TASKS``) subclass the
class of the family version they run on: ``MZTrackEnv`` is ``MZTrack-v0``, ``FourArmTrackEnv`` ``FourArmTrack-v0``.
"""

from .base import InterferometerEnv, InterferometerVectorEnv
from .fourarm import FourArmEnv, FourArmV1Env, FourArmV1VectorEnv, FourArmVectorEnv
from .interferometer_v1 import InterferometerV1Env, InterferometerV1VectorEnv
from .mz import MZEnv, MZV1Env, MZV1VectorEnv, MZV2Env, MZV2VectorEnv, MZVectorEnv
from .resource_envs import (
    MultiPassMZEnv,
    MultiPassMZVectorEnv,
    RamseyEnv,
    RamseyVectorEnv,
    UserResourceEnv,
    UserResourceVectorEnv,
)
from .tracking import FourArmTrackEnv, FourArmTrackVectorEnv, MZTrackEnv, MZTrackVectorEnv

__all__ = [
           "FourArmEnv",
           "FourArmTrackEnv",
           "FourArmTrackVectorEnv",
           "FourArmV1Env",
           "FourArmV1VectorEnv",
           "FourArmVectorEnv",
           "InterferometerEnv",
           "InterferometerV1Env",
           "InterferometerV1VectorEnv",
           "InterferometerVectorEnv",
           "MZEnv",
           "MZTrackEnv",
           "MZTrackVectorEnv",
           "MZV1Env",
           "MZV1VectorEnv",
           "MZV2Env",
           "MZV2VectorEnv",
           "MZVectorEnv",
           "MultiPassMZEnv",
           "MultiPassMZVectorEnv",
           "RamseyEnv",
           "RamseyVectorEnv",
           "UserResourceEnv",
           "UserResourceVectorEnv",
]
