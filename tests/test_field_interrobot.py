"""Inter-robot avoidance (DSCVF.md section 4): head-on pairs with the paper and symmetric rules, non-cooperative
discs, `off`, and the sensing range. Two unicycles on collinear opposing lines, v = 1, ρ = 1, r_c = 0.5.

Measured here (and reported): a sensed robot is a disc at its current position, so in an equal-speed head-on the
closing speed is 2v. With ρ = 2·r_c the paper rule (one robot yields) needs k_s ≈ 3 and the symmetric rule (both
turn) k_s ≈ 1.5 to keep the discs apart; k_s = 1 ends in contact for both. The tests use k_s = 3 and 2.
"""
from __future__ import annotations

import numpy as np
import pytest

from dscvf_gcs.field import (
    Coordination,
    FieldMemory,
    FieldOptions,
    Obstacles,
    RobotStates,
    Sensed,
    dscvf_step,
    edges_graph,
)
from sim.kinematic import arc_step  # the simulator's exact arc (tested against RK4 there)

R_C_M = 0.5
DT_S = 0.01
K_THETA = 20.0             # k_θ·dt = 0.2


class Line:
    """Tiny local test path: f(w) = p0 + w·d."""
    period_w = None

    def __init__(self, p0, d):
        self.p0, self.d = np.asarray(p0, float), np.asarray(d, float)

    def f(self, w):
        return self.p0 + np.asarray(w, float)[..., None] * self.d

    def df(self, w):
        return np.broadcast_to(self.d, np.shape(w) + (2,)).copy()




def head_on(options, offset_m=0.0, turn_limits=(1.0, 1.0), half_gap_m=15.0, duration_s=32.0):
    paths = [Line((-half_gap_m, 0.0), (1.0, 0.0)), Line((half_gap_m, offset_m), (-1.0, 0.0))]
    robots = RobotStates(np.array([[-half_gap_m, 0.0], [half_gap_m, offset_m]]), np.array([0.0, np.pi]),
                         np.ones(2), np.array(turn_limits, float), np.full(2, R_C_M), np.array([0, 1]),
                         np.array([0, 1]))
    mem = FieldMemory.initial(np.zeros(2))
    coordination = Coordination(edges_graph(2, []), np.zeros(2))
    log = {"sep": [], "pos": [], "avoiding": [], "started": 0}
    for _ in range(int(duration_s / DT_S)):
        cmd, mem = dscvf_step(paths, robots, mem, Obstacles.none(), Sensed.from_robots(robots), coordination,
                              options, DT_S)
        assert np.all(np.abs(cmd.turn_rate_cmd_rps) <= robots.turn_limit_rps)
        robots.pos_m, robots.course_rad = arc_step(robots.pos_m, robots.course_rad, robots.speed_mps,
                                                   cmd.turn_rate_cmd_rps, DT_S)
        log["sep"].append(np.hypot(*(robots.pos_m[0] - robots.pos_m[1])))
        log["pos"].append(robots.pos_m.copy())
        log["avoiding"].append(cmd.avoiding.copy())
        log["started"] += cmd.episodes_started
    log = {k: np.array(v) for k, v in log.items()}
    log["final_error"] = cmd.path_error_m
    return log


def sagitta_m(turn_limit_rps=1.0):
    return DT_S ** 2 / (8.0 / turn_limit_rps)


@pytest.mark.slow
@pytest.mark.parametrize("offset_m, turn_limits", [(0.0, (1.0, 1.0)), (0.5, (1.0, 0.5)), (0.25, (1.0, 2.0))])
def test_head_on_paper_rule_resolves_and_the_lowest_priority_never_yields(offset_m, turn_limits):
    log = head_on(FieldOptions(k_s=3.0, k_theta=K_THETA), offset_m, turn_limits)
    # each sample bounds the continuous separation up to two arc sagittas
    assert log["sep"].min() - 2 * sagitta_m(max(turn_limits)) > 2 * R_C_M
    assert not log["avoiding"][:, 0].any()                      # priority 0 never yields ...
    assert np.abs(log["pos"][:, 0, 1]).max() < 1e-9             # ... and flies its line untouched
    assert log["avoiding"][:, 1].any() and log["started"] >= 1
    assert log["pos"][-1, 0, 0] > 10.0 and log["pos"][-1, 1, 0] < -8.0    # both got past each other
    assert np.all(log["final_error"] < 0.2)                      # and are back on their lines


@pytest.mark.slow
@pytest.mark.parametrize("offset_m", [0.0, 0.5])
def test_head_on_symmetric_rule_passes_left_to_left(offset_m):
    log = head_on(FieldOptions(k_s=2.0, k_theta=K_THETA, avoidance="symmetric"), offset_m)
    assert log["sep"].min() - 2 * sagitta_m() > 2 * R_C_M
    assert log["avoiding"][:, 0].any() and log["avoiding"][:, 1].any()     # both yield
    closest = np.argmin(log["sep"])
    a, b = log["pos"][closest]
    assert a[1] < b[1]          # A (heading east) turned right, B (heading west) on A's left: left-to-left
    assert log["pos"][-1, 0, 0] > 10.0 and log["pos"][-1, 1, 0] < -10.0
    assert np.all(log["final_error"] < 0.2)


def test_off_ignores_other_robots():
    log = head_on(FieldOptions(k_s=3.0, k_theta=K_THETA, avoidance="off"), duration_s=20.0)
    assert log["started"] == 0 and not log["avoiding"].any()
    assert log["sep"].min() < 0.05                               # they fly straight through each other


@pytest.mark.slow
def test_non_cooperative_disc_is_avoided_even_by_the_lowest_priority():
    """A disc (an aircraft a pilot took back) hovering on robot 0's line: robot 0, priority 0, goes round it."""
    paths = [Line((-8.0, 0.0), (1.0, 0.0))]
    robots = RobotStates(np.array([[-8.0, 0.0]]), np.zeros(1), np.ones(1), np.ones(1), np.full(1, R_C_M),
                         np.array([0]), np.array([0]))
    intruder = Sensed(np.array([[0.0, 0.0], [-8.0, 0.0]]), np.array([R_C_M, R_C_M]), np.array([7, 0]),
                      np.array([False, True]))                       # the intruder, and robot 0 itself
    coordination = Coordination(edges_graph(1, []), np.zeros(1))
    mem = FieldMemory.initial(np.zeros(1))
    dist, avoiding, started = [], [], 0
    for _ in range(int(20.0 / DT_S)):
        intruder.pos_m[1] = robots.pos_m[0]
        cmd, mem = dscvf_step(paths, robots, mem, Obstacles.none(), intruder, coordination,
                              FieldOptions(k_theta=K_THETA), DT_S)
        robots.pos_m, robots.course_rad = arc_step(robots.pos_m, robots.course_rad, robots.speed_mps,
                                                   cmd.turn_rate_cmd_rps, DT_S)
        dist.append(np.hypot(*robots.pos_m[0]))
        avoiding.append(cmd.avoiding[0])
        started += cmd.episodes_started
    assert any(avoiding) and started == 1
    assert min(dist) - sagitta_m() > 2 * R_C_M                   # r_Q = k_s·(r_ci + r_cj) = 1
    assert robots.pos_m[0, 0] > 5.0 and cmd.path_error_m[0] < 0.5   # past it and back near its line
    # the same disc as a cooperative robot with a higher priority: the paper rule says priority 0 does not yield
    assert not _avoids_once(cooperative=True).any() and _avoids_once(cooperative=False).all()


def _avoids_once(cooperative: bool):
    """One step of robot 0 (priority 0) 1.6 m short of a disc with priority 7 (δ± < 0: the trigger holds)."""
    robots = RobotStates(np.array([[-1.6, 0.0]]), np.zeros(1), np.ones(1), np.ones(1), np.full(1, R_C_M),
                         np.array([0]), np.array([0]))
    sensed = Sensed(np.array([[0.0, 0.0]]), np.array([R_C_M]), np.array([7]), np.array([cooperative]))
    cmd, _ = dscvf_step([Line((-8.0, 0.0), (1.0, 0.0))], robots, FieldMemory.initial(np.array([6.0])),
                        Obstacles.none(), sensed, Coordination(edges_graph(1, []), np.zeros(1)),
                        FieldOptions(k_theta=K_THETA), DT_S)
    return cmd.avoiding


def test_sensing_range_limits_who_is_avoided():
    """Robot 1 sits 3 m ahead of robot 0's twin, inside the trigger reach; it is avoided only when sensed."""
    paths = [Line((0.0, 0.0), (1.0, 0.0))]
    robots = RobotStates(np.array([[2.5, 0.0], [0.0, 0.0]]), np.zeros(2), np.ones(2), np.ones(2), np.full(2, R_C_M),
                         np.array([0, 1]), np.array([0, 0]))
    coordination = Coordination(edges_graph(2, []), np.zeros(2))
    args = (paths, robots, FieldMemory.initial(np.array([2.5, 0.0])), Obstacles.none(), Sensed.from_robots(robots),
            coordination)
    near, _ = dscvf_step(*args, FieldOptions(k_s=3.0, sensing_range_m=3.0), DT_S)
    blind, _ = dscvf_step(*args, FieldOptions(k_s=3.0, sensing_range_m=2.0), DT_S)
    assert list(near.avoiding) == [False, True]        # paper rule: only priority 1 yields
    assert not blind.avoiding.any()


@pytest.mark.slow
def test_a_static_safety_radius_changes_the_towers_discs_only():
    """RobotStates.static_safety_radius_m is r_c against static obstacles (R3: r_Q = k_s·r_j + r_c); the discs of
    sensed robots keep safety_radius_m (r_Q = k_s·(r_c,i + r_c,j)). None is safety_radius_m, bit for bit."""
    from dscvf_gcs.field.avoidance import candidate_pairs
    from dscvf_gcs.field.episodes import EpisodeTable
    options = FieldOptions(k_s=1.5)
    obstacles = Obstacles(np.array([[2.5, 0.0]]), np.array([0.5]))
    sensed = Sensed(np.array([[0.0, 2.5]]), np.array([0.2]), np.array([7]), np.array([False]), np.zeros((1, 2)))
    one = np.ones(1)
    pairs = candidate_pairs(np.zeros((1, 2)), one, one * 0.4, one * 0.01, np.array([0]), obstacles, sensed,
                            EpisodeTable(), options, None, one * 0.1)
    by_kind = dict(zip(pairs.kind.tolist(), pairs.repulsive_n.tolist()))
    assert by_kind[0] == pytest.approx(1.5 * 0.5 + 0.1)            # the tower: the static r_c
    assert by_kind[1] == pytest.approx(1.5 * (0.4 + 0.2))          # the sensed disc: safety_radius_m
    # through dscvf_step: a smaller static r_c lets the robot pass nearer the tower; None equals safety_radius_m
    path = [Line((-6.0, 0.0), (1.0, 0.0))]
    def fly(static):
        robots = RobotStates(np.array([[-6.0, 0.0]]), np.zeros(1), one, one, one * 0.5, np.array([0]),
                             np.array([0]), static)
        mem, closest = FieldMemory.initial(np.zeros(1)), np.inf
        for _ in range(int(14.0 / DT_S)):
            cmd, mem = dscvf_step(path, robots, mem, Obstacles(np.array([[0.0, 0.0]]), np.array([1.0])),
                                  Sensed.none(), Coordination(edges_graph(1, []), np.zeros(1)),
                                  FieldOptions(k_theta=K_THETA, guard="towers"), DT_S)
            robots.pos_m, robots.course_rad = arc_step(robots.pos_m, robots.course_rad, robots.speed_mps,
                                                       cmd.turn_rate_cmd_rps, DT_S)
            closest = min(closest, float(np.hypot(*robots.pos_m[0])))
        return closest, robots.pos_m.copy()
    closest_same, end_same = fly(None)
    closest_given, end_given = fly(one * 0.5)
    assert closest_given == closest_same and np.array_equal(end_given, end_same)
    closest_small, _ = fly(one * 0.1)
    assert 1.0 + 0.1 <= closest_small < closest_same                # outside its own r_Q, nearer than with 0.5
    assert closest_same >= 1.0 + 0.5
