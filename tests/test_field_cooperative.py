"""Cooperative path field (DSCVF.md section 1), graphs, offsets, ℓ scaling (R2), and convergence with no obstacles."""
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
    complete_graph,
    consensus_term,
    dscvf_step,
    edges_graph,
    even_offsets,
    line_graph,
    ring_graph,
)
from dscvf_gcs.field.cooperative import cooperative_field
from dscvf_gcs.field.paths import Circle
from sim.kinematic import arc_step  # the simulator's exact arc (tested against RK4 there)


class Lissajous2:
    """Tiny local test path: the paper's Fig. 5 Lissajous (0.6 sin 3w + 1, 0.6 sin 2w + 1)."""
    period_w = 2.0 * np.pi

    def f(self, w):
        w = np.asarray(w, float)
        return np.stack([0.6 * np.sin(3 * w) + 1.0, 0.6 * np.sin(2 * w) + 1.0], axis=-1)

    def df(self, w):
        w = np.asarray(w, float)
        return np.stack([1.8 * np.cos(3 * w), 1.2 * np.cos(2 * w)], axis=-1)




def robots_at(pos, course, speed, turn_limit, n_paths_index=None):
    n = len(pos)
    return RobotStates(pos_m=np.asarray(pos, float), course_rad=np.asarray(course, float),
                       speed_mps=np.broadcast_to(np.asarray(speed, float), (n,)).copy(),
                       turn_limit_rps=np.broadcast_to(np.asarray(turn_limit, float), (n,)).copy(),
                       safety_radius_m=np.full(n, 0.05), priority=np.arange(n),
                       path_index=np.zeros(n, int) if n_paths_index is None else n_paths_index)


# ---- graphs, offsets, consensus ----
@pytest.mark.parametrize("builder, degrees", [(ring_graph, [2, 2, 2, 2, 2]), (line_graph, [1, 2, 2, 2, 1]),
                                              (complete_graph, [4, 4, 4, 4, 4])])
def test_laplacians_are_symmetric_with_zero_row_sums(builder, degrees):
    lap = builder(5).toarray()
    assert np.allclose(lap, lap.T)
    assert np.allclose(lap.sum(axis=1), 0.0)
    assert np.allclose(np.diag(lap), degrees)


def test_edges_graph_ignores_duplicate_and_reversed_edges():
    lap = edges_graph(3, [(0, 1), (1, 0), (0, 1), (1, 2)]).toarray()
    assert np.allclose(lap, [[1, -1, 0], [-1, 2, -1], [0, -1, 1]])


def test_consensus_term_equals_the_pairwise_sum():
    rng = np.random.default_rng(3)
    n = 6
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0), (0, 3)]
    w, w_star = rng.normal(size=n) * 4, rng.normal(size=n)
    c = consensus_term(w, Coordination(edges_graph(n, edges), w_star))
    expected = np.zeros(n)
    for i, j in edges:
        expected[i] -= w[i] - w[j] - (w_star[i] - w_star[j])
        expected[j] -= w[j] - w[i] - (w_star[j] - w_star[i])
    assert np.allclose(c, expected, atol=1e-12)
    # offsets satisfied up to a common shift: c = 0, and w is never wrapped (a shift by 2π is not consensus)
    assert np.allclose(consensus_term(w_star + 7.0, Coordination(edges_graph(n, edges), w_star)), 0.0)
    shifted = w_star.copy()
    shifted[2] += 2 * np.pi
    assert np.abs(consensus_term(shifted, Coordination(edges_graph(n, edges), w_star))[2]) > 1.0


def test_even_offsets_spread_over_one_period():
    assert np.allclose(even_offsets(4, 2 * np.pi), [0, np.pi / 2, np.pi, 3 * np.pi / 2])
    with pytest.raises(ValueError, match="period_w"):
        even_offsets(4, None)


# ---- the field on the path ----
@pytest.mark.parametrize("path", [Circle(5.0), Circle(250.0, (30.0, -40.0), clockwise=False), Lissajous2()],
                         ids=["circle_cw", "circle_ccw", "lissajous"])
@pytest.mark.parametrize("scale_m", [1.0, 5.0, 250.0])
def test_on_the_path_with_consensus_the_field_is_tangent(path, scale_m):
    w = np.linspace(-3.0, 9.0, 7)                     # not wrapped on purpose
    pos = path.f(w)
    d1 = path.df(w)
    options = FieldOptions(length_scale_m=scale_m)
    xp, phi = cooperative_field(pos / scale_m, pos / scale_m, d1 / scale_m, np.zeros(len(w)), options)
    assert np.allclose(phi, 0.0)
    cross = xp[:, 0] * d1[:, 1] - xp[:, 1] * d1[:, 0]
    assert np.allclose(cross / (np.hypot(xp[:, 0], xp[:, 1]) * np.hypot(d1[:, 0], d1[:, 1])), 0.0, atol=1e-12)
    assert np.all(xp[:, 0] * d1[:, 0] + xp[:, 1] * d1[:, 1] > 0)      # along f′, not against it

    # through dscvf_step: θ_d is the tangent and ẇ = v/‖f′‖ (X_3 = 1), u = 0 when already on the tangent
    n = len(w)
    course = np.arctan2(d1[:, 1], d1[:, 0])
    robots = robots_at(pos, course, 2.0, 1.0)
    coordination = Coordination(ring_graph(n), w - 1.5)          # consensus holds: c = 0
    cmd, mem = dscvf_step([path], robots, FieldMemory.initial(w), Obstacles.none(), Sensed.none(), coordination,
                          options, 0.1)
    assert np.allclose(cmd.course_cmd_rad, course, atol=1e-12)
    assert np.allclose(cmd.wdot, 2.0 / np.hypot(d1[:, 0], d1[:, 1]), rtol=1e-12)
    assert np.allclose(cmd.turn_rate_cmd_rps, 0.0, atol=1e-9)
    # explicit Euler where it is stable, dt·(v/ℓ)·k·‖f̃′‖ < 1 (dscvf.py _integrate_w); where one step would overshoot
    # the virtual point's equilibrium (ℓ = 1 m on the 250 m circle: ẇ at the step's end is strongly negative) it
    # stops there: forward, never past the Euler step
    euler = w + 0.1 * cmd.wdot
    assert np.all((mem.w > w) & (mem.w <= euler + 1e-12))
    stable = 0.1 * (2.0 / scale_m) * options.k1 * np.hypot(d1[:, 0], d1[:, 1]) / scale_m < 1.0
    if isinstance(path, Circle):        # the criterion is a circle's (no curvature term in ∂ẇ/∂w)
        assert np.allclose(mem.w[stable], euler[stable])
    assert np.allclose(cmd.path_error_m, 0.0) and np.allclose(cmd.coordination_error, 0.0)


def test_coordination_speeds_up_the_robot_that_lags():
    path = Circle(5.0)
    w = np.array([0.0, 0.5, 1.0])
    w_star = np.array([0.0, 0.5, 1.2])                  # robot 2 is 0.2 behind its slot
    pos, d1 = path.f(w), path.df(w)
    robots = robots_at(pos, np.arctan2(d1[:, 1], d1[:, 0]), 1.0, 1.0)
    cmd, _ = dscvf_step([path], robots, FieldMemory.initial(w), Obstacles.none(), Sensed.none(),
                        Coordination(line_graph(3), w_star), FieldOptions(), 0.01)
    assert np.allclose(cmd.coordination_error, [0.0, -0.2, 0.2])
    # ẇ = v·(1 + k_c·c)/‖f′‖ on the path (R11)
    assert np.allclose(cmd.wdot, (1.0 + 10.0 * cmd.coordination_error) / 5.0)


# ---- convergence with a tiny exact-arc integrator ----
def fly(paths, robots, mem, coordination, options, dt, steps, obstacles=None):
    for _ in range(steps):
        cmd, mem = dscvf_step(paths, robots, mem, obstacles or Obstacles.none(), Sensed.none(), coordination,
                              options, dt)
        assert np.all(np.abs(cmd.turn_rate_cmd_rps) <= robots.turn_limit_rps)
        robots.pos_m, robots.course_rad = arc_step(robots.pos_m, robots.course_rad, robots.speed_mps,
                                                   cmd.turn_rate_cmd_rps, dt)
    return cmd, mem


@pytest.mark.slow
@pytest.mark.parametrize("law, k_theta, dt", [("paper", 40.0, 0.005), ("feedforward", 10.0, 0.02)])
def test_converges_from_off_path_starts(law, k_theta, dt):
    """Fig. 4 fleet (n = 4, ring, ū = 1..4, v = 1) started off the path with w far from consensus."""
    path = Circle(5.0)
    scale_m = path.extent_m()                           # ℓ from the path size (R2)
    rng = np.random.default_rng(7)
    angle = np.array([0.3, 1.9, 3.5, 5.0])
    radius = np.array([6.5, 3.5, 6.0, 7.0])
    robots = robots_at(np.stack([radius * np.cos(angle), radius * np.sin(angle)], 1), rng.uniform(-3, 3, 4), 1.0,
                       np.array([1.0, 2.0, 3.0, 4.0]))
    w_star = 0.5 * np.arange(4)
    options = FieldOptions(length_scale_m=scale_m, law=law, k_theta=k_theta, avoidance="off")
    coordination = Coordination(ring_graph(4), w_star)
    cmd, mem = fly([path], robots, FieldMemory.initial(np.zeros(4)), coordination, options, dt, int(5.0 / dt))
    assert cmd.path_error_m.max() / scale_m > 0.1          # really off the path after 5 s
    cmd, mem = fly([path], robots, mem, coordination, options, dt, int(65.0 / dt))
    assert cmd.path_error_m.max() / scale_m <= 1e-2
    assert np.abs(cmd.coordination_error).max() <= 1e-2
    assert np.abs(consensus_term(mem.w, coordination)).max() <= 1e-2
    # the robots really sit on the circle (true distance, not only to the virtual point)
    assert np.abs(np.hypot(robots.pos_m[:, 0], robots.pos_m[:, 1]) - 5.0).max() / scale_m <= 1e-2


def test_length_scale_makes_the_field_scale_free():
    """R2: scaling the whole scene, speeds and ℓ by λ gives the same trajectory divided by λ."""
    path_small, path_big = Circle(5.0), Circle(250.0)
    lam = 50.0
    start = np.array([[6.0, 1.0], [-2.0, 4.0]])
    course = np.array([0.4, -2.0])
    runs = []
    for path, factor in ((path_small, 1.0), (path_big, lam)):
        robots = robots_at(start * factor, course, 1.0 * factor, 2.0)
        options = FieldOptions(length_scale_m=5.0 * factor, k_theta=20.0)
        fly([path], robots, FieldMemory.initial(np.array([0.2, 1.0])), Coordination(line_graph(2), np.zeros(2)),
            options, 0.01, 300)
        runs.append(robots.pos_m / factor)
    assert np.allclose(runs[0], runs[1], atol=1e-9)


def test_degenerate_direction_holds_course_and_w_and_turns_at_full_rate():
    """At ξ = f(w) + f′(w)/k the path field's X_12 = f′ − kφ vanishes: the fallback must take over."""
    path = Circle(5.0)
    w = np.array([0.7, 0.7])
    pos = path.f(w) + path.df(w) / 1.0
    pos[1] += [0.5, 0.0]                                  # the second robot is regular
    robots = robots_at(pos, np.array([0.3, 0.3]), 1.0, np.array([1.5, 1.5]))
    cmd, mem = dscvf_step([path], robots, FieldMemory.initial(w), Obstacles.none(), Sensed.none(),
                          Coordination(line_graph(2), np.zeros(2)), FieldOptions(), 0.1)
    assert list(cmd.degenerate) == [True, False]
    assert cmd.course_cmd_rad[0] == 0.3 and cmd.wdot[0] == 0.0 and mem.w[0] == w[0]
    assert cmd.turn_rate_cmd_rps[0] == 1.5 and cmd.saturated[0]     # full rate, left with no disc around
    assert np.all(np.isfinite(cmd.course_cmd_rad)) and mem.w[1] != w[1]


@pytest.mark.slow
def test_feedforward_removes_the_steady_course_lag_of_the_paper_law():
    """On a circle the paper law needs a course error e = κv/k_θ to turn, which shows as a steady offset
    φ_n ≈ ‖f′‖·tan(e)/k from the path; the feed-forward law turns with θ̇_d and has (almost) none."""
    path = Circle(5.0)
    k_theta, dt = 10.0, 0.02
    expected_m = 5.0 * np.tan((1.0 / 5.0) / k_theta) / 1.0
    errors = {}
    for law in ("paper", "feedforward"):
        w = np.array([0.0])
        d1 = path.df(w)
        robots = robots_at(path.f(w), np.arctan2(d1[:, 1], d1[:, 0]), 1.0, 2.0)
        cmd, _ = fly([path], robots, FieldMemory.initial(w), Coordination(line_graph(1), np.zeros(1)),
                     FieldOptions(law=law, k_theta=k_theta), dt, int(30.0 / dt))
        errors[law] = cmd.path_error_m[0]
    assert errors["paper"] == pytest.approx(expected_m, rel=0.15)
    assert errors["feedforward"] < 0.1 * expected_m


# ---- step 10: w over a long step ----
def _w_after_one_step(dt_s, w_substep_s, lag_w=0.08):
    """A UAV on the loiter circle (250 m, ℓ 50 m, k = 2, 22 m/s) measured lag_w ahead of its virtual point: w after
    one step of dt_s (the measured position ends the interval: it is held)."""
    path = Circle(250.0, clockwise=True)
    opts = FieldOptions(length_scale_m=50.0, k1=2.0, k2=2.0, k_theta=1.0, law="feedforward",
                        w_substep_s=w_substep_s)
    w_robot = 1.0
    pos = path.f(np.array([w_robot]))
    d1 = path.df(np.array([w_robot]))[0]
    robots = robots_at(pos, [np.arctan2(d1[1], d1[0])], 22.0, 0.33)
    coord = Coordination(ring_graph(1), np.zeros(1))
    _, mem = dscvf_step([path], robots, FieldMemory(np.array([w_robot - lag_w])), Obstacles.none(), Sensed.none(),
                        coord, opts, dt_s)
    return float(mem.w[0])


def test_a_long_step_integrates_w_in_sub_steps_without_overshooting():
    # With the robot held, w settles where X_P's w-rate balances (f(w) a little ahead of the robot); it converges
    # there at (v/ℓ)·k·‖f̃′‖ ≈ 0.44·2·5 = 4.4 /s, so one explicit 0.5 s step would throw it past that point by more
    # than it started away (the single-step coordination spikes the SITL showed after 0.25-0.36 s steps); the step
    # stops where ẇ changed sign instead (the linear zero between its ends), within a third of the start's distance
    settled = _w_after_one_step(5.0, 0.001)
    start = abs(1.0 - 0.08 - settled)
    once = _w_after_one_step(0.5, float("inf"))
    assert abs(once - settled) < start / 3
    sub = _w_after_one_step(0.5, 0.1)
    assert settled - 0.5 * start < sub < settled          # five 0.1 s sub-steps: from below, more than halfway
    assert _w_after_one_step(0.1, 0.1) == _w_after_one_step(0.1, float("inf"))   # one step: as before
    with pytest.raises(ValueError, match="w_substep_s"):
        FieldOptions(w_substep_s=0.0)
