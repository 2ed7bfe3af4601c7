"""interferometer_gym: Gymnasium environments for adaptive Bayesian quantum phase estimation.

Importing the package registers ``Interferometer-v0`` (any :class:`~interferometer_gym.physics.InterferometerModel`)
and the presets of the family table, ``MZ-v0`` and ``FourArm-v0`` (``gymnasium.make("interferometer_gym:FourArm-v0")``
imports it for you).
"""

from gymnasium.envs.registration import register, registry

from .families import FAMILY_SPECS

__version__ = "0.1.0"

#: The env ids of the shipped families (the presets); ``Interferometer-v0`` takes a user model.
ENV_IDS = tuple(spec.env_id for spec in FAMILY_SPECS.values())
#: The env id of the general env (any model).
GENERAL_ENV_ID = "Interferometer-v0"

for _id, _cls in ((GENERAL_ENV_ID, "InterferometerEnv"), *((s.env_id, s.env_class) for s in FAMILY_SPECS.values())):
    if _id not in registry:
        register(
            id=_id,
            entry_point=f"interferometer_gym.envs:{_cls}",
            vector_entry_point=f"interferometer_gym.envs:{_cls.removesuffix('Env')}VectorEnv",
        )
