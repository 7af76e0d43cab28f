"""The run folder: events flushed as they happen, summary without NaN, unique default folder names, plots."""
import json
import math
from datetime import datetime, timezone

import numpy as np
import yaml

from dscvf_gcs.recorder import History, RunRecorder, default_run_dir, json_safe, write_plots


def test_events_are_flushed_per_line(tmp_path):
    rec = RunRecorder(tmp_path / "run")
    rec.event("engage", sysid=3, result="ok", value=np.float64(1.5))
    # readable while the recorder is still open (a crash keeps what happened)
    lines = (tmp_path / "run" / "events.jsonl").read_text().splitlines()
    assert len(lines) == 1
    ev = json.loads(lines[0])
    assert ev["event"] == "engage" and ev["sysid"] == 3 and ev["value"] == 1.5
    assert "wall_time_utc" in ev
    rec.event("takeover", sysid=2, gamma=float("nan"))
    assert json.loads((tmp_path / "run" / "events.jsonl").read_text().splitlines()[1])["gamma"] is None
    assert rec.event_counts == {"engage": 1, "takeover": 1}
    rec.close()


def test_summary_and_resolved_mission(tmp_path):
    rec = RunRecorder(tmp_path)
    path = rec.write_summary({"x": float("inf"), "arr": np.array([1.0, np.nan]), "n": np.int64(4),
                              "flag": np.bool_(True)})
    data = json.loads(path.read_text())
    assert data == {"x": None, "arr": [1.0, None], "n": 4, "flag": True}
    rec.write_resolved_mission({"mission": {"name": "loiter"}, "radius": np.float32(2.5)})
    assert yaml.safe_load((tmp_path / "mission.resolved.yaml").read_text()) == {"mission": {"name": "loiter"},
                                                                              "radius": 2.5}
    rec.close()


def test_default_run_dir_is_unique(tmp_path):
    now = datetime(2026, 12, 14, 17, 50, 12, tzinfo=timezone.utc)
    first = default_run_dir("loiter", tmp_path, now)
    assert first.name == "loiter-20261214T175012Z"
    first.mkdir()
    second = default_run_dir("loiter", tmp_path, now)
    assert second != first and second.name.startswith("loiter-20261214T175012Z")
    assert default_run_dir("a/b c", tmp_path, now).name.startswith("a_b_c-")


def test_json_safe_nested():
    assert json_safe({"a": [math.nan, (1, np.float32(2.0))], 3: {np.int32(1)}}) == {"a": [None, [1, 2.0]],
                                                                                   "3": [1]}


def test_plots_written(tmp_path):
    hist = History(sysids=[1, 2])
    for k in range(50):
        a = 0.05 * k
        hist.append(k * 0.1, [[250 * np.sin(a), 250 * np.cos(a)], [250 * np.sin(a + 3), 250 * np.cos(a + 3)]],
                    [True, True], [1.0, 2.0], [0.01, -0.01], [np.nan, 0.5], [10.0, -5.0], [12.0, -4.0])
    circle = np.stack([250 * np.sin(np.linspace(0, 6.3, 100)), 250 * np.cos(np.linspace(0, 6.3, 100))], axis=1)
    files = write_plots(tmp_path / "plots", hist, [circle], np.array([[176.8, 176.8]]), np.array([40.0]),
                        np.array([50.0]))
    assert sorted(p.name for p in files) == ["errors.png", "gamma.png", "roll.png", "trajectories.png"]
    for p in files:
        assert p.stat().st_size > 1000
    assert write_plots(tmp_path / "none", History(sysids=[1]), [], np.zeros((0, 2)), np.zeros(0)) == []
