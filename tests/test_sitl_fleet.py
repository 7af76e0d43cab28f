"""`dscvf-sitl` as a process: ready line, port scheme, every sysid heartbeating, clean shutdown, clear errors.

The launcher runs as a subprocess in its own session (as the GCS starts it); the real JSBSim aircraft fly.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pymap3d
import pytest
import yaml

os.environ.setdefault("MAVLINK20", "1")
from dscvf_gcs.protocol import parse_ready_line  # noqa: E402
from pymavlink import mavutil  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]

ROOT = Path(__file__).resolve().parent.parent
PROFILES = {name: yaml.safe_load((ROOT / "aircraft" / f"{name}.yaml").read_text())
            for name in ("aerosonde", "aerosonde_xl")}


def launch(*args: str, stderr=subprocess.DEVNULL) -> tuple[subprocess.Popen, dict]:
    proc = subprocess.Popen([sys.executable, "-m", "sim.rig.fleet", *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=stderr, text=True, start_new_session=True)
    line = proc.stdout.readline()
    ready = parse_ready_line(line)
    if ready is None:
        proc.kill()
        proc.wait()
        pytest.fail(f"no ready line, got {line!r}")
    return proc, ready


def children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(k) for k in (task / "children").read_text().split()]
    return kids


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def group_members(pgid: int) -> list[int]:
    members = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except (FileNotFoundError, ProcessLookupError):
                continue
            if int(fields[2]) == pgid and fields[0] != "Z":
                members.append(int(entry.name))
    return members


def wait_gone(pids: list[int], wall_s: float = 10.0) -> list[int]:
    end = time.monotonic() + wall_s
    while time.monotonic() < end and any(alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if alive(p)]


def heartbeat_sysids(conn, wall_s: float = 20.0, want: int = 1) -> dict[int, object]:
    seen, end = {}, time.monotonic() + wall_s
    while time.monotonic() < end and len(seen) < want:
        msg = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if msg is not None:
            seen[msg.get_srcSystem()] = msg
    return seen


def test_tcp_fleet_port_scheme_heartbeats_and_sigint():
    proc, ready = launch("--count", "3", "--workers", "2", "--base-port", "0", "--speedup", "5")
    try:
        assert ready["count"] == 3 and ready["sysids"] == [1, 2, 3]
        assert ready["gcs"] is None and ready["speedup"] == "5" and len(ready["tcp"]) == 3
        workers = children(proc.pid)
        assert len(workers) == 2
        for sysid, address in zip(ready["sysids"], ready["tcp"]):
            conn = mavutil.mavlink_connection(f"tcp:{address}", source_system=255, source_component=190)
            seen = heartbeat_sysids(conn)
            conn.close()
            assert list(seen) == [sysid]                       # one aircraft per TCP endpoint
            hb = seen[sysid]
            assert hb.type == 1 and hb.autopilot == 3 and hb.custom_mode == 12    # fixed wing, ArduPilot, LOITER
    finally:
        proc.send_signal(signal.SIGINT)                        # the launcher alone, as a GCS would stop it
        rc = proc.wait(20)
    assert rc == 0
    assert wait_gone(workers) == []
    assert group_members(proc.pid) == []


def test_fixed_base_port_scheme():
    base = 16400
    proc, ready = launch("--count", "2", "--base-port", str(base), "--speedup", "5")
    try:
        assert ready["tcp"] == [f"127.0.0.1:{base}", f"127.0.0.1:{base + 10}"]
        conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base + 10}", source_system=255)
        assert list(heartbeat_sysids(conn)) == [2]
        conn.close()
        # a second rig on the same ports is refused with a message naming the port and the fix
        second = subprocess.run([sys.executable, "-m", "sim.rig.fleet", "--count", "1", "--base-port", str(base)],
                                cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert second.returncode == 2
        assert f"{base}" in second.stderr and "--base-port" in second.stderr
    finally:
        os.killpg(proc.pid, signal.SIGINT)                     # Ctrl-C: the whole process group
        assert proc.wait(20) == 0


def write_mission(path: Path) -> dict:
    mission = {
        "name": "fleet-test",
        "origin": {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_amsl_m": 488.0},
        "path": {"type": "circle", "radius_m": 400.0},
        "vehicles": [
            {"sysid": 7, "type": "aerosonde", "start": {"pos_m": [0.0, 400.0], "course_deg": 0.0, "alt_m": 120.0}},
            {"sysid": 9, "type": "aerosonde_xl", "start": {"pos_m": [0.0, -400.0], "course_deg": 180.0}},
            {"sysid": 11, "speed_mps": 1.0, "turn_rate_limit_rps": 1.0, "safety_radius_m": 0.05,
             "start": {"pos_m": [1.0, 0.0], "course_deg": 90.0}},               # a paper robot: not flown
        ],
        "control": {"altitude_m": 150.0},
        "wind": {"speed_mps": 4.0, "from_deg": 270.0},
    }
    path.write_text(yaml.safe_dump(mission))
    return mission


def test_mission_fleet_on_one_udp_port(tmp_path):
    mission = write_mission(tmp_path / "m.yaml")
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = gcs.port.getsockname()[1]
    proc, ready = launch("--mission", str(tmp_path / "m.yaml"), "--single-port", str(port), "--speedup", "5",
                         "--workers", "2")
    try:
        assert ready["sysids"] == [7, 9] and ready["gcs"] == f"udpin:0.0.0.0:{port}" and ready["tcp"] == []
        latest, end = {}, time.monotonic() + 30
        while time.monotonic() < end and not all((s, t) in latest for s in (7, 9)
                                                 for t in ("GLOBAL_POSITION_INT", "WIND", "HEARTBEAT")):
            gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
            msg = gcs.recv_match(blocking=True, timeout=0.2)
            if msg is not None:
                latest[(msg.get_srcSystem(), msg.get_type())] = msg
        assert {s for s, _ in latest} == {7, 9}                # the paper robot has no endpoint
        origin = mission["origin"]
        for vehicle in mission["vehicles"][:2]:
            sysid, profile = vehicle["sysid"], PROFILES[vehicle["type"]]
            gpi = latest[(sysid, "GLOBAL_POSITION_INT")]
            east, north, _ = pymap3d.geodetic2enu(gpi.lat * 1e-7, gpi.lon * 1e-7, origin["alt_amsl_m"],
                                                  origin["lat_deg"], origin["lon_deg"], origin["alt_amsl_m"])
            start_e, start_n = vehicle["start"]["pos_m"]
            # loitering about its start point: within the loiter circle's diameter (plus settling)
            assert math.hypot(east - start_e, north - start_n) < 2 * profile["loiter_radius_m"] + 30.0
            alt_m = vehicle["start"].get("alt_m", mission["control"]["altitude_m"])
            assert abs((gpi.alt / 1000.0 - origin["alt_amsl_m"]) - alt_m) < 10.0
            wind = latest[(sysid, "WIND")]
            assert wind.speed == pytest.approx(4.0, abs=0.3)
            assert abs((wind.direction - 270.0 + 180.0) % 360.0 - 180.0) < 5.0
            assert latest[(sysid, "HEARTBEAT")].custom_mode == 12
        # commands reach only their target_system through the shared port
        gcs.mav.command_long_send(9, 1, 176, 0, 1, 15, 0, 0, 0, 0, 0)
        acks, end = [], time.monotonic() + 10
        while time.monotonic() < end and not acks:
            msg = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            if msg is not None:
                acks.append(msg)
        time.sleep(0.5)
        while (msg := gcs.recv_match(type="COMMAND_ACK", blocking=False)) is not None:
            acks.append(msg)
        assert [(a.get_srcSystem(), a.command, a.result) for a in acks] == [(9, 176, 0)]
    finally:
        workers = children(proc.pid)
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(20)
        gcs.close()
    assert rc == 0
    assert wait_gone(workers) == []


def test_workers_exit_when_the_launcher_is_killed():
    proc, _ = launch("--count", "2", "--workers", "2", "--base-port", "0", "--speedup", "2")
    workers = children(proc.pid)
    assert len(workers) == 2
    proc.kill()                                                # no chance to clean up
    proc.wait(10)
    left = wait_gone(workers, wall_s=10)
    for pid in left:                                           # never leave strays behind, even on failure
        os.kill(pid, signal.SIGKILL)
    assert left == []


@pytest.mark.parametrize("args, words", [
    (["--count", "0"], ["--count", ">= 1"]),
    (["--count", "2", "--type", "no_such_plane"], ["no_such_plane", "aerosonde"]),
    (["--mission", "no/such/mission.yaml"], ["no/such/mission.yaml", "path"]),
    (["--count", "1", "--speedup", "fast"], ["--speedup", "max"]),
    (["--count", "1", "--wind", "-3", "270"], ["--wind", ">= 0"]),
])
def test_bad_input_names_the_field_and_the_fix(args, words):
    out = subprocess.run([sys.executable, "-m", "sim.rig.fleet", *args], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2
    assert out.stdout == ""
    for word in words:
        assert word in out.stderr


def test_bad_mission_field_is_reported(tmp_path):
    path = tmp_path / "bad.yaml"
    write_mission(path)
    data = yaml.safe_load(path.read_text())
    data["vehicles"][0]["sysid"] = 255
    path.write_text(yaml.safe_dump(data))
    out = subprocess.run([sys.executable, "-m", "sim.rig.fleet", "--mission", str(path)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "sysid" in out.stderr and "1..254" in out.stderr


def test_worker_clocks_stay_together_at_max_speed():
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = gcs.port.getsockname()[1]
    proc, ready = launch("--count", "4", "--workers", "2", "--speedup", "max", "--single-port", str(port))
    try:
        latest, skews, end = {}, [], time.monotonic() + 4
        while time.monotonic() < end:
            msg = gcs.recv_match(type="ATTITUDE", blocking=True, timeout=0.5)
            if msg is not None:
                latest[msg.get_srcSystem()] = msg.time_boot_ms
                if len(latest) == 4:
                    skews.append(max(latest.values()) - min(latest.values()))
        assert max(latest.values()) > 20_000                  # it really ran faster than real time
        # documented bound: 0.1 s between workers + one 1/60 s step + the 0.1 s ATTITUDE interval
        assert max(skews) <= 100 + 1000 / 60 + 100
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(20) == 0
        gcs.close()


def test_a_starved_rig_slows_its_clock_instead_of_bursting_through_the_gcs_failsafe():
    """When the rig falls behind (CPU starved: here its whole process group is stopped for 0.8 s wall), it resumes
    at its speed-up from where it was, it does not run its vehicle clock as fast as it can to catch up: a burst of
    8 vehicle seconds would pass in a fraction of a second of wall time, between two GCS heartbeats sent at 2 per
    vehicle second, and the GCS failsafe (FS_LONG_TIMEOUT 5 s of vehicle time) would send the fleet to RTL (seen
    with 16 aircraft at 10x on 2 busy cores: every aircraft RTL at once)."""
    import threading
    proc, ready = launch("--count", "1", "--speedup", "10", "--base-port", "0")
    conn = mavutil.mavlink_connection(f"tcp:{ready['tcp'][0]}", source_system=255, source_component=190)
    stop = threading.Event()

    def heartbeats():                      # the GCS: 20 Hz wall = 2 per vehicle second at 10x
        while not stop.is_set():
            conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            time.sleep(0.05)
    sender = threading.Thread(target=heartbeats, daemon=True)
    try:
        sender.start()
        texts, samples = [], []

        def read(wall_s):
            end = time.monotonic() + wall_s
            while time.monotonic() < end:
                msg = conn.recv_match(type=["STATUSTEXT", "GLOBAL_POSITION_INT"], blocking=True, timeout=0.2)
                if msg is None:
                    continue
                if msg.get_type() == "STATUSTEXT":
                    texts.append(msg.text)
                else:
                    samples.append((time.monotonic(), msg.time_boot_ms))
        read(2.0)
        assert samples, "no telemetry"
        boot_before = samples[-1][1]
        os.killpg(proc.pid, signal.SIGSTOP)
        time.sleep(0.8)
        os.killpg(proc.pid, signal.SIGCONT)
        resumed = time.monotonic()
        read(2.0)
        assert not [t for t in texts if "Failsafe" in t], texts
        # 1 s wall after the stop: the clock is ~10 vehicle s on, not 18 (a catch-up of the 0.8 s stopped)
        after = [b for w, b in samples if w >= resumed + 1.0]
        assert after, samples[-5:]
        assert (after[0] - boot_before) * 1e-3 <= 10.0 * 1.0 + 3.0, (boot_before, after[0])
    finally:
        stop.set()
        sender.join(timeout=2)
        conn.close()
        os.killpg(proc.pid, signal.SIGCONT)
        os.killpg(proc.pid, signal.SIGINT)
        proc.wait(timeout=20)
