"""MAVLink 2 signing (dscvf_gcs/protocol.py, `--signing-key`): real loopback sockets, pymavlink on the vehicle
side (the scripted fakes.FakePlane with pymavlink's own signing), and the SITL rig with a key set.

The claims: with a key, everything the GCS sends is signed and a vehicle holding the same key accepts it (one with
another key, or none, gets nothing it can use); whatever arrives unsigned or badly signed - a spoofer reusing an
aircraft's sysid - never reaches the registry, so it can neither register, nor mark the real aircraft duplicate,
nor move its track; the rig, like ArduPilot with a key, ignores unsigned commands."""
import hashlib
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dscvf_gcs.link import FleetLink, mav, signing
from dscvf_gcs.protocol import SigningKeyError, load_signing_key
from fakes import FakePlane, wait_for
from pymavlink import mavutil

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "loiter.yaml"
PASSPHRASE = "swarm field test 7"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()


def key_file(tmp_path, text=PASSPHRASE):
    path = tmp_path / "signing.key"
    path.write_text(text + "\n")
    return path


def signed(plane, key=KEY):
    """The plane signs what it sends and accepts only packets signed with `key` (ArduPilot with a key set)."""
    plane.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None)
    return plane


def test_the_key_file_is_a_passphrase_or_the_hex_key_and_bad_files_name_the_fix(tmp_path):
    assert load_signing_key(key_file(tmp_path)) == KEY                   # MAVProxy's `signing setup PASSPHRASE`
    assert load_signing_key(key_file(tmp_path, KEY.hex())) == KEY        # the key itself, 64 hex characters
    assert load_signing_key(key_file(tmp_path, "z" * 64)) == hashlib.sha256(b"z" * 64).digest()  # not hex: a passphrase
    with pytest.raises(SigningKeyError, match="does not exist"):
        load_signing_key(tmp_path / "missing.key")
    with pytest.raises(SigningKeyError, match="empty"):
        load_signing_key(key_file(tmp_path, "  "))
    assert signing.load_key is load_signing_key and signing.SigningKeyError is SigningKeyError   # the GCS's names


@pytest.mark.timeout(60)
def test_signed_link_talks_to_a_signed_vehicle_and_drops_a_spoofer_of_its_sysid(tmp_path):
    gcs = FleetLink(["udpin:127.0.0.1:0"], str(tmp_path / "fleet.tlog"), heartbeat_period_s=0.2,
                    signing_key=KEY)
    gcs.start()
    port = gcs.local_ports()[0]
    plane = signed(FakePlane(port, sysid=1)).start()
    spoofer = wrong_key = None
    try:
        assert gcs.wait_for_vehicles({1}, 5.0) == {1}
        assert wait_for(lambda: gcs.vehicle(1).has_position)
        # the GCS's heartbeats reach the vehicle, and they are signed with the key (it accepts nothing else)
        assert wait_for(lambda: any(m.get_srcSystem() == mav.GCS_SYSID for m in plane.of_type("HEARTBEAT")))
        assert plane.conn.mav.signing.goodsig_count > 0
        # a spoofer of sysid 1 (no key) 2 km away, and a sender with another key: both dropped before the registry
        spoofer = FakePlane(port, sysid=1, lat_deg=-35.345, autopilot=mav.MAV_AUTOPILOT_PX4).start()
        wrong_key = signed(FakePlane(port, sysid=9), key=hashlib.sha256(b"another key").digest()).start()
        assert wait_for(lambda: gcs.unsigned_rejected >= 40)
        track = gcs.vehicle(1)
        assert not track.duplicate, track.duplicate_reason
        assert track.autopilot == "ardupilot"                              # not the spoofer's PX4
        assert abs(track.lat_deg - plane.lat_deg) < 1e-3                   # not moved to the spoofer's position
        assert 9 not in gcs.registry.sysids()
        events = [e for e in gcs.events if e.get("event") == "signature_rejected"]
        assert events and {e["sysid"] for e in events} <= {1, 9}
        stats = gcs.stats()
        assert stats["signing"] and stats["unsigned_rejected"] == gcs.unsigned_rejected
    finally:
        for p in (plane, spoofer, wrong_key):
            if p is not None:
                p.stop()
        gcs.close()
    # the tlog (mavlogdump-readable) holds only what passed: every packet in it is signed
    log = mavutil.mavlink_connection(str(tmp_path / "fleet.tlog"), dialect="ardupilotmega")
    sources = set()
    while (msg := log.recv_match()) is not None:
        assert msg.get_msgbuf()[2] & 0x01, msg                           # MAVLINK_IFLAG_SIGNED
        sources.add(msg.get_srcSystem())
    assert sources == {1, mav.GCS_SYSID}


@pytest.mark.timeout(60)
def test_an_unsigned_gcs_gets_nothing_through_to_a_vehicle_that_requires_signing(tmp_path):
    gcs = FleetLink(["udpin:127.0.0.1:0"], None, heartbeat_period_s=0.2)          # no key
    gcs.start()
    plane = signed(FakePlane(gcs.local_ports()[0], sysid=1)).start()
    try:
        assert gcs.wait_for_vehicles({1}, 5.0) == {1}      # its signed packets are readable without the key ...
        deadline = time.monotonic() + 20.0                  # it did send (heartbeats): 5 of them, however loaded
        while gcs.packets_tx < 5 and time.monotonic() < deadline:   # the machine (CI: 4 in 1 s once)
            time.sleep(0.05)
        time.sleep(0.3)                                     # the last one's delivery on loopback
        assert gcs.packets_tx >= 5
        assert not any(m.get_srcSystem() == mav.GCS_SYSID for m in plane.received)   # ... ours are refused
    finally:
        plane.stop()
        gcs.close()


def _free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(120)
def test_the_rig_with_a_key_ignores_unsigned_commands_and_obeys_signed_ones(tmp_path):
    base = _free_port()
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
    rig = subprocess.Popen([sys.executable, "-m", "sim.rig.fleet", "--count", "1", "--speedup", "5", "--base-port",
                            str(base), "--signing-key", str(key_file(tmp_path))], cwd=ROOT, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        line, deadline = "", time.monotonic() + 60
        while " aircraft ready; " not in line:
            assert time.monotonic() < deadline and rig.poll() is None, line
            line = rig.stdout.readline()
        results = {}
        for label, key in (("unsigned", None), ("signed", KEY)):
            conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{base}", source_system=255, source_component=190,
                                              dialect="ardupilotmega")
            if key is not None:
                conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None)
            hb = conn.wait_heartbeat(timeout=10)
            assert hb is not None and (hb._signed or key is None)          # the rig signs what it sends
            conn.mav.command_long_send(1, 1, 176, 0, 1, 11, 0, 0, 0, 0, 0)      # DO_SET_MODE RTL (11)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
            results[label] = None if ack is None else ack.result
            conn.close()
        assert results["unsigned"] is None                 # dropped: no ACK, no mode change
        assert results["signed"] == 0                      # ACCEPTED
    finally:
        rig.terminate()
        rig.wait(timeout=15)


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_signed_flight_on_the_embedded_sitl_and_a_bad_key_file(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, MPLBACKEND="Agg", JSBSIM_DEBUG="0")
    cmd = [sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(MISSION), "--speedup", "10", "--duration", "20",
           "--no-plots", "-q", "--signing-key", str(key_file(tmp_path)), "--out", str(out)]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=170)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stop_reason"] == "duration"
    assert {a["final_mode"] for a in summary["aircraft"]} == {"LOITER"}
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert {e["sysid"] for e in events if e["event"] == "engage"} == {1, 2, 3, 4}
    assert any(e["event"] == "link_signing" and e["signed"] for e in events)
    assert PASSPHRASE not in (out / "events.jsonl").read_text() + (out / "mission.resolved.yaml").read_text()
    data, i, flags = (out / "fleet.tlog").read_bytes(), 0, []
    while i + 8 < len(data) and data[i + 8] == 0xFD:                 # tlog: 8-byte stamp, then the packet
        flags.append(data[i + 10] & 0x01)
        i += 8 + 12 + data[i + 9] + (13 if data[i + 10] & 0x01 else 0)
    assert len(flags) > 1000 and all(flags)                           # both directions, every packet signed
    bad = subprocess.run(cmd[:-4] + ["--signing-key", str(tmp_path / "nope.key"), "--out", str(tmp_path / "bad")],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2
    assert "--signing-key" in bad.stderr and "does not exist" in bad.stderr and "Traceback" not in bad.stderr
