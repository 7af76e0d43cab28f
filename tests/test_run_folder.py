"""No data lost (ARCHITECTURE.md "Run folder"): `--out` takes only a new or empty folder, one that cannot be written
is one clear error before anything flies, Ctrl-C in the first second and a long mission name end cleanly; on the
real rig, a SIGKILL of the GCS leaves a usable run folder (partial summary.json, events, a tlog pymavlink reads,
history) and the aircraft to their own GCS failsafe, and a disk that fills up mid-flight (a file size limit on the
GCS process: every write past it fails with EFBIG) degrades the recording while the flight and the hand-back go on.
"""
import ctypes
import json
import os
import resource
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

import gcs_process as gcs
from dscvf_gcs.recorder import RunFolderError, RunRecorder, check_new_run_dir, default_run_dir
from rig import FleetWatch, tcp_rig

ROOT = Path(__file__).resolve().parents[1]
FS_LONG_TIMEOUT_S = 5.0           # the rig's GCS failsafe timeout (sim/rig/autopilot.py), vehicle s
FS_LONG_ACTION = "RTL"            # its FS_LONG_ACTN 1
MAV_STATE_CRITICAL = 5            # a HEARTBEAT's system_status while the rig's failsafe is active
RIG_HEARTBEAT_S = 1.0             # the rig's HEARTBEAT period (its mode is seen at most this late), vehicle s
POSITION_PERIOD_S = 0.1           # the position stream (the watcher's vehicle clock lags at most this), vehicle s


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_cli(*args, preexec_fn=None, timeout_s=60.0):
    env = dict(os.environ, MPLBACKEND="Agg", JSBSIM_DEBUG="0")
    return subprocess.run([sys.executable, "-m", "dscvf_gcs.cli", *map(str, args)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout_s, preexec_fn=preexec_fn)


def without_file_permission_override():
    """preexec_fn: as root, drop CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH from the child's bounding set, so file
    modes bind it as they bind any user (a read-only folder is read-only); nothing to do for other users."""
    if os.geteuid() != 0:
        return
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2):                      # CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH
        if libc.prctl(24, cap, 0, 0, 0) != 0:   # PR_CAPBSET_DROP
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


# ------------------------------------------------------------------------------------------------ --out
def test_a_new_or_empty_folder_is_taken_and_a_non_empty_one_refused(tmp_path):
    assert check_new_run_dir(tmp_path / "new") == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    assert check_new_run_dir(tmp_path / "empty") == tmp_path / "empty"
    used = tmp_path / "used"
    used.mkdir()
    (used / "fleet.tlog").write_bytes(b"a first flight")
    with pytest.raises(RunFolderError) as err:
        check_new_run_dir(used)
    assert str(used) in str(err.value) and "new folder name" in str(err.value) and "delete" in str(err.value)
    (tmp_path / "file").write_text("x")
    with pytest.raises(RunFolderError, match="not a folder"):
        check_new_run_dir(tmp_path / "file")


def test_a_long_mission_name_makes_a_default_folder_the_file_system_takes(tmp_path):
    for name in ("x" * 400, "é" * 300):                     # 400 and 600 bytes: over any file name limit
        run = default_run_dir(name, tmp_path)
        assert len(run.name.encode("utf-8")) <= 255
        RunRecorder(run).close()                            # created, events.jsonl in it
        assert (run / "events.jsonl").exists()
    assert default_run_dir("x" * 400, tmp_path).name != run.name


@pytest.mark.slow
def test_the_cli_refuses_a_used_folder_before_anything_starts(tmp_path):
    used = tmp_path / "used"
    used.mkdir()
    (used / "fleet.tlog").write_bytes(b"a first flight")
    proc = run_cli("--mission", gcs.MISSION, "--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--out", used, "-q")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(used) in lines[0] and "Fix:" in lines[0], proc.stderr
    assert sorted(p.name for p in used.iterdir()) == ["fleet.tlog"]             # untouched
    assert (used / "fleet.tlog").read_bytes() == b"a first flight"


@pytest.mark.slow
def test_a_read_only_out_is_one_clear_error_before_anything_starts():
    base = Path(tempfile.mkdtemp(prefix="dscvf-ro-"))
    try:
        base.chmod(0o755)
        ro = base / "ro"
        ro.mkdir(mode=0o555)                               # an empty folder that cannot be written
        for out in (ro, ro / "run"):                       # the folder itself, or its parent read-only
            proc = run_cli("--mission", gcs.MISSION, "--connect", f"udpin:127.0.0.1:{free_udp_port()}",
                           "--out", out, "-q", preexec_fn=without_file_permission_override)
            assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
            lines = proc.stderr.strip().splitlines()
            assert len(lines) == 1 and str(out) in lines[0] and "Permission denied" in lines[0], proc.stderr
            assert "Fix:" in lines[0]
            assert list(ro.iterdir()) == []
    finally:
        (base / "ro").chmod(0o755)
        for p in sorted(base.rglob("*"), reverse=True):
            p.rmdir() if p.is_dir() else p.unlink()
        base.rmdir()


@pytest.mark.slow
def test_ctrl_c_in_the_first_second_and_a_long_mission_name_end_cleanly(tmp_path):
    """SIGINT at 0.5 s and 1 s after the start (loading the mission, making the run folder), twice at 0.5 s, and
    once the link is up: exit 0, no traceback; either no run folder yet or one with a summary. The mission's name
    is as long as a mission may name itself (mission/limits.py MAX_NAME_CHARS); a longer one is refused in one line
    before anything starts."""
    from dscvf_gcs.mission.limits import MAX_NAME_CHARS

    mission = yaml.safe_load(gcs.MISSION.read_text())
    env = dict(os.environ, MPLBACKEND="Agg", JSBSIM_DEBUG="0", PYTHONPATH=os.pathsep.join(
        [str(ROOT), os.environ.get("PYTHONPATH", "")]))
    mission["name"] = ("a-very-long-mission-name-" * 12)
    mission_path = tmp_path / "too_long.yaml"
    mission_path.write_text(yaml.safe_dump(mission))
    refused = subprocess.run([sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(mission_path), "-q"],
                             cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "Traceback" not in refused.stderr, refused.stderr
    assert "name" in refused.stderr and "Fix" in refused.stderr and not (tmp_path / "runs").exists()
    mission["name"] = ("a-very-long-mission-name-" * 12)[:MAX_NAME_CHARS]
    mission_path = tmp_path / "long.yaml"
    mission_path.write_text(yaml.safe_dump(mission))
    for k, signals_at_s in enumerate(((0.5,), (1.0,), (0.5, 0.6), ("link_started",))):
        cwd = tmp_path / f"cwd{k}"
        cwd.mkdir()
        proc = subprocess.Popen([sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(mission_path), "--connect",
                                 f"udpin:127.0.0.1:{free_udp_port()}", "-q"], cwd=cwd, env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            t0 = time.monotonic()
            for at in signals_at_s:
                if at == "link_started":                    # the run folder made, the link listening
                    deadline = time.monotonic() + 30.0
                    while not any("link_started" in p.read_text() for p in cwd.glob("runs/*/events.jsonl")):
                        assert time.monotonic() < deadline and proc.poll() is None, proc.stderr.read()
                        time.sleep(0.05)
                else:
                    time.sleep(max(0.0, t0 + at - time.monotonic()))
                proc.send_signal(signal.SIGINT)
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 0 and "Traceback" not in err, (signals_at_s, err)
        runs = list(cwd.glob("runs/*"))
        assert len(runs) <= 1
        if runs:
            assert len(runs[0].name.encode("utf-8")) <= 255 and runs[0].name.startswith("a-very-long-mission-name")
            summary = json.loads((runs[0] / "summary.json").read_text())
            assert summary["stop_reason"] == "interrupted" and summary["complete"] is True
            events = [json.loads(line) for line in (runs[0] / "events.jsonl").read_text().splitlines()]
            assert "interrupted" in {e["event"] for e in events} and "engage" not in {e["event"] for e in events}
        else:
            assert "interrupted before the flight started" in err
    assert runs, "the last one was interrupted with its run folder made"


# ------------------------------------------------------------------------------------------------ the real rig
def engaged_summary(out_dir) -> dict | None:
    """The partial summary.json once it shows every aircraft engaged and commanded steps, else None."""
    try:
        summary = json.loads((Path(out_dir) / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    states = [a["state"] for a in summary.get("aircraft", [])]
    steps = summary.get("control_rate_hz", {}).get("steps", 0)
    return summary if states == ["engaged"] * len(gcs.SYSIDS) and steps > 0 else None


def read_tlog(path) -> dict:
    """Every record of a tlog through pymavlink: {"bad": n, "sysids": {...}, "positions": n, "last_s": stamp}."""
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    seen = {"bad": 0, "sysids": set(), "positions": 0, "last_s": None}
    while (msg := log.recv_msg()) is not None:
        if msg.get_type() == "BAD_DATA":
            seen["bad"] += 1
            continue
        seen["sysids"].add(msg.get_srcSystem())
        seen["positions"] += msg.get_type() == "GLOBAL_POSITION_INT"
        seen["last_s"] = msg._timestamp
    return seen


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_sigkill_of_the_gcs_leaves_a_usable_run_folder_and_the_aircraft_to_their_failsafe(tmp_path):
    """The rig as its own process, the GCS on its TCP endpoints; SIGKILL of the GCS after a few seconds of engaged
    flight (after a partial summary with every aircraft engaged). Watched from a separate pymavlink client: every
    aircraft leaves GUIDED for its failsafe action (RTL, with the failsafe's CRITICAL status) within
    FS_LONG_TIMEOUT of the kill (+ the rig's HEARTBEAT period that shows it and a position period of the watcher's
    clock; the kill's vehicle time from the watcher's arrival stamps, rig.FleetWatch). The run folder: summary.json
    parses, partial, with every aircraft engaged; every events.jsonl line parses; the tlog reads through pymavlink
    without garbage, up to the kill; history.npz loads."""
    out = tmp_path / "run"
    proc = watch = None
    with tcp_rig(gcs.MISSION, gcs.SPEEDUP) as addresses:
        try:
            watch = FleetWatch(addresses, gcs.SYSIDS).start()
            connect = [arg for a in addresses for arg in ("--connect", f"tcp:{a}")]
            proc = gcs.start_gcs(out, *connect, "--duration", "600")
            gcs.wait_events(out, proc, gcs.all_engaged, timeout_wall_s=150)
            deadline = time.monotonic() + 60
            while engaged_summary(out) is None or any(watch.mode(s) != "GUIDED" for s in gcs.SYSIDS):
                assert time.monotonic() < deadline and proc.poll() is None, (watch.modes, proc.poll())
                time.sleep(0.1)
            killed_wall_s = time.time()
            os.killpg(proc.pid, signal.SIGKILL)
            killed_at_s = watch.vehicle_time_at(killed_wall_s)     # each aircraft's vehicle time at the kill
            proc.wait(timeout=10)
            deadline = time.monotonic() + 60
            while any(watch.mode(s) != FS_LONG_ACTION for s in gcs.SYSIDS):
                assert time.monotonic() < deadline, watch.modes
                time.sleep(0.05)
            modes = {s: list(watch.modes[s]) for s in gcs.SYSIDS}
        finally:
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
            if watch is not None:
                watch.close()
    assert proc.returncode == -signal.SIGKILL
    for s in gcs.SYSIDS:
        engaged_at = [m[1] for m in modes[s]].index("GUIDED")
        left_s, mode, status = next(m for m in modes[s][engaged_at:] if m[1] != "GUIDED")
        assert mode == FS_LONG_ACTION and status == MAV_STATE_CRITICAL, modes[s]       # its GCS failsafe
        after_s = left_s - killed_at_s[s]
        assert 0.0 < after_s <= FS_LONG_TIMEOUT_S + RIG_HEARTBEAT_S + 2 * POSITION_PERIOD_S, (s, after_s, modes[s])

    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and summary["written_wall_s"] > 0
    assert [a["state"] for a in summary["aircraft"]] == ["engaged"] * 4 and summary["sim_time_s"] > 0, summary
    assert summary["recording_failed"] == []
    lines = (out / "events.jsonl").read_text().splitlines()
    events = [json.loads(line) for line in lines]           # every line whole
    assert gcs.all_engaged(events) and not any(e["event"] in ("exit", "release_all") for e in events)
    tlog = read_tlog(out / "fleet.tlog")
    assert tlog["bad"] == 0 and set(gcs.SYSIDS) <= tlog["sysids"] and tlog["positions"] > 0, tlog
    assert tlog["last_s"] > killed_wall_s - 5.0, tlog       # it was being written up to the kill
    history = np.load(out / "history.npz")
    steps = len(history["t_s"])
    assert steps > 0 and history["pos_m"].shape == (steps, 4, 2) and np.all(np.diff(history["t_s"]) >= 0)


def file_size_limit(limit_bytes: int):
    """preexec_fn: every file the GCS writes may grow to limit_bytes; a write past it fails with EFBIG (SIGXFSZ,
    which would kill the process, ignored), as a disk that fills up."""
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return apply


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_disk_that_fills_up_mid_flight_degrades_the_recording_and_the_flight_goes_on(tmp_path):
    """The GCS with a 400 kB file size limit, the rig its own process: the tlog reaches it after the engagement.
    The flight flies its --duration, every aircraft is handed back and ends in LOITER, exit 0; stderr has one
    warning naming the tlog and EFBIG and no traceback; summary.json (small, still writable) is complete and lists
    the failure; the tlog reads through pymavlink to its end (cut back to its last whole record)."""
    out = tmp_path / "run"
    limit_bytes = 400_000
    proc = None
    with tcp_rig(gcs.MISSION, gcs.SPEEDUP) as addresses:
        try:
            connect = [arg for a in addresses for arg in ("--connect", f"tcp:{a}")]
            proc = gcs.start_gcs(out, *connect, "--duration", "90", "--no-plots",
                                 preexec_fn=file_size_limit(limit_bytes))
            rc, _, err = gcs.finish(proc, timeout_wall_s=200)
        finally:
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
    assert rc == 0 and "Traceback" not in err, err[-3000:]
    warnings = [line for line in err.splitlines() if "WARNING" in line]
    assert len(warnings) == 1 and "fleet.tlog" in warnings[0] and "File too large" in warnings[0], err[-3000:]
    summary = gcs.load_summary(out)
    assert summary["complete"] is True and summary["stop_reason"] == "duration"
    assert [f["file"] for f in summary["recording_failed"]] == ["fleet.tlog"]
    assert all(a["final_mode"] == "LOITER" for a in summary["aircraft"]), summary["aircraft"]
    events = gcs.read_events(out)
    released = {e["sysid"]: e for e in events if e["event"] == "release"}
    assert set(released) == set(gcs.SYSIDS) and all(e["confirmed"] for e in released.values()), released
    # mid-flight: the failure came after every aircraft was engaged, and the loop kept commanding after it
    kinds = [e["event"] for e in events]
    failed_at = kinds.index("recording_failed")
    assert {e["sysid"] for e in events[:failed_at] if e["event"] == "engage"} == set(gcs.SYSIDS)
    assert summary["control_rate_hz"]["steps"] > 0 and summary["sim_time_s"] >= 90
    size = (out / "fleet.tlog").stat().st_size
    assert 0.5 * limit_bytes < size <= limit_bytes
    tlog = read_tlog(out / "fleet.tlog")
    assert tlog["bad"] == 0 and set(gcs.SYSIDS) <= tlog["sysids"]


# ------------------------------------------------------------------------------------------------ a flood
@pytest.mark.timeout(60)
def test_a_position_flood_on_the_link_writes_a_bounded_number_of_events_and_counts_the_rest(tmp_path):
    """5,000 GLOBAL_POSITION_INT of one sysid, each 300 m from the last 1 ms later (a position_jump each), over
    real loopback UDP into FleetLink, its events into the run folder as a flight records them: at most the token
    bucket's burst plus its refill over the flood's wall time are written per (kind, sysid), and every one held
    back is counted in events_suppressed - written + counted = what the link emitted."""
    from collections import Counter

    from dscvf_gcs.link import FleetLink
    from dscvf_gcs.recorder import EVENT_BURST, EVENT_REFILL_PER_S, UNLIMITED_EVENTS
    from pymavlink import mavutil

    rec = RunRecorder(tmp_path / "run")
    emitted = Counter()

    def on_event(ev):
        ev = dict(ev)
        kind = ev.pop("event")
        emitted[(kind, ev.get("sysid"))] += 1
        rec.event(kind, **ev)
    link = FleetLink(["udpin:127.0.0.1:0"], str(rec.tlog_path), on_event=on_event)
    link.start()
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_ports()[0]}", source_system=3,
                                        source_component=1, dialect="ardupilotmega")
    flood = 5000
    try:
        sender.mav.heartbeat_send(1, 3, 0, 12, 4)                              # fixed wing, ArduPilot, LOITER
        t0 = time.monotonic()
        for k in range(flood):
            lat = int((-35.3632621 + (0.0027 if k % 2 else 0.0)) * 1e7)       # 300 m north and back
            sender.mav.global_position_int_send(100_000 + k, lat, int(149.1652374e7), 684_000, 100_000,
                                                0, 0, 0, 0)
            if k % 200 == 199:
                time.sleep(0.01)                                               # the receive buffer keeps up
        deadline = time.monotonic() + 10.0
        while link.packets_rx < flood + 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        elapsed_s = time.monotonic() - t0
    finally:
        sender.close()
        link.close()
        rec.close()
    assert link.packets_rx == flood + 1
    assert emitted[("position_jump", 3)] >= flood // 2                          # the flood is one of jumps
    lines = [json.loads(x) for x in (rec.run_dir / "events.jsonl").read_text().splitlines()]
    written = Counter((e["event"], e.get("sysid")) for e in lines if e["event"] != "events_suppressed")
    counted = Counter()
    for e in lines:
        if e["event"] == "events_suppressed":
            for kind, by_sysid in e["counts"].items():
                for sysid, n in by_sysid.items():
                    counted[(kind, None if sysid == "-" else int(sysid))] += n
    for key, n in emitted.items():
        assert written[key] + counted[key] == n, (key, written[key], counted[key], n)
        if key[0] not in UNLIMITED_EVENTS:
            assert written[key] <= EVENT_BURST + EVENT_REFILL_PER_S * elapsed_s + 1, (key, written[key])
    status = rec.recording_status()["events_suppressed"]
    assert status["position_jump"]["3"] == counted[("position_jump", 3)] > 0


@pytest.mark.timeout(60)
def test_a_link_whose_tlog_is_on_a_full_disk_keeps_receiving_and_says_so_once():
    """FleetLink logging to /dev/full (every write ENOSPC) over real loopback UDP: the receiver thread lives on,
    the vehicle and every position reach the registry, one recording_failed event, no receiver error."""
    from dscvf_gcs.link import FleetLink
    from pymavlink import mavutil

    events = []
    link = FleetLink(["udpin:127.0.0.1:0"], "/dev/full", on_event=events.append)
    link.start()
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_ports()[0]}", source_system=3,
                                        source_component=1, dialect="ardupilotmega")
    try:
        sender.mav.heartbeat_send(1, 3, 0, 12, 4)
        for k in range(200):
            sender.mav.global_position_int_send(100_000 + 100 * k, int(-35.3632621e7) + 10 * k, int(149.1652374e7),
                                                684_000, 100_000, 0, 0, 0, 0)
            time.sleep(0.001)
        deadline = time.monotonic() + 10.0
        while link.packets_rx < 201 and time.monotonic() < deadline:
            time.sleep(0.05)
        track = link.vehicle(3)
    finally:
        sender.close()
        link.close()
    assert link.packets_rx == 201 and track.time_boot_ms == 100_000 + 100 * 199     # the last position too
    failed = [e for e in events if e["event"] == "recording_failed"]
    assert len(failed) == 1 and failed[0]["file"] == "full" and "No space left" in failed[0]["reason"]   # /dev/full
    assert link.receiver_errors == 0
