"""The resource envs' agents in the one agent registry (docs/design.md §17): every one through ``make_agent`` on
both families, the shipped CEM through ``load_agent``, and the refusals that name the env and its agents."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest

from baselines import make_agent
from baselines.catalog import (
    AGENTS,
    PROBE,
    RESOURCE,
    RESOURCE_AGENTS,
    AgentEntry,
    agent_entry,
    agent_names,
    register_agent,
    unregister_agent,
)
from baselines.registry import env_id_of, env_tier, load_agent, resolve_agent, resolve_resource_agent
from baselines.resource_agents import BayesRiskAgent, HigginsBerryAgent
from baselines.resource_learning import ResourcePolicyAgent

SMALL = {"MultiPassMZ-v0": {"budget": 64, "max_passes": 16}, "Ramsey-v0": {"T2": 10.0, "budget": 64.0, "t_max": 16.0}}
LEARNING = {"action": "relative", "observation": "log"}
SIMPLE = agent_names(trained=False, serves=RESOURCE)


def test_the_resource_agents_are_the_registrys():
    assert SIMPLE == ["random", "higgins_berry", "sigma_inverse", "pgh", "exp_sparse", "bayes_risk", "info_gain",
                      "static_schedule"]
    assert agent_names(trained=True, serves=RESOURCE) == ["cem", "ppo"]
    assert agent_entry("ppo", RESOURCE).target == agent_entry("ppo").target  # one PPO class serves both kinds
    assert agent_entry("bayes_risk", RESOURCE).target == "baselines.resource_agents:BayesRiskAgent"
    assert agent_entry("bayes_risk").target == "baselines.bayes_design:BayesRiskAgent"  # the probe-count envs'
    assert set(RESOURCE_AGENTS) & set(AGENTS) == {"random", "bayes_risk", "info_gain", "cem", "ppo"}
    assert env_tier("MultiPassMZ-v0") == env_tier("interferometer_gym:Ramsey-v0") == RESOURCE
    assert env_tier("FourArm-v1") == env_tier("MZTrack-v0") == PROBE


@pytest.mark.parametrize("env_id", sorted(SMALL))
@pytest.mark.parametrize("name", SIMPLE)
def test_every_resource_agent_acts_through_make_agent(name, env_id):
    for env in (gym.make(env_id, **SMALL[env_id]),
                gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", **SMALL[env_id])):
        agent = make_agent(name, env, seed=2)
        assert type(agent).name == name
        obs, _ = env.reset(seed=5)
        for _ in range(3):
            actions, _ = agent.predict(obs)
            assert actions.shape == env.action_space.shape and np.all(np.abs(actions) <= 1)
            obs, *_ = env.step(actions)


@pytest.mark.parametrize(("env_id", "task"), [("MultiPassMZ-v0", "multipass"), ("Ramsey-v0", "ramsey-T2-10")])
def test_the_shipped_resource_cem_loads_by_name(env_id, task):
    policy = load_agent("cem", env_id)
    assert isinstance(policy, ResourcePolicyAgent)
    assert policy.metadata["env_id"] == env_id and policy.metadata["task"] == task
    env = gym.make(env_id, budget=64, **LEARNING)  # at another budget, through its observation
    assert make_agent("cem", env).metadata == policy.metadata  # make_agent loads the shipped one
    obs, _ = env.reset(seed=0)
    assert policy.predict(obs)[0].shape == (2,)


@pytest.mark.parametrize(("call", "match"), [
    (lambda: make_agent("higgins_berry", gym.make("FourArm-v1")),
     "FourArm-v1: agent 'higgins_berry' serves the resource envs, not the probe-count envs; the agents of the "
     "probe-count envs: ['bayes_risk', 'cem', 'fisher_greedy', 'info_gain', 'ppo', 'random', 'zero']"),
    (lambda: make_agent("zero", gym.make("Ramsey-v0")),
     "Ramsey-v0: agent 'zero' serves the probe-count envs, not the resource envs; the agents of the resource "
     "envs: ['bayes_risk', 'cem', 'exp_sparse', 'higgins_berry', 'info_gain', 'pgh', 'ppo', 'random', "
     "'sigma_inverse', 'static_schedule']"),
    (lambda: resolve_agent("sigma-inverse", "MZ-v2", {}), "MZ-v2: agent 'sigma_inverse' serves the resource envs"),
    (lambda: resolve_resource_agent("fisher-greedy", "MultiPassMZ-v0"),
     "MultiPassMZ-v0: agent 'fisher_greedy' serves the probe-count envs"),
    (lambda: resolve_agent("random", "Ramsey-v0", {}), "Ramsey-v0 is a resource env"),
    (lambda: resolve_resource_agent("my.module:make", "Ramsey-v0"), "Ramsey-v0 is a resource env: give a registered"),
    (lambda: load_agent("bayes_risk", "Ramsey-v0"), "'bayes_risk' needs no training and has no file"),
    (lambda: load_agent("zero", "Ramsey-v0"), "Ramsey-v0: agent 'zero' serves the probe-count envs"),
    (lambda: make_agent("cem", gym.make("MultiPassMZ-v0")),
     "the shipped 'cem' of MultiPassMZ-v0 acts with {'action': 'relative', 'observation': 'log'}, this env has "
     "{'action': 'absolute', 'observation': 'moments'}"),
    (lambda: make_agent("cem", gym.make("MultiPassMZ-v0", max_passes=16, **LEARNING)),
     "the shipped 'cem' of MultiPassMZ-v0 reads 35 observation entries, this env has 17"),
    (lambda: resolve_resource_agent("cem", "MultiPassMZ-v0", {"action": "absolute"}),
     "cem acts with {'action': 'relative', 'observation': 'log'}; --env-kwargs sets {'action': 'absolute'}"),
])
def test_an_agent_of_the_other_envs_is_refused_by_name(call, match):
    with pytest.raises(ValueError, match=re.escape(match)):
        call()


def test_load_agent_refuses_what_fits_no_shipped_resource_policy(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no pretrained 'cem' agent for Ramsey-v0, task 'nope'; shipped "
                                                r"resource policies: \['cem-multipass', 'cem-ramsey-T2-10'\]"):
        load_agent("cem", "Ramsey-v0", task="nope")
    with pytest.raises(TypeError, match=r"unknown variant kwarg\(s\) \['update'\] for the resource env Ramsey-v0"):
        load_agent("cem", "Ramsey-v0", update="likelihood")
    saved = load_agent("cem", "Ramsey-v0").save(tmp_path / "mine")
    assert load_agent(saved, "Ramsey-v0").metadata["task"] == "ramsey-T2-10"  # a saved policy by path
    with pytest.raises(ValueError, match="was made for env_id='Ramsey-v0', not 'MultiPassMZ-v0'"):
        load_agent(saved, "MultiPassMZ-v0")


def test_resolve_resource_agent_fills_in_the_policys_modes():
    factory, metadata, kwargs = resolve_resource_agent("cem", "Ramsey-v0", {"T2": 10.0})
    assert metadata["task"] == "ramsey-T2-10" and kwargs == {"T2": 10.0, **LEARNING}
    assert factory(None, 0) is factory(None, 1)  # one policy for every batch
    factory, metadata, kwargs = resolve_resource_agent("higgins-berry", "MultiPassMZ-v0", SMALL["MultiPassMZ-v0"])
    env = gym.make_vec("MultiPassMZ-v0", num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    assert isinstance(factory(env, 0), HigginsBerryAgent) and metadata == {"agent": "higgins_berry"}


def test_one_name_per_kind_of_env():
    with pytest.raises(ValueError, match=re.escape("agent 'pgh' is registered already (as "
                                                   "baselines.resource_agents:PGHAgent)")):
        register_agent(AgentEntry("pgh", "toy_agent:ToyAgent", serves=RESOURCE))
    with pytest.raises(ValueError, match=r"baselines\.resource_agents:BayesRiskAgent is registered already as agent "
                                         r"'bayes_risk'"):
        register_agent(AgentEntry("bayes_risk2", "baselines.resource_agents:BayesRiskAgent"))
    with pytest.raises(ValueError, match="serves must be one of \\['probe', 'resource'\\], got 'both'"):
        AgentEntry("toy", "toy_agent:ToyAgent", serves="both")
    register_agent(AgentEntry("pgh", "toy_agent:ToyAgent"))  # the same name on the probe-count envs
    try:
        assert agent_entry("pgh").target == "toy_agent:ToyAgent"
        assert agent_entry("pgh", RESOURCE).target == "baselines.resource_agents:PGHAgent"
    finally:
        unregister_agent("pgh")
    assert agent_entry("pgh", RESOURCE).target == "baselines.resource_agents:PGHAgent"
    assert BayesRiskAgent.name == "bayes_risk"


def test_the_kind_of_an_env_made_without_gymnasium_is_its_classs():
    from interferometer_gym.envs import FourArmEnv, MultiPassMZEnv

    assert env_id_of(MultiPassMZEnv()) == "MultiPassMZ-v0" and env_id_of(FourArmEnv(n_probes=3)) == "FourArmEnv"
    assert type(make_agent("bayes_risk", MultiPassMZEnv())) is BayesRiskAgent
    assert type(make_agent("random", FourArmEnv(n_probes=3))).__module__ == "baselines.agents"
    with pytest.raises(ValueError, match="FourArmEnv: agent 'pgh' serves the resource envs"):
        make_agent("pgh", FourArmEnv(n_probes=3))
