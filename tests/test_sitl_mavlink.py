"""The SITL rig seen by an independent MAVLink client (AUTOPILOT_MAVLINK.md is the specification).

A plain pymavlink client (GCS sysid 255, component 190) listens on a loopback UDP port; the real rig
(`python -m sim.rig.fleet`, JSBSim aircraft) is started as a subprocess with --single-port pointing at it. All waits
are measured on the vehicles' own clock (time_boot_ms); wall-clock limits are only a guard against hangs.
"""
from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

os.environ.setdefault("MAVLINK20", "1")
from dscvf_gcs.field.physics import G_MPS2  # noqa: E402
from pymavlink import mavutil  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(300)]

ROOT = Path(__file__).resolve().parent.parent
PROFILE = yaml.safe_load((ROOT / "aircraft" / "aerosonde.yaml").read_text())
SPEEDUP = 10.0
ACCEPTED, DENIED, UNSUPPORTED, FAILED = 0, 2, 3, 4
LOITER, RTL, GUIDED = 12, 11, 15
CUSTOM_MODE_ENABLED, SAFETY_ARMED = 1, 128


class Gcs:
    """A minimal ground station on one UDP port: tracks per-sysid telemetry and vehicle clocks."""

    def __init__(self):
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        self.port = self.conn.port.getsockname()[1]
        self.heartbeats = True
        self._last_hb_wall = 0.0
        self.last: dict[tuple[int, str], object] = {}
        self.clock_ms: dict[int, int] = {}
        self.proc = None

    def start_rig(self, *args: str) -> str:
        cmd = [sys.executable, "-m", "sim.rig.fleet", "--single-port", str(self.port), "--speedup", str(SPEEDUP), *args]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True, start_new_session=True)
        line = self.proc.stdout.readline()
        assert "aircraft ready" in line, f"no ready line from the rig, got {line!r}"
        return line

    def stop_rig(self) -> int:
        os.killpg(self.proc.pid, signal.SIGINT)
        try:
            return self.proc.wait(20)
        finally:
            if self.proc.poll() is None:
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.conn.close()

    def now_ms(self, sysid: int) -> int:
        return self.clock_ms.get(sysid, 0)

    def pump(self, wall_timeout_s: float = 0.05):
        """Read one message (or None); keep the GCS heartbeat at ~2 Hz of vehicle time while enabled."""
        now = time.monotonic()
        if self.heartbeats and now - self._last_hb_wall > 0.5 / SPEEDUP:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 4)
            self._last_hb_wall = now
        msg = self.conn.recv_match(blocking=True, timeout=wall_timeout_s)
        if msg is None or msg.get_type() == "BAD_DATA":
            return None
        sysid = msg.get_srcSystem()
        self.last[(sysid, msg.get_type())] = msg
        t_ms = getattr(msg, "time_boot_ms", None)
        if t_ms is not None:
            self.clock_ms[sysid] = max(self.clock_ms.get(sysid, 0), t_ms)
        return msg

    def wait(self, sysid: int, kind: str, pred=lambda m: True, sim_s: float = 10.0, wall_s: float = 60.0):
        """First `kind` message from `sysid` satisfying pred within sim_s of vehicle time, else None."""
        start_ms, wall_end = self.now_ms(sysid), time.monotonic() + wall_s
        while time.monotonic() < wall_end:
            msg = self.pump()
            if msg is not None and msg.get_srcSystem() == sysid and msg.get_type() == kind and pred(msg):
                return msg
            if self.now_ms(sysid) - start_ms > sim_s * 1000:
                return None
        return None

    def collect(self, sysid: int, kinds: tuple[str, ...], sim_s: float, wall_s: float = 60.0) -> list:
        start_ms, wall_end, out = self.now_ms(sysid), time.monotonic() + wall_s, []
        while time.monotonic() < wall_end and self.now_ms(sysid) - start_ms < sim_s * 1000:
            msg = self.pump()
            if msg is not None and msg.get_srcSystem() == sysid and msg.get_type() in kinds:
                out.append(msg)
        return out

    def command_int(self, sysid, command, p1=0, p2=0, p3=0, p4=0, x=0, y=0, z=0.0, frame=0):
        self.conn.mav.command_int_send(sysid, 1, frame, command, 0, 0, p1, p2, p3, p4, x, y, z)
        return self.wait(sysid, "COMMAND_ACK", lambda m: m.command == command, sim_s=5)

    def command_long(self, sysid, command, *params, target_component=1):
        p = list(params) + [0] * (7 - len(params))
        self.conn.mav.command_long_send(sysid, target_component, command, 0, *p)
        return self.wait(sysid, "COMMAND_ACK", lambda m: m.command == command, sim_s=5)

    def set_mode(self, sysid: int, mode: int) -> None:
        ack = self.command_long(sysid, 176, 1, mode)
        assert ack is not None and ack.result == ACCEPTED, f"DO_SET_MODE {mode} on {sysid}: {ack}"
        hb = self.wait(sysid, "HEARTBEAT", lambda m: m.custom_mode == mode, sim_s=3)
        assert hb is not None, f"heartbeat of sysid {sysid} never showed mode {mode}"

    def param(self, sysid: int, name: str):
        self.conn.mav.param_request_read_send(sysid, 1, name.encode(), -1)
        return self.wait(sysid, "PARAM_VALUE", lambda m: m.param_id == name, sim_s=5)

    def set_param(self, sysid: int, name: str, value: float):
        self.conn.mav.param_set_send(sysid, 1, name.encode(), value, 9)
        return self.wait(sysid, "PARAM_VALUE", lambda m: m.param_id == name, sim_s=5)


def course_deg(gpi) -> float:
    return math.degrees(math.atan2(gpi.vy, gpi.vx)) % 360.0


def angle_diff_deg(a: float, b: float) -> float:
    return (a - b + 180.0) % 360.0 - 180.0


@pytest.fixture(scope="module")
def gcs():
    client = Gcs()
    client.ready_line = client.start_rig("--count", "3", "--workers", "1")
    for sysid in (1, 2, 3):
        assert client.wait(sysid, "HEARTBEAT", sim_s=5, wall_s=30) is not None, f"no heartbeat from {sysid}"
        # a test process starved of CPU for a moment must not trip the GCS failsafe (its own test sets 3 s)
        assert client.set_param(sysid, "FS_LONG_TIMEOUT", 30).param_value == 30
    yield client
    assert client.stop_rig() == 0


def test_ready_line_and_arduplane_heartbeats(gcs):
    assert gcs.ready_line.startswith("dscvf-sitl: 3 aircraft ready; sysids: 1,2,3; ")
    assert f"GCS: udpin:0.0.0.0:{gcs.port}" in gcs.ready_line
    for sysid in (1, 2, 3):
        hb = gcs.wait(sysid, "HEARTBEAT", sim_s=3)
        assert hb.get_srcComponent() == 1
        assert hb.type == mavutil.mavlink.MAV_TYPE_FIXED_WING
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert hb.base_mode & CUSTOM_MODE_ENABLED and hb.base_mode & SAFETY_ARMED
        assert hb.system_status == mavutil.mavlink.MAV_STATE_ACTIVE
    # heartbeats come at 1 Hz of vehicle time
    beats = [m for m in gcs.collect(3, ("HEARTBEAT", "ATTITUDE"), sim_s=5.5) if m.get_type() == "HEARTBEAT"]
    assert 4 <= len(beats) <= 7


def test_telemetry_units_and_consistency(gcs):
    gpi = gcs.wait(1, "GLOBAL_POSITION_INT")
    hud = gcs.wait(1, "VFR_HUD")
    att = gcs.wait(1, "ATTITUDE")
    home = gcs.wait(1, "HOME_POSITION", sim_s=12)
    wind = gcs.wait(1, "WIND", sim_s=3)
    gps = gcs.wait(1, "GPS_RAW_INT", sim_s=3)
    assert None not in (gpi, hud, att, home, wind, gps)
    # spawned at 100 m above the origin (--altitude default) in LOITER: altitude held within a few metres
    assert abs(gpi.relative_alt / 1000.0 - 100.0) < 10.0
    assert abs((gpi.alt - gpi.relative_alt) / 1000.0 - home.altitude / 1000.0) < 0.01
    assert abs(home.altitude / 1000.0 - 584.0) < 0.01
    ground_mps = math.hypot(gpi.vx, gpi.vy) / 100.0
    assert abs(ground_mps - hud.groundspeed) < 2.0                       # cm/s NED vs m/s, sampled apart
    assert PROFILE["min_airspeed_mps"] <= hud.airspeed <= PROFILE["max_airspeed_mps"]
    assert 0 <= gpi.hdg < 36000
    assert abs(att.roll) <= math.radians(PROFILE["roll_limit_deg"]) + 0.02
    # GPS_RAW_INT and the latest GLOBAL_POSITION_INT (5 Hz) are at most 0.2 s of flight apart
    near = gcs.last[(1, "GLOBAL_POSITION_INT")]
    dn_m = (gps.lat - near.lat) * 1e-7 * 111_320
    de_m = (gps.lon - near.lon) * 1e-7 * 111_320 * math.cos(math.radians(gps.lat * 1e-7))
    assert math.hypot(dn_m, de_m) < PROFILE["max_airspeed_mps"] * 0.2 + 1.0
    assert wind.speed < 0.5                                                # calm rig
    # the home is near the aircraft's loiter point (within a few loiter radii, lat/lon in degE7)
    dn_m = (gpi.lat - home.latitude) * 1e-7 * 111_320
    assert abs(dn_m) < 4 * PROFILE["loiter_radius_m"]


def test_parameters_read_list_set(gcs):
    pv = gcs.param(2, "ROLL_LIMIT_DEG")
    assert pv is not None and pv.param_value == pytest.approx(PROFILE["roll_limit_deg"])
    gcs.conn.mav.param_request_read_send(2, 1, b"", pv.param_index)
    by_index = gcs.wait(2, "PARAM_VALUE", lambda m: m.param_index == pv.param_index, sim_s=5)
    assert by_index.param_id == "ROLL_LIMIT_DEG"
    for name in ("AIRSPEED_CRUISE", "AIRSPEED_MIN", "AIRSPEED_MAX", "WP_LOITER_RAD", "MAV_SYSID", "FS_GCS_ENABL",
                 "FS_LONG_TIMEOUT", "FS_LONG_ACTN", "GUIDED_TIMEOUT"):
        assert gcs.param(2, name) is not None, f"{name} not readable"
    assert gcs.param(2, "MAV_SYSID").param_value == 2
    gcs.conn.mav.param_request_list_send(2, 1)
    seen = {}
    while True:
        msg = gcs.wait(2, "PARAM_VALUE", sim_s=3)
        if msg is None:
            break
        seen[msg.param_index] = msg
        if len(seen) == msg.param_count:
            break
    count = next(iter(seen.values())).param_count
    assert sorted(seen) == list(range(count))
    echo = gcs.set_param(2, "WP_LOITER_RAD", 95)
    assert echo.param_value == 95
    assert gcs.param(2, "WP_LOITER_RAD").param_value == 95
    assert gcs.param(1, "WP_LOITER_RAD").param_value == PROFILE["loiter_radius_m"]   # other aircraft untouched
    gcs.conn.mav.param_set_send(2, 1, b"NO_SUCH_PARAM", 1.0, 9)
    assert gcs.wait(2, "PARAM_VALUE", lambda m: m.param_id == "NO_SUCH_PARAM", sim_s=2) is None
    gcs.set_param(2, "WP_LOITER_RAD", PROFILE["loiter_radius_m"])


def test_guided_change_heading_turns_within_roll_limit(gcs):
    gcs.set_mode(1, GUIDED)
    start = gcs.wait(1, "GLOBAL_POSITION_INT")
    target = round((course_deg(start) - 120.0) % 360.0)   # a left turn: the loiter banks right (clockwise)
    bank_deg = 30.0                                     # below ROLL_LIMIT_DEG (40) to see the accel limit act
    accel = G_MPS2 * math.tan(math.radians(bank_deg))
    ack = gcs.command_int(1, 43002, 0, target, accel)
    assert ack is not None and ack.result == ACCEPTED
    assert ack.target_system == 255 and ack.target_component == 190
    msgs = gcs.collect(1, ("GLOBAL_POSITION_INT", "ATTITUDE", "NAV_CONTROLLER_OUTPUT"), sim_s=30)
    rolls = [math.degrees(m.roll) for m in msgs if m.get_type() == "ATTITUDE"]
    nav_rolls = [m.nav_roll for m in msgs if m.get_type() == "NAV_CONTROLLER_OUTPUT"]
    courses = [course_deg(m) for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"]
    assert min(rolls) < -0.5 * bank_deg                 # it really banked left into the turn
    assert max(abs(r) for r in rolls) <= PROFILE["roll_limit_deg"]   # never beyond ROLL_LIMIT_DEG
    # the demanded bank is limited by atan(param3 / g) and reaches it in the turn
    assert max(abs(r) for r in nav_rolls) <= bank_deg + 0.5
    assert min(nav_rolls) < -bank_deg + 1.0
    assert all(abs(angle_diff_deg(c, target)) < 5.0 for c in courses[-20:])   # settled on the course
    # the course setpoint persists: still on course 10 s later, and still GUIDED
    later = gcs.collect(1, ("GLOBAL_POSITION_INT",), sim_s=10)
    assert all(abs(angle_diff_deg(course_deg(m), target)) < 5.0 for m in later)
    assert gcs.wait(1, "HEARTBEAT", sim_s=2).custom_mode == GUIDED


def test_heading_command_refusals(gcs):
    assert gcs.wait(3, "HEARTBEAT", sim_s=2).custom_mode == LOITER
    ack = gcs.command_int(3, 43002, 0, 90, 5.0)            # not in GUIDED
    assert ack.result == FAILED
    gcs.set_mode(3, GUIDED)
    assert gcs.command_long(3, 43002, 0, 90, 5.0).result == UNSUPPORTED     # COMMAND_LONG: firmware < 4.5
    assert gcs.command_int(3, 43002, 0, 400, 5.0).result == DENIED
    assert gcs.command_int(3, 43002, 0, 360, 5.0).result == DENIED
    assert gcs.command_int(3, 43002, 0, -1, 5.0).result == DENIED
    assert gcs.command_int(3, 43002, 7, 90, 5.0).result == DENIED           # unknown heading type
    assert gcs.command_int(3, 43002, 2, 0, 0).result == ACCEPTED            # type 2: clear
    assert gcs.command_int(3, 43000, 0, 25.0).result == ACCEPTED            # GUIDED_CHANGE_SPEED
    assert gcs.command_int(3, 43000, 0, 100.0).result == FAILED             # beyond AIRSPEED_MAX
    assert gcs.command_int(3, 43000, 1, 25.0).result == DENIED              # only airspeed
    assert gcs.command_int(3, 43001, z=0.0, frame=3).result == DENIED       # GUIDED_CHANGE_ALTITUDE 0
    assert gcs.command_int(3, 43001, z=110.0, frame=3).result == ACCEPTED
    assert gcs.command_long(3, 400, 1).result == ACCEPTED                  # arm: already armed
    assert gcs.command_long(3, 400, 0).result == FAILED                    # disarm in flight refused
    text = gcs.last.get((3, "STATUSTEXT"))                               # sent just before the ACK
    assert text is not None and text.severity == 4 and "Disarm" in text.text
    assert gcs.command_long(3, 22, 0, 0, 0, 0, 0, 0, 50).result == FAILED  # NAV_TAKEOFF: Plane needs a QuadPlane
    assert gcs.command_long(3, 31999).result == UNSUPPORTED                # unknown command
    assert gcs.command_long(3, 176, 1, 99).result == FAILED                # no such mode
    assert gcs.last[(3, "STATUSTEXT")].text == "No such mode 99"
    assert gcs.command_long(3, 176, 0, GUIDED).result == DENIED            # no CUSTOM_MODE_ENABLED flag
    gcs.set_mode(3, LOITER)


def test_set_mode_message_and_reposition(gcs):
    gcs.conn.mav.set_mode_send(3, CUSTOM_MODE_ENABLED, GUIDED)
    ack = gcs.wait(3, "COMMAND_ACK", lambda m: m.command == 11, sim_s=3)  # ArduPilot ACKs with the message id
    assert ack.result == ACCEPTED
    assert gcs.wait(3, "HEARTBEAT", lambda m: m.custom_mode == GUIDED, sim_s=3) is not None
    gcs.set_mode(3, LOITER)
    here = gcs.wait(3, "GLOBAL_POSITION_INT")
    lat, lon = here.lat + 20000, here.lon                   # ~220 m north
    assert gcs.command_int(3, 192, 0, 0, 150, 0, lat, lon, 100.0, frame=6).result == FAILED   # no mode flag
    assert gcs.command_int(3, 192, 0, 1, 150, 0, lat, lon, 100.0, frame=6).result == ACCEPTED
    assert gcs.wait(3, "HEARTBEAT", lambda m: m.custom_mode == GUIDED, sim_s=3) is not None
    target = gcs.wait(3, "POSITION_TARGET_GLOBAL_INT", sim_s=3)
    assert abs(target.lat_int - lat) < 100 and abs(target.lon_int - lon) < 100
    assert gcs.command_int(3, 192, 0, 1, 0, 0, 0, 0, 100.0, frame=6).result == DENIED         # lat/lon 0
    gcs.set_mode(3, LOITER)


def test_set_attitude_target_roll_only(gcs):
    gcs.set_mode(2, GUIDED)
    roll_deg = -20.0
    half = math.radians(roll_deg) / 2.0
    q = [math.cos(half), math.sin(half), 0.0, 0.0]
    rolls, acks = [], []
    end_ms = gcs.now_ms(2) + 8000
    next_send = 0
    while gcs.now_ms(2) < end_ms:
        if gcs.now_ms(2) >= next_send:                       # 5 Hz of vehicle time
            gcs.conn.mav.set_attitude_target_send(gcs.now_ms(2), 2, 1, 0xC6, q, 0, 0, 0, 0)
            next_send = gcs.now_ms(2) + 200
        msg = gcs.pump()
        if msg is not None and msg.get_srcSystem() == 2:
            if msg.get_type() == "ATTITUDE" and gcs.now_ms(2) > end_ms - 3000:
                rolls.append(math.degrees(msg.roll))
            if msg.get_type() == "COMMAND_ACK":
                acks.append(msg)
    assert not acks                                          # never ACKed
    assert rolls and all(abs(r - roll_deg) < 3.0 for r in rolls)
    # outside GUIDED it is ignored: LOITER keeps its own (right-hand) bank
    gcs.set_mode(2, LOITER)
    gcs.collect(2, ("ATTITUDE",), sim_s=10)
    for _ in range(20):
        gcs.conn.mav.set_attitude_target_send(gcs.now_ms(2), 2, 1, 0xC6, q, 0, 0, 0, 0)
        gcs.collect(2, ("ATTITUDE",), sim_s=0.2)
    loiter_rolls = [math.degrees(m.roll) for m in gcs.collect(2, ("ATTITUDE",), sim_s=2)]
    assert all(r > 0 for r in loiter_rolls)                 # WP_LOITER_RAD > 0: clockwise, right bank


def test_message_interval_and_request_message(gcs):
    def attitude_rate_hz(sim_s=6.0):
        msgs = [m for m in gcs.collect(2, ("ATTITUDE",), sim_s=sim_s)]
        span_s = (msgs[-1].time_boot_ms - msgs[0].time_boot_ms) / 1000.0
        return (len(msgs) - 1) / span_s
    assert attitude_rate_hz() == pytest.approx(10.0, rel=0.15)            # default stream rate
    assert gcs.command_long(2, 511, 30, 40_000).result == ACCEPTED         # 25 Hz
    gcs.collect(2, ("ATTITUDE",), sim_s=0.5)
    assert attitude_rate_hz() == pytest.approx(25.0, rel=0.15)
    assert gcs.command_long(2, 510, 30).result == ACCEPTED
    interval = gcs.last[(2, "MESSAGE_INTERVAL")]                           # sent just before the ACK
    assert interval.message_id == 30 and interval.interval_us == 40_000
    assert gcs.command_long(2, 511, 30, -1).result == ACCEPTED             # off
    gcs.collect(2, ("ATTITUDE",), sim_s=0.5)
    assert gcs.collect(2, ("ATTITUDE",), sim_s=3) == []
    assert gcs.command_long(2, 511, 30, 0).result == ACCEPTED              # back to the default
    gcs.collect(2, ("ATTITUDE",), sim_s=0.5)
    assert attitude_rate_hz() == pytest.approx(10.0, rel=0.15)
    assert gcs.command_long(2, 512, 242).result == ACCEPTED               # REQUEST_MESSAGE HOME_POSITION
    assert gcs.wait(2, "HOME_POSITION", sim_s=1) is not None
    assert gcs.command_long(2, 512, 148).result == ACCEPTED               # AUTOPILOT_VERSION
    assert gcs.wait(2, "AUTOPILOT_VERSION", sim_s=1).capabilities & 8     # MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    assert gcs.command_long(2, 512, 9999).result == FAILED
    assert gcs.command_long(2, 511, 9999, 100_000).result == FAILED


def test_packets_for_other_systems_are_ignored(gcs):
    assert gcs.wait(3, "HEARTBEAT", sim_s=2).custom_mode == LOITER
    gcs.conn.mav.command_long_send(77, 1, 176, 0, 1, GUIDED, 0, 0, 0, 0, 0)     # nobody has sysid 77
    gcs.conn.mav.command_long_send(3, 42, 176, 0, 1, GUIDED, 0, 0, 0, 0, 0)     # another component of sysid 3
    gcs.conn.mav.param_set_send(77, 1, b"WP_LOITER_RAD", 55, 9)
    msgs = gcs.collect(3, ("COMMAND_ACK", "HEARTBEAT", "PARAM_VALUE"), sim_s=4)
    assert not [m for m in msgs if m.get_type() in ("COMMAND_ACK", "PARAM_VALUE")]
    assert all(m.custom_mode == LOITER for m in msgs if m.get_type() == "HEARTBEAT")
    assert gcs.param(3, "WP_LOITER_RAD").param_value == PROFILE["loiter_radius_m"]


def test_gcs_failsafe_leaves_guided(gcs):
    sysid, timeout_s = 3, 3.0
    assert gcs.set_param(sysid, "FS_GCS_ENABL", 1).param_value == 1
    assert gcs.set_param(sysid, "FS_LONG_TIMEOUT", timeout_s).param_value == timeout_s
    gcs.set_mode(sysid, GUIDED)
    gcs.collect(sysid, ("HEARTBEAT",), sim_s=5)
    assert gcs.wait(sysid, "HEARTBEAT", sim_s=2).custom_mode == GUIDED       # heartbeats keep it in GUIDED
    gcs.heartbeats = False
    try:
        msgs = gcs.collect(sysid, ("HEARTBEAT", "STATUSTEXT"), sim_s=timeout_s + 4)
        left = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.custom_mode != GUIDED]
        assert left, "still GUIDED after the GCS went silent"
        assert left[0].custom_mode == RTL                                    # FS_LONG_ACTN 0 outside AUTO: RTL
        texts = [m for m in msgs if m.get_type() == "STATUSTEXT" and "Failsafe" in m.text]
        assert texts and texts[0].severity == 4
        # not before FS_LONG_TIMEOUT: the last GUIDED heartbeat came at least timeout - 1 s (its period) after
        last_guided = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.custom_mode == GUIDED]
        assert len(last_guided) >= int(timeout_s) - 1
    finally:
        gcs.heartbeats = True
    gcs.set_mode(sysid, LOITER)


@pytest.mark.skipif(shutil.which("mavproxy.py") is None, reason="MAVProxy is not installed")
def test_mavproxy_sees_an_arduplane(tmp_path):
    """MAVProxy (a real GCS) connects over TCP, names the ArduPlane mode, fetches parameters, switches mode."""
    rig = subprocess.Popen([sys.executable, "-m", "sim.rig.fleet", "--count", "1", "--base-port", "0", "--speedup",
                            "2"], cwd=ROOT, stdout=subprocess.PIPE, text=True, start_new_session=True)
    proxy = None
    try:
        line = rig.stdout.readline()
        tcp = line.split("tcp: ", 1)[1].split(";", 1)[0]
        proxy = subprocess.Popen(["mavproxy.py", f"--master=tcp:{tcp}", f"--state-basedir={tmp_path}"],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                 cwd=tmp_path, start_new_session=True)
        param_file = tmp_path / "mav.parm"
        deadline = time.monotonic() + 60
        while not param_file.exists() and time.monotonic() < deadline:
            time.sleep(0.5)
        time.sleep(1.0)
        proxy.stdin.write("mode GUIDED\n")
        proxy.stdin.flush()
        time.sleep(4.0)
        proxy.stdin.write("exit\n")
        proxy.stdin.flush()
        text, _ = proxy.communicate(timeout=30)
        assert "online system 1" in text
        assert "Mode LOITER" in text                             # custom_mode 12 named from ArduPlane's table
        assert "DO_SET_MODE: ACCEPTED" in text and "Mode GUIDED" in text
        params = dict(ln.split()[:2] for ln in param_file.read_text().splitlines() if ln.strip())
        assert float(params["ROLL_LIMIT_DEG"]) == PROFILE["roll_limit_deg"]
        assert float(params["MAV_SYSID"]) == 1
    finally:
        if proxy is not None and proxy.poll() is None:
            os.killpg(proxy.pid, signal.SIGKILL)
            proxy.wait()
        os.killpg(rig.pid, signal.SIGINT)
        assert rig.wait(20) == 0


def _endpoint(slew_commands_long: bool):
    """The endpoint on a real SimVehicle, without sockets: returns (endpoint, decoded output list)."""
    from sim.rig.mavlink_endpoint import MavlinkEndpoint
    from sim.rig.vehicle import SimVehicle
    vehicle = SimVehicle(PROFILE, 5, -35.36, 149.16, 584.0, 0.0, 0.0, 100.0, 90.0)
    parser = mavutil.mavlink.MAVLink(None)
    out = []
    endpoint = MavlinkEndpoint(vehicle, 5, lambda data: out.extend(parser.parse_buffer(data) or []),
                               slew_commands_long=slew_commands_long)
    return endpoint, out


def _command_long(command, *params, target=5):
    gcs = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    p = list(params) + [0] * (7 - len(params))
    msg = gcs.command_long_encode(target, 1, command, 0, *p)
    return mavutil.mavlink.MAVLink(None).parse_buffer(msg.pack(gcs))[0]


@pytest.mark.parametrize("slew_long, expected", [(False, UNSUPPORTED), (True, ACCEPTED)])
def test_slew_commands_as_command_long_are_switchable(slew_long, expected):
    endpoint, out = _endpoint(slew_long)
    endpoint.handle_message(_command_long(176, 1, GUIDED))
    assert endpoint.autopilot.mode == "GUIDED"
    endpoint.handle_message(_command_long(43002, 0, 45, 5.0))
    acks = [m for m in out if m.get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result) for a in acks] == [(176, ACCEPTED), (43002, expected)]
    endpoint.handle_message(_command_long(43002, 0, 45, 5.0, target=6))      # another sysid: ignored
    assert len([m for m in out if m.get_type() == "COMMAND_ACK"]) == 2


def test_attitude_target_mask_reading():
    from sim.rig.mavlink_endpoint import attitude_mask_has_roll, roll_from_quaternion
    assert attitude_mask_has_roll(0xC6)           # roll only (pitch/yaw rates, throttle, attitude ignored)
    assert attitude_mask_has_roll(0x07)           # full quaternion: all angles
    assert not attitude_mask_has_roll(0xC7)       # everything ignored
    half = math.radians(25.0) / 2.0
    assert math.degrees(roll_from_quaternion([math.cos(half), math.sin(half), 0, 0])) == pytest.approx(25.0)


def test_nan_parameters_get_an_answer_not_a_crash():
    endpoint, out = _endpoint(False)
    nan = float("nan")
    for command in (176, 511, 510, 512, 43002, 400, 178, 31999):
        endpoint.handle_message(_command_long(command, nan, nan, nan, nan, nan, nan, nan))
    acks = [(m.command, m.result) for m in out if m.get_type() == "COMMAND_ACK"]
    assert [c for c, _ in acks] == [176, 511, 510, 512, 43002, 400, 178, 31999]
    assert dict(acks)[176] == DENIED and dict(acks)[43002] == UNSUPPORTED and dict(acks)[31999] == UNSUPPORTED
    assert endpoint.autopilot.mode == "LOITER"


def test_reposition_with_unused_nan_fields_keeps_altitude():
    endpoint, out = _endpoint(False)
    gcs = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    nan = float("nan")
    lat_e7 = int(round(endpoint.vehicle.lat_deg * 1e7)) + 10000
    lon_e7 = int(round(endpoint.vehicle.lon_deg * 1e7))
    msg = gcs.command_int_encode(5, 1, 6, 192, 0, 0, nan, 1, nan, nan, lat_e7, lon_e7, nan)
    endpoint.handle_message(mavutil.mavlink.MAVLink(None).parse_buffer(msg.pack(gcs))[0])
    acks = [(m.command, m.result) for m in out if m.get_type() == "COMMAND_ACK"]
    assert acks == [(192, ACCEPTED)]
    assert endpoint.autopilot.mode == "GUIDED"
    endpoint.vehicle.step(0.1)                                  # the navigation target updates in flight
    endpoint.send_message(87)                                   # POSITION_TARGET_GLOBAL_INT
    target = [m for m in out if m.get_type() == "POSITION_TARGET_GLOBAL_INT"][-1]
    assert abs(target.lat_int - lat_e7) <= 1 and abs(target.lon_int - lon_e7) <= 1
    assert abs(target.alt - endpoint.vehicle.alt_amsl_m) < 5.0   # z NaN: the altitude target is unchanged
