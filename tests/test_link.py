"""Link layer (dscvf_gcs.link) against a scripted pymavlink peer over real loopback UDP sockets.

The peer is fakes.FakePlane, a small stand-in vehicle (allowed for the unit tests of one module): it speaks MAVLink
through pymavlink's own mavutil connection, answers commands with scripted COMMAND_ACK results, flies a unicycle
whose course follows GUIDED_CHANGE_HEADING, and can be told to drop ACKs or to send garbage.
"""

import math
import os
import shutil
import socket
import subprocess
import sys
import threading
import time

import pytest

from dscvf_gcs.link import AckResult, CommandRefused, FleetLink, mav
from dscvf_gcs.link.ardupilot import turn_radius_m
from dscvf_gcs.link.commander import COURSE_KEEPALIVE_S
from dscvf_gcs.supervisor import SupervisionLimits, eligibility
from fakes import FBWA, GUIDED, ORIGIN, PARAMS, FakePlane, wait_for
from pymavlink import mavutil

mavlink = mav.mavlink
pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def link(tmp_path):
    gcs = FleetLink(["udpin:127.0.0.1:0"], str(tmp_path / "fleet.tlog"))
    gcs.start()
    yield gcs
    gcs.close()


@pytest.fixture
def planes():
    made = []
    yield made
    for plane in made:
        plane.stop()


def add_plane(planes, link, **kw) -> FakePlane:
    plane = FakePlane(link.local_ports()[0], **kw).start()
    planes.append(plane)
    return plane


def events_of(link, name: str) -> list[dict]:
    return [e for e in list(link.events) if e["event"] == name]


# ---------------------------------------------------------------------------------------------------------
def test_url_errors_name_the_url_and_the_fix():
    with pytest.raises(ValueError, match="ws://gcs:5760.*udpin:HOST:PORT.*serial:DEVICE:BAUD"):
        FleetLink(["ws://gcs:5760"], None)
    with pytest.raises(ValueError, match="port 'abc' is not a number"):
        FleetLink(["udpin:127.0.0.1:abc"], None)
    with pytest.raises(ValueError, match="urls is empty"):
        FleetLink([], None)


@pytest.mark.slow
def test_gcs_heartbeat_identity_and_rate(link, planes):
    plane = add_plane(planes, link)
    time.sleep(3.2)
    beats = [m for m in plane.of_type("HEARTBEAT")]
    assert 3 <= len(beats) <= 5            # 1 Hz over ~3 s (first one as soon as the peer is heard)
    hb = beats[-1]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (255, 190)
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID)


def test_registry_decodes_telemetry_to_si_and_enu(link, planes):
    plane = add_plane(planes, link, sysid=7, course_deg=90.0)
    assert link.wait_for_vehicles({7}, 5.0) == {7}
    assert wait_for(lambda: link.vehicle(7).has_position and not math.isnan(link.vehicle(7).airspeed_mps))
    track = link.vehicle(7)
    assert track.autopilot == "ardupilot" and track.mode == "FBWA" and track.armed
    assert track.lat_deg == pytest.approx(plane.lat_deg, abs=1e-4)
    assert track.alt_amsl_m == pytest.approx(ORIGIN[2] + 100.0, abs=0.01)
    assert track.alt_rel_m == pytest.approx(100.0, abs=0.01)
    assert track.groundspeed_mps == pytest.approx(20.0, abs=0.02)        # cm/s quantisation
    assert track.course_rad_enu == pytest.approx(0.0, abs=0.01)           # flying east = 0 rad CCW from east
    assert track.airspeed_mps == pytest.approx(21.0)
    east_m, north_m, up_m = track.enu_m(ORIGIN)
    assert abs(north_m) < 1.0 and up_m == pytest.approx(100.0, abs=0.5)
    assert wait_for(lambda: link.vehicle(7).enu_m(ORIGIN)[0] > 5.0)     # it flies east from the origin
    assert link.vehicle(7).time_boot_ms > 100_000 and link.vehicle(7).messages_rx > 10


def test_gcs_and_companion_heartbeats_are_not_vehicles(link, planes):
    add_plane(planes, link, sysid=3)
    other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_ports()[0]}", source_system=42,
                                       source_component=190)
    companion = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_ports()[0]}", source_system=3,
                                           source_component=191)
    try:
        for _ in range(3):
            other.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
            companion.mav.heartbeat_send(18, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4)
            time.sleep(0.1)
        assert link.wait_for_vehicles({3}, 5.0) == {3}
        time.sleep(0.3)
        assert link.registry.sysids() == {3}
        assert link.registry.ignored_heartbeats >= 6
        assert not link.vehicle(3).duplicate          # a companion's heartbeat is no second vehicle
    finally:
        other.close()
        companion.close()


def test_params_streams_and_mode_confirmed(link, planes):
    plane = add_plane(planes, link, sysid=2)
    link.wait_for_vehicles({2}, 5.0)
    cmd = link.commander(2)
    params = cmd.read_params(list(PARAMS), timeout_s=5.0)
    assert params == PARAMS
    assert turn_radius_m(params) == pytest.approx(20.0 ** 2 / (mav.GRAVITY_MPS2 * math.tan(math.radians(45))))
    cmd.request_streams({"GLOBAL_POSITION_INT": 20, "ATTITUDE": 20, "VFR_HUD": 4, "SYS_STATUS": 1})
    assert wait_for(lambda: len(plane.intervals) == 4)
    assert plane.intervals[33] == pytest.approx(50_000) and plane.intervals[74] == pytest.approx(250_000)
    result = cmd.set_mode("GUIDED", timeout_s=4.0)
    assert result.ok and result.confirmed and result.result == 0
    assert link.vehicle(2).mode == "GUIDED"
    for msg in plane.commands(mav.MAV_CMD_DO_SET_MODE) + plane.of_type("PARAM_REQUEST_READ"):
        assert msg.target_system == 2 and msg.target_component == 1
    with pytest.raises(ValueError, match="rates_hz"):
        cmd.request_streams({"GLOBAL_POSITON_INT": 10})
    with pytest.raises(ValueError, match="not an ArduPlane mode"):
        cmd.set_mode("GUIDED_NOGPS", 1.0)


@pytest.mark.slow
def test_course_command_flown_and_rate_limited(link, planes):
    plane = add_plane(planes, link, sysid=4, mode=GUIDED, course_deg=0.0)
    link.wait_for_vehicles({4}, 5.0)
    cmd = link.commander(4)
    accel = mav.GRAVITY_MPS2 * math.tan(math.radians(45))
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end:          # a 20 Hz control loop asking for the same course
        cmd.send_course(90.0, accel)
        time.sleep(0.05)
    sent = plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING)
    assert 2 <= len(sent) <= 4                # first send + 1 Hz keep-alive, not 20 Hz
    msg = sent[0]
    assert msg.get_type() == "COMMAND_INT" and msg.target_system == 4 and msg.target_component == 1
    assert (msg.param1, msg.param2) == (0.0, 90.0) and msg.param3 == pytest.approx(accel, rel=1e-6)
    assert wait_for(lambda: cmd.commands_accepted >= 2)
    # the peer turns at 15 deg/s: after ~3 s a good part of the 90 deg turn is done (flown, not only acked)
    assert wait_for(lambda: abs(math.degrees(link.vehicle(4).course_rad_enu)) < 45.0, 5.0)
    # a change > 1 deg is sent at once (within the 5 Hz cap)
    before = len(plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING))
    time.sleep(0.25)
    cmd.send_course(-10.0, accel)
    assert wait_for(lambda: len(plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING)) == before + 1, 1.0)
    assert plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING)[-1].param2 == pytest.approx(350.0)
    assert cmd.commands_rejected == 0
    with pytest.raises(ValueError, match="lateral_accel_mps2"):
        cmd.send_course(10.0, 0.0)
    with pytest.raises(ValueError, match="course_deg_cw_from_north"):
        cmd.send_course(float("nan"), accel)


@pytest.mark.slow
def test_course_rate_limits_hold_in_vehicle_time(link, planes):
    plane = add_plane(planes, link, sysid=13, mode=GUIDED, clock_rate=10.0)    # a SITL at 10x real time
    link.wait_for_vehicles({13}, 5.0)
    assert wait_for(lambda: link.vehicle(13).time_boot_ms is not None)
    cmd = link.commander(13)
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:          # 20 vehicle seconds of the same course
        cmd.send_course(90.0, 9.8)
        time.sleep(0.05)
    n = len(plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING))
    assert 12 <= n <= 25                     # ~1 Hz keep-alive in vehicle time (not 2 in 2 wall seconds)


@pytest.mark.slow
def test_course_rate_limits_on_the_vehicle_clock_while_the_course_changes(link, planes):
    plane = add_plane(planes, link, sysid=14, mode=GUIDED, clock_rate=10.0)    # a SITL at 10x real time
    link.wait_for_vehicles({14}, 5.0)
    assert wait_for(lambda: link.vehicle(14).time_boot_ms is not None)
    cmd = link.commander(14)
    assert cmd.rate_clock == "vehicle"
    t0_boot_s = link.vehicle(14).time_boot_ms * 1e-3
    t_end = time.monotonic() + 2.0
    k = 0
    while time.monotonic() < t_end:          # a new course (+5 deg) on every call at ~20 Hz wall
        cmd.send_course((5.0 * k) % 360.0, 9.8)
        k += 1
        time.sleep(0.05)
    vehicle_s = link.vehicle(14).time_boot_ms * 1e-3 - t0_boot_s
    n = len(plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING))
    # at most 5 Hz of VEHICLE time (~20 vehicle s here); wall-clock limits would allow only ~10 in 2 s
    assert 15 <= n <= 5 * vehicle_s + 2
    assert n <= k


@pytest.mark.slow
def test_course_rate_clock_wall_and_heartbeat_period(tmp_path, planes):
    gcs = FleetLink(["udpin:127.0.0.1:0"], None, heartbeat_period_s=0.1, course_rate_clock="wall")
    gcs.start()
    try:
        plane = add_plane(planes, gcs, sysid=15, mode=GUIDED, clock_rate=10.0)
        gcs.wait_for_vehicles({15}, 5.0)
        assert wait_for(lambda: gcs.vehicle(15).time_boot_ms is not None)
        cmd = gcs.commander(15)
        assert cmd.rate_clock == "wall"
        n_hb0 = len(plane.of_type("HEARTBEAT"))
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:      # 20 vehicle seconds of one course: keep-alive at 1 Hz WALL time
            cmd.send_course(90.0, 9.8)
            time.sleep(0.05)
        assert 2 <= len(plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING)) <= 4
        beats = len(plane.of_type("HEARTBEAT")) - n_hb0
        assert 14 <= beats <= 24               # 10 Hz for ~2 s
        gcs.heartbeat_period_s = 1.0           # back to 1 Hz (real aircraft) while running
        time.sleep(0.2)
        n_hb1 = len(plane.of_type("HEARTBEAT"))
        time.sleep(2.1)
        assert 1 <= len(plane.of_type("HEARTBEAT")) - n_hb1 <= 3
    finally:
        gcs.close()
    with pytest.raises(ValueError, match="heartbeat_period_s"):
        FleetLink(["udpin:127.0.0.1:0"], None, heartbeat_period_s=0.0)
    with pytest.raises(ValueError, match="course_rate_clock"):
        FleetLink(["udpin:127.0.0.1:0"], None, course_rate_clock="gps")


def test_course_not_sent_outside_guided(link, planes):
    plane = add_plane(planes, link, sysid=5, mode=FBWA)
    link.wait_for_vehicles({5}, 5.0)
    cmd = link.commander(5)
    for _ in range(5):
        cmd.send_course(45.0, 9.8)
        cmd.send_bank(0.3)
        time.sleep(0.05)
    time.sleep(0.3)
    assert plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING) == [] and plane.of_type("SET_ATTITUDE_TARGET") == []
    assert cmd.commands_suppressed >= 5


def test_mode_change_under_us_is_reported(link, planes):
    plane = add_plane(planes, link, sysid=6, mode=GUIDED)
    link.wait_for_vehicles({6}, 5.0)
    plane.custom_mode = FBWA                 # a pilot's switch
    assert wait_for(lambda: events_of(link, "mode_changed"))
    assert link.vehicle(6).mode == "FBWA"
    changes = events_of(link, "mode_changed")
    assert changes and changes[-1]["old"] == "GUIDED" and changes[-1]["new"] == "FBWA"


def test_failed_and_denied_are_counted_and_reported(link, planes):
    plane = add_plane(planes, link, sysid=8, mode=GUIDED,
                      results={mav.MAV_CMD_GUIDED_CHANGE_HEADING: mav.MAV_RESULT_FAILED,
                               mav.MAV_CMD_GUIDED_CHANGE_SPEED: mav.MAV_RESULT_DENIED})
    link.wait_for_vehicles({8}, 5.0)
    cmd = link.commander(8)
    cmd.send_course(120.0, 9.8)
    assert wait_for(lambda: cmd.commands_rejected == 1)
    rejected = events_of(link, "command_rejected")
    assert rejected[-1]["sysid"] == 8 and rejected[-1]["result"] == mav.MAV_RESULT_FAILED
    assert cmd.steer_stage == "heading"      # FAILED is no reason to change the command type
    result = cmd.set_airspeed(50.0, timeout_s=2.0)
    assert not result.ok and result.result == mav.MAV_RESULT_DENIED and result.result_name == "DENIED"
    assert cmd.commands_rejected == 2
    assert len(plane.commands(mav.MAV_CMD_GUIDED_CHANGE_SPEED)) == 1       # a definite answer: no retry


def test_unsupported_heading_falls_back_to_bank_then_reposition(link, planes):
    plane = add_plane(planes, link, sysid=9, mode=GUIDED, course_deg=0.0,
                      results={mav.MAV_CMD_GUIDED_CHANGE_HEADING: mav.MAV_RESULT_UNSUPPORTED})
    link.wait_for_vehicles({9}, 5.0)
    assert wait_for(lambda: link.vehicle(9).has_position)
    cmd = link.commander(9)
    accel = mav.GRAVITY_MPS2 * math.tan(math.radians(30))
    cmd.send_course(90.0, accel)
    assert wait_for(lambda: cmd.steer_stage == "bank")
    cmd.send_course(90.0, accel)
    assert wait_for(lambda: plane.of_type("SET_ATTITUDE_TARGET"))
    att = plane.of_type("SET_ATTITUDE_TARGET")[-1]
    roll_deg = math.degrees(2 * math.atan2(att.q[1], att.q[0]))
    assert att.type_mask == 0xC6 and att.target_system == 9
    assert 0.0 < roll_deg <= 30.0 + 1e-6     # right turn toward 090, clamped to atan(accel/g)
    # the peer follows bank setpoints (its roll echoes them): no further fallback
    assert cmd.steer_stage == "bank"
    fallbacks = events_of(link, "command_fallback")
    assert fallbacks[0]["old"] == "heading" and fallbacks[0]["new"] == "bank"


@pytest.mark.slow
def test_ignored_bank_falls_back_to_reposition_carrot(link, planes):
    plane = add_plane(planes, link, sysid=10, mode=GUIDED, course_deg=0.0,
                      results={mav.MAV_CMD_GUIDED_CHANGE_HEADING: mav.MAV_RESULT_UNSUPPORTED})
    link.wait_for_vehicles({10}, 5.0)
    assert wait_for(lambda: link.vehicle(10).has_position)
    cmd = link.commander(10)
    accel = mav.GRAVITY_MPS2 * math.tan(math.radians(30))
    cmd.send_course(90.0, accel)
    assert wait_for(lambda: cmd.steer_stage == "bank")
    plane.received.clear()
    original = plane._answer

    def ignore_bank(msg):                    # this peer ignores SET_ATTITUDE_TARGET: its roll stays ~0
        if msg.get_type() != "SET_ATTITUDE_TARGET":
            original(msg)

    plane._answer = ignore_bank
    plane.roll_rad = 0.0
    t_end = time.monotonic() + 5.0
    while time.monotonic() < t_end and cmd.steer_stage == "bank":
        cmd.send_course(90.0, accel)
        time.sleep(0.1)
    assert cmd.steer_stage == "reposition"
    cmd.send_course(90.0, accel)
    assert wait_for(lambda: plane.commands(mav.MAV_CMD_DO_REPOSITION))
    carrot = plane.commands(mav.MAV_CMD_DO_REPOSITION)[-1]
    assert carrot.get_type() == "COMMAND_INT" and carrot.target_system == 10
    track = link.vehicle(10)
    ahead_e, ahead_n, _ = (v for v in __import__("pymap3d").geodetic2enu(
        carrot.x * 1e-7, carrot.y * 1e-7, track.alt_amsl_m, track.lat_deg, track.lon_deg, track.alt_amsl_m))
    radius_m = 20.0 ** 2 / accel
    assert ahead_e == pytest.approx(3 * radius_m, rel=0.1) and abs(ahead_n) < 0.1 * radius_m   # due east
    assert carrot.param3 == pytest.approx(radius_m, rel=0.05) and int(carrot.param2) & 1


def test_release_falls_back_to_rtl_never_to_guided_when_loiter_refused(link, planes):
    plane = add_plane(planes, link, sysid=14, mode=GUIDED)
    plane.denied_modes = {12}                                    # LOITER refused (a fence, a mode switch option)
    link.wait_for_vehicles({14}, 5.0)
    assert wait_for(lambda: link.vehicle(14).has_position)
    result = link.commander(14).release(timeout_s=2.0)
    assert result.ok and result.command == mav.MAV_CMD_DO_SET_MODE
    assert wait_for(lambda: link.vehicle(14).mode == "RTL")      # flies home on its own, whatever the GCS does next
    assert [int(c.param2) for c in plane.commands(mav.MAV_CMD_DO_SET_MODE)] == [12, 11]   # DENIED is final
    assert plane.commands(mav.MAV_CMD_DO_REPOSITION) == []       # a reposition would switch it back to GUIDED


def test_release_refused_twice_is_reported_and_sends_nothing_guided(link, planes):
    plane = add_plane(planes, link, sysid=15, mode=GUIDED)
    plane.denied_modes = {12, 11}
    link.wait_for_vehicles({15}, 5.0)
    result = link.commander(15).release(timeout_s=2.0)
    assert not result.ok and "LOITER: DENIED" in result.detail and "RTL" in result.detail
    assert plane.commands(mav.MAV_CMD_DO_REPOSITION) == [] and link.vehicle(15).mode == "GUIDED"


def test_lost_ack_is_retried_with_confirmation_incremented(link, planes):
    plane = add_plane(planes, link, sysid=11, drop_acks={mav.MAV_CMD_DO_SET_MODE: 1})
    link.wait_for_vehicles({11}, 5.0)
    cmd = link.commander(11)
    t0 = time.monotonic()
    result = cmd.set_mode("LOITER", timeout_s=5.0)
    assert result.ok and result.result == 0 and result.attempts == 2
    sent = plane.commands(mav.MAV_CMD_DO_SET_MODE)
    assert [m.confirmation for m in sent] == [0, 1]
    assert 0.8 <= time.monotonic() - t0      # the retry waited for the ~1 s ACK timeout
    assert link.vehicle(11).mode == "LOITER"


def test_ack_for_another_gcs_is_not_ours(link, planes):
    plane = add_plane(planes, link, sysid=12, drop_acks={mav.MAV_CMD_GUIDED_CHANGE_SPEED: 10})
    link.wait_for_vehicles({12}, 5.0)
    cmd = link.commander(12)
    # the peer answers a different GCS (target 254) while swallowing ours
    threading.Timer(0.2, lambda: plane.conn.mav.command_ack_send(
        mav.MAV_CMD_GUIDED_CHANGE_SPEED, 0, 0, 0, 254, 190)).start()
    result = cmd.set_airspeed(18.0, timeout_s=1.5)
    assert not result.ok and result.result is None
    assert len(plane.commands(mav.MAV_CMD_GUIDED_CHANGE_SPEED)) >= 1
    assert events_of(link, "command_timeout")


@pytest.mark.slow
def test_second_source_of_a_sysid_is_dropped_and_blocks_only_its_engagement(link, planes):
    first = add_plane(planes, link, sysid=20, mode=GUIDED)
    link.wait_for_vehicles({20}, 5.0)
    assert wait_for(lambda: link.vehicle(20).has_position)
    cmd = link.commander(20)
    assert cmd.set_mode("GUIDED", 3.0).ok
    bound = link.vehicle(20).source
    second = add_plane(planes, link, sysid=20, mode=FBWA, lat_deg=ORIGIN[0] + 0.01)   # another address, 1.1 km N
    assert wait_for(lambda: events_of(link, "foreign_source"))
    time.sleep(0.5)
    track = link.vehicle(20)
    assert track.source == bound and track.mode == "GUIDED"            # neither its mode nor its position taken
    assert track.lat_deg == pytest.approx(first.lat_deg, abs=2e-4) and not track.duplicate
    assert track.foreign_packets > 0 and track.rival_claim(time.time())     # engagement would be refused
    assert "another vehicle claims it" in eligibility(track, 10.0, SupervisionLimits(), time.time())
    first.received.clear()
    second.received.clear()
    for _ in range(5):
        cmd.send_course(45.0, 9.8)
        time.sleep(0.25)
    assert cmd.release(timeout_s=2.0).ok                               # the hand-back goes through
    assert first.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING) and first.commands(mav.MAV_CMD_DO_SET_MODE)
    assert [m.get_type() for m in second.received if m.get_type() != "HEARTBEAT"] == []   # only the GCS's beacon
    second.stop()
    planes.remove(second)
    assert wait_for(lambda: not link.vehicle(20).rival_claim(time.time()), 5.0)   # gone: engageable again


def test_duplicate_sysid_behind_one_address_seen_in_telemetry(link, planes):
    plane = add_plane(planes, link, sysid=21, boot_ms=500_000)
    link.wait_for_vehicles({21}, 5.0)
    assert wait_for(lambda: link.vehicle(21).has_position)
    # a second aircraft with the same sysid, relayed through the same socket (e.g. one radio, one router):
    # its clock and position interleave with the first one's
    for k in range(6):
        plane.send_position(time_boot_ms=20_000 + 50 * k, lat=round((ORIGIN[0] + 0.02) * 1e7))
        time.sleep(0.06)
    assert wait_for(lambda: link.vehicle(21).duplicate)
    assert "inconsistent telemetry" in link.vehicle(21).duplicate_reason


@pytest.mark.slow
def test_reboot_and_heartbeat_gap_rerequest_streams(link, planes):
    plane = add_plane(planes, link, sysid=22)
    link.wait_for_vehicles({22}, 5.0)
    cmd = link.commander(22)
    cmd.request_streams({"GLOBAL_POSITION_INT": 10, "ATTITUDE": 10})
    assert wait_for(lambda: len(plane.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL)) == 2)
    plane.boot_ms = 1_000                    # reboot: time_boot_ms starts again
    assert wait_for(lambda: len(plane.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL)) == 4)
    assert events_of(link, "vehicle_rebooted") and not link.vehicle(22).duplicate
    plane.heartbeats_on = False              # heartbeat gap > 3 s
    assert wait_for(lambda: link.vehicle(22).lost, 6.0)
    plane.heartbeats_on = True
    assert wait_for(lambda: len(plane.commands(mav.MAV_CMD_SET_MESSAGE_INTERVAL)) == 6, 3.0)
    reasons = [e["reason"] for e in events_of(link, "streams_rerequested")]
    assert reasons == ["reboot", "heartbeat_gap"]
    assert not link.vehicle(22).lost


def test_malformed_and_absurd_telemetry_is_counted_and_dropped(link, planes):
    plane = add_plane(planes, link, sysid=23, course_deg=0.0)
    link.wait_for_vehicles({23}, 5.0)
    assert wait_for(lambda: link.vehicle(23).has_position)
    good = link.vehicle(23)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port = link.local_ports()[0]
    try:
        raw.sendto(b"\x00\x01garbage\xff" * 20, ("127.0.0.1", port))
        packet = bytearray(mavlink.MAVLink_heartbeat_message(1, 3, 0, 15, 4, 3).pack(
            mavlink.MAVLink(None, srcSystem=23, srcComponent=1)))
        packet[-1] ^= 0xFF                   # bad CRC
        raw.sendto(bytes(packet), ("127.0.0.1", port))
        raw.sendto(bytes(packet[:7]), ("127.0.0.1", port))   # truncated
        plane.conn.mav.attitude_send(plane.boot_ms, float("nan"), 0.0, 0.0, 0, 0, 0)
        plane.send_position(lat=95 * 10 ** 7)                   # latitude outside ±90
        plane.send_position(vx=30_000)                          # 300 m/s
        plane.conn.mav.vfr_hud_send(float("inf"), 20.0, 0, 50, 100.0, 0.0)
        plane.conn.mav.wind_send(90.0, 500.0, 0.0)              # 500 m/s wind
        assert wait_for(lambda: link.vehicle(23).bad_packets >= 6)
        assert link.registry.bad_packets >= 7
        assert "WIND" in link.vehicle(23).last_bad_reason           # the reason names the message and field
    finally:
        raw.close()
    time.sleep(0.3)
    track = link.vehicle(23)
    assert -90 <= track.lat_deg <= 90 and track.groundspeed_mps < 25.0
    assert math.isfinite(track.roll_rad) and math.isfinite(track.airspeed_mps)
    assert track.mode == good.mode == "FBWA"       # the corrupt GUIDED heartbeat was not believed
    n = track.messages_rx
    assert wait_for(lambda: link.vehicle(23).messages_rx > n + 10)   # the receiver lives on
    assert link.receiver_errors == 0
    stats = link.stats()
    assert stats["bad_packets"] == link.registry.bad_packets and stats["packets_rx"] > 10


def test_unknown_sysid_counted_never_registered_nor_commandable(tmp_path, planes):
    gcs = FleetLink(["udpin:127.0.0.1:0"], None, allowed_sysids={1})
    gcs.start()
    try:
        for sysid in (30, 31, 32):
            add_plane(planes, gcs, sysid=sysid)
        assert wait_for(lambda: set(gcs.registry.unknown_sysids) == {30, 31, 32})
        assert wait_for(lambda: min(gcs.registry.unknown_sysids.values()) >= 2)
        assert gcs.registry.sysids() == set()                    # no track, however many of them or how long
        assert sorted(e["sysid"] for e in events_of(gcs, "unknown_vehicle")) == [30, 31, 32]   # once each
        assert gcs.stats()["unknown_sysids"].keys() == {30, 31, 32}
        with pytest.raises(CommandRefused, match="not in allowed_sysids"):
            gcs.commander(30)
        with pytest.raises(KeyError, match=r"sysid 1 has sent no vehicle heartbeat.*mission: \[30, 31, 32\]"):
            gcs.vehicle(1)
    finally:
        gcs.close()


def test_unknown_autopilot_is_refused(link, planes):
    add_plane(planes, link, sysid=31, autopilot=mav.MAV_AUTOPILOT_GENERIC)
    link.wait_for_vehicles({31}, 5.0)
    with pytest.raises(CommandRefused, match="only ArduPilot"):
        link.commander(31)


@pytest.mark.slow
def test_px4_modes_and_course(link, planes):
    hold = (4 << 16) | (3 << 24)
    plane = add_plane(planes, link, sysid=32, autopilot=mav.MAV_AUTOPILOT_PX4, custom_mode=hold)
    link.wait_for_vehicles({32}, 5.0)
    assert wait_for(lambda: link.vehicle(32).mode == "AUTO.LOITER")
    cmd = link.commander(32)
    assert cmd.dialect == "px4"
    cmd.send_course(270.0, 5.0)              # Guided Course style: GUIDED_CHANGE_HEADING param1 = 0
    assert wait_for(lambda: plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING))
    assert plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING)[0].param1 == 0
    plane.results[mav.MAV_CMD_DO_SET_MODE] = 0
    assert wait_for(lambda: link.vehicle(32).has_position)
    plane.received.clear()
    result = cmd.set_mode("OFFBOARD", 3.0)
    kinds = [m.get_type() for m in plane.received if m.get_type() != "HEARTBEAT"]
    assert kinds[:4] == ["SET_POSITION_TARGET_GLOBAL_INT"] * 4       # setpoints stream before the request
    sent = plane.commands(mav.MAV_CMD_DO_SET_MODE)[-1]
    assert (sent.param1, sent.param2, sent.param3) == (1, 6, 0)
    assert result.ok and result.confirmed and link.vehicle(32).mode == "OFFBOARD"
    for _ in range(5):
        cmd.send_course(0.0, 5.0)
        time.sleep(0.12)
    targets = plane.of_type("SET_POSITION_TARGET_GLOBAL_INT")
    assert len(targets) >= 4 and targets[-1].target_system == 32 and targets[-1].type_mask == 0xFC0
    assert targets[-1].vx > 15.0 and abs(targets[-1].vy) < 0.5     # velocity along the course (north)


GUIDED_COURSE_MODE = (4 << 16) | (19 << 24)     # PX4 AUTO sub mode 19


@pytest.mark.slow
def test_px4_guided_is_guided_course_where_the_firmware_has_it(link, planes):
    plane = add_plane(planes, link, sysid=33, autopilot=mav.MAV_AUTOPILOT_PX4, custom_mode=(4 << 16) | (3 << 24))
    link.wait_for_vehicles({33}, 5.0)
    assert wait_for(lambda: link.vehicle(33).has_position)
    cmd = link.commander(33)
    result = cmd.set_mode("GUIDED", 3.0)
    assert result.ok and cmd.guided_mode == "AUTO.GUIDED_COURSE" == link.vehicle(33).mode
    sent = plane.commands(mav.MAV_CMD_DO_SET_MODE)
    assert [(c.param2, c.param3) for c in sent] == [(4, 19)]            # no OFFBOARD request, no setpoint stream
    assert not plane.of_type("SET_POSITION_TARGET_GLOBAL_INT")
    cmd.send_course(123.0, 5.0)
    assert wait_for(lambda: plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING))
    change = plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING)[0]
    assert change.param1 == 0 and abs(change.param2 - 123.0) < 1e-3    # course over ground, degrees from north


@pytest.mark.slow
def test_px4_guided_falls_back_to_offboard_where_guided_course_is_refused(link, planes):
    plane = add_plane(planes, link, sysid=34, autopilot=mav.MAV_AUTOPILOT_PX4, custom_mode=(4 << 16) | (3 << 24))
    plane.denied_modes.add(GUIDED_COURSE_MODE)       # a firmware older than v1.18
    link.wait_for_vehicles({34}, 5.0)
    assert wait_for(lambda: link.vehicle(34).has_position)
    cmd = link.commander(34)
    result = cmd.set_mode("GUIDED", 3.0)
    assert result.ok and cmd.guided_mode == "OFFBOARD" == link.vehicle(34).mode
    assert [(c.param2, c.param3) for c in plane.commands(mav.MAV_CMD_DO_SET_MODE)] == [(4, 19), (6, 0)]
    assert plane.of_type("SET_POSITION_TARGET_GLOBAL_INT")               # OFFBOARD primed with setpoints
    assert cmd.release(3.0).ok and link.vehicle(34).mode == "AUTO.LOITER"
    assert cmd.set_mode("GUIDED", 3.0).ok                                # refused once: OFFBOARD straight away
    assert [(c.param2, c.param3) for c in plane.commands(mav.MAV_CMD_DO_SET_MODE)][-1] == (6, 0)
    assert [(c.param2, c.param3) for c in plane.commands(mav.MAV_CMD_DO_SET_MODE)].count((4, 19)) == 1


@pytest.mark.slow
def test_tlog_is_readable_by_pymavlink(tmp_path, planes):
    path = tmp_path / "fleet.tlog"
    gcs = FleetLink(["udpin:127.0.0.1:0"], str(path))
    gcs.start()
    try:
        add_plane(planes, gcs, sysid=40)
        add_plane(planes, gcs, sysid=41)
        gcs.wait_for_vehicles({40, 41}, 5.0)
        time.sleep(1.5)
    finally:
        gcs.close()
    log = mavutil.mavlink_connection(str(path))
    seen, stamps = set(), []
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        seen.add((msg.get_srcSystem(), msg.get_type()))
        stamps.append(msg._timestamp)
    assert {(40, "HEARTBEAT"), (41, "GLOBAL_POSITION_INT"), (255, "HEARTBEAT")} <= seen
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time()) < 60
    tool = shutil.which("mavlogdump.py")
    if tool:
        out = subprocess.run([tool, "--types", "HEARTBEAT", str(path)], capture_output=True, text=True,
                             timeout=60, env={**os.environ, "MAVLINK20": "1"})
        assert out.returncode == 0 and "HEARTBEAT" in out.stdout


def test_tlog_records_stay_in_time_order_when_threads_interleave(tmp_path):
    """A packet stamped at receipt (reader thread) may reach the writer after a later-stamped one (sender thread):
    the record keeps the order of the file, with the later stamp, so the log is monotonic for mavlogdump."""
    from dscvf_gcs.link.tlog import TlogWriter
    path = tmp_path / "order.tlog"
    writer = TlogWriter(str(path))
    enc = mav.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packet = enc.heartbeat_encode(1, 3, 0, 0, 0).pack(enc)
    for wall_s in (100.000200, 100.000100, 100.000300, 99.0):
        writer.write(packet, wall_s)
    writer.close()
    log = mavutil.mavlink_connection(str(path))
    stamps = []
    while (msg := log.recv_match()) is not None:
        stamps.append(round(msg._timestamp, 6))
    assert stamps == [100.0002, 100.0002, 100.0003, 100.0003]


def _read_messages(sock, parser, wanted: set[str], timeout_s: float) -> dict[str, list]:
    """Read a stream socket until a message of every wanted type arrived (or timeout)."""
    got: dict[str, list] = {}
    deadline = time.monotonic() + timeout_s
    sock.settimeout(0.2)
    while time.monotonic() < deadline and not wanted <= set(got):
        try:
            data = sock.recv(4096)
        except socket.timeout:
            continue
        for msg in parser.parse_buffer(data) or []:
            got.setdefault(msg.get_type(), []).append(msg)
    return got


@pytest.mark.slow
def test_tcp_client_reconnects_and_rerequests_streams():
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(5)
    enc = mavlink.MAVLink(None, srcSystem=50, srcComponent=1)
    gcs = FleetLink([f"tcp:127.0.0.1:{server.getsockname()[1]}"], None)
    gcs.start()
    try:
        peer, _ = server.accept()
        peer.sendall(mavlink.MAVLink_heartbeat_message(1, 3, 0, 12, 4, 3).pack(enc))
        assert gcs.wait_for_vehicles({50}, 3.0) == {50}
        gcs.commander(50).request_streams({"ATTITUDE": 10})
        request = _read_messages(peer, mav.new_parser(), {"COMMAND_LONG"}, 3.0).get("COMMAND_LONG")
        assert request and request[0].command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and request[0].target_system == 50
        peer.sendall(mavlink.MAVLink_command_ack_message(511, 0, 0, 0, 255, 190).pack(enc))
        time.sleep(0.3)
        peer.close()                          # the vehicle side drops the link ...
        peer, _ = server.accept()             # ... and the GCS connects again by itself
        got = _read_messages(peer, mav.new_parser(), {"HEARTBEAT", "COMMAND_LONG"}, 3.0)
        beats, again = got.get("HEARTBEAT"), got.get("COMMAND_LONG")
        assert beats and beats[0].get_srcSystem() == 255
        assert gcs.connections[0].connects == 2
        assert again and again[0].command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and again[0].param2 == 100_000
        assert wait_for(lambda: events_of(gcs, "streams_rerequested"), 2.0)
        assert [e["reason"] for e in events_of(gcs, "streams_rerequested")] == ["tcp_reconnect"]
        peer.close()
    finally:
        gcs.close()
        server.close()


def test_ack_result_truthiness():
    assert AckResult(176, 0, 1, ok=True) and not AckResult(176, 2, 1)
    assert AckResult(176, 3).result_name == "UNSUPPORTED" and AckResult(176, None).result_name == "NO_ACK"
    assert COURSE_KEEPALIVE_S <= 1.0


def test_wait_for_positions_returns_on_a_newer_position_only(link, planes):
    add_plane(planes, link, sysid=1)
    assert wait_for(lambda: 1 in link.registry.sysids() and link.vehicle(1).has_position)
    used = link.vehicle(1).last_position_wall_s
    assert link.wait_for_positions({1: used}, 2.0)                 # the plane streams at 20 Hz
    assert link.vehicle(1).last_position_wall_s > used
    assert not link.wait_for_positions({1: time.time() + 60.0}, 0.2)   # nothing newer than a future stamp
    assert not link.wait_for_positions({1: used, 7: 0.0}, 0.2)         # sysid 7 has never been heard
    assert link.wait_for_positions({}, 0.0)                            # nothing to wait for


# --------------------------------------------------------------------------------------------- receive time
linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="kernel receive stamps (SO_TIMESTAMPNS) are used on Linux only")


@linux_only
def test_udp_datagrams_carry_their_arrival_time_not_the_read_time():
    """A reader that runs late (the control loop held the GIL) must not make old packets look fresh: each datagram
    is stamped by the kernel on arrival, and one wake-up drains the queue (UDP_DRAIN_MAX at a time)."""
    from dscvf_gcs.link.connection import UDP_DRAIN_MAX, Connection
    conn = Connection("udpin:127.0.0.1:0")
    conn.open()
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{conn.local_port()}", source_system=5,
                                        dialect="ardupilotmega")
    try:
        assert conn.kernel_stamps
        sent_s = []
        for k in range(UDP_DRAIN_MAX + 36):
            sent_s.append(time.time())
            sender.mav.system_time_send(k, k)
            time.sleep(0.002)
        time.sleep(0.3)                                     # the reader is late
        read_s = time.time()
        batches = []
        while sum(len(b) for b in batches) < len(sent_s) and time.time() - read_s < 5.0:
            batches.append(conn.receive(0.2))
        got = [item for batch in batches for item in batch]
        assert len(batches[0]) == UDP_DRAIN_MAX             # one select, then the queue: not one packet a call
        assert [msg.time_boot_ms for _, msg, _ in got] == list(range(len(sent_s)))
        for (_, msg, wall_s), t_sent in zip(got, sent_s):
            # loopback delivery takes microseconds; a read-time stamp would be >= 0.3 s late
            assert t_sent - 0.001 <= wall_s <= t_sent + 0.05, (msg.time_boot_ms, wall_s - t_sent)
    finally:
        sender.close()
        conn.close()


@linux_only
def test_tcp_reads_carry_the_arrival_of_their_newest_segment():
    from dscvf_gcs.link.connection import Connection
    conn = Connection("tcpin:127.0.0.1:0")
    conn.open()
    sender = None
    try:
        sender = mavutil.mavlink_connection(f"tcp:127.0.0.1:{conn.local_port()}", source_system=5,
                                            dialect="ardupilotmega")
        deadline = time.time() + 5.0
        while not conn.peers() and time.time() < deadline:
            conn.receive(0.1)                               # accepts the client
        assert conn.peers()
        sent_s = time.time()
        sender.mav.system_time_send(1, 7)
        time.sleep(0.3)                                     # the reader is late
        got = []
        while not got and time.time() < deadline:
            got = conn.receive(0.2)
        assert [msg.time_boot_ms for _, msg, _ in got] == [7]
        assert sent_s - 0.001 <= got[0][2] <= sent_s + 0.05, got[0][2] - sent_s
    finally:
        if sender is not None:
            sender.close()
        conn.close()


@linux_only
def test_positions_keep_their_arrival_time_while_the_registry_is_busy(tmp_path, planes):
    """The receiver thread blocked for 0.4 s (here: the registry's lock held) drains the backlog afterwards with
    the packets' arrival times: the tlog (and the registry, the same stamp) shows them spread over the hold at the
    plane's 20 Hz, where read-time stamps would all fall after it."""
    path = tmp_path / "fleet.tlog"
    gcs = FleetLink(["udpin:127.0.0.1:0"], str(path), heartbeat_period_s=10.0)   # no GCS packet in the hold
    gcs.start()
    try:
        add_plane(planes, gcs, sysid=9)
        assert wait_for(lambda: 9 in gcs.registry.sysids() and gcs.vehicle(9).has_position)
        time.sleep(0.3)
        with gcs.registry._lock:
            hold_s = time.time()
            time.sleep(0.4)
            release_s = time.time()
        assert wait_for(lambda: gcs.vehicle(9).last_position_wall_s > release_s)
        time.sleep(0.2)
    finally:
        gcs.close()
    log = mavutil.mavlink_connection(str(path))
    stamps = []
    while (msg := log.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        stamps.append(msg._timestamp)
    in_hold = [s for s in stamps if hold_s + 0.02 < s < release_s - 0.02]
    assert len(in_hold) >= 5                               # 0.36 s at 20 Hz: 7; read-time stamps: 0
    gaps = [b - a for a, b in zip(in_hold, in_hold[1:])]
    assert max(gaps) < 0.2                                 # spread at the stream's period, not bunched
