"""Safe, bounded file loading: every loader names the file and the problem, and reads only what headers declare.

Reproduces the file cases of issue 12 (class 4) and fuzzes each loader over file contents (random
bytes, truncations, flipped bytes, wrong dtypes and shapes, huge declared shapes): each either
loads or raises ``ValueError`` naming the file, never another exception and never more memory than
the declared limits.
"""

from __future__ import annotations

import io
import json
import re
import shutil
import tempfile
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.lib import format as npy_format

from baselines.agents import Agent
from interferometer_gym import loading
from interferometer_gym.calibration import MAX_COUNT, CalibrationData
from interferometer_gym.evaluation import load_results, results_to_json, save_results
from interferometer_gym.learned import NNPosterior, SurrogateLikelihood
from interferometer_gym.learned.builders import shipped_file
from interferometer_gym.loading import NpzArchive

ROOT = Path(__file__).resolve().parents[1]
AGENT = ROOT / "baselines" / "pretrained" / "cem-MZ-v0-likelihood-ideal-full.npz"
RESULTS = ROOT / "results" / "mz_likelihood_ideal_half_zero_core.json"
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def arrays_of(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as archive:
        return {key: archive[key] for key in archive.files}


def rewrite(src: Path, dst: Path, drop: tuple[str, ...] = (), **changes: np.ndarray) -> Path:
    """``src``'s arrays with ``changes`` applied and ``drop`` left out, saved to ``dst``."""
    arrays = {key: value for key, value in {**arrays_of(src), **changes}.items() if key not in drop}
    np.savez(dst, **arrays)
    return dst


def npy_member(dtype: str, shape: tuple[int, ...], data: bytes = b"") -> bytes:
    """A ``.npy`` member: a header declaring ``dtype`` and ``shape``, then ``data`` (need not match)."""
    header = {"descr": np.dtype(dtype).str, "fortran_order": False, "shape": shape}
    buffer = io.BytesIO()
    npy_format.write_array_header_1_0(buffer, header)
    return buffer.getvalue() + data


def mz_data() -> CalibrationData:
    return CalibrationData.load(shipped_file("mz-half-ideal", "calibration"))


@pytest.fixture
def calibration_file(tmp_path) -> Path:
    return Path(shutil.copy(shipped_file("mz-half-ideal", "calibration"), tmp_path / "grid.npz"))


@pytest.fixture
def agent_file(tmp_path) -> Path:
    shutil.copy(AGENT.with_suffix(".json"), tmp_path / "agent.json")
    return Path(shutil.copy(AGENT, tmp_path / "agent.npz"))


def raises_naming(path: Path, match: str = ""):
    """``pytest.raises(ValueError)`` whose message names ``path`` and then matches ``match``."""
    return pytest.raises(ValueError, match=f"(?s){re.escape(str(path))}.*{match}")


# -- the .npz reader --------------------------------------------------------------------------------
def test_reader_reads_what_numpy_wrote(tmp_path):
    path = tmp_path / "a.npz"
    arrays = {"f": np.arange(6.0).reshape(2, 3), "F": np.asfortranarray(np.arange(6).reshape(2, 3)),
              "s": np.array("text"), "b": np.array([True, False]), "e": np.zeros((0, 3))}
    np.savez_compressed(path, **arrays)
    with NpzArchive(path, "test") as archive:
        assert archive.keys == tuple(arrays)
        for key, value in arrays.items():
            got = archive.read(key)
            assert got.dtype == value.dtype and got.shape == value.shape
            np.testing.assert_array_equal(got, value)
        assert archive.read_string("s") == "text"


@pytest.mark.parametrize("content, problem", [
    (b"", "not an .npz archive"),
    (b"theta,n0,n1\n0.0,1,2\n", "not an .npz archive"),
    (b"PK\x05\x06" + b"\0" * 18, "empty"),
])
def test_not_an_archive(tmp_path, content, problem):
    path = tmp_path / "bad.npz"
    path.write_bytes(content)
    with raises_naming(path, problem):
        NpzArchive(path, "test")


def test_object_arrays_are_refused_without_unpickling(tmp_path):
    path = tmp_path / "pickle.npz"
    with zipfile.ZipFile(path, "w") as archive, archive.open("x.npy", "w") as member:
        npy_format.write_array(member, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with raises_naming(path, "dtype object.*no pickles"):
        NpzArchive(path, "test")


@pytest.mark.parametrize("header", [b"{'descr': '<f8', 'shape': (1,\n", b"{'descr': 5}\n", b"\xae\n",
                                    b"(" * 300 + b"\n"])
def test_broken_npy_headers(tmp_path, header):
    path = tmp_path / "a.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("x.npy", b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header)
    with raises_naming(path, "member 'x.npy' has no valid .npy header"):
        NpzArchive(path, "test")


def test_member_limits(tmp_path):
    path = tmp_path / "many.npz"
    np.savez(path, **{f"a{i}": np.zeros(1) for i in range(5)})
    with raises_naming(path, "5 members, more than the limit of 4"):
        NpzArchive(path, "test", max_members=4)
    with raises_naming(path, "more than the limit of 4 bytes per array"):
        NpzArchive(path, "test", max_array_bytes=4)
    with raises_naming(path, "declare 40 bytes together, more than the limit of 32"):
        NpzArchive(path, "test", max_total_bytes=32)
    with zipfile.ZipFile(path, "a") as archive:
        archive.writestr("notes.txt", "hello")
    with raises_naming(path, "'notes.txt' is not a .npy array"):
        NpzArchive(path, "test")


def test_expected_dtype_and_shape_are_checked_before_reading(tmp_path):
    path = tmp_path / "a.npz"
    np.savez(path, x=np.zeros((4, 2)))
    with NpzArchive(path, "test") as archive:
        with raises_naming(path, "x has dtype float64, expected integer"):
            archive.read("x", "i")
        with raises_naming(path, r"x has shape \(4, 2\), expected \(any, 3\)"):
            archive.read("x", "f", (None, 3))
        with raises_naming(path, "no array 'y'"):
            archive.read("y")


def write_bomb(path: Path, declared: tuple[int, ...], data_bytes: int, key: str = "counts") -> Path:
    """A deflated member of ``data_bytes`` zeros whose header declares int64 ``declared``, next to valid keys."""
    arrays = arrays_of(shipped_file("mz-half-ideal", "calibration"))
    np.savez(path, **{k: v for k, v in arrays.items() if k != key})
    with zipfile.ZipFile(path, "a", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open(f"{key}.npy", "w", force_zip64=True) as member:
            member.write(npy_member("<i8", declared))
            block = bytes(2**20)
            for _ in range(data_bytes // len(block)):
                member.write(block)
    return path


def peak_memory(function) -> int:
    tracemalloc.start()
    try:
        function()
    except ValueError:
        pass
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def test_deflate_bomb_is_refused_from_its_header_with_bounded_memory(tmp_path, monkeypatch):
    # 64 MB of zeros deflate to about 64 kB; the header declares all of it
    path = write_bomb(tmp_path / "bomb.npz", (2**23,), 2**26)
    assert path.stat().st_size < 2**18
    monkeypatch.setattr(loading, "MAX_ARRAY_BYTES", 2**24)
    with raises_naming(path, "more than the limit of 16777216 bytes per array"):
        CalibrationData.load(path)
    assert peak_memory(lambda: CalibrationData.load(path)) < 2**21


def test_member_with_more_data_than_declared_is_refused_unread(tmp_path):
    path = write_bomb(tmp_path / "bomb.npz", (100, 2), 2**26)
    with raises_naming(path, "holds 67108864 data bytes, but its header declares shape"):
        CalibrationData.load(path)
    assert peak_memory(lambda: CalibrationData.load(path)) < 2**21


def test_array_of_the_wrong_shape_is_refused_before_its_data_are_read(tmp_path):
    # within the size limits, but not the shape the metadata imply: refused before inflating 64 MB
    path = write_bomb(tmp_path / "big.npz", (2**22, 2), 2**26)
    with raises_naming(path, r"counts has shape \(4194304, 2\), expected \(100, 2\)"):
        CalibrationData.load(path)
    assert peak_memory(lambda: CalibrationData.load(path)) < 2**21


def test_huge_declared_shape_is_refused(tmp_path):
    path = tmp_path / "huge.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("counts.npy", npy_member("<i8", (200_000_000, 2)))
    with raises_naming(path, "3200000000 bytes"):
        CalibrationData.load(path)


# -- calibration data -------------------------------------------------------------------------------
def write_csv(path: Path, rows: list[str]) -> Path:
    path.write_text("theta,n0,n1\n" + "\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("count, problem", [
    ("1e19", "counts must be at most 9223372036854775807"),
    ("-3", "non-negative"),
    ("1.5", "whole numbers"),
    ("nan", "NaN"),
    ("", "NaN"),
    ("inf", "NaN or infinite"),
])
def test_csv_bad_counts_name_the_file(tmp_path, count, problem):
    path = write_csv(tmp_path / "grid.csv", ["0.0,5,5", f"1.0,{count},5", "2.0,5,5", "3.0,5,5"])
    with raises_naming(path, problem):
        CalibrationData.from_csv(path, family="MZ")


def test_row_totals_beyond_int64_are_refused(tmp_path):
    half = 2**62
    path = write_csv(tmp_path / "grid.csv", ["0.0,5,5", f"1.0,{half},{half}", "2.0,5,5", "3.0,5,5"])
    with raises_naming(path, "add up to more than 9223372036854775807.*rows \\[1\\]"):
        CalibrationData.from_csv(path, family="MZ")
    data = mz_data()
    counts = data.counts.copy()
    counts[3] = [MAX_COUNT, 1]
    with pytest.raises(ValueError, match="add up to more than"):
        CalibrationData(data.settings, counts, data.outcome_labels, {**data.metadata, "repetitions": None})
    counts[3] = [MAX_COUNT - 1, 1]  # exactly the int64 maximum: fine
    loaded = CalibrationData(data.settings, counts, data.outcome_labels, {**data.metadata, "repetitions": None})
    assert loaded.frequencies.min() >= 0


def test_csv_that_is_not_text_or_csv(tmp_path):
    path = tmp_path / "grid.csv"
    path.write_bytes(b"theta,n0,n1\n\xff\xfe,1,2\n")
    with raises_naming(path, "not UTF-8"):
        CalibrationData.from_csv(path, family="MZ")
    path.write_text("theta,n0,n1\n0.0,1\x00,2\n")
    with raises_naming(path, "not a readable CSV|not a number"):
        CalibrationData.from_csv(path, family="MZ")
    path.write_text("# metadata: [1, 2]\ntheta,n0,n1\n0.0,1,2\n")
    with raises_naming(path, "JSON object"):
        CalibrationData.from_csv(path, family="MZ")
    path.write_text("# metadata: {\"low\": NaN}\ntheta,n0,n1\n0.0,1,2\n")
    with raises_naming(path, "NaN is not a JSON number"):
        CalibrationData.from_csv(path, family="MZ")


@pytest.mark.parametrize("version, problem", [
    (np.array(1.9), "format_version has dtype float64, expected"),
    (np.array(1.0), "format_version has dtype float64"),
    (np.array(True), "format_version has dtype bool"),
    (np.array([1]), r"format_version has shape \(1,\), expected \(\)"),
    (np.array(2), "has format_version 2"),
])
def test_format_version_must_be_exactly_a_supported_integer(calibration_file, version, problem):
    rewrite(calibration_file, calibration_file, format_version=version)
    with raises_naming(calibration_file, problem):
        CalibrationData.load(calibration_file)


@pytest.mark.parametrize("change, problem", [
    ({"family": "Sagnac"}, r"family must be one of \['FourArm', 'MZ'\]"),
    ({"family": ["MZ"]}, r"family must be one of \['FourArm', 'MZ'\]"),
    ({"points_per_axis": 1e300}, r"metadata describes 1e\+300 grid points \(1e\+300 per axis\), but there are 100"),
    ({"points_per_axis": "100"}, "points_per_axis an integer"),
    ({"points_per_axis": 50}, "metadata describes 50 grid points"),
    ({"periodic": "no"}, "periodic a bool"),
    ({"low": "0"}, "low/high must be numbers"),
    ({"repetitions": [10]}, "repetitions must be a positive integer"),
    ({"repetitions": 10.5}, "repetitions must be a positive integer"),
])
def test_metadata_is_validated_on_load(calibration_file, change, problem):
    data = mz_data()
    rewrite(calibration_file, calibration_file, metadata_json=np.array(json.dumps({**data.metadata, **change})))
    with raises_naming(calibration_file, problem):
        CalibrationData.load(calibration_file)


def test_metadata_json_must_be_an_object(calibration_file):
    rewrite(calibration_file, calibration_file, metadata_json=np.array("[1, 2]"))
    with raises_naming(calibration_file, "metadata_json must hold a JSON object"):
        CalibrationData.load(calibration_file)


def test_truncated_and_flipped_calibration_files(calibration_file):
    content = calibration_file.read_bytes()
    for cut in (0, 10, len(content) // 2, len(content) - 1):
        calibration_file.write_bytes(content[:cut])
        with raises_naming(calibration_file):
            CalibrationData.load(calibration_file)


# -- networks ---------------------------------------------------------------------------------------
@pytest.fixture
def nn_file(tmp_path) -> Path:
    return Path(shutil.copy(shipped_file("mz-half-ideal", "nn"), tmp_path / "mz.nn.npz"))


@pytest.fixture
def surrogate_file(tmp_path) -> Path:
    return Path(shutil.copy(shipped_file("mz-half-ideal", "surrogate"), tmp_path / "mz.surrogate.npz"))


def test_network_missing_arrays_are_named(nn_file):
    rewrite(nn_file, nn_file, drop=("bias_0",))
    with raises_naming(nn_file, r"lacks arrays \['bias_0'\]"):
        NNPosterior.load(nn_file)


def test_network_nan_weights_are_refused_at_load(nn_file, surrogate_file):
    weight = arrays_of(nn_file)["weight_1"].copy()
    weight[3, 4] = np.nan
    rewrite(nn_file, nn_file, weight_1=weight)
    with raises_naming(nn_file, "weight_1 contains NaN or infinite values"):
        NNPosterior.load(nn_file)
    bias = arrays_of(surrogate_file)["bias_2"].copy()
    bias[0] = np.inf
    rewrite(surrogate_file, surrogate_file, bias_2=bias)
    with raises_naming(surrogate_file, "bias_2 contains NaN or infinite values"):
        SurrogateLikelihood.load(surrogate_file)


@pytest.mark.parametrize("make_prior", [lambda p: -p, lambda p: 0 * p, lambda p: p - 2 * p.max() * (p == p.max())])
def test_negative_or_zero_prior_is_refused(nn_file, make_prior):
    prior = arrays_of(nn_file)["prior"]
    rewrite(nn_file, nn_file, prior=make_prior(prior))
    with raises_naming(nn_file, "prior must be non-negative and not all zero"):
        NNPosterior.load(nn_file)


def test_network_shapes_are_checked_against_each_other(nn_file):
    rewrite(nn_file, nn_file, weight_2=np.zeros((64, 65), dtype=np.float32))
    with raises_naming(nn_file, r"weight_2 has shape \(64, 65\), expected \(any, 64\)"):
        NNPosterior.load(nn_file)
    rewrite(nn_file, nn_file, weight_2=np.zeros((64, 64), dtype=np.float32), prior=np.ones(7))
    with raises_naming(nn_file, r"prior has shape \(7,\), expected \(100,\)"):
        NNPosterior.load(nn_file)


def test_saving_a_network_that_would_not_load_back_is_refused_before_writing(tmp_path):
    from interferometer_gym.learned.network_file import save_network

    path = tmp_path / "net.npz"
    w, b = [np.zeros((4, 3)), np.zeros((2, 4))], [np.zeros(4), np.zeros(2)]
    meta = {"family": "MZ"}
    with pytest.raises(ValueError, match="one bias per weight matrix"):
        save_network(path, "nn_posterior", w, b[:1], meta)
    with pytest.raises(ValueError, match="layer 1"):
        save_network(path, "nn_posterior", [w[0], np.zeros((2, 5))], b, meta)
    with pytest.raises(ValueError, match="layer 0"):
        save_network(path, "nn_posterior", w, [np.zeros(3), b[1]], meta)
    assert not path.exists()
    save_network(path, "nn_posterior", w, b, meta)
    assert path.exists()


def test_network_family_is_checked_at_load(nn_file, surrogate_file):
    assert NNPosterior.load(nn_file, family="MZ").family == "MZ"
    with raises_naming(nn_file, "a network for family MZ, not FourArm"):
        NNPosterior.load(nn_file, family="FourArm")
    with raises_naming(surrogate_file, "a network for family MZ, not FourArm"):
        SurrogateLikelihood.load(surrogate_file, family="FourArm")
    # an MZ network whose metadata claim FourArm: the layers do not fit the family
    for path, loader in ((nn_file, NNPosterior.load), (surrogate_file, SurrogateLikelihood.load)):
        meta = json.loads(str(arrays_of(path)["metadata_json"]))
        rewrite(path, path, metadata_json=np.array(json.dumps({**meta, "family": "FourArm"})))
        with raises_naming(path, "family FourArm has"):
            loader(path)


def test_network_metadata_is_validated(nn_file):
    meta = json.loads(str(arrays_of(nn_file)["metadata_json"]))
    for change, problem in (({"n_layers": 10**9}, "n_layers must be an integer"), ({"version": True}, "version-1"),
                            ({"grid": {**meta["grid"], "points_per_axis": 100.0}}, "points_per_axis"),
                            ({"grid": "coarse"}, "grid must be a JSON object")):
        rewrite(nn_file, nn_file, metadata_json=np.array(json.dumps({**meta, **change})))
        with raises_naming(nn_file, problem):
            NNPosterior.load(nn_file)


# -- agents -----------------------------------------------------------------------------------------
def test_agent_bad_json_names_the_file(agent_file):
    meta_path = agent_file.with_suffix(".json")
    meta_path.write_text("{\"agent\": \"cem\",")
    with raises_naming(meta_path, "not valid JSON"):
        Agent.load(agent_file)
    meta_path.write_text("[1]")
    with raises_naming(meta_path, "must be a JSON object"):
        Agent.load(agent_file)


def test_agent_nan_parameters_are_refused_at_load(agent_file):
    params = arrays_of(agent_file)["params"].copy()
    params[5] = np.nan
    rewrite(agent_file, agent_file, params=params)
    with raises_naming(agent_file, "params contains NaN or infinite values"):
        Agent.load(agent_file)


def test_agent_array_shapes_are_checked_against_the_metadata(agent_file):
    params = arrays_of(agent_file)["params"]
    rewrite(agent_file, agent_file, params=params[:-1])
    with raises_naming(agent_file, "do not fit the metadata.*needs 177 parameters, got 176"):
        Agent.load(agent_file)
    rewrite(agent_file, agent_file, params=params[None])
    with raises_naming(agent_file, "do not fit the metadata.*holds {'params': \\(1, 177\\)}"):
        Agent.load(agent_file)
    rewrite(agent_file, agent_file, params=params, extra=np.zeros(3))
    with raises_naming(agent_file, "do not fit the metadata"):
        Agent.load(agent_file)


def test_agent_with_infinite_observation_bounds_loads(tmp_path):
    """A PPO agent on a policy of unbounded inputs (SB3 lets an observation space be infinite) saves infinite
    bounds, and loads."""
    from baselines.ppo import PPOConfig, train_ppo

    config = PPOConfig(num_envs=2, n_steps=4, batch_size=8, total_timesteps=8)
    agent = train_ppo("FourArm-v0", {"n_probes": 4, "n_particles": 16}, config, seed=0)
    space = agent.policy.observation_space
    space.low[:], space.high[:] = -np.inf, np.inf
    agent = Agent.load(agent.save(tmp_path / "ppo"))
    assert np.isinf(agent.policy.observation_space.low).all()


# -- results ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("value, problem", [
    ("NaN", "NaN is not a JSON number"),
    ("Infinity", "Infinity is not a JSON number"),
    ("-Infinity", "-Infinity is not a JSON number"),
    ("1e999", "out of the float range"),
    ("-0.5", "negative values"),
])
def test_results_with_bad_curve_values_are_refused(tmp_path, value, problem):
    text = RESULTS.read_text()
    results = json.loads(text)
    first = results["curves"]["strict_mean"][0]
    path = tmp_path / "r.json"
    path.write_text(text.replace(f'"strict_mean": [{first!r}', f'"strict_mean": [{value}', 1))
    assert path.read_text() != text
    with raises_naming(path, problem):
        load_results(path)


def test_save_results_never_writes_nan(tmp_path):
    results = load_results(RESULTS)
    results["curves"]["strict_mean"][2] = float("nan")
    with pytest.raises(ValueError, match="at curves/strict_mean/2: NaN or infinity"):
        save_results(results, tmp_path / "r.json")
    assert not (tmp_path / "r.json").exists()
    results["curves"]["strict_mean"][2] = 1.0
    results["summary"]["10"]["outlier_rate"] = float("inf")
    with pytest.raises(ValueError, match="at summary/10/outlier_rate: NaN or infinity"):
        save_results(results, tmp_path / "r.json")
    with pytest.raises(ValueError, match="Out of range float"):
        results_to_json(results)


def test_valid_results_round_trip_unchanged(tmp_path):
    results = load_results(RESULTS)
    assert results == json.loads(RESULTS.read_text())
    assert results_to_json(results) == RESULTS.read_text()


# -- fuzzing over file contents ---------------------------------------------------------------------
def valid_bytes() -> dict[str, bytes]:
    return {
        "calibration": shipped_file("mz-half-ideal", "calibration").read_bytes(),
        "compressed_nn": shipped_file("mz-half-ideal", "nn").read_bytes(),
        "surrogate": shipped_file("mz-half-ideal", "surrogate").read_bytes(),
        "agent": AGENT.read_bytes(),
        "results": RESULTS.read_bytes(),
        "csv": csv_text(mz_data()).encode(),
    }


def csv_text(data: CalibrationData) -> str:
    with tempfile.TemporaryDirectory() as folder:
        return data.to_csv(Path(folder) / "grid.csv").read_text()


VALID = valid_bytes()


def mutations(content: bytes) -> st.SearchStrategy[bytes]:
    """Random bytes, truncations at random offsets, and copies with a few bytes flipped."""
    n = len(content)
    flips = st.lists(st.tuples(st.integers(0, n - 1), st.integers(1, 255)), min_size=1, max_size=4)
    return st.one_of(
        st.binary(max_size=256),
        st.integers(0, n - 1).map(lambda cut: content[:cut]),
        flips.map(lambda changes: _flip(content, changes)),
    )


def _flip(content: bytes, changes: list[tuple[int, int]]) -> bytes:
    data = bytearray(content)
    for where, mask in changes:
        data[where] ^= mask
    return bytes(data)


def arrays_strategy() -> st.SearchStrategy[np.ndarray]:
    """Arrays of assorted dtypes and small shapes, including NaN and infinities."""
    dtypes = st.sampled_from(["<f8", "<f4", "<i8", "<u8", ">i4", "|b1", "<U3"])
    shapes = st.lists(st.integers(0, 4), max_size=3).map(tuple)
    return st.builds(_filled, dtypes, shapes, st.sampled_from([0.0, 1.0, -1.0, np.nan, np.inf, 1e19]))


def _filled(dtype: str, shape: tuple[int, ...], value: float) -> np.ndarray:
    if dtype == "<U3":
        return np.full(shape, "abc")
    with np.errstate(invalid="ignore"):  # NaN cast to an integer: any value will do
        return np.full(shape, value).astype(dtype)


def assert_loads_or_names(path: Path, load) -> None:
    try:
        load(path)
    except ValueError as err:
        assert str(path.with_suffix("")) in str(err), f"the error does not name the file: {err}"


LOADERS = {
    "calibration": (CalibrationData.load, "npz"),
    "compressed_nn": (NNPosterior.load, "npz"),
    "surrogate": (SurrogateLikelihood.load, "npz"),
    "agent": (Agent.load, "npz"),
    "results": (load_results, "json"),
    "csv": (lambda path: CalibrationData.from_csv(path, family="MZ"), "csv"),
}


@pytest.mark.parametrize("kind", sorted(LOADERS))
@FUZZ
@given(data=st.data())
def test_fuzz_file_contents(tmp_path, kind, data):
    load, suffix = LOADERS[kind]
    path = tmp_path / f"file.{suffix}"
    if kind == "agent":
        shutil.copy(AGENT.with_suffix(".json"), path.with_suffix(".json"))
    path.write_bytes(data.draw(mutations(VALID[kind])))
    assert_loads_or_names(path, load)


@pytest.mark.parametrize("kind", ["calibration", "compressed_nn", "surrogate", "agent"])
@FUZZ
@given(data=st.data())
def test_fuzz_wrong_dtypes_shapes_and_huge_declared_shapes(tmp_path, kind, data):
    load, _ = LOADERS[kind]
    src = tmp_path / "valid.npz"
    src.write_bytes(VALID[kind])
    path = tmp_path / "file.npz"
    if kind == "agent":
        shutil.copy(AGENT.with_suffix(".json"), path.with_suffix(".json"))
    arrays = arrays_of(src)
    key = data.draw(st.sampled_from(sorted(arrays)))
    if data.draw(st.booleans()):
        rewrite(src, path, **{key: data.draw(arrays_strategy())})
    else:  # a header declaring a huge shape (with a few data bytes)
        np.savez(path, **{k: v for k, v in arrays.items() if k != key})
        shape = tuple(data.draw(st.lists(st.integers(0, 2**40), min_size=1, max_size=3)))
        with zipfile.ZipFile(path, "a") as archive:
            archive.writestr(f"{key}.npy", npy_member(data.draw(st.sampled_from(["<f8", "<i8", "<U9"])), shape,
                                                      b"\0" * 64))
    tracemalloc.start()
    try:
        assert_loads_or_names(path, load)
        assert tracemalloc.get_traced_memory()[1] < 2**26
    finally:
        tracemalloc.stop()


def test_text_files_are_bounded_and_deeply_nested_json_is_refused(tmp_path, monkeypatch):
    path = tmp_path / "r.json"
    path.write_text("[" * 100_000)
    with raises_naming(path, "nested too deeply"):
        load_results(path)
    monkeypatch.setattr(loading, "MAX_TEXT_BYTES", 1000)
    with raises_naming(path, "100000 bytes, more than the limit of 1000"):
        load_results(path)
    csv = write_csv(tmp_path / "grid.csv", ["0.0,5,5"] * 200)
    with raises_naming(csv, "more than the limit of 1000"):
        CalibrationData.from_csv(csv, family="MZ")


def test_a_leading_byte_order_mark_is_dropped_from_text_files(tmp_path):
    """Spreadsheets and some editors write a UTF-8 byte-order mark first: JSON and CSV files read as without it
    (it used to hide a CSV's ``# metadata`` line, whose text then counted as the header's columns)."""
    path = tmp_path / "marked.json"
    path.write_bytes(b"\xef\xbb\xbf" + b'{"a": [1, 2]}')
    assert loading.read_json(path, "test") == {"a": [1, 2]}
    assert loading.read_text(path, "test") == '{"a": [1, 2]}'
    path.write_bytes(b'{"a": 1}\xef\xbb\xbf')  # anywhere else it is a character like any other
    with raises_naming(path, "not valid JSON"):
        loading.read_json(path, "test")
