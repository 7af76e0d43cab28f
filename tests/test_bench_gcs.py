"""sim.bench.gcs reads latencies from a standard tlog (8-byte big-endian µs timestamp + raw packet)."""
import os
import struct

os.environ.setdefault("MAVLINK20", "1")
from sim.bench.gcs import fleet_mission, setpoint_latencies_s  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402


def _packet(msg, sysid):
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1 if sysid != 255 else 190)
    return msg.pack(mav)


def test_latency_is_send_time_minus_latest_position_of_the_target(tmp_path):
    pos = mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 65535)
    heading = mavlink.MAVLink_command_int_message(1, 1, 0, 43002, 0, 0, 0, 90, 9.8, 0, 0, 0, 0)
    other = mavlink.MAVLink_command_int_message(2, 1, 0, 43002, 0, 0, 0, 90, 9.8, 0, 0, 0, 0)   # no telemetry from 2
    frames = [(1.000, _packet(pos, 1)), (1.020, _packet(pos, 1)), (1.050, _packet(heading, 255)),
              (1.060, _packet(other, 255)), (1.200, _packet(heading, 255))]
    tlog = tmp_path / "fleet.tlog"
    tlog.write_bytes(b"".join(struct.pack(">Q", int(t * 1e6)) + raw for t, raw in frames))
    lat = setpoint_latencies_s(tlog)
    assert lat.size == 2                                   # the command to sysid 2 has no telemetry to age from
    assert abs(lat[0] - 0.030) < 1e-5 and abs(lat[1] - 0.180) < 1e-5


def test_generated_mission_validates(tmp_path):
    from dscvf_gcs.mission import load_mission, resolve_mission
    plan = resolve_mission(load_mission(fleet_mission(16, 600.0, tmp_path / "m.yaml")))
    assert len(plan.sysids) == 16 and not plan.obstacle_radius_m.size


def test_position_intervals_are_per_aircraft(tmp_path):
    from sim.bench.gcs import position_intervals_s
    pos = mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 65535)
    frames = [(1.000, _packet(pos, 1)), (1.030, _packet(pos, 2)), (1.100, _packet(pos, 1)),
              (1.250, _packet(pos, 2)), (1.300, _packet(pos, 1))]
    tlog = tmp_path / "fleet.tlog"
    tlog.write_bytes(b"".join(struct.pack(">Q", int(t * 1e6)) + raw for t, raw in frames))
    gaps = sorted(position_intervals_s(tlog))
    assert len(gaps) == 3                   # sysid 1: 0.1, 0.2; sysid 2: 0.22 (never across aircraft)
    assert abs(gaps[0] - 0.100) < 1e-5 and abs(gaps[1] - 0.200) < 1e-5 and abs(gaps[2] - 0.220) < 1e-5
