"""The scripts as a user runs them (subprocesses): outputs, the overwrite rule, one-line errors.

Issue 12 class 5: no script replaces a file without ``--overwrite``, none writes where nothing was named,
and an unwritable or taken destination fails before the work, not after it.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from scripting import ROOT, assert_clean_error, run_script

from interferometer_gym.evaluation import load_results, truths_path

FIXTURES = Path(__file__).parent / "fixtures"
TINY = ["--n-truths", "2", "--repetitions", "2", "--n-probes", "10", "--no-progress"]


def test_shipped_truths_equal_regeneration_from_published_seed(tmp_path):
    out = tmp_path / "truths.json"
    assert run_script("make_truths.py", "--out", out).returncode == 0
    assert json.loads(out.read_text()) == json.loads(truths_path().read_text())
    assert_clean_error(run_script("make_truths.py", "--out", out), "--overwrite")
    assert run_script("make_truths.py", "--out", out, "--overwrite").returncode == 0


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_evaluate_script_writes_valid_results_and_keeps_existing_files(tmp_path):
    out = tmp_path / "entry.json"
    args = ["--agent", "zero", "--env", "FourArm-v0", *TINY, "--env-kwargs", '{"n_particles": 32}', "--out", out]
    result = run_script("evaluate.py", *args)
    assert result.returncode == 0, result.stderr[-3000:]
    results = load_results(out)
    assert results["agent"]["name"] == "zero" and results["variant"]["env_kwargs"]["n_particles"] == 32
    assert "paper/bound" in result.stdout and f"wrote {out}" in result.stdout
    before = out.read_text()
    assert_clean_error(run_script("evaluate.py", *args), "entry.json exists; pass overwrite=True \\(--overwrite")
    assert out.read_text() == before
    assert run_script("evaluate.py", *args, "--overwrite").returncode == 0
    for extra, match in ((["--phase-range", "half"], "applies to MZ-v0, MZ-v1, MZ-v2 only"),
                         (["--env-kwargs", "{x"], "not valid JSON"),
                         (["--env-kwargs", '{"update": "learned"}'], "use the flags"),
                         (["--agent", "nonsense"], "unknown agent")):
        assert_clean_error(run_script("evaluate.py", *args[:2], *TINY, *extra, "--out", tmp_path / "x.json"), match)
    # a destination that cannot be written fails before the evaluation
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert_clean_error(run_script("evaluate.py", "--agent", "zero", *TINY, "--out", blocked / "x.json"), "not a folder")
    assert not (tmp_path / "x.json").exists()


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_leaderboard_script_never_replaces_a_page_and_says_what_it_wrote(tmp_path):
    out, figure = tmp_path / "lb.md", tmp_path / "figures" / "lb.png"
    result = run_script("leaderboard.py", "--results", FIXTURES, "--out", out, "--figure", figure)
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"wrote {out} and {figure}" in result.stdout and figure.is_file()
    page = out.read_text()
    assert_clean_error(run_script("leaderboard.py", "--results", FIXTURES, "--out", out, "--figure", figure),
                       "lb.md exists")
    assert out.read_text() == page
    assert run_script("leaderboard.py", "--results", FIXTURES, "--out", out, "--figure", figure,
                      "--overwrite").returncode == 0
    # no results: the page says so and no figure is written, nor claimed
    empty = tmp_path / "empty"
    empty.mkdir()
    result = run_script("leaderboard.py", "--results", empty, "--out", tmp_path / "e.md",
                        "--figure", tmp_path / "e.png")
    assert result.returncode == 0 and "no figure" in result.stdout and "e.png" not in result.stdout
    assert not (tmp_path / "e.png").exists() and "No results yet." in (tmp_path / "e.md").read_text()
    assert_clean_error(run_script("leaderboard.py", "--results", tmp_path / "missing"), "does not exist")


@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
def test_make_results_writes_no_page_unless_named_and_checks_it_first(tmp_path):
    committed = (ROOT / "docs" / "leaderboard.md").read_bytes()
    results = tmp_path / "results"
    results.mkdir()
    only = ["--results", results, "--only", "no-entry-has-this-name"]  # refused: it names no entry
    assert_clean_error(run_script("make_results.py", *only), "is in no entry's results file name")
    assert (ROOT / "docs" / "leaderboard.md").read_bytes() == committed
    page = tmp_path / "lb.md"
    page.write_text("mine")
    result = run_script("make_results.py", "--results", results, "--out", page, "--figure", tmp_path / "lb.png")
    assert_clean_error(result, "lb.md exists; pass overwrite=True")
    assert "unavailable" not in result.stdout and page.read_text() == "mine"  # refused before any entry
    result = run_script("make_results.py", *only, "--out", page, "--figure", tmp_path / "lb.png", "--overwrite-page")
    assert_clean_error(result, "is in no entry's results file name")  # --only is checked before the page is
    assert page.read_text() == "mine"


@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
def test_calibrate_refuses_bad_sizes_and_existing_files_before_collecting(tmp_path):
    assert_clean_error(run_script("calibrate.py", "--device", "ideal", "--family", "MZ", "--repetitions", "0",
                                  "--out", tmp_path), "--repetitions: must be an integer >= 1")
    (tmp_path / "mz-full-ideal.nn.npz").write_bytes(b"mine")
    result = run_script("calibrate.py", "--device", "ideal", "--family", "MZ", "--quick", "--out", tmp_path)
    assert_clean_error(result, "mz-full-ideal.nn.npz exists")
    assert "calibration data" not in result.stdout and sorted(p.name for p in tmp_path.iterdir()) == [
        "mz-full-ideal.nn.npz"]
    assert_clean_error(run_script("calibrate.py", "--device", "ideal", "--family", "FourArm", "--phase-range", "full",
                                  "--out", tmp_path), "unknown phase_range .full. for FourArm")


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_backend_flags_are_checked_before_any_run(tmp_path):
    """``--backend`` takes local or ray; Ray training applies to CEM only; a bad worker count is refused."""
    assert_clean_error(run_script("evaluate.py", "--agent", "zero", "--backend", "dask", "--out", tmp_path / "r.json"),
                       "--backend")
    assert_clean_error(run_script("evaluate.py", "--agent", "zero", "--backend", "ray", "--num-workers", "0",
                                  "--out", tmp_path / "r.json"), "--num-workers")
    assert_clean_error(run_script("train.py", "--agent", "ppo", "--backend", "ray", "--out", tmp_path / "run"),
                       "applies to --agent cem only")
    assert not list(tmp_path.iterdir())
