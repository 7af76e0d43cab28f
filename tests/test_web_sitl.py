"""The web map and --forward during a real SITL flight (the embedded JSBSim rig): the page in headless chromium shows
every aircraft and its marker moves, /api/fleet has the documented fields, a pymavlink "QGC" on the forward URL
hears the whole fleet, its command reaches an aircraft and is reported, its mode change is a take-over."""
import json
import math
import os
import signal
import socket
import time
import urllib.request

import pytest

from gcs_process import SYSIDS, assert_run_folder, finish, load_summary, read_events, start_gcs, wait_events
from test_web import browser_or_skip, check_screenshot, open_page
from pymavlink import mavutil

pytestmark = [pytest.mark.sitl, pytest.mark.slow, pytest.mark.timeout(400)]

CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
CMD_DO_SET_MODE = 176
LOITER = 12                                    # ArduPlane's custom mode


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_live_map_and_forward_during_a_sitl_flight(tmp_path):
    sync_playwright, exe = browser_or_skip()
    qgc_port = _free_udp_port()
    qgc = mavutil.mavlink_connection(f"udpin:127.0.0.1:{qgc_port}", source_system=255, source_component=190,
                                     dialect="ardupilotmega")
    out = tmp_path / "run"
    proc = start_gcs(out, "--duration", "400", "--web", "127.0.0.1:0", "--forward", f"udpout:127.0.0.1:{qgc_port}")
    try:
        events = wait_events(out, proc, lambda ev: any(e["event"] == "web_started" for e in ev)
                             and {e["sysid"] for e in ev if e["event"] == "engage"} == set(SYSIDS), 120.0)
        url = next(e["url"] for e in events if e["event"] == "web_started")
        assert url.startswith("http://127.0.0.1:")

        # the QGC hears every aircraft's heartbeat and position through the relay
        heard: dict[int, set] = {}
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not all({"HEARTBEAT", "GLOBAL_POSITION_INT"} <= heard.get(s, set())
                                                      for s in SYSIDS):
            qgc.mav.heartbeat_send(6, 8, 0, 0, 4)
            for _ in range(50):
                msg = qgc.recv_match(blocking=True, timeout=0.05)
                if msg is not None:
                    heard.setdefault(msg.get_srcSystem(), set()).add(msg.get_type())
        assert all({"HEARTBEAT", "GLOBAL_POSITION_INT"} <= heard.get(s, set()) for s in SYSIDS), heard
        qgc.mav.heartbeat_send(6, 8, 0, 0, 4)     # (a udpin peer answers the address it heard from)
        wait_events(out, proc, lambda ev: any(e["event"] == "forward_peer" for e in ev), 10.0)

        # /api/fleet, for scripts
        deadline = time.monotonic() + 20.0
        while True:                            # the map's frame follows the loop's steps (10 a wall second)
            with urllib.request.urlopen(url + "api/fleet", timeout=10) as resp:
                fleet = json.loads(resp.read())
            if all(a["state"] == "engaged" for a in fleet["aircraft"]) or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert [a["sysid"] for a in fleet["aircraft"]] == SYSIDS and fleet["mission"] == "loiter"
        for a in fleet["aircraft"]:
            assert {"sysid", "lat", "lon", "east_m", "north_m", "course_deg", "mode", "state", "link_age_s", "w",
                    "path_error_m", "avoiding"} <= set(a)
            assert a["state"] == "engaged" and a["mode"] == "GUIDED" and a["link_age_s"] < 1.0
            assert -90 <= a["lat"] <= 90 and a["path_error_m"] is not None

        # the page: every marker appears and moves
        with sync_playwright() as pw:
            ctx, page, errors = open_page(pw, exe, tmp_path)
            try:
                page.goto(url)
                page.wait_for_function("window.fleetState && window.fleetState.framesReceived > 3 && "
                                       f"Object.keys(window.fleetState.markers).length === {len(SYSIDS)}",
                                       timeout=30000)
                first = page.evaluate("window.fleetState")
                t0 = first["frameT"]
                # 4 vehicle seconds later every aircraft has flown ~90 m (22 m/s)
                page.wait_for_function(f"window.fleetState.frameT > {t0 + 4.0}", timeout=30000)
                second = page.evaluate("window.fleetState")
                for s in SYSIDS:
                    a, b = first["markers"][str(s)], second["markers"][str(s)]
                    assert math.hypot(b["east_m"] - a["east_m"], b["north_m"] - a["north_m"]) > 40.0, s
                    assert b["mode"] == "GUIDED"
                assert page.locator("#fleet-table tbody tr").count() == len(SYSIDS)
                png = tmp_path / "live.png"
                page.screenshot(path=str(png))
                check_screenshot(png, SYSIDS)
                assert not errors, errors
            finally:
                ctx.close()

        # a command from the QGC reaches aircraft 1 (its ACK comes back through the relay) and is reported
        qgc.mav.command_long_send(1, 1, CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = qgc.recv_match(type="COMMAND_ACK", blocking=True, timeout=10.0,
                             condition=f"COMMAND_ACK.command=={CMD_REQUEST_AUTOPILOT_CAPABILITIES}")
        assert ack is not None and ack.get_srcSystem() == 1 and ack.result == 0
        wait_events(out, proc, lambda ev: any(e["event"] == "forward_command" and e["sysid"] == 1
                                              and e["commanded"] for e in ev), 20.0)
        # the QGC's mode change of aircraft 4 is a take-over: this GCS stops commanding it
        qgc.mav.command_long_send(4, 1, CMD_DO_SET_MODE, 0, 1, LOITER, 0, 0, 0, 0, 0)
        wait_events(out, proc, lambda ev: any(e["event"] == "takeover" and e["sysid"] == 4 for e in ev), 30.0)
        proc.send_signal(signal.SIGINT)        # the rest of the flight is not needed: Ctrl-C hands back
        code, _, err = finish(proc, 240.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        qgc.close()
    assert code == 0, err[-3000:]
    summary = load_summary(out)
    assert_run_folder(out)
    link = summary["link"]
    assert link["other_gcs"] == [], link["other_gcs"]          # the forward peer is invited, not another GCS
    assert link["forward"]["commands"] >= 2 and link["forward"]["packets_out"] > 1000
    assert link["forward"]["peers"] and link["forward"]["peers"][0]["sysid"] == 255
    states = {a["sysid"]: a["state"] for a in summary["aircraft"]}
    assert states[4] == "taken_over" and all(states[s] == "released" for s in (1, 2, 3)), states
    assert not [e for e in read_events(out) if e["event"] == "foreign_command"]
