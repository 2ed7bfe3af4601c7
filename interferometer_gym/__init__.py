"""interferometer_gym: Gymnasium environments for adaptive Bayesian quantum phase estimation.

Importing the package registers ``MZ-v0`` and ``FourArm-v0`` (``gymnasium.make("interferometer_gym:FourArm-v0")``
imports it for you).
"""

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

ENV_IDS = ("MZ-v0", "FourArm-v0")

for _id, _cls in (("MZ-v0", "MZ"), ("FourArm-v0", "FourArm")):
    if _id not in registry:
        register(
            id=_id,
            entry_point=f"interferometer_gym.envs:{_cls}Env",
            vector_entry_point=f"interferometer_gym.envs:{_cls}VectorEnv",
        )
