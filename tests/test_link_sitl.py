"""Link layer against the real JSBSim SITL rig (`dscvf-sitl`), over loopback UDP (one socket, two aircraft)
and TCP: registry, parameters, GUIDED engaged and confirmed, course and bank setpoints flown, release."""

import math
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from dscvf_gcs.link import TURN_RADIUS_PARAMS, FleetLink, mav, turn_radius_m
from dscvf_gcs.protocol import READY_MARK
from fakes import wait_for
from pymavlink import mavutil

pytestmark = [pytest.mark.sitl, pytest.mark.slow, pytest.mark.timeout(180)]


def rig_command() -> list[str]:
    exe = shutil.which("dscvf-sitl")
    return [exe] if exe else [sys.executable, "-c", "import sys; from sim.rig.fleet import main; sys.exit(main())"]


def start_rig(args: list[str]) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(rig_command() + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env={**os.environ, "JSBSIM_DEBUG": "0"})
    deadline = time.monotonic() + 60.0
    line = ""
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line or READY_MARK in line:
            break
    if READY_MARK not in line:
        stop_rig(proc)
        pytest.fail(f"dscvf-sitl did not get ready: {line!r} {proc.stderr.read()[-2000:]}")
    return proc, line.strip()


def stop_rig(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
    for stream in (proc.stdout, proc.stderr):
        stream.close()


def course_cw_deg(track) -> float:
    return (90.0 - math.degrees(track.course_rad_enu)) % 360.0


def angle_diff_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_fleet_over_one_udp_socket(tmp_path):
    tlog = tmp_path / "fleet.tlog"
    link = FleetLink(["udpin:127.0.0.1:0"], str(tlog), allowed_sysids={1, 2})
    link.start()
    proc = None
    try:
        proc, ready = start_rig(["--count", "2", "--single-port", str(link.local_ports()[0]), "--speedup", "1"])
        assert link.wait_for_vehicles({1, 2}, 10.0) == {1, 2}
        assert wait_for(lambda: all(link.vehicle(s).has_position for s in (1, 2)), 5.0, poll_s=0.05)
        for sysid in (1, 2):
            track = link.vehicle(sysid)
            assert track.autopilot == "ardupilot" and track.mode == "LOITER" and track.armed
            assert not track.duplicate and 10.0 < track.groundspeed_mps < 40.0

        cmd = link.commander(1)
        params = cmd.read_params(TURN_RADIUS_PARAMS, timeout_s=5.0)
        assert set(params) == set(TURN_RADIUS_PARAMS)
        assert 0.0 < params["ROLL_LIMIT_DEG"] < 90.0 and params["AIRSPEED_MIN"] < params["AIRSPEED_MAX"]
        radius_m = turn_radius_m(params)
        assert radius_m > 10.0
        cmd.request_streams({"GLOBAL_POSITION_INT": 10, "ATTITUDE": 10, "VFR_HUD": 4, "SYS_STATUS": 1})

        result = cmd.set_mode("GUIDED", timeout_s=5.0)
        assert result.ok and result.confirmed and result.result == 0
        assert link.vehicle(2).mode == "LOITER"           # the other aircraft was not touched

        # course command: a 120 deg left turn. The lateral acceleration param3 = g tan(25 deg) sets the bank of
        # the sustained turn (AUTOPILOT_MAVLINK.md: bank limit = min(atan(param3 / g), ROLL_LIMIT)).
        bank_limit_deg = 25.0
        accel = mav.GRAVITY_MPS2 * math.tan(math.radians(bank_limit_deg))
        target = (course_cw_deg(link.vehicle(1)) - 120.0) % 360.0
        t_start = time.monotonic()
        sustained_rolls_deg = []
        while time.monotonic() < t_start + 25.0:
            cmd.send_course(target, accel)
            track = link.vehicle(1)
            error_deg = angle_diff_deg(course_cw_deg(track), target)
            if time.monotonic() > t_start + 4.0 and error_deg > 30.0:    # roll-in done, turn not ending yet
                sustained_rolls_deg.append(math.degrees(track.roll_rad))
            if error_deg < 5.0 and abs(math.degrees(track.roll_rad)) < 3.0:
                break
            time.sleep(0.05)
        assert angle_diff_deg(course_cw_deg(link.vehicle(1)), target) < 5.0
        assert len(sustained_rolls_deg) > 20
        assert all(abs(r + bank_limit_deg) < 3.0 for r in sustained_rolls_deg)   # left wing down, at the limit
        assert cmd.commands_rejected == 0
        assert wait_for(lambda: cmd.commands_accepted >= 3, 3.0, poll_s=0.05)      # mode + course ACKs

        # bank setpoint (roll only, >= 5 Hz): the aircraft banks to it
        bank_deg = 20.0
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            cmd.send_bank(math.radians(bank_deg))
            time.sleep(0.1)
        assert abs(math.degrees(link.vehicle(1).roll_rad) - bank_deg) < 5.0

        release = cmd.release(timeout_s=5.0)
        assert release.ok and link.vehicle(1).mode == "LOITER"
        assert link.events and not [e for e in link.events if e["event"] in ("duplicate_sysid", "receiver_error")]
    finally:
        link.close()
        if proc is not None:
            stop_rig(proc)

    log = mavutil.mavlink_connection(str(tlog))
    types = set()
    while (msg := log.recv_match()) is not None:
        types.add((msg.get_srcSystem(), msg.get_type()))
    assert {(1, "HEARTBEAT"), (2, "GLOBAL_POSITION_INT"), (1, "COMMAND_ACK"), (255, "COMMAND_INT")} <= types


def test_single_aircraft_over_tcp():
    proc, ready = start_rig(["--count", "1", "--base-port", "0", "--speedup", "1"])
    link = None
    try:
        tcp_field = [f for f in ready.split("; ") if f.startswith("tcp: ")][0]
        endpoint = tcp_field[len("tcp: "):].split(",")[0]
        link = FleetLink([f"tcp:{endpoint}"], None)
        link.start()
        assert link.wait_for_vehicles({1}, 10.0) == {1}
        cmd = link.commander(1)
        assert cmd.set_mode("GUIDED", 5.0).ok
        alt_before = link.vehicle(1).alt_rel_m
        assert cmd.set_altitude(alt_before + 20.0, 3.0).ok
        assert cmd.set_airspeed(20.0, 3.0).ok
        assert not cmd.set_airspeed(500.0, 3.0).ok and cmd.commands_rejected == 1   # outside AIRSPEED_MAX
        assert cmd.set_mode("LOITER", 5.0).ok
    finally:
        if link is not None:
            link.close()
        stop_rig(proc)
