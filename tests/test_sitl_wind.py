"""The rig's turbulence (sim/rig/wind.py): MIL-F-8785C's low-altitude Dryden model, one generator per aircraft."""
import math

import numpy as np
import pytest

from sim.rig.vehicle import SimVehicle, load_profile
from sim.rig.wind import KT_MPS, Gusts, Wind, dryden_scales

M_PER_FT = 0.3048


def test_scales_are_the_standards_low_altitude_figures():
    # at 1000 ft the low-altitude model meets the medium-altitude one: L_u = L_w = 1000 ft, sigma_u = sigma_w
    l_uv, l_w, s_uv, s_w = dryden_scales(1000 * M_PER_FT, "light")
    assert l_uv == pytest.approx(1000 * M_PER_FT) and l_w == pytest.approx(1000 * M_PER_FT)
    assert s_uv == pytest.approx(s_w)
    # sigma_w = 0.1 W20 with W20 = 15 / 30 / 45 kt for light / moderate / severe, at every height
    for severity, w20_kt in (("light", 15), ("moderate", 30), ("severe", 45)):
        assert dryden_scales(100.0, severity)[3] == pytest.approx(0.1 * w20_kt * KT_MPS)
    # nearer the ground the horizontal gusts are stronger relative to the vertical and the eddies smaller
    low, high = dryden_scales(30.0, "light"), dryden_scales(120.0, "light")
    assert low[2] > high[2] > high[3] and low[0] < high[0] and low[1] < high[1]
    # below 10 ft and above 1000 ft the figures are held
    assert dryden_scales(0.5, "light") == pytest.approx(dryden_scales(10 * M_PER_FT, "light"))
    assert dryden_scales(2000.0, "light") == pytest.approx(dryden_scales(1000 * M_PER_FT, "light"))
    assert dryden_scales(100.0, "none")[2:] == (0.0, 0.0)


def _series(gusts, steps, dt_s, airspeed_mps=22.0, h_agl_m=100.0):
    return np.array([gusts.step(dt_s, airspeed_mps, h_agl_m) for _ in range(steps)])


@pytest.mark.parametrize("dt_s", [pytest.param(0.025, marks=pytest.mark.slow), 0.25])
def test_gusts_have_the_standards_sigma_and_correlation_time(dt_s):
    # the wind blows toward the east: u is the east component, v the north one
    duration_s, v_mps, h_m = 12000.0, 22.0, 100.0
    x = _series(Gusts("light", math.radians(90.0), seed=5), int(duration_s / dt_s), dt_s, v_mps, h_m)
    l_uv, l_w, s_uv, s_w = dryden_scales(h_m, "light")
    for axis, sigma, tau_s in ((1, s_uv, l_uv / v_mps), (0, s_uv, l_uv / (2 * v_mps)), (2, s_w, l_w / (2 * v_mps))):
        series = x[:, axis] if axis != 0 else -x[:, 0]
        # sampling error of a correlated process: ~1/sqrt(2 N_eff), N_eff = T / (2 tau) >= 250 here; 4 of them
        n_eff = duration_s / (2 * tau_s)
        assert np.std(series) == pytest.approx(sigma, rel=4 / math.sqrt(2 * n_eff))
        assert abs(np.mean(series)) < 4 * sigma / math.sqrt(n_eff)
        lag = int(round(tau_s / dt_s))
        r = np.corrcoef(series[:-lag], series[lag:])[0, 1]
        assert r == pytest.approx(math.exp(-1.0), abs=4 / math.sqrt(n_eff))      # first order: e^-1 at tau


def test_the_same_seed_gives_the_same_gusts_and_another_seed_others():
    a = _series(Gusts("moderate", 0.3, seed=11), 500, 0.1)
    b = _series(Gusts("moderate", 0.3, seed=11), 500, 0.1)
    c = _series(Gusts("moderate", 0.3, seed=12), 500, 0.1)
    assert np.array_equal(a, b) and not np.allclose(a, c)
    assert Wind.from_config({"speed_mps": 3, "turbulence": "none"}).gusts() is None


def _fly_gusts(vehicles, seconds):
    """Step every vehicle in turn (as one rig worker does) and record the gusts JSBSim applies to the first."""
    first = vehicles[0].model
    out = []
    for _ in range(int(seconds * 10)):
        for v in vehicles:
            v.step(0.1)
        out.append([first[f"atmosphere/gust-{axis}-fps"] * M_PER_FT for axis in ("north", "east", "down")]
                   + [first[f"atmosphere/total-wind-{axis}-fps"] * M_PER_FT for axis in ("north", "east")])
    return np.array(out)


@pytest.mark.sitl
def test_each_aircraft_flies_its_own_turbulence():
    """One generator per aircraft: the first aircraft's gusts do not depend on who else flies in the process."""
    profile = load_profile("aerosonde")
    wind = {"speed_mps": 3.0, "from_deg": 270.0, "turbulence": "light"}

    def vehicle(sysid, east_m):
        return SimVehicle(profile, sysid, 47.0, 8.0, 584.0, east_m, 0.0, 100.0, 0.0, wind={**wind, "seed": sysid})

    alone = _fly_gusts([vehicle(1, 0.0)], 20.0)
    together = _fly_gusts([vehicle(1, 0.0), vehicle(2, 400.0)], 20.0)
    np.testing.assert_allclose(together[:, :3], alone[:, :3], rtol=0, atol=1e-12)
    assert np.std(alone[:, :3], axis=0).min() > 0.1                  # and there are gusts
    # the total wind JSBSim flies in is the steady wind (3 m/s toward the east) plus these gusts
    np.testing.assert_allclose(alone[:, 3], alone[:, 0], atol=1e-6)
    np.testing.assert_allclose(alone[:, 4], 3.0 + alone[:, 1], atol=1e-6)


@pytest.mark.sitl
def test_the_turbulence_depends_on_the_height_above_ground_not_the_field_elevation():
    """JSBSim's own model took the intensity from the altitude above sea level: 100 m over a 584 m field got
    2-7 times the gusts of 100 m over the sea. The same flight over both fields now gets the standard's figures."""
    profile = load_profile("aerosonde")
    sigma = []
    for field_m in (0.0, 584.0):
        v = SimVehicle(profile, 1, 47.0, 8.0, field_m, 0.0, 0.0, 100.0, 0.0,
                       wind={"speed_mps": 3.0, "from_deg": 270.0, "turbulence": "light", "seed": 4})
        sigma.append(np.std(_fly_gusts([v], 120.0)[:, :3], axis=0))
    # the height over ground is the same within metres and the airspeed within a few %: the same gusts within 10 %
    np.testing.assert_allclose(sigma[1], sigma[0], rtol=0.1)
