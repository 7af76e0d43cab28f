"""Geodetic frame, course/heading/wind conventions, and a resolved plan driving the real field library."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dscvf_gcs.field import FieldMemory, Sensed, dscvf_step
from dscvf_gcs.mission import (
    LocalFrame,
    course_rad_to_heading_deg,
    heading_deg_to_course_rad,
    load_plan,
    wind_velocity_mps,
)

MISSIONS_DIR = Path(__file__).resolve().parents[1] / "missions"
FRAME = LocalFrame(-35.3632621, 149.1652374, 584.0)
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


def test_enu_geodetic_round_trip():
    rng = np.random.default_rng(3)
    east, north, up = rng.uniform(-3000, 3000, 50), rng.uniform(-3000, 3000, 50), rng.uniform(0, 500, 50)
    lat, lon, alt = FRAME.to_geodetic(east, north, up)
    e2, n2, u2 = FRAME.to_enu(lat, lon, alt)
    np.testing.assert_allclose(np.stack([e2, n2, u2]), np.stack([east, north, up]), atol=1e-6)


def test_origin_maps_to_zero_and_small_offsets_follow_the_ellipsoid_radii():
    e, n, u = FRAME.to_enu(FRAME.lat_deg, FRAME.lon_deg, FRAME.alt_amsl_m)
    assert abs(e) < 1e-6 and abs(n) < 1e-6 and abs(u) < 1e-6
    # 100 m north / east: Δlat = d / M, Δlon = d / (N cos φ), M and N the WGS-84 radii of curvature at φ.
    phi = math.radians(FRAME.lat_deg)
    w = 1.0 - WGS84_E2 * math.sin(phi) ** 2
    m_m = WGS84_A_M * (1 - WGS84_E2) / w ** 1.5
    n_m = WGS84_A_M / math.sqrt(w)
    lat, _, _ = FRAME.to_geodetic(0.0, 100.0, 0.0)
    _, lon, _ = FRAME.to_geodetic(100.0, 0.0, 0.0)
    # Over 100 m the curvature of the ellipsoid changes these by < 1e-4 relative.
    assert math.radians(lat - FRAME.lat_deg) * (m_m + FRAME.alt_amsl_m) == pytest.approx(100.0, rel=1e-4)
    assert math.radians(lon - FRAME.lon_deg) * (n_m + FRAME.alt_amsl_m) * math.cos(phi) == pytest.approx(100.0,
                                                                                                        rel=1e-4)


def test_course_and_heading_conventions():
    # θ CCW from east  ↔  compass heading clockwise from north: hdg = (90° − θ) mod 360°.
    np.testing.assert_allclose(course_rad_to_heading_deg(np.radians([0, 90, 180, -90, 45])), [90, 0, 270, 180, 45])
    courses = np.linspace(-math.pi + 1e-6, math.pi, 37)
    np.testing.assert_allclose(heading_deg_to_course_rad(course_rad_to_heading_deg(courses)), courses, atol=1e-12)


def test_wind_from_west_blows_east():
    np.testing.assert_allclose(wind_velocity_mps(3.0, 270.0), [3.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(wind_velocity_mps(5.0, 0.0), [0.0, -5.0], atol=1e-12)   # a north wind blows south


@pytest.mark.parametrize("name", ["loiter", "paper_circle", "lissajous", "paper_lissajous"])
def test_plan_drives_the_field_from_its_start(name):
    """The resolved arrays are what dscvf_step expects; starts on the path at w0 = w* give ~zero errors."""
    plan = load_plan(MISSIONS_DIR / f"{name}.yaml")
    robots = plan.robot_states()
    commands, memory = dscvf_step(plan.paths, robots, FieldMemory.initial(plan.w0), plan.obstacles(),
                                  Sensed.from_robots(robots), plan.coordination(), plan.options,
                                  dt_s=1.0 / plan.mission.control.rate_hz)
    assert commands.course_cmd_rad.shape == (plan.n,)
    assert np.all(np.abs(commands.turn_rate_cmd_rps) <= plan.turn_limit_rps + 1e-12)
    # Every shipped mission starts its vehicles on their path at w0 (the lap of w*): no path error at t = 0.
    np.testing.assert_allclose(commands.path_error_m, 0.0, atol=1e-6 * plan.paths[0].extent_m())
    assert memory.w.shape == (plan.n,) and np.all(np.isfinite(memory.w))
    # No avoidance episode begins at once (Assumption 3 holds at every start), and on the path with the tangent
    # course and zero coordination error the field points along the tangent: θ_d = θ.
    assert not np.any(commands.avoiding)
    np.testing.assert_allclose(commands.coordination_error, 0.0, atol=1e-9)
    course_error = np.angle(np.exp(1j * (commands.course_cmd_rad - robots.course_rad)))
    np.testing.assert_allclose(course_error, 0.0, atol=1e-6)
