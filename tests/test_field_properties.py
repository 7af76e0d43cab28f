"""Property test over random states and options: |u| ≤ ū always, every command finite (DSCVF.md section 5)."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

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

options_st = st.builds(
    FieldOptions,
    length_scale_m=st.sampled_from([1.0, 5.0, 250.0]),
    k_c=st.sampled_from([0.0, 1.0, 10.0]),
    k_s=st.sampled_from([1.0, 1.25, 3.0]),
    k_theta=st.sampled_from([0.5, 5.0, 100.0]),
    gamma=st.sampled_from(["adaptive", "adaptive-unlatched", 0.0, 1.0, 2.0]),
    reactive=st.sampled_from(["default", "literal"]),
    bump=st.sampled_from(["constant", "smooth"]),
    law=st.sampled_from(["paper", "feedforward"]),
    avoidance=st.sampled_from(["paper", "symmetric", "off"]),
    sensing_range_m=st.sampled_from([float("inf"), 5.0, 50.0]),
    wdot_max=st.sampled_from([0.5, 10.0]),
)


@st.composite
def scenes(draw):
    n = draw(st.integers(1, 6))
    m = draw(st.integers(0, 4))
    coord = st.floats(-30, 30, allow_nan=False)
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 31)))
    pos = np.array(draw(st.lists(st.tuples(coord, coord), min_size=n, max_size=n)), float)
    if n > 1 and draw(st.booleans()):
        pos[1] = pos[0] + rng.normal(0, 0.5, 2)                  # two robots almost on top of each other
    course = rng.uniform(-np.pi, np.pi, n)
    speed = np.array(draw(st.lists(st.floats(0.0, 30.0), min_size=n, max_size=n)))
    turn_limit = np.array(draw(st.lists(st.floats(0.01, 5.0), min_size=n, max_size=n)))
    centers = rng.uniform(-30, 30, (m, 2))
    if m and draw(st.booleans()):
        centers[0] = pos[0] + rng.normal(0, 1.0, 2)              # a robot at (or inside) an obstacle
    radii = rng.uniform(0.0, 8.0, m)
    w0 = rng.uniform(-10, 10, n)
    return pos, course, speed, turn_limit, rng.uniform(0, 2, n), centers, radii, w0


@settings(max_examples=80, deadline=None)
@given(scene=scenes(), options=options_st, dt=st.sampled_from([0.0, 0.01, 0.1]))
def test_turn_rate_is_bounded_and_commands_finite(scene, options, dt):
    pos, course, speed, turn_limit, r_c, centers, radii, w0 = scene
    n = len(pos)
    paths = [Circle(10.0), Circle(20.0, (5.0, 5.0), clockwise=False)]
    robots = RobotStates(pos, course, speed, turn_limit, r_c, np.arange(n)[::-1].copy(), np.arange(n) % 2)
    obstacles = Obstacles(centers, radii)
    coordination = Coordination(ring_graph(n), np.zeros(n))
    mem = FieldMemory.initial(w0)
    for _ in range(4):                                           # a few steps so episodes start, latch, end
        cmd, mem = dscvf_step(paths, robots, mem, obstacles, Sensed.from_robots(robots), coordination, options,
                              dt)
        assert np.all(np.abs(cmd.turn_rate_cmd_rps) <= turn_limit)
        for name in ("course_cmd_rad", "turn_rate_cmd_rps", "wdot", "path_error_m", "coordination_error"):
            assert np.all(np.isfinite(getattr(cmd, name))), name
        assert np.all(np.abs(cmd.wdot) <= options.wdot_max)
        assert np.all(np.isfinite(mem.w))
        assert np.all(np.isfinite(cmd.gamma) == cmd.avoiding)   # γ reported exactly for avoiding robots
        robots.course_rad = robots.course_rad + cmd.turn_rate_cmd_rps * dt
        robots.pos_m = robots.pos_m + dt * speed[:, None] * np.stack(
            [np.cos(robots.course_rad), np.sin(robots.course_rad)], 1)
