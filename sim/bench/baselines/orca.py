"""Constant-speed ORCA (baseline): pyrvo's ORCA half-planes, the course chosen on the speed circle.

Each step every aircraft is an ORCA agent at its measured position and velocity v·(cos θ, sin θ), radius k_s·r_c
(two aircraft then keep k_s·(r_ci + r_cj) apart, section 4), preferring the cooperative GVF course at its own speed.
Static obstacles are polygons circumscribing the discs k_s·r_j (ORCA adds the agent radius). pyrvo builds the ORCA
half-planes {v : det(d, p − v) ≤ 0}; instead of its own LP (which may slow down) the course is chosen on the speed
circle |v| = v_i within the arc reachable in one step, [θ − ū·dt, θ + ū·dt]: the feasible candidate closest to the
preferred course, or, if none is feasible, the one with the smallest worst violation. The demanded turn (reported,
then clipped) is the one-step turn to the best course on the whole speed circle.
Time horizon τ = 2π/ū (one full turn), for agents and obstacles. pyrvo is single-threaded here (OMP_NUM_THREADS=1
unless the caller set it).
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pyrvo  # noqa: E402

from dscvf_gcs.field import wrap_angle  # noqa: E402

from .common import BaselineMemory, clip_turn, commands, cooperative  # noqa: E402

REACH_CANDIDATES = 25      # courses across the one-step reachable arc
CIRCLE_CANDIDATES = 72     # courses around the whole speed circle (the demand)
POLYGON_SIDES = 16
MAX_NEIGHBORS = 10


def _polygon(center, radius, sides=POLYGON_SIDES):
    """Counter-clockwise vertices of a polygon circumscribing the disc (ORCA obstacles are polygons)."""
    a = 2.0 * np.pi * np.arange(sides) / sides
    r = radius / np.cos(np.pi / sides)
    return [(float(center[0] + r * np.cos(t)), float(center[1] + r * np.sin(t))) for t in a]


def _simulator(robots, obstacles, options, dt_s):
    u_max = float(np.min(robots.turn_limit_rps))
    horizon_s = 2.0 * np.pi / u_max
    speed = np.asarray(robots.speed_mps, float)
    r_c = options.k_s * np.asarray(robots.safety_radius_m, float)
    neighbor_m = 2.0 * float(speed.max()) * horizon_s + 2.0 * float(r_c.max())
    sim = pyrvo.RVOSimulator(float(dt_s), neighbor_m, MAX_NEIGHBORS, horizon_s, horizon_s, float(r_c.max()),
                             float(speed.max()))
    for i, p in enumerate(np.asarray(robots.pos_m, float)):
        sim.add_agent((float(p[0]), float(p[1])))
        sim.set_agent_radius(i, float(r_c[i]))
        sim.set_agent_max_speed(i, float(speed[i]))
    centers = np.asarray(obstacles.center_m, float).reshape(-1, 2)
    for c, r in zip(centers, np.asarray(obstacles.radius_m, float).reshape(-1)):
        sim.add_obstacle(_polygon(c, options.k_s * r))
    if len(centers):
        sim.process_obstacles()
    return sim


def _half_planes(sim, n):
    """All agents' ORCA lines as flat arrays: agent index (L,), direction (L, 2), point (L, 2)."""
    agent, lines = [], []
    for i in range(n):
        for k in range(sim.get_agent_num_orca_lines(i)):
            d, p = sim.get_agent_orca_line(i, k)
            agent.append(i)
            lines.append((d[0], d[1], p[0], p[1]))
    if not lines:
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 2))
    a = np.asarray(lines, float)
    return np.asarray(agent, np.int64), a[:, 0:2], a[:, 2:4]


def worst_violation(agent, direction, point, velocity, n):
    """max over an agent's half-planes of det(d, p − v) (≤ 0: feasible); velocity (N, C, 2) -> (N, C)."""
    out = np.full(velocity.shape[:2], -np.inf)
    if agent.size:
        rel = point[:, None, :] - velocity[agent]
        det = direction[:, None, 0] * rel[:, :, 1] - direction[:, None, 1] * rel[:, :, 0]
        np.maximum.at(out, agent, det)
    return out


def _best(courses, viol, preferred):
    """Index per row of the feasible course closest to the preferred one, else of the least violation."""
    gap = np.abs(wrap_angle(courses - preferred[:, None]))
    feasible = viol <= 0.0
    pick_ok = np.argmin(np.where(feasible, gap, np.inf), axis=1)
    pick_bad = np.argmin(viol, axis=1)
    return np.where(feasible.any(axis=1), pick_ok, pick_bad)


def orca_step(paths, robots, memory, obstacles, sensed, coordination, options, dt_s):
    mem = BaselineMemory.adopt(memory)
    n = len(mem.w)
    coop = cooperative(paths, robots, mem.w, coordination, options)
    sim = mem.state.get("sim")
    if sim is None or mem.state.get("n") != n:
        sim = _simulator(robots, obstacles, options, dt_s)
    pos = np.asarray(robots.pos_m, float)
    course = np.asarray(robots.course_rad, float)
    speed = np.asarray(robots.speed_mps, float)
    u_max = np.asarray(robots.turn_limit_rps, float)
    for i in range(n):
        sim.set_agent_position(i, (float(pos[i, 0]), float(pos[i, 1])))
        sim.set_agent_velocity(i, (float(speed[i] * np.cos(course[i])), float(speed[i] * np.sin(course[i]))))
        th = coop.course_cmd_rad[i]
        sim.set_agent_pref_velocity(i, (float(speed[i] * np.cos(th)), float(speed[i] * np.sin(th))))
    sim.do_step()
    agent, direction, point = _half_planes(sim, n)
    step = u_max * dt_s
    preferred = coop.course_cmd_rad
    toward = course + np.clip(wrap_angle(preferred - course), -step, step)     # the preferred course, clipped
    reach = np.linspace(-1.0, 1.0, REACH_CANDIDATES - 1)[None, :] * step[:, None]
    courses = np.concatenate([toward[:, None], course[:, None] + reach, preferred[:, None],
                              np.linspace(-np.pi, np.pi, CIRCLE_CANDIDATES, endpoint=False)[None, :]
                              + np.zeros((n, 1))], axis=1)
    vel = speed[:, None, None] * np.stack([np.cos(courses), np.sin(courses)], axis=-1)
    viol = worst_violation(agent, direction, point, vel, n)
    rows = np.arange(n)
    k_reach = _best(courses[:, :REACH_CANDIDATES], viol[:, :REACH_CANDIDATES], preferred)
    k_all = _best(courses, viol, preferred)
    target = courses[rows, k_reach]
    demand = wrap_angle(courses[rows, k_all] - course) / dt_s
    u, _ = clip_turn(wrap_angle(target - course) / dt_s, u_max)
    saturated = np.abs(demand) > u_max
    avoiding = np.abs(wrap_angle(courses[rows, k_all] - preferred)) > 1e-9
    cmd = commands(target, u, saturated, coop, coop.wdot, avoiding=avoiding)
    return cmd, BaselineMemory(mem.w + coop.wdot * dt_s, demand, {"sim": sim, "n": n})
