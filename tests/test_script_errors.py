"""Issue 35: hostile input to the scripts, tried as a user does (subprocesses): a one-line error naming what was
passed and what works, before any work starts, and never a traceback; a results file that disagrees with
itself, or a copy of one, is refused by the leaderboard.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from scripting import assert_clean_error, run_script

from interferometer_gym.analysis.leaderboard import load_all
from interferometer_gym.evaluation import load_results

FIXTURES = Path(__file__).parent / "fixtures"
AGENT = Path(__file__).resolve().parents[1] / "baselines" / "pretrained" / "cem-MZ-v0-likelihood-ideal-full.npz"


def results_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "results"
    folder.mkdir()
    shutil.copy(FIXTURES / "mz_zero.json", folder / "mz_zero.json")
    return folder


def leaderboard(results: Path, tmp_path: Path):
    return run_script("leaderboard.py", "--results", results, "--out", tmp_path / "lb.md",
                      "--figure", tmp_path / "lb.png")


def test_leaderboard_refuses_a_summary_edited_to_disagree_with_its_curves(tmp_path):
    """Before: the edited 0.01 was ranked first."""
    results = results_folder(tmp_path)
    data = json.loads((results / "mz_zero.json").read_text())
    data["summary"]["100"]["strict_mean_over_bound"] = 0.01
    (results / "mz_zero.json").write_text(json.dumps(data))
    assert_clean_error(leaderboard(results, tmp_path),
                       r"mz_zero\.json: summary/100/strict_mean_over_bound is 0\.01, but the file's own "
                       r"curves/strict_mean_over_bound give [0-9.]+ at N = 100")
    assert not (tmp_path / "lb.md").exists()
    data = load_results(FIXTURES / "mz_zero.json")  # curves edited in one column only: caught too
    data["curves"]["strict_mean_over_bound"][4] *= 0.5
    (results / "mz_zero.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"curves/strict_mean_over_bound is [0-9.e-]+ at N = 5, but "
                                         r"curves/strict_mean x N / bound gives"):
        load_results(results / "mz_zero.json")


def test_leaderboard_refuses_a_copy_of_a_results_file_naming_both(tmp_path):
    """Before: the copy was listed as a second entry."""
    results = results_folder(tmp_path)
    shutil.copy(results / "mz_zero.json", results / "mz_zero_copy.json")
    assert_clean_error(leaderboard(results, tmp_path),
                       r"results/mz_zero\.json and .*results/mz_zero_copy\.json hold the same results")
    (results / "mz_zero_copy.json").write_text(json.dumps(load_results(results / "mz_zero.json")))  # other layout
    with pytest.raises(ValueError, match="hold the same results"):
        load_all(results)
    (results / "mz_zero_copy.json").unlink()
    assert len(load_all(results)) == 1
    assert leaderboard(results, tmp_path).returncode == 0


def test_leaderboard_names_a_results_path_that_is_a_file(tmp_path):
    assert_clean_error(leaderboard(FIXTURES / "mz_zero.json", tmp_path), r"mz_zero\.json is a file, not a folder")


# Each case: the script and its arguments, and what its one-line error must say. ``{tmp}`` is the test's folder.
CASES = {
    "validate_agents unknown env id": (["validate_agents.py", "Nope-v1", "random"],
                                       r"invalid choice: 'Nope-v1' \(choose from 'MZ-v0', 'MZ-v1', 'MZ-v2', "
                                       r"'FourArm-v0'"),
    "validate_agents CartPole": (["validate_agents.py", "CartPole-v1", "random"], r"invalid choice: 'CartPole-v1'"),
    "validate_agents phase range of FourArm": (["validate_agents.py", "FourArm-v1", "random", "--phase-range", "full"],
                                               r"--phase-range applies to MZ-v0, MZ-v1, MZ-v2 only, not FourArm-v1"),
    "validate_agents second agent missing": (["validate_agents.py", "FourArm-v1", "random", "{tmp}/missing.npz"],
                                             r"missing\.npz does not exist"),
    "sweep empty space": (["sweep.py", "--agent", "cem", "--space", "{}", "--out", "{tmp}/sweep"],
                          r"--space \{\}: the search space must be a non-empty mapping"),
    "sweep unknown key": (["sweep.py", "--agent", "cem", "--space", '{"nope": [1]}', "--out", "{tmp}/sweep"],
                          r"unknown cem trial key\(s\) \['nope'\]; valid: \['budget'"),
    "sweep empty values": (["sweep.py", "--agent", "cem", "--space", '{"sigma0": []}', "--out", "{tmp}/sweep"],
                           r"key 'sigma0' has an empty list of values"),
    "sweep repeated seeds": (["sweep.py", "--agent", "cem", "--space", '{"sigma0": [0.3]}', "--seeds", "1", "1",
                              "--out", "{tmp}/sweep"], r"distinct training seeds, got \[1, 1\]"),
    "sweep unknown update": (["sweep.py", "--agent", "cem", "--space", '{"sigma0": [0.3]}', "--update", "nope",
                              "--out", "{tmp}/sweep"], r"unknown update 'nope'; valid: \["),
    "sweep negative budget": (["sweep.py", "--agent", "cem", "--space", '{"sigma0": [0.3]}', "--fixed",
                               '{"budget": -1}', "--out", "{tmp}/sweep"], r"budget must be an integer >= 1"),
    "sweep out is a file": (["sweep.py", "--agent", "cem", "--space", '{"sigma0": [0.3]}', "--out", "{tmp}/file"],
                            r"file is not a folder"),
    "sweep more CPUs per trial than the cluster": (["sweep.py", "--agent", "cem", "--space", '{"sigma0": [0.3]}',
                                                    "--cpus-per-trial", "4", "--num-cpus", "2", "--out", "{tmp}/sweep"],
                                                   r"--cpus-per-trial 4 is more than --num-cpus 2"),
    "sweep samples of a grid": (["sweep.py", "--agent", "cem", "--space", '{"sigma0": [0.3]}', "--num-samples", "3",
                                 "--out", "{tmp}/sweep"], r"--num-samples and --sample-seed apply to --search random"),
    "calibrate held-out without data": (["calibrate.py", "--device", "ideal", "--held-out", "{tmp}/h.npz", "--quick",
                                         "--out", "{tmp}/cal"], r"--held-out applies to --data only"),
    "calibrate name with a folder": (["calibrate.py", "--device", "ideal", "--quick", "--name", "../../escape",
                                      "--out", "{tmp}/cal"], r"--name must be a file stem .*got '\.\./\.\./escape'"),
    "calibrate empty name": (["calibrate.py", "--device", "ideal", "--quick", "--name", "", "--out", "{tmp}/cal"],
                             r"--name must be a file stem .*got ''"),
    "calibrate huge grid": (["calibrate.py", "--device", "ideal", "--family", "MZ", "--points", "1000000000",
                             "--out", "{tmp}/cal"], r"--points 1000000000 makes 1000000000 settings .*MAX_ARRAY_BYTES"),
    "calibrate huge repetitions": (["calibrate.py", "--device", "ideal", "--family", "MZ", "--quick", "--repetitions",
                                    "1000000000000000", "--out", "{tmp}/cal"],
                                   r"--repetitions 1000000000000000 x 20 settings make .* events; .*MAX_EVENTS"),
    "calibrate grid flags with data": (["calibrate.py", "--data", "{tmp}/d.npz", "--points", "5", "--out",
                                        "{tmp}/cal"], r"--points, --repetitions and --quick apply to --device only"),
    "calibrate seed past torch's": (["calibrate.py", "--device", "ideal", "--family", "MZ", "--quick", "--seed",
                                     "99999999999999999999", "--out", "{tmp}/cal"],
                                    r"argument --seed: must be an integer in \[0, 18446744073709551615\]"),
    "calibrate empty out": (["calibrate.py", "--device", "ideal", "--quick", "--out", ""],
                            r"argument --out: must name a folder, got ''"),
    "leaderboard figure not an image": (["leaderboard.py", "--out", "{tmp}/lb.md", "--figure", "{tmp}/lb.md"],
                                        r"lb\.md: a figure's name ends in one of .*\.png.*, got '\.md'"),
    "leaderboard figure is the page": (["leaderboard.py", "--out", "{tmp}/lb.svg", "--figure", "{tmp}/lb.svg"],
                                       r"--figure and --out name the same file"),
    "make_results figure not an image": (["make_results.py", "--out", "{tmp}/lb.md", "--figure", "{tmp}/lb"],
                                         r"a figure's name ends in one of .*, got 'no suffix'"),
    "make_results --only matching nothing": (["make_results.py", "--only", "nomatch", "--results", "{tmp}"],
                                             r"--only 'nomatch' is in no entry's results file name"),
    "make_results --results is a file": (["make_results.py", "--results", "{tmp}/file"], r"is a file, not a folder"),
    "loss_budget more truths than the protocol": (["loss_budget.py", "--agent", "zero", "--n-truths", "1000000000",
                                                   "--out", "{tmp}/lb.json"],
                                                  r"--n-truths\) must be at most the core protocol's \d+ truths"),
    "reproduce_paper a figure twice": (["reproduce_paper.py", "--quick", "--figures", "2a,2a", "--out-dir", "{tmp}/rp"],
                                       r"--figures names a figure twice \['2a', '2a'\]; valid: 2a,2c"),
    "reproduce_paper no figure": (["reproduce_paper.py", "--quick", "--figures", ",", "--out-dir", "{tmp}/rp"],
                                  r"--figures names no figure; valid: 2a"),
}


#: over 5 s each (the sweep imports torch and Ray's Tune): CI's slow step runs them (.ci/run); one stays in the default
SLOW = {case for case in CASES if case.startswith("sweep ") and case != "sweep empty space"}


@pytest.mark.parametrize("case", [pytest.param(case, marks=[pytest.mark.slow] * (case in SLOW)) for case in CASES])
def test_bad_arguments_get_one_line_naming_them_before_any_work(tmp_path, case):
    args, match = CASES[case]
    (tmp_path / "file").write_text("a file where a folder is expected")
    result = run_script(*[arg.replace("{tmp}", str(tmp_path)) for arg in args], timeout=120)
    assert_clean_error(result, match)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # nothing written, no folder made


def test_validate_agents_names_what_an_agents_metadata_lacks(tmp_path):
    """Before: ``KeyError: 'env_id'`` and a traceback."""
    shutil.copy(AGENT, tmp_path / "agent.npz")
    metadata = json.loads(AGENT.with_suffix(".json").read_text())
    del metadata["env_id"]
    (tmp_path / "agent.json").write_text(json.dumps(metadata))
    assert_clean_error(run_script("validate_agents.py", "MZ-v0", tmp_path / "agent.npz"),
                       r"agent\.npz: its metadata lacks \['env_id'\]")


def test_loss_budget_refuses_a_reference_filter_too_large_before_the_rollouts():
    assert_clean_error(run_script("loss_budget.py", "--agent", "zero", "--reference-particles", "100000000000"),
                       r"--reference-particles\): n_particles=100000000000 x num_envs=250 .* max_memory_bytes")


def test_reward_separation_takes_the_variant_its_help_shows(tmp_path):
    """Before: every ``--env-kwargs`` was refused, the help's ``{"update": "learned"}`` too (no key could pass)."""
    out = tmp_path / "rows.json"
    result = run_script("reward_separation.py", "--env-kwargs", '{"update": "learned"}', "--episodes", "2",
                        "--n-probes", "2", "--truth-seeds", "0", "--out", out)
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads(out.read_text())
    assert_clean_error(run_script("reward_separation.py", "--env-kwargs", '{"n_probes": 3}'),
                       r"--env-kwargs must be a JSON object of variant kwargs \['update', 'device', 'phase_range'\] "
                       r"only, got \{\"n_probes\": 3\}")


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs /proc, a folder no file can be created in")
def test_a_folder_that_takes_no_file_is_named_not_the_temporary_file():
    """Before: ``No such file or directory: '/proc/.t.json.e37c47f4.tmp'``."""
    result = run_script("make_truths.py", "--out", "/proc/t.json")
    assert_clean_error(result, r"cannot write /proc/t\.json: No such file or directory$")
