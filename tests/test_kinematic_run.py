"""A shortened paper_circle run (DSCVF.md section 6, Fig. 4) with the real field, through the kinematic simulator."""
from pathlib import Path

import numpy as np
import pytest

from sim import kinematic

pytestmark = pytest.mark.slow      # its two module-scoped runs take tens of seconds

MISSION = Path(__file__).resolve().parent.parent / "missions" / "paper_circle.yaml"
# 40 s: every robot passes the obstacle once (at t ≈ 13-23 s) and then has > 15 s without avoidance.
DURATION_S = 40.0


@pytest.fixture(scope="module")
def adaptive():
    sc = kinematic.scenario_from_mission(MISSION, duration_s=DURATION_S)
    result = kinematic.run(sc)
    return sc, result, kinematic.summarize(result)


@pytest.fixture(scope="module")
def gamma2():
    sc = kinematic.scenario_from_mission(MISSION, duration_s=DURATION_S, gamma="2")
    result = kinematic.run(sc)
    return sc, result, kinematic.summarize(result)


def test_mission_step_obeys_the_paper_rule(adaptive):
    sc, _, _ = adaptive
    assert sc.dt_s * sc.options.k_theta <= 0.2 + 1e-12      # DSCVF.md section 6
    assert sc.options.gamma == "adaptive"


def test_adaptive_gamma_keeps_robots_out_of_the_repulsive_disc(adaptive):
    sc, _, s = adaptive
    fleet = s["fleet"]
    assert fleet["episodes"] >= 4                          # every robot really avoided the obstacle
    assert all(a["avoidance_active_frac"] > 0 for a in s["aircraft"])
    # The trigger (both limit circles touch Q, R5) is evaluated once per step, so in discrete time it can fire up
    # to one step late: the continuous-time bound (margin ≥ 0) holds up to one step of travel v·dt.
    one_step_m = float(np.max(sc.robots.speed_mps)) * sc.dt_s
    assert fleet["min_repulsive_margin_m"] >= -one_step_m
    assert fleet["min_obstacle_clearance_m"] >= -one_step_m
    assert fleet["separation_violations"] == 0


def test_turn_rate_never_exceeds_the_limit(adaptive):
    sc, result, s = adaptive
    assert s["fleet"]["curvature_violations"] == 0
    assert s["fleet"]["saturation_frac"] > 0                 # the limit was actually reached
    for a in s["aircraft"]:
        assert a["max_turn_rate_cmd_dps"] <= a["turn_rate_limit_dps"] * (1 + 1e-12)
    u_max = np.asarray(sc.robots.turn_limit_rps)
    assert np.all(np.abs(result.turn_rate_cmd_rps) <= u_max * (1 + 1e-12))


def test_coordination_error_recovers_after_the_pass(adaptive):
    sc, result, s = adaptive
    i, j = np.triu_indices(len(sc.w0), 1)
    err = np.abs(kinematic.metrics.pair_errors(result.w, sc.coordination.w_star, i, j)).max(axis=1)
    assert err[0] == pytest.approx(0.0, abs=1e-9)             # the starts are on the offsets
    peak = err.max()
    assert peak > 0.05                                        # the pass disturbs the formation...
    quiet = s["fleet"]["coordination_error_quiet_all_pairs"]["max"]
    assert quiet is not None
    assert err[-1] < 0.5 * peak                               # ...and consensus pulls it back
    assert s["fleet"]["coordination_error_final_all_pairs_max"] == pytest.approx(err[-1])


def test_true_path_distance_never_exceeds_the_virtual_point_distance(adaptive):
    _, _, s = adaptive
    for a in s["aircraft"]:
        assert a["true_path_error_m"]["max"] <= a["path_error_m"]["max"] + 1e-9
        assert a["true_path_error_m"]["rms"] <= a["path_error_m"]["rms"] + 1e-9


def test_continuous_minimum_is_below_the_sampled_minimum(adaptive):
    sc, result, s = adaptive
    center = np.asarray(sc.obstacles.center_m)[0]
    r_q = sc.options.k_s * float(np.asarray(sc.obstacles.radius_m)[0]) + np.asarray(sc.robots.safety_radius_m)
    sampled = (np.linalg.norm(result.pos_m - center, axis=2) - r_q).min()
    assert s["fleet"]["min_repulsive_margin_m"] <= sampled + 1e-12


def test_detour_adaptive_versus_gamma_two(adaptive, gamma2):
    _, _, s_a = adaptive
    _, _, s_2 = gamma2
    # γ ≡ 2 keeps the robots on a wider boundary than the adaptive level set
    assert s_2["fleet"]["episodes"] >= 4
    assert s_a["fleet"]["detour_ratio"] < s_2["fleet"]["detour_ratio"]


def test_plotted_reactive_boundaries_are_the_latched_levels(adaptive):
    from sim.kinematic import plots
    sc, result, _ = adaptive
    found = plots.latched_boundaries(result)
    assert {i for i, _, _ in found} == set(range(len(sc.w0)))     # every robot's episode is drawn
    for i, j, gamma in found:
        assert j == 0
        assert gamma > 0                                          # adaptive: the robot was outside Q at the trigger
        assert np.any(np.isclose(result.gamma[:, i], gamma))


@pytest.mark.slow
@pytest.mark.parametrize("family, params", [("S1", {"offset_rho": 0.0, "mixed_rho": False}),
                                            ("S2", {"angle_deg": 90})])
def test_the_relative_trigger_sees_the_others_motion_in_the_kinematic_model(family, params):
    """The simulator gives the field each other aircraft's ground velocity and course rate, as the GCS does: with
    `trigger: relative` a head-on meeting and a 90° crossing at UAV scale keep 2 r_c (without them the trigger saw
    standing discs: clearance -14.0 m and -17.8 m, the rig kept both)."""
    import dataclasses

    from sim.bench import scenarios

    built = scenarios.build(scenarios.ScenarioSpec(family, "uav", params, 1, False), 0)
    sc = built.scenario
    sc.options = dataclasses.replace(sc.options, trigger="relative")
    summary = kinematic.summarize(kinematic.run(sc))
    assert summary["fleet"]["separation_violations"] == 0, summary["fleet"]
