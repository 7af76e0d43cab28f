"""The fixed-wing model (sim/kinematic/aircraft.py), the station's decision code flying it (sim/kinematic/gcs.py)
and `dscvf-gcs validate --simulate`."""
import copy
import json
import math
import time

import numpy as np
import pytest

from dscvf_gcs import cli
from dscvf_gcs.field.physics import G_MPS2
from dscvf_gcs.mission import load_plan
from dscvf_gcs.mission.frame import wind_velocity_mps
from dscvf_gcs.station.decide import FleetPicture
from dscvf_gcs.station.laws import compass_course_deg, turn_rate_from_roll_rps
from fakes import LOITER_MISSION, engage_all
from sim.kinematic.aircraft import ROLL_TAU_S, FixedWingFleet
from sim.kinematic.gcs import EXIT_CONFLICT, fly_plan

CROSSING = """\
name: crossing
origin: {lat_deg: -35.3632621, lon_deg: 149.1652374, alt_amsl_m: 584}
path: {type: line, start_m: [-1500, 0], end_m: [1500, 0]}
field: {avoidance: off, guard: off}
coordination: {graph: {edges: [[1, 2]]}, offsets: [0, 0]}
vehicles:
  - {sysid: 1, type: aerosonde, start: {pos_m: [-1000, 0], course_deg: 0}}
  - {sysid: 2, type: aerosonde, path: {type: line, start_m: [0, -1500], end_m: [0, 1500]},
     start: {pos_m: [0, -1000], course_deg: 90}}
control: {rate_hz: 10, command: heading, altitude_m: 100, settle_time_s: 10, duration_s: 70}
wind: {speed_mps: 0, from_deg: 270}
"""


def _fleet(n=1, heading=0.0, bank=0.0, airspeed=22.0, wind=(0.0, 0.0), **kw):
    return FixedWingFleet(pos_m=np.zeros((n, 2)), heading_rad=np.full(n, heading), bank_rad=np.full(n, bank),
                          airspeed_mps=np.full(n, airspeed), roll_limit_rad=np.radians(40.0), airspeed_min_mps=17.0,
                          airspeed_max_mps=30.0, wind_enu_mps=wind, **kw)


def _fly(fleet, seconds, bank, airspeed, dt=0.025):
    track = []
    for _ in range(int(round(seconds / dt))):
        fleet.step(dt, bank, airspeed)
        track.append(fleet.pos_m.copy())
    return np.array(track)


# ------------------------------------------------------------------------------------------------ the aircraft model
def test_model_constants_are_the_rigs_autopilot():
    from sim.kinematic import aircraft
    from sim.rig import autopilot

    assert aircraft.STEP_S == pytest.approx(autopilot.OUTER_DIVIDER * autopilot.INNER_DT_S)
    assert aircraft.ROLL_SLEW_RPS == pytest.approx(autopilot.ROLL_SLEW_RPS)
    assert aircraft.COURSE_TAU_S == autopilot.COURSE_TAU_S


@pytest.mark.parametrize("bank_deg, airspeed", [(30.0, 22.0), (-20.0, 27.0)])
def test_steady_coordinated_turn_has_radius_v2_over_g_tan_phi(bank_deg, airspeed):
    phi = math.radians(bank_deg)
    fleet = _fleet(bank=phi, airspeed=airspeed)
    track = _fly(fleet, 120.0, phi, airspeed)[:, 0]
    # the circle through the track (least squares: x² + y² + D·x + E·y + F = 0)
    a = np.column_stack([track, np.ones(len(track))])
    d, e, f = np.linalg.lstsq(a, -np.sum(track ** 2, axis=1), rcond=None)[0]
    centre = np.array([-d / 2, -e / 2])
    radius = np.hypot(*(track - centre).T)
    expected = airspeed ** 2 / (G_MPS2 * math.tan(abs(phi)))
    assert radius == pytest.approx(np.full(len(radius), expected), rel=0.01)
    # a right (positive) bank turns clockwise: ψ decreases
    assert np.sign(fleet.heading_rate_rps()[0]) == -np.sign(phi)


def test_roll_lag_reaches_63_percent_in_its_time_constant():
    # without the demand's slew the bank is first order: 1 - 1/e of a step after ROLL_TAU_S
    dt = 0.001
    fleet = _fleet(roll_slew_rps=1e9)
    step = math.radians(30.0)
    bank = []
    for _ in range(int(3 * ROLL_TAU_S / dt)):
        fleet.step(dt, step, 22.0)
        bank.append(fleet.bank_rad[0])
    t63 = (np.argmax(np.array(bank) >= (1 - math.exp(-1)) * step) + 1) * dt
    assert t63 == pytest.approx(ROLL_TAU_S, abs=2 * dt)
    # with the rig's 90°/s slew the same step takes the slew's 1/3 s longer at most
    fleet = _fleet()
    bank = []
    for _ in range(int(2.0 / dt)):
        fleet.step(dt, step, 22.0)
        bank.append(fleet.bank_rad[0])
    t63_slewed = (np.argmax(np.array(bank) >= (1 - math.exp(-1)) * step) + 1) * dt
    assert ROLL_TAU_S < t63_slewed <= ROLL_TAU_S + math.radians(30.0) / math.radians(90.0)


def test_ground_track_drifts_with_the_wind():
    wind = wind_velocity_mps(5.0, 270.0)                 # from the west: blows east at 5 m/s
    np.testing.assert_allclose(wind, [5.0, 0.0], atol=1e-12)
    fleet = _fleet(heading=math.pi / 2, wind=wind)      # heading north, wings level
    track = _fly(fleet, 100.0, 0.0, 22.0)[:, 0]
    np.testing.assert_allclose(track[-1], [500.0, 2200.0], rtol=1e-9)
    assert fleet.ground_speed_mps()[0] == pytest.approx(math.hypot(22.0, 5.0))
    # a steady turn: the loop closes displaced by the wind over one turn, W·2π/|ψ̇|
    phi = math.radians(30.0)
    fleet = _fleet(bank=phi, wind=wind)
    period = 2 * math.pi / abs(fleet.heading_rate_rps()[0])
    dt = period / 4000
    track = _fly(fleet, period, phi, 22.0, dt=dt)[:, 0]
    np.testing.assert_allclose(track[-1], wind * period, atol=0.05)


def test_airspeed_follows_its_setpoint_within_the_profile():
    fleet = _fleet()
    _fly(fleet, 30.0, 0.0, 45.0)                         # beyond AIRSPEED_MAX: held at 30
    assert fleet.airspeed_mps[0] == pytest.approx(30.0, abs=1e-3)
    before = fleet.airspeed_mps[0]
    fleet.step(0.1, 0.0, 17.0)
    assert before - fleet.airspeed_mps[0] <= fleet.airspeed_accel_mps2 * 0.1 + 1e-12


# ------------------------------------------------------------------------------------------------ the decision module
def test_decider_on_the_model_picture_commands_what_the_station_sends(station):
    """The station senses telemetry (dead-reckoning, clock rates, supervision, the roll limit it read) and sends
    course setpoints through its link; fly_plan builds its picture directly from the aircraft state. Both must give
    the same setpoints for the same fleet."""
    st, link, _ = station
    engage_all(st, link)
    rng = np.random.default_rng(3)
    for t in link.tracks.values():                       # off the path, turning, some faster than planned
        t.east_m += float(rng.normal(0, 30.0))
        t.north_m += float(rng.normal(0, 30.0))
        t.course_rad_enu += float(rng.normal(0, 0.3))
        t.airspeed_mps = float(rng.uniform(20.0, 26.0))
        t.roll_rad = float(rng.uniform(-0.4, 0.4))
        t.ve_mps, t.vn_mps = 24.0 * math.cos(t.course_rad_enu), 24.0 * math.sin(t.course_rad_enu)

    def advance():
        link.advance(0.1)
        for t in link.tracks.values():
            t.last_position_wall_s = time.time() + 1.0  # a sample of "now": nothing to dead-reckon

    for _ in range(3):
        advance()
        st.step(time.monotonic())
    memory, joined = copy.deepcopy(st.memory), np.array([lv.joined for lv in st.live])
    decider = copy.deepcopy(st.decider)      # its state too: the slots shared out and the joins' consensus weights
    advance()
    st.step(time.monotonic())

    tracks = [link.tracks[s] for s in st.sysids]
    airspeed = np.array([t.airspeed_mps for t in tracks])
    roll = np.array([t.roll_rad for t in tracks])
    pic = FleetPicture(
        pos_m=np.array([[t.east_m, t.north_m] for t in tracks]),
        course_rad=np.array([t.course_rad_enu for t in tracks]), ground_speed_mps=np.full(4, 24.0),
        airspeed_mps=airspeed, turn_rate_rps=turn_rate_from_roll_rps(roll, airspeed),
        known=np.ones(4, bool), stale=np.zeros(4, bool), controlled=np.ones(4, bool), age_s=np.zeros(4),
        wind_speed_mps=np.full(4, 3.0), roll_limit_deg=np.full(4, 35.0), dt_s=0.1)
    dec = decider.decide(pic, memory, joined)
    sent = np.array([link.commanders[s].courses[-1][0] for s in st.sysids])
    expected = compass_course_deg(dec.course_setpoint_rad)
    np.testing.assert_allclose((sent - expected + 180.0) % 360.0 - 180.0, 0.0, atol=1e-9)
    np.testing.assert_allclose(st.memory.w, dec.w, rtol=0, atol=1e-12)
    # not a fixed point: the setpoints lead the courses by τ·ψ̇, which differ between the aircraft
    assert np.ptp(dec.heading_rate) > 1e-3


# ------------------------------------------------------------------------------------------------ fly_plan, validate
def test_fly_plan_on_loiter_keeps_separation_clearance_and_curvature():
    summary = fly_plan(load_plan(LOITER_MISSION), duration_s=150.0)
    f = summary["fleet"]
    assert summary["sim_time_s"] == pytest.approx(150.0)
    assert (f["separation_violations"], f["obstacle_violations"], f["curvature_violations"]) == (0, 0, 0)
    assert f["repulsive_disc_entries"] == 0
    assert f["min_obstacle_clearance_m"] > 0 and f["min_separation_m"] > 0
    # the tower stands on the circle: every aircraft passes it (about two laps of 71 s each)
    assert summary["closest_obstacle"]["clearance_m"] < 50.0
    assert f["path_error_free_p95_m"] is not None and f["coordination_error_free_max"] is not None


def test_validate_simulate_flags_a_predicted_conflict_and_passes_loiter(tmp_path, capsys):
    mission = tmp_path / "crossing.yaml"
    mission.write_text(CROSSING)
    assert cli.main(["validate", str(mission)]) == 0              # the checks alone pass it
    capsys.readouterr()
    assert cli.main(["validate", str(mission), "--simulate"]) == EXIT_CONFLICT
    out = capsys.readouterr().out
    assert "closest pair: #1-#2" in out
    assert out.strip().splitlines()[-1].startswith("WARNING: predicted conflict: 1 separation")
    assert cli.main(["validate", str(LOITER_MISSION), "--simulate", "--duration", "40"]) == 0
    out = capsys.readouterr().out
    assert "WARNING" not in out and "closest tower: tower" in out and out.strip().endswith("no conflict predicted")


def test_validate_duration_needs_simulate(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["validate", str(LOITER_MISSION), "--duration", "30"])
    assert exc.value.code == 2
    assert "--duration 30.0: give --simulate" in capsys.readouterr().err


def test_cli_model_gcs_writes_the_run_folder(tmp_path, capsys):
    from sim.kinematic.simulator import main

    out = tmp_path / "run"
    assert main(["--mission", str(LOITER_MISSION), "--model", "gcs", "--duration", "5", "--wind", "6", "90",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["simulator"] == "kinematic-gcs" and summary["sim_time_s"] == pytest.approx(5.0)
    assert summary["wind"] == {"speed_mps": 6.0, "from_deg": 90.0}
    assert {"min_separation_m", "min_obstacle_clearance_m", "separation_violations", "obstacle_violations",
            "repulsive_disc_entries", "curvature_violations", "path_error_free_p95_m",
            "coordination_error_free_max"} <= set(summary["fleet"])
    traj = np.load(out / "trajectories.npz")
    assert traj["pos_m"].shape == (51, 4, 2)         # 10 Hz records, both ends
    assert (out / "plots" / "trajectories.png").stat().st_size > 5000
    assert "predicted (kinematic-gcs model, 5 s, wind 6 m/s from 90 deg" in capsys.readouterr().out


def test_validate_simulate_names_why_the_model_cannot_fly_a_mission(capsys):
    robots = LOITER_MISSION.parent / "paper_circle.yaml"
    assert cli.main(["validate", str(robots), "--simulate"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--simulate: vehicles[0]" in err[0] and "Fix:" in err[0]
