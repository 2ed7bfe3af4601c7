"""interferometer_gym: Gymnasium environments for adaptive Bayesian quantum phase estimation.

Importing the package registers ``Interferometer-v0`` (any :class:`~interferometer_gym.physics.InterferometerModel`)
and the presets of the family table, ``MZ-v0`` and ``FourArm-v0`` (``gymnasium.make("interferometer_gym:FourArm-v0")``
imports it for you), each also at its later env versions (``families.ENV_VERSIONS``: ``FourArm-v1``, the robust
filter, is the id to benchmark on; v0 is the paper's; ``MZ-v2`` adds circular statistics on MZ's full range); and the
resource families ``MultiPassMZ-v0`` and ``Ramsey-v0``, whose probes choose how much resource they spend
(``resource_families``; ``Interferometer-v1`` makes the resource env of a user's ``ResourceModel``); and the
tracking tasks ``MZTrack-v0`` and ``FourArmTrack-v0``, whose truth drifts
(``families.TRACKING_TASKS``).
"""

from gymnasium.envs.registration import register, registry

from .families import (
    ENV_VERSIONS,
    FAMILY_SPECS,
    GENERAL_VERSIONS,
    TRACKING_TASKS,
    env_class_name,
    versioned_id,
    versions_of,
)
from .resource_families import RESOURCE_FAMILY_SPECS

__version__ = "0.1.0"

#: The env ids of the shipped families (the presets) at v0, the paper's; ``Interferometer-v0`` takes a user model.
ENV_IDS = tuple(spec.env_id for spec in FAMILY_SPECS.values())
#: The env id of the general env (any model).
GENERAL_ENV_ID = "Interferometer-v0"
#: The preset ids at every version (v0's first), e.g. for command-line choices.
VERSIONED_ENV_IDS = tuple(env_id for spec in FAMILY_SPECS.values() for env_id in spec.env_ids)
#: The general env's id at every version.
GENERAL_ENV_IDS = tuple(versioned_id("Interferometer", version) for version in GENERAL_VERSIONS)
#: The single-env class of every env id the package registers: the general env and the presets, each at its
#: versions (``families.versions_of``; ``MZ-v2`` alone at v2).
_ENV_CLASSES = {versioned_id(name, version): env_class_name(name, version) for version in ENV_VERSIONS
                for name in ("Interferometer", *FAMILY_SPECS) if version in versions_of(name)}
#: Every probe-count env id the package registers with Gymnasium (``Interferometer-v0``, ``MZ-v0``, ...,
#: ``FourArm-v1``, ``MZ-v2``).
REGISTERED_ENV_IDS = tuple(_ENV_CLASSES)
#: The env ids of the resource families (``MultiPassMZ-v0``, ``Ramsey-v0``: probes that choose their resource).
RESOURCE_ENV_IDS = tuple(spec.env_id for spec in RESOURCE_FAMILY_SPECS.values())
_ENV_CLASSES.update({spec.env_id: f"{spec.name}Env" for spec in RESOURCE_FAMILY_SPECS.values()})
#: The env ids of the tracking tasks (``MZTrack-v0``, ``FourArmTrack-v0``: a drifting truth, docs/design.md §18).
TRACKING_ENV_IDS = tuple(task.env_id for task in TRACKING_TASKS.values())
_ENV_CLASSES.update({task.env_id: f"{task.name}Env" for task in TRACKING_TASKS.values()})

for _id, _cls in _ENV_CLASSES.items():
    if _id not in registry:
        register(
            id=_id,
            entry_point=f"interferometer_gym.envs:{_cls}",
            vector_entry_point=f"interferometer_gym.envs:{_cls.removesuffix('Env')}VectorEnv",
        )
