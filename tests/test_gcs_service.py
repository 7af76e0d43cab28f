"""Unit tests of the control loop (dscvf_gcs.station.loop.GroundStation) with a stand-in link (the `station`
fixture of conftest.py, fakes.FakeLink): what it sends, when it stops commanding, and that the watchdog releases a
stalled loop. The real link and rig are in test_gcs_sitl.py."""
import math
import threading
import time

import numpy as np
import pytest

from dscvf_gcs.station.laws import (
    BANK_CAP_MARGIN_DEG,
    HEADING_LOOP_TAU_S,
    SPEED_MARGIN_MPS,
    compass_course_deg,
    heading_setpoint_rad,
)
from dscvf_gcs.station.report import aircraft_summaries
from dscvf_gcs.supervisor import State
from fakes import engage_all


def test_heading_setpoint_realises_turn_rate():
    # θ_sp = θ + τ·u: a first-order loop θ̇ = (θ_sp − θ)/τ then turns at exactly u
    theta, u = 0.4, -0.12
    sp = float(heading_setpoint_rad(theta, u))
    assert (sp - theta) / HEADING_LOOP_TAU_S == pytest.approx(u)
    assert float(heading_setpoint_rad(3.1, 0.1)) == pytest.approx(3.1 + 0.25 - 2 * math.pi)


def test_loop_engages_uses_stricter_roll_limit_and_sends_compass_courses(station):
    st, link, events = station
    engage_all(st, link)
    assert all(c.modes == ["GUIDED"] for c in link.commanders.values())
    for _ in range(12):
        link.advance(0.1)
        st.step(time.monotonic())
    cmds = st.last_commands
    for i, s in enumerate(st.sysids):
        sent = link.commanders[s].courses
        assert sent, f"no course sent to {s}"
        course_deg, accel = sent[-1]
        # the autopilot's ROLL_LIMIT_DEG 35 is stricter than the profile's 40: the bank cap is inside 35° by the
        # margin, but never below the bank ū needs at the fastest airspeed (laws.autopilot_bank_cap_deg)
        cap_deg = math.degrees(math.atan(accel / 9.80665))
        v_max = st.live[i].airspeed_max_mps
        needed_deg = math.degrees(math.atan(math.tan(math.radians(35.0)) * v_max / (v_max + 3.0)))
        assert cap_deg == pytest.approx(min(35.0, max(35.0 - BANK_CAP_MARGIN_DEG, needed_deg)))
        assert needed_deg - 1e-9 <= cap_deg < 35.0
        assert 0.0 <= course_deg < 360.0
        # |u| <= ū (with the 35° limit) and the setpoint is the compass form of θ + τ·u
        u_bar = 9.80665 * math.tan(math.radians(35.0)) / (22.0 + 3.0)
        assert abs(cmds.turn_rate_cmd_rps[i]) <= u_bar * (1 + 1e-9)
        # the setpoint leads the measured course by τ·u, so never by more than τ·ū
        track_deg = float(compass_course_deg(link.tracks[s].course_rad_enu))
        lead_deg = abs((course_deg - track_deg + 180.0) % 360.0 - 180.0)
        assert lead_deg <= math.degrees(HEADING_LOOP_TAU_S * u_bar) + 1e-6
    # every step's setpoint goes to the commander, which alone applies the rate limits on the vehicle clock
    # (tests/test_link.py: test_course_rate_limits_hold_in_vehicle_time)
    assert len(link.commanders[1].courses) >= 12      # (the engaging step may send one more)


def test_takeover_stops_commanding_only_that_aircraft(station):
    st, link, events = station
    engage_all(st, link)
    link.advance(0.1)
    st.step(time.monotonic())
    link.tracks[2].mode = "FBWA"                 # a pilot's switch
    n2 = len(link.commanders[2].courses)
    for _ in range(30):
        link.advance(0.1)
        st.step(time.monotonic())
    assert st.supervisor.state(2) is State.TAKEN_OVER
    assert len(link.commanders[2].courses) == n2
    assert len(link.commanders[1].courses) > 1
    assert [(f["sysid"], f["mode"]) for k, f in events if k == "takeover"] == [(2, "FBWA")]
    st.release_all("test")
    assert link.commanders[2].modes == ["GUIDED"]                 # never handed back by us
    assert link.commanders[1].modes == ["GUIDED", "LOITER"]
    link.tracks[2].mode = "LOITER"                                # the pilot parks it later
    entry = {a["sysid"]: a for a in aircraft_summaries(st)}[2]
    assert (entry["final_mode"], entry["takeover_mode"], entry["state"]) == ("LOITER", "FBWA", "taken_over")


def test_watchdog_releases_a_stalled_loop(station):
    st, link, events = station
    engage_all(st, link)
    runner = threading.Thread(target=st.run, name="loop", daemon=True)
    runner.start()
    time.sleep(0.3)
    link.block.set()                             # the loop hangs inside a link call
    assert st.watchdog.tripped.wait(3.0)
    deadline = time.monotonic() + 5.0
    while not all(st.supervisor.state(s) is State.RELEASED for s in st.sysids):
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert all(c.modes[-1] == "LOITER" for c in link.commanders.values())
    assert st.stop_reason == "watchdog" and "stalled" in st.fatal
    assert any(k == "watchdog" for k, _ in events)
    link.block.clear()
    runner.join(timeout=5.0)
    assert not runner.is_alive()


def test_ground_speed_hold_raises_the_airspeed_of_a_slow_aircraft(station):
    st, link, events = station
    engage_all(st, link)
    sent = {s: [] for s in st.sysids}
    for s, c in link.commanders.items():
        c.set_airspeed = (lambda v, timeout_s=3.0, s=s: sent[s].append(v) or True)
    link.tracks[3].vn_mps *= 18.0 / 22.0          # aircraft 3 makes only 18 m/s over ground (a gust, say)
    link.tracks[3].ve_mps *= 18.0 / 22.0
    for _ in range(40):                           # 4 vehicle seconds
        link.advance(0.1)
        st.step(time.monotonic())
    time.sleep(0.2)                               # the airspeed transactions run on worker threads
    planned = st.setup.aircraft[0].airspeed_mps
    assert sent[3] and sent[3][-1] > planned + 2.0          # PI on V_g: asks for more than the wind triangle
    others = [v for s in (1, 2, 4) for v in sent[s][-1:]]
    assert all(v < sent[3][-1] for v in others)
    top = st.setup.aircraft[2].max_airspeed_mps
    assert max(sent[3]) <= top - SPEED_MARGIN_MPS + 1e-9    # inside AIRSPEED_MAX with the margin


def _move_radially(link, offsets_m):
    for sysid, offset_m in offsets_m.items():             # keeping the tangent course
        tr = link.tracks[sysid]
        r = math.hypot(tr.east_m, tr.north_m)
        tr.east_m *= (r + offset_m) / r
        tr.north_m *= (r + offset_m) / r


def _fly_offsets(st, link, offsets_m, from_engage):
    """Airspeeds sent in 1 vehicle second while aircraft fly radially offset from the circle: from the engage on,
    or after 3 steps on it."""
    if from_engage:
        _move_radially(link, offsets_m)
    engage_all(st, link)
    sent = {s: [] for s in st.sysids}
    for s, c in link.commanders.items():
        c.set_airspeed = (lambda v, timeout_s=3.0, s=s: sent[s].append(v) or True)
    if not from_engage:
        for _ in range(3):
            link.advance(0.1)
            st.step(time.monotonic())
        _move_radially(link, offsets_m)
    for _ in range(10):
        link.advance(0.1)
        st.step(time.monotonic())
    time.sleep(0.2)                               # the airspeed transactions run on worker threads
    return sent


def test_off_its_circle_an_aircraft_is_asked_for_the_ground_speed_of_its_track(station):
    """Progress feed-forward of the speed law: 40 m outside the 250 m circle the track is 16 % longer than the
    path, 25 m inside 10 % shorter, so the outer aircraft (both crosswind: the wind triangle adds 0.2 m/s) is asked
    for more airspeed and the inner one for less (with the ground-speed PI on top), both within AIRSPEED_MIN..MAX
    and the margin."""
    st, link, events = station
    sent = _fly_offsets(st, link, {2: 40.0, 4: -25.0}, from_engage=False)
    a = st.setup.aircraft[0]
    assert sent[2] and sent[2][-1] > a.airspeed_mps * 1.1        # V_g 22 m/s against a target of 25.5 m/s
    assert sent[4] and sent[4][-1] < a.airspeed_mps * 0.95       # ... and of 19.8 m/s
    assert max(sent[2]) <= a.max_airspeed_mps - SPEED_MARGIN_MPS + 1e-9
    assert min(sent[4]) >= a.min_airspeed_mps + SPEED_MARGIN_MPS - 1e-9


def test_an_aircraft_that_has_not_joined_its_path_gets_no_progress_feed_forward(station):
    """A join from the loiter loses no progress (w starts at the nearest point): off the circle from the engage
    on, never within r_c of f(w), aircraft 2 is asked for its crosswind cruise, not for the longer track's."""
    st, link, events = station
    sent = _fly_offsets(st, link, {2: 40.0}, from_engage=True)
    a = st.setup.aircraft[0]
    assert not st.live[1].joined and st.live[0].joined
    assert all(v < a.airspeed_mps * 1.05 for v in sent[2]), sent[2]


def test_sensed_discs_carry_ground_velocities_for_the_relative_trigger(station):
    """`trigger: relative` (field option) judges other aircraft by their motion: the service gives each sensed
    aircraft its ground velocity along the dead-reckoned course, and none to a stale one."""
    st, link, _ = station
    n = st.n
    pos = np.array([[0.0, 250.0], [250.0, 0.0], [0.0, -250.0], [-250.0, 0.0]])
    course = np.array([0.0, -np.pi / 2, np.pi, np.pi / 2])
    speed = np.array([22.0, 20.0, 24.0, 21.0])
    known = np.ones(n, bool)
    stale = np.array([False, False, True, False])
    turn = np.array([0.1, -0.2, 0.3, -0.25])
    controlled = np.array([True, False, False, False])
    sensed = st._sensed(pos, known, controlled, stale, np.zeros(n), np.full(n, np.nan), course, speed, turn)
    expect = speed[:, None] * np.stack([np.cos(course), np.sin(course)], axis=-1)
    expect[2] = 0.0
    assert np.allclose(sensed.vel_mps, expect)
    assert np.linalg.norm(sensed.vel_mps[0]) == pytest.approx(22.0)
    # the turn of an aircraft the GCS does not command (from its roll) goes with it; none for a commanded or a
    # stale one
    np.testing.assert_array_equal(sensed.turn_rate_rps, [0.0, -0.2, 0.0, -0.25])


def test_an_aircraft_loitering_toward_the_tower_is_engaged_only_once_it_can_turn_clear(station):
    """Engage gate: aircraft 1 as measured in the SITL, 138 m from the tower's centre heading toward it (course
    −23°): both its limit circles come within ENGAGE_LEAD_S of flight of the repulsive disc, so it is not taken
    over there (docs/design/decisions/engage-gate.md); on the far side of its loiter it is."""
    st, link, events = station
    tr = link.tracks[1]
    course = math.radians(-23.0)
    tr.east_m, tr.north_m, tr.course_rad_enu = 56.0, 244.0, course
    tr.vn_mps, tr.ve_mps = 22.0 * math.sin(course), 22.0 * math.cos(course)
    st.step(time.monotonic())
    time.sleep(0.2)
    assert st.supervisor.state(1) is State.WAITING
    deferred = [f for kind, f in events if kind == "engage_deferred" and f["sysid"] == 1]
    assert deferred and "tower" in deferred[0]["reason"]
    assert link.commanders[1].modes == []                      # not a single command to it
    assert all(st.supervisor.state(s) is not State.WAITING for s in (2, 3, 4))   # the others are engaged
    # a quarter of a (clockwise, 70 m) loiter later: at its top, flying east with the circle's traffic, 227 m from
    # the tower - a full turn clears it
    course = 0.0
    tr.east_m, tr.north_m, tr.course_rad_enu = 0.0, 320.0, course
    tr.vn_mps, tr.ve_mps = 22.0 * math.sin(course), 22.0 * math.cos(course)
    link.advance(0.1)
    st.step(time.monotonic())
    deadline = time.monotonic() + 5.0
    while st.supervisor.state(1) is not State.ENGAGED:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert link.commanders[1].modes == ["GUIDED"]


def test_the_tick_steps_on_fresh_positions_within_half_a_period(station):
    """_tick_due (the phase-aligned tick): nothing before the window next_tick ± half a period; inside it, a step
    as soon as every commanded aircraft has a position newer than the one the last step used and received inside
    the window; at the window's end a step regardless (a silent aircraft must not hold the others' control)."""
    st, link, events = station
    engage_all(st, link)
    link.advance(0.1)
    st.step(time.monotonic())
    used = dict(st._used_position_wall_s)
    assert set(used) == set(st.sysids)
    calls = []
    answer = {"fresh": False}

    def wait_for_positions(newer_than, timeout_s):
        calls.append((dict(newer_than), timeout_s))
        return answer["fresh"]
    link.wait_for_positions = wait_for_positions
    period = 1.0 / st.setup.rate_hz
    now = time.monotonic()
    assert not st._tick_due(now, next_tick=now + 0.6 * period)      # the window has not opened
    assert calls == []
    assert not st._tick_due(now, next_tick=now + 0.2 * period)      # open, positions not fresh yet
    newer_than, timeout_s = calls[-1]
    assert set(newer_than) == set(used)
    assert all(newer_than[s] >= used[s] for s in used)
    assert 0.0 < timeout_s <= 0.05 + 1e-9
    answer["fresh"] = True
    assert st._tick_due(now, next_tick=now + 0.2 * period)          # fresh: step now, 0.2 periods early
    n_calls = len(calls)
    answer["fresh"] = False
    assert st._tick_due(now, next_tick=now - 0.6 * period)          # the window has closed: step anyway
    assert len(calls) == n_calls
    del link.wait_for_positions                                      # a link that cannot wait: the fixed tick
    assert not st._tick_due(now, next_tick=now + 0.2 * period)
    assert st._tick_due(now, next_tick=now)


@pytest.mark.slow
def test_a_silent_aircraft_is_steered_blind_on_its_dead_reckoning_with_its_w_frozen(station):
    """Telemetry of aircraft 3 stops (its downlink; the uplink may work): the GCS keeps steering it on the
    steered hypothesis of silent.py - course setpoints that follow the circle, not the one it held - while its w
    stays frozen for the consensus (R11) and the others avoid the disc covering both hypotheses."""
    st, link, events = station
    engage_all(st, link)
    for _ in range(3):
        link.advance(0.1)
        st.step(time.monotonic())
    cmd3 = link.commanders[3]
    held_before = cmd3.held_course_deg
    link.tracks[3].last_position_wall_s = time.time() - 2.0          # 2 s without a position
    w3 = float(st.memory.w[2])
    n_before = len(cmd3.courses)
    for _ in range(40):
        time.sleep(0.1)
        stamp = link.tracks[3].last_position_wall_s, link.tracks[3].time_boot_ms
        link.advance(0.1)
        link.tracks[3].last_position_wall_s, link.tracks[3].time_boot_ms = stamp     # it stays silent
        st.step(time.monotonic())
    assert st.supervisor.state(3) is State.STALE
    assert any(k == "blind_steering" and f["sysid"] == 3 for k, f in events)
    assert float(st.memory.w[2]) == w3                               # frozen for the others' consensus
    blind = cmd3.courses[n_before:]
    assert len(blind) >= 5
    turned_deg = abs((blind[-1][0] - held_before + 180.0) % 360.0 - 180.0)
    # ~4 s along a 250 m circle at ~22 m/s: the path turns ~20 deg; the held course would not have
    assert turned_deg > 5.0, (held_before, blind[-1][0])
    lv = st.live[2]
    pos, _, _ = lv.silent.steered(lv.silent._steer[0])
    path_pts = np.array([st.setup.paths[0].f(np.array(w)) for w in np.linspace(0, 2 * np.pi, 721)])
    assert np.min(np.hypot(*(path_pts - pos).T)) < 15.0             # the steered hypothesis is on the circle
    # the others avoid a disc that holds the steered state and the held-course one
    c, r = lv.silent.disc(lv.silent._steer[0])
    assert np.hypot(*(pos - c)) <= r + 1e-9
    # against the tower (guard on: the true r_c) its r_c has grown with the hypothesis, up to the lag margin
    static = st.static_radius_step_m
    assert st.safety_radius_m[2] < static[2] <= st.field_radius_m[2]
    np.testing.assert_array_equal(static[[0, 1, 3]], st.safety_radius_m[[0, 1, 3]])


def test_an_aircraft_flying_against_its_path_is_engaged_only_once_its_loiter_turns_it_with_the_traffic(station):
    """Engage gate, join heading: aircraft 3 loiters far from the tower but flies against the clockwise circle
    (course 180° off the path's direction): it is not taken over until its course is within JOIN_COURSE_MAX_DEG
    (60°) of the path's; at 75° off it still waits, at 45° it is engaged."""
    st, link, events = station
    tr = link.tracks[3]
    tangent = math.atan2(*reversed(st.setup.paths[0].df(np.array(st.w_star[2])).tolist()))   # at its spawn point

    def fly(off_deg):
        course = tangent + math.radians(off_deg)
        tr.course_rad_enu = course
        tr.vn_mps, tr.ve_mps = 22.0 * math.sin(course), 22.0 * math.cos(course)
        link.advance(0.1)
        st.step(time.monotonic())
        time.sleep(0.2)

    fly(180.0)
    assert st.supervisor.state(3) is State.WAITING
    deferred = [f for kind, f in events if kind == "engage_deferred" and f["sysid"] == 3]
    assert deferred and "off its path's direction" in deferred[0]["reason"]
    assert link.commanders[3].modes == []
    assert all(st.supervisor.state(s) is not State.WAITING for s in (1, 2, 4))   # the others are engaged
    fly(-75.0)
    assert st.supervisor.state(3) is State.WAITING and link.commanders[3].modes == []
    assert len([1 for kind, f in events if kind == "engage_deferred" and f["sysid"] == 3]) == 1   # one per wait
    fly(-45.0)
    deadline = time.monotonic() + 5.0
    while st.supervisor.state(3) is not State.ENGAGED:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert link.commanders[3].modes == ["GUIDED"]


def test_status_nearest_column_is_the_closest_clearance_to_an_aircraft_or_obstacle():
    """The live table's 'nearest' (station/report.py nearest_labels): distance minus both safety radii to the closest
    other aircraft, or minus the obstacle's radius and its own r_c to the closest obstacle; '-' for an unheard one."""
    from types import SimpleNamespace

    from dscvf_gcs.station.report import nearest_labels
    setup = SimpleNamespace(obstacle_center_m=[[100.0, 0.0]], obstacle_radius_m=[40.0], obstacle_names=["tower"])
    pos = np.array([[0.0, 0.0], [30.0, 0.0], [95.0, 60.0], [500.0, 500.0]])
    known = np.array([True, True, True, False])
    labels = nearest_labels(pos, known, np.full(4, 10.0), setup, [1, 2, 3, 4])
    assert labels == ["#2 10 m", "#1 10 m", "tower 10 m", "-"]     # 3: 60.2 - 40 - 10 to the tower, 68 m to 2


def test_towers_are_judged_against_the_true_safety_radius_only_with_the_guard(station):
    """station/laws.py static_safety_radius_m: with `guard: towers` (the shipped missions) the field sees each tower's
    r_Q with the aircraft's own r_c; without the guard, with r_c + V_ground,max·TRACKING_LAG_S like every disc. The
    discs of other aircraft keep the lag margin either way."""
    import dataclasses

    from dscvf_gcs.station.laws import TRACKING_LAG_S, static_safety_radius_m
    st, _, _ = station
    assert st.setup.options.guard == "towers+aircraft"
    np.testing.assert_array_equal(st.static_radius_m, st.safety_radius_m)
    lag = np.array([a.safety_radius_m + (a.airspeed_mps + st.setup.wind_speed_mps) * TRACKING_LAG_S
                    for a in st.setup.aircraft])
    np.testing.assert_allclose(st.field_radius_m, lag)
    assert np.all(st.field_radius_m > st.safety_radius_m + 30.0)       # the lag margin: 25 m/s x 1.5 s
    off = dataclasses.replace(st.setup.options, guard="off")
    np.testing.assert_array_equal(static_safety_radius_m(st.safety_radius_m, st.field_radius_m, off),
                                  st.field_radius_m)
    both = dataclasses.replace(st.setup.options, guard="towers+aircraft")
    np.testing.assert_array_equal(static_safety_radius_m(st.safety_radius_m, st.field_radius_m, both),
                                  st.safety_radius_m)


def test_the_separation_guard_carries_the_stations_lag_in_its_pair_margin():
    """guard: aircraft takes the true r_c (its margin (v_i + v_j)·(dt + lag) is the lag allowance): the station
    raises separation_lag_s to TRACKING_LAG_S, never lowers a larger one; the tower guard's tower_lag_s is raised to
    GUARD_LAG_S the same way; a guard that is off is left alone."""
    from dscvf_gcs.field import FieldOptions
    from dscvf_gcs.station.laws import GUARD_LAG_S, TRACKING_LAG_S, separation_options
    assert separation_options(FieldOptions(guard="aircraft")).separation_lag_s == TRACKING_LAG_S
    assert separation_options(FieldOptions(guard="aircraft")).tower_lag_s == 0.0
    both = separation_options(FieldOptions(guard="towers+aircraft", separation_lag_s=3.0, tower_lag_s=2.0))
    assert (both.separation_lag_s, both.tower_lag_s) == (3.0, 2.0)
    towers = separation_options(FieldOptions(guard="towers"))
    assert (towers.separation_lag_s, towers.tower_lag_s) == (0.0, GUARD_LAG_S)
    off = FieldOptions(guard="off")
    assert separation_options(off) is off


def test_the_speed_law_stays_inside_the_autopilots_airspeed_range():
    """AIRSPEED_MAX read from the autopilot below the profile's 30 m/s: the speed setpoints stay SPEED_MARGIN_MPS
    inside it (a setpoint outside AIRSPEED_MIN..MAX FAILS on ArduPlane), not inside the profile's range."""
    from dscvf_gcs.mission import load_plan
    from dscvf_gcs.station.loop import GroundStation
    from dscvf_gcs.station.setup import setup_from_plan
    from fakes import LOITER_MISSION, FakeLink

    setup = setup_from_plan(load_plan(LOITER_MISSION))
    link = FakeLink(setup)
    link.commanders[1].params = {**link.commanders[1].params, "AIRSPEED_MAX": 23.0}
    st = GroundStation(setup, link, lambda kind, **f: None, duration_s=None, clock_rate_hint=1.0,
                       watchdog_wall_s=5.0)
    try:
        st.prepare(wait_wall_s=0.1)
        assert (st.live[0].airspeed_min_mps, st.live[0].airspeed_max_mps) == (17.0, 23.0)
        assert st.live[1].airspeed_max_mps == setup.aircraft[1].max_airspeed_mps
        engage_all(st, link)
        track = link.vehicle(1)
        for k in range(40):                            # a ground speed far below the target: the law pushes up
            link.advance(0.5)
            st.live[0].t_now_s = 0.5 * (k + 1)
            st._schedule_speed(0, track, track.course_rad_enu, 10.0, 35.0)
            deadline = time.monotonic() + 2.0
            while st.live[0].speed_in_flight and time.monotonic() < deadline:
                time.sleep(0.005)
        speeds = link.commanders[1].airspeeds
        assert speeds and max(speeds) == pytest.approx(23.0 - SPEED_MARGIN_MPS)
    finally:
        st.watchdog.stop()
        st._workers.shutdown(wait=True)
