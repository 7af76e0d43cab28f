"""The tower guard (`guard: towers`, field/guard.py; beyond DSCVF.md, off by default): the turn command keeps a full
turn clear of every tower within reach. Unit tests of the certificate and the filter with exact arcs, then the two
failures it was built for, each flown with the guard off as well so the test shows the guard is what makes the
difference: an aircraft loitering just before the loiter mission's tower (kinematic replay with the GCS's roll-in
lag, sim.bench.loiterers) and S6's clustered towers (sim.bench's scenario, the paper's field).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from dscvf_gcs.field import FieldOptions
from dscvf_gcs.field.guard import arc_step, certificate, guard_turn
from dscvf_gcs.mission import load_plan

ROOT = Path(__file__).resolve().parents[1]


# ---- the certificate and the filter -----------------------------------------------------------------------------
def test_certificate_is_the_better_full_turns_clearance():
    # robot at the origin heading east, ρ = 1: left circle about (0, 1), right one about (0, −1)
    h = certificate(np.zeros((1, 2)), np.zeros(1), np.ones(1), np.array([0]), np.array([[3.0, 1.0]]),
                    np.array([1.0]), 1)
    # left: |‖(3, 0)‖ − 1| − 1 = 1; right: |‖(3, 2)‖ − 1| − 1 = 1.606 -> the better (right) turn's
    assert h[0] == pytest.approx(np.sqrt(13.0) - 2.0)
    assert np.isinf(certificate(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, int), np.zeros((0, 2)),
                                np.zeros(0), 2)).all()


def test_a_held_full_turn_keeps_the_certificate():
    pos, course = np.array([[0.0, 0.0]]), np.array([0.3])
    center, r_q = np.array([[2.5, 0.5]]), np.array([0.8])
    h0 = certificate(pos, course, np.ones(1), np.array([0]), center, r_q, 1)
    for u in (1.0, -1.0):              # the circle of the held turn does not move; h can only be the better one
        p, c = pos, course
        for _ in range(50):
            p, c = arc_step(p, c, 1.0, u, 0.1)
        h = certificate(p, c, np.ones(1), np.array([0]), center, r_q, 1)
        assert h[0] >= -1e-9 or h0[0] < 0


def _fly_straight_at(guarded: bool, dt_s: float = 0.05):
    """A robot whose field says 'straight on' (u = 0) at a disc dead ahead, exact arcs, ū = 1, v = 1 (ρ = 1)."""
    pos, course = np.array([[0.0, 0.0]]), np.zeros(1)
    center, r_q = np.array([[6.0, 0.0]]), np.array([1.5])
    dist, h_min = [], np.inf
    for _ in range(int(12.0 / dt_s)):
        u = np.zeros(1)
        if guarded:
            u, _ = guard_turn(u, pos, course, np.ones(1), np.ones(1), np.array([0]), center, r_q, dt_s)
        h_min = min(h_min, float(certificate(pos, course, np.ones(1), np.array([0]), center, r_q, 1)[0]))
        pos, course = arc_step(pos, course, 1.0, u, dt_s)
        dist.append(float(np.hypot(*(pos[0] - center[0]))))
    return min(dist), h_min, float(r_q[0])


def test_the_guard_turns_away_a_command_that_flies_into_a_disc():
    closest, h_min, r_q = _fly_straight_at(guarded=False)
    assert closest < r_q                                   # unguarded: straight through the disc
    closest, h_min, r_q = _fly_straight_at(guarded=True)
    # exact arcs: h(x⁺) ≥ (1 − α)·h ≥ 0 every step, and a robot on a limit circle clear of Q is outside Q
    assert h_min >= -1e-9
    assert closest >= r_q - 1e-9


def test_the_guard_leaves_a_safe_command_alone():
    u = np.array([0.4, -0.2])
    pos = np.array([[0.0, 0.0], [0.0, 50.0]])
    out, changed = guard_turn(u, pos, np.zeros(2), np.ones(2), np.ones(2), np.array([0]),
                              np.array([[40.0, 0.0]]), np.array([1.0]), 0.05)
    np.testing.assert_array_equal(out, u)                  # far from the disc (robot 0), no disc at all (robot 1)
    assert not changed.any()


def test_the_guard_option_is_checked_by_name():
    with pytest.raises(ValueError, match="guard"):
        FieldOptions(guard="all")
    assert FieldOptions().guard == "off"


# ---- an aircraft loitering just before the loiter mission's tower ------------------------------------------------
@pytest.mark.slow
def test_a_loiterer_before_the_tower_no_longer_turns_the_aircraft_into_it():
    """An aircraft the GCS does not command loiters clockwise on 80 m about the path point 190 m of path before the
    tower, from 300° round it; one commanded aircraft starts 400 m of path before it. With the guard off the two
    episodes add up (R10), the loiterer's field turns it right into the tower; with the mission's options (the guard
    on) it keeps out of the tower and outside 2 r_c of the loiterer."""
    from sim.bench.loiterers import encounter, loiter_track, path_point_before
    plan = load_plan(ROOT / "missions" / "loiter.yaml")
    assert plan.options.guard in ("towers", "towers+aircraft")
    centre = path_point_before(plan, plan.obstacles().center_m[0], 190.0)
    track = loiter_track(centre, 80.0, float(plan.speed_mps[0]), np.radians(300.0), clockwise=True)
    off = dataclasses.replace(plan.options, guard="off")
    _, tower_off, _ = encounter(plan, off, track, 0.0, 400.0, near_m=centre)
    assert tower_off < 0.0                                 # the measured failure: inside the tower's r_c
    closest, tower_on, _ = encounter(plan, plan.options, track, 0.0, 400.0, near_m=centre)
    assert tower_on >= 0.0
    assert closest >= 2 * float(plan.safety_radius_m[0])


def _lone_pass(plan, guard, static_radius_m):
    """The loiter mission's lone tower pass (roll-in model): (max distance off the circle m, tower clearance m)."""
    from sim.bench.loiterers import roll_in_flight, tower_clearance_m
    flight = roll_in_flight(plan, dataclasses.replace(plan.options, guard=guard), 400.0, plan.obstacles().center_m[0],
                            60.0, static_radius_m=static_radius_m)
    return float(np.max(np.abs(np.hypot(*flight["pos_m"].T) - 250.0))), tower_clearance_m(plan, flight)


def _lag_radius_m(plan):
    from dscvf_gcs.station.laws import TRACKING_LAG_S
    return float(plan.safety_radius_m[0] + plan.ground_speed_max_mps[0] * TRACKING_LAG_S)


@pytest.mark.slow
def test_the_guard_does_not_cost_the_lone_tower_pass():
    """At the same radius (r_c plus the GCS's lag margin) the guard starts the turn before the trigger, so the pass
    is no deeper into the tower and no farther off the circle than without it."""
    plan = load_plan(ROOT / "missions" / "loiter.yaml")
    off_circle_off, clearance_off = _lone_pass(plan, "off", _lag_radius_m(plan))
    off_circle_on, clearance_on = _lone_pass(plan, "towers", _lag_radius_m(plan))
    assert clearance_on >= clearance_off >= 0.0
    assert off_circle_on <= off_circle_off


@pytest.mark.slow
def test_with_the_guard_a_tower_needs_no_lag_margin():
    """The GCS judges towers against the true r_c when the guard is on (station/laws.py static_safety_radius_m): the
    barrier closes on Q no faster than e^(−ū·t), so the roll-in lag costs a share of the clearance left. Without the
    guard the same radius is not enough: the trigger fires with a full turn grazing Q, and the lag carries the
    aircraft into the tower. The margin's cost, the detour, shrinks by about the margin (v·TRACKING_LAG_S)."""
    plan = load_plan(ROOT / "missions" / "loiter.yaml")
    r_c = float(plan.safety_radius_m[0])
    _, clearance_unguarded = _lone_pass(plan, "off", r_c)
    assert clearance_unguarded < 0.0                       # the measured failure: the lag margin was needed
    off_circle, clearance = _lone_pass(plan, "towers", None)    # the GCS's radius with the guard: r_c
    assert clearance >= 0.0
    off_circle_margin, _ = _lone_pass(plan, "towers", _lag_radius_m(plan))
    assert off_circle <= off_circle_margin - 0.5 * (_lag_radius_m(plan) - r_c)


# ---- clustered towers: S6 (20 towers on a closed path), the paper's field -------------------------------------------
@pytest.mark.slow
def test_clustered_towers_are_entered_by_the_papers_field_and_not_with_the_guard():
    """S6-paper-n10: ten robots on a small circle with 20 towers, which stand close together and overlap (the
    paper's Assumption 2 broken). Each disc has its own episode and side, and the fields add up: the paper's field
    enters towers. The guard keeps every robot out of them."""
    from sim.bench import scenarios
    from sim.bench.suite import run_one
    built = scenarios.build(scenarios.ScenarioSpec("S6", "paper", {"n": 10}), seed=0)
    paper = run_one("dscvf", built)
    assert paper["obstacle_violations"] > 0 and paper["min_clearance_m"] < 0.0
    guarded = run_one("dscvf-guard", built)
    assert guarded["obstacle_violations"] == 0 and guarded["min_clearance_m"] >= 0.0
