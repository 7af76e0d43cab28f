"""The ground station against the real JSBSim SITL fleet (dscvf-sitl) over loopback MAVLink.

Each test runs the real `dscvf-gcs` process on missions/loiter.yaml, sped up 5× (gcs_process.SPEEDUP), the flights
judged on their figures at 10× (the acceptance's) or, when the loop starved there, slower (fly_on_time):
- a flight with a pilot taking one aircraft back from ANOTHER pymavlink client mid-run (DO_SET_MODE FBWA);
- Ctrl-C (SIGINT) mid-run: every aircraft released to LOITER, run folder complete, exit 0;
- one aircraft's telemetry cut for a while by a UDP relay between the rig and the GCS (--connect);
- the acceptance (docs/design/BENCHMARKS.md "SITL-side benchmarks") where a short flight allows it: zero violations
  in every flight, and, on the same circle, wind and turbulence without the tower, a settled path-error p95 within
  10 m (the free tracking). (With the tower ON the circle the detours make 10 m impossible by design:
  docs/design/decisions/path-block-floor.md.)
"""
import math
import os
import select
import signal
import socket
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from gcs_process import (  # noqa: E402
    MISSION,
    SPEEDUP,
    SYSIDS,
    all_engaged,
    assert_run_folder,
    finish,
    load_summary,
    read_events,
    sitl_pid_gone,
    start_gcs,
    wait_events,
)
from relays import DropRelay  # noqa: E402
from rig import single_port_rig, tcp_rig  # noqa: E402
from pymavlink import mavutil  # noqa: E402

pytestmark = [pytest.mark.sitl, pytest.mark.slow]

ACCEPTANCE_SPEEDUP = 10     # the acceptance's own speed-up; a flight whose loop starved there (a slow or busy host:
                            # docs/design/decisions/late-steps.md) is flown again slower (fly_on_time)
SLOWER_SPEEDUPS = (5, 2.5)  # ... at these, in turn
LINK_CUT_SPEEDUP = 10       # the link-cut flight's script is timed in wall seconds around the 10x it was built for:
                            # at 5x aircraft 3's own RTL (the rig's, which avoids nothing) crossed the tower's disc

PATH_ERROR_P95_MAX_M = 10.0                   # the acceptance: settled path-error p95
COORDINATION_MAX_W = math.radians(5.0)        # the acceptance: 5° of spacing (w is the circle's angle)
SAFETY_RADIUS_M = 10.0                        # the Aerosonde profile's safety radius r_c
SILENT_BLIND_MPS = 30.0 + 3.0                 # its AIRSPEED_MAX plus the mission's wind: the old blind growth
CIRCLE_RADIUS_M = 250.0                       # the loiter circle (w is its angle)


# ------------------------------------------------------------------------------------------------ helpers
def fly_on_time(out_dir, duration_s, *extra, mission=MISSION, speedup=ACCEPTANCE_SPEEDUP, sysids=SYSIDS):
    """A whole flight to its --duration, judged only once its loop kept up (control_rate_hz.starved false: at most
    STARVED_FRACTION of its periods missed or late): the figures are then the field's, not a starved loop's. A
    starved flight (a slow or busy host) is reported and flown again at the next of SLOWER_SPEEDUPS; the summary
    of the flight that kept up and its run folder."""
    tried = []
    for attempt, x in enumerate((speedup, *(v for v in SLOWER_SPEEDUPS if v < speedup))):
        out = Path(out_dir) if attempt == 0 else Path(f"{out_dir}-{x:g}x")
        proc = start_gcs(out, "--duration", f"{duration_s:g}", *extra, mission=mission, speedup=x)
        try:
            rc, _, err = finish(proc, timeout_wall_s=60.0 + duration_s / x * 4.0)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
        assert rc == 0, err[-3000:]
        summary = load_summary(out, sysids)
        assert summary["stop_reason"] == "duration" and summary["sim_time_s"] >= duration_s
        rate = summary["control_rate_hz"]
        if not rate["starved"]:
            assert "starved" not in err            # the CLI warns exactly when summary.json says starved
            return summary, out
        assert "the control loop was starved" in err, err[-2000:]
        tried.append(f"{x:g}x: {rate['missed_steps']} of {rate['expected_steps']} periods missed, "
                     f"{rate['late_steps']} late")
        warnings.warn(f"the control loop was starved at {x:g}x ({rate}); flying again slower", stacklevel=2)
    pytest.fail(f"the control loop was starved at every speed-up tried: {'; '.join(tried)}")


def assert_safe(summary, check_separation=True):
    fleet = summary["fleet"]
    if check_separation:
        assert fleet["separation_violations"] == 0, fleet
    assert fleet["obstacle_violations"] == 0, fleet
    assert fleet["curvature_violations"] == 0, fleet
    for a in summary["aircraft"]:
        # |u| <= ū by construction (DSCVF.md section 5); the limit reported is ū at the commanded airspeed
        assert a["max_turn_rate_cmd_dps"] <= a["turn_rate_limit_dps"] * (1 + 1e-9)


def steering_sent_after(tlog, sysid, wall_s):
    """GUIDED_CHANGE_HEADING / SET_ATTITUDE_TARGET / DO_REPOSITION packets the GCS sent to sysid after wall_s."""
    mlog = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    late = []
    while True:
        msg = mlog.recv_match(type=["COMMAND_INT", "SET_ATTITUDE_TARGET"])
        if msg is None:
            break
        if msg.get_srcSystem() != 255 or msg.target_system != sysid:
            continue
        steering = msg.get_type() == "SET_ATTITUDE_TARGET" or msg.command in (43002, 192)
        if steering and msg._timestamp > wall_s:
            late.append((msg._timestamp, msg.get_type()))
    return late


def iso_to_epoch(text):
    from datetime import datetime

    return datetime.fromisoformat(text).timestamp()


# ------------------------------------------------------------------------------------------------ tests
def test_flight_with_pilot_takeover(tmp_path):
    out = tmp_path / "run"
    proc = start_gcs(out, "--duration", "80")
    try:
        events = wait_events(out, proc, all_engaged)
        ready = next(e for e in events if e["event"] == "sitl_started")["ready_line"]
        tcp = ready.split("tcp: ", 1)[1].split(";", 1)[0].split(",")
        time.sleep(20.0 / SPEEDUP)                             # ~20 s of vehicle time under DSCVF control
        # the pilot: another MAVLink client on aircraft 2's own port takes it back (FBWA)
        pilot = mavutil.mavlink_connection(f"tcp:{tcp[1]}", source_system=250, source_component=190)
        try:
            pilot.wait_heartbeat(timeout=10)
            pilot.mav.command_long_send(2, 1, 176, 0, 1, 5, 0, 0, 0, 0, 0)      # DO_SET_MODE FBWA
            # (this port also carries the ACKs of the GCS's own commands: wait for the one of DO_SET_MODE)
            ack = pilot.recv_match(type="COMMAND_ACK", condition="COMMAND_ACK.command==176", blocking=True,
                                   timeout=5)
            assert ack is not None and ack.result == 0
        finally:
            pilot.close()
        rc, _, err = finish(proc)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert rc == 0, err[-3000:]
    events = read_events(out)
    summary = load_summary(out)
    assert_run_folder(out)
    assert summary["stop_reason"] == "duration"
    assert summary["sim_time_s"] >= 80.0
    assert summary["control_rate_hz"]["achieved"] >= 0.8 * summary["control_rate_hz"]["target"]
    assert_safe(summary)
    takeovers = [e for e in events if e["event"] == "takeover"]
    assert [(e["sysid"], e["mode"]) for e in takeovers] == [(2, "FBWA")]
    by_sysid = {a["sysid"]: a for a in summary["aircraft"]}
    assert by_sysid[2]["final_mode"] == "FBWA"                  # never handed back by us: it is the pilot's
    for s in (1, 3, 4):
        assert by_sysid[s]["final_mode"] == "LOITER"
        release = [e for e in events if e["event"] == "release" and e["sysid"] == s]
        assert len(release) == 1 and release[0]["confirmed"] is True
    assert not [e for e in events if e["event"] == "release" and e["sysid"] == 2]
    assert summary["fleet"]["failsafe_events"] >= 1
    # the GCS stops commanding it: no steering packet to sysid 2 later than the detection (+ one step's slack)
    t_takeover = iso_to_epoch(takeovers[0]["wall_time_utc"])
    assert steering_sent_after(out / "fleet.tlog", 2, t_takeover + 0.05) == []
    # ... while the others were still being steered after it
    assert steering_sent_after(out / "fleet.tlog", 1, t_takeover + 0.5)
    assert sitl_pid_gone(events)


def test_sigint_releases_every_aircraft(tmp_path):
    out = tmp_path / "run"
    proc = start_gcs(out, "--duration", "600")
    try:
        wait_events(out, proc, all_engaged)
        time.sleep(20.0 / SPEEDUP)                                 # ~20 vehicle s
        os.kill(proc.pid, signal.SIGINT)                       # Ctrl-C to the dscvf-gcs process only
        rc, _, err = finish(proc)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert rc == 0, err[-3000:]
    events = read_events(out)
    summary = load_summary(out)
    assert_run_folder(out)
    assert summary["stop_reason"] == "sigint"
    assert 1.0 < summary["sim_time_s"] < 600.0
    assert_safe(summary)
    for a in summary["aircraft"]:
        assert a["final_mode"] == "LOITER"
    released = {e["sysid"]: e for e in events if e["event"] == "release"}
    assert set(released) == set(SYSIDS) and all(e["confirmed"] for e in released.values())
    assert sitl_pid_gone(events)


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_telemetry_loss_of_one_aircraft(tmp_path):
    out = tmp_path / "run"
    gcs_port = free_port()
    relay = DropRelay(gcs_port).start()
    proc = None
    try:
        with single_port_rig(MISSION, relay.rig_port, SPEEDUP):
            proc = start_gcs(out, "--connect", f"udpin:127.0.0.1:{gcs_port}", "--duration", "70")
            wait_events(out, proc, all_engaged)
            time.sleep(15.0 / SPEEDUP)                         # the script in vehicle seconds
            relay.drop_sysid = 3                               # aircraft 3 goes silent ...
            wait_events(out, proc, lambda ev: any(e["event"] == "telemetry_lost" and e["sysid"] == 3 for e in ev),
                        timeout_wall_s=20)
            time.sleep(10.0 / SPEEDUP)                         # ... for ~10 more vehicle seconds (3 s wall at most:
                                                               # the link calls a vehicle lost after 3 s)
            relay.drop_sysid = None
            rc, _, err = finish(proc)
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        relay.close()
    assert rc == 0, err[-3000:]
    assert relay.dropped > 0
    events = read_events(out)
    summary = load_summary(out)
    assert summary["fleet"]["curvature_violations"] == 0
    for a in summary["aircraft"]:
        assert a["max_turn_rate_cmd_dps"] <= a["turn_rate_limit_dps"] * (1 + 1e-9)
    # the tower: cleared by every aircraft, the silent one too (steered blind on its dead-reckoning, silent.py)
    assert summary["fleet"]["obstacle_violations"] == 0
    for a in summary["aircraft"]:
        assert a["min_obstacle_clearance_m"] >= 0.0, a
    kinds = [e["event"] for e in events if e["event"] in ("telemetry_lost", "telemetry_resumed") and e["sysid"] == 3]
    assert kinds[:2] == ["telemetry_lost", "telemetry_resumed"]
    assert summary["fleet"]["failsafe_events"] >= 1
    for a in summary["aircraft"]:
        assert a["final_mode"] == "LOITER"
    # while silent, aircraft 3 was not a commanded (cooperating) aircraft, the others were; its w was frozen
    hist = np.load(out / "history.npz")
    ctrl = hist["controlled"]
    first_ctrl3 = np.flatnonzero(ctrl[:, 2])[0]
    gap = ~ctrl[:, 2] & ctrl[:, 0] & (np.arange(len(ctrl)) > first_ctrl3)   # (not the engage gate's wait)
    assert np.count_nonzero(gap) >= 5
    assert np.all(ctrl[gap][:, [0, 1, 3]])
    w3 = hist["w"][gap, 2]
    assert np.all(w3 == w3[0])                                  # held, not reset (R11)
    assert ctrl[-1, 2]                                          # and it was commanded again afterwards
    assert math.isfinite(summary["aircraft"][2]["min_separation_m"])
    # the silent aircraft was where the others were told it could be: inside its dead-reckoned disc (silent.py)
    checks = [e for e in events if e["event"] == "silent_model_check" and e["sysid"] == 3]
    assert checks and all(e["inside"] for e in checks), checks
    # it was steered blind on its steered hypothesis (the relay drops its downlink only: it heard the setpoints),
    # and it was where that hypothesis said, within its radius
    # (a load blip of a few vehicle seconds may end before a blind setpoint is due: the relay's loss is the longest)
    loss = max(checks, key=lambda e: e["silent_s"])
    assert any(e["event"] == "blind_steering" and e["sysid"] == 3 for e in events)
    assert loss["blind_setpoints"] > 0 and loss["steered_inside"], checks
    assert all(e["steered_inside"] for e in checks if "steered_inside" in e), checks
    # on resume its w is where it is on the circle: ahead of the frozen one by what it flew, at most v_max·t
    resumed = [e for e in events if e["event"] == "w_resumed" and e["sysid"] == 3]
    assert resumed
    advance_m = max(e["w"] - e["w_frozen"] for e in resumed) * CIRCLE_RADIUS_M     # the relay's loss: the longest
    assert 0.0 < advance_m <= SILENT_BLIND_MPS * loss["silent_s"], (advance_m, loss)
    # well inside the blind bound over the relay's ~13 s loss (a load blip of a few seconds may be the blind bound
    # itself: the disc is the smaller of the two, test_silent.py)
    assert loss["radius_m"] < 0.8 * SILENT_BLIND_MPS * loss["silent_s"], checks
    # separation: no sampled pair closer than the sum of safety radii from the loss on (strict); the join before it
    t, pos = hist["t_s"], hist["pos_m"]
    t_loss = t[np.flatnonzero(gap)[0]]
    close = []                                       # (pair, time, distance) of every sample inside 2 r_c
    for i in range(4):
        for j in range(i + 1, 4):
            d = np.hypot(*(pos[:, i] - pos[:, j]).T)
            if 2 in (i, j):
                d[gap] = np.inf                      # while silent its row is the disc's centre, not a measurement
            close += [((i + 1, j + 1), float(t[k]), float(d[k])) for k in np.flatnonzero(d < 2 * SAFETY_RADIUS_M)]
    t_back = t[np.flatnonzero(gap)[-1]]
    # strict while aircraft 3 is silent (+ 10 s after): the case this test is about - the others keep clear of
    # each other and of its disc
    assert not [c for c in close if t_loss <= c[1] <= t_back + 10.0], f"violation around the loss: {close}"
    # ... and over the whole flight: the joins and the tower pass too, which fresh positions keep clear
    # (docs/design/decisions/arrival-stamps.md)
    assert summary["fleet"]["separation_violations"] == 0, (
        f"separation violation outside the loss (silent from {t_loss:.1f} to {t_back:.1f} s): {close}, "
        f"{[round(a['min_separation_m'], 1) for a in summary['aircraft']]}")


class CutRelay:
    """One aircraft's TCP link GCS ⇄ rig through loopback that can be cut both ways (a radio out of range: the
    connection stays up, nothing gets through, in either direction)."""

    def __init__(self, rig_address: str):
        host, port = rig_address.rsplit(":", 1)
        self.rig = (host, int(port))
        self.listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listen.bind(("127.0.0.1", 0))
        self.listen.listen(1)
        self.cut = False
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def url(self) -> str:
        return f"tcp:127.0.0.1:{self.listen.getsockname()[1]}"

    def start(self):
        self._thread.start()
        return self

    def _run(self):
        self.listen.settimeout(0.2)
        while not self._stop.is_set():
            try:
                gcs, _ = self.listen.accept()
            except socket.timeout:
                continue
            rig = socket.create_connection(self.rig)
            pair = {gcs: rig, rig: gcs}
            while not self._stop.is_set():
                ready, _, _ = select.select(list(pair), [], [], 0.1)
                closed = False
                for sock in ready:
                    try:
                        data = sock.recv(65536)
                    except OSError:                       # a side reset at the end of the flight
                        data = b""
                    if not data:
                        closed = True
                        break
                    if self.cut:
                        self.dropped += len(data)
                    else:
                        pair[sock].sendall(data)
                if closed:
                    break
            gcs.close()
            rig.close()

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.listen.close()


def test_the_acceptance_flight(tmp_path):
    """The acceptance as a user runs it: `dscvf-gcs --mission missions/loiter.yaml --duration 300 --speedup 10
    -q`, plots included: four aircraft on the 250 m circle, the tower standing on it, ring graph, light wind. Zero
    separation, obstacle and curvature violations; the settled free path-error p95 at most 10 m (the whole flight's
    cannot be: the tower forces p95 >= 34.6 m on any controller, `dscvf-gcs validate`); a coordination error of at
    most 5° of spacing over the whole flight; every run-folder file; every aircraft handed back in LOITER; the loop
    kept up. The coordination bound holds with the speed law's progress feed-forward
    (docs/design/decisions/speed-progress-feedforward.md)."""
    summary, out = fly_on_time(tmp_path / "run", 300.0)
    assert_safe(summary)
    assert_run_folder(out)
    fleet = summary["fleet"]
    assert fleet["path_error_free_p95_m"] <= PATH_ERROR_P95_MAX_M, fleet
    for a in summary["aircraft"]:
        assert a["final_mode"] == "LOITER", a
        assert a["avoidance_active_frac"] > 0.0, a              # each aircraft passed the tower
        assert a["path_error_samples"]["free"] >= 0.5 * a["path_error_samples"]["settled"], a
    worst = max(summary["aircraft"], key=lambda a: a["coordination_error"]["max"])
    assert fleet["coordination_error_max"] <= COORDINATION_MAX_W, worst


def test_an_aircraft_whose_link_fails_both_ways_is_predicted_into_its_failsafe_and_left_to_it(tmp_path):
    """Aircraft 3's radio link is cut both ways for ~12 vehicle s (one TCP link per aircraft, `--connect` four times):
    it never hears the blind setpoints nor the GCS heartbeat, so its own failsafe (FS_LONG_TIMEOUT 5 s) takes it to
    RTL. When it is heard again it was inside the disc the others avoided (held course, then RTL for home: silent.py),
    its RTL is a take-over - the GCS leaves it to its autopilot and it becomes an obstacle - and nobody violated
    anything."""
    out = tmp_path / "run"
    relays, proc = [], None
    try:
        with tcp_rig(MISSION, LINK_CUT_SPEEDUP) as addresses:
            relays = [CutRelay(address).start() for address in addresses]      # sysid order 1..4
            connect = [arg for r in relays for arg in ("--connect", r.url)]
            proc = start_gcs(out, *connect, "--duration", "70", speedup=LINK_CUT_SPEEDUP)
            wait_events(out, proc, all_engaged)
            time.sleep(1.5)
            relays[2].cut = True                                                # aircraft 3: nothing either way
            wait_events(out, proc, lambda ev: any(e["event"] == "telemetry_lost" and e["sysid"] == 3 for e in ev),
                        timeout_wall_s=20)
            time.sleep(1.0)                   # ~10 more vehicle s: past its FS_LONG_TIMEOUT (5 s) after the cut
            relays[2].cut = False
            rc, _, err = finish(proc)
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        for r in relays:
            r.close()
    assert rc == 0, err[-3000:]
    assert relays[2].dropped > 0
    events = read_events(out)
    summary = load_summary(out)
    lost = [e for e in events if e["event"] == "telemetry_lost" and e["sysid"] == 3]
    taken = [e for e in events if e["event"] == "takeover" and e["sysid"] == 3]
    assert lost and taken and taken[0]["mode"] == "RTL", [e for e in events if e.get("sysid") == 3][-10:]
    # it was where the others were told it could be: the held course, then RTL for home (it never heard us)
    checks = [e for e in events if e["event"] == "silent_model_check" and e["sysid"] == 3]
    loss = max(checks, key=lambda e: e["silent_s"]) if checks else None
    assert loss and loss["inside"] and loss["silent_s"] > 5.0, checks          # past its failsafe, and in the disc
    # left to its autopilot: not handed back to LOITER by the GCS, the others are
    modes = {a["sysid"]: a["final_mode"] for a in summary["aircraft"]}
    assert modes[3] == "RTL" and all(modes[s] == "LOITER" for s in (1, 2, 4)), modes
    assert summary["fleet"]["obstacle_violations"] == 0
    assert summary["fleet"]["curvature_violations"] == 0
    # nobody inside 2 r_c of anybody, before, during and after the cut (aircraft 3's row is a disc centre while
    # it is silent, skipped). In RTL aircraft 3 loiters round its home, which the rig puts on the circle, and the
    # others pass it by its motion (the mission's `trigger: relative`, docs/design/decisions/relative-trigger.md;
    # seen as a static disc it was passed inside 2 r_c). The join before the cut keeps clear on fresh positions
    # (docs/design/decisions/arrival-stamps.md)
    if summary["fleet"]["separation_violations"]:
        hist = np.load(out / "history.npz")
        t, pos = hist["t_s"], hist["pos_m"]
        t_lost, t_taken = lost[0]["vehicle_time_s"], taken[0]["vehicle_time_s"]
        close = []
        for i in range(4):
            for j in range(i + 1, 4):
                d = np.hypot(*(pos[:, i] - pos[:, j]).T)
                if 2 in (i, j):
                    d[(t >= t_lost - 3.0) & (t <= t_taken)] = np.inf
                close += [(i + 1, j + 1, float(t[k]), float(d[k])) for k in np.flatnonzero(d < 2 * SAFETY_RADIUS_M)]
        pytest.fail(f"separation violation (link cut at {t_lost:.1f} s, RTL take-over at {t_taken:.1f} s): {close}")


def test_free_tracking_in_wind_and_turbulence_meets_the_acceptance(tmp_path):
    """The loiter mission's circle, fleet, wind and light turbulence without the tower: 120 vehicle seconds, the
    last 60 settled. The acceptance: zero violations, a settled path-error p95 of at most 10 m and a coordination
    error of at most 5° of spacing (docs/design/decisions/speed-law-spacing.md). Flown at ACCEPTANCE_SPEEDUP, and
    the loop must have kept up: the figures are then the field's."""
    import yaml

    mission = yaml.safe_load(MISSION.read_text())
    mission["obstacles"] = []
    mission["name"] = "loiter-no-tower"
    mission_path = tmp_path / "loiter_no_tower.yaml"
    mission_path.write_text(yaml.safe_dump(mission))
    summary, _ = fly_on_time(tmp_path / "run", 120.0, "--no-plots", mission=mission_path)
    assert_safe(summary)
    for a in summary["aircraft"]:
        assert a["avoidance_active_frac"] == 0.0
        assert a["path_error_samples"]["settled"] >= 0.9 * 60 * summary["control_rate_hz"]["target"]
        # nothing to avoid: every settled sample is free, and the two keys agree
        assert a["path_error_free_m"] == a["path_error_m"]
        assert a["path_error_free_m"]["p95"] <= PATH_ERROR_P95_MAX_M, a
        assert a["coordination_samples"]["settled"] >= 0.9 * 60 * summary["control_rate_hz"]["target"]
        assert a["coordination_error"]["max"] <= COORDINATION_MAX_W, a


def _without_gains(mission: dict) -> dict:
    for key in ("law", "k_theta", "k1", "k2", "k_c"):
        mission["field"].pop(key, None)
    return mission


def test_tracking_and_spacing_in_strong_wind_with_the_derived_gains(tmp_path):
    """The loiter circle without its tower in 10 m/s wind, the gains left to the derivation (mission/gains.py). No
    one ground speed flies every course there (the Aerosonde's 17.5..29.5 m/s: ≥ 27.5 downwind, ≤ 19.5 upwind), so
    the aircraft are spaced in time (station/phase.py): the acceptance's 10 m path-error p95 and 5° of spacing, the
    spacing measured in time (spacing_error: the phase, w's angle in calm)."""
    import yaml

    mission = _without_gains(yaml.safe_load(MISSION.read_text()))
    mission.update(name="loiter-wind-10", obstacles=[])
    mission["wind"]["speed_mps"] = 10.0
    mission_path = tmp_path / "loiter_wind_10.yaml"
    mission_path.write_text(yaml.safe_dump(mission))
    summary, _ = fly_on_time(tmp_path / "run", 180.0, "--no-plots", mission=mission_path)
    assert_safe(summary)
    fleet = summary["fleet"]
    assert fleet["path_error_free_p95_m"] <= PATH_ERROR_P95_MAX_M, fleet
    assert fleet["spacing_error_free_max"] <= COORDINATION_MAX_W, fleet
    # the w spacing swings with the ground speed: more than the time spacing, as the wind's profile makes it
    assert fleet["coordination_error_free_max"] > fleet["spacing_error_free_max"]


def test_the_derived_gains_fly_a_large_circle(tmp_path):
    """Eight Aerosondes on a 1,200 m circle (gains left out, so derived: k1 = k2 = R/d with d = 127 m): with the
    250 m loiter's gains the convergence distance would be 600 m and the aircraft would drift ~100 m off after
    engaging. The acceptance's 10 m and 5°, 0 violations."""
    import yaml

    radius_m, n = 1200.0, 8
    mission = _without_gains(yaml.safe_load(MISSION.read_text()))
    mission.update(name="circle-1200", obstacles=[])
    mission["path"]["radius_m"] = radius_m
    mission["vehicles"] = [{"sysid": i + 1, "type": "aerosonde",
                            "start": {"pos_m": [round(radius_m * math.sin(2 * math.pi * i / n), 3),
                                                round(radius_m * math.cos(2 * math.pi * i / n), 3)],
                                      "course_deg": -360.0 * i / n}} for i in range(n)]
    mission_path = tmp_path / "circle_1200.yaml"
    mission_path.write_text(yaml.safe_dump(mission))
    summary, _ = fly_on_time(tmp_path / "run", 180.0, "--no-plots", mission=mission_path,
                             sysids=list(range(1, n + 1)))
    assert_safe(summary)
    fleet = summary["fleet"]
    assert fleet["path_error_free_p95_m"] <= PATH_ERROR_P95_MAX_M, fleet
    assert fleet["coordination_error_free_max"] <= COORDINATION_MAX_W, fleet
