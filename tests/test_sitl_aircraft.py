"""The JSBSim aircraft models of the rig against hand calculations from their own coefficients (real JSBSim)."""
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from dscvf_gcs.field.physics import G_MPS2
from sim.rig.vehicle import SimVehicle, load_profile

pytestmark = pytest.mark.sitl

AIRCRAFT = Path(__file__).resolve().parent.parent / "aircraft"
M_PER_FT = 0.3048
N_PER_LBF = 4.4482216152605
KG_PER_SLUG_FT3_TO_SI = 515.378818   # slug/ft^3 -> kg/m^3


def make(aircraft="aerosonde", wind=None, alt_agl_m=100.0, heading_deg=0.0):
    return SimVehicle(load_profile(aircraft), 1, 47.0, 8.0, 0.0, 0.0, 0.0, alt_agl_m, heading_deg, wind=wind)


def coefficients(model):
    """The model's own coefficients, read from its XML (not copied into the test)."""
    root = ET.parse(AIRCRAFT / model / f"{model}.xml").getroot()

    def value(function_name):
        fn = root.find(f".//function[@name='{function_name}']")
        return float(fn.find(".//value").text)

    lift = root.find(".//function[@name='aero/force/Lift_alpha']//tableData").text.split()
    table = dict(zip(map(float, lift[0::2]), map(float, lift[1::2])))
    mass = root.find("mass_balance/emptywt")
    assert mass.get("unit") == "KG"
    area = root.find("metrics/wingarea")
    assert area.get("unit") == "M2"
    return dict(CL0=table[0.0], CLa=(table[0.3] - table[0.0]) / 0.3, CLde=value("aero/force/Lift_elevator"),
                Cm0=value("aero/moment/Pitch_zero"), Cma=value("aero/moment/Pitch_alpha"),
                Cmde=value("aero/moment/Pitch_elevator"), mass_kg=float(mass.text), S_m2=float(area.text))


def fly_level(vehicle, eas_mps, seconds=45.0):
    ap = vehicle.autopilot
    ap.set_mode("FBWA")                      # wings level, altitude hold
    assert ap.guided_speed(eas_mps)
    vehicle.step(seconds)
    samples = []
    fdm = vehicle.model.fdm
    for _ in range(60):                      # 5 s of samples
        vehicle.step(1.0 / 12.0)
        samples.append((vehicle.alpha_rad, fdm["fcs/elevator-pos-rad"], vehicle.true_airspeed_mps,
                        fdm["atmosphere/rho-slugs_ft3"] * KG_PER_SLUG_FT3_TO_SI,
                        fdm["propulsion/engine/thrust-lbs"] * N_PER_LBF, vehicle.vd_mps))
    return np.mean(np.array(samples), axis=0)


@pytest.mark.parametrize("aircraft", ["aerosonde", "aerosonde_xl"])
def test_level_trim_alpha_matches_hand_calculation(aircraft):
    v = make(aircraft)
    eas = 25.0 if aircraft == "aerosonde" else 25.0 * math.sqrt(1.5)
    alpha, elevator, tas, rho, thrust_n, vd = fly_level(v, eas)
    assert abs(vd) < 0.1                      # level
    c = coefficients(aircraft)
    qbar_s = 0.5 * rho * tas ** 2 * c["S_m2"]
    # vertical balance (thrust along the body x axis tilts up by alpha in level flight), pitch balance (q = 0):
    #   CLa*a + CLde*de = (W - T sin a)/(q S) - CL0 ;  Cma*a + Cmde*de = -Cm0
    cl_required = (c["mass_kg"] * G_MPS2 - thrust_n * math.sin(alpha)) / qbar_s
    a_mat = np.array([[c["CLa"], c["CLde"]], [c["Cma"], c["Cmde"]]])
    alpha_hand, elevator_hand = np.linalg.solve(a_mat, [cl_required - c["CL0"], -c["Cm0"]])
    print(f"{aircraft}: alpha sim {math.degrees(alpha):.3f} deg, hand {math.degrees(alpha_hand):.3f} deg; "
          f"elevator sim {math.degrees(elevator):.3f}, hand {math.degrees(elevator_hand):.3f} deg")
    assert abs(math.degrees(alpha - alpha_hand)) < 1.0
    assert abs(math.degrees(elevator - elevator_hand)) < 1.0
    assert 2.0 < math.degrees(alpha) < 4.0    # SITL_JSBSIM.md: ~3 deg at 25 m/s


def test_scaled_airframe_is_froude_similar():
    """Same coefficients, lengths x1.5: the XL trims at the Aerosonde's alpha at sqrt(1.5) x the speed."""
    alpha_small = fly_level(make("aerosonde"), 25.0)[0]
    alpha_xl = fly_level(make("aerosonde_xl"), 25.0 * math.sqrt(1.5))[0]
    assert abs(math.degrees(alpha_small - alpha_xl)) < 0.3


def test_propeller_thrust_follows_beard_ct_polynomial():
    v = make()
    fly_level(v, 25.0, seconds=30.0)
    fdm = v.model.fdm
    n_rps = fdm["propulsion/engine/propeller-rpm"] / 60.0
    d_m = 20 * 0.0254
    u_mps = fdm["velocities/u-aero-fps"] * M_PER_FT
    j = u_mps / (n_rps * d_m)
    ct = 0.09357 - 0.06044 * j - 0.1079 * j * j
    rho = fdm["atmosphere/rho-slugs_ft3"] * KG_PER_SLUG_FT3_TO_SI
    thrust_expected_n = ct * rho * n_rps ** 2 * d_m ** 4
    thrust_n = fdm["propulsion/engine/thrust-lbs"] * N_PER_LBF
    # linear interpolation of the 0.1-spaced CT table errs by at most 0.1079 * 0.05^2 = 2.7e-4 in CT
    assert thrust_n == pytest.approx(thrust_expected_n, abs=2.7e-4 * rho * n_rps ** 2 * d_m ** 4 + 0.05)
    assert 0.3 < j < 0.7                      # a sane operating point (CT > 0, below the zero-thrust J 0.69)


@pytest.mark.parametrize("aircraft, bank_deg", [("aerosonde", 30.0), ("aerosonde_xl", 25.0)])
def test_coordinated_turn_rate_matches_g_tan_phi_over_v(aircraft, bank_deg):
    v = make(aircraft)
    ap = v.autopilot
    ap.set_mode("GUIDED")
    alt0 = v.alt_rel_m
    for _ in range(20):                       # settle; SET_ATTITUDE_TARGET re-sent at 1 Hz (timeout 3 s)
        ap.guided_roll(math.radians(bank_deg))
        v.step(1.0)
    rows = []
    for _ in range(15 * 10):
        if len(rows) % 10 == 0:
            ap.guided_roll(math.radians(bank_deg))
        v.step(0.1)
        rows.append((v.sim_time_s, math.radians(v.course_deg), v.roll_rad, v.true_airspeed_mps, v.alt_rel_m,
                     v.beta_rad))
    t, course, roll, tas, alt, beta = np.array(rows).T
    rate = np.polyfit(t, np.unwrap(course), 1)[0]
    expected = G_MPS2 * math.tan(roll.mean()) / tas.mean()
    print(f"{aircraft}: bank {math.degrees(roll.mean()):.2f} deg, turn rate {math.degrees(rate):.3f} deg/s, "
          f"g tan(phi)/V {math.degrees(expected):.3f} deg/s, error {100 * (rate / expected - 1):.2f} %, "
          f"beta {math.degrees(np.abs(beta).max()):.2f} deg")
    assert rate == pytest.approx(expected, rel=0.05)
    assert abs(math.degrees(roll.mean()) - bank_deg) < 1.5
    assert np.abs(alt - alt0).max() < 5.0     # the 1/cos(phi) lift term holds altitude in the turn


def _manoeuvre(vehicle, seed, minutes):
    rng = np.random.default_rng(seed)
    ap, p = vehicle.autopilot, vehicle.autopilot.params
    roll_limit = math.radians(p["ROLL_LIMIT_DEG"])
    worst = dict(roll=0.0, alt_lo=1e9, alt_hi=-1e9, eas_lo=1e9, eas_hi=-1e9, alpha=0.0)
    bank_cmd = None
    for k in range(int(minutes * 60 * 4)):    # 4 Hz bookkeeping
        if k % 80 == 0:                       # a new manoeuvre every 20 s
            bank_cmd = None
            choice = rng.integers(0, 7)
            if choice == 0:
                ap.set_mode(str(rng.choice(["LOITER", "CIRCLE", "FBWA", "RTL"])))
            elif choice in (1, 2):
                ap.set_mode("GUIDED")
                ap.guided_course(float(rng.uniform(0, 360)), float(rng.uniform(1.0, 12.0)))
            elif choice == 3:
                ap.set_mode("GUIDED")
                bank_cmd = float(rng.uniform(-1.0, 1.0)) * roll_limit
            elif choice == 4:
                ap.guided_speed(float(rng.uniform(p["AIRSPEED_MIN"], p["AIRSPEED_MAX"])))
            elif choice == 5:
                ap.guided_altitude(float(rng.uniform(60.0, 200.0)))
            else:
                lat, lon = ap.frame.to_latlon(*rng.uniform(-800, 800, size=2))
                ap.reposition(lat, lon, radius_m=float(rng.choice([-1, 1]) * rng.uniform(100, 300)))
        if bank_cmd is not None and k % 4 == 0:
            ap.guided_roll(bank_cmd)
        vehicle.step(0.25)
        state = [vehicle.roll_rad, vehicle.alt_rel_m, vehicle.airspeed_mps, vehicle.alpha_rad, vehicle.lat_deg]
        assert all(math.isfinite(x) for x in state), f"NaN at t={vehicle.sim_time_s}"
        worst["roll"] = max(worst["roll"], abs(vehicle.roll_rad))
        worst["alt_lo"], worst["alt_hi"] = min(worst["alt_lo"], vehicle.alt_rel_m), max(worst["alt_hi"],
                                                                                          vehicle.alt_rel_m)
        worst["eas_lo"], worst["eas_hi"] = min(worst["eas_lo"], vehicle.airspeed_mps), max(worst["eas_hi"],
                                                                                             vehicle.airspeed_mps)
        worst["alpha"] = max(worst["alpha"], abs(vehicle.alpha_rad))
    return worst


@pytest.mark.parametrize("aircraft, wind", [("aerosonde", None),
                                            ("aerosonde_xl", {"speed_mps": 6.0, "from_deg": 250.0,
                                                              "turbulence": "light", "seed": 3})])
def test_ten_minutes_of_manoeuvring_stay_stable(aircraft, wind):
    v = make(aircraft, wind=wind)
    p = v.autopilot.params
    worst = _manoeuvre(v, seed=11, minutes=10.0)
    print(aircraft, {k: round(math.degrees(x) if k in ("roll", "alpha") else x, 2) for k, x in worst.items()})
    # commanded altitudes 60..200 m (RTL 100 m): transients of a 3 m/s climb/sink loop stay within 30 m
    assert 30.0 < worst["alt_lo"] and worst["alt_hi"] < 230.0
    # airspeed within the profile's limits, with the throttle/pitch loops' transient margin (2 m/s; 4 in turbulence)
    margin = 2.0 if wind is None else 4.0
    assert p["AIRSPEED_MIN"] - margin < worst["eas_lo"] and worst["eas_hi"] < p["AIRSPEED_MAX"] + margin
    assert worst["roll"] < math.radians(p["ROLL_LIMIT_DEG"] + (3.0 if wind is None else 8.0))
    assert worst["alpha"] < 0.41              # never near the stall (CL peak at 0.41 rad)


def test_turbulence_is_seeded_and_shakes_the_airframe():
    def fly(seed, turbulence="moderate"):
        v = make(wind={"speed_mps": 8.0, "from_deg": 200.0, "turbulence": turbulence, "seed": seed})
        eas = []
        for _ in range(200):
            v.step(0.1)
            eas.append(v.airspeed_mps)
        return (v.lat_deg, v.lon_deg, v.alt_rel_m), np.std(eas)

    end_a, std_a = fly(1)
    end_b, _ = fly(1)
    end_c, _ = fly(2)
    _, std_calm = fly(1, turbulence="none")
    assert end_a == end_b                     # same seed, same flight
    assert end_a != end_c
    assert std_a > 0.3 > std_calm             # moderate Dryden gusts move the airspeed by tenths of m/s at least


def test_local_frame_agrees_with_pymap3d_within_centimetres():
    import pymap3d

    from sim.rig.autopilot import EquirectangularFrame
    frame = EquirectangularFrame(47.0, 8.0, 400.0)
    for east_m, north_m in [(1000.0, 0.0), (0.0, -1500.0), (2000.0, 2000.0)]:
        lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, 47.0, 8.0, 400.0)
        n, e = frame.to_ne(lat, lon)
        # equirectangular vs tangent plane: second-order terms, bounded by d^2 / R (1.3 m at 2.8 km); both
        # frames only ever exchange lat/lon, so this never shows between the GCS and the rig
        assert math.hypot(n - north_m, e - east_m) < (east_m ** 2 + north_m ** 2) / 6.371e6
        assert frame.to_latlon(n, e) == pytest.approx((lat, lon), abs=1e-12)
