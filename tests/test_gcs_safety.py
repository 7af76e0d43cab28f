"""Safety review of the ground station (engage, take-over, release, bad input): each test failed before its fix.

Unit tests of GroundStation use the stand-in link (the `station` fixture, fakes.FakeLink); the PX4 engagement and
the course rate limits run through the real FleetLink and a scripted pymavlink peer (fakes.FakePlane) over loopback
UDP; the repeated Ctrl-C runs the real `dscvf-gcs` process against the real JSBSim rig.
"""
import math
import os
import signal
import threading
import time

import numpy as np
import pytest

from dscvf_gcs.link import FleetLink, mav
from dscvf_gcs.link.px4 import PX4Commander
from dscvf_gcs.mission import load_plan
from dscvf_gcs.station.loop import GroundStation
from dscvf_gcs.station.setup import setup_from_plan
from dscvf_gcs.supervisor import State, SupervisionLimits
from fakes import LOITER_MISSION as MISSION
from fakes import ORIGIN, FakeLink, FakePlane, engage_all, wait_for


def spawn(sysid: int) -> dict:
    """FakePlane keywords for aircraft `sysid` of loiter.yaml at its start on the circle, flying the clockwise
    circle's direction (the engage gate takes an aircraft over only while it flies with its path's traffic)."""
    east_m, north_m, compass_deg = {1: (0.0, 250.0, 90.0), 2: (250.0, 0.0, 180.0), 3: (0.0, -250.0, 270.0),
                                    4: (-250.0, 0.0, 0.0)}[sysid]
    lat = ORIGIN[0] + math.degrees(north_m / 6371000.0)
    lon = ORIGIN[1] + math.degrees(east_m / 6371000.0 / math.cos(math.radians(ORIGIN[0])))
    return dict(lat_deg=lat, lon_deg=lon, course_deg=compass_deg)

PX4_LOITER = (4 << 16) | (3 << 24)          # AUTO.LOITER: main 4, sub 3
PX4_OFFBOARD = 6 << 16


def wait_until(predicate, timeout_s=5.0):
    return wait_for(predicate, timeout_s, poll_s=0.01)


def kinds(events):
    return [k for k, _ in events]


# ------------------------------------------------------------------------------------------------ engagement
def test_nothing_is_engaged_once_the_release_has_begun(station):
    st, link, events = station
    link.tracks[4].alt_rel_m = 5.0                      # still climbing out: not eligible
    airborne = [1, 2, 3]
    st.step(time.monotonic())
    assert wait_until(lambda: all(st.supervisor.state(s) is State.ENGAGED for s in airborne))
    assert st.supervisor.state(4) is State.WAITING
    st.release_all("test")
    link.tracks[4].alt_rel_m = 100.0                    # airborne now, but the GCS is handing back
    for _ in range(5):
        link.advance(0.1)
        st.step(time.monotonic())                       # e.g. a stalled step finishing after the watchdog
    st._engage(3, 4)                                    # an engagement queued before the release, run late
    st._workers.shutdown(wait=True)
    assert link.commanders[4].modes == []               # never put into GUIDED
    assert st.supervisor.state(4) is not State.ENGAGED
    assert all(link.commanders[s].modes[-1] == "LOITER" for s in airborne)


@pytest.mark.parametrize("mode", ["FBWA", "MANUAL", "RTL", "QLAND", "TAKEOFF", "AUTO.RTL", "POSCTL"])
def test_never_engaged_out_of_a_pilot_failsafe_or_landing_mode(station, mode):
    st, link, events = station
    link.tracks[2].mode = mode                          # a pilot flies it, or its own failsafe brings it home
    for _ in range(5):
        link.advance(0.1)
        st.step(time.monotonic())
    assert wait_until(lambda: all(st.supervisor.state(s) is State.ENGAGED for s in (1, 3, 4)))
    assert st.supervisor.state(2) is State.WAITING and f"mode {mode}" in st.supervisor.aircraft[2].reason
    assert link.commanders[2].modes == []
    link.tracks[2].mode = "LOITER"                      # handed over by the operator: engaged
    st.step(time.monotonic())
    assert wait_until(lambda: st.supervisor.state(2) is State.ENGAGED)


def test_release_racing_an_engagement_ends_in_loiter(station):
    st, link, events = station
    gate = threading.Event()
    cmd = link.commanders[1]
    plain_set_mode = cmd.set_mode

    def slow_set_mode(mode, timeout_s=5.0):             # GUIDED lands only after the release's LOITER
        if mode == "GUIDED":
            gate.wait(5.0)
        return plain_set_mode(mode, timeout_s)

    cmd.set_mode = slow_set_mode
    st.step(time.monotonic())
    assert wait_until(lambda: all(st.supervisor.state(s) is State.ENGAGED for s in (2, 3, 4)))
    assert st.supervisor.state(1) is State.ENGAGING
    st.release_all("test")
    gate.set()
    st._workers.shutdown(wait=True)
    assert link.tracks[1].mode == "LOITER", cmd.modes
    assert cmd.modes[-1] == "LOITER"
    assert "engage_after_release" in kinds(events)


def test_a_failed_setpoint_after_guided_still_engages_and_hands_back(station):
    st, link, events = station

    def refuse(alt_rel_m, timeout_s=3.0):
        raise ValueError("alt_rel_m must be > 0 metres above home")

    link.commanders[1].set_altitude = refuse
    engage_all(st, link)                                # was left WAITING in GUIDED, retried, then FAILED
    assert link.commanders[1].modes == ["GUIDED"]
    assert [f["sysid"] for k, f in events if k == "setpoints_failed"] == [1]
    st.release_all("test")
    assert link.tracks[1].mode == "LOITER"


def test_an_engagement_confirmed_too_late_is_handed_back():
    setup = setup_from_plan(load_plan(MISSION))
    link = FakeLink(setup)
    cmd = link.commanders[2]
    plain_set_mode = cmd.set_mode

    def late(mode, timeout_s=5.0):                      # the mode changes, but the heartbeat came too late
        ok = plain_set_mode(mode, timeout_s)
        return ok if mode != "GUIDED" else False

    cmd.set_mode = late
    st = GroundStation(setup, link, lambda kind, **f: None, duration_s=None, watchdog_wall_s=0.5,
                       limits=SupervisionLimits(engage_attempts=1))
    try:
        st.prepare(wait_wall_s=0.1)
        st.step(time.monotonic())
        assert wait_until(lambda: st.supervisor.state(2) is State.FAILED)
        assert link.tracks[2].mode == "GUIDED"          # in GUIDED, uncommanded
        st.release_all("test")
        assert link.tracks[2].mode == "LOITER"          # ... but handed back with the others
        assert all(link.tracks[s].mode == "LOITER" for s in st.sysids)
    finally:
        st.watchdog.stop()
        st._workers.shutdown(wait=True)


# ------------------------------------------------------------------------------------------------ hand-back
def test_a_failing_event_sink_does_not_stop_the_hand_back():
    setup = setup_from_plan(load_plan(MISSION))
    link = FakeLink(setup)
    disk_full = threading.Event()

    def sink(kind, **fields):
        if disk_full.is_set():
            raise OSError(28, "No space left on device")

    st = GroundStation(setup, link, sink, duration_s=None, watchdog_wall_s=0.5)
    try:
        st.prepare(wait_wall_s=0.1)
        engage_all(st, link)
        disk_full.set()
        for _ in range(3):
            link.advance(0.1)
            st.step(time.monotonic())                   # events raise inside the step: it still runs
        st.release_all("test")
        assert all(link.tracks[s].mode == "LOITER" for s in st.sysids)
        assert all(st.supervisor.state(s) is State.RELEASED for s in st.sysids)
    finally:
        st.watchdog.stop()
        st._workers.shutdown(wait=True)


def test_a_second_ctrl_c_does_not_cut_the_release_short(station):
    st, link, events = station
    engage_all(st, link)
    for c in link.commanders.values():
        plain_release = c.release
        c.release = (lambda timeout_s=5.0, f=plain_release: time.sleep(0.6) or f(timeout_s))
    main = threading.main_thread().ident
    timer = threading.Timer(0.2, signal.pthread_kill, args=(main, signal.SIGINT))   # Ctrl-C during the join
    escaped = None
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        timer.start()
        try:
            st.release_all("sigint")
        except KeyboardInterrupt as exc:
            escaped = exc
    finally:
        timer.join()
        signal.signal(signal.SIGINT, old)
    assert escaped is None
    assert all(st.supervisor.state(s) is State.RELEASED for s in st.sysids)
    assert all(link.tracks[s].mode == "LOITER" for s in st.sysids)
    assert "interrupt_ignored" in kinds(events)


def test_an_aircraft_silent_for_too_long_is_handed_back_blind(station):
    st, link, events = station
    engage_all(st, link)
    limits = st.supervisor.limits
    silent = link.tracks[3]

    def advance_all_but_3(dt_s):
        for s, t in link.tracks.items():
            if s != 3:
                t.time_boot_ms += int(round(dt_s * 1000))
                t.last_position_wall_s = time.time()

    for _ in range(3):
        advance_all_but_3(0.1)
        st.step(time.monotonic())
    silent.last_position_wall_s = time.time() - 0.5 * limits.release_stale_after_s   # silent, not for long
    advance_all_but_3(0.1)
    st.step(time.monotonic())
    st.step(time.monotonic())
    assert st.supervisor.state(3) is State.STALE and link.commanders[3].modes == ["GUIDED"]   # held (R11)
    silent.last_position_wall_s = time.time() - 1.5 * limits.release_stale_after_s   # and now far too long
    advance_all_but_3(0.1)
    st.step(time.monotonic())
    assert wait_until(lambda: st.supervisor.state(3) is State.RELEASED)
    assert link.commanders[3].modes == ["GUIDED", "LOITER"]
    assert [f["sysid"] for k, f in events if k == "stale_release"] == [3]
    silent.last_position_wall_s = time.time()            # telemetry back: never re-engaged silently
    for _ in range(5):
        link.advance(0.1)
        st.step(time.monotonic())
    assert st.supervisor.state(3) is State.RELEASED and link.commanders[3].modes == ["GUIDED", "LOITER"]
    assert all(st.supervisor.state(s) is State.ENGAGED for s in (1, 2, 4))
    st.release_all("test")
    assert link.commanders[3].modes == ["GUIDED", "LOITER"]     # handed back once


def test_an_aircraft_not_commanded_with_old_data_is_a_growing_disc_at_its_last_position(station, monkeypatch):
    st, link, events = station
    engage_all(st, link)
    link.advance(0.1)
    st.step(time.monotonic())
    link.tracks[2].mode = "FBWA"                        # a pilot has it ...
    link.tracks[2].roll_rad = math.radians(30.0)        # ... turning
    link.advance(0.1)
    st.step(time.monotonic())
    assert st.supervisor.state(2) is State.TAKEN_OVER
    seen = []
    real_step = st.fld.dscvf_step
    monkeypatch.setattr(st.fld, "dscvf_step", lambda *a: seen.append(a[4]) or real_step(*a))
    age_s = 20.0
    link.advance(0.1)
    last = link.tracks[2]
    last.last_position_wall_s = time.time() - age_s     # ... and its telemetry stopped 20 s ago
    st.step(time.monotonic())
    sensed = seen[-1]
    k = int(np.flatnonzero(sensed.priority == 1)[0])
    a = st.setup.aircraft[1]
    v_max = a.max_airspeed_mps + st.setup.wind_speed_mps
    assert not sensed.cooperative[k]
    assert sensed.radius_m[k] >= a.safety_radius_m + v_max * (age_s - 0.5)    # everywhere it can be by now
    assert np.allclose(sensed.pos_m[k], (last.east_m, last.north_m))           # not extrapolated 20 s on an arc


@pytest.mark.timeout(20)
def test_a_signal_handler_may_record_an_event_while_the_main_thread_records_one(tmp_path):
    import json

    from dscvf_gcs.recorder import RunRecorder

    rec = RunRecorder(tmp_path / "run")
    old = signal.signal(signal.SIGUSR1, lambda signum, frame: rec.event("signal", signal="SIGUSR1"))
    try:
        with rec._lock:                                  # the main thread is inside event() ...
            os.kill(os.getpid(), signal.SIGUSR1)         # ... when Ctrl-C's handler records (deadlocked)
            time.sleep(0.05)
        rec.event("after")
    finally:
        signal.signal(signal.SIGUSR1, old)
        rec.close()
    lines = [json.loads(x) for x in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert [e["event"] for e in lines] == ["signal", "after"]


# ------------------------------------------------------------------------------------------------ bad input
def test_one_aircraft_with_absurd_telemetry_does_not_stop_the_others(station):
    st, link, events = station
    engage_all(st, link)
    for _ in range(3):
        link.advance(0.1)
        st.step(time.monotonic())
    n2 = len(link.commanders[2].courses)
    n1 = len(link.commanders[1].courses)
    w2 = float(st.memory.w[1])
    link.tracks[2].east_m = math.nan                    # one absurd sample the decoders did not catch
    for _ in range(10):
        link.advance(0.1)
        st.step(time.monotonic())                       # raised ValueError (robots.pos_m) for the whole fleet
    assert len(link.commanders[2].courses) == n2        # the bad one is not commanded ...
    assert float(st.memory.w[1]) == w2                  # ... its w is held (R11)
    assert len(link.commanders[1].courses) >= n1 + 10   # the others fly on
    rejected = [f for k, f in events if k == "telemetry_rejected"]
    assert [f["sysid"] for f in rejected] == [2]        # named, once (repeats are rate limited)
    assert "east_m" in rejected[0]["reason"]
    link.tracks[2].east_m = float(st.setup.paths[0].f(np.array(st.w_star[1]))[0])
    for _ in range(3):
        link.advance(0.1)
        st.step(time.monotonic())
    assert len(link.commanders[2].courses) > n2         # good data again: commanded again
    assert st.supervisor.state(2) is State.ENGAGED


def test_a_failing_step_is_skipped_and_only_a_persistent_failure_is_fatal(station):
    st, link, events = station
    engage_all(st, link)
    real_step = st.step
    failures = {"left": 3}

    def flaky_step(now):
        link.advance(0.1)
        if failures["left"] != 0:
            failures["left"] -= 1
            raise ValueError("absurd input")
        real_step(now)

    st.step = flaky_step
    runner = threading.Thread(target=st.run, name="loop", daemon=True)
    runner.start()
    assert wait_until(lambda: st.iterations >= 5, 5.0)  # three failed steps, then the loop went on
    assert runner.is_alive() and st.fatal is None
    assert kinds(events).count("step_failed") == 1 and "step_recovered" in kinds(events)
    failures["left"] = -1                               # from now on every step fails
    runner.join(timeout=5.0)
    assert not runner.is_alive()
    assert st.stop_reason == "fatal" and "control step failing" in st.fatal
    assert not st.watchdog.tripped.is_set()             # a failing loop is not reported as a stalled one
    assert all(link.tracks[s].mode == "LOITER" for s in st.sysids)


def test_service_passes_the_vehicle_time_with_the_course(station):
    st, link, events = station
    engage_all(st, link)
    for _ in range(11):
        link.advance(0.1)
        st.step(time.monotonic())
    times = link.commanders[1].vehicle_times_s
    assert times and all(t is not None for t in times)
    assert times[-1] == link.tracks[1].time_boot_ms * 1e-3   # the stamp of the sample the course is made of
    assert times[-1] - times[-11] == pytest.approx(1.0)      # 10 steps of 0.1 vehicle s


def test_a_flight_that_cannot_start_still_writes_its_summary(tmp_path):
    import json

    from dscvf_gcs.recorder import RunRecorder
    from dscvf_gcs.station.flight import FlightOptions, run_mission

    setup = setup_from_plan(load_plan(MISSION))
    recorder = RunRecorder(tmp_path / "run")
    opts = FlightOptions(mission_path=str(MISSION), connect=["udpin:127.0.0.1:99999"], duration_s=10.0,
                         plots=False, status=False)
    try:
        code = run_mission(setup, recorder, opts, threading.Event())
    finally:
        recorder.close()
    assert code == 2                                 # a SetupError: the user's to fix, named in the message
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stop_reason"] == "fatal" and "99999" in summary["fatal"]
    assert summary["mission"] == setup.name and summary["sim_time_s"] == 0.0
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events if e["event"] == "fatal"] == ["fatal"]


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_an_unsupported_autopilot_is_left_alone_and_the_rest_flies(tmp_path):
    link = FleetLink(["udpin:127.0.0.1:0"], str(tmp_path / "fleet.tlog"))
    link.start()
    port = link.local_ports()[0]
    odd = FakePlane(port, sysid=1, autopilot=mav.MAV_AUTOPILOT_GENERIC, custom_mode=12, **spawn(1)).start()
    plane = FakePlane(port, sysid=2, custom_mode=12, **spawn(2)).start()          # an ArduPlane in LOITER
    setup = setup_from_plan(load_plan(MISSION))
    events = []
    st = GroundStation(setup, link, lambda kind, **f: events.append((kind, f)), duration_s=None)
    try:
        assert link.wait_for_vehicles({1, 2}, 5.0) == {1, 2}
        st.prepare(wait_wall_s=1.0)                     # raised CommandRefused for sysid 1: nothing flew
        refused = [f for k, f in events if k == "vehicle_refused"]
        assert [f["sysid"] for f in refused] == [1] and "only ArduPilot" in refused[0]["reason"]
        assert wait_until(lambda: link.vehicle(2).has_position)
        deadline = time.monotonic() + 10.0
        while st.supervisor.state(2) is not State.ENGAGED:
            assert time.monotonic() < deadline, events
            st.step(time.monotonic())
            time.sleep(0.1)
        assert st.supervisor.state(1) is State.WAITING
        assert not odd.commands(mav.MAV_CMD_DO_SET_MODE)
    finally:
        st.release_all("test")
        st.watchdog.stop()
        st._workers.shutdown(wait=True)
        odd.stop()
        plane.stop()
        link.close()


# ------------------------------------------------------------------------------------------------ PX4
@pytest.fixture()
def px4_link(tmp_path):
    gcs = FleetLink(["udpin:127.0.0.1:0"], str(tmp_path / "fleet.tlog"), course_rate_clock="vehicle")
    gcs.start()
    plane = FakePlane(gcs.local_ports()[0], sysid=1, autopilot=mav.MAV_AUTOPILOT_PX4, custom_mode=PX4_LOITER,
                     **spawn(1)).start()
    assert gcs.wait_for_vehicles({1}, 5.0) == {1}
    assert wait_until(lambda: gcs.vehicle(1).has_position and gcs.vehicle(1).mode == "AUTO.LOITER")
    yield gcs, plane
    plane.stop()
    gcs.close()


@pytest.mark.slow
@pytest.mark.timeout(60)
@pytest.mark.parametrize("guided_course", [True, False], ids=["guided-course", "offboard"])
def test_px4_aircraft_stays_engaged_and_is_handed_back(px4_link, guided_course):
    """GUIDED is Guided Course (steered by GUIDED_CHANGE_HEADING) on a firmware that has it, else OFFBOARD (steered
    by a streamed position target): either way the aircraft stays engaged and is handed back to AUTO.LOITER."""
    link, plane = px4_link
    if not guided_course:
        plane.denied_modes.add((4 << 16) | (19 << 24))
    setup = setup_from_plan(load_plan(MISSION))          # sysids 1..4; only 1 is flying (a PX4)
    events = []
    st = GroundStation(setup, link, lambda kind, **f: events.append((kind, f)), duration_s=None,
                       watchdog_wall_s=2.0)
    try:
        st.prepare(wait_wall_s=0.5)
        deadline = time.monotonic() + 15.0
        while st.supervisor.state(1) is not State.ENGAGED:
            assert time.monotonic() < deadline, events
            st.step(time.monotonic())
            time.sleep(0.1)
        assert link.vehicle(1).mode == ("AUTO.GUIDED_COURSE" if guided_course else "OFFBOARD")
        plane.received.clear()
        for _ in range(20):                             # 2 s of control
            st.step(time.monotonic())
            time.sleep(0.1)
        assert st.supervisor.state(1) is State.ENGAGED, [e for e in events if e[0] == "takeover"]
        assert "takeover" not in kinds(events)
        if guided_course:
            assert plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING)
            assert not plane.of_type("SET_POSITION_TARGET_GLOBAL_INT")
        else:
            assert len(plane.of_type("SET_POSITION_TARGET_GLOBAL_INT")) >= 10   # streamed (PX4 wants >= 2 Hz)
        st.release_all("test")
        release = [f for k, f in events if k == "release"]
        assert [(f["sysid"], f["confirmed"], f["final_mode"]) for f in release] == [(1, True, "AUTO.LOITER")]
        assert plane.custom_mode == PX4_LOITER
    finally:
        st.watchdog.stop()
        st._workers.shutdown(wait=True)


@pytest.mark.timeout(30)
def test_px4_commander_takes_rate_clock_and_forwards_vehicle_time(px4_link):
    link, plane = px4_link
    with pytest.raises(ValueError, match="rate_clock"):
        PX4Commander(link, 1, rate_clock="gps")
    assert PX4Commander(link, 1, rate_clock="wall").rate_clock == "wall"
    cmd = link.commander(1)
    assert cmd.rate_clock == "vehicle"
    plane.received.clear()

    def headings():
        return len(plane.commands(mav.MAV_CMD_GUIDED_CHANGE_HEADING))

    cmd.send_course(90.0, 5.0, vehicle_time_s=500.0)    # AUTO.LOITER: Guided Course (GUIDED_CHANGE_HEADING)
    assert wait_until(lambda: headings() == 1)
    cmd.send_course(90.0, 5.0, vehicle_time_s=500.5)    # same course, 0.5 vehicle s later: not due
    cmd.send_course(90.0, 5.0, vehicle_time_s=501.2)    # keep-alive due on the VEHICLE clock (1 s)
    assert wait_until(lambda: headings() == 2)
    cmd.send_course(100.0, 5.0, vehicle_time_s=501.19)  # a new course, the caller's clock a little back (jitter
    time.sleep(0.3)                                     # of its latency estimate): still within the 0.2 s minimum
    assert headings() == 2                              # (it used to count as a reboot and send at once)
    cmd.send_course(100.0, 5.0, vehicle_time_s=501.45)  # 0.25 s after the last send: due
    assert wait_until(lambda: headings() == 3)
    cmd.send_course(100.0, 5.0, vehicle_time_s=20.0)    # the vehicle clock restarted (a reboot): due at once
    assert wait_until(lambda: headings() == 4)


# ------------------------------------------------------------------------------------------------ the real rig
@pytest.mark.sitl
@pytest.mark.slow
def test_repeated_ctrl_c_still_releases_every_aircraft(tmp_path):
    import gcs_process as gcs

    out = tmp_path / "run"
    proc = gcs.start_gcs(out, "--duration", "600")
    try:
        gcs.wait_events(out, proc, gcs.all_engaged)
        time.sleep(1.0)
        os.kill(proc.pid, signal.SIGINT)                # Ctrl-C ...
        gcs.wait_events(out, proc, lambda ev: any(e["event"] == "release_all" for e in ev), timeout_wall_s=10)
        os.kill(proc.pid, signal.SIGINT)                # ... and again, impatiently, during the hand-back
        time.sleep(0.05)
        os.kill(proc.pid, signal.SIGTERM)
        rc, _, err = gcs.finish(proc)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert rc == 0, err[-3000:]
    events = gcs.read_events(out)
    released = {e["sysid"]: e for e in events if e["event"] == "release"}
    assert set(released) == set(gcs.SYSIDS) and all(e["confirmed"] for e in released.values()), released
    assert [e["event"] for e in events].count("signal_ignored") >= 1
    summary = gcs.load_summary(out)
    assert summary["stop_reason"] == "sigint"
    assert all(a["final_mode"] == "LOITER" for a in summary["aircraft"])
    gcs.assert_run_folder(out)
    assert gcs.sitl_pid_gone(events)
