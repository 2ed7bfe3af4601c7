"""The agent registry (``baselines.catalog``): its entries, what reads it, and adding an agent for real."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from toy_agent import ToyAgent

import baselines
from baselines import AGENTS, Agent, AgentEntry, load_agent, make_agent, register_agent, unregister_agent
from baselines.agents import agent_class
from baselines.catalog import PROBE, RESOURCE, agent_names, cli_name
from baselines.registry import resolve_agent
from baselines.sweep import AGENT_CONFIGS
from interferometer_gym.analysis import benchmark_workloads, leaderboard
from interferometer_gym.lab import latency
from interferometer_gym.loading import FileFormatError

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"n_probes": 5, "n_particles": 100}


def script_help(script: str, capsys: pytest.CaptureFixture, *args: str) -> str:
    """``scripts/<script> --help`` (or ``args``, which must exit), run in this process (so that it sees this
    process's registry); its output, or the error for ``args``."""
    spec = importlib.util.spec_from_file_location(f"{Path(script).stem}_script", ROOT / "scripts" / script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the class is built
    spec.loader.exec_module(module)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        module.parse_args(list(args) or ["--help"])
    captured = capsys.readouterr()
    return " ".join((captured.out + captured.err).split())  # argparse wraps the help text


def test_adding_an_agent(tmp_path, capsys):
    register_agent(AgentEntry("toy", "toy_agent:ToyAgent"))  # the one declaration
    try:
        env = gym.make("FourArm-v1", **SMALL)
        agent = make_agent("toy", env, seed=3)  # built as ToyAgent(env, seed=3)
        assert isinstance(agent, ToyAgent) and agent.metadata["agent"] == "toy"
        saved = agent.save(tmp_path / "toy")
        assert np.array_equal(load_agent(saved).action, agent.action)  # Agent.load finds the class by name
        assert isinstance(resolve_agent("toy", "FourArm-v1", {}, SMALL), ToyAgent)  # evaluate.py --agent toy
        assert "toy" in agent_names(trained=False) and "toy" not in agent_names(trained=True)
        assert "agent name (random, zero, fisher-greedy, bayes-risk, info-gain, cem, ppo, toy;" in \
            script_help("evaluate.py", capsys)
    finally:
        unregister_agent("toy")
    with pytest.raises(ValueError, match="unknown agent 'toy'"):
        make_agent("toy", env)
    with pytest.raises(FileFormatError, match="names an unknown agent 'toy'"):
        load_agent(saved)


@pytest.mark.parametrize("script", ["train.py", "sweep.py"])
def test_training_scripts_take_the_trained_agents(script, capsys):
    assert "--agent {cem,ppo}" in script_help(script, capsys)
    register_agent(AgentEntry("toy", "toy_agent:ToyAgent", trained=True))
    try:
        assert "--agent {cem,ppo,toy}" in script_help(script, capsys)
        if script == "train.py":  # offered, but this script has no training for it: a clear error, not PPO's
            assert "--agent toy is a registered trained agent, but this script trains only cem, ppo" in \
                script_help(script, capsys, "--agent", "toy", "--out", "/nonexistent/run")
    finally:
        unregister_agent("toy")


def test_every_trained_agent_has_a_sweep_config():
    assert list(AGENT_CONFIGS) == agent_names(trained=True, serves=PROBE)


@pytest.mark.parametrize("name", agent_names(trained=False, serves=PROBE))
def test_every_simple_agent_is_built_for_an_env_and_round_trips(name, tmp_path):
    env = gym.make("FourArm-v1", **SMALL)
    agent = make_agent(name, env, seed=1)
    assert type(agent) is agent_class(name) and agent.metadata["agent"] == name
    obs, _ = env.reset(seed=0)
    loaded = Agent.load(agent.save(tmp_path / name), env=env)
    action, _ = agent.predict(obs)
    assert action.shape == (3,) and np.all(np.abs(action) <= 1)
    np.testing.assert_array_equal(loaded.predict(obs)[0], action)  # the same generator state, the same action


def test_the_package_names_the_registered_agent_classes():
    for name, entry in AGENTS.items():
        assert entry.class_name in baselines.__all__
        assert getattr(baselines, entry.class_name) is agent_class(name)


def test_the_analyses_name_registered_agents():
    """The package's own agent lists (it cannot import baselines) spell registered agents."""
    registered = {cli_name(name) for name in agent_names(serves=PROBE)}
    for names in (leaderboard.AGENTS, benchmark_workloads.QUICK_AGENTS, latency.AGENTS):
        assert {cli_name(name) for name in names} <= registered, names
    assert leaderboard.RESOURCE_AGENTS == [cli_name(name) for name in agent_names(serves=RESOURCE)]


@pytest.mark.parametrize(("entry", "error", "match"), [
    (dict(name="fisher-greedy", target="m:C"), ValueError, "lower-case letters, digits and '_'"),
    (dict(name="Toy", target="m:C"), ValueError, "got 'Toy'"),
    (dict(name="toy", target="toy_agent.ToyAgent"), ValueError, "target must be 'module:Class'"),
    (dict(name="toy", target="m:C", trained=1), TypeError, "trained must be True or False"),
    (dict(name="toy", target="m:C", build="cls(env)"), TypeError, "build must be callable"),
    (dict(name="toy", target="m:C", trained=True, build=lambda cls, env, seed: cls(env)), ValueError,
     "a trained agent is loaded from its files"),
])
def test_bad_entries_are_refused(entry, error, match):
    with pytest.raises(error, match=match):
        AgentEntry(**entry)


def test_registering_twice_and_unknown_names_are_refused():
    before = dict(AGENTS)
    with pytest.raises(ValueError, match=re.escape("agent 'cem' is registered already (as baselines.cem:CEMAgent)")):
        register_agent(AgentEntry("cem", "toy_agent:ToyAgent"))
    with pytest.raises(ValueError, match=r"baselines\.cem:CEMAgent is registered already as agent 'cem'"):
        register_agent(AgentEntry("cem2", "baselines.cem:CEMAgent"))
    with pytest.raises(TypeError, match="takes an AgentEntry, got dict"):
        register_agent({"name": "toy", "target": "toy_agent:ToyAgent"})
    with pytest.raises(ValueError, match=r"unknown agent 'toy'; known agents: \['bayes_risk', 'cem'"):
        unregister_agent("toy")
    with pytest.raises(TypeError, match="does not support item assignment"):
        AGENTS["toy"] = AgentEntry("toy", "toy_agent:ToyAgent")
    assert dict(AGENTS) == before


@pytest.mark.parametrize("target", ["collections:OrderedDict", "toy_agent:ToyAgent"])
def test_an_entry_must_name_an_agent_class_of_its_name(target):
    register_agent(AgentEntry("other", target))
    try:
        with pytest.raises(RuntimeError, match=f"registered as {target}, which is not an Agent subclass with name = "
                                               f"'other'"):
            agent_class("other")
    finally:
        unregister_agent("other")


def test_the_design_example_is_this_files_test():
    """docs/design.md §8.1 shows test_adding_an_agent as it is here, so the example runs with the suite."""
    design = (ROOT / "docs" / "design.md").read_text()
    section = design[design.index("### 8.1 Adding an agent"):design.index("## 9. ")]
    (block,) = re.findall(r"```python\n(.*?)```", section, re.DOTALL)
    assert block.startswith("def test_adding_an_agent(") and block in Path(__file__).read_text()
