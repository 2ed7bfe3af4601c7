"""The resource envs through scripts/evaluate.py and their results files (docs/design.md §17, docs/protocol.md)."""

from __future__ import annotations

import json
import math

import pytest
from scripting import assert_clean_error, run_script

from baselines import make_agent
from interferometer_gym.evaluation import load_results, save_results, validate_results
from interferometer_gym.evaluation.resource import resource_results

TINY = {"budget": 32, "max_passes": 8}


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
