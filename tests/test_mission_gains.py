"""Gains derived from the aircraft's physics and the path's geometry (mission/gains.py, DSCVF.md section 9) and the
predicted loops validate reports and refuses."""
from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from dscvf_gcs.field.paths import make_path
from dscvf_gcs.mission import MissionError, mission_from_dict, resolve_mission
from dscvf_gcs.mission import gains as G
from dscvf_gcs.mission.profiles import turn_radius_m

MISSIONS_DIR = Path(__file__).resolve().parents[1] / "missions"
AEROSONDE_GROUND_SPEED_MPS = 22.0 + 3.0      # cruise + the loiter mission's wind (R1)


def loiter() -> dict:
    return yaml.safe_load((MISSIONS_DIR / "loiter.yaml").read_text())


def circle_mission(radius_m: float, n: int = 4, field: dict | None = None, rate_hz: float = 10.0) -> dict:
    """n Aerosondes evenly on a clockwise circle, no tower, the loiter mission's wind; gains left out."""
    m = loiter()
    m["path"] = {"type": "circle", "radius_m": radius_m, "center_m": [0, 0], "clockwise": True}
    m["field"] = dict(field or {})
    m["obstacles"] = []
    m["control"]["rate_hz"] = rate_hz
    m["vehicles"] = [{"sysid": i + 1, "type": "aerosonde",
                      "start": {"pos_m": [radius_m * math.sin(2 * math.pi * i / n),
                                          radius_m * math.cos(2 * math.pi * i / n)],
                                "course_deg": -360.0 * i / n}} for i in range(n)]
    return m


def resolve(data: dict):
    return resolve_mission(mission_from_dict(data, str(MISSIONS_DIR / "x.yaml")))


def errors_of(data: dict) -> list[str]:
    with pytest.raises(MissionError) as info:
        resolve(data)
    return [p.text(info.value.source) for p in info.value.errors]


def test_the_heading_gain_keeps_its_phase_margin_against_the_lag():
    for lag_s in (0.3, 0.8, 1.5):
        k = G.heading_gain(lag_s)
        # the loop k·e^(−sτ)/s crosses over at ω = k with phase −90° − k·τ
        assert 90.0 - math.degrees(k * lag_s) == pytest.approx(G.HEADING_PHASE_MARGIN_DEG)


def test_the_physics_gives_back_the_gains_flight_tuned_on_the_loiter_mission():
    """missions/loiter.yaml's k_θ = 1, k1 = k2 = 2 and k_c = 10 were tuned in flight (decisions/mission-gains.md);
    the derivation from the Aerosonde's 0.8 s lag, its 25 m/s ground speed and the 250 m circle lands within a few
    per cent of them."""
    plan = resolve(circle_mission(250.0))
    assert plan.options.law == "feedforward"
    assert plan.options.k_theta == pytest.approx(1.0, rel=0.03)
    assert plan.options.k1 == plan.options.k2 == pytest.approx(2.0, rel=0.03)
    assert plan.options.k_c == pytest.approx(10.0, rel=0.01)
    assert plan.options.length_scale_m == pytest.approx(50.0)


@pytest.mark.parametrize("radius_m", [250.0, 1200.0, 5000.0])
def test_derived_gains_fly_the_same_in_metres_at_every_circle_size(radius_m):
    """k = |f′|/d and k_c = |f′|/(v·T_c): the convergence distance and the spacing time constant do not depend on
    the circle's size (the drift of large circles flown with a small circle's gains)."""
    plan = resolve(circle_mission(radius_m))
    d = plan.derivation
    v = AEROSONDE_GROUND_SPEED_MPS
    rho = turn_radius_m(40.0, v)
    assert d.convergence_m == pytest.approx(G.CONVERGENCE_BANDWIDTH_RATIO * v / G.heading_gain(G.HEADING_LAG_S))
    assert radius_m / plan.options.k1 == pytest.approx(d.convergence_m, rel=1e-3)
    assert radius_m / (v * plan.options.k_c) == pytest.approx(G.SPACING_TIME_S, rel=1e-3)
    p = d.prediction
    assert p.heading_margin_deg == pytest.approx(G.HEADING_PHASE_MARGIN_DEG)
    assert p.path_margin_deg > G.HEADING_MARGIN_WARN_DEG
    assert p.field_turn_share <= G.FIELD_TURN_SHARE + rho / radius_m + 1e-9
    assert p.w_rate_period <= G.W_RATE_PERIOD_MAX + 1e-9
    assert not plan.warnings


def test_a_complete_graph_slows_the_consensus_by_its_largest_eigenvalue():
    m = circle_mission(1200.0, n=16)
    ring = resolve(m)
    m["coordination"]["graph"] = "complete"
    complete = resolve(m)
    # λ_max is 4 for an even ring and N for the complete graph: the fastest spacing mode keeps T_c
    assert complete.options.k_c == pytest.approx(ring.options.k_c * 4.0 / 16.0, rel=1e-6)
    assert complete.derivation.prediction.w_rate_period <= G.W_RATE_PERIOD_MAX + 1e-9


def test_a_tight_path_widens_the_convergence_so_the_field_stays_within_the_turn_limit():
    """On the 1300 m Lissajous (tightest radius 117 m against ρ = 76 m) the field's own turns plus the path's stay
    within FIELD_TURN_SHARE of 1/ρ: d grows beyond the loop bound."""
    data = yaml.safe_load((MISSIONS_DIR / "lissajous.yaml").read_text())
    plan = resolve(data)
    d = plan.derivation
    loop_bound_m = G.CONVERGENCE_BANDWIDTH_RATIO * AEROSONDE_GROUND_SPEED_MPS / G.heading_gain(G.HEADING_LAG_S)
    assert d.convergence_m > loop_bound_m
    assert d.prediction.field_turn_share == pytest.approx(G.FIELD_TURN_SHARE, rel=1e-3)
    assert d.prediction.w_rate_period <= G.W_RATE_PERIOD_MAX + 1e-9


def test_an_unstable_heading_gain_is_refused_naming_the_lag_and_the_derived_value():
    """k_θ = 5 with a 0.8 s lag (the old Lissajous mission's gain: its bank command swung ±35° every ~1.5 s in SITL)
    has a negative phase margin."""
    m = circle_mission(250.0, field={"k_theta": 5.0})
    (line,) = errors_of(m)
    assert "field.k_theta" in line and "unstable" in line and "0.8 s" in line and "Fix:" in line
    assert f"{G.heading_gain(G.HEADING_LAG_S):.3g}" in line


def test_a_thin_heading_margin_is_a_warning():
    k = math.radians(90.0 - 20.0) / G.HEADING_LAG_S         # 20° of margin
    plan = resolve(circle_mission(250.0, field={"k_theta": k}))
    assert any(p.where == "field.k_theta" and p.level == "warning" for p in plan.warnings)


def test_gains_whose_w_update_runs_away_are_refused():
    """k1 = k2 = 40 on the 250 m loiter at 2 Hz: (v/ℓ)·k·|f̃′|·dt ≥ 2, the explicit w update diverges."""
    m = circle_mission(250.0, field={"k1": 40.0, "k2": 40.0, "length_scale_m": 50}, rate_hz=2.0)
    lines = errors_of(m)
    assert any("w update is unstable" in line and "2 Hz" in line for line in lines), lines


def test_a_stiff_path_gain_warns_that_the_field_asks_for_more_turn_than_the_aircraft_has():
    """d = 250/6.6 = 38 m: (2/(3√3)/38 + 1/250)·76 m = 1.07 of the turn limit; the paper law's path loop keeps
    ~38° of phase margin there, so this is a warning, not a refusal."""
    plan = resolve(circle_mission(250.0, field={"k1": 6.6, "law": "paper"}, rate_hz=50.0))
    assert any(p.where == "field.k1" and "saturate" in p.message for p in plan.warnings), plan.warnings
    assert plan.derivation.prediction.path_margin_deg > G.HEADING_MARGIN_WARN_DEG


def test_a_path_gain_faster_than_the_heading_loop_is_refused():
    """d = 12.5 m at 25 m/s closes the cross-track loop at 2 rad/s, twice the heading loop's crossover."""
    lines = errors_of(circle_mission(250.0, field={"k1": 20.0}, rate_hz=50.0))
    assert any("field.k1" in line and "weave" in line for line in lines), lines


def test_k1_alone_sets_both_path_gains_and_what_is_given_is_kept():
    plan = resolve(circle_mission(1200.0, field={"k1": 3.0, "law": "paper"}))
    assert plan.options.k1 == plan.options.k2 == 3.0
    assert plan.options.law == "paper"
    assert plan.options.k_theta == pytest.approx(G.heading_gain(G.HEADING_LAG_S))   # derived


def test_paper_robots_keep_the_papers_gains():
    data = yaml.safe_load((MISSIONS_DIR / "paper_circle.yaml").read_text())
    plan = resolve(data)
    assert plan.derivation is None
    assert (plan.options.k_theta, plan.options.k1, plan.options.law) == (100.0, 1.0, "paper")


def test_a_profiles_heading_lag_sets_the_heading_gain(tmp_path):
    profile = yaml.safe_load((MISSIONS_DIR.parent / "aircraft" / "aerosonde.yaml").read_text())
    profile.update(name="slowlag", heading_lag_s=1.6)
    (tmp_path / "slowlag.yaml").write_text(yaml.safe_dump(profile))
    m = circle_mission(250.0)
    for v in m["vehicles"]:
        v["type"] = "slowlag"
    plan = resolve_mission(mission_from_dict(m, str(tmp_path / "m.yaml")), extra_profile_dirs=[tmp_path])
    assert plan.options.k_theta == pytest.approx(G.heading_gain(1.6))


def test_the_path_loop_margin_falls_as_convergence_tightens():
    lag, v = 0.8, 25.0
    k = G.heading_gain(lag)
    margins = [G._path_margin_deg(k, lag, v, d, "paper") for d in (200.0, 60.0, 20.0, 8.0)]
    assert margins == sorted(margins, reverse=True)
    assert margins[-1] < 0 < margins[0]
    # the feed-forward of θ̇_d only adds phase
    assert G._path_margin_deg(k, lag, v, 20.0, "feedforward") > G._path_margin_deg(k, lag, v, 20.0, "paper")


def test_validate_prints_the_derivation():
    from dscvf_gcs.mission.report import plan_text
    text = plan_text(resolve(circle_mission(1200.0)))
    assert "gains: derived (none given):" in text and "convergence distance 127.3 m" in text
    assert "heading-loop phase margin 45 deg" in text


def test_path_stats_of_a_line_use_its_segment():
    line = make_path({"type": "line", "start_m": [0, 0], "end_m": [3000, 0]})
    st = G.path_stats([line])
    assert st.speed_min_m == pytest.approx(3000 / (2 * math.pi)) == pytest.approx(st.speed_max_m)
    assert st.curvature_max_1pm == 0.0


def test_the_mission_gains_do_not_leak_between_copies():
    m = circle_mission(250.0)
    before = copy.deepcopy(m)
    resolve(m)
    assert m == before


def test_starts_from_which_no_pair_of_full_turns_keeps_two_aircraft_apart_are_refused():
    """Abreast on one course, each turning away from the other: the circles' centres are d + ρ_i + ρ_j apart, so the
    pair is certifiable from d ≥ r_ci + r_cj + (v_i + v_j)·(dt + lag) = 20 + 50·(0.1 + 0.8) = 65 m."""
    from dscvf_gcs.mission import checks
    rho, v, rc = np.full(2, 76.0), np.full(2, 25.0), np.full(2, 10.0)
    labels = ["vehicles[0] (sysid 1, aerosonde)", "vehicles[1] (sysid 2, aerosonde)"]
    course = np.zeros(2)
    for d_m, refused in ((60.0, True), (70.0, False)):
        pos = np.array([[0.0, 0.0], [0.0, -d_m]])
        found = checks.check_start_turns(pos, course, rho, v, rc, labels, 0.1)
        assert bool(found) == refused, (d_m, found)
    (p,) = checks.check_start_turns(np.array([[0.0, 0.0], [0.0, -60.0]]), course, rho, v, rc, labels, 0.1)
    assert p.where == "vehicles[1].start" and "Fix:" in p.message
    assert "abreast on one course: at least 65 m" in p.message
    # head-on, 300 m apart: each turning right clears the other (the rules of the air)
    pos = np.array([[0.0, 0.0], [300.0, 0.0]])
    assert checks.check_start_turns(pos, np.array([0.0, np.pi]), rho, v, rc, labels, 0.1) == []


def test_a_mission_with_starts_in_a_row_is_refused_naming_the_vehicle():
    m = circle_mission(1200.0, n=3)
    for k, v in enumerate(m["vehicles"]):
        v["start"] = {"pos_m": [1500.0, 50.0 * k], "course_deg": 90.0}      # in a row 50 m apart, off the path
    lines = errors_of(m)
    assert any("vehicles[1].start" in line and "no pair of full turns" in line for line in lines), lines
