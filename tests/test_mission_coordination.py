"""Independent fleets (coordination.graph: none) and arc-length offsets ({spacing_m: s}): validate, resolve, fly."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from dscvf_gcs.mission import MissionError, mission_from_dict, resolve_mission, validate_main
from dscvf_gcs.station.laws import spacing_ground_speed_mps

RADIUS_M = 250.0


def circle_mission(coordination: dict) -> dict:
    """Three test planes on a 250 m clockwise circle, starting at w = 0, π/2, π (f(w) = R(sin w, cos w))."""
    return {"name": "t", "origin": {"lat_deg": -35.36, "lon_deg": 149.16, "alt_amsl_m": 584},
            "path": {"type": "circle", "radius_m": RADIUS_M, "center_m": [0, 0], "clockwise": True},
            "coordination": coordination,
            "vehicles": [{"sysid": 1, "type": "testplane", "start": {"pos_m": [0, 250], "course_deg": 0}},
                         {"sysid": 2, "type": "testplane", "start": {"pos_m": [250, 0], "course_deg": -90}},
                         {"sysid": 3, "type": "testplane", "start": {"pos_m": [0, -250], "course_deg": 180}}]}


def line_mission(offsets, spacing_m: float = 150.0) -> dict:
    """Three test planes in file along a 2 km line flown east, spacing_m apart."""
    return {"name": "l", "origin": {"lat_deg": -35.36, "lon_deg": 149.16, "alt_amsl_m": 584},
            "path": {"type": "line", "start_m": [0, 0], "end_m": [2000, 0]},
            "coordination": {"graph": "line", "offsets": offsets},
            "vehicles": [{"sysid": k + 1, "type": "testplane", "start": {"pos_m": [k * spacing_m, 0], "course_deg": 0}}
                         for k in range(3)]}


def resolve(data: dict, profile_dir):
    return resolve_mission(mission_from_dict(data, "missions/x.yaml"), [profile_dir])


def errors_of(data: dict, profile_dir) -> list:
    with pytest.raises(MissionError) as info:
        resolve(data, profile_dir)
    return info.value.errors


# ---------------------------------------------------------------- graph: none
def test_graph_none_is_an_empty_laplacian_without_a_connectivity_error(profile_dir):
    plan = resolve(circle_mission({"graph": "none"}), profile_dir)
    assert plan.edges == []
    assert plan.laplacian.shape == (3, 3) and plan.laplacian.nnz == 0
    assert not [p for p in plan.warnings if p.where.startswith("coordination")]


def test_an_empty_edge_list_is_refused_naming_graph_none_as_the_fix():
    with pytest.raises(MissionError) as info:
        mission_from_dict(circle_mission({"graph": {"edges": []}}), "missions/x.yaml")
    (err,) = info.value.errors
    assert err.where == "coordination.graph.edges" and "graph: none" in err.message


def test_a_disconnected_edge_list_is_still_refused(profile_dir):
    (err,) = errors_of(circle_mission({"graph": {"edges": [[1, 2]]}}), profile_dir)
    assert err.where == "coordination.graph" and "disconnected" in err.message


def test_validate_prints_the_independent_fleet(tmp_path, profile_dir, capsys):
    file = tmp_path / "missions" / "ind.yaml"      # aircraft/ beside the mission's folder holds testplane.yaml
    file.parent.mkdir()
    file.write_text(yaml.safe_dump(circle_mission({"graph": "none"})))
    assert validate_main(str(file)) == 0
    out = capsys.readouterr().out
    assert "coordination: none (independent vehicles" in out and "OK" in out


def test_the_speed_law_has_no_spacing_term_at_degree_zero():
    planned = np.array([22.0, 27.0])
    target = spacing_ground_speed_mps(planned, consensus=np.zeros(2), degree=np.zeros(2), metres_per_w=np.ones(2))
    assert np.array_equal(target, planned)


def test_an_independent_fleet_flies_and_reports_null_edge_figures(profile_dir, tmp_path):
    from sim.kinematic import run, scenario_from_plan, write_outputs
    plan = resolve(circle_mission({"graph": "none"}), profile_dir)
    result = run(scenario_from_plan(plan, dt_s=0.02, duration_s=40.0))
    result.scenario.settle_s = 20.0
    summary = write_outputs(result, tmp_path / "run", plots=True)
    fleet = summary["fleet"]
    assert fleet["coordination_error_edges"] == {"rms": None, "max": None, "rms_m": None, "max_m": None}
    assert all(a["coordination_error"]["max"] is None for a in summary["aircraft"])
    # Each flies its own field from its start on the circle: no consensus moves any w away from its own progress,
    # so the pairs keep their start spacing (π/2 apart in w: 393 m of arc) and nobody leaves the path.
    assert fleet["separation_violations"] == 0 and fleet["min_separation_m"] > 300.0
    assert fleet["true_path_error_m"]["max"] < 1.0
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["fleet"]["coordination_error_edges"]["max"] \
        is None
    assert (tmp_path / "run" / "plots" / "coordination.png").exists()


# ---------------------------------------------------------------- offsets: {spacing_m}
def test_spacing_on_a_line_is_arc_length_converted_with_the_paths_own_rate(profile_dir):
    plan = resolve(line_mission({"spacing_m": 150}), profile_dir)
    points = plan.paths[0].f(plan.w_star)
    assert np.allclose(np.hypot(*np.diff(points, axis=0).T), 150.0, atol=1e-6)
    assert np.allclose(plan.w_star, np.arange(3) * 150.0 / (2000.0 / (2 * math.pi)))
    assert np.allclose(plan.w0, plan.w_star, atol=1e-3)        # the starts stand on their slots


def test_spacing_on_a_closed_path_is_arc_length_along_it(profile_dir):
    plan = resolve(circle_mission({"graph": "ring", "offsets": {"spacing_m": 300}}), profile_dir)
    assert np.allclose(plan.w_star, np.arange(3) * 300.0 / RADIUS_M, atol=1e-6)   # |f′| = R on a circle


def test_spacing_longer_than_a_lap_is_refused_naming_the_lap_length(profile_dir):
    (err,) = errors_of(circle_mission({"graph": "ring", "offsets": {"spacing_m": 600}}), profile_dir)
    lap_m = 2 * math.pi * RADIUS_M
    assert err.where == "coordination.offsets.spacing_m"
    assert f"{lap_m:.5g} m" in err.message and "Fix:" in err.message


@pytest.mark.parametrize("spacing", [0, -5, "far"])
def test_a_bad_spacing_names_the_field(spacing):
    with pytest.raises(MissionError) as info:
        mission_from_dict(line_mission({"spacing_m": spacing}), "missions/x.yaml")
    assert [e.where for e in info.value.errors] == ["coordination.offsets.spacing_m"]


def test_even_offsets_on_a_line_name_spacing_as_the_fix(profile_dir):
    (err,) = errors_of(line_mission("even"), profile_dir)
    assert err.where == "coordination.offsets" and "spacing_m" in err.message


def test_a_spaced_line_fleet_flies_in_file_keeping_its_spacing(profile_dir):
    from sim.kinematic import run, scenario_from_plan, summarize
    plan = resolve(line_mission({"spacing_m": 150}), profile_dir)
    result = run(scenario_from_plan(plan, dt_s=0.02, duration_s=40.0))
    result.scenario.settle_s = 10.0
    fleet = summarize(result)["fleet"]
    # Started on their slots with the path's course: they stay on the line, 150 m apart less 2 r_c = 130 m.
    assert fleet["separation_violations"] == 0
    assert fleet["min_separation_m"] == pytest.approx(130.0, abs=2.0)
    assert fleet["true_path_error_m"]["max"] < 1.0
    assert fleet["coordination_error_edges"]["max_m"] < 1.0
