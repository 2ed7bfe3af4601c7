"""``baselines.load_agent`` and its helpers accept the env ids that ``gymnasium.make`` accepts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import baselines
from baselines.registry import pretrained_path, resolve_variant
from interferometer_gym.evaluation import agent_env_kwargs


@pytest.mark.parametrize("env_id", ["FourArm-v0", "MZ-v0"])
def test_prefixed_and_bare_ids_name_the_same_variant_and_file(env_id):
    prefixed = f"interferometer_gym:{env_id}"
    gym.make(prefixed)  # the spelling gymnasium takes
    assert resolve_variant(prefixed) == resolve_variant(env_id)
    assert resolve_variant(prefixed)["env_id"] == env_id
    assert pretrained_path("cem", prefixed) == pretrained_path("cem", env_id)


def test_load_agent_with_the_gym_make_id_acts_like_the_bare_one():
    bare = baselines.load_agent("cem", "FourArm-v0")
    prefixed = baselines.load_agent("cem", "interferometer_gym:FourArm-v0", update="likelihood")
    obs, _ = gym.make("interferometer_gym:FourArm-v0", **agent_env_kwargs(bare, "FourArm-v0")).reset(seed=2)
    np.testing.assert_array_equal(bare.predict(obs, deterministic=True)[0],
                                  prefixed.predict(obs, deterministic=True)[0])


@pytest.mark.parametrize("bad", ["other:FourArm-v0", "interferometer_gym:Nope-v0", "fourarm-v0"])
def test_other_prefixes_and_unknown_ids_raise_naming_the_valid_ones(bad):
    with pytest.raises(ValueError, match=r"unknown env id .*'FourArm-v0'.*interferometer_gym:"):
        baselines.load_agent("cem", bad)
