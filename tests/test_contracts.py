"""Explicit contracts: the Agent ABC, the evaluator's Policy protocol, py.typed, and a light ``import baselines``."""

from __future__ import annotations

import inspect
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import baselines
from baselines.agents import Agent, RandomAgent, agent_class
from baselines.catalog import AGENT_TABLES, AGENTS
from interferometer_gym.evaluation import Policy, evaluate, rollout_info, rollout_qloss

ROOT = Path(__file__).resolve().parents[1]


def run_python(code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter with this checkout first on the path."""
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, capture_output=True, text=True,
                          check=False, timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
def test_import_baselines_loads_neither_torch_nor_sb3():
    result = run_python("""
        import sys
        import baselines
        heavy = sorted(m for m in ("torch", "stable_baselines3") if m in sys.modules)
        assert not heavy, f"import baselines imported {heavy}"
        baselines.PPOConfig  # first access imports the PPO module, and SB3 with it
        assert "stable_baselines3" in sys.modules
    """)
    assert result.returncode == 0, result.stderr


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_saved_ppo_agent_loads_without_importing_ppo_first():
    result = run_python("""
        import sys
        import baselines
        agent = baselines.load_agent("ppo", "FourArm-v0")
        assert type(agent).__name__ == "PPOAgent" and "torch" in sys.modules
        assert baselines.PPOAgent is type(agent)
    """)
    assert result.returncode == 0, result.stderr


def test_every_public_name_of_baselines_resolves():
    for name in baselines.__all__:
        assert getattr(baselines, name) is not None
    assert set(baselines.__all__) <= set(dir(baselines))
    with pytest.raises(AttributeError, match="no attribute 'NoSuchAgent'"):
        baselines.NoSuchAgent  # noqa: B018


def test_registry_entries_name_the_agent_classes():
    for tier, table in AGENT_TABLES.items():
        for name, entry in table.items():
            cls = agent_class(name, tier)
            assert entry.serves == tier and cls.name == name and f"{cls.__module__}:{cls.__name__}" == entry.target
    with pytest.raises(ValueError, match=r"unknown agent 'nope'; known agents: \[.*'ppo'"):
        agent_class("nope")


def test_agent_is_abstract_and_every_registered_agent_is_concrete():
    assert inspect.isabstract(Agent)
    assert {"act", "arrays", "from_arrays"} <= Agent.__abstractmethods__
    with pytest.raises(TypeError, match="abstract"):
        Agent(3, 1, {})
    classes = [agent_class(name) for name in AGENTS]
    assert classes and not [cls for cls in classes if inspect.isabstract(cls)]

    class NoAct(Agent):
        def arrays(self):
            return {}

        @classmethod
        def from_arrays(cls, metadata, arrays, env=None):
            return cls(3, 1, metadata)

    with pytest.raises(TypeError, match="act"):
        NoAct(3, 1, {})


def test_agents_and_sb3_style_objects_are_policies():
    assert isinstance(RandomAgent(gym.spaces.Box(-1, 1, (3,)), seed=0), Policy)

    class Predictor:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            return np.zeros((len(observation), 3), dtype=np.float32), state

    assert isinstance(Predictor(), Policy)
    assert not isinstance(object(), Policy)


@pytest.mark.parametrize("call", [
    lambda agent: rollout_info(agent, "FourArm-v0", None, np.full((1, 3), 1.0), 1, 0, n_probes=2),
    lambda agent: rollout_qloss(agent, "FourArm-v0", None, np.full((1, 3), 1.0), 1, 0, n_probes=2),
    lambda agent: evaluate(agent, "FourArm-v0", n_truths=2, repetitions=1, n_probes=2),
], ids=["rollout_info", "rollout_qloss", "evaluate"])
@pytest.mark.parametrize("agent", [object(), type("NotCallable", (), {"predict": 3})()], ids=["no_predict", "attr"])
def test_evaluator_refuses_an_object_without_predict(call, agent):
    with pytest.raises(TypeError, match=r"SB3-style method predict\(observation, state=None"):
        call(agent)


@pytest.mark.parametrize("package", ["interferometer_gym", "baselines"])
def test_packages_ship_a_py_typed_marker(package: str):
    tomllib = pytest.importorskip("tomllib")
    assert (ROOT / package / "py.typed").is_file()
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "py.typed" in package_data[package]


def repository_texts() -> dict[str, str]:
    """Tracked-style source and documentation files of the checkout (Python, Markdown, TOML), by relative path."""
    paths = [p for ext in ("py", "md", "toml") for p in ROOT.rglob(f"*.{ext}")]
    def ours(parts: tuple[str, ...]) -> bool:  # not git's, a build's, a run's or a virtual environment's
        return not {".git", "venv", "build", "runs"} & set(parts) and not any(p.startswith(".venv") for p in parts)

    return {str(p.relative_to(ROOT)): p.read_text() for p in paths if ours(p.relative_to(ROOT).parts)}


def test_design_citations_point_to_sections_of_docs_design():
    headings = re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", (ROOT / "docs" / "design.md").read_text(), re.MULTILINE)
    texts = repository_texts()
    cited = {(path, section) for path, text in texts.items() for section in re.findall(r"design\.md §([\d.]*\d)", text)}
    assert cited, "nothing cites docs/design.md"
    missing = sorted((path, section) for path, section in cited if section not in headings)
    assert not missing, f"citations of sections docs/design.md does not have: {missing}"
    this_file = str(Path(__file__).resolve().relative_to(ROOT))
    outside = sorted(path for path, text in texts.items() if "DESIGN.md" in text and path != this_file)
    assert not outside, f"files citing DESIGN.md, a file outside the repository: {outside}"
