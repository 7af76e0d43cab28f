"""The silent-aircraft disc (dscvf_gcs/silent.py) against the real JSBSim Aerosonde and the rig's autopilot.

The claim of the model: an aircraft the GCS was steering, whose telemetry stops, stays inside the disc the others
avoid — while it flies its last course and airspeed setpoints, and, if its own GCS failsafe fires, on RTL too — and
that disc is far smaller than the blind bound r_c + v_max·age it replaces.
"""
import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("JSBSIM_DEBUG", "0")

from dscvf_gcs.field.physics import G_MPS2 as G  # noqa: E402
from dscvf_gcs.silent import Failsafe, SilentTrack, covering_disc  # noqa: E402
from sim.rig.vehicle import SimVehicle, load_profile  # noqa: E402

ROLL_LIMIT_DEG = 40.0
TAU_S = 2.5                      # station/laws.py HEADING_LOOP_TAU_S
WIND = {"speed_mps": 5.0, "from_deg": 270.0, "turbulence": "light", "seed": 7}
WIND_ENU = np.array([5.0, 0.0])  # from the west: the air moves east


def fly_guided(course_deg, airspeed_mps, seconds, wind=WIND):
    v = SimVehicle(load_profile("aerosonde"), 1, -35.36, 149.16, 584.0, 0.0, 0.0, 100.0, course_deg, wind=wind)
    v.autopilot.set_mode("GUIDED")
    v.autopilot.guided_course(course_deg % 360.0, G * math.tan(math.radians(ROLL_LIMIT_DEG)))
    v.autopilot.guided_speed(airspeed_mps)
    for _ in range(int(seconds * 10)):
        v.step(0.1)
    return v


def state(v):
    return np.array([v.east_m, v.north_m]), math.radians(90.0 - v.course_deg), v.airspeed_mps


def check_inside(v, track, seconds, switch_at_s=None, switch=None):
    worst = -math.inf
    for k in range(1, int(seconds * 10) + 1):
        if switch_at_s is not None and abs(k * 0.1 - switch_at_s) < 1e-9:
            switch(v)
        v.step(0.1)
        if k % 5 == 0:
            centre, radius = track.disc(k * 0.1)
            error = math.hypot(v.east_m - centre[0], v.north_m - centre[1])
            assert error <= radius, f"t {k * 0.1:.1f} s: {error:.1f} m from the centre, radius {radius:.1f} m"
            worst = max(worst, error / radius)
    return worst


@pytest.mark.sitl
@pytest.mark.parametrize("turn_deg, airspeed_cmd_mps", [(90.0, 28.0), (-150.0, 18.0), (0.0, 26.0), (45.0, 22.0)])
def test_silent_aircraft_on_its_last_setpoints_stays_in_the_disc(turn_deg, airspeed_cmd_mps):
    v = fly_guided(0.0, 22.0, 20.0)
    pos, course, airspeed = state(v)
    u_bar = G * math.tan(math.radians(ROLL_LIMIT_DEG)) / 22.0
    setpoint_deg = (v.course_deg + turn_deg) % 360.0
    v.autopilot.guided_course(setpoint_deg, G * math.tan(math.radians(ROLL_LIMIT_DEG)))
    v.autopilot.guided_speed(airspeed_cmd_mps)
    track = SilentTrack(pos, course, airspeed, u_bar, math.radians(90.0 - setpoint_deg), airspeed_cmd_mps, WIND_ENU,
                        Failsafe(after_s=None, rtl=False), v_max_mps=30.0 + 5.0, tau_s=TAU_S)
    check_inside(v, track, 30.0)
    # informative: at 10 s the disc is a fraction of the blind bound v_max·t (35 m/s · 10 s)
    _, r10 = track.disc(10.0)
    assert r10 < 0.5 * 35.0 * 10.0


@pytest.mark.sitl
def test_silent_aircraft_whose_failsafe_sends_it_home_stays_in_the_covering_disc():
    v = fly_guided(30.0, 22.0, 20.0)
    pos, course, airspeed = state(v)
    u_bar = G * math.tan(math.radians(ROLL_LIMIT_DEG)) / 22.0
    fs = Failsafe.from_ardupilot(dict(v.autopilot.params), home_m=(0.0, 0.0), mode="GUIDED")
    assert fs.rtl and fs.after_s == v.autopilot.params["FS_LONG_TIMEOUT"]
    track = SilentTrack(pos, course, airspeed, u_bar, course, 22.0, WIND_ENU, fs, v_max_mps=35.0, tau_s=TAU_S)
    # the uplink dies with the downlink: its failsafe fires FS_LONG_TIMEOUT later and it turns for home
    check_inside(v, track, 60.0, switch_at_s=fs.after_s, switch=lambda veh: veh.autopilot.set_mode("RTL"))
    # ... and the same disc also holds an aircraft that kept hearing us (stays on its course)
    v2 = fly_guided(30.0, 22.0, 20.0)
    check_inside(v2, SilentTrack(*state(v2)[:3], u_bar, state(v2)[1], 22.0, WIND_ENU, fs, 35.0, TAU_S), 60.0)


@pytest.mark.sitl
def test_silent_aircraft_steered_blind_stays_in_the_steered_disc():
    """Blind steering (silent.py): the GCS steers the silent aircraft on the steered hypothesis - a curving path's
    setpoints θ + τ·u every 0.2 s and a 70° break at 12 s - and the aircraft hears them. It stays within the
    steered radius of the steered state, and inside the disc the others avoid, for 40 s."""
    v = fly_guided(0.0, 22.0, 20.0)
    pos, course, airspeed = state(v)
    accel = G * math.tan(math.radians(ROLL_LIMIT_DEG))
    u_bar = accel / 22.0
    held_deg = v.course_deg
    v.autopilot.guided_course(held_deg % 360.0, accel)
    track = SilentTrack(pos, course, airspeed, u_bar, math.radians(90.0 - held_deg), 22.0, WIND_ENU,
                        Failsafe(after_s=None, rtl=False), v_max_mps=35.0, tau_s=TAU_S)
    worst = -math.inf
    for k in range(1, 401):
        t = k * 0.1
        if k % 2 == 0:
            _, theta, speed = track.steered(t)
            u = speed / 250.0 if t < 12.0 else -speed / 400.0        # left on 250 m, then right on 400 m ...
            sp = theta + TAU_S * u + (math.radians(-70.0) if abs(t - 12.0) < 1e-9 else 0.0)   # ... after a break
            sp_deg = (90.0 - math.degrees(sp)) % 360.0
            v.autopilot.guided_course(sp_deg, accel)                  # the uplink works: it hears the setpoint
            track.steer(t, math.radians(90.0 - sp_deg))
        v.step(0.1)
        if k % 5 == 0:
            centre, _, _ = track.steered(t)
            radius = track.steered_radius(t)
            error = math.hypot(v.east_m - centre[0], v.north_m - centre[1])
            assert error <= radius, f"t {t:.1f} s: {error:.1f} m from the steered state, radius {radius:.1f} m"
            c, r = track.disc(t)
            assert math.hypot(v.east_m - c[0], v.north_m - c[1]) <= r
            worst = max(worst, error / radius)
    assert track.blind_setpoints >= 150
    print(f"blind steering: worst error/radius {worst:.2f}")


def test_the_disc_is_never_larger_than_the_blind_bound():
    """In the first seconds after a blind 180° setpoint the model's transition errors (roll-in, loop time) exceed
    v_max·age: the disc is then the blind bound around the last position; later the model's own disc is smaller."""
    track = SilentTrack((10.0, -5.0), 0.0, 22.0, 0.3, 0.0, 22.0, WIND_ENU, Failsafe(after_s=None, rtl=False),
                        v_max_mps=35.0, tau_s=TAU_S)
    track.steer(0.5, math.pi)
    for age in (0.5, 1.0, 2.0, 3.0, 6.0, 10.0, 20.0):
        centre, radius = track.disc(age)
        assert radius <= 35.0 * age + 1e-9
        if radius == pytest.approx(35.0 * age):
            assert np.allclose(centre, (10.0, -5.0))
    assert track.disc(1.0)[1] == pytest.approx(35.0)                 # the bound, early
    assert track.disc(20.0)[1] < 0.8 * 35.0 * 20.0                   # the model, later (both hypotheses: 507 m)


def test_failsafe_reading_of_ardupilot_parameters():
    home = (10.0, -20.0)
    assert Failsafe.from_ardupilot({"FS_GCS_ENABL": 0}, home).after_s is None          # no GCS failsafe
    assert Failsafe.from_ardupilot({"FS_GCS_ENABL": 3}, home, "GUIDED").after_s is None  # only in AUTO
    cont = Failsafe.from_ardupilot({"FS_GCS_ENABL": 1, "FS_LONG_ACTN": 0}, home, "GUIDED")
    assert cont.after_s is None                   # "continue" in GUIDED: it stays on its course setpoint
    assert Failsafe.from_ardupilot({"FS_GCS_ENABL": 1, "FS_LONG_ACTN": 0}, home, "FBWA").rtl
    rtl = Failsafe.from_ardupilot({"FS_GCS_ENABL": 1, "FS_LONG_TIMEOUT": 8, "FS_LONG_ACTN": 1, "RTL_RADIUS": 0,
                                   "WP_LOITER_RAD": 80}, home)
    assert (rtl.after_s, rtl.rtl, rtl.home_m, rtl.loiter_radius_m) == (8.0, True, home, 80.0)
    unknown = Failsafe.from_ardupilot({}, None)   # nothing read: the worst plausible, 5 s then RTL to an unknown home
    assert unknown.after_s == 5.0 and unknown.rtl and unknown.home_m is None


def test_unknown_home_falls_back_to_the_blind_bound_after_the_failsafe():
    track = SilentTrack((0.0, 0.0), 0.0, 22.0, 0.3, 0.0, 22.0, (0.0, 0.0), Failsafe(after_s=5.0, rtl=True),
                        v_max_mps=30.0, tau_s=TAU_S)
    _, r5 = track.disc(5.0)
    _, r15 = track.disc(15.0)
    assert r15 - r5 >= 30.0 * 10.0                 # grows at least at v_max once it may be doing anything


@settings(max_examples=200, deadline=None)
@given(st.floats(-500, 500), st.floats(-500, 500), st.floats(0, 300), st.floats(-500, 500), st.floats(-500, 500),
       st.floats(0, 300), st.floats(0, 2 * math.pi))
def test_covering_disc_holds_both_discs(x1, y1, r1, x2, y2, r2, angle):
    c, r = covering_disc((x1, y1), r1, (x2, y2), r2)
    for (x, y, rr) in ((x1, y1, r1), (x2, y2, r2)):
        far = np.array([x + rr * math.cos(angle), y + rr * math.sin(angle)])   # a point of that disc's rim
        assert math.hypot(*(far - c)) <= r + 1e-6 * (1 + r)
    assert r <= 0.5 * (math.hypot(x2 - x1, y2 - y1) + r1 + r2) + 1e-6 * (1 + r) or r == max(r1, r2)
