"""Unit tests of the station's pure helpers: heading conversion, turning limit, bank, dead-reckoning, w laps,
graph restriction, vehicle clock rate."""
import json
import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from dscvf_gcs.field import ring_graph
from dscvf_gcs.field.cooperative import laplacian_edges, sub_laplacian
from dscvf_gcs.field.paths import Circle, lap_aligned, nearest_w
from dscvf_gcs.station.laws import (
    G_MPS2,
    bank_for_turn_rate_rad,
    compass_course_deg,
    course_to_heading_rate_rps,
    dead_reckon,
    ground_speed_band_mps,
    planned_ground_speed_mps,
    turn_limit_rps,
    turn_rate_from_roll_rps,
    wrap_pi,
)
from dscvf_gcs.station.timing import ClockRate, heartbeat_period_s


def test_compass_course_cardinal_directions():
    # θ CCW from east → compass CW from north (DSCVF.md "Frames"): east 90, north 0, west 270, south 180.
    theta = np.radians([0.0, 90.0, 180.0, -90.0, 45.0, 135.0])
    np.testing.assert_allclose(compass_course_deg(theta), [90.0, 0.0, 270.0, 180.0, 45.0, 315.0], atol=1e-9)


@given(st.floats(-50.0, 50.0, allow_nan=False))
@settings(max_examples=200, deadline=None)
def test_compass_course_range_and_round_trip(theta):
    hdg = float(compass_course_deg(theta))
    assert 0.0 <= hdg < 360.0
    back = math.radians(90.0 - hdg)
    assert abs(float(wrap_pi(back - theta))) < 1e-9


def test_turn_limit_matches_coordinated_turn_formula():
    # ū = g·tan φ / (V_air + |W|) (R1): 40° at 22 m/s in 3 m/s wind → ρ = 25² / (g tan 40°) ≈ 76 m.
    u_bar = float(turn_limit_rps(40.0, 22.0, 3.0))
    assert u_bar == pytest.approx(G_MPS2 * math.tan(math.radians(40.0)) / 25.0, rel=1e-12)
    assert 25.0 / u_bar == pytest.approx(76.0, abs=0.5)
    assert float(turn_limit_rps(40.0, 22.0, -3.0)) == pytest.approx(u_bar)   # |W|


def test_bank_sign_and_limit():
    # u > 0 is a CCW (left) turn: left wing down, negative MAVLink roll; magnitude atan(u·V/g).
    v = 22.0
    u_bar = float(turn_limit_rps(35.0, v, 0.0))
    phi = float(bank_for_turn_rate_rad(u_bar, v))
    assert phi < 0
    assert abs(phi) == pytest.approx(math.radians(35.0), rel=1e-12)
    assert float(bank_for_turn_rate_rad(-0.5 * u_bar, v)) > 0
    # and the inverse used for dead-reckoning
    assert float(turn_rate_from_roll_rps(phi, v)) == pytest.approx(u_bar, rel=1e-12)


def test_dead_reckon_arc_matches_fine_integration():
    pos = np.array([[10.0, -5.0], [0.0, 0.0], [100.0, 100.0]])
    course = np.array([0.3, -2.0, 1.0])
    speed = np.array([22.0, 18.0, 25.0])
    u = np.array([0.2, -0.15, 0.0])
    dt = 1.7
    got, theta = dead_reckon(pos, course, speed, u, dt)
    # reference: many tiny Euler steps
    p, th = pos.copy(), course.copy()
    h = dt / 20000
    for _ in range(20000):
        p += h * speed[:, None] * np.stack([np.cos(th + 0.5 * u * h), np.sin(th + 0.5 * u * h)], axis=1)
        th += u * h
    np.testing.assert_allclose(got, p, atol=1e-6)
    np.testing.assert_allclose(theta, course + u * dt)


def test_dead_reckon_full_circle_returns_home():
    v, u = 20.0, 0.1
    got, _ = dead_reckon(np.array([[3.0, 4.0]]), np.array([0.7]), np.array([v]), np.array([u]), 2 * math.pi / u)
    np.testing.assert_allclose(got, [[3.0, 4.0]], atol=1e-9)


def test_dead_reckon_per_aircraft_dt():
    got, _ = dead_reckon(np.zeros((2, 2)), np.array([0.0, math.pi / 2]), np.array([10.0, 10.0]), np.zeros(2),
                         np.array([1.0, 2.0]))
    np.testing.assert_allclose(got, [[10.0, 0.0], [0.0, 20.0]], atol=1e-12)


def test_nearest_w_and_lap_alignment():
    circle = Circle(250.0)                      # clockwise: f(w) = (R sin w, R cos w)
    w = nearest_w(circle, np.array([260.0 * math.sin(1.0), 260.0 * math.cos(1.0)]))
    assert w == pytest.approx(1.0, abs=1e-4)
    # w is never wrapped: pick the lap nearest to the target (section 1)
    assert lap_aligned(1.0, 1.0 + 4 * math.pi + 0.3, circle.period_w) == pytest.approx(1.0 + 4 * math.pi)
    assert lap_aligned(1.0, -2 * math.pi, circle.period_w) == pytest.approx(1.0 - 2 * math.pi)
    assert lap_aligned(1.0, 99.0, None) == 1.0


def test_sub_laplacian_isolates_removed_aircraft():
    lap = ring_graph(4)
    keep = np.array([True, True, False, True])
    sub = sub_laplacian(lap, keep).toarray()
    # ring 0-1-2-3-0 without 2 is the line 3-0-1
    expected = np.array([[2, -1, 0, -1], [-1, 1, 0, 0], [0, 0, 0, 0], [-1, 0, 0, 1]], dtype=float)
    np.testing.assert_allclose(sub, expected)
    np.testing.assert_allclose(sub.sum(axis=1), 0.0)
    # consensus on the rest ignores the removed node's w entirely
    w = np.array([0.0, 0.1, 55.0, -0.2])
    c = -sub @ w
    assert c[2] == 0.0
    assert c[0] == pytest.approx(-(0.0 - 0.1) - (0.0 + 0.2))


def test_laplacian_edges():
    edges = laplacian_edges(ring_graph(4))
    assert sorted(map(tuple, edges.tolist())) == [(0, 1), (0, 3), (1, 2), (2, 3)]
    assert len(laplacian_edges(sp.csr_matrix((3, 3)))) == 0


def test_clock_rate_estimates_speedup():
    clock = ClockRate(initial=1.0)
    wall, boot_ms = 1000.0, 5000
    for _ in range(60):
        wall += 0.05
        boot_ms += 500          # 10 s of vehicle time per wall second
        rate = clock.add(wall, boot_ms)
    assert rate == pytest.approx(10.0, rel=1e-6)
    # repeated samples do not change it; a reboot restarts the window
    assert clock.add(wall + 0.01, boot_ms) == pytest.approx(10.0, rel=1e-6)
    clock.add(wall + 0.1, 10)
    assert clock.rate == pytest.approx(10.0, rel=1e-6)


def test_course_rate_becomes_heading_rate_in_wind():
    # a coordinated turn turns the heading at ψ̇; the ground course turns at ψ̇·V_air/V_g (R1): in a tailwind
    # (V_g > V_air) the heading must turn faster than the course, in a headwind slower, in calm equally
    u_bar = np.full(3, 0.5)
    rate = course_to_heading_rate_rps(np.full(3, 0.1), [25.0, 19.0, 22.0], [22.0, 22.0, 22.0], u_bar)
    np.testing.assert_allclose(rate, [0.1 * 25 / 22, 0.1 * 19 / 22, 0.1])
    # never beyond ū, whatever the wind
    assert float(course_to_heading_rate_rps(0.45, 30.0, 20.0, 0.5)) == pytest.approx(0.5)
    assert float(course_to_heading_rate_rps(-0.45, 30.0, 20.0, 0.5)) == pytest.approx(-0.5)


def test_the_flyable_ground_speed_band_of_a_closed_path_in_wind():
    """Every course of a circle: downwind needs V_g ≥ lo + W, upwind allows V_g ≤ hi − W; crosswind courses are
    inside that (the wind triangle). The Aerosonde's 17.5..29.5 m/s (0.5 m/s inside its limits)."""
    courses = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    wind_east = np.array([6.0, 0.0])
    lo, hi = ground_speed_band_mps(17.5, 29.5, wind_east, courses)
    assert (lo, hi) == (pytest.approx(23.5), pytest.approx(23.5))
    # each course's own range holds the band
    for course in (0.0, 0.5 * math.pi, math.pi, -2.0):
        c_lo, c_hi = ground_speed_band_mps(17.5, 29.5, wind_east, np.array([course]))
        assert c_lo <= lo + 1e-9 and hi - 1e-9 <= c_hi
        air = np.hypot(23.5 * math.cos(course) - 6.0, 23.5 * math.sin(course))    # the wind triangle
        assert 17.5 - 1e-9 <= air <= 29.5 + 1e-9
    # a line flown east only (downwind): any V_g from lo + W to hi + W
    assert ground_speed_band_mps(17.5, 29.5, wind_east, np.array([0.0])) == (pytest.approx(23.5),
                                                                               pytest.approx(35.5))


def test_the_planned_ground_speed_is_the_nearest_one_the_path_can_fly():
    assert planned_ground_speed_mps(22.0, (20.5, 26.5)) == 22.0        # 3 m/s: the cruise airspeed is flyable
    assert planned_ground_speed_mps(22.0, (23.5, 23.5)) == 23.5        # 6 m/s: only 23.5 m/s flies every course
    assert planned_ground_speed_mps(22.0, (27.5, 19.5)) == 23.5        # 10 m/s: none does: the middle


def test_heartbeat_period_keeps_two_beats_per_vehicle_second():
    # the autopilot's GCS failsafe counts vehicle seconds (FS_SHORT_TIMEOUT 1.5 s): 1 Hz wall at real time,
    # 2 per vehicle second on a sped-up clock, i.e. a period <= 1/X wall seconds at speed-up X
    assert heartbeat_period_s(1.0) == 1.0
    for speedup in (2.0, 10.0, 50.0):
        assert heartbeat_period_s(speedup) * speedup == pytest.approx(0.5)
        assert heartbeat_period_s(speedup) <= 1.0 / speedup


def test_loop_timing_counts_late_and_missed_steps():
    """control_rate_hz (timing.LoopTiming): a step 3 periods after the last is late, and every period that passed
    without a step is missed: 1200 periods flown in 1061 steps is 139 missed (a starved loop)."""
    from dscvf_gcs.station.timing import LoopTiming
    on_time = LoopTiming(10.0)
    for k in range(1201):
        on_time.add(0.0 if k == 0 else 0.1)
    s = on_time.summary()
    assert (s["steps"], s["expected_steps"], s["missed_steps"], s["late_steps"]) == (1201, 1201, 0, 0)
    assert s["achieved"] == pytest.approx(10.0) and not s["starved"]
    starved = LoopTiming(10.0)
    starved.add(0.0)
    for k in range(1060):                   # 139 of the 1200 periods skipped, each a step of 0.2 s, one of 0.4 s
        starved.add(0.4 if k == 0 else 0.2 if k < 138 else 0.1)
    s = starved.summary()
    assert s["expected_steps"] == 1201 and s["missed_steps"] == 140 and s["late_steps"] == 1
    assert s["starved"] and s["longest_step_s"] == pytest.approx(0.4) and s["achieved"] == pytest.approx(1060 / 120)


def test_the_cli_warns_when_the_control_loop_was_starved(tmp_path):
    from dscvf_gcs.cli import late_loop_warning
    path = tmp_path / "summary.json"

    def with_rate(late, steps=3000, expected=3000):
        path.write_text(json.dumps({"control_rate_hz": {"target": 10.0, "achieved": 9.4, "steps": steps,
                                                        "expected_steps": expected, "late_steps": late,
                                                        "late_step_s": 0.3, "longest_step_s": 0.5}}))
        return late_loop_warning(path)

    assert with_rate(60) is None                          # 2 % late: the loop kept up
    text = with_rate(61)
    assert "starved" in text and "61 steps" in text and "0.3 s" in text and "--speedup" in text
    assert with_rate(0, steps=2940, expected=3000) is None          # 2 % of the periods missed
    text = with_rate(0, steps=2650, expected=3000)                  # 8.83 of 10 Hz: missed steps, none late
    assert "350 of 3000 control periods had no step" in text and "8.83 of 10 Hz" in text
    assert with_rate(1, steps=0, expected=0) is None
    path.write_text(json.dumps({"control_rate_hz": {"target": 10.0, "achieved": 0.0}}))   # a short summary
    assert late_loop_warning(path) is None
    assert late_loop_warning(tmp_path / "missing.json") is None
