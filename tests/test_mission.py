"""Mission schema, aircraft profiles, geometry checks and resolution."""
from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from dscvf_gcs.field.cooperative import complete_graph, ring_graph
from dscvf_gcs.field.options import FieldOptions
from dscvf_gcs.field.physics import G_MPS2
from dscvf_gcs.mission import (
    MissionError,
    load_mission,
    mission_from_dict,
    resolve_mission,
    resolved_dict,
    turn_radius_m,
    turn_rate_limit_rps,
    validate_main,
)
from dscvf_gcs.mission.checks import path_blocks
from dscvf_gcs.mission.profiles import PROJECT_AIRCRAFT_DIR, load_profile_file
from fakes import TEST_PLANE_PROFILE

MISSIONS_DIR = Path(__file__).resolve().parents[1] / "missions"
MISSION_FILES = sorted(MISSIONS_DIR.glob("*.yaml"))

PROFILE = TEST_PLANE_PROFILE          # profile_dir (conftest.py) holds it as testplane.yaml
# ρ of the test plane in calm air: 20² / (g tan 45°) = 40.79 m.
RHO_TEST_M = 20.0 ** 2 / G_MPS2


def base_mission() -> dict:
    """A valid 3-aircraft loiter on a 250 m circle (test plane profile, calm air)."""
    return {
        "name": "t",
        "origin": {"lat_deg": -35.36, "lon_deg": 149.16, "alt_amsl_m": 584},
        "path": {"type": "circle", "radius_m": 250, "center_m": [0, 0], "clockwise": True},
        "obstacles": [{"center_m": [0, -250], "radius_m": 40, "name": "tower"}],
        "vehicles": [
            {"sysid": 1, "type": "testplane", "start": {"pos_m": [0, 250], "course_deg": 0}},
            {"sysid": 2, "type": "testplane", "start": {"pos_m": [216.5, -125], "course_deg": -150}},
            {"sysid": 3, "type": "testplane", "start": {"pos_m": [-216.5, -125], "course_deg": 150}},
        ],
    }


def resolve(data: dict, profile_dir):
    return resolve_mission(mission_from_dict(data, "missions/x.yaml"), [profile_dir])


def errors_of(data: dict, profile_dir) -> list[str]:
    with pytest.raises(MissionError) as info:
        resolve(data, profile_dir)
    return [p.text("missions/x.yaml") for p in info.value.errors]


def edit(change) -> dict:
    data = base_mission()
    change(data)
    return data


# ---------------------------------------------------------------- the shipped missions
@pytest.mark.parametrize("mission_file", MISSION_FILES, ids=[p.name for p in MISSION_FILES])
def test_every_shipped_mission_validates(mission_file, capsys):
    plan = resolve_mission(load_mission(mission_file))
    assert plan.n >= 1
    assert plan.warnings == []   # no planned conflict, no tight curvature, no Assumption 2 problem
    assert validate_main(mission_file) == 0
    out = capsys.readouterr().out
    assert "turn_radius" in out and "coordination:" in out and out.rstrip().endswith("OK")


def test_the_required_missions_exist():
    names = {p.stem for p in MISSION_FILES}
    assert {"paper_circle", "paper_lissajous", "loiter", "lissajous"} <= names


def test_paper_circle_matches_dscvf_section_6():
    plan = resolve_mission(load_mission(MISSIONS_DIR / "paper_circle.yaml"))
    o = plan.options
    assert (o.length_scale_m, o.k1, o.k2, o.k_c, o.k_r, o.k_theta, o.bump_a, o.bump_b) == (1, 1, 1, 10, 1, 100, .1, .9)
    np.testing.assert_allclose(plan.turn_limit_rps, [1, 2, 3, 4])
    np.testing.assert_allclose(plan.speed_mps, 1.0)
    np.testing.assert_allclose(plan.w_star, 0.5 * np.arange(1, 5))
    np.testing.assert_allclose(plan.w0, plan.w_star + np.pi, atol=1e-9)
    # Starts on the path with the tangent course.
    path = plan.paths[0]
    np.testing.assert_allclose(path.f(plan.w0), plan.start_pos_m, atol=1e-8)
    tangent = path.df(plan.w0)
    np.testing.assert_allclose(np.cos(plan.start_course_rad), tangent[:, 0] / 5.0, atol=1e-8)
    np.testing.assert_allclose(np.sin(plan.start_course_rad), tangent[:, 1] / 5.0, atol=1e-8)
    # The Fig. 4 repulsive boundary (x − 5)² + y² − 1: r_Q = k_s r + r_c = 1.
    r_q = o.k_s * plan.obstacle_radius_m + plan.safety_radius_m[:, None]
    np.testing.assert_allclose(r_q, 1.0, atol=1e-12)
    np.testing.assert_allclose(plan.obstacle_center_m, [[5.0, 0.0]])
    assert (plan.laplacian != ring_graph(4)).nnz == 0
    assert plan.mission.control.duration_s == 100 and plan.mission.control.rate_hz * 0.002 >= 1


def test_paper_lissajous_matches_dscvf_section_6():
    plan = resolve_mission(load_mission(MISSIONS_DIR / "paper_lissajous.yaml"))
    o = plan.options
    assert (o.k_c, o.k_theta, o.k_s, o.avoidance) == (1, 5, 1.25, "paper")
    w = np.linspace(0, 2 * np.pi, 50)
    expected = np.stack([0.6 * np.sin(3 * w) + 1, 0.6 * np.sin(2 * w) + 1], axis=-1)
    np.testing.assert_allclose(plan.paths[0].f(w), expected, atol=1e-12)
    np.testing.assert_allclose(plan.turn_radius_m, 0.1 / 3.0)
    np.testing.assert_allclose(plan.obstacle_center_m, [[1, 1.6], [1, 0.7]])
    np.testing.assert_allclose(plan.obstacle_radius_m, [0.1, 0.2])
    np.testing.assert_allclose(plan.paths[0].f(plan.w0), plan.start_pos_m, atol=1e-8)
    assert plan.mission.control.duration_s == 200


def test_uav_missions_respect_the_design_geometry():
    loiter = resolve_mission(load_mission(MISSIONS_DIR / "loiter.yaml"))
    assert loiter.n >= 4 and set(loiter.vehicle_types) == {"aerosonde"}
    tower = loiter.obstacle_radius_m.argmax()
    assert loiter.obstacle_radius_m[tower] == 40
    # The tower stands on the circle.
    assert np.hypot(*loiter.obstacle_center_m[tower]) == pytest.approx(250.0, abs=0.5)
    np.testing.assert_allclose(np.diff(loiter.w_star), 2 * np.pi / loiter.n)
    assert loiter.options.length_scale_m == pytest.approx(50.0)
    liss = resolve_mission(load_mission(MISSIONS_DIR / "lissajous.yaml"))
    assert liss.n == 4 and len(liss.obstacle_radius_m) == 2
    tightest_m = 1.0 / liss.paths[0].max_curvature_1pm()
    assert tightest_m >= 1.5 * liss.turn_radius_m.max()


# ---------------------------------------------------------------- turning limits (R1)
def test_turn_limits_follow_r1(profile_dir):
    data = base_mission()
    data["wind"] = {"speed_mps": 4.0, "from_deg": 90}
    data["vehicles"][1]["roll_limit_deg"] = 30.0
    data["vehicles"][2]["airspeed_mps"] = 25.0
    plan = resolve(data, profile_dir)
    v_g = np.array([24.0, 24.0, 29.0])
    tan_phi = np.tan(np.radians([45.0, 30.0, 45.0]))
    np.testing.assert_allclose(plan.ground_speed_max_mps, v_g)
    np.testing.assert_allclose(plan.turn_limit_rps, G_MPS2 * tan_phi / v_g)
    np.testing.assert_allclose(plan.turn_radius_m, v_g ** 2 / (G_MPS2 * tan_phi))
    np.testing.assert_allclose(plan.turn_radius_m * plan.turn_limit_rps, v_g)   # ρ = V_ground,max / ū
    assert turn_radius_m(45.0, 20.0) == pytest.approx(RHO_TEST_M)
    assert turn_rate_limit_rps(45.0, 20.0) == pytest.approx(20.0 / RHO_TEST_M)


def test_paper_robot_radius_is_speed_over_turn_limit(profile_dir):
    data = base_mission()
    data["vehicles"][0] = {"sysid": 1, "speed_mps": 2.0, "turn_rate_limit_rps": 0.5, "safety_radius_m": 1.0,
                           "start": {"pos_m": [0, 250], "course_deg": 0}}
    plan = resolve(data, profile_dir)
    assert plan.turn_radius_m[0] == pytest.approx(4.0)
    assert math.isnan(plan.roll_limit_deg[0]) and plan.vehicle_types[0] == "robot"


# ---------------------------------------------------------------- defaults and derived values
def test_field_defaults_are_the_field_librarys(profile_dir):
    """Except an aircraft mission's gains, derived from its physics (test_mission_gains.py), and its options beyond
    the paper, the loiter mission's (resolve.AIRCRAFT_OPTION_DEFAULTS)."""
    from dscvf_gcs.mission.resolve import AIRCRAFT_OPTION_DEFAULTS
    plan = resolve(base_mission(), profile_dir)
    defaults = FieldOptions()
    for name in ("k_r", "k_s", "reactive", "bump", "avoidance",
                 "wdot_max", "exit_margin", "sensing_range_m", "trigger_horizon_turns", "gamma_margin_m"):
        assert getattr(plan.options, name) == getattr(defaults, name), name
    for name, value in AIRCRAFT_OPTION_DEFAULTS.items():
        assert getattr(plan.options, name) == value, name
    d = plan.derivation
    assert (plan.options.law, plan.options.k_theta, plan.options.k1, plan.options.k2, plan.options.k_c) == (
        d.law, d.k_theta, d.k_path, d.k_path, d.k_c)
    assert plan.options.length_scale_m == pytest.approx(250.0 / 5.0)   # auto ℓ = extent / 5


def test_field_settings_reach_the_options(profile_dir):
    data = edit(lambda d: d.update(field={"length_scale_m": 30, "gamma": 2, "k_c": 3, "avoidance": "symmetric",
                                          "sensing_range_m": 400}))
    o = resolve(data, profile_dir).options
    assert (o.length_scale_m, o.gamma, o.k_c, o.avoidance, o.sensing_range_m) == (30, 2, 3, "symmetric", 400)
    data = edit(lambda d: d.update(field={"trigger": "relative", "trigger_horizon_turns": 0.25, "gamma_margin_m": 10}))
    o = resolve(data, profile_dir).options
    assert (o.trigger, o.trigger_horizon_turns, o.gamma_margin_m) == ("relative", 0.25, 10.0)
    data = edit(lambda d: d.update(field={"gamma": "reachable", "gamma_margin_m": 20, "w_episode": "abreast"}))
    o = resolve(data, profile_dir).options
    assert (o.gamma, o.gamma_margin_m, o.w_episode) == ("reachable", 20.0, "abreast")
    assert resolve(edit(lambda d: d.update(field={"guard": "towers"})), profile_dir).options.guard == "towers"
    # YAML 1.1 reads an unquoted `off` as false: it means the option "off"
    o = resolve(edit(lambda d: d.update(field={"guard": False, "avoidance": False})), profile_dir).options
    assert (o.guard, o.avoidance) == ("off", "off")


def test_encounter_options_with_bad_values_name_the_field(profile_dir):
    with pytest.raises(Exception, match="trigger"):
        resolve(edit(lambda d: d.update(field={"trigger": "ahead"})), profile_dir)
    with pytest.raises(Exception, match="gamma_margin_m"):
        resolve(edit(lambda d: d.update(field={"gamma": 1.0, "gamma_margin_m": 10})), profile_dir)
    with pytest.raises(Exception, match="w_episode(.|\n)*abreast"):
        resolve(edit(lambda d: d.update(field={"w_episode": "ahead"})), profile_dir)
    with pytest.raises(Exception, match="gamma(.|\n)*reachable"):
        resolve(edit(lambda d: d.update(field={"gamma": "reach"})), profile_dir)
    with pytest.raises(Exception, match="field.guard(.|\n)*towers"):
        resolve(edit(lambda d: d.update(field={"guard": True})), profile_dir)


def test_default_w0_is_nearest_point_on_the_lap_of_w_star(profile_dir):
    data = base_mission()
    w_true = 0.3
    data["vehicles"][0]["start"] = {"pos_m": [260 * math.sin(w_true), 260 * math.cos(w_true)], "course_deg": 0}
    data["coordination"] = {"graph": "ring", "offsets": [2 * np.pi + 0.1, 2.0, 4.0]}
    plan = resolve(data, profile_dir)
    assert plan.w0[0] == pytest.approx(w_true + 2 * np.pi, abs=1e-9)
    assert plan.w0[1] == pytest.approx(2.0944, abs=1e-3)   # (216.5, −125) is at w = 2π/3 on the cw circle


def test_graphs_and_offsets(profile_dir):
    plan = resolve(edit(lambda d: d.update(coordination={"graph": "complete", "offsets": "even"})), profile_dir)
    assert (plan.laplacian != complete_graph(3)).nnz == 0
    np.testing.assert_allclose(plan.w_star, [0, 2 * np.pi / 3, 4 * np.pi / 3])
    plan = resolve(edit(lambda d: d.update(coordination={"graph": {"edges": [[3, 1], [1, 2]]},
                                                         "offsets": [0, 1, 2]})), profile_dir)
    assert plan.edges == [(0, 1), (0, 2)]
    np.testing.assert_allclose(plan.laplacian.toarray(), [[2, -1, -1], [-1, 1, 0], [-1, 0, 1]])


def test_resolved_dict_is_yaml_and_reloads_to_the_same_plan(profile_dir):
    plan = resolve(base_mission(), profile_dir)
    data = yaml.safe_load(yaml.safe_dump(resolved_dict(plan)))
    assert data["resolved"]["vehicles"][0]["turn_radius_m"] == pytest.approx(RHO_TEST_M)
    data.pop("resolved")
    again = resolve(data, profile_dir)
    np.testing.assert_allclose(again.turn_radius_m, plan.turn_radius_m)
    assert again.options == plan.options


# ---------------------------------------------------------------- bad input: the message names the field and the fix
def test_roll_limit_out_of_range_message_format(profile_dir):
    data = edit(lambda d: d["vehicles"][2].update(roll_limit_deg=95))
    (msg,) = errors_of(data, profile_dir)
    assert msg.startswith("missions/x.yaml: vehicles[2].roll_limit_deg: must be >= 5 and < 90 (got 95). Fix: ")


@pytest.mark.parametrize("change, field", [
    (lambda d: d["vehicles"][0].update(sysid=300), "vehicles[0].sysid"),
    (lambda d: d["vehicles"][0].update(sysid=0), "vehicles[0].sysid"),
    (lambda d: d["vehicles"][2].update(sysid=1), "vehicles[2].sysid"),
    (lambda d: d["vehicles"][1].update(heading_deg=10), "vehicles[1].heading_deg"),
    (lambda d: d["path"].update(radius=5), "path.radius"),
    (lambda d: d["path"].update(type="hexagon"), "path.type"),
    (lambda d: d["path"].pop("radius_m"), "path.radius_m"),
    (lambda d: d.update(coordination={"graph": {"edges": [[1, 2], [2, 7]]}}), "coordination.graph.edges[1]"),
    (lambda d: d.update(coordination={"graph": {"edges": [[1, 2], [2, 2]]}}), "coordination.graph.edges[1]"),
    (lambda d: d.update(coordination={"graph": {"edges": [[1, 2]]}}), "coordination.graph"),
    (lambda d: d.update(coordination={"graph": "star"}), "coordination.graph"),
    (lambda d: d.update(coordination={"offsets": [0, 1]}), "coordination.offsets"),
    (lambda d: d.update(coordination={"offsets": "odd"}), "coordination.offsets"),
    (lambda d: d.update(field={"gamma": "sometimes"}), "field.gamma"),
    (lambda d: d.update(field={"length_scale_m": -2}), "field.length_scale_m"),
    (lambda d: d.update(field={"k_c": -1}), "field.k_c"),
    (lambda d: d.update(field={"law": "pid"}), "field.law"),
    (lambda d: d.update(wind={"speed_mps": 25}), "wind.speed_mps"),
    (lambda d: d.update(wind={"from_deg": 400}), "wind.from_deg"),
    (lambda d: d.pop("origin"), "origin"),
    (lambda d: d["vehicles"][0].update(type="concorde"), "vehicles[0].type"),
    (lambda d: d["vehicles"][0].update(airspeed_mps=40), "vehicles[0].airspeed_mps"),
    (lambda d: d["vehicles"][0].update(roll_limit_deg=60), "vehicles[0].roll_limit_deg"),
    (lambda d: d["vehicles"][0].update(speed_mps=3), "vehicles[0]"),
    (lambda d: d["vehicles"][1]["start"].update(pos_m=[1, 2, 3]), "vehicles[1].start.pos_m"),
    (lambda d: d["vehicles"][1]["start"].pop("course_deg"), "vehicles[1].start.course_deg"),
    (lambda d: d.update(obstacles=[{"center_m": [0, 0], "radius_m": 0}]), "obstacles[0].radius_m"),
    (lambda d: d.update(vehicles=[]), "vehicles"),
    (lambda d: d.update(control={"command": "roll"}), "control.command"),
    (lambda d: d.update(path={"type": "line", "start_m": [0, 0], "end_m": [100, 0]}), "coordination.offsets"),
    (lambda d: d.update(path={"type": "spline", "waypoints_m": [[0, 0], [90, 0], [90, 0], [0, 90]]}), "path"),
    (lambda d: d.update(origin={"lat_deg": 91, "lon_deg": 0}), "origin.lat_deg"),
    (lambda d: d.update(path={"type": "lissajous", "amplitude_m": [900, 900], "frequency": [1.5, 1]}),
     "path.frequency[0]"),
])
def test_bad_input_names_the_field(change, field, profile_dir):
    msgs = errors_of(edit(change), profile_dir)
    assert any(m.startswith(f"missions/x.yaml: {field}: ") for m in msgs), msgs
    assert all("Fix:" in m for m in msgs), msgs


def test_typo_suggests_the_right_key(profile_dir):
    (msg,) = errors_of(edit(lambda d: d["path"].update(radius=5)), profile_dir)
    assert "did you mean 'radius_m'" in msg


def test_bad_yaml_reports_the_line(tmp_path):
    f = tmp_path / "broken.yaml"
    f.write_text("name: x\npath: {type: circle, radius_m: 5\nvehicles: []\n")
    with pytest.raises(MissionError) as info:
        load_mission(f)
    assert "line" in str(info.value) and str(f) in str(info.value)


def test_validate_main_prints_errors_and_returns_1(tmp_path, capsys):
    f = tmp_path / "bad.yaml"
    data = base_mission()
    data["vehicles"][0]["roll_limit_deg"] = 95
    f.write_text(yaml.safe_dump(data))
    assert validate_main(f) == 1
    err = capsys.readouterr().err
    assert "vehicles[0].roll_limit_deg" in err and "invalid" in err


# ---------------------------------------------------------------- geometry checks
def test_path_tighter_than_aircraft_can_turn_is_rejected_naming_both(profile_dir):
    radius_m = 0.9 * RHO_TEST_M
    data = edit(lambda d: d.update(path={"type": "circle", "radius_m": radius_m}, obstacles=[],
                                   vehicles=[{"sysid": 7, "type": "testplane",
                                              "start": {"pos_m": [0, radius_m], "course_deg": 0}}]))
    (msg,) = errors_of(data, profile_dir)
    assert msg.startswith("missions/x.yaml: path: ")
    assert "vehicles[0] (sysid 7, testplane)" in msg
    assert f"{radius_m:.4g} m" in msg and f"{RHO_TEST_M:.4g} m" in msg


def test_path_within_ten_percent_of_turn_radius_warns(profile_dir):
    radius_m = 1.05 * RHO_TEST_M
    data = edit(lambda d: d.update(path={"type": "circle", "radius_m": radius_m}, obstacles=[],
                                   vehicles=[{"sysid": 7, "type": "testplane",
                                              "start": {"pos_m": [0, radius_m], "course_deg": 0}}]))
    plan = resolve(data, profile_dir)
    assert [w.where for w in plan.warnings] == ["path"]
    assert "sysid 7" in plan.warnings[0].message
    data["path"]["radius_m"] = 1.2 * RHO_TEST_M
    data["vehicles"][0]["start"]["pos_m"] = [0, 1.2 * RHO_TEST_M]
    assert resolve(data, profile_dir).warnings == []


def test_vehicle_path_override_is_checked_against_that_vehicle(profile_dir):
    tight = {"type": "ellipse", "semi_axis_x_m": 300, "semi_axis_y_m": 100}  # tightest radius b²/a = 33.3 m < ρ
    data = edit(lambda d: d["vehicles"][1].update(path=tight))
    (msg,) = errors_of(data, profile_dir)
    assert msg.startswith("missions/x.yaml: vehicles[1].path: ") and "sysid 2" in msg


def start_clearance(pos, course_deg, rho, center, r_q):
    """δ± by hand (R4) for one pose and one disc."""
    n = np.array([-math.sin(math.radians(course_deg)), math.cos(math.radians(course_deg))])
    out = []
    for sign in (1.0, -1.0):
        c = np.asarray(pos) + sign * rho * n
        out.append(abs(np.hypot(*(np.asarray(center) - c)) - rho) - r_q)
    return out


def test_assumption_3_start_whose_turning_circle_cuts_an_obstacle_is_an_error(profile_dir):
    # Flying east at (0, 250); an obstacle straight ahead on the right turning circle's side.
    r_q = 40 + 10   # k_s r + r_c
    gap = 5.0
    # Put the obstacle so the right limit circle (centre (0, 250 − ρ)) passes `gap` inside / outside its disc.
    c_right = np.array([0.0, 250.0 - RHO_TEST_M])
    for offset, expect_error in ((RHO_TEST_M + r_q - gap, True), (RHO_TEST_M + r_q + gap, False)):
        center = c_right + np.array([offset, 0.0])
        d_plus, d_minus = start_clearance([0, 250], 0.0, RHO_TEST_M, center, r_q)
        assert (min(d_plus, d_minus) <= 0) == expect_error
        data = edit(lambda d: d.update(obstacles=[{"center_m": center.tolist(), "radius_m": 40, "name": "mast"}]))  # noqa: B023
        if expect_error:
            msgs = errors_of(data, profile_dir)
            assert any(m.startswith("missions/x.yaml: vehicles[0].start: ") and "mast" in m
                       and "Assumption 3" in m and "right" in m for m in msgs), msgs
        else:
            assert not [w for w in resolve(data, profile_dir).warnings if w.where.startswith("vehicles[0]")]


def test_start_inside_an_obstacle_is_an_error(profile_dir):
    data = edit(lambda d: d.update(obstacles=[{"center_m": [10, 255], "radius_m": 30, "name": "hill"}]))
    msgs = errors_of(data, profile_dir)
    assert any("vehicles[0].start" in m and "inside" in m and "hill" in m for m in msgs), msgs


def test_assumption_2_close_obstacles_warn(profile_dir):
    # Gap between the two discs' edges: 15 m, less than 2 r_c = 20 m (k_s = 1): warning naming both.
    data = edit(lambda d: d.update(obstacles=[{"center_m": [600, 0], "radius_m": 40, "name": "a"},
                                              {"center_m": [695, 0], "radius_m": 40, "name": "b"}]))
    plan = resolve(data, profile_dir)
    (w,) = plan.warnings
    assert w.where == "obstacles[1]" and "a and b" in w.message and "Assumption 2" in w.message
    data["obstacles"][1]["center_m"] = [705, 0]   # gap 25 m > 20 m: fine
    assert resolve(data, profile_dir).warnings == []
    data["obstacles"][1]["center_m"] = [650, 0]   # overlapping discs: refused unless the tower guard flies them
    data["field"] = {"guard": "off"}
    (msg,) = errors_of(data, profile_dir)
    assert msg.startswith("missions/x.yaml: obstacles[1]: ") and "overlap" in msg and "field.guard: towers" in msg
    for guard in ({"guard": "towers"}, {}):       # an aircraft mission flies the tower guard by default
        data["field"] = guard
        (w,) = resolve(data, profile_dir).warnings
        assert "overlap" in w.message and "a and b" in w.message


def test_starts_inside_each_others_safety_discs_are_an_error(profile_dir):
    data = edit(lambda d: d["vehicles"][1]["start"].update(pos_m=[15, 250], course_deg=0))
    msgs = errors_of(data, profile_dir)
    assert any(m.startswith("missions/x.yaml: vehicles[1].start.pos_m: ") and "sysid 1" in m for m in msgs), msgs


# ---------------------------------------------------------------- aircraft profiles
def test_project_profiles_load_with_sane_limits():
    files = sorted(PROJECT_AIRCRAFT_DIR.glob("*.yaml"))
    assert any(f.stem == "aerosonde" for f in files)
    for f in files:
        p = load_profile_file(f)
        assert p.name == f.stem
        assert 0 < p.roll_limit_deg < 90 and p.min_airspeed_mps <= p.cruise_airspeed_mps <= p.max_airspeed_mps


@pytest.mark.parametrize("change, field", [
    ({"roll_limit_deg": 95}, "roll_limit_deg"),
    ({"min_airspeed_mps": 25}, "min_airspeed_mps"),
    ({"cruise_speed": 20}, "cruise_speed"),
    ({"safety_radius_m": -1}, "safety_radius_m"),
])
def test_bad_profile_names_the_field(tmp_path, change, field):
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump({**copy.deepcopy(PROFILE), **change}))
    with pytest.raises(MissionError) as info:
        load_profile_file(f)
    assert field in str(info.value) and "Fix:" in str(info.value)


def test_invalid_profile_is_reported_on_the_vehicle(profile_dir):
    (profile_dir / "testplane.yaml").write_text(yaml.safe_dump({**PROFILE, "roll_limit_deg": 120}))
    msgs = errors_of(base_mission(), profile_dir)
    assert msgs and all("vehicles[" in m and "roll_limit_deg" in m for m in msgs)


def test_line_path_w0_projects_beyond_the_segment(profile_dir):
    # Line from (0, 0) to (2π·100, 0): 100 m per unit w. A start at x = 1000 m, 30 m off the line, is at w = 10.
    data = edit(lambda d: d.update(
        path={"type": "line", "start_m": [0, 0], "end_m": [200 * math.pi, 0]}, obstacles=[],
        coordination={"graph": "line", "offsets": [10.0, 8.0, 6.0]},
        vehicles=[{"sysid": k + 1, "type": "testplane", "start": {"pos_m": [1000 - 200 * k, 30], "course_deg": 0}}
                  for k in range(3)]))
    plan = resolve(data, profile_dir)
    np.testing.assert_allclose(plan.w0, [10.0, 8.0, 6.0], atol=1e-9)
    assert plan.edges == [(0, 1), (1, 2)]


def lissajous_mission(offsets) -> dict:
    """Four paper robots on the Fig. 5 figure, starting at w*_i + π (clear of the obstacles)."""
    from dscvf_gcs.field.paths import Lissajous
    fig = Lissajous((0.6, 0.6), (3, 2), (0, 0), (1, 1))
    vehicles = []
    for k, w_star in enumerate(offsets):
        w0 = w_star + math.pi
        d1 = fig.df(w0)
        vehicles.append({"sysid": k + 1, "speed_mps": 0.1, "turn_rate_limit_rps": 3.0, "safety_radius_m": 0.02,
                         "w0": w0, "start": {"pos_m": fig.f(w0).tolist(),
                                             "course_deg": math.degrees(math.atan2(d1[1], d1[0]))}})
    return {"name": "fig5", "path": {"type": "lissajous", "amplitude_m": [0.6, 0.6], "frequency": [3, 2],
                                     "center_m": [1, 1]},
            "coordination": {"graph": "ring", "offsets": list(offsets)}, "vehicles": vehicles}


def test_planned_conflict_at_a_self_crossing_warns_naming_both(profile_dir):
    # Offsets π/4 + iπ/2: pairs (1, 3) and (2, 4) differ by π and meet at the crossing (1, 1) on every lap.
    plan = resolve(lissajous_mission([math.pi / 4 + k * math.pi / 2 for k in range(4)]), profile_dir)
    conflicts = [w for w in plan.warnings if w.where == "coordination.offsets"]
    assert len(conflicts) == 2
    assert "sysid 1" in conflicts[0].message and "sysid 3" in conflicts[0].message
    assert "sysid 2" in conflicts[1].message and "sysid 4" in conflicts[1].message
    # Five-slot spacing keeps every pair 0.3 m apart: no warning.
    plan = resolve(lissajous_mission([math.pi / 20 + k * 2 * math.pi / 5 for k in range(4)]), profile_dir)
    assert plan.warnings == []


def test_default_w0_picks_the_branch_matching_the_course_at_a_crossing(profile_dir):
    data = lissajous_mission([0.0, 2.0, 4.0, 5.0])
    for v in data["vehicles"]:
        v.pop("w0")
    # Vehicle 1 starts at the crossing (1, 1) = f(0) = f(π), along f′(0) = (1.8, 1.2): w0 must be 0, not π.
    data["vehicles"][0]["start"] = {"pos_m": [1.0, 1.0], "course_deg": math.degrees(math.atan2(1.2, 1.8))}
    data["coordination"]["offsets"] = [0.0, 2.0, 4.0, 5.0]
    plan = resolve(data, profile_dir)
    assert plan.w0[0] == pytest.approx(0.0, abs=1e-9)
    data["vehicles"][0]["start"]["course_deg"] = math.degrees(math.atan2(1.2, -1.8))   # along f′(π)
    data["coordination"]["offsets"] = [3.0, 2.0, 4.0, 5.0]
    assert resolve(data, profile_dir).w0[0] == pytest.approx(math.pi, abs=1e-9)


def test_curvature_error_names_only_the_vehicles_that_cannot_turn(profile_dir):
    # Roll limit 8°: ρ = 20² / (g tan 8°) = 290 m > 250 m for vehicle 2 only; the others turn at 40.8 m.
    data = edit(lambda d: d["vehicles"][1].update(roll_limit_deg=8.0))
    (msg,) = errors_of(data, profile_dir)
    rho_m = 20.0 ** 2 / (G_MPS2 * math.tan(math.radians(8.0)))
    assert msg.startswith("missions/x.yaml: path: ") and f"sysid 2, testplane) ({rho_m:.4g} m)" in msg
    assert "sysid 1" not in msg and "sysid 3" not in msg


# ---------------------------------------------------------------- an obstacle standing on the path
def blocks_of(plan):
    return path_blocks(plan.paths, plan.path_index, plan.speed_mps, plan.turn_limit_rps, plan.safety_radius_m,
                       plan.obstacle_center_m, plan.obstacle_radius_m, plan.options.k_s)


def test_a_tower_on_the_path_sets_a_floor_under_the_path_error(profile_dir):
    # The base mission's tower (r 40 m, r_c 10 m) stands on the clockwise 250 m circle at (0, -250).
    plan = resolve(base_mission(), profile_dir)
    (b,) = blocks_of(plan)
    assert b.obstacle == 0 and b.side == "either"
    assert b.point_m == pytest.approx([0.0, -250.0], abs=0.2)
    assert b.deviation_m == pytest.approx(50.0, abs=0.01)
    rho = float(plan.speed_mps[0] / plan.turn_limit_rps[0])
    assert b.turn_radius_m == pytest.approx(1.0 / (1.0 / rho + 1.0 / 200.0), rel=1e-3)  # κ/(1 − κD) = 1/200
    lap = 2.0 * math.pi * 250.0
    assert b.lap_m == pytest.approx(lap, rel=1e-6)
    # y(s) >= D - s²/(2ρ') both ways: beyond t over 2√(2ρ'(D − t)), and the p95 floor is its inverse at 5 %.
    assert b.off_path_length_m(10.0) == pytest.approx(2.0 * math.sqrt(2.0 * b.turn_radius_m * 40.0))
    floor = b.percentile_floor_m(95.0)
    assert b.off_path_length_m(floor) == pytest.approx(0.05 * b.lap_m, rel=1e-9)
    assert b.off_path_length_m(50.0) == 0.0
    # A tighter turn (a higher turn-rate limit) can only lower the floor.
    faster = path_blocks(plan.paths, plan.path_index, plan.speed_mps, 2.0 * plan.turn_limit_rps,
                         plan.safety_radius_m, plan.obstacle_center_m, plan.obstacle_radius_m, 1.0)[0]
    assert faster.percentile_floor_m(95.0) < floor


def test_a_tower_beside_the_path_is_passed_on_its_far_side(profile_dir):
    # Centre 20 m inside the clockwise circle (on the travel's right): the cheap pass is outside, 50 - 20 m off.
    data = edit(lambda d: d.update(obstacles=[{"center_m": [0, -230], "radius_m": 40}]))
    (b,) = blocks_of(resolve(data, profile_dir))
    assert b.side == "left" and b.deviation_m == pytest.approx(30.0, abs=0.05)
    data["obstacles"][0]["center_m"] = [0, -270]           # 20 m outside: pass inside, on the right
    (b,) = blocks_of(resolve(data, profile_dir))
    assert b.side == "right" and b.deviation_m == pytest.approx(30.0, abs=0.05)
    data["obstacles"][0]["center_m"] = [0, -305]           # 55 m out, beyond r_Q = 50 m: the path is free
    assert blocks_of(resolve(data, profile_dir)) == []


def test_validate_reports_the_floor_of_the_loiter_missions_tower(capsys):
    assert validate_main(MISSIONS_DIR / "loiter.yaml") == 0
    out = capsys.readouterr().out
    (line,) = [x for x in out.splitlines() if "stands on path 0" in x]
    plan = resolve_mission(load_mission(MISSIONS_DIR / "loiter.yaml"))
    (b,) = blocks_of(plan)
    assert f"{b.deviation_m:.3g} m off the path" in line and f"p95 below {b.percentile_floor_m(95):.3g} m" in line
    assert b.percentile_floor_m(95) > 10.0     # the acceptance's 10 m p95 cannot hold over whole laps


@pytest.mark.slow
def test_the_floor_is_below_what_the_field_flies_past_the_tower():
    """The bound is a lower bound: DSCVF's own kinematic passes of the loiter mission's tower (each aircraft once in
    80 s) stay farther off the circle than it, at every threshold."""
    from sim import kinematic
    plan = resolve_mission(load_mission(MISSIONS_DIR / "loiter.yaml"))
    (b,) = blocks_of(plan)
    res = kinematic.run(kinematic.scenario_from_mission(MISSIONS_DIR / "loiter.yaml", duration_s=80.0), record_hz=20)
    pos = res.pos_m
    off = np.abs(np.hypot(pos[..., 0], pos[..., 1]) - 250.0)
    step = np.hypot(*np.diff(pos, axis=0).transpose(2, 0, 1))             # (T-1, N) track length per sample
    assert off.max(axis=0).min() >= b.deviation_m                         # every aircraft passed the tower
    for threshold in (10.0, 25.0, 40.0):
        flown = np.sum(step * (off[1:] > threshold), axis=0)
        assert np.all(flown >= b.off_path_length_m(threshold)), (threshold, flown, b.off_path_length_m(threshold))
