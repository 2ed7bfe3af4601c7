"""The env config (interferometer_gym.envs.config): one declaration of every env kwarg, read by the envs, their
signatures and cards, and the agent/env compatibility check."""

from __future__ import annotations

import inspect
import re
from dataclasses import FrozenInstanceError, fields

import gymnasium as gym
import numpy as np
import pytest

import interferometer_gym
from interferometer_gym.envs.config import (
    AGENT_CHECKS,
    ENV_KINDS,
    ROLES,
    USER_MODEL,
    EnvConfig,
    agent_mismatches,
    env_config_of_id,
)
from interferometer_gym.envs.engine import REWARDS, Reward, rewards_card
from interferometer_gym.families import env_class_name, versions_of

#: One value per field that its check refuses, and the error type.
BAD_VALUES = {
    "model": (5, TypeError), "low": (float("nan"), ValueError), "high": ("top", TypeError),
    "control_low": (float("inf"), ValueError), "control_high": ([1.0, None], TypeError),
    "n_probes": (0, ValueError), "phase_range": ("quarter", ValueError), "reward": ("Trace", ValueError),
    "observation": ("pixels", ValueError), "action": (True, ValueError), "truth_margin": (-0.1, ValueError),
    "update": ("magic", ValueError), "device": (3, ValueError), "visibility": (1.5, ValueError),
    "n_particles": (1, ValueError), "particles": ("sobol", ValueError), "resample": ("no", ValueError),
    "update_options": ("abc", TypeError), "max_memory_bytes": (0, ValueError), "render_mode": ("human", ValueError),
    "drift": (-0.1, ValueError), "filter_drift": (float("nan"), ValueError),
}
ENV_FIELDS = [f for f in fields(EnvConfig) if f.name not in EnvConfig.IDENTITY]


def env_classes(kind):
    for version in versions_of(kind):
        for suffix in ("Env", "VectorEnv"):
            yield getattr(interferometer_gym.envs, env_class_name(kind, version).removesuffix("Env") + suffix)


def test_every_field_declares_role_check_and_doc():
    assert {f.name for f in ENV_FIELDS} == set(BAD_VALUES)
    for f in ENV_FIELDS:
        assert f.metadata["role"] in ROLES and f.metadata["agent_check"] in AGENT_CHECKS, f.name
        assert callable(f.metadata["check"]), f.name
        assert f.metadata["doc"] or f.metadata["card"], f.name


@pytest.mark.parametrize("name", sorted(BAD_VALUES))
def test_each_fields_check_refuses_a_bad_value_naming_it(name):
    value, error = BAD_VALUES[name]
    kind = next(k for k in ENV_KINDS if name in EnvConfig.names(k))
    with pytest.raises(error, match=name):
        EnvConfig.of(kind, **{name: value})


def test_unknown_kwargs_are_refused_listing_the_valid_ones():
    with pytest.raises(TypeError, match=r"FourArmEnv got unknown kwarg\(s\) \['phase_range'\]; valid kwargs: \["):
        gym.make("FourArm-v0", phase_range="half")
    with pytest.raises(TypeError, match=r"unknown kwarg\(s\) \['visibility'\]"):
        EnvConfig.of(USER_MODEL, visibility=0.9)


def test_the_config_is_frozen_and_what_the_env_was_built_with():
    env = gym.make("MZ-v1", phase_range="half", n_particles=300).unwrapped
    config = env.config
    assert (config.kind, config.version, config.env_id) == ("MZ", 1, "MZ-v1")
    assert config.given() == {"phase_range": "half", "n_particles": 300}
    assert config.to_dict() == {"env_id": "MZ-v1", "env_kwargs": {"phase_range": "half", "n_particles": 300}}
    assert config == env_config_of_id("interferometer_gym:MZ-v1", phase_range="half", n_particles=300)
    assert env.variant.n_particles == 300 and env.variant.family.phase_range == "half"
    with pytest.raises(FrozenInstanceError):
        config.n_probes = 3
    assert gym.make("FourArm-v0").unwrapped.config.phase_range is None  # not a FourArm kwarg


@pytest.mark.parametrize("kind", ENV_KINDS)
def test_signatures_are_the_configs(kind):
    for cls in env_classes(kind):
        params = inspect.signature(cls).parameters
        vector = issubclass(cls, gym.vector.VectorEnv)
        names = [n for n in params if n not in ("num_envs", "autoreset_mode")]
        assert names == EnvConfig.names(kind), cls
        assert {n: params[n].default for n in names} == EnvConfig.defaults(kind)
        assert ("num_envs" in params) == vector == ("autoreset_mode" in params)


def card_arguments(card: str) -> dict[str, str]:
    """The ``- ``name`` (default)`` entries of a card's ``## Arguments`` section: name -> shown default."""
    section = card.split("## Arguments", 1)[1].split("## Version History", 1)[0]
    return dict(re.findall(r"^\s*- ``(\w+)`` \(([^)]*(?:\([^)]*\))?[^)]*)\)", section, flags=re.M))


@pytest.mark.parametrize("kind", ENV_KINDS)
def test_the_cards_argument_lists_are_the_config(kind):
    for cls in env_classes(kind):
        shown = card_arguments(cls.__doc__)
        assert list(shown) == EnvConfig.names(kind), cls
        for f in EnvConfig.settings(kind):
            assert shown_value(shown[f.name]) == f.default, (cls, f.name, shown[f.name])


def shown_value(text: str):
    """The default a card shows, as a value: ``"trace"``, 1000, ``2**32``, ``-pi``; "required" is None."""
    first = text.split(",")[0].replace("``", "").strip()
    return None if first == "required" else eval(first.replace("pi", "np.pi"), {"np": np})  # the card's own text


def test_agent_mismatches_refuse_the_variant_and_modes_and_warn_on_the_episode():
    env = {"env_id": "FourArm-v1", "update": "likelihood", "device": "ideal", "phase_range": "half",
           "observation": "log", "action": "relative", "n_probes": 100, "reward": "log_trace"}
    assert agent_mismatches({**env, "env_id": "interferometer_gym:FourArm-v1"}, env) == ([], [])
    # another version of the id acts (the same spaces), with a warning: it was not trained on this env
    assert agent_mismatches({**env, "env_id": "interferometer_gym:FourArm-v0"}, env) == (
        [], ["env_id: made for 'FourArm-v0', env has 'FourArm-v1'"])
    assert agent_mismatches(env, {**env, "env_id": "FourArm-v0"})[1] == ["env_id: made for 'FourArm-v1', env has "
                                                                         "'FourArm-v0'"]
    assert agent_mismatches({**env, "reward": "trace"}, env) == ([], [])  # the reward is not compared
    refused, warned = agent_mismatches({**env, "update": "learned", "observation": "raw", "n_probes": 30,
                                        "n_particles": 5}, env)
    assert refused == ["observation: made for 'raw', env has 'log'",
                       "update: made for 'learned', env has 'likelihood'"]
    assert warned == ["n_probes: made for 30, env has 100"]
    assert agent_mismatches({"env_id": "MZ-v0"}, env)[0] == ["env_id: made for 'MZ-v0', env has 'FourArm-v1'"]
    assert agent_mismatches({}, env) == ([], [])  # an agent that claims nothing


def test_a_user_model_config_keeps_its_model():
    model = interferometer_gym.physics.MachZehnder()
    env = gym.make("Interferometer-v1", model=model, low=0.0, high=np.pi).unwrapped
    assert env.config.model is model and env.config.kind == USER_MODEL
    assert env.config.to_dict()["env_kwargs"]["model"] == model.name


def test_adding_a_reward(monkeypatch):
    """docs/design.md §6.6: a reward is one entry of REWARDS; the check, the engine and the card read the table."""
    def log_width(engine):  # log of the summed standard deviations
        return np.log(np.sqrt(np.diagonal(engine.belief.covariance, axis1=1, axis2=2)).sum(axis=1))

    monkeypatch.setitem(REWARDS, "log_width", Reward(log_width, "``M = log sum_i std_i``."))
    env = gym.make("MZ-v1", reward="log_width", n_probes=4, n_particles=200)
    env.reset(seed=1)
    first = log_width(env.unwrapped.engine)[0]
    total = sum(env.step(np.array([0.3], dtype=np.float32))[1] for _ in range(4))
    assert total == pytest.approx(first - log_width(env.unwrapped.engine)[0], abs=1e-12)
    assert '- ``"log_width"``: ``M = log sum_i std_i``.' in rewards_card(REWARDS)
    with pytest.raises(ValueError, match="unknown reward 'log_width'"):
        monkeypatch.delitem(REWARDS, "log_width")
        gym.make("MZ-v1", reward="log_width")
