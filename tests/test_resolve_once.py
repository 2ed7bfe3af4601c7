"""An env id is resolved once, into its config, and that config travels (issue 33, item 8).

The public entries take the id string (``evaluate``, ``rollout_info``, ``evaluate_tracking``, the registry's
``load_agent``, ``make_agent`` and ``resolve_agent``); each parses it once, into an ``EnvConfig``, and the truth set,
the variant, the agent checks and the rollouts' envs read that config. :func:`resolutions` records every entry into
the id parsers of ``families.py`` and ``envs/config.py`` that is not made from inside another: one per public call.
That the results are those recorded before is ``tests/test_bit_identity.py``'s
(``test_the_evaluator_fixtures_are_those_recorded``).
"""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest

from baselines.registry import load_agent, make_agent, resolve_agent
from interferometer_gym import families
from interferometer_gym.envs import config
from interferometer_gym.evaluation import (
    EVALUATION_SEED,
    describe_variant,
    evaluate,
    evaluate_tracking,
    protocol_truths,
    resource,
    rollout_info,
)
from interferometer_gym.evaluation.compat import resolve_env

#: The functions that resolve an env id string through the family and task tables (``bare_env_id``,
#: ``unversioned_id`` and ``env_version`` only spell an id: comparing two ids, or naming a shipped file, uses them).
PARSERS = {families: ("family_of_env", "tracking_task"), config: ("env_kind", "env_config_of_id")}
ENV_ID = "interferometer_gym:FourArm-v1"  # the prefixed spelling of gym.make


class LogAgent:
    """Acts in the log observation and relative action modes (which its metadata records): the offset 0."""

    def __init__(self, env_id: str = "FourArm-v1"):
        self.metadata = {"env_id": env_id, "observation": "log", "action": "relative"}

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros((np.asarray(obs).shape[0], 3), dtype=np.float32), state


class ZeroAgent:
    """A resource agent: the action 0 at every probe."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        return np.zeros((np.asarray(obs).shape[0], 2), dtype=np.float32), state


@pytest.fixture
def resolutions(monkeypatch):
    """The names of the parsers entered from outside any parser, in call order, while the test runs: every
    module of the two packages that holds one by name sees the recording one."""
    calls: list[str] = []
    depth = [0]

    def recording(name, function):
        def parser(*args, **kwargs):
            if depth[0] == 0:
                calls.append(name)
            depth[0] += 1
            try:
                return function(*args, **kwargs)
            finally:
                depth[0] -= 1
        return parser

    for owner, names in PARSERS.items():
        for name in names:
            original = getattr(owner, name)
            wrapped = recording(name, original)
            for module in list(sys.modules.values()):
                if getattr(module, "__name__", "").startswith(("interferometer_gym", "baselines")) \
                        and getattr(module, name, None) is original:
                    monkeypatch.setattr(module, name, wrapped)
    return calls


def test_evaluate_resolves_the_id_once(resolutions):
    results = evaluate(LogAgent(), ENV_ID, {"n_particles": 16}, n_truths=2, repetitions=2, n_probes=4)
    assert resolutions == ["env_config_of_id"]
    assert results["env"] == "FourArm-v1"
    assert results["variant"]["env_kwargs"] == {"n_particles": 16, "observation": "log", "action": "relative"}


def test_rollout_info_resolves_the_id_once(resolutions):
    truths = protocol_truths("FourArm-v1", "core")[:2]
    resolutions.clear()
    rollout_info(LogAgent(), ENV_ID, {"n_particles": 16}, truths, 1, EVALUATION_SEED, n_probes=3)
    assert resolutions == ["env_config_of_id"]


def test_evaluate_tracking_resolves_the_id_once(resolutions):
    evaluate_tracking(LogAgent("FourArmTrack-v0"), "interferometer_gym:FourArmTrack-v0", n_episodes=2,
                      n_probes=5, burn_in=2, env_kwargs={"n_particles": 16})
    assert resolutions == ["env_config_of_id"]


def test_the_registry_resolves_the_id_once(resolutions):
    load_agent("cem", ENV_ID)
    assert resolutions == ["env_config_of_id"]
    env = gym.make(ENV_ID, observation="log_clock", action="relative")  # the shipped CEM's modes
    resolutions.clear()
    make_agent("cem", env)  # the env's own config: no id is parsed
    assert resolutions == []


def test_resolve_agent_resolves_the_id_once(resolutions):
    """The command lines' entry: the shipped file, the agent's check and the mismatch warning read one config."""
    variant = {"update": "likelihood", "device": "ideal"}
    with pytest.warns(UserWarning, match="n_probes: made for 100, env has 12"):
        resolve_agent("cem", ENV_ID, variant, {"n_particles": 64}, n_probes=12)
    assert resolutions == ["env_config_of_id"]


def test_resolve_agent_takes_an_env_kwarg_that_repeats_a_variant_kwarg():
    """``scripts/reproduce_paper.py`` names the phase range in both; the env kwarg counts, as in the env."""
    variant = {"update": "likelihood", "device": "ideal", "phase_range": "full"}
    agent = resolve_agent("cem", "MZ-v0", variant, {"phase_range": "full"})
    assert agent.metadata["env_id"] == "MZ-v0"


def test_resolve_agent_loads_the_variants_agent_for_an_env_of_another_device():
    """The agent is the variant's (the shipped file is named by it); the env kwargs make the evaluated env, which
    the warning compares (``reproduce_paper.py`` runs the ideal device's CEM on the imperfect device)."""
    with pytest.warns(UserWarning, match="device"):
        agent = resolve_agent("cem", "FourArm-v0", {"update": "likelihood"}, {"device": "imperfect"})
    assert agent.metadata["device"] == "ideal"


def test_a_resource_results_file_resolves_the_id_once(monkeypatch):
    """The resource evaluation resolves the id it is given once, into its ResourceConfig (the protocol's tasks are
    resolved from their own table entries)."""
    given = []
    original = resource.resource_config
    monkeypatch.setattr(resource, "resource_config",
                        lambda env_id, env_kwargs=None: (given.append(env_id), original(env_id, env_kwargs))[1])
    results = resource.resource_results(lambda env, seed: ZeroAgent(), "interferometer_gym:MultiPassMZ-v0",
                                        {"budget": 16}, agent_name="zero", n_episodes=2)
    assert given.count("interferometer_gym:MultiPassMZ-v0") == 1
    assert results["env"] == "MultiPassMZ-v0" and results["task"] is None


def test_a_resolved_config_travels_as_it_is():
    """The config resolve_env gives is the env's own (the agent's modes in it), and the functions that take an id
    take it instead, without env_kwargs."""
    resolved, env_kwargs = resolve_env(LogAgent(), ENV_ID, {"n_particles": 16})
    assert resolved == gym.make(ENV_ID, **env_kwargs).unwrapped.config
    assert resolved.observation == "log" and resolved.n_particles == 16
    assert describe_variant(resolved)["observation"] == "log"
    np.testing.assert_array_equal(protocol_truths(resolved, "core"), protocol_truths("FourArm-v0", "core"))
    with pytest.raises(ValueError, match="a resolved EnvConfig takes no env_kwargs"):
        describe_variant(resolved, {"n_particles": 8})
    with pytest.raises(ValueError, match="env_kwargs must not set 'n_probes'"):
        resolve_env(LogAgent(), ENV_ID, {"n_probes": 5})
    tracking = resolve_env(None, "MZTrack-v0")[0]
    with pytest.raises(ValueError, match="'MZTrack-v0' has no shipped truth set"):
        protocol_truths(tracking, "core")
