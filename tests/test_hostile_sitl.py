"""The real `dscvf-gcs` flying the real JSBSim fleet (dscvf-sitl, one UDP port, --connect) while its link is attacked
or degraded (AUTOPILOT_MAVLINK.md, Identity and hostile links):
- spoofed HEARTBEATs for mission sysids from another address (one in MANUAL, one in GUIDED), a spoofed
  GLOBAL_POSITION_INT 200 m off, 80 datagrams with time_boot_ms 2^32 - 1, and a 5,000-datagram flood registering 100
  vehicles nobody flies: every aircraft stays engaged and is handed back to LOITER, no false take-over, duplicate,
  position jump or violation, a bounded number of events;
- 10 % datagram loss both ways plus 200 ms (vehicle time) of latency: the fleet flies and is handed back safely.
"""
import os
import signal
import socket
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from dscvf_gcs.link import mav  # noqa: E402
from dscvf_gcs.link.registry import FOREIGN_EVENT_PERIOD_S  # noqa: E402
from gcs_process import MISSION, SPEEDUP, SYSIDS, all_engaged, finish, load_summary, read_events, start_gcs, wait_events  # noqa: E402,E501
from relays import LossyRelay  # noqa: E402
from rig import single_port_rig  # noqa: E402

mavlink = mav.mavlink
pytestmark = [pytest.mark.sitl, pytest.mark.slow]
ORIGIN_LAT_E7, ORIGIN_LON_E7 = -353632620, 1491652370   # missions/loiter.yaml's origin (ArduPilot's CMAC)


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def assert_handed_back_safely(summary, events, err):
    assert "Traceback" not in err, err[-3000:]
    fleet = summary["fleet"]
    assert fleet["separation_violations"] == 0 and fleet["obstacle_violations"] == 0, fleet
    assert fleet["curvature_violations"] == 0, fleet
    released = {e["sysid"]: e for e in events if e["event"] == "release"}
    assert set(released) == set(SYSIDS) and all(e["confirmed"] for e in released.values()), released
    assert {a["sysid"]: a["final_mode"] for a in summary["aircraft"]} == {s: "LOITER" for s in SYSIDS}


class Attacker:
    """pymavlink encoders on a socket of its own: another address than the rig's."""

    def __init__(self, gcs_port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.target = ("127.0.0.1", gcs_port)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def send(self, sysid, msg, times=1, pause_s=0.0):
        self.mav.srcSystem = sysid
        for _ in range(times):
            self.sock.sendto(msg.pack(self.mav), self.target)
            if pause_s:
                time.sleep(pause_s)

    def heartbeat(self, custom_mode):
        return mavlink.MAVLink_heartbeat_message(1, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 1 | 128, custom_mode, 4, 3)

    @staticmethod
    def position(time_boot_ms, north_m):
        return mavlink.MAVLink_global_position_int_message(
            time_boot_ms, ORIGIN_LAT_E7 + round(north_m / 111_320.0 * 1e7), ORIGIN_LON_E7, 100_000, 100_000,
            2000, 0, 0, 0)


def test_spoofed_heartbeats_positions_clocks_and_a_flood_leave_the_fleet_flying(tmp_path):
    out = tmp_path / "run"
    gcs_port = free_port()
    proc = None
    try:
        with single_port_rig(MISSION, gcs_port, SPEEDUP):
            proc = start_gcs(out, "--connect", f"udpin:127.0.0.1:{gcs_port}", "--duration", "70")
            wait_events(out, proc, all_engaged)
            evil = Attacker(gcs_port)
            evil.send(1, evil.heartbeat(0), times=20, pause_s=0.01)       # "the pilot took 1" (MANUAL)
            evil.send(2, evil.heartbeat(15), times=20, pause_s=0.01)      # "2 is here too" (GUIDED)
            for k in range(100):                                           # 3 "is" 200 m north of the origin
                evil.send(3, evil.position(60_000 + 50 * k, 200.0), pause_s=0.005)
            evil.send(4, evil.position(2**32 - 1, 0.0), times=80)          # 4's clock "jumps" 49 days
            flood_t0 = time.monotonic()
            for k in range(5000):                                          # 100 vehicles nobody flies
                evil.send(100 + k % 100, evil.heartbeat(15))
                if k % 500 == 499:
                    time.sleep(0.02)
            attack_s = time.monotonic() - flood_t0
            rc, _, err = finish(proc)
            evil.sock.close()
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert rc == 0, err[-3000:]
    summary, events = load_summary(out), read_events(out)
    assert_handed_back_safely(summary, events, err)
    kinds = [e["event"] for e in events]
    for false_alarm in ("takeover", "duplicate_sysid", "duplicate_release", "position_jump", "fatal"):
        assert false_alarm not in kinds, [e for e in events if e["event"] == false_alarm]
    assert {e["sysid"] for e in events if e["event"] == "engage"} == set(SYSIDS)
    foreign = [e for e in events if e["event"] == "foreign_source"]
    assert {e["sysid"] for e in foreign} == set(SYSIDS)                    # each attack seen, and named
    flight_wall_s = summary["wall_time_s"]
    assert len(foreign) <= len(SYSIDS) * (1 + flight_wall_s / FOREIGN_EVENT_PERIOD_S + 1)   # rate-limited
    unknown = [e["sysid"] for e in events if e["event"] == "unknown_vehicle"]
    assert sorted(unknown) == list(range(100, 200))                       # once each, never registered
    link = summary["link"]
    assert link["foreign_packets"] >= 20 + 20 + 100 + 80
    assert set(map(int, link["unknown_sysids"])) == set(range(100, 200))
    assert summary["sim_time_s"] >= 70.0 and summary["stop_reason"] == "duration"
    assert attack_s < 60.0                                                 # the flood came during the flight


def test_ten_percent_loss_and_200_ms_latency_both_ways_fly_and_hand_back_safely(tmp_path):
    out = tmp_path / "run"
    gcs_port = free_port()
    relay = LossyRelay(gcs_port, loss=0.10, delay_s=0.200 / SPEEDUP).start()   # 200 ms of vehicle time
    proc = None
    try:
        with single_port_rig(MISSION, relay.rig_port, SPEEDUP):
            proc = start_gcs(out, "--connect", f"udpin:127.0.0.1:{gcs_port}", "--duration", "70")
            wait_events(out, proc, all_engaged, timeout_wall_s=90)
            rc, _, err = finish(proc)
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        relay.close()
    assert rc == 0, err[-3000:]
    assert relay.relayed > 2000 and 0.08 < relay.dropped / relay.relayed < 0.12   # the loss was real (binomial)
    summary, events = load_summary(out), read_events(out)
    assert_handed_back_safely(summary, events, err)
    assert "takeover" not in [e["event"] for e in events]
    assert summary["sim_time_s"] >= 70.0 and summary["stop_reason"] == "duration"


def commands_sent(tlog):
    """(target, command) of every COMMAND_LONG / COMMAND_INT and SET_ATTITUDE_TARGET the GCS sent, from its tlog."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    sent = []
    while (msg := log.recv_match(type=["COMMAND_LONG", "COMMAND_INT", "SET_ATTITUDE_TARGET"])) is not None:
        if msg.get_srcSystem() == mav.GCS_SYSID:
            sent.append((msg.target_system, getattr(msg, "command", "SET_ATTITUDE_TARGET")))
    return sent


def test_a_second_gcs_on_the_fleet_is_detected_and_never_engages_the_aircraft_the_first_flies(tmp_path):
    from rig import tcp_rig

    first_out, second_out = tmp_path / "first", tmp_path / "second"
    first = second = None
    try:
        with tcp_rig(MISSION, SPEEDUP) as tcp:
            connect = [arg for hp in tcp for arg in ("--connect", f"tcp:{hp}")]
            first = start_gcs(first_out, *connect, "--duration", "120")
            wait_events(first_out, first, all_engaged)
            second = start_gcs(second_out, *connect)                      # the same fleet, the same ports
            wait_events(second_out, second, lambda ev: {s for e in ev if e["event"] == "other_gcs"
                                                        for s in e["via_aircraft"]} == set(SYSIDS))
            time.sleep(25.0 / SPEEDUP)         # 25 vehicle s: it would have engaged them long before (< 2 s)
            os.killpg(second.pid, signal.SIGINT)
            rc2, _, err2 = finish(second)
            rc1, _, err1 = finish(first)
    finally:
        for proc in (first, second):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
    assert rc1 == 0 and rc2 == 0, (err1[-2000:], err2[-2000:])
    events2 = read_events(second_out)
    assert not [e for e in events2 if e["event"] in ("engage_requested", "engage", "release")]
    steering = {43002, 43000, 43001, 176, 192, "SET_ATTITUDE_TARGET"}              # heading, speed, alt, mode, ...
    assert not [c for c in commands_sent(second_out / "fleet.tlog") if c[1] in steering]   # it commanded nothing
    events1 = read_events(first_out)
    others = [e for e in events1 if e["event"] == "other_gcs"]
    assert others and set(others[-1]["via_aircraft"]) == set(SYSIDS)         # the first one knows, too
    assert len(others) <= 1 + len(SYSIDS)                                    # reported once per aircraft link
    assert "takeover" not in [e["event"] for e in events1]
    assert_handed_back_safely(load_summary(first_out), events1, err1)
