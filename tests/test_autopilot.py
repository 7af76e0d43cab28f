"""The rig's autopilot flying the real JSBSim models: modes, GUIDED commands, timeouts and the GCS failsafe."""
import math

import numpy as np
import pymap3d
import pytest

from dscvf_gcs.field.physics import G_MPS2
from sim.rig.vehicle import SimVehicle, load_profile

pytestmark = pytest.mark.sitl

ORIGIN = (47.0, 8.0, 400.0)
# the roll loop overshoots a bank step by < 1 deg (measured on full +/-ROLL_LIMIT reversals); allow 1.5
BANK_OVERSHOOT_DEG = 1.5


def make(aircraft="aerosonde", **kw):
    args = dict(start_east_m=0.0, start_north_m=0.0, start_alt_agl_m=100.0, start_heading_deg=0.0)
    args.update(kw)
    wind = args.pop("wind", None)
    return SimVehicle(load_profile(aircraft), 7, *ORIGIN, wind=wind, **args)


def record(v, seconds, dt=0.05, each=None):
    """Fly `seconds`, sampling every dt: rows of (t, roll, course, north, east, alt, eas, roll_cmd)."""
    rows = []
    for k in range(int(round(seconds / dt))):
        if each is not None:
            each(k * dt)
        v.step(dt)
        rows.append((v.sim_time_s, v.roll_rad, math.radians(v.course_deg), v.north_m, v.east_m, v.alt_rel_m,
                     v.airspeed_mps, v.autopilot.roll_cmd_rad))
    return np.array(rows)


def course_error_deg(course_rad, target_deg):
    return np.degrees(np.abs(np.angle(np.exp(1j * (course_rad - math.radians(target_deg))))))


# ---------------------------------------------------------------- spawn and the contract
def test_spawns_airborne_in_loiter_about_its_start_point():
    v = make(start_east_m=300.0, start_north_m=-200.0, start_alt_agl_m=120.0, start_heading_deg=90.0)
    lat, lon, _ = pymap3d.enu2geodetic(300.0, -200.0, 0.0, *ORIGIN)
    assert v.autopilot.mode == "LOITER" and v.time_boot_ms == 0
    assert v.lat_deg == pytest.approx(lat, abs=1e-7) and v.lon_deg == pytest.approx(lon, abs=1e-7)
    assert v.home == pytest.approx((lat, lon, ORIGIN[2]))
    assert v.alt_rel_m == pytest.approx(120.0, abs=0.5) and v.alt_amsl_m == pytest.approx(520.0, abs=0.5)
    assert v.airspeed_mps == pytest.approx(22.0, abs=0.5)
    assert v.course_deg == pytest.approx(90.0, abs=2.0) and abs(v.roll_rad) < math.radians(2.0)
    assert v.autopilot.loiter_center_ne == pytest.approx((0.0, 0.0), abs=0.5)
    for name in ("vn_mps", "ve_mps", "vd_mps", "pitch_rad", "yaw_rad", "p_rps", "q_rps", "r_rps",
                 "groundspeed_mps", "throttle_frac", "wind_from_deg", "wind_speed_mps"):
        assert math.isfinite(getattr(v, name)), name
    assert 0.3 < v.throttle_frac < 1.0
    v.step(1.0)
    assert v.time_boot_ms == 1000
    v.step(1.0 / 240.0)                       # half a substep: carried, not lost
    assert v.time_boot_ms == 1000
    v.step(1.0 / 240.0)
    assert v.time_boot_ms == 1008


@pytest.mark.parametrize("radius_m, clockwise", [(80.0, True), (-80.0, False)])
def test_loiter_circles_where_it_was_entered(radius_m, clockwise):
    v = make()
    v.autopilot.set_mode("GUIDED")
    v.autopilot.guided_course(90.0, 5.0)
    v.step(20.0)
    v.autopilot.params["WP_LOITER_RAD"] = radius_m
    assert v.autopilot.set_mode("LOITER")
    n0, e0 = v.autopilot.loiter_center_ne     # the position of the last 40 Hz navigation update
    assert math.hypot(v.north_m - n0, v.east_m - e0) < v.groundspeed_mps / 40.0 + 0.1
    rows = record(v, 150.0)[-1200:]          # the last 60 s
    flown_m = v.autopilot.loiter_radius_effective_m()
    # ArduPlane's L1 loiter flies R (TAS/EAS)^2: the bank it needs stays the sea-level one (here 400 m AMSL)
    assert flown_m == pytest.approx(abs(radius_m) * (v.true_airspeed_mps / v.airspeed_mps) ** 2, rel=1e-3)
    assert flown_m > abs(radius_m) * 1.02
    radial = np.hypot(rows[:, 3] - n0, rows[:, 4] - e0) - flown_m
    bearing = np.unwrap(np.arctan2(rows[:, 4] - e0, rows[:, 3] - n0))
    # ArduPlane's own L1 loiter: p95 radial error 4.3 m in calm air (BENCHMARKS.md); the rig must not be worse
    assert np.percentile(np.abs(radial), 95) < 4.3
    assert (bearing[-1] > bearing[0]) == clockwise          # bearings grow clockwise from north
    nav = v.autopilot.nav
    assert nav.xtrack_error == pytest.approx(radial[-1], abs=1.0)
    assert nav.wp_dist == pytest.approx(flown_m, abs=4.3)
    assert (nav.target_lat_deg, nav.target_lon_deg) == pytest.approx(v.frame.to_latlon(n0, e0), abs=1e-9)


# ---------------------------------------------------------------- GUIDED course
@pytest.mark.parametrize("bank_deg", [25.0, 60.0])
def test_guided_course_turns_onto_course_within_the_bank_limit(bank_deg):
    v = make()
    ap = v.autopilot
    assert ap.set_mode("GUIDED")
    assert ap.guided_course(150.0, G_MPS2 * math.tan(math.radians(bank_deg)))
    rows = record(v, 40.0)
    limit_deg = min(bank_deg, ap.params["ROLL_LIMIT_DEG"])
    assert np.degrees(np.abs(rows[:, 1])).max() < limit_deg + BANK_OVERSHOOT_DEG
    assert np.degrees(np.abs(rows[:, 1])).max() > limit_deg - 2.0      # a 150 deg turn saturates the limit
    assert course_error_deg(rows[-200:, 2], 150.0).max() < 1.0          # on course, steady
    assert np.abs(rows[:, 5] - 100.0).max() < 5.0                       # altitude held through the turn


def test_guided_course_is_first_order_with_a_time_constant_of_two_to_three_seconds():
    v = make()
    ap = v.autopilot
    ap.set_mode("GUIDED")
    ap.guided_course(0.0, 20.0)
    v.step(15.0)
    step_deg = 15.0                           # small: bank stays well inside the limit, the linear regime
    start = v.course_deg
    ap.guided_course(step_deg, 20.0)
    rows = record(v, 20.0)
    progress = np.degrees(np.angle(np.exp(1j * (rows[:, 2] - math.radians(start))))) / step_deg
    t63 = rows[np.argmax(progress >= 1.0 - math.exp(-1.0)), 0] - rows[0, 0] + 0.05
    print(f"course step {step_deg} deg: 63 % after {t63:.2f} s, overshoot {100 * (progress.max() - 1):.1f} %")
    assert 2.0 <= t63 <= 3.5                  # AUTOPILOT_MAVLINK.md: tau 2-3 s, plus the roll loop's lag
    assert progress.max() < 1.1               # first order: (almost) no overshoot


def test_guided_course_is_refused_outside_guided_or_out_of_range():
    v = make()
    ap = v.autopilot
    assert not ap.guided_course(90.0, 5.0)    # LOITER
    ap.set_mode("GUIDED")
    assert not ap.guided_course(360.0, 5.0)
    assert not ap.guided_course(-1.0, 5.0)
    assert not ap.guided_course(float("nan"), 5.0)
    assert ap.guided_course(359.9, 5.0)


def test_guided_clear_heading_resumes_the_guided_loiter():
    v = make()
    ap = v.autopilot
    ap.set_mode("GUIDED")
    centre = ap.loiter_center_ne
    ap.guided_course(90.0, 6.0)
    v.step(20.0)
    assert np.hypot(v.north_m - centre[0], v.east_m - centre[1]) > 200.0
    ap.guided_clear_heading()
    rows = record(v, 120.0)[-400:]
    radial = np.hypot(rows[:, 3] - centre[0], rows[:, 4] - centre[1]) - ap.loiter_radius_effective_m()
    assert np.abs(radial).max() < 4.3


# ---------------------------------------------------------------- GUIDED roll and its timeout
def test_guided_roll_holds_the_bank_then_times_out_after_guided_timeout():
    v = make()
    ap = v.autopilot
    ap.set_mode("GUIDED")
    ap.guided_course(0.0, 20.0)
    v.step(10.0)
    t0 = v.sim_time_s
    assert ap.guided_roll(math.radians(25.0))
    rows = record(v, 8.0, dt=1.0 / 40.0)
    t = rows[:, 0] - t0
    timeout_s = ap.params["GUIDED_TIMEOUT"]
    held = t <= timeout_s - 0.05
    assert np.allclose(rows[held, 7], math.radians(25.0))
    assert abs(math.degrees(rows[(t > 2.0) & (t < timeout_s), 1].mean()) - 25.0) < 1.5
    assert np.all(np.abs(rows[t > timeout_s + 0.05, 7] - math.radians(25.0)) > 1e-6)   # dropped
    assert abs(math.degrees(rows[-1, 1])) < 25.0 - 10.0                # rolling out onto the held course


def test_guided_roll_refreshed_at_one_hz_never_times_out_and_is_clamped():
    v = make()
    ap = v.autopilot
    ap.set_mode("GUIDED")
    rows = record(v, 12.0, dt=0.05, each=lambda t: ap.guided_roll(math.radians(-70.0)) if t % 1.0 < 1e-9 else None)
    limit = math.radians(ap.params["ROLL_LIMIT_DEG"])
    assert np.allclose(rows[:, 7], -limit)
    assert abs(rows[-100:, 1].mean() + limit) < math.radians(1.0)


def test_guided_roll_is_ignored_outside_guided():
    v = make()
    assert not v.autopilot.guided_roll(0.3)
    v.step(5.0)
    assert v.autopilot.mode == "LOITER"


# ---------------------------------------------------------------- GCS failsafe
def _heartbeats_until(v, stop_s):
    ap = v.autopilot
    for _ in range(int(stop_s)):
        ap.gcs_heartbeat(v.time_boot_ms / 1000.0)
        v.step(1.0)
    ap.gcs_heartbeat(v.time_boot_ms / 1000.0)
    return v.time_boot_ms / 1000.0


def test_gcs_failsafe_fires_rtl_after_fs_long_timeout():
    v = make()
    ap = v.autopilot
    ap.set_mode("GUIDED")
    ap.guided_course(90.0, 5.0)
    last_hb_s = _heartbeats_until(v, 10.0)
    timeout_s = ap.params["FS_LONG_TIMEOUT"]
    v.step(timeout_s - 0.1)
    assert ap.mode == "GUIDED" and not ap.failsafe_events
    v.step(0.3)
    assert ap.mode == "RTL" and ap.failsafe_active
    (t_event, kind, action), = ap.failsafe_events
    assert kind == "gcs" and action == "RTL"
    assert last_hb_s + timeout_s < t_event <= last_hb_s + timeout_s + 0.03   # within one 40 Hz outer step
    ap.gcs_heartbeat(v.time_boot_ms / 1000.0)   # the GCS comes back: failsafe clears, the mode stays RTL
    assert not ap.failsafe_active and ap.failsafe_events[-1][1] == "gcs_cleared"
    v.step(2.0)
    assert ap.mode == "RTL"


def test_gcs_failsafe_needs_a_first_heartbeat_and_can_be_disabled():
    v = make()
    v.step(30.0)                               # never heard a GCS: no failsafe (ArduPlane)
    assert not v.autopilot.failsafe_events
    v.autopilot.params["FS_GCS_ENABL"] = 0.0
    _heartbeats_until(v, 3.0)
    v.step(20.0)
    assert not v.autopilot.failsafe_events and v.autopilot.mode == "LOITER"


@pytest.mark.parametrize("mode, expected", [("GUIDED", "GUIDED"), ("LOITER", "LOITER"), ("FBWA", "RTL"),
                                            ("CIRCLE", "RTL")])
def test_gcs_failsafe_action_zero_continues_in_auto_modes_only(mode, expected):
    v = make()
    ap = v.autopilot
    ap.params["FS_LONG_ACTN"] = 0.0           # ArduPlane's default: "continue" in AUTO/GUIDED/LOITER
    ap.set_mode(mode)
    _heartbeats_until(v, 2.0)
    v.step(ap.params["FS_LONG_TIMEOUT"] + 0.5)
    assert ap.mode == expected and ap.failsafe_active
    assert ap.failsafe_events[-1][2] == ("continue" if expected == mode else "RTL")


def test_gcs_failsafe_enable_three_acts_in_auto_only():
    v = make()
    ap = v.autopilot
    ap.params["FS_GCS_ENABL"] = 3.0
    ap.set_mode("GUIDED")
    _heartbeats_until(v, 2.0)
    v.step(ap.params["FS_LONG_TIMEOUT"] + 2.0)
    assert ap.mode == "GUIDED" and not ap.failsafe_events
    ap.set_mode("AUTO")
    v.step(0.1)
    assert ap.mode == "RTL" and ap.failsafe_events[-1][1:] == ("gcs", "RTL")


def test_gcs_failsafe_glide_action():
    v = make(start_alt_agl_m=150.0)
    ap = v.autopilot
    ap.params["FS_LONG_ACTN"] = 2.0
    ap.set_mode("GUIDED")
    _heartbeats_until(v, 2.0)
    v.step(ap.params["FS_LONG_TIMEOUT"] + 0.5)
    assert ap.mode == "FBWA" and ap.failsafe_events[-1][2] == "glide"
    alt0 = v.alt_rel_m
    rows = record(v, 30.0)
    assert v.throttle_frac == 0.0
    assert np.degrees(np.abs(rows[-200:, 1])).max() < 2.0               # wings level
    assert v.alt_rel_m < alt0 - 20.0                                    # gliding down
    assert np.abs(rows[-200:, 6] - ap.params["AIRSPEED_CRUISE"]).max() < 2.0


# ---------------------------------------------------------------- other modes and commands
def test_rtl_flies_home_and_loiters_at_rtl_altitude():
    v = make()
    ap = v.autopilot
    lat, lon = v.frame.to_latlon(900.0, -600.0)
    ap.reposition(lat, lon)
    v.step(60.0)
    assert np.hypot(v.north_m, v.east_m) > 700.0
    assert ap.set_mode("RTL")
    rows = record(v, 180.0)[-600:]
    radial = np.hypot(rows[:, 3], rows[:, 4]) - ap.loiter_radius_effective_m()
    assert np.abs(radial).max() < 4.3
    assert np.abs(rows[:, 5] - ap.params["RTL_ALTITUDE"]).max() < 1.0


def test_reposition_loiters_about_the_point_at_the_given_radius_and_altitude():
    v = make()
    ap = v.autopilot
    lat, lon = v.frame.to_latlon(-300.0, 400.0)
    ap.reposition(lat, lon, radius_m=150.0, alt_rel_m=130.0)
    assert ap.mode == "GUIDED"
    rows = record(v, 150.0)[-600:]
    assert ap.loiter_radius_m == 150.0
    radial = np.hypot(rows[:, 3] + 300.0, rows[:, 4] - 400.0) - ap.loiter_radius_effective_m()
    assert np.abs(radial).max() < 4.3
    assert np.abs(rows[:, 5] - 130.0).max() < 1.0


def test_guided_speed_within_limits_is_flown_and_outside_refused():
    v = make()
    ap = v.autopilot
    ap.set_mode("GUIDED")
    assert not ap.guided_speed(ap.params["AIRSPEED_MIN"] - 0.5)
    assert not ap.guided_speed(ap.params["AIRSPEED_MAX"] + 0.5)
    ap.guided_course(0.0, 5.0)
    assert ap.guided_speed(27.0)
    rows = record(v, 40.0)
    assert np.abs(rows[-100:, 6] - 27.0).max() < 0.5
    assert np.abs(rows[:, 5] - 100.0).max() < 5.0


def test_guided_altitude_climbs_at_the_limited_rate():
    v = make()
    ap = v.autopilot
    ap.set_mode("GUIDED")
    ap.guided_course(0.0, 5.0)
    assert ap.guided_altitude(160.0)
    rows = record(v, 60.0, dt=0.25)
    climb = np.diff(rows[:, 5]) / 0.25
    assert climb.max() < ap.climb_rate_max_mps + 0.5
    assert abs(rows[-1, 5] - 160.0) < 1.0
    assert rows[:, 5].max() < 160.0 + 3.0     # little overshoot


def test_circle_mode_banks_a_third_of_the_roll_limit():
    v = make()
    ap = v.autopilot
    assert ap.set_mode("CIRCLE")
    rows = record(v, 20.0)
    assert abs(math.degrees(rows[-100:, 1].mean()) - ap.params["ROLL_LIMIT_DEG"] / 3.0) < 1.0


def test_reselecting_guided_keeps_the_heading_command():
    v = make()
    ap = v.autopilot
    ap.set_mode("GUIDED")
    ap.guided_course(200.0, 8.0)
    v.step(5.0)
    assert ap.set_mode("GUIDED")               # a retried DO_SET_MODE
    v.step(30.0)
    assert course_error_deg(math.radians(v.course_deg), 200.0) < 1.0


def test_a_glide_into_the_ground_freezes_the_wreck_instead_of_integrating_nans():
    v = make(start_alt_agl_m=30.0)
    ap = v.autopilot
    ap.params["FS_LONG_ACTN"] = 2.0
    ap.gcs_heartbeat(0.0)
    v.step(60.0)                               # glide failsafe after 5 s, ~1.8 m/s sink: down in ~20 s
    assert v.crashed and not v.armed
    assert ap.failsafe_events[-1][1] == "crash"
    t_ms = v.time_boot_ms
    lat, lon = v.lat_deg, v.lon_deg
    v.step(5.0)
    assert v.time_boot_ms == t_ms + 5000       # the clock keeps running for telemetry
    assert (v.lat_deg, v.lon_deg) == (lat, lon) and v.groundspeed_mps == 0.0 and v.alt_rel_m == 0.0
    assert all(math.isfinite(getattr(v, k)) for k in ("roll_rad", "pitch_rad", "yaw_rad", "airspeed_mps"))


def test_modes_by_name_or_arduplane_number():
    v = make()
    ap = v.autopilot
    assert ap.set_mode(15) and ap.mode == "GUIDED" and ap.mode_number == 15
    assert ap.set_mode("rtl") and ap.mode == "RTL"
    assert not ap.set_mode("ACRO") and ap.mode == "RTL"
    assert not ap.set_mode(99) and ap.mode == "RTL"


def test_steady_wind_crabs_into_the_wind_on_a_ground_course():
    v = make(wind={"speed_mps": 8.0, "from_deg": 270.0})
    ap = v.autopilot
    ap.set_mode("GUIDED")
    ap.guided_course(0.0, 8.0)
    v.step(60.0)
    assert v.wind_from_deg == 270.0 and v.wind_speed_mps == 8.0
    assert course_error_deg(math.radians(v.course_deg), 0.0) < 1.0
    crab_deg = math.degrees(math.asin(8.0 / v.true_airspeed_mps))
    assert math.degrees(math.remainder(v.yaw_rad, 2 * math.pi)) == pytest.approx(-crab_deg, abs=1.0)
    assert v.groundspeed_mps == pytest.approx(math.sqrt(v.true_airspeed_mps ** 2 - 64.0), abs=0.3)


# ---------------------------------------------------------------- bad input
def test_bad_input_names_the_field_and_the_fix():
    profile = load_profile("aerosonde")
    broken = {k: v for k, v in profile.items() if k != "roll_limit_deg"}
    with pytest.raises(ValueError, match="roll_limit_deg"):
        SimVehicle(broken, 1, *ORIGIN, 0.0, 0.0, 100.0, 0.0)
    with pytest.raises(FileNotFoundError, match="jsbsim_model 'nosuch'"):
        SimVehicle(dict(profile, jsbsim_model="nosuch"), 1, *ORIGIN, 0.0, 0.0, 100.0, 0.0)
    with pytest.raises(ValueError, match="min_airspeed_mps"):
        SimVehicle(dict(profile, min_airspeed_mps=40.0), 1, *ORIGIN, 0.0, 0.0, 100.0, 0.0)
    with pytest.raises(ValueError, match="unknown sitl field"):
        SimVehicle(dict(profile, sitl={"trim_throtle": 0.7}), 1, *ORIGIN, 0.0, 0.0, 100.0, 0.0)
    with pytest.raises(ValueError, match="sysid"):
        SimVehicle(profile, 255, *ORIGIN, 0.0, 0.0, 100.0, 0.0)
    with pytest.raises(ValueError, match="start_alt_agl_m"):
        SimVehicle(profile, 1, *ORIGIN, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="wind: unknown field"):
        SimVehicle(profile, 1, *ORIGIN, 0.0, 0.0, 100.0, 0.0, wind={"speed": 5})
    with pytest.raises(ValueError, match="wind.turbulence"):
        SimVehicle(profile, 1, *ORIGIN, 0.0, 0.0, 100.0, 0.0, wind={"speed_mps": 5, "turbulence": "heavy"})
    with pytest.raises(FileNotFoundError, match="known types"):
        load_profile("nosuch")
