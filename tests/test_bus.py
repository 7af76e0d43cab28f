"""The fleet's state bus (link/bus.py): the version-2 encoding, and two sessions in two processes over real Zenoh on
loopback (peer mode, explicit endpoints, no multicast scouting)."""
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dscvf_gcs.link import bus
from dscvf_gcs.link.bus import STATE_SIZE, AircraftState, BadState, decode, encode

zenoh = pytest.importorskip("zenoh")

ROOT = Path(__file__).resolve().parents[1]


def _state(**kw) -> AircraftState:
    base = dict(sysid=7, shard=1, seq=3, vehicle_time_s=123.25, stale_age_s=0.04, east_m=-1520.5, north_m=880.25,
                course_rad=2.5, ground_speed_mps=21.5, airspeed_mps=20.0, turn_rate_rps=-0.12, engaged=True, w=17.125,
                gamma=1.5, roll_limit_deg=35.0, wind_east_mps=3.0, wind_north_mps=-1.0, course_setpoint_rad=2.6,
                airspeed_setpoint_mps=21.0, failsafe_after_s=5.0, failsafe_rtl=True, home_east_m=0.0,
                home_north_m=50.0, loiter_radius_m=80.0, mode="GUIDED", sent_wall_s=1.7e9, avoiding=True,
                w_star=1.5707963267948966)
    base.update(kw)
    return AircraftState(**base)


def test_round_trip_keeps_every_field():
    s = _state()
    data = encode(s)
    assert len(data) == STATE_SIZE
    back = decode(data, key_sysid=7)
    for name in ("sysid", "shard", "seq", "vehicle_time_s", "east_m", "north_m", "w", "engaged", "failsafe_rtl",
                 "mode", "sent_wall_s", "avoiding", "stale", "w_star"):
        assert getattr(back, name) == getattr(s, name), name
    for name in ("stale_age_s", "course_rad", "ground_speed_mps", "airspeed_mps", "turn_rate_rps", "gamma",
                 "roll_limit_deg", "course_setpoint_rad", "home_north_m", "loiter_radius_m"):   # float32 fields
        assert getattr(back, name) == pytest.approx(getattr(s, name), rel=1e-6), name


def test_unknown_optionals_stay_unknown_and_w_needs_engaged():
    back = decode(encode(_state(engaged=False, w=5.0, course_setpoint_rad=math.nan, airspeed_setpoint_mps=math.nan,
                                home_east_m=math.nan, gamma=math.nan)))
    assert not back.engaged and math.isnan(back.w)          # a w that is not its shard's commanded w is not read
    assert math.isnan(back.w_star)
    assert decode(encode(_state(engaged=False, ready=True))).ready      # held by the fleet's engagement barrier
    assert not decode(encode(_state(engaged=True, ready=True))).ready   # engaged is not 'ready to engage'
    assert math.isnan(back.course_setpoint_rad) and math.isnan(back.airspeed_setpoint_mps)
    assert math.isnan(back.home_east_m) and math.isnan(back.home_north_m) and math.isnan(back.gamma)


def _patched(offset: int, fmt: str, value) -> bytes:
    data = bytearray(encode(_state()))
    data[offset:offset + struct.calcsize(fmt)] = struct.pack(fmt, value)
    return bytes(data)


@pytest.mark.parametrize("data, reason", [
    (b"", "0 bytes"),
    (encode(_state())[:-1], "bytes"),
    (encode(_state()) + b"\0", "bytes"),
    (b"XX" + encode(_state())[2:], "magic"),
    (b"DS\x03" + encode(_state())[3:], "version 3"),
    (b"DS\x01", "version 1"),
    (_patched(6, "<H", 0), "sysid 0"),
    (_patched(6, "<H", 300), "sysid 300"),
    (_patched(6, "<H", 8), "key of sysid 7"),
    (_patched(32, "<d", math.nan), "east_m"),
    (_patched(40, "<d", 5.0e7), "north_m"),
    (_patched(20, "<f", -1.0), "stale_age_s"),
    (_patched(20, "<f", 1.0e5), "stale_age_s"),
    (_patched(52, "<f", 1.0e4), "ground_speed_mps"),
    (_patched(64, "<d", math.inf), "w"),
    (_patched(76, "<f", math.inf), "roll_limit_deg"),
    (_patched(112, "<12s", b"GUI\x07DED"), "mode"),
    (_patched(124, "<d", math.nan), "w_star"),              # an engaged aircraft's slot
])
def test_malformed_or_absurd_is_refused(data, reason):
    with pytest.raises(BadState, match=reason):
        decode(data, key_sysid=7)


def test_keys_are_one_chunk_per_mission():
    assert bus.state_key("loiter", 3) == "dscvf/loiter/uav/3/state"
    assert bus.state_key("a/b*c $x", 3) == "dscvf/a_b_c__x/uav/3/state"
    assert bus.shard_key("loiter", 1) == "dscvf/loiter/shard/1"


def test_bad_endpoint_names_the_flag_and_the_fix():
    with pytest.raises(ValueError, match=r"--zenoh '127.0.0.1:7447' is not a Zenoh endpoint. Fix: give e.g. tcp/"):
        bus.check_endpoint("127.0.0.1:7447")


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(predicate, timeout_wall_s: float) -> bool:
    deadline = time.monotonic() + timeout_wall_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


@pytest.mark.slow
def test_two_processes_exchange_states_drop_malformed_and_see_a_killed_peer_go():
    """A peer process (tests/bus_peer.py) publishes sysid 5 as shard 1 and a malformed message now and then; this
    process, shard 0, connects to it, receives the states in order, drops the bad ones with a rate-limited event,
    and sees shard 1's liveliness token vanish when the peer is SIGKILLed (no goodbye: the transport's end)."""
    endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    peer = subprocess.Popen([sys.executable, str(ROOT / "tests" / "bus_peer.py"), endpoint, "1", "5"], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    events, changes = [], []
    try:
        assert peer.stdout.readline().strip() == "ready", peer.stderr.read()
        with bus.StateBus("bus test", 0, connect=[endpoint], on_event=lambda k, **f: events.append((k, f)),
                          on_shard=lambda k, alive: changes.append((k, alive))) as local:
            local.subscribe([5])
            assert _wait(lambda: 1 in local.alive_shards, 20.0), "shard 1's token never seen"
            assert _wait(lambda: (local.latest(5) is not None and local.latest(5).count >= 30
                                  and local.counters.rejected >= 2), 20.0), local.counters_dict()
            got = local.latest(5).state
            assert got.sysid == 5 and got.shard == 1 and got.engaged and got.mode == "GUIDED"
            assert got.w == pytest.approx(0.01 * got.seq)       # the peer's w = 0.01 × its sequence number
            assert local.counters.out_of_order == 0
            rejected = [f for k, f in events if k == "bus_rejected"]
            assert rejected and all(f["key"] == "dscvf/bus_test/uav/5/state" for f in rejected)
            assert {r["reason"].split(" ")[0] for r in rejected} <= {"8", "east_m"}
            assert len(rejected) < local.counters.rejected       # the pair sent back to back: one event (rate limit)
            os.killpg(peer.pid, signal.SIGKILL)
            peer.wait(timeout=10)
            assert _wait(lambda: 1 not in local.alive_shards, 30.0), "the killed shard's token did not vanish"
            assert (1, False) in changes and local.lost_wall_s(1) is not None
            assert any(k == "shard_lost" and f["shard"] == 1 for k, f in events)
    finally:
        if peer.poll() is None:
            os.killpg(peer.pid, signal.SIGKILL)
            peer.wait(timeout=10)
