"""The run folder: events flushed as they happen and rate-limited per kind and sysid (every held-back one counted),
summary without NaN and replaced atomically, history snapshots, writes on a full disk (/dev/full) that degrade
instead of raising, the tlog cut back to whole records, unique default folder names, plots."""
import json
import math
from datetime import datetime, timezone

import numpy as np
import yaml

from dscvf_gcs.palette import sysid_colour
from dscvf_gcs.recorder import History, RunRecorder, default_run_dir, gamma_plot_note, json_safe, write_plots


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
    assert gamma_plot_note(hist) is None
    assert write_plots(tmp_path / "none", History(sysids=[1]), [], np.zeros((0, 2)), np.zeros(0)) == []


def _has_colour(png, hex_colour, tol=12):
    import matplotlib.image as mpimg
    img = (mpimg.imread(png)[..., :3] * 255).astype(int)
    rgb = np.array([int(hex_colour[k:k + 2], 16) for k in (1, 3, 5)])
    return int((np.abs(img - rgb).max(axis=-1) <= tol).sum())


def test_plots_colour_each_sysid_alike_and_skip_an_empty_gamma(tmp_path):
    """sysids 3 and 7 (not the first two of a colour cycle): each in its palette colour in trajectories.png,
    errors.png and roll.png; no γ latched: gamma.png is not written and the note says why."""
    hist = History(sysids=[3, 7])
    for k in range(200):
        a = 0.03 * k
        hist.append(k * 0.1, [[250 * np.sin(a), 250 * np.cos(a)], [250 * np.sin(a + 3), 250 * np.cos(a + 3)]],
                    [True, True], [5 + np.sin(a), 2.0], [0.02 * np.sin(a), -0.01], [np.nan, np.nan],
                    [10.0 * np.sin(a), -5.0], [12.0, -4.0])
    files = write_plots(tmp_path / "plots", hist, [], np.zeros((0, 2)), np.zeros(0))
    assert sorted(p.name for p in files) == ["errors.png", "roll.png", "trajectories.png"]
    note = gamma_plot_note(hist)
    assert note.startswith("not written: ") and "200" in note
    assert sysid_colour(3) != sysid_colour(7)
    for p in files:
        for sysid in (3, 7):
            assert _has_colour(p, sysid_colour(sysid)) > 30, (p.name, sysid)
    # the colour of a sysid does not depend on the fleet it is drawn with
    assert sysid_colour(7) == "#e377c2" and sysid_colour(27) == sysid_colour(7)
    assert len({sysid_colour(s) for s in range(1, 21)}) == 20


# ------------------------------------------------------------------------------------------------ no data lost
class FakeClock:
    """Seconds that move only when told (the limiter's clock)."""

    def __init__(self):
        self.now_s = 100.0

    def __call__(self):
        return self.now_s


def test_the_event_limiter_lets_a_burst_through_then_its_refill_rate_and_counts_the_rest():
    from dscvf_gcs.recorder import EventLimiter

    clock = FakeClock()
    lim = EventLimiter(burst=5, refill_per_s=2.0, clock=clock)
    assert [lim.allow(("position_jump", 3)) for _ in range(8)] == [True] * 5 + [False] * 3
    assert lim.allow(("position_jump", 4))                  # another aircraft has its own bucket
    assert lim.allow(("mode_changed", 3))                   # and another kind
    clock.now_s += 1.0                                      # 2 tokens back
    assert [lim.allow(("position_jump", 3)) for _ in range(3)] == [True, True, False]
    clock.now_s += 60.0                                     # a long quiet time refills to the burst, no more
    assert sum(lim.allow(("position_jump", 3)) for _ in range(10)) == 5
    assert lim.total == {("position_jump", 3): 3 + 1 + 5}
    assert lim.take_pending() == {("position_jump", 3): 9} and lim.take_pending() == {}


def test_a_flood_of_events_is_bounded_and_every_held_back_one_is_counted(tmp_path):
    from dscvf_gcs.recorder import EVENT_BURST, EventLimiter

    clock = FakeClock()
    rec = RunRecorder(tmp_path / "run", limiter=EventLimiter(clock=clock))
    flood = 5000
    for k in range(flood):                                  # 5,000 packets/s for 1 s of the limiter's clock
        clock.now_s += 1.0 / flood
        rec.event("position_jump", sysid=3, distance_m=200.0 + k)
    rec.event("engage", sysid=3, result="ok")              # the flight's own events are never held back
    rec.close()                                             # reports what is pending
    lines = [json.loads(x) for x in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    written = sum(e["event"] == "position_jump" for e in lines)
    assert written <= EVENT_BURST + 1                       # the burst and 1 s of refill
    reported = sum(e["counts"]["position_jump"]["3"] for e in lines if e["event"] == "events_suppressed")
    assert written + reported == flood                      # nothing silently dropped
    assert rec.recording_status()["events_suppressed"] == {"position_jump": {"3": flood - written}}
    assert [e["event"] for e in lines].count("engage") == 1


def test_summary_is_replaced_atomically_and_a_partial_one_never_replaces_the_final(tmp_path):
    from dscvf_gcs.recorder import write_atomic

    rec = RunRecorder(tmp_path / "run")
    rec.write_summary({"complete": False, "sim_time_s": 1.0}, final=False)
    assert json.loads(rec.summary_path.read_text())["sim_time_s"] == 1.0
    rec.write_summary({"complete": True, "sim_time_s": 2.0})
    assert rec.write_summary({"complete": False, "sim_time_s": 3.0}, final=False) is None
    assert json.loads(rec.summary_path.read_text()) == {"complete": True, "sim_time_s": 2.0}

    def half_then_fail(fh):
        fh.write(b'{"complete": tr')
        raise OSError(28, "No space left on device")
    try:
        write_atomic(rec.summary_path, half_then_fail)
    except OSError:
        pass
    assert json.loads(rec.summary_path.read_text())["sim_time_s"] == 2.0   # the old file whole, no temp left
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["events.jsonl", "summary.json"]
    rec.close()


def test_history_snapshot_is_cut_to_the_steps_every_series_has(tmp_path):
    hist = History(sysids=[1, 2])
    for k in range(3):
        hist.append(k * 0.1, [[0, 0], [1, 1]], [True, True], [1, 2], [0, 0], [0, 0], [0, 0], [0, 0], [k, k])
    hist.t_s.append(0.3)                                    # another thread is half way through append
    snap = hist.snapshot()
    assert {k: v.shape[0] for k, v in snap.items() if k != "sysids"} == dict.fromkeys(History.SERIES, 3)
    rec = RunRecorder(tmp_path / "run")
    data = np.load(rec.write_history(hist))
    assert data["t_s"].tolist() == [0.0, 0.1, 0.2] and data["w"].shape == (3, 2)
    rec.close()


def test_a_disk_that_refuses_writes_degrades_the_recording_once_and_never_raises(tmp_path):
    """events.jsonl and summary.json on /dev/full (every write ENOSPC, as a full disk): no call raises, the
    failure is kept for summary.json and warned about once."""
    import os

    run = tmp_path / "run"
    run.mkdir()
    os.symlink("/dev/full", run / "events.jsonl")
    warnings = []
    rec = RunRecorder(run, warn=warnings.append)
    for _ in range(3):
        rec.event("mode_changed", sysid=1, new="GUIDED")
    assert rec.failures[0]["file"] == "events.jsonl" and "No space left" in rec.failures[0]["reason"]
    os.symlink("/dev/full", run / ".summary.json.tmp")     # the summary's temporary file is on it too
    assert rec.write_summary({"complete": False}, final=False) is None
    assert [f["file"] for f in rec.recording_status()["recording_failed"]] == ["events.jsonl", "summary.json"]
    assert len(warnings) == 1 and "events.jsonl" in warnings[0] and "No space left" in warnings[0]
    assert not os.path.lexists(run / ".summary.json.tmp")   # the failed temporary file is gone; with space
    assert rec.write_summary({"complete": True}) is not None            # again the final summary is written
    assert json.loads(rec.summary_path.read_text()) == {"complete": True}
    rec.close()


def test_the_tlog_stops_at_a_full_disk_without_raising_and_reports_once(tmp_path):
    from dscvf_gcs.link.tlog import TlogWriter

    reasons = []
    tlog = TlogWriter("/dev/full", on_failure=reasons.append)
    tlog.write(b"\xfd" + bytes(20), flush=False)
    tlog.flush()                                            # ENOSPC here: a receiver thread must not see it
    tlog.write(b"\xfd" + bytes(20))
    tlog.close()
    assert tlog.failed and "No space left" in tlog.failed and reasons == [tlog.failed]


def test_the_tlog_is_cut_back_to_its_last_whole_record_when_a_write_fails(tmp_path):
    """A write that stops part way (the file size limit): the file ends at the last record that was flushed
    whole, so pymavlink reads every record in it."""
    from dscvf_gcs.link.tlog import TlogWriter

    path = tmp_path / "fleet.tlog"
    tlog = TlogWriter(str(path))
    tlog.write(b"A" * 30)
    size = path.stat().st_size
    assert size == 38                                       # 8-byte stamp + packet

    class HalfWritten:                                      # the buffered file after a short write and EFBIG
        closed = False

        def write(self, data):
            with open(path, "ab") as fh:
                fh.write(data[: len(data) // 2])
            raise OSError(27, "File too large")

        def close(self):
            self.closed = True
    tlog._file = HalfWritten()
    tlog.write(b"B" * 30)
    assert path.stat().st_size == size and "File too large" in tlog.failed
