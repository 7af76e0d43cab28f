"""Hostile input on the GCS's own links (AUTOPILOT_MAVLINK.md, Identity and hostile links): real loopback sockets, the
link layer against a scripted honest aircraft (fakes.FakePlane) and an attacker speaking pymavlink from another
address. The claims: a vehicle is bound to the source it was first heard on; nothing claiming its sysid from
elsewhere - a heartbeat in another mode, a position 200 m off, an absurd clock, a signed packet replayed - changes its
track, its mode or whether it may be commanded; time stamps cannot run its clock faster than any clock runs; floods
of unknown sysids register nothing and write a bounded number of events."""
import math
import socket
import time

import pytest

from dscvf_gcs.link import FleetLink, mav
from dscvf_gcs.link.registry import FOREIGN_EVENT_PERIOD_S, MAX_CLOCK_RATE
from dscvf_gcs.station.timing import ClockRate, heartbeat_period_s
from dscvf_gcs.supervisor import SupervisionLimits, eligibility
from fakes import FBWA, GUIDED, ORIGIN, FakePlane, wait_for
from pymavlink import mavutil

mavlink = mav.mavlink
pytestmark = pytest.mark.timeout(60)
MANUAL = 0


@pytest.fixture
def link(tmp_path):
    gcs = FleetLink(["udpin:127.0.0.1:0"], str(tmp_path / "fleet.tlog"), allowed_sysids={1, 2})
    gcs.start()
    yield gcs
    gcs.close()


@pytest.fixture
def plane(link):
    honest = FakePlane(link.local_ports()[0], sysid=1, mode=GUIDED).start()
    assert link.wait_for_vehicles({1}, 5.0) == {1}
    assert wait_for(lambda: link.vehicle(1).has_position)
    yield honest
    honest.stop()


def attacker(link, sysid=1):
    """pymavlink from a new UDP port on the same host: another address than the aircraft's."""
    return mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_ports()[0]}", source_system=sysid,
                                      source_component=1, dialect="ardupilotmega")


def foreign_events(link):
    return [e for e in list(link.events) if e["event"] == "foreign_source"]


def test_a_spoofed_heartbeat_changes_neither_the_mode_nor_who_may_command(link, plane):
    spoof = attacker(link)
    for _ in range(20):                                        # "the pilot took it" (MANUAL) and another autopilot
        spoof.mav.heartbeat_send(1, mav.MAV_AUTOPILOT_PX4, 1 | 128, MANUAL, 4)
        time.sleep(0.02)
    assert wait_for(lambda: link.vehicle(1).foreign_packets >= 20)
    track = link.vehicle(1)
    assert track.mode == "GUIDED" and track.autopilot == "ardupilot" and not track.duplicate
    assert track.source[1][1] != spoof.port.getsockname()[1]
    assert len(foreign_events(link)) == 1                      # one event for one new source, not one per packet
    assert link.commander(1).set_mode("LOITER", 3.0).ok        # commands and the hand-back still go through
    assert wait_for(lambda: plane.custom_mode == 12)
    # while the rival claim is fresh the sysid is not engaged (two aircraft with one sysid are refused up front)
    assert "another vehicle claims it" in eligibility(link.vehicle(1), 10.0, SupervisionLimits(), time.time())
    spoof.close()


def test_a_spoofed_position_from_elsewhere_never_moves_the_track(link, plane):
    spoof = attacker(link)
    far_lat = round((plane.lat_deg + 200.0 / 111_000.0) * 1e7)     # 200 m north
    for _ in range(50):
        spoof.mav.global_position_int_send(plane.boot_ms + 10, far_lat, round(plane.lon_deg * 1e7), 0, 100_000,
                                           2000, 0, 0, 0)
        time.sleep(0.01)
    assert wait_for(lambda: link.vehicle(1).foreign_packets >= 50)
    time.sleep(0.2)
    track = link.vehicle(1)
    assert abs(track.lat_deg - plane.lat_deg) * 111_000.0 < 5.0    # where the aircraft is (20 m/s, 50 ms stream)
    assert not [e for e in link.events if e["event"] in ("position_jump", "duplicate_sysid")]
    spoof.close()


def test_absurd_clocks_never_move_the_clock_estimate_beyond_physics(link, plane):
    spoof = attacker(link)
    for _ in range(80):                                        # the probe: time_boot_ms 2^32 - 1 from elsewhere
        spoof.mav.global_position_int_send(2**32 - 1, round(ORIGIN[0] * 1e7), round(ORIGIN[1] * 1e7), 0, 0, 0, 0,
                                           0, 0)
    assert wait_for(lambda: link.vehicle(1).foreign_packets >= 80)
    assert link.vehicle(1).time_boot_ms < 2**31
    # the same stamp from the aircraft's own address (a corrupt sender): a new timeline, counted; the aircraft's next
    # honest stamp goes back: a reboot once, an inconsistency (two clocks) if it repeats
    plane.send_position(time_boot_ms=2**32 - 1)
    assert wait_for(lambda: link.vehicle(1).clock_jumps >= 1)
    assert wait_for(lambda: link.vehicle(1).time_boot_ms < 2**31 and link.vehicle(1).reboots == 1)
    assert [e for e in link.events if e["event"] == "clock_jump"] and not link.vehicle(1).duplicate
    plane.send_position(time_boot_ms=2**32 - 1)
    assert wait_for(lambda: link.vehicle(1).duplicate)                       # back and forth again: not one clock
    clock = ClockRate()
    for k in range(40):                                        # what the loop's estimate does with such stamps
        clock.add(100.0 + 0.05 * k, 10_000 + (2**32 - 1 if k == 39 else 50 * k))
    assert clock.rate <= MAX_CLOCK_RATE
    assert heartbeat_period_s(clock.rate) >= 0.01              # a period the link accepts (it used to raise)
    link.heartbeat_period_s = heartbeat_period_s(1e12)
    spoof.close()


def test_a_flood_registers_nothing_and_writes_a_bounded_number_of_events(link, plane):
    flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav_out = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packets = []
    for sysid in range(100, 200):                              # 100 vehicles nobody flies
        mav_out.srcSystem = sysid
        packets.append(mav_out.heartbeat_encode(1, 3, 129, 15, 4).pack(mav_out))
    mav_out.srcSystem = 1                                      # and a spoofer of sysid 1 jumping around
    for k in range(100):
        packets.append(mavlink.MAVLink_global_position_int_message(
            plane.boot_ms + k, round((ORIGIN[0] + 0.01 * (k % 7)) * 1e7), round(ORIGIN[1] * 1e7), 0, 0, 0, 0, 0,
            0).pack(mav_out))
    target = ("127.0.0.1", link.local_ports()[0])
    sent, t0 = 0, time.monotonic()
    while sent < 5000:                                         # 5,000 datagrams as fast as they go
        flood.sendto(packets[sent % len(packets)], target)
        sent += 1
        if sent % 500 == 0:
            time.sleep(0.01)
    flood_s = time.monotonic() - t0
    assert wait_for(lambda: sum(link.registry.unknown_sysids.values()) >= 1000)
    assert link.registry.sysids() == {1}                       # nothing else registered
    unknown = [e for e in link.events if e["event"] == "unknown_vehicle"]
    assert sorted(e["sysid"] for e in unknown) == list(range(100, 200))   # once per sysid, whatever the count
    assert len(foreign_events(link)) <= 1 + math.ceil(flood_s / FOREIGN_EVENT_PERIOD_S) + 1
    assert not [e for e in link.events if e["event"] in ("position_jump", "duplicate_sysid")]
    track = link.vehicle(1)
    assert track.mode == "GUIDED" and abs(track.lat_deg - plane.lat_deg) * 111_000.0 < 5.0
    flood.close()


def test_the_binding_moves_only_after_the_bound_source_fell_silent(link):
    first = FakePlane(link.local_ports()[0], sysid=2, mode=FBWA).start()
    assert link.wait_for_vehicles({2}, 5.0) == {2}
    bound = link.vehicle(2).source
    first.stop()                                              # the autopilot restarts: a new port on the same host
    time.sleep(0.5)
    second = FakePlane(link.local_ports()[0], sysid=2, mode=GUIDED).start()
    try:
        time.sleep(1.0)
        assert link.vehicle(2).source == bound and link.vehicle(2).mode == "FBWA"   # still bound: not silent long
        assert wait_for(lambda: link.vehicle(2).mode == "GUIDED", 8.0)              # > REBIND_AFTER_S: rebound
        assert link.vehicle(2).source != bound
        assert [e for e in link.events if e["event"] == "vehicle_rebound"]
    finally:
        second.stop()


def test_a_signed_packet_replayed_from_another_address_is_refused(tmp_path):
    import hashlib

    key = hashlib.sha256(b"hostile links").digest()
    gcs = FleetLink(["udpin:127.0.0.1:0"], str(tmp_path / "fleet.tlog"), signing_key=key)
    gcs.start()
    honest = FakePlane(gcs.local_ports()[0], sysid=1, mode=GUIDED)
    honest.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None)
    honest.start()
    try:
        assert gcs.wait_for_vehicles({1}, 5.0) == {1}
        assert wait_for(lambda: gcs.stats()["tlog_packets"] > 20)
        honest.custom_mode = FBWA                              # the pilot takes it: the GCS must see FBWA ...
        assert wait_for(lambda: gcs.vehicle(1).mode == "FBWA")
        gcs._tlog.flush()
        log = mavutil.mavlink_connection(str(tmp_path / "fleet.tlog"), dialect="ardupilotmega")
        old = None
        while (msg := log.recv_match(type="HEARTBEAT")) is not None:
            if msg.get_srcSystem() == 1 and msg.custom_mode == GUIDED:
                old = bytes(msg.get_msgbuf())                  # ... and a signed GUIDED heartbeat from before
                break
        assert old is not None and old[2] & 0x01               # it is signed
        replay = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        before = gcs.stats()["replays_rejected"]
        for _ in range(10):
            replay.sendto(old, ("127.0.0.1", gcs.local_ports()[0]))
            time.sleep(0.02)
        assert wait_for(lambda: gcs.stats()["replays_rejected"] >= before + 10)
        assert gcs.vehicle(1).mode == "FBWA" and gcs.vehicle(1).foreign_packets == 0   # never reached the registry
        replay.close()
    finally:
        honest.stop()
        gcs.close()


def test_another_gcs_heard_over_an_aircraft_link_is_reported_and_blocks_engaging_it_from_guided(link, plane):
    routed = mavlink.MAVLink(None, srcSystem=mav.GCS_SYSID, srcComponent=mav.GCS_COMPID)   # another dscvf-gcs
    other = routed.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, link.heartbeat_token ^ 1, 4)
    ours = routed.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, link.heartbeat_token, 4)
    for _ in range(5):                        # as ArduPilot forwards a GCS heartbeat from its other channel
        plane.conn.write(ours.pack(routed))   # our own heartbeat echoed back: not another GCS
    assert wait_for(lambda: link.registry.ignored_heartbeats >= 5)
    assert not [e for e in link.events if e["event"] == "other_gcs"]
    for _ in range(5):
        plane.conn.write(other.pack(routed))
    assert wait_for(lambda: [e for e in link.events if e["event"] == "other_gcs"])
    seen = [e for e in link.events if e["event"] == "other_gcs"]
    assert len(seen) == 1 and seen[0]["via_aircraft"] == [1]                   # once, not per heartbeat
    track = link.vehicle(1)
    assert track.other_gcs_on_link(time.time()) and track.mode == "GUIDED"
    assert "another ground station" in eligibility(track, 10.0, SupervisionLimits(), time.time())
    plane.custom_mode = 12                                     # in LOITER nobody is flying it: engageable
    assert wait_for(lambda: link.vehicle(1).mode == "LOITER")
    assert "another ground station" not in eligibility(link.vehicle(1), 10.0, SupervisionLimits(), time.time())
    assert link.stats()["other_gcs"][0]["via"] == [1]


def test_an_aircraft_already_guided_is_engaged_only_after_listening_for_another_gcs():
    from dscvf_gcs.link.registry import OTHER_GCS_LISTEN_S, VehicleTrack

    now = 1000.0
    track = VehicleTrack(sysid=1, mode="GUIDED", armed=True, time_boot_ms=5000, alt_rel_m=100.0, airspeed_mps=20.0,
                         lat_deg=ORIGIN[0], first_seen_wall_s=now - 0.5 * OTHER_GCS_LISTEN_S)
    assert "listening" in eligibility(track, 10.0, SupervisionLimits(), now)
    track.first_seen_wall_s = now - 1.5 * OTHER_GCS_LISTEN_S
    assert eligibility(track, 10.0, SupervisionLimits(), now) == ""
    track.mode, track.first_seen_wall_s = "LOITER", now                 # nobody guides it: no need to wait
    assert eligibility(track, 10.0, SupervisionLimits(), now) == ""


def test_an_ack_to_another_ground_station_reports_a_second_commander(link, plane):
    for _ in range(5):      # the aircraft answers a command from QGroundControl-like sysid 254 on its other channel
        plane.conn.mav.command_ack_send(mav.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 0, 0, 254, 190)
    plane.conn.mav.command_ack_send(mav.MAV_CMD_GUIDED_CHANGE_HEADING, 0, 0, 0, mav.GCS_SYSID, mav.GCS_COMPID)
    assert wait_for(lambda: link.stats()["foreign_acks"] == 5)
    reported = [e for e in link.events if e["event"] == "foreign_command"]
    assert len(reported) == 1 and reported[0]["sysid"] == 1 and reported[0]["commander"] == "sysid 254 comp 190"


def test_nobody_heard_names_what_was_heard_and_the_fix(tmp_path):
    from dscvf_gcs.station.unheard import nobody_heard

    gcs = FleetLink(["udpin:127.0.0.1:0"], None, allowed_sysids={1, 2})
    gcs.start()
    try:
        urls = [f"udpin:127.0.0.1:{gcs.local_ports()[0]}"]
        assert "nothing was received" in nobody_heard(gcs, [1, 2], 2.0, urls)
        other = FakePlane(gcs.local_ports()[0], sysid=7).start()      # an aircraft whose sysid is not the mission's
        try:
            assert wait_for(lambda: 7 in gcs.registry.unknown_sysids)
            text = nobody_heard(gcs, [1, 2], 2.0, urls)
            assert "heard sysids [7]" in text and "MAV_SYSID" in text
        finally:
            other.stop()
    finally:
        gcs.close()
