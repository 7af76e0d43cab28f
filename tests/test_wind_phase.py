"""Spacing in time on a closed path in strong wind (station/phase.py, decisions/wind-spacing.md)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dscvf_gcs.field.paths import make_path
from dscvf_gcs.mission.frame import wind_velocity_mps
from dscvf_gcs.station.laws import airspeed_for_ground_speed_mps
from dscvf_gcs.station.phase import PhaseMap

LOITER = {"type": "circle", "radius_m": 250, "center_m": [0, 0], "clockwise": True}
AIRSPEED_LO_MPS, AIRSPEED_HI_MPS = 17.5, 29.5    # the Aerosonde's 17..30 m/s, 0.5 m/s inside (SPEED_MARGIN_MPS)


def phase_map(wind_mps: float, path_spec=LOITER) -> PhaseMap:
    return PhaseMap(make_path(path_spec), wind_velocity_mps(wind_mps, 270.0), AIRSPEED_LO_MPS, AIRSPEED_HI_MPS, 22.0)


@pytest.mark.parametrize("wind_mps", [0.0, 3.0, 6.0])
def test_where_one_ground_speed_flies_every_course_the_phase_is_w(wind_mps):
    pm = phase_map(wind_mps)
    assert pm.identity
    w = np.linspace(-20.0, 20.0, 101)
    np.testing.assert_array_equal(pm.s(w), w)
    np.testing.assert_array_equal(pm.ds_dw(w), np.ones_like(w))
    # the speed law's centre: the cruise airspeed where it flies everywhere, else the one speed that does
    expected = 22.0 if wind_mps < 4.5 else AIRSPEED_LO_MPS + wind_mps
    np.testing.assert_allclose(pm.ground_speed_mps(w), expected)


@pytest.mark.parametrize("wind_mps", [8.0, 10.0, 12.0])
def test_in_strong_wind_the_phase_advances_evenly_for_an_aircraft_flying_the_profile(wind_mps):
    path = make_path(LOITER)
    pm = phase_map(wind_mps)
    assert not pm.identity
    w = np.linspace(0.0, 2.0 * math.pi, 2001)
    # monotone, one period per lap, never wrapped
    s = pm.s(w)
    assert np.all(np.diff(s) > 0) and s[0] == pytest.approx(0.0) and s[-1] == pytest.approx(2.0 * math.pi)
    np.testing.assert_allclose(pm.s(w + 4.0 * math.pi), s + 4.0 * math.pi, atol=1e-9)
    # ds/dt = ds/dw · g/|f′| is one constant: aircraft flying g stay evenly spaced in s
    d1 = path.df(w)
    rate = pm.ds_dw(w) * pm.ground_speed_mps(w) / np.hypot(d1[:, 0], d1[:, 1])
    assert np.ptp(rate) / np.mean(rate) < 0.02
    # g is flyable on each course: the wind triangle's airspeed stays in the band (to the 512-sample grid's
    # interpolation, well under the speed law's 0.1 m/s re-send step)
    course = np.arctan2(d1[:, 1], d1[:, 0])
    air = airspeed_for_ground_speed_mps(pm.ground_speed_mps(w), course, wind_velocity_mps(wind_mps, 270.0))
    assert np.all(air >= AIRSPEED_LO_MPS - 0.01) and np.all(air <= AIRSPEED_HI_MPS + 0.01)
    # and it swings as little as the band allows: lo + W downwind, hi − W upwind
    assert pm.ground_speed_mps(w).max() == pytest.approx(AIRSPEED_LO_MPS + wind_mps, abs=0.05)
    assert pm.ground_speed_mps(w).min() == pytest.approx(AIRSPEED_HI_MPS - wind_mps, abs=0.05)


def test_even_time_spacing_is_uneven_in_w_by_the_winds_swing():
    """Four aircraft a quarter lap apart in time on the 250 m circle in 10 m/s: their w spacing swings by ~11°
    about 90° (the least any flyable profile allows), which is why the consensus is taken on s."""
    pm = phase_map(10.0)
    s_grid = np.linspace(0.0, 2.0 * math.pi, 4001)
    w_of_s = np.interp(s_grid, pm.s_grid, pm.w_grid)
    quarter = 1000
    spacing = np.degrees(np.mod(np.roll(w_of_s, -quarter) - w_of_s, 2.0 * math.pi))
    assert 8.0 < np.max(np.abs(spacing - 90.0)) < 14.0
