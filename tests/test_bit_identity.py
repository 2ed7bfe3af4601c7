"""Bit identity: seeded rollouts of every shipped env variant and agent equal those recorded before a refactor.

``tests/fixtures/rollouts.npz`` was recorded on main before the architecture refactor (issue 10), by
running this file as a script: ``python tests/test_bit_identity.py [--overwrite]``. The tests replay
the same rollouts through the public interface (``gym.make``, ``gym.make_vec``, ``baselines``,
``interferometer_gym.evaluation.rollout_info``) and compare observations, rewards, terminations and
every step-info entry, single and vector env, and the Qloss and controls of every agent of
``results/*.json`` on its first core-protocol episodes (2 truths x 2 repetitions).

Integers, booleans and outcomes must be equal; floats within :data:`ULPS` units in the last place of the
array's largest magnitude (:func:`assert_recorded`). Bit identity across processors is not a property of
floating point: vectorised libm, BLAS and reductions round differently on AVX-512 and AVX2 CPUs, by one or
two ulps per operation (measured on an AVX2 EPYC against the AVX-512 recording: at most 12 float64 ulps
after 100 probes). Any change of algorithm moves these numbers by far more. The cases whose numbers pass
through a float32 network (:data:`FLOAT32_UPDATES`: the NN posterior and the surrogate network, whose
torch kernels also differ between CPUs) are compared in float32 ulps (at most 8 measured). Exact equality
stays where both sides run on the same machine (``tests/test_vector_parity.py``, seeded reruns). The recording
holds on the numerical stack ``constraints.txt`` pins: a LAPACK that returns an eigenvector of the Liu-West move's
covariance with the other sign (SciPy 1.10's, often) mirrors the move's noise, an equally distributed but
different trajectory (docs/design.md §5.2), so CI runs pyproject's lower bounds without this file.
Re-record only for a deliberate behaviour change, and say so in the commit; a new results file gets its
entry with ``--add-missing``, a deliberately changed agent a new one with ``--replace-agent STEM``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

FIXTURES = Path(__file__).parent / "fixtures"
FIXTURE = FIXTURES / "rollouts.npz"
RESULTS = Path(__file__).resolve().parents[1] / "results"

#: (label, env id, kwargs, steps): single-env and vector-env rollouts under random actions.
ENV_CASES: list[tuple[str, str, dict[str, Any], int]] = [
    ("mz_full", "interferometer_gym:MZ-v0", {}, 30),
    ("mz_half", "interferometer_gym:MZ-v0", {"phase_range": "half"}, 30),
    ("mz_vis", "interferometer_gym:MZ-v0", {"visibility": 0.9}, 30),
    ("mz_imperfect", "interferometer_gym:MZ-v0", {"device": "imperfect"}, 30),
    ("fa_likelihood", "interferometer_gym:FourArm-v0", {}, 30),
    ("fa_likelihood_chip", "interferometer_gym:FourArm-v0", {"device": "imperfect"}, 30),
    ("fa_grid", "interferometer_gym:FourArm-v0", {"particles": "grid", "n_particles": 512}, 30),
    ("fa_noresample", "interferometer_gym:FourArm-v0", {"resample": False, "n_particles": 300}, 30),
    ("fa_learned", "interferometer_gym:FourArm-v0", {"update": "learned"}, 30),
    ("fa_learned_chip", "interferometer_gym:FourArm-v0", {"update": "learned", "device": "imperfect"}, 30),
    ("fa_frequency", "interferometer_gym:FourArm-v0", {"update": "frequency"}, 30),
    ("fa_surrogate", "interferometer_gym:FourArm-v0", {"update": "surrogate", "n_particles": 200,
                                                         "update_options": {"evaluation": "network"}}, 12),
    ("fa_device", "interferometer_gym:FourArm-v0", {"update": "device", "device": "imperfect",
                                                     "n_particles": 200}, 12),
]
#: The step-info entries recorded.
INFO_KEYS = ("true_phase", "estimate", "qloss", "outcome", "probes_used", "control", "belief_fallback")
#: Tolerance of a recorded float: this many units in the last place of the array's largest magnitude
#: (an array-wide scale, since rewards are differences of O(1) traces).
ULPS = 32
#: Updates whose numbers carry float32 precision: a torch network (the NN posterior, the surrogate) makes them.
FLOAT32_UPDATES = ("learned", "surrogate")
N_PROBES = 10  # short episodes, so that the rollouts cross episode ends and autoresets
NUM_ENVS = 3

def agent_cases() -> list[tuple[str, str, dict[str, Any], str]]:
    """One case per shipped results file of a probe-count env: its env, variant kwargs and agent (a resource task's
    file, ``<task>_<agent>_resource.json``, has no core-protocol episodes to replay)."""
    cases = []
    for path in sorted(RESULTS.glob("*.json")):
        data = json.loads(path.read_text())
        if "variant" not in data:  # a resource env's results (evaluation.resource.RESOURCE_RESULTS_SCHEMA)
            continue
        name = data["agent"]["name"].replace("-", "_")
        cases.append((path.stem, data["env"], dict(data["variant"]["env_kwargs"]), name))
    return cases


def single_rollout(env_id: str, kwargs: dict[str, Any], steps: int) -> dict[str, np.ndarray]:
    env = gym.make(env_id, n_probes=N_PROBES, **kwargs)
    rng = np.random.default_rng(7)
    out: dict[str, list] = {"obs": [], "reward": [], "terminated": [], **{k: [] for k in INFO_KEYS}}
    obs, info = env.reset(seed=11)
    out["obs"].append(obs)
    for _ in range(steps):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        out["obs"].append(obs)
        out["reward"].append(reward)
        out["terminated"].append(terminated)
        for k in INFO_KEYS:
            out[k].append(info[k])
        if terminated or truncated:
            obs, info = env.reset()
            out["obs"].append(obs)
    env.close()
    return {k: np.asarray(v) for k, v in out.items()}


def vector_rollout(env_id: str, kwargs: dict[str, Any], steps: int) -> dict[str, np.ndarray]:
    env = gym.make_vec(env_id, num_envs=NUM_ENVS, vectorization_mode="vector_entry_point", n_probes=N_PROBES,
                       **kwargs)
    rng = np.random.default_rng(8)
    out: dict[str, list] = {"obs": [], "reward": [], "terminated": [], **{k: [] for k in INFO_KEYS}}
    obs, info = env.reset(seed=21)
    out["obs"].append(obs)
    for _ in range(steps):
        actions = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        obs, reward, terminated, _truncated, info = env.step(actions)
        out["obs"].append(obs)
        out["reward"].append(reward)
        out["terminated"].append(terminated)
        for k in INFO_KEYS:
            out[k].append(info[k])
    env.close()
    return {k: np.asarray(v) for k, v in out.items()}


def agent_rollout(env_id: str, kwargs: dict[str, Any], name: str) -> np.ndarray:
    """Qloss (2 truths x 2 repetitions x 100 probes) of the agent on the first core-protocol episodes."""
    import baselines
    from interferometer_gym.evaluation import EVALUATION_SEED, protocol_truths, rollout_info

    gym_id = f"interferometer_gym:{env_id}"
    if name in ("cem", "ppo"):  # the variant names the shipped agent; the results' other env kwargs (modes) do not
        variant = {k: v for k, v in kwargs.items() if k in ("update", "device", "phase_range")}
        agent = baselines.load_agent(name, env_id=env_id, **variant)
    else:
        agent = baselines.make_agent(name, gym.make(gym_id, **kwargs), seed=0)
    phase_range = kwargs.get("phase_range")
    truths = protocol_truths(env_id, "core", phase_range)[:2]
    info = rollout_info(agent, gym_id, kwargs, truths, 2, EVALUATION_SEED, keys=("qloss", "control"))
    return np.stack([info["qloss"], info["control"].sum(axis=-1)])


def record() -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}
    for label, env_id, kwargs, steps in ENV_CASES:
        for mode, fn in (("single", single_rollout), ("vector", vector_rollout)):
            for key, value in fn(env_id, kwargs, steps).items():
                arrays[f"env/{label}/{mode}/{key}"] = value
        print("recorded", label, flush=True)
    for stem, env_id, kwargs, name in agent_cases():
        arrays[f"agent/{stem}"] = agent_rollout(env_id, kwargs, name)
        print("recorded", stem, flush=True)
    return arrays


ROLLOUTS = {"single": single_rollout, "vector": vector_rollout}


def assert_recorded(actual: np.ndarray, desired: np.ndarray, float32_pipeline: bool, what: str) -> None:
    """``actual`` equals the recording: exactly for integers and booleans, within :data:`ULPS` ulps for floats
    (of float32 where the pipeline passes a float32 network or the array is float32, else of float64)."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    assert actual.shape == desired.shape and actual.dtype == desired.dtype, \
        f"{what}: {actual.dtype}{actual.shape} recorded as {desired.dtype}{desired.shape}"
    if desired.dtype.kind != "f" or desired.size == 0:
        np.testing.assert_array_equal(actual, desired, err_msg=what)
        return
    np.testing.assert_array_equal(np.isnan(actual), np.isnan(desired), err_msg=f"{what}: NaN pattern")
    eps = np.finfo(np.float32 if float32_pipeline else desired.dtype).eps
    scale = float(np.nanmax(np.abs(desired))) or 1.0
    error = float(np.nanmax(np.abs(actual.astype(np.float64) - desired))) if np.isfinite(desired).any() else 0.0
    assert error <= ULPS * eps * scale, \
        f"{what}: {error / (eps * scale):.1f} ulps (> {ULPS}) of its largest value {scale} from the recording"


def carries_float32(kwargs: dict[str, Any]) -> bool:
    return kwargs.get("update") in FLOAT32_UPDATES


@pytest.fixture(scope="module")
def recorded() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return dict(data)


@pytest.mark.parametrize("mode", sorted(ROLLOUTS))
@pytest.mark.parametrize("case", ENV_CASES, ids=[c[0] for c in ENV_CASES])
def test_env_rollouts_match_recording(recorded, case, mode):
    label, env_id, kwargs, steps = case
    for key, value in ROLLOUTS[mode](env_id, kwargs, steps).items():
        assert_recorded(value, recorded[f"env/{label}/{mode}/{key}"], carries_float32(kwargs), f"{label} {mode} {key}")


@pytest.mark.parametrize("case", agent_cases(), ids=[c[0] for c in agent_cases()])
def test_agent_rollouts_match_recording(recorded, case):
    stem, env_id, kwargs, name = case
    assert_recorded(agent_rollout(env_id, kwargs, name), recorded[f"agent/{stem}"], carries_float32(kwargs), stem)


def test_the_tolerance_catches_a_change():
    recorded = np.array([0.5, -2.0, 1e-3])
    eps = np.finfo(float).eps
    assert_recorded(recorded + 4 * eps, recorded, False, "a few ulps")
    with pytest.raises(AssertionError, match="ulps"):
        assert_recorded(recorded + 1e-12, recorded, False, "an algorithm's change")
    with pytest.raises(AssertionError, match="ulps"):
        assert_recorded(recorded + 1e-5, recorded, True, "float32 pipeline")
    with pytest.raises(AssertionError):
        assert_recorded(np.array([1, 2, 4]), np.array([1, 2, 3]), False, "outcomes are exact")
    with pytest.raises(AssertionError, match="recorded as"):
        assert_recorded(recorded.astype(np.float32), recorded, False, "dtype")


def test_every_results_file_is_covered(recorded):
    assert {f"agent/{c[0]}" for c in agent_cases()} <= set(recorded)


def test_the_evaluator_fixtures_are_those_recorded():
    """The evaluator's fixtures (``tests/fixtures/*.json``, written by ``tests/fixtures/make_fixtures.py``) are what
    ``evaluate`` gives now, the env id resolved once into its config (floats within 1e-9 relative: any machine with
    the pinned stack; the FourArm cloud's move differs on SciPy 1.10, as above)."""
    from interferometer_gym.evaluation import evaluate

    sys.path.insert(0, str(FIXTURES))
    try:
        from make_fixtures import FIXTURES as CASES
    finally:
        sys.path.remove(str(FIXTURES))
    for file_name, name, agent, env_id, kwargs in CASES:
        recorded = json.loads((FIXTURES / file_name).read_text())
        results = json.loads(json.dumps(evaluate(agent, env_id, {"n_particles": 100, **kwargs}, "core",
                                                 agent_name=name, n_truths=2, repetitions=2, n_probes=100)))
        for key in set(recorded) - {"curves", "summary", "wall_time_s", "package_version"}:
            assert results[key] == recorded[key], (file_name, key)
        for key in ("curves", "summary"):
            assert_close(results[key], recorded[key], f"{file_name} {key}")


def assert_close(value: Any, recorded: Any, where: str) -> None:
    """``value`` is ``recorded``: the same keys and list lengths, numbers within 1e-9 relative (None and NaN alike)."""
    if isinstance(recorded, dict):
        assert isinstance(value, dict) and value.keys() == recorded.keys(), where
        for key in recorded:
            assert_close(value[key], recorded[key], f"{where}/{key}")
    else:
        np.testing.assert_allclose(np.asarray(value, dtype=float), np.asarray(recorded, dtype=float), rtol=1e-9,
                                   err_msg=where)


def record_agents(replace: tuple[str, ...] = ()) -> list[str]:
    """Record the agent rollouts of results files that have none yet, and of the stems in ``replace`` (a
    deliberate change of those agents); every other recorded entry stays as it is."""
    with np.load(FIXTURE) as data:
        arrays = dict(data)
    stems = [c[0] for c in agent_cases()]
    unknown = sorted(set(replace) - set(stems))
    if unknown:
        raise SystemExit(f"no results file for {unknown}; known: {stems}")
    added = []
    for stem, env_id, kwargs, name in agent_cases():
        if f"agent/{stem}" not in arrays or stem in replace:
            arrays[f"agent/{stem}"] = agent_rollout(env_id, kwargs, name)
            added.append(stem)
    save_fixture(arrays)
    return added


def save_fixture(arrays: dict[str, np.ndarray]) -> None:
    """Write the fixture atomically: a temporary file beside it, fsynced, then ``os.replace``."""
    temporary = FIXTURE.with_name(f".{FIXTURE.name}.tmp")
    with open(temporary, "wb") as handle:
        np.savez_compressed(handle, **arrays)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, FIXTURE)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--overwrite", action="store_true", help=f"re-record all of {FIXTURE.name}")
    group.add_argument("--add-missing", action="store_true",
                       help="record only the agents of new results files, keeping every recorded entry")
    group.add_argument("--replace-agent", nargs="+", metavar="STEM", default=(),
                       help="re-record these results files' agents (a deliberate change), and any missing ones")
    args = parser.parse_args()
    if args.add_missing or args.replace_agent:
        print("recorded", record_agents(tuple(args.replace_agent)) or "nothing")
        return
    if FIXTURE.exists() and not args.overwrite:
        raise SystemExit(f"{FIXTURE} exists; pass --overwrite to replace it (or --add-missing for new results files)")
    save_fixture(record())
    print("wrote", FIXTURE)


if __name__ == "__main__":
    main()
