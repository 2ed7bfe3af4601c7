"""``rollout_info``'s ``"reward"`` key, the reward-separation analysis and ``scripts/reward_separation.py``."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from scripting import assert_clean_error, run_script

from baselines import make_agent
from interferometer_gym.analysis.reward_separation import episode_returns, format_table, reward_separation
from interferometer_gym.envs.engine import LOG_FLOOR
from interferometer_gym.evaluation import EVALUATION_SEED, REWARD_KEY, draw_truths, rollout_info

SMALL = {"n_particles": 200}


@pytest.fixture(scope="module")
def setup():
    env = gym.make("FourArm-v0", **SMALL)
    family = env.unwrapped.variant.family
    return env, family, draw_truths(family, 6, seed=3)


def test_reward_key_records_the_step_reward_of_the_chosen_mode(setup):
    env, family, truths = setup
    agent = make_agent("random", env, seed=0)
    kwargs = {**SMALL, "reward": "log_qloss"}
    records = rollout_info(agent, "FourArm-v0", kwargs, truths, 2, EVALUATION_SEED, n_probes=8,
                           keys=(REWARD_KEY, "qloss"))
    floor = np.sum((LOG_FLOOR * (family.high - family.low)) ** 2)
    log_qloss = np.log(np.maximum(records["qloss"], floor))
    # log_qloss pays log Qloss_before - log Qloss_after: an independent formula from the recorded Qloss
    np.testing.assert_allclose(records[REWARD_KEY][..., 1:], log_qloss[..., :-1] - log_qloss[..., 1:], rtol=1e-9,
                               atol=1e-12)
    with pytest.raises(ValueError, match="'reward': the reward"):
        rollout_info(agent, "FourArm-v0", SMALL, truths, 1, EVALUATION_SEED, n_probes=2, keys=("rewards",))


def test_separation_of_a_policy_from_itself_is_zero_and_the_table_shows_every_row(setup):
    env, family, _ = setup
    policies = {"a": make_agent("zero", env), "b": make_agent("zero", env)}
    rows = reward_separation(policies, "FourArm-v0", family, rewards=("trace", "log_trace"), truth_seeds=(0,),
                             n_episodes=5, n_probes=6, env_kwargs=SMALL)
    assert [r["reward"] for r in rows] == ["trace", "log_trace"]
    assert all(r["separation_se"] == 0.0 and r["a"] == r["b"] for r in rows)
    returns = episode_returns(policies["a"], "FourArm-v0", {**SMALL, "reward": "trace"},
                              draw_truths(family, 5, seed=0), EVALUATION_SEED, n_probes=6)
    assert rows[0]["a"]["mean"] == pytest.approx(returns.mean())
    assert format_table(rows, ["a", "b"]).count("\n") == 3
    with pytest.raises(ValueError, match="exactly two policies"):
        reward_separation({"a": policies["a"]}, "FourArm-v0", family)
    with pytest.raises(ValueError, match="reward"):
        reward_separation(policies, "FourArm-v0", family, rewards=("nope",), n_episodes=2, n_probes=2)
    with pytest.raises(ValueError, match="at least 2"):
        reward_separation(policies, "FourArm-v0", family, n_episodes=1)


@pytest.mark.slow  # a fresh interpreter or minutes of CPU: runs in CI's slow step (.ci/run)
def test_script_prints_the_table_writes_json_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "sep.json"
    args = ["--episodes", "4", "--truth-seeds", "2", "--n-probes", "5", "--out", out]
    result = run_script("reward_separation.py", *args)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "| log_trace | 2 |" in result.stdout
    rows = json.loads(out.read_text())
    assert {r["reward"] for r in rows} == {"trace", "log_trace", "log_qloss", "log_posterior_mse"}
    assert all(np.isfinite(r["separation_se"]) for r in rows)
    assert_clean_error(run_script("reward_separation.py", *args), "exists")
