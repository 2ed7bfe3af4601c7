"""Calibration data: grids, nearest-point lookup, .npz / CSV formats, validation, collect()."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from interferometer_gym.calibration import (
    FORMAT_VERSION,
    REQUIRED_METADATA,
    CalibrationData,
    GridSpec,
    collect,
    infer_grid,
    regular_grid,
)
from interferometer_gym.devices import IdealDevice
from interferometer_gym.physics import FOURARM_OUTCOME_PAIRS, FourArmInterferometer, MachZehnder

PI = np.pi


def small_fourarm(repetitions: int = 50, seed: int = 0) -> CalibrationData:
    """An ideal FourArm data set on a coarse periodic grid (6 points per axis)."""
    grid = regular_grid(6, -PI, PI, 3, endpoint=False)
    return collect(IdealDevice(FourArmInterferometer()), grid, repetitions, np.random.default_rng(seed),
                   progress=False, metadata={"seed": seed})


def mz_half(repetitions: int = 10, seed: int = 0) -> CalibrationData:
    """The paper's Fig. 2a grid: 100 points on [0, pi], endpoint included."""
    grid = regular_grid(100, 0.0, PI, 1, endpoint=True)
    return collect(IdealDevice(MachZehnder()), grid, repetitions, np.random.default_rng(seed), progress=False)


def assert_same(a: CalibrationData, b: CalibrationData) -> None:
    np.testing.assert_array_equal(a.settings, b.settings)
    np.testing.assert_array_equal(a.counts, b.counts)
    assert a.outcome_labels == b.outcome_labels
    assert a.metadata == b.metadata


# -- grids ----------------------------------------------------------------------------------------
def test_paper_grids():
    fourarm = regular_grid(20, -PI, PI, 3, endpoint=False)
    assert fourarm.shape == (8000, 3)
    np.testing.assert_allclose(fourarm[:3], [[-PI, -PI, -PI], [-PI, -PI, -PI + 0.1 * PI], [-PI, -PI, -PI + 0.2 * PI]])
    assert fourarm.max() == pytest.approx(PI - 0.1 * PI)  # no endpoint: pi is -pi
    half = regular_grid(100, 0.0, PI, 1, endpoint=True)[:, 0]
    np.testing.assert_allclose(np.diff(half), PI / 99)
    assert half[0] == 0.0 and half[-1] == pytest.approx(PI)
    full = regular_grid(200, 0.0, 2 * PI, 1, endpoint=False)[:, 0]
    np.testing.assert_allclose(np.diff(full), PI / 100)
    assert infer_grid(fourarm) == {"low": -PI, "high": PI, "points_per_axis": 20, "periodic": True}
    assert infer_grid(half[:, None])["periodic"] is False
    assert infer_grid(full[:, None])["periodic"] is True


def test_grid_errors():
    with pytest.raises(ValueError, match="points_per_axis"):
        regular_grid(0, 0, 1, 1, True)
    with pytest.raises(ValueError, match="low < high"):
        regular_grid(5, 1.0, 0.0, 1, True)
    with pytest.raises(ValueError, match="regular grid"):
        infer_grid(np.zeros((10, 3)))


def test_axes_and_nearest_index_of_grid_points():
    data = small_fourarm()
    assert len(data.axes) == 3
    np.testing.assert_allclose(data.axes[0], np.linspace(-PI, PI, 6, endpoint=False))
    rows = np.arange(data.n_settings)
    np.testing.assert_array_equal(data.nearest_index(data.settings), rows)
    jitter = np.random.default_rng(1).uniform(-0.4, 0.4, data.settings.shape) * data.grid.step
    np.testing.assert_array_equal(data.nearest_index(data.settings + jitter), rows)
    # periodic wrap: a full turn on any axis changes nothing, and just below pi is -pi
    np.testing.assert_array_equal(data.nearest_index(data.settings + 2 * PI * np.array([1, -2, 3])), rows)
    assert data.nearest_index(np.array([PI - 0.01, PI - 0.01, PI - 0.01])) == 0
    assert data.nearest_index(np.zeros((2, 4, 3))).shape == (2, 4)


def test_nearest_index_non_periodic_stays_in_range():
    data = mz_half()
    assert data.nearest_index(np.array([[-1.0], [0.01], [PI + 2.0], [2 * PI - 0.01]])).tolist() == [0, 0, 99, 99]
    with pytest.raises(ValueError, match="shape"):
        data.nearest_index(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="NaN"):
        data.nearest_index(np.array([[np.nan]]))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3), st.integers(2, 12))
def test_nearest_index_is_nearest_periodic_point(theta, points):
    grid = GridSpec(3, points, -PI, PI, True)
    theta = np.array(theta)
    nearest = grid.settings()[grid.nearest_index(theta)]
    distance = np.abs(np.angle(np.exp(1j * (theta - nearest))))
    assert np.all(distance <= grid.step / 2 + 1e-9)


# -- formats --------------------------------------------------------------------------------------
def test_npz_round_trip(tmp_path):
    data = small_fourarm()
    path = data.save(tmp_path / "grid.npz")
    loaded = CalibrationData.load(path)
    assert_same(data, loaded)
    assert loaded.metadata["seed"] == 0 and loaded.metadata["repetitions"] == 50
    with np.load(path, allow_pickle=False) as archive:  # the documented schema, readable without this package
        assert set(archive.files) == {"settings", "counts", "outcome_labels", "metadata_json", "format_version"}
        assert int(archive["format_version"]) == FORMAT_VERSION
        assert set(REQUIRED_METADATA) <= set(json.loads(str(archive["metadata_json"])))


def test_csv_round_trip(tmp_path):
    for data in (small_fourarm(), mz_half()):
        path = data.to_csv(tmp_path / f"{data.family}.csv")
        assert_same(data, CalibrationData.from_csv(path))


def test_csv_import_of_lab_data(tmp_path):
    """A plain lab file: header, rounded settings, rows in any order, no metadata line."""
    data = small_fourarm()
    order = np.random.default_rng(2).permutation(data.n_settings)
    lines = ["phi1,phi2,phi3," + ",".join(f"c{a}{b}" for a, b in FOURARM_OUTCOME_PAIRS)]
    for j in order:
        lines.append(",".join([f"{v:.5f}" for v in data.settings[j]] + [str(c) for c in data.counts[j]]))
    path = tmp_path / "lab.csv"
    path.write_text("\n".join(lines) + "\n")
    imported = CalibrationData.from_csv(path, family="FourArm", metadata={"device": "chip A", "seed": 7})
    np.testing.assert_array_equal(imported.counts, data.counts)
    np.testing.assert_allclose(imported.settings, data.settings, atol=1e-5)
    assert imported.outcome_labels[0] == "c00"
    assert imported.metadata["device"] == "chip A" and imported.metadata["seed"] == 7
    assert imported.metadata["repetitions"] == 50 and imported.periodic and imported.points_per_axis == 6


@pytest.mark.parametrize(
    "text, family, message",
    [
        ("theta,c0,c1\n0.0,3,4\n1.0,2,5\n", None, "needs family"),
        ("theta,c0,c1\n0.0,3,4\n1.0,2,5\n", "FourArm", "10 count columns"),
        ("theta,c0,c1\n0.0,3,4\n1.0,two,5\n", "MZ", "not a number"),
        ("theta,c0,c1\n0.0,3,4\n,2,5\n", "MZ", "NaN"),
        ("theta,c0,c1\n0.0,3,4\n0.0,2,5\n", "MZ", "do not span a range"),
        ("theta,c0,c1\n0.0,3,4\n1.0,2,5\n1.0,2,5\n2.0,1,6\n", "MZ", "repeat grid points"),
        ("theta,c0,c1\n0.0,3,4\n1.0,2\n", "MZ", "row 2 has 2 values"),
        ("theta,c0,c1\n0.0,3,4\n1.0,-2,5\n", "MZ", "non-negative"),
        ("# metadata: {bad json\ntheta,c0,c1\n0.0,3,4\n1.0,2,5\n", "MZ", "not valid JSON"),
    ],
)
def test_csv_errors(tmp_path, text, family, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        CalibrationData.from_csv(path, family=family)


def test_a_byte_order_mark_before_the_metadata_line_is_dropped(tmp_path):
    """Spreadsheets write a UTF-8 byte-order mark first; it used to hide the ``# metadata`` line, whose text was then
    read as the header (a misleading column count)."""
    data = mz_half()
    plain = data.to_csv(tmp_path / "plain.csv")
    marked = tmp_path / "marked.csv"
    marked.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    assert_same(data, CalibrationData.from_csv(marked))
    bare = tmp_path / "bare.csv"  # and before a header without a metadata line: the first column's name is clean
    bare.write_bytes(b"\xef\xbb\xbf" + b"theta,c0,c1\n0.0,3,4\n1.0,2,5\n")
    imported = CalibrationData.from_csv(bare, family="MZ")
    assert imported.outcome_labels == ("c0", "c1")


@pytest.mark.parametrize("labels, error, message", [
    ((0, 1), TypeError, r"outcome_labels must be a sequence of distinct non-empty strings .*got \(0, 1\): 0 is not a "
                        r"string \(it is of type int\)"),
    (np.array([0, 1]), TypeError, "0 is not a string"),
    (("0", "0"), ValueError, r"got \['0'\] more than once"),
    (("0", " "), ValueError, "got an empty label"),
    ("01", TypeError, r"got '01' \(str\)"),
])
def test_outcome_labels_are_distinct_strings(labels, error, message):
    """``outcome_labels=(0, 1)`` used to be accepted, made into the names "0" and "1"."""
    with pytest.raises(error, match=message):
        CalibrationData(**with_change(mz_half(), outcome_labels=labels))


def test_duplicate_count_columns_of_a_csv_are_refused(tmp_path):
    path = tmp_path / "twice.csv"
    path.write_text("theta,c,c\n0.0,3,4\n1.0,2,5\n")
    with pytest.raises(ValueError, match=r"twice\.csv: outcome_labels .* got \['c'\] more than once"):
        CalibrationData.from_csv(path, family="MZ")


def test_csv_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        CalibrationData.from_csv(tmp_path / "missing.csv", family="MZ")


def test_no_overwrite_without_asking(tmp_path):
    data = mz_half()
    for write in (data.save, data.to_csv):
        path = tmp_path / f"out_{write.__name__}"
        write(path)
        before = path.read_bytes()
        with pytest.raises(FileExistsError, match="overwrite=True"):
            write(path)
        assert path.read_bytes() == before
        other = mz_half(seed=1)
        getattr(other, write.__name__)(path, overwrite=True)
        assert path.read_bytes() != before


# -- validation -----------------------------------------------------------------------------------
def parts(data: CalibrationData) -> dict:
    return {"settings": data.settings.copy(), "counts": data.counts.copy(),
            "outcome_labels": data.outcome_labels, "metadata": dict(data.metadata)}


def with_change(data: CalibrationData, **change):
    return {**parts(data), **change}


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda p: p["counts"].__setitem__((3, 0), -1), "non-negative"),
        (lambda p: p.update(counts=p["counts"] + 0.5), "whole numbers"),
        (lambda p: p.update(counts=p["counts"].astype(float) * np.nan), "NaN"),
        (lambda p: p["settings"].__setitem__((5, 0), np.nan), "NaN"),
        (lambda p: p.update(counts=p["counts"][:-1]), "shape mismatch"),
        (lambda p: p.update(counts=np.tile(p["counts"], (1, 2)), outcome_labels=("a", "b", "c", "d")), "2 outcomes"),
        (lambda p: p.update(outcome_labels=("0",)), "1 outcome labels"),
        (lambda p: p.update(counts=np.where(np.arange(100)[:, None] == 7, 0, p["counts"])), "no counts"),
        (lambda p: p["metadata"].pop("seed"), "lacks required keys \\['seed'\\]"),
        (lambda p: p["metadata"].update(family="ThreeArm"), "family"),
        (lambda p: p["metadata"].update(points_per_axis=50), "50 per axis"),
        (lambda p: p["metadata"].update(points_per_axis="many"), "points_per_axis"),
        (lambda p: p["metadata"].update(high=3.0), "not the regular grid"),
        (lambda p: p["metadata"].update(periodic=True), "periodic grid spans 2 pi"),
        (lambda p: p["metadata"].update(repetitions=11), "11 repetitions"),
        (lambda p: p.update(settings=p["settings"][::-1]), "not the regular grid"),
        (lambda p: p.update(settings=np.tile(p["settings"], (1, 3))), "shape \\(M, 1\\)"),
    ],
)
def test_validation_errors_on_construction(change, message):
    arguments = parts(mz_half())
    change(arguments)
    with pytest.raises(ValueError, match=message):
        CalibrationData(**arguments)


def test_unequal_rows_need_repetitions_none():
    data = mz_half()
    counts = data.counts.copy()
    counts[0, 0] += 1
    CalibrationData(data.settings, counts, data.outcome_labels, {**data.metadata, "repetitions": None})


def test_validation_errors_on_load(tmp_path):
    data = mz_half()
    good = {"settings": data.settings, "counts": data.counts, "outcome_labels": np.array(data.outcome_labels),
            "metadata_json": np.array(json.dumps(data.metadata)), "format_version": np.array(FORMAT_VERSION)}

    def load_with(**change):
        arrays = {key: value for key, value in {**good, **change}.items() if value is not None}
        path = tmp_path / "file.npz"
        np.savez(path, **arrays)
        return CalibrationData.load(path)

    assert_same(load_with(), data)
    with pytest.raises(ValueError, match="lacks keys \\['counts'\\]"):
        load_with(counts=None)
    with pytest.raises(ValueError, match="format_version 99"):
        load_with(format_version=np.array(99))
    with pytest.raises(ValueError, match="not valid JSON"):
        load_with(metadata_json=np.array("{family: MZ"))
    with pytest.raises(ValueError, match="non-negative"):
        load_with(counts=-data.counts)
    with pytest.raises(ValueError, match=r"describes 100 grid points .*but there are 50 settings"):
        load_with(settings=data.settings[:50])
    with pytest.raises(ValueError, match="lacks required keys"):
        load_with(metadata_json=np.array(json.dumps({"family": "MZ"})))
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(ValueError, match=r"not an \.npz archive"):
        CalibrationData.load(tmp_path / "junk.npz")
    with pytest.raises(FileNotFoundError):
        CalibrationData.load(tmp_path / "absent.npz")


# -- collect --------------------------------------------------------------------------------------
def test_collect_totals_and_reproducibility():
    data = small_fourarm(repetitions=37, seed=3)
    assert data.counts.shape == (216, 10) and data.counts.dtype == np.int64
    assert np.all(data.counts.sum(axis=1) == 37)
    assert data.metadata["family"] == "FourArm" and data.metadata["device"] == "IdealDevice(FourArmInterferometer())"
    assert_same(data, small_fourarm(repetitions=37, seed=3))
    assert not np.array_equal(data.counts, small_fourarm(repetitions=37, seed=4).counts)
    grid, device = data.settings, IdealDevice(FourArmInterferometer())
    chunked = collect(device, grid, 37, np.random.default_rng(3), progress=False, metadata={"seed": 3}, chunk_size=7)
    assert_same(data, chunked)  # chunking does not change the draws


def test_collect_frequencies_converge_to_device_probabilities():
    device = IdealDevice(MachZehnder(0.8))
    grid = regular_grid(200, 0.0, 2 * PI, 1, endpoint=False)
    data = collect(device, grid, 100_000, np.random.default_rng(5), progress=False)
    probs = device.probabilities(grid)
    sigma = np.sqrt(probs * (1 - probs) / 100_000)
    assert np.max(np.abs(data.frequencies - probs) / np.maximum(sigma, 1e-12)) < 5.0
    assert np.abs(data.frequencies - probs).max() < 0.01


def test_collect_progress_bar_and_errors(capsys):
    device = IdealDevice(MachZehnder())
    grid = regular_grid(10, 0.0, PI, 1, endpoint=True)
    collect(device, grid, 5, np.random.default_rng(0), progress=True)
    assert "collecting" in capsys.readouterr().err
    collect(device, grid, 5, np.random.default_rng(0), progress=False)
    assert "collecting" not in capsys.readouterr().err
    with pytest.raises(ValueError, match="repetitions"):
        collect(device, grid, 0, np.random.default_rng(0), progress=False)
    with pytest.raises(ValueError, match="shape"):
        collect(device, np.zeros((8, 3)), 5, np.random.default_rng(0), progress=False)
    with pytest.raises(TypeError, match="Generator"):
        collect(device, grid, 5, 0, progress=False)
    with pytest.raises(TypeError, match="Device"):
        collect(MachZehnder(), grid, 5, np.random.default_rng(0), progress=False)


def test_csv_example_of_the_format_doc_imports(tmp_path):
    page = (Path(__file__).resolve().parents[1] / "docs" / "calibration-format.md").read_text()
    example = page.split("```csv\n", 1)[1].split("```", 1)[0]
    path = tmp_path / "my_grid.csv"
    path.write_text(example)
    data = CalibrationData.from_csv(path, family="MZ", metadata={"device": "chip A"})
    assert data.n_settings == 4 and not data.periodic and data.metadata["repetitions"] == 100
    assert data.outcome_labels == ("n0", "n1")
