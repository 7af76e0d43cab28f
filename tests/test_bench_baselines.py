"""Benchmark baselines (sim/bench/baselines): the shared controller interface, the turn-rate clip, and each one's own
safety mechanism on a small case it must handle."""
import dataclasses

import numpy as np
import pytest

from dscvf_gcs.field import (
    Commands,
    Coordination,
    FieldMemory,
    FieldOptions,
    Obstacles,
    RobotStates,
    Sensed,
    dscvf_step,
    even_offsets,
    limit_circle_clearance,
    ring_graph,
)
from dscvf_gcs.field.paths import Circle, Line
from sim import kinematic
from sim.bench.baselines.cbf_filter import barrier, cbf_filter_step
from sim.bench.baselines.composite_gvf import composite_gvf_step, smooth_weight
from sim.bench.baselines.gvf_only import gvf_only_step
from sim.bench.baselines.orca import orca_step

BASELINES = {"gvf_only": gvf_only_step, "composite": composite_gvf_step, "cbf": cbf_filter_step, "orca": orca_step}
COMMAND_FIELDS = ("course_cmd_rad", "turn_rate_cmd_rps", "wdot", "saturated", "avoiding", "gamma", "path_error_m",
                  "coordination_error", "degenerate")


def _random_fleet(n, seed):
    """A 5 m circle (paper scale), robots scattered around it with random courses and mixed turn limits, one
    obstacle on the path: large course errors make the paper law demand far more than ū."""
    rng = np.random.default_rng(seed)
    path = Circle(5.0)
    w0 = even_offsets(n, path.period_w)
    pos = path.f(w0) + rng.normal(0.0, 1.5, (n, 2))
    robots = RobotStates(pos_m=pos, course_rad=rng.uniform(-np.pi, np.pi, n), speed_mps=rng.uniform(0.5, 1.5, n),
                         turn_limit_rps=rng.uniform(0.5, 4.0, n), safety_radius_m=np.full(n, 0.1),
                         priority=np.arange(n), path_index=np.zeros(n, dtype=int))
    obstacles = Obstacles(np.array([[5.0, 0.0]]), np.array([0.9]))
    return [path], robots, FieldMemory.initial(w0), obstacles, Sensed.from_robots(robots), \
        Coordination(ring_graph(n), w0.copy()), FieldOptions()


@pytest.mark.parametrize("name", sorted(BASELINES))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_baseline_has_dscvf_steps_interface_and_respects_the_turn_limit(name, seed):
    paths, robots, memory, obstacles, sensed, coordination, options = _random_fleet(12, seed)
    step = BASELINES[name]
    dt_s = 0.02
    for _ in range(3):                                   # first call adopts the FieldMemory, later ones its own
        cmd, new_memory = step(paths, robots, memory, obstacles, sensed, coordination, options, dt_s)
        assert isinstance(cmd, Commands)
        for f in COMMAND_FIELDS:
            assert np.shape(getattr(cmd, f)) == (12,), f
        assert np.all(np.abs(cmd.turn_rate_cmd_rps) <= robots.turn_limit_rps * (1 + 1e-12))
        assert np.allclose(new_memory.w, memory.w + cmd.wdot * dt_s)
        # what it asked for before the clip is kept, and "saturated" flags exactly the clipped demands
        demand = new_memory.demand_rps
        assert demand.shape == (12,)
        assert np.array_equal(cmd.saturated, np.abs(demand) > robots.turn_limit_rps)
        memory = new_memory
    assert np.any(cmd.saturated)                         # the random courses really demand more than ū


def test_gvf_only_is_dscvf_with_no_discs():
    paths, robots, memory, obstacles, sensed, coordination, options = _random_fleet(8, 3)
    cmd, mem = gvf_only_step(paths, robots, memory, obstacles, sensed, coordination, options, 0.01)
    ref, ref_mem = dscvf_step(paths, robots, memory, Obstacles.none(), Sensed.none(), coordination,
                              dataclasses.replace(options, avoidance="off"), 0.01)
    assert np.allclose(cmd.course_cmd_rad, ref.course_cmd_rad)
    assert np.allclose(cmd.turn_rate_cmd_rps, ref.turn_rate_cmd_rps)
    assert np.allclose(mem.w, ref_mem.w)
    assert np.allclose(cmd.path_error_m, ref.path_error_m)


def _line_through_obstacle(speed=1.0, turn=2.0, r_c=0.1, obstacle_r=0.6, offset=0.0):
    """One aircraft on a line straight through a disc 6 m ahead (the cooperative GVF alone would hit it)."""
    line = Line([0.0, 0.0], [12.0, 0.0])
    robots = RobotStates(pos_m=np.array([[0.0, 0.0]]), course_rad=np.zeros(1), speed_mps=np.full(1, speed),
                         turn_limit_rps=np.full(1, turn), safety_radius_m=np.full(1, r_c), priority=np.arange(1),
                         path_index=np.zeros(1, int))
    obstacles = Obstacles(np.array([[6.0, offset]]), np.array([obstacle_r]))
    return kinematic.Scenario("line", [line], robots, obstacles, Coordination(ring_graph(1) * 0, np.zeros(1)),
                              FieldOptions(k_theta=10.0), np.zeros(1), 14.0, 0.0, 0.02)


def test_the_line_scenario_really_hits_without_avoidance():
    s = kinematic.summarize(kinematic.run(_line_through_obstacle(), controller=gvf_only_step))
    assert s["fleet"]["obstacle_violations"] >= 1


@pytest.mark.parametrize("offset", [0.0, 0.3, -0.3])
def test_cbf_filter_keeps_the_barrier_on_a_static_obstacle(offset):
    sc = _line_through_obstacle(offset=offset)
    s = kinematic.summarize(kinematic.run(sc, controller=cbf_filter_step))
    # the certificate h ≥ 0 at every step: no entry into Q; between steps the arc may dip by at most one step's
    # travel v·dt (the limit circle of the held turn is fixed, the other one moves by at most that)
    assert s["fleet"]["repulsive_disc_entries"] == 0 or s["fleet"]["min_repulsive_margin_m"] >= -1.0 * 0.02
    assert s["fleet"]["obstacle_violations"] == 0
    assert s["fleet"]["curvature_violations"] == 0


def test_cbf_barrier_is_the_limit_circle_clearance():
    rng = np.random.default_rng(5)
    pos, course, rho = rng.normal(0, 2, (6, 2)), rng.uniform(-3, 3, 6), rng.uniform(0.2, 1.0, 6)
    center, r_q = rng.normal(0, 2, (6, 2)), rng.uniform(0.1, 0.5, 6)
    robot = np.arange(6)
    dp, dm = limit_circle_clearance(pos, course, rho, center, r_q)
    assert np.allclose(barrier(pos, course, rho, robot, center, r_q, 6), np.maximum(dp, dm))


def test_cbf_holding_a_full_turn_keeps_a_clear_circle_clear():
    """The feasibility argument: with one clear limit circle, the full turn on it keeps h from falling."""
    pos, course, rho = np.array([[0.0, 0.0]]), np.zeros(1), np.array([0.5])
    center, r_q = np.array([[1.2, -0.9]]), np.array([0.3])          # ahead and to the right
    h0 = barrier(pos, course, rho, np.zeros(1, int), center, r_q, 1)[0]
    assert h0 >= 0
    p, th = pos.copy(), course.copy()
    for _ in range(200):
        p, th = kinematic.arc_step(p, th, np.array([1.0]), np.array([2.0]), 0.02)   # full left turn, ū = v/ρ
        assert barrier(p, th, rho, np.zeros(1, int), center, r_q, 1)[0] >= h0 - 1e-9


def test_composite_gvf_goes_around_a_static_obstacle():
    s = kinematic.summarize(kinematic.run(_line_through_obstacle(), controller=composite_gvf_step))
    assert s["fleet"]["obstacle_violations"] == 0
    assert s["fleet"]["min_obstacle_clearance_m"] > 0
    assert s["fleet"]["curvature_violations"] == 0


def test_composite_smooth_weight_is_one_inside_zero_outside_and_monotone():
    phi = np.linspace(-1.0, 5.0, 601)
    lam = smooth_weight(phi, 1.0, 3.0)
    assert np.all(lam[phi <= 1.0] == 1.0) and np.all(lam[phi >= 3.0] == 0.0)
    assert np.all(np.diff(lam) <= 1e-15)


def test_orca_without_neighbours_turns_toward_the_gvf_course_within_one_step():
    paths, robots, memory, obstacles, sensed, coordination, options = _random_fleet(1, 4)
    cmd, mem = orca_step(paths, robots, memory, Obstacles.none(), Sensed.none(), coordination, options, 0.05)
    ref, _ = gvf_only_step(paths, robots, memory, Obstacles.none(), Sensed.none(), coordination, options, 0.05)
    err = np.angle(np.exp(1j * (ref.course_cmd_rad - robots.course_rad)))
    expected = np.clip(err / 0.05, -robots.turn_limit_rps, robots.turn_limit_rps)
    assert np.allclose(cmd.turn_rate_cmd_rps, expected, atol=1e-6)
    assert not cmd.avoiding[0]


def test_orca_keeps_two_crossing_aircraft_apart():
    """Two aircraft on perpendicular lines timed to meet: the cooperative GVF alone collides, ORCA does not."""
    lines = [Line([-5.0, 0.0], [5.0, 0.0]), Line([0.0, -5.0], [0.0, 5.0])]
    robots = RobotStates(pos_m=np.array([[-5.0, 0.0], [0.0, -5.0]]), course_rad=np.array([0.0, np.pi / 2]),
                         speed_mps=np.ones(2), turn_limit_rps=np.full(2, 2.0), safety_radius_m=np.full(2, 0.2),
                         priority=np.arange(2), path_index=np.arange(2))
    sc = kinematic.Scenario("cross", lines, robots, Obstacles.none(), Coordination(ring_graph(2) * 0, np.zeros(2)),
                            FieldOptions(k_theta=10.0), np.zeros(2), 10.0, 0.0, 0.02)
    bad = kinematic.summarize(kinematic.run(sc, controller=gvf_only_step))
    good = kinematic.summarize(kinematic.run(sc, controller=orca_step))
    assert bad["fleet"]["separation_violations"] >= 1
    assert good["fleet"]["separation_violations"] == 0
    assert good["fleet"]["curvature_violations"] == 0
