"""Avoidance episodes past a static obstacle: γ and side latching, hysteresis, one episode per pass, no entry into Q
(DSCVF.md R5-R10), on the paper's Fig. 4 geometry: circle of radius 5, obstacle (x−5)² + y² = 1 (r_Q = 1), v = 1."""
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
    ring_graph,
)
from dscvf_gcs.field.paths import Circle
from sim.kinematic import arc_step  # the simulator's exact arc (tested against RK4 there)

R_C_M = 0.05
OBSTACLE = Obstacles(np.array([[5.0, 0.0]]), np.array([1.0 - R_C_M]))      # r_Q = k_s·r_j + r_c = 1 (R3)
PATH = Circle(5.0)
W_OBSTACLE = np.pi / 2 + 2 * np.pi                                          # f(w) = (5, 0)




DT_S = 0.004             # k_θ·dt = 0.2 with k_θ = 50 (DSCVF.md section 6 keeps k_θ·dt ≤ 0.2)
K_THETA = 50.0


def one_pass(options, turn_limit_rps=1.0, dt=DT_S, duration_s=14.0, lead_w=1.0, obstacles=OBSTACLE):
    """One robot on the circle, starting lead_w before the obstacle; records every step."""
    w0 = np.array([W_OBSTACLE - lead_w])
    d1 = PATH.df(w0)
    robots = RobotStates(PATH.f(w0), np.arctan2(d1[:, 1], d1[:, 0]), np.ones(1), np.array([turn_limit_rps]),
                         np.array([R_C_M]), np.array([0]), np.array([0]))
    mem = FieldMemory.initial(w0)
    coordination = Coordination(ring_graph(1), np.zeros(1))
    log = {k: [] for k in ("dist", "avoiding", "gamma", "side", "started", "u", "path_error", "w")}
    for _ in range(int(duration_s / dt)):
        cmd, mem = dscvf_step([PATH], robots, mem, obstacles, Sensed.none(), coordination, options, dt)
        assert abs(cmd.turn_rate_cmd_rps[0]) <= turn_limit_rps
        robots.pos_m, robots.course_rad = arc_step(robots.pos_m, robots.course_rad, robots.speed_mps,
                                                   cmd.turn_rate_cmd_rps, dt)
        log["dist"].append(np.hypot(robots.pos_m[0, 0] - 5.0, robots.pos_m[0, 1]))
        log["avoiding"].append(cmd.avoiding[0])
        log["gamma"].append(cmd.gamma[0])
        log["side"].append(mem.episodes.side[0] if len(mem.episodes) else 0.0)
        log["started"].append(cmd.episodes_started)
        log["u"].append(cmd.turn_rate_cmd_rps[0])
        log["path_error"].append(cmd.path_error_m[0])
        log["w"].append(mem.w[0])
    return {k: np.array(v) for k, v in log.items()}


def edges(flags):
    f = np.asarray(flags, dtype=int)
    return int(np.sum(np.diff(f) == 1)), int(np.sum(np.diff(f) == -1))


def sagitta_m(dt, turn_limit_rps, speed_mps=1.0):
    """Largest dip of an arc between two samples below its endpoints' distance: (v·dt)²/(8ρ)."""
    return (speed_mps * dt) ** 2 / (8 * speed_mps / turn_limit_rps)


@pytest.fixture(scope="module")
def adaptive_passes():
    return {u_bar: one_pass(FieldOptions(k_theta=K_THETA), turn_limit_rps=u_bar) for u_bar in (1.0, 4.0)}


@pytest.mark.slow
@pytest.mark.parametrize("u_bar", [1.0, 4.0])
def test_one_episode_per_pass_without_chattering(adaptive_passes, u_bar):
    log = adaptive_passes[u_bar]
    assert log["started"].sum() == 1
    assert edges(log["avoiding"]) == (1, 1)            # starts once, ends once: no start/stop chattering
    assert log["avoiding"].mean() < 0.5                 # and it really ended (robot back on its path)


@pytest.mark.parametrize("u_bar", [1.0, 4.0])
def test_adaptive_gamma_and_side_are_latched(adaptive_passes, u_bar):
    log = adaptive_passes[u_bar]
    on = log["avoiding"]
    gamma = log["gamma"][on]
    assert np.all(gamma == gamma[0]) and gamma[0] > 0.0
    assert np.all(np.isnan(log["gamma"][~on]))
    assert np.all(log["side"][on] == log["side"][on][0]) and log["side"][on][0] in (-1.0, 1.0)


@pytest.mark.parametrize("u_bar", [1.0, 4.0])
def test_robot_never_enters_the_repulsive_disc_and_returns_to_its_path(adaptive_passes, u_bar):
    log = adaptive_passes[u_bar]
    assert log["dist"].min() - sagitta_m(DT_S, u_bar) > 1.0             # r_Q = r_j + r_c = 1
    peak = log["path_error"].max()
    assert peak > 0.3 and log["path_error"][-1] < 0.5 * peak            # converging back to its virtual point
    assert log["w"][-1] > W_OBSTACLE                                    # and past the obstacle along the path


@pytest.mark.slow
def test_unlatched_gamma_changes_within_the_episode():
    log = one_pass(FieldOptions(gamma="adaptive-unlatched", k_theta=K_THETA))
    assert log["started"].sum() == 1 and edges(log["avoiding"]) == (1, 1)
    gamma = log["gamma"][log["avoiding"]]
    assert gamma.max() - gamma.min() > 0.1


@pytest.mark.slow
def test_fixed_gamma_uses_the_given_level():
    log = one_pass(FieldOptions(gamma=2.0, k_theta=K_THETA))
    on = log["avoiding"]
    assert on.any() and np.all(log["gamma"][on] == 2.0)
    assert log["started"].sum() == 1
    # the robot is held near the level φ = 2, i.e. ‖ξ − o‖ = √3
    assert log["dist"][on].min() > 1.0


@pytest.mark.parametrize("options", [pytest.param(FieldOptions(bump="smooth", law="feedforward", k_theta=K_THETA),
                                                  marks=pytest.mark.slow),
                                     FieldOptions(reactive="literal", k_theta=K_THETA)], ids=["smooth-ff", "literal"])
@pytest.mark.slow
def test_options_pass_the_obstacle_with_one_episode(options):
    log = one_pass(options, turn_limit_rps=2.0)
    assert log["started"].sum() == 1 and edges(log["avoiding"]) == (1, 1)
    assert np.all(np.isfinite(log["u"]))
    assert log["w"][-1] > W_OBSTACLE


def test_far_obstacles_do_not_scale_the_path_term():
    """R9 multi-disc reading: with episode j active, inactive discs have ⊔ = 1 (not a^M)."""
    far = np.stack([np.linspace(100, 400, 30), np.full(30, 200.0)], 1)
    both = Obstacles(np.vstack([OBSTACLE.center_m, far]), np.concatenate([OBSTACLE.radius_m, np.full(30, 3.0)]))
    w0 = np.array([W_OBSTACLE - 0.3])
    d1 = PATH.df(w0)
    robots = RobotStates(PATH.f(w0), np.arctan2(d1[:, 1], d1[:, 0]), np.ones(1), np.array([1.0]), np.array([R_C_M]),
                         np.array([0]), np.array([0]))
    runs = []
    for obstacles in (OBSTACLE, both):
        cmd, mem = dscvf_step([PATH], robots, FieldMemory.initial(w0), obstacles, Sensed.none(),
                              Coordination(ring_graph(1), np.zeros(1)), FieldOptions(k_theta=K_THETA), DT_S)
        runs.append((cmd, mem))
    assert runs[0][0].avoiding[0] and runs[1][0].avoiding[0]         # the near obstacle triggered (δ± ≤ 0)
    assert runs[0][0].course_cmd_rad[0] == pytest.approx(runs[1][0].course_cmd_rad[0], abs=1e-12)
    assert runs[0][0].wdot[0] == pytest.approx(runs[1][0].wdot[0], abs=1e-12)
    # far from every obstacle the command is the plain path field
    w_far = np.array([W_OBSTACLE + 2.5])
    d1 = PATH.df(w_far)
    robots = RobotStates(PATH.f(w_far), np.arctan2(d1[:, 1], d1[:, 0]), np.ones(1), np.array([1.0]),
                         np.array([R_C_M]), np.array([0]), np.array([0]))
    plain, _ = dscvf_step([PATH], robots, FieldMemory.initial(w_far), Obstacles.none(), Sensed.none(),
                          Coordination(ring_graph(1), np.zeros(1)), FieldOptions(k_theta=K_THETA), DT_S)
    with_all, _ = dscvf_step([PATH], robots, FieldMemory.initial(w_far), both, Sensed.none(),
                             Coordination(ring_graph(1), np.zeros(1)), FieldOptions(k_theta=K_THETA), DT_S)
    assert not with_all.avoiding[0]
    assert with_all.course_cmd_rad[0] == plain.course_cmd_rad[0] and with_all.wdot[0] == plain.wdot[0]


def test_inside_the_repulsive_disc_the_field_points_out():
    w0 = np.array([1.0])
    robots = RobotStates(np.array([[5.3, 0.2]]), np.array([np.pi]), np.ones(1), np.array([2.0]), np.array([R_C_M]),
                         np.array([0]), np.array([0]))
    cmd, mem = dscvf_step([PATH], robots, FieldMemory.initial(w0), OBSTACLE, Sensed.none(),
                          Coordination(ring_graph(1), np.zeros(1)), FieldOptions(k_theta=K_THETA), DT_S)
    assert cmd.avoiding[0] and cmd.episodes_started == 1 and len(mem.episodes) == 1
    direction = np.array([np.cos(cmd.course_cmd_rad[0]), np.sin(cmd.course_cmd_rad[0])])
    assert direction @ (robots.pos_m[0] - OBSTACLE.center_m[0]) > 0     # γ = 0: out toward Q's edge
