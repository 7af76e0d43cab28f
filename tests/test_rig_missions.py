"""The rig's mission, fence and rally protocol and its MAVFTP refusal, seen by a pymavlink GCS over TCP on loopback
(sim/rig/mission_protocol.py; the answers are ArduPilot's MissionItemProtocol's)."""
from __future__ import annotations

import os
import shutil
import signal
import struct
import subprocess
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from tests.rig import count_rig  # noqa: E402
from pymavlink import mavutil  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(180)]

MISSION, FENCE, RALLY = 0, 1, 2
ACCEPTED, ERROR, INVALID_SEQUENCE = 0, 1, 13
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
NAV_WAYPOINT, FENCE_POLYGON_INCLUSION, RALLY_POINT = 16, 5001, 5100
WALL_TIMEOUT_S = 10.0


@pytest.fixture(scope="module")
def gcs():
    with count_rig(1, speedup=2.0) as (_, ready):
        conn = mavutil.mavlink_connection(f"tcp:{ready['tcp'][0]}", source_system=255, source_component=190,
                                          autoreconnect=False)
        conn.wait_heartbeat(timeout=WALL_TIMEOUT_S)
        yield conn
        conn.close()


def _recv(conn, kinds):
    msg = conn.recv_match(type=kinds, blocking=True, timeout=WALL_TIMEOUT_S)
    assert msg is not None, f"no {kinds} within {WALL_TIMEOUT_S} s"
    return msg


def _items(kind: int, count: int):
    """count items of a list: waypoints 100 m apart (MISSION; item 0 the home slot), a fence polygon, rally points."""
    command = {MISSION: NAV_WAYPOINT, FENCE: FENCE_POLYGON_INCLUSION, RALLY: RALLY_POINT}[kind]
    out = []
    for seq in range(count):
        param1 = float(count) if kind == FENCE else 0.0        # a polygon vertex carries the vertex count
        out.append(dict(seq=seq, frame=FRAME_GLOBAL_RELATIVE_ALT_INT, command=command, current=0, autocontinue=1,
                        param1=param1, param2=0.0, param3=0.0, param4=0.0,
                        x=-353600000 + 9000 * seq, y=1491600000 + 11000 * seq, z=100.0 + seq, mission_type=kind))
    return out


def _send_item(conn, item):
    conn.mav.mission_item_int_send(1, 1, item["seq"], item["frame"], item["command"], item["current"],
                                   item["autocontinue"], item["param1"], item["param2"], item["param3"],
                                   item["param4"], item["x"], item["y"], item["z"], item["mission_type"])


def _upload(conn, items, kind: int) -> int:
    """The upload as a GCS does it, answering each MISSION_REQUEST_INT; returns the final MISSION_ACK's type."""
    conn.mav.mission_count_send(1, 1, len(items), kind)
    while True:
        msg = _recv(conn, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"])
        if msg.get_type() == "MISSION_ACK":
            assert msg.mission_type == kind
            return msg.type
        assert msg.get_type() == "MISSION_REQUEST_INT" and msg.mission_type == kind
        _send_item(conn, items[msg.seq])


def _download(conn, kind: int) -> list:
    conn.mav.mission_request_list_send(1, 1, kind)
    count = _recv(conn, "MISSION_COUNT")
    assert count.mission_type == kind
    out = []
    for seq in range(count.count):
        conn.mav.mission_request_int_send(1, 1, seq, kind)
        item = _recv(conn, "MISSION_ITEM_INT")
        assert item.seq == seq and item.mission_type == kind
        out.append(item)
    conn.mav.mission_ack_send(1, 1, ACCEPTED, kind)
    return out


def _same(sent, got) -> bool:
    return all(getattr(got, k) == pytest.approx(v) for k, v in sent.items() if k != "mission_type")


def test_three_waypoints_go_up_and_come_back_equal_with_home_at_seq_0(gcs):
    pos = _recv(gcs, "GLOBAL_POSITION_INT")
    items = _items(MISSION, 4)                  # seq 0: the home slot, then 3 waypoints
    assert _upload(gcs, items, MISSION) == ACCEPTED
    got = _download(gcs, MISSION)
    assert len(got) == 4
    assert all(_same(sent, back) for sent, back in zip(items[1:], got[1:]))
    assert got[0].command == NAV_WAYPOINT and got[0].frame == 0     # home, absolute, where the aircraft started
    assert abs(got[0].x - pos.lat) < 2e5 and abs(got[0].y - pos.lon) < 2e5    # within ~2 km of the aircraft


def test_fence_and_rally_lists_are_empty_then_hold_what_was_uploaded(gcs):
    assert _download(gcs, FENCE) == [] and _download(gcs, RALLY) == []
    fence, rally = _items(FENCE, 4), _items(RALLY, 2)
    assert _upload(gcs, fence, FENCE) == ACCEPTED
    assert _upload(gcs, rally, RALLY) == ACCEPTED
    got_fence, got_rally = _download(gcs, FENCE), _download(gcs, RALLY)
    assert len(got_fence) == 4 and all(_same(s, g) for s, g in zip(fence, got_fence))
    assert len(got_rally) == 2 and all(_same(s, g) for s, g in zip(rally, got_rally))
    gcs.mav.mission_clear_all_send(1, 1, FENCE)
    ack = _recv(gcs, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (ACCEPTED, FENCE)
    assert _download(gcs, FENCE) == [] and len(_download(gcs, RALLY)) == 2


def test_an_out_of_sequence_item_is_refused_and_the_upload_goes_on(gcs):
    items = _items(MISSION, 3)
    gcs.mav.mission_count_send(1, 1, 3, MISSION)
    assert _recv(gcs, "MISSION_REQUEST_INT").seq == 0
    _send_item(gcs, items[0])
    assert _recv(gcs, "MISSION_REQUEST_INT").seq == 1
    _send_item(gcs, items[2])                                  # seq 2 when 1 was asked for
    ack = _recv(gcs, ["MISSION_ACK", "MISSION_REQUEST_INT"])
    assert ack.get_type() == "MISSION_ACK" and ack.type == INVALID_SEQUENCE
    _send_item(gcs, items[1])
    assert _recv(gcs, "MISSION_REQUEST_INT").seq == 2
    _send_item(gcs, items[2])
    assert _recv(gcs, "MISSION_ACK").type == ACCEPTED
    assert len(_download(gcs, MISSION)) == 3


def test_an_item_without_an_upload_is_an_error(gcs):
    _send_item(gcs, _items(RALLY, 1)[0])
    ack = _recv(gcs, "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (ERROR, RALLY)


def test_mavftp_is_refused_at_once_and_not_advertised(gcs):
    gcs.mav.command_long_send(1, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)       # REQUEST_AUTOPILOT_CAPABILITIES
    version = _recv(gcs, "AUTOPILOT_VERSION")
    assert not version.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    assert version.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    name = b"@PARAM/param.pck"
    request = struct.pack("<HBBBBBBI", 7, 0, 4, len(name), 0, 0, 0, 0) + name      # seq 7, OpenFileRO
    gcs.mav.file_transfer_protocol_send(0, 1, 1, list(request.ljust(251, b"\0")))
    reply = _recv(gcs, "FILE_TRANSFER_PROTOCOL")
    seq, _, opcode, size, req_opcode = struct.unpack("<HBBBB", bytes(reply.payload[:6]))
    assert (seq, opcode, size, req_opcode) == (8, 129, 1, 4)     # NAK to OpenFileRO, the next seq
    assert reply.payload[12] == 7                                # UnknownCommand
    assert (reply.target_system, reply.target_component) == (255, 190)


@pytest.mark.skipif(shutil.which("mavproxy.py") is None, reason="MAVProxy is not installed")
def test_mavproxy_lists_waypoints_fence_and_rally_without_timeouts(tmp_path):
    """MAVProxy's `wp list`, `fence list`, `rally list` are answered (no 'timeout' retries), its parameters come by
    the parameter protocol after the FTP refusal."""
    with count_rig(1, speedup=2.0) as (_, ready):
        proxy = subprocess.Popen(["mavproxy.py", f"--master=tcp:{ready['tcp'][0]}", f"--state-basedir={tmp_path}"],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True, cwd=tmp_path, start_new_session=True)
        try:
            param_file = tmp_path / "mav.parm"
            deadline = time.monotonic() + 60
            while not param_file.exists() and time.monotonic() < deadline:
                time.sleep(0.5)
            for command in ("wp list", "fence list", "rally list"):
                proxy.stdin.write(command + "\n")
                proxy.stdin.flush()
                time.sleep(3.0)
            proxy.stdin.write("exit\n")
            proxy.stdin.flush()
            text, _ = proxy.communicate(timeout=30)
        finally:
            if proxy.poll() is None:
                os.killpg(proxy.pid, signal.SIGKILL)
                proxy.wait()
    assert param_file.exists(), text
    assert "timeout" not in text.lower(), text
    assert "Saved 1 waypoints" in text, text                   # the home slot of an empty mission
    assert "Requesting 0 fence items" in text and "Requesting 0 rally items" in text, text
    assert "parameters (ftp)" not in text and "Received " in text, text
