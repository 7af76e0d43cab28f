"""Serial links (a telemetry radio, an autopilot's USB port) through a real pseudo-terminal.

The ground station opens the pty's device path exactly as it opens /dev/ttyUSB0; pymavlink encodes and parses on the
vehicle side of the pty. The last test flies the JSBSim SITL fleet through the serial link (the rig's UDP port is
bridged to the pty), which is how a fleet behind one radio looks to the GCS.
"""
import json
import os
import select
import socket
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest

from dscvf_gcs.link import FleetLink, mav
from dscvf_gcs.link.connection import SERIAL_DEFAULT_BAUD, parse_url
from rig import single_port_rig  # tests/rig.py

mavlink = mav.mavlink
ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.timeout(120),
              pytest.mark.skipif(not hasattr(os, "openpty"), reason="serial links are POSIX only")]
ORIGIN = (-35.3632621, 149.1652374, 584.0)


def test_serial_url_forms():
    u = parse_url("serial:/dev/ttyUSB0:115200")
    assert (u.kind, u.host, u.port) == ("serial", "/dev/ttyUSB0", 115200)
    u = parse_url("/dev/ttyACM0,921600")                 # pymavlink's DEVICE,BAUD
    assert (u.kind, u.host, u.port) == ("serial", "/dev/ttyACM0", 921600)
    u = parse_url("/dev/ttyUSB1")
    assert (u.kind, u.host, u.port) == ("serial", "/dev/ttyUSB1", SERIAL_DEFAULT_BAUD)


def test_serial_errors_name_the_field_and_the_fix(tmp_path):
    with pytest.raises(ValueError, match=r"baud rate 12345 is not one of .*57600"):
        parse_url("serial:/dev/ttyUSB0:12345")
    with pytest.raises(ValueError, match="baud rate 'fast' is not a number"):
        parse_url("/dev/ttyUSB0,fast")
    with pytest.raises(ValueError, match="no device /dev/ttyDOESNOTEXIST; plug the radio in or fix the name"):
        FleetLink(["serial:/dev/ttyDOESNOTEXIST:57600"], None).start()
    regular = tmp_path / "not_a_tty"
    regular.write_bytes(b"")
    with pytest.raises(ValueError, match="is not a serial device"):
        FleetLink([f"serial:{regular}:57600"], None).start()


class PtyPlane:
    """The vehicle end of a pty: pymavlink encodes heartbeats and positions into the master side and parses what
    the GCS writes back."""

    def __init__(self, sysid=1):
        self.master, slave = os.openpty()
        self.device = os.ttyname(slave)
        tty.setraw(slave)                     # no echo before the GCS opens it: a radio never echoes
        os.close(slave)                       # the GCS opens it by name, like a radio
        os.set_blocking(self.master, False)   # a full pty (nobody reading yet) drops, like a radio
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.received = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _write(self, msg):
        os.write(self.master, msg.pack(self.mav))

    def _run(self):
        t0 = time.monotonic()
        while not self._stop.is_set():
            boot_ms = int((time.monotonic() - t0) * 1000) + 100_000
            try:
                self._write(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_FIXED_WING,
                                                              mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 1 | 128, 12, 4, 3))
                self._write(mavlink.MAVLink_global_position_int_message(
                    boot_ms, int(ORIGIN[0] * 1e7), int((ORIGIN[1] + 0.001) * 1e7), int((ORIGIN[2] + 100) * 1000),
                    100_000, 2000, 0, 0, 9000))
                ready, _, _ = select.select([self.master], [], [], 0.1)
                if ready:
                    for m in self.parser.parse_buffer(os.read(self.master, 4096)) or []:
                        self.received.append(m)
            except OSError:                   # not opened yet, closed, or full (BlockingIOError)
                time.sleep(0.05)

    def start(self):
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=2)
        os.close(self.master)


def test_vehicle_over_a_pty_is_registered_and_hears_the_gcs(tmp_path):
    plane = PtyPlane(sysid=7).start()
    gcs = FleetLink([f"serial:{plane.device}:57600"], str(tmp_path / "fleet.tlog"))
    gcs.start()
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                tr = gcs.vehicle(7)
                if tr.has_position:
                    break
            except KeyError:
                pass
            time.sleep(0.05)
        tr = gcs.vehicle(7)
        assert tr.autopilot == "ardupilot" and tr.has_position
        e, n, _ = tr.enu_m(ORIGIN)
        assert abs(n) < 1.0 and 80.0 < e < 100.0          # 0.001 deg of longitude at -35.36 deg: 90.8 m east
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and not any(m.get_type() == "HEARTBEAT" for m in plane.received):
            time.sleep(0.05)
        beats = [m for m in plane.received if m.get_type() == "HEARTBEAT"]
        assert beats and beats[0].get_srcSystem() == 255 and beats[0].type == mavlink.MAV_TYPE_GCS
    finally:
        gcs.close()
        plane.stop()


# ------------------------------------------------------------------------------------------------ flight
class PtyBridge:
    """The rig's --single-port UDP endpoint bridged to a pty: the GCS sees the fleet behind one serial device."""

    def __init__(self):
        self.master, slave = os.openpty()
        self.device = os.ttyname(slave)
        tty.setraw(slave)
        os.close(slave)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.rig_addr = None
        self.bytes_up = self.bytes_down = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def port(self):
        return self.udp.getsockname()[1]

    def _run(self):
        while not self._stop.is_set():
            ready, _, _ = select.select([self.udp, self.master], [], [], 0.1)
            if self.udp in ready:
                data, self.rig_addr = self.udp.recvfrom(65536)
                try:
                    os.write(self.master, data)
                    self.bytes_up += len(data)
                except OSError:               # nobody has the device open yet: a radio drops it too
                    pass
            if self.master in ready:
                try:
                    data = os.read(self.master, 65536)
                except OSError:
                    continue
                if self.rig_addr is not None and data:
                    self.udp.sendto(data, self.rig_addr)
                    self.bytes_down += len(data)

    def start(self):
        self._thread.start()
        return self

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.udp.close()
        os.close(self.master)


@pytest.mark.sitl
@pytest.mark.slow
def test_gcs_flies_the_sitl_fleet_over_a_serial_link(tmp_path):
    bridge = PtyBridge().start()
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    mission = ROOT / "missions" / "loiter.yaml"
    out = tmp_path / "run"
    try:
        with single_port_rig(mission, bridge.port, speedup=10):
            gcs = subprocess.run([sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(mission), "--connect",
                                  f"serial:{bridge.device}:115200", "--duration", "40", "--speedup", "10", "--out",
                                  str(out), "-q", "--no-plots"], cwd=ROOT, env=env, capture_output=True, text=True,
                                 timeout=100)
    finally:
        bridge.close()
    assert gcs.returncode == 0, gcs.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    events = [json.loads(x) for x in (out / "events.jsonl").read_text().splitlines()]
    engaged = {e["sysid"] for e in events if e["event"] == "engage"}
    assert engaged == {1, 2, 3, 4}
    for a in summary["aircraft"]:
        assert a["commands_sent"] > 20 and a["commands_rejected"] == 0
        assert a["final_mode"] == "LOITER"               # handed back over the serial link, confirmed
    assert bridge.bytes_up > 0 and bridge.bytes_down > 0


def test_cli_names_a_missing_serial_device_and_exits_2_without_a_traceback(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(ROOT / "missions" / "loiter.yaml"),
                           "--connect", "serial:/dev/ttyDOESNOTEXIST:57600", "--duration", "5", "--out", str(out),
                           "-q", "--no-plots"], cwd=ROOT, capture_output=True, text=True, timeout=60,
                          env=dict(os.environ, MPLBACKEND="Agg"))
    assert proc.returncode == 2
    assert "no device /dev/ttyDOESNOTEXIST; plug the radio in or fix the name" in proc.stderr
    assert "Traceback" not in proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert "ttyDOESNOTEXIST" in summary["fatal"]
