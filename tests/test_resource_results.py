"""The resource envs through scripts/evaluate.py, their results files and the leaderboard's resource sections
(docs/design.md §17, docs/protocol.md)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scripting import assert_clean_error, run_script

from baselines import make_agent
from baselines.registry import resolve_resource_agent
from interferometer_gym.analysis.leaderboard import build, make_results, task_limits
from interferometer_gym.evaluation import load_results, save_results, validate_results
from interferometer_gym.evaluation.resource import TASKS, resource_results

TINY = {"budget": 32, "max_passes": 8}
LEARNING = {"action": "relative", "observation": "log"}


def test_evaluate_py_runs_a_resource_agent_and_writes_its_results(tmp_path):
    out = tmp_path / "hb.json"
    result = run_script("evaluate.py", "--env", "MultiPassMZ-v0", "--env-kwargs", json.dumps(TINY),
                        "--agent", "higgins-berry", "--n-truths", "6", "--out", out)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "RMSE x N / pi" in result.stdout and f"wrote {out}" in result.stdout
    saved = load_results(out)  # validated
    assert saved["env"] == "MultiPassMZ-v0" and saved["task"] is None and saved["env_kwargs"] == TINY
    assert saved["agent"] == {"name": "higgins-berry", "metadata": {"agent": "higgins_berry"}}
    assert saved["protocol"] == "resource" and saved["n_episodes"] == len(saved["squared_errors"]) == 6
    assert math.isclose(saved["limits"]["heisenberg"], math.pi / 32) and math.isclose(saved["limits"]["sql"],
                                                                                        1 / math.sqrt(32))
    assert math.isclose(saved["rmse_over_heisenberg"], saved["rmse"] * 32 / math.pi)
    again = run_script("evaluate.py", "--env", "MultiPassMZ-v0", "--env-kwargs", json.dumps(TINY),
                       "--agent", "higgins-berry", "--n-truths", "6", "--out", out)
    assert_clean_error(again, "exists.*--overwrite")


def test_evaluate_py_runs_the_shipped_resource_cem_in_its_modes(tmp_path):
    out = tmp_path / "cem.json"
    result = run_script("evaluate.py", "--env", "Ramsey-v0", "--env-kwargs", '{"T2": 10, "budget": 40}',
                        "--agent", "cem", "--n-truths", "4", "--out", out)
    assert result.returncode == 0, result.stderr[-2000:]
    saved = load_results(out)
    assert saved["env_kwargs"] == {"T2": 10, "budget": 40, "action": "relative", "observation": "log"}
    assert saved["agent"]["metadata"]["task"] == "ramsey-T2-10" and saved["task"] is None


@pytest.mark.parametrize(("args", "match"), [
    (["--env", "Ramsey-v0", "--agent", "fisher-greedy"],
     r"Ramsey-v0: agent 'fisher_greedy' serves the probe-count envs, not the resource envs; the agents of the "
     r"resource envs: \['bayes_risk', 'cem'"),
    (["--env", "FourArm-v1", "--agent", "higgins-berry"], "FourArm-v1: agent 'higgins_berry' serves the resource envs"),
    (["--env", "MultiPassMZ-v0", "--agent", "pgh", "--update", "learned", "--repetitions", "2"],
     "--update, --repetitions: not for the resource env MultiPassMZ-v0"),
    (["--env", "MultiPassMZ-v0", "--agent", "pgh", "--protocol", "core"], "--protocol core is the probe-count envs'"),
])
def test_evaluate_py_refuses_what_does_not_serve_the_env(args, match, tmp_path):
    result = run_script("evaluate.py", *args, "--out", tmp_path / "x.json")
    assert_clean_error(result, match)
    assert not (tmp_path / "x.json").exists()


def test_a_resource_results_file_is_checked_against_itself(tmp_path):
    results = resource_results(lambda env, s: make_agent("sigma_inverse", env, s), "MultiPassMZ-v0", TINY,
                               agent_name="sigma-inverse", n_episodes=4)
    path = save_results(results, tmp_path / "r.json")
    assert load_results(path) == results
    edited = {**results, "rmse": results["rmse"] * 0.9}
    with pytest.raises(ValueError, match=r"rmse is .* but the file's own squared_errors and limits give"):
        validate_results(edited, "edited")
    with pytest.raises(ValueError, match="not a valid resource results file: at n_episodes"):
        validate_results({**results, "n_episodes": 1}, "short")
    with pytest.raises(ValueError, match="squared_errors has 4 entries, expected n_episodes = 5"):
        validate_results({**results, "n_episodes": 5}, "short")
    with pytest.raises(ValueError, match=r"n_episodes must be an integer >= 2"):
        resource_results(lambda env, s: make_agent("random", env, s), "MultiPassMZ-v0", TINY, agent_name="random",
                         n_episodes=1)


def _fake_results(name: str, squared: list[float], task: str = "multipass", **changes) -> dict:
    """A valid resource results file of ``task`` whose episodes had the ``squared`` errors (no run behind it)."""
    env_id, kwargs = TASKS[task]
    budget, limits = task_limits(task)
    rmse = math.sqrt(float(np.mean(squared)))
    se = float(np.std(squared, ddof=1) / math.sqrt(len(squared))) / (2 * rmse)
    return {"schema_version": 1, "env": env_id, "task": task, "env_kwargs": dict(kwargs),
            "agent": {"name": name, "metadata": {"agent": name}}, "protocol": "resource",
            "seeds": {"evaluation": 10**6, "agent": 0}, "n_episodes": len(squared), "batch": 50, "budget": budget,
            "rmse": rmse, "rmse_se": se, "rmse_over_heisenberg": rmse / limits["heisenberg"],
            "rmse_over_heisenberg_se": se / limits["heisenberg"], "limits": limits, "holevo_variance": None,
            "mean_probes": 10.0, "squared_errors": squared, "wall_time_s": 1.0, "package_version": "0.1.0",
            **changes}


def test_the_leaderboard_has_a_section_per_resource_task(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    save_results(_fake_results("slow", [4e-5, 2e-5, 3e-5]), results / "a.json")
    save_results(_fake_results("fast", [1e-6, 3e-6, 2e-6], env_kwargs={"budget": 1024, **LEARNING}),
                 results / "b.json")
    text, figure = build(results, tmp_path / "lb.md", tmp_path / "lb.png")
    assert figure is None  # the figure is the probe-count sections'
    budget, limits = task_limits("multipass")
    assert budget == 1024 and math.isclose(limits["heisenberg"], math.pi / 1024)
    assert "### Resource task `multipass`: MultiPassMZ-v0 `{'budget': 1024}`, protocol `resource`" in text
    assert f"`pi / N` = {math.pi / 1024:.4g}, `1 / sqrt(N)` = {1 / 32:.4g}" in text
    rows = [line for line in text.splitlines() if line.startswith("| 1 |") or line.startswith("| 2 |")]
    assert rows[0].startswith("| 1 | fast | action=relative, observation=log | 0.001414 ± ")
    assert f"| {math.sqrt(2e-6) * 1024 / math.pi:.3f} ± " in rows[0]
    assert rows[1].startswith("| 2 | slow | - | 0.005477 ± ") and "| 3 (reduced) |" in rows[1]
    assert "[b.json](results/b.json)" in rows[0]


def test_the_leaderboard_refuses_a_resource_file_with_other_limits(tmp_path):
    stale = _fake_results("old", [1e-5, 2e-5])
    limits = {**stale["limits"], "heisenberg": stale["limits"]["heisenberg"] * 2}  # consistent with itself
    stale.update(limits=limits, rmse_over_heisenberg=stale["rmse"] / limits["heisenberg"],
                 rmse_over_heisenberg_se=stale["rmse_se"] / limits["heisenberg"])
    save_results(stale, tmp_path / "old.json")
    with pytest.raises(ValueError, match=r"old\.json: its budget and limits .* are not those the env computes now"):
        build(tmp_path, tmp_path / "lb.md", tmp_path / "lb.png")
    assert not (tmp_path / "lb.md").exists()


def test_make_results_fills_the_resource_tasks_and_keeps_its_guard(tmp_path):
    calls = []

    def factory(name, env_id, env_kwargs):
        calls.append(name)
        return resolve_resource_agent(name, env_id, env_kwargs)

    out = tmp_path / "multipass_higginsberry_resource.json"
    other = resource_results(lambda env, s: make_agent("random", env, s), "MultiPassMZ-v0", {"budget": 1024},
                             agent_name="higgins-berry", agent_metadata={"agent": "random"}, n_episodes=3)
    save_results(other, out)  # a reduced file made with another agent
    run = dict(agents=(), resource_factory=factory, resource_agents=["higgins-berry"], only="multipass_")
    written, unavailable, refused = make_results(None, tmp_path, **run)
    assert not written and not unavailable and [(r.path, r.status) for r in refused] == [(out, "stale")]
    assert "made with another agent" in refused[0].why and load_results(out) == other  # kept
    written, _, refused = make_results(None, tmp_path, overwrite_stale=True, **run)
    assert written == [out] and not refused
    again = load_results(out)
    assert again["agent"]["metadata"] == {"agent": "higgins_berry"} and again["n_episodes"] == 3  # stays reduced
    written, _, refused = make_results(None, tmp_path, **run)
    assert not written and not refused  # current: kept
    assert calls == ["higgins-berry"] * 3
