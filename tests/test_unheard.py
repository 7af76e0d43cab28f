"""Why no mission aircraft was heard, in one line with the fix (station/unheard.py), through real sockets on
loopback: a tcp URL nothing listens on, a link with packets but no vehicle heartbeat, an aircraft of another sysid
(the rig, and real ArduPlane when ARDUPLANE_BIN is set: the sysid parameter named for its version)."""
from __future__ import annotations

import os
import socket
import subprocess
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from dscvf_gcs.link import FleetLink  # noqa: E402
from dscvf_gcs.station.unheard import nobody_heard, sysid_param  # noqa: E402
from tests.rig import count_rig  # noqa: E402
from pymavlink import mavutil  # noqa: E402

BINARY = os.environ.get("ARDUPLANE_BIN", "")
WAIT_WALL_S = 10.0


def _closed_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]                  # closed again: nothing listens on it


def _wait(predicate, timeout_s: float = WAIT_WALL_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_the_sysid_parameter_is_named_for_the_autopilot_and_its_version():
    assert sysid_param("ardupilot", (4, 7, 0)) == "MAV_SYSID"
    assert sysid_param("ardupilot", (4, 6, 2)) == "SYSID_THISMAV"
    assert sysid_param("px4", None) == "MAV_SYS_ID"
    assert "SYSID_THISMAV" in sysid_param("ardupilot", None) and "MAV_SYSID" in sysid_param("ardupilot", None)


def test_a_tcp_url_nobody_listens_on_is_named_refused():
    url = f"tcp:127.0.0.1:{_closed_tcp_port()}"
    link = FleetLink([url], None, allowed_sysids={1})
    link.start()
    try:
        assert _wait(lambda: link.connections[0].connect_error)
        text = nobody_heard(link, [1], 2.0, [url])
    finally:
        link.close()
    assert text.startswith(f"cannot connect to {url} (connection refused): nothing listens there"), text
    assert "Fix: start the autopilot or SITL first" in text and "\n" not in text


def test_packets_without_a_vehicle_heartbeat_are_named():
    link = FleetLink(["udpin:127.0.0.1:0"], None, allowed_sysids={1})
    link.start()
    sender = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_ports()[0]}", source_system=1,
                                        source_component=1)
    try:
        for _ in range(20):         # attitude, but never a HEARTBEAT (e.g. a logger's replay, a companion computer)
            sender.mav.attitude_send(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        assert _wait(lambda: link.stats()["packets_rx"] >= 20)
        text = nobody_heard(link, [1], 2.0, ["udpin:127.0.0.1:0"])
    finally:
        sender.close()
        link.close()
    assert text.startswith("no vehicle heartbeat was heard") and "none a vehicle's HEARTBEAT" in text, text


@pytest.mark.sitl
def test_an_aircraft_of_another_sysid_is_named_with_its_sysid_parameter():
    """The rig's aircraft is sysid 1 and reports ArduPlane 4.4 in AUTOPILOT_VERSION: SYSID_THISMAV."""
    with count_rig(1, speedup=2.0) as (_, ready):
        url = f"tcp:{ready['tcp'][0]}"
        link = FleetLink([url], None, allowed_sysids={5})
        link.start()
        try:
            assert _wait(lambda: 1 in link.registry.unknown_sysids)
            text = nobody_heard(link, [5], 2.0, [url])
        finally:
            link.close()
    assert "heard sysids [1]" in text and "sysid 1: SYSID_THISMAV" in text and "MAV_SYSID" not in text, text


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.skipif(not (BINARY and os.access(BINARY, os.X_OK)),
                    reason="ARDUPLANE_BIN is not set to an ArduPlane SITL executable")
def test_real_arduplane_of_another_sysid_is_named_with_its_versions_parameter(tmp_path):
    """One real ArduPlane instance with --sysid 7 (instance 9: SERIAL0 on tcp 5850); a 4.7 build names MAV_SYSID,
    an older one SYSID_THISMAV, from its AUTOPILOT_VERSION."""
    from sim.rig.arduplane import default_defaults
    defaults = default_defaults(Path(BINARY))
    cmd = [BINARY, "--model", "plane", "-I", "9", "--sysid", "7", "--home", "-35.36,149.16,584,0",
           "--serial0", "tcp:0", *(["--defaults", str(defaults)] if defaults else [])]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = "tcp:127.0.0.1:5850"
    link = FleetLink([url], None, allowed_sysids={5})
    try:
        link.start()
        assert _wait(lambda: 7 in link.registry.unknown_sysids, 60.0)
        text = nobody_heard(link, [5], 2.0, [url])
        version = link.registry.unknown_versions.get(7)
    finally:
        link.close()
        proc.terminate()
        proc.wait(10)
    assert version is not None, text
    expected = "MAV_SYSID" if version[:2] >= (4, 7) else "SYSID_THISMAV"
    assert f"sysid 7: {expected}" in text and "(MAV_SYSID on" not in text, text
