"""A static schedule's results record the shipped schedule it was built from, so the leaderboard finds a result
made with another shipped schedule stale, as it does for a retrained agent."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from baselines import resource_learning
from baselines.registry import resolve_resource_agent
from interferometer_gym.analysis.leaderboard import CURRENT, STALE, resource_entry_status
from interferometer_gym.evaluation.resource import TASKS, resource_config
from interferometer_gym.loading import read_json

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_the_metadata_is_the_shipped_schedule():
    env_id, kwargs = TASKS["multipass"]
    _, metadata, _ = resolve_resource_agent("static-schedule", env_id, kwargs)
    shipped = read_json(resource_learning.RESOURCE_PRETRAINED_DIR / "static_schedule-multipass.json", "schedule")
    assert metadata == {"agent": "static_schedule", "schedule": shipped}
    assert metadata["schedule"]["params"] == resource_learning.shipped_schedule_params(resource_config(env_id, kwargs))


def test_a_result_of_another_shipped_schedule_is_stale(tmp_path, monkeypatch):
    env_id, kwargs = TASKS["multipass"]
    path = RESULTS / "multipass_staticschedule_resource.json"
    _, metadata, env_kwargs = resolve_resource_agent("static-schedule", env_id, kwargs)
    assert resource_entry_status(path, metadata, env_id, env_kwargs) == (CURRENT, "")

    shipped = tmp_path / "resource"
    shutil.copytree(resource_learning.RESOURCE_PRETRAINED_DIR, shipped)
    schedule = json.loads((shipped / "static_schedule-multipass.json").read_text())
    schedule["params"]["growth"] += 0.25  # a retrained schedule
    (shipped / "static_schedule-multipass.json").write_text(json.dumps(schedule))
    monkeypatch.setattr(resource_learning, "RESOURCE_PRETRAINED_DIR", shipped)
    _, metadata, env_kwargs = resolve_resource_agent("static-schedule", env_id, kwargs)
    status, why = resource_entry_status(path, metadata, env_id, env_kwargs)
    assert status == STALE and "another agent" in why
