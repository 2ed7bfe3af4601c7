"""interferometer_gym.analysis.loss_budget and scripts/loss_budget.py: the probes' information, the reference
filter, the page."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scripting import assert_clean_error, run_script

from baselines import make_agent
from interferometer_gym.physics import FourArmInterferometer, MachZehnder

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def budget():
    from interferometer_gym.analysis import loss_budget

    return loss_budget


def test_probe_information_of_a_constant_probe_is_the_inverse_fisher_trace_over_n(budget):
    model = FourArmInterferometer()
    truths = np.array([[1.0, 2.0, 0.5], [0.4, 0.4, 2.9]])
    theta = np.array([0.3, -0.2, 0.15])
    controls = np.broadcast_to(theta - truths[:, None, :], (2, 6, 3))
    expected = np.trace(np.linalg.inv(model.fisher_information(theta))) / np.arange(1, 7)
    np.testing.assert_allclose(budget.probe_information_bound(model, truths, controls), np.tile(expected, (2, 1)))
    # the MZ probe carries unit information at every phase: 1 / t exactly
    mz = budget.probe_information_bound(MachZehnder(), np.array([[1.0]]), np.linspace(-3, 3, 5)[None, :, None])
    np.testing.assert_allclose(mz[0], 1.0 / np.arange(1, 6))


def test_probe_information_is_infinite_while_singular(budget):
    # F_C is singular where theta_3 = theta_1 + theta_2: repeating such a probe never informs all phases
    truth = np.array([[1.0, 1.0, 1.0]])
    controls = np.broadcast_to(np.array([0.2, 0.1, 0.3]) - truth, (1, 4, 3))
    bound = budget.probe_information_bound(FourArmInterferometer(), truth, controls)
    assert np.all(np.isinf(bound))
    with pytest.raises(ValueError, match="do not match"):
        budget.probe_information_bound(FourArmInterferometer(), np.ones((2, 3)), np.zeros((1, 4, 3)))


@settings(max_examples=25, deadline=None)
@given(controls=arrays(float, (7, 3), elements=st.floats(-np.pi, 0.0)), seed=st.integers(0, 1000))
def test_probe_information_depends_on_the_set_of_probes_and_never_grows(budget, controls, seed):
    model, truth = FourArmInterferometer(), np.array([[1.1, 0.7, 2.2]])
    bound = budget.probe_information_bound(model, truth, controls[None])
    shuffled = budget.probe_information_bound(model, truth, np.random.default_rng(seed).permutation(controls)[None])
    np.testing.assert_allclose(bound[0, -1], shuffled[0, -1], rtol=1e-8)
    finite = bound[0][np.isfinite(bound[0])]
    assert np.all(np.diff(finite) <= 1e-9 * finite[:-1])


@pytest.mark.parametrize("resample, rtol", [(False, 0.03), (True, 0.25)])
def test_reference_filter_matches_the_exact_grid_posterior(budget, resample, rtol):
    # MZ on [0, pi] probed near c = 0, truths away from the edges: unimodal posteriors. Importance
    # sampling has only Monte Carlo error; Liu-West resampling also reshapes the posterior (a Gaussian
    # kernel), by up to about 15% in variance here, and recovers at its next resampling.
    rng = np.random.default_rng(3)
    n_runs, n_probes = 4, 30
    truths = rng.uniform(1.2, 1.9, (n_runs, 1))
    controls = rng.uniform(-0.3, 0.3, (n_runs, n_probes, 1))
    p0_true = np.cos((truths[:, None, :] + controls)[..., 0] / 2) ** 2
    outcomes = (rng.random((n_runs, n_probes)) >= p0_true).astype(np.int64)
    qloss, trace, _ = budget.reference_filter("MZ-v0", {"phase_range": "half"}, 100_000, truths, controls, outcomes,
                                           seed=7, resample=resample)
    # exact posterior on a fine grid over [0, pi] with P(0 | theta) = cos^2(theta / 2)
    grid = np.linspace(0, np.pi, 20_001)
    p0 = np.cos((grid[None, None, :] + controls) / 2) ** 2
    likelihood = np.where(outcomes[..., None] == 0, p0, 1 - p0)
    for t in range(n_probes):
        post = likelihood[:, : t + 1].prod(axis=1)
        post /= post.sum(axis=1, keepdims=True)
        mean = post @ grid
        var = post @ grid ** 2 - mean ** 2
        np.testing.assert_allclose(trace[:, t], var, rtol=rtol)
        # the mean, through |mean - truth| = sqrt(Qloss), to a fraction of the posterior width
        assert np.all(np.abs(np.sqrt(qloss[:, t]) - np.abs(mean - truths[:, 0])) <= rtol * np.sqrt(var)), t


def test_loss_budget_small_run_and_its_page(budget, tmp_path):
    import gymnasium as gym

    agent = make_agent("random", gym.make("FourArm-v0"), seed=0)
    result = budget.loss_budget(agent, "FourArm-v0", {"update": "likelihood", "device": "ideal"},
                                {"n_particles": 200}, n_truths=3, repetitions=2, reference_particles=500)
    assert list(result["budget"]) == ["10", "30", "100"] and result["n_truths"] == 3
    for row in result["budget"].values():
        assert sorted(row) == sorted(budget.COLUMNS) and all(np.isfinite(v) and v > 0 for v in row.values())
    # random probes are far from optimal: their information bound is well above the QCRB
    assert result["budget"]["100"]["probe_information"] > 1.2
    assert list(result["health"]) == ["10", "30", "100"]
    assert 0.0 <= result["health"]["100"]["apart"] <= 1.0 and result["health"]["10"]["env_filter_se"] > 0
    assert set(result["lost_truth"]) == {"runs", "truth_favoured", "reference_also_lost", "median_log_ratio"}
    text = budget.page([("random", result)], "python scripts/loss_budget.py --page x.md")
    assert "| random | 100 |" in text and "do not edit by hand" in text
    json.dumps(result)  # JSON-serialisable as written by --out


def test_history_log_likelihood_and_the_lost_truth_audit(budget):
    """MZ (V = 1), P(0 | theta) = cos^2(theta / 2): 40 outcomes drawn at the truth favour it over a far estimate;
    a run under the threshold is not audited."""
    model, rng = MachZehnder(), np.random.default_rng(2)
    truths, estimates = np.array([[1.0], [2.0]]), np.array([[2.5], [2.05]])
    controls = rng.uniform(-np.pi, np.pi, (2, 40, 1))
    outcomes = (rng.random((2, 40)) >= np.cos((truths[:, None, :] + controls)[..., 0] / 2) ** 2).astype(np.int64)
    p0 = np.cos((estimates[:, None, :] + controls)[..., 0] / 2) ** 2
    expected = np.log(np.where(outcomes == 0, p0, 1 - p0)).sum(axis=1)
    np.testing.assert_allclose(budget.history_log_likelihood(model, estimates, controls, outcomes), expected)
    qloss = ((estimates - truths) ** 2)[:, 0]
    for reference_qloss, shared in ((np.array([0.0, 0.0]), 0), (np.array([5.0, 0.0]), 1)):
        audit = budget.lost_truth_audit(model, truths, estimates, controls, outcomes, qloss, 0.1, reference_qloss)
        assert audit["runs"] == 1 and audit["truth_favoured"] == 1 and audit["median_log_ratio"] > 5
        assert audit["reference_also_lost"] == shared  # the reference lost the same run, or it did not
    assert budget.lost_truth_audit(model, truths, estimates, controls, outcomes, qloss, 10.0, qloss) == {
        "runs": 0, "truth_favoured": 0, "reference_also_lost": 0, "median_log_ratio": None}


def test_filter_health_and_its_page_row(budget):
    """env ÷ reference, apart and the audit's split at the last N, from a result of known numbers."""
    result = {"budget": {"10": {"env_filter": 3.0, "reference_filter": 2.0}, "100": {"env_filter": 2.06,
                                                                                  "reference_filter": 2.0}},
              "health": {"10": {}, "100": {"apart": 0.004}},
              "lost_truth": {"runs": 5, "truth_favoured": 1, "reference_also_lost": 1, "median_log_ratio": -3.0}}
    health = budget.filter_health(result)
    assert health["n"] == 100 and health["env_over_reference"] == pytest.approx(1.03)
    assert (health["apart"], health["audited"], health["filter_caused"], health["data_caused"]) == (0.004, 5, 1, 4)
    assert health["reference_also_lost"] == 1
    assert budget.health_row("cem", result) == "| cem | 1.030 | 0.40% | 5 | 1 | 1 | 4 |"
    del result["budget"]["100"]  # a protocol whose last N has no budget row: no ratio
    assert budget.filter_health(result)["env_over_reference"] is None


def test_page_entries_cover_v1_beside_v0_and_the_page_has_a_health_table_per_section(budget, tmp_path):
    """Every v0 section of the page has its v1 twin with at least its agents; a small v0 and v1 run give a
    page with a budget and a health table per section."""
    import gymnasium as gym

    entries = {(env_id, tuple(sorted(variant.items()))): agents for env_id, variant, agents in budget.PAGE_ENTRIES}
    for (env_id, variant), agents in entries.items():
        if env_id.endswith("-v0"):
            assert set(agents) <= set(entries[env_id.replace("-v0", "-v1"), variant]), env_id
    assert {"random", "cem", "ppo", "bayes-risk"} <= set(entries["FourArm-v1", (("device", "ideal"),
                                                                                ("update", "likelihood"))])
    results = []
    for env_id in ("FourArm-v0", "FourArm-v1"):
        agent = make_agent("random", gym.make(env_id), seed=0)
        results.append(("random", budget.loss_budget(agent, env_id, {"update": "likelihood", "device": "ideal"},
                                                     {"n_particles": 200}, n_truths=2, repetitions=2,
                                                     reference_particles=300)))
    assert [result["env"] for _, result in results] == ["FourArm-v0", "FourArm-v1"]
    text = budget.page(results, "python scripts/loss_budget.py --page x.md")
    assert text.count("Filter health at N = 100:") == 2 and "## FourArm-v1, update=likelihood" in text
    for _, result in results:
        assert budget.health_row("random", result) in text
        health = budget.filter_health(result)
        assert health["filter_caused"] + health["data_caused"] == health["audited"] <= 4
        assert 0 <= health["reference_also_lost"] <= health["filter_caused"]
    # saved with --out, read back with --results: the same page, and the command that makes it
    saved = tmp_path / "page.json"
    saved.write_text(budget.page_results_json(results))
    assert budget.read_page_results(saved) == [(name, json.loads(json.dumps(r))) for name, r in results]
    command = budget.page_command("x.md", budget.read_page_results(saved))
    assert command == "python scripts/loss_budget.py --page x.md --n-truths 2 --repetitions 2 --reference-particles 300"
    assert budget.page(budget.read_page_results(saved), command) == budget.page(results, command)
    entry = json.loads(saved.read_text())
    del entry[0]["lost_truth"]["reference_also_lost"]  # a result saved before the audit held it
    saved.write_text(json.dumps(entry))
    with pytest.raises(ValueError, match="result 0 lacks lost_truth's runs, truth_favoured, reference_also_lost"):
        budget.read_page_results(saved)
    entry[0]["lost_truth"]["reference_also_lost"] = 0
    del entry[1]["lost_truth"]
    saved.write_text(json.dumps(entry))
    with pytest.raises(ValueError, match="result 1 lacks lost_truth"):
        budget.read_page_results(saved)
    saved.write_text("{}")
    with pytest.raises(ValueError, match="non-empty list"):
        budget.read_page_results(saved)


def test_loss_budget_refuses_unknown_models_and_overwrites(budget, tmp_path):
    import gymnasium as gym

    agent = make_agent("random", gym.make("FourArm-v0"), seed=0)
    with pytest.raises(ValueError, match=r"known model.*imperfect"):
        budget.loss_budget(agent, "FourArm-v0", {"update": "likelihood", "device": "imperfect"})
    with pytest.raises(ValueError, match="reference_particles"):
        budget.loss_budget(agent, "FourArm-v0", {"update": "likelihood", "device": "ideal"}, reference_particles=0)
    with pytest.raises(ValueError, match="n_truths"):
        budget.loss_budget(agent, "FourArm-v0", {"update": "likelihood", "device": "ideal"}, n_truths=0)


@pytest.mark.slow  # over 5 s: runs in CI's slow step (.ci/run)
def test_loss_budget_script_refuses_existing_files_and_bad_arguments_before_running(tmp_path):
    out = tmp_path / "budget.json"
    out.write_text("{}")
    for args in (["--agent", "random", "--out", out], ["--page", out]):
        assert_clean_error(run_script("loss_budget.py", *args), "--overwrite")
    assert out.read_text() == "{}"
    assert_clean_error(run_script("loss_budget.py", "--agent", "random", "--out", tmp_path / "missing" / "b.json"),
                       "does not exist")
    assert_clean_error(run_script("loss_budget.py", "--results", out), "--results")  # without --page
    for args, match in ((["--n-truths", "0"], "--n-truths"), (["--env-kwargs", "{bad"], "not valid JSON"),
                        (["--phase-range", "half"], "applies to MZ-v0, MZ-v1, MZ-v2 only"),
                        (["--device", "imperfect"], "known model")):
        assert_clean_error(run_script("loss_budget.py", "--agent", "random", *args), match)


def test_loss_budget_page_agrees_with_the_shipped_results():
    """The page's env-filter column replays the evaluator's episodes, so it must equal the results
    files' strict mean / bound: a stale page (agent retrained, protocol changed) fails here. Each section's
    health table has a row per agent of its budget table, its env ÷ reference that of the N = 100 row."""
    import re

    from interferometer_gym.analysis.cli import default_results_path
    from interferometer_gym.evaluation import load_results

    text = (ROOT / "docs" / "loss-budget.md").read_text()
    heading = re.compile(r"^## (\w+-v\d+), update=(\w+), device=(\w+), phase range (\w+)$")
    checked, variant, envs, health_rows = 0, None, set(), {}
    budget_rows: dict[tuple[str, str], float] = {}
    for line in text.splitlines():
        if match := heading.match(line):
            env_id, update, device, phase_range = match.groups()
            variant = {"update": update, "device": device, **({"phase_range": phase_range}
                                                               if env_id.startswith("MZ") else {})}
            envs.add(env_id)
        elif line.startswith("Filter health"):
            variant, section = None, env_id + str(sorted(variant.items()))
        elif variant and re.match(r"^\| [a-z-]+ \| \d+ \|", line):
            agent, n, env_filter, reference = (cell.strip() for cell in line.strip("|").split("|")[:4])
            results = load_results(default_results_path(env_id, variant, agent, "core", ROOT / "results"))
            # The v1 learned results files do not replay exactly where the page was made (random at N = 30: 1.797
            # in the file, 1.794 from evaluate.py and the page; the v0 learned rows differ from theirs by ~1e-8):
            # the moving cloud resamples, so a tiny difference can change later draws. A stale page fails at 1%.
            moving_table = env_id.endswith("-v1") and update != "likelihood"
            expected = results["summary"][n]["strict_mean_over_bound"]
            assert float(env_filter) == pytest.approx(expected, abs=0.0051, rel=0.01 if moving_table else 0), (
                env_id, variant, agent)
            if n == "100":
                budget_rows[env_id + str(sorted(variant.items())), agent] = float(env_filter) / float(reference)
            checked += 1
        elif variant is None and re.match(r"^\| [a-z-]+ \| \d\.\d+ \|", line):
            agent, ratio = (cell.strip() for cell in line.strip("|").split("|")[:2])
            health_rows[section, agent] = float(ratio)
    assert checked >= 45 and envs == {"FourArm-v0", "MZ-v0", "FourArm-v1", "MZ-v1"}
    assert health_rows.keys() == budget_rows.keys()
    for key, ratio in health_rows.items():  # the budget's cells are rounded to 0.01
        assert ratio == pytest.approx(budget_rows[key], rel=0.01), key


def test_the_docs_page_is_written_from_its_saved_results(budget):
    """``docs/loss-budget.json`` holds the docs page's results: the page written from them is the page, so a
    section can be rerun and the page rewritten without running every agent again."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    results = budget.read_page_results(root / "docs" / "loss-budget.json")
    listed = [(env_id, name) for env_id, _, agents in budget.PAGE_ENTRIES for name in agents]
    assert [(result["env"], name) for name, result in results] == listed
    command = budget.page_command("docs/loss-budget.md", results, "docs/loss-budget.json")
    assert budget.page(results, command) == (root / "docs" / "loss-budget.md").read_text()
