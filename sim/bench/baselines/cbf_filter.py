"""Turning-circle control-barrier filter on the cooperative GVF command (baseline, BENCHMARKS.md).

Certificate per disc j and limit circle ± (the same geometry as DSCVF's δ±, R4): δ±_j = |‖o_j − c±‖ − ρ| − r_Q.
Barrier h = max(min_j δ+_j, min_j δ−_j): some full turn (left or right) stays clear of every disc. If h ≥ 0 the
robot can always hold that full turn, whose circle does not move, so the filter is always feasible at constant
speed for static discs. Each step, among candidate turn rates u ∈ [−ū, ū] (the clipped nominal command, a grid
and ±ū), predict the exact one-step arc and keep those with h(x⁺) ≥ (1 − α)·h(x) (discrete-time CBF,
α = 1 − exp(−ū·dt)); take the one closest to the nominal u; if none, the one with the largest h(x⁺).
Other aircraft are discs at their current position (r_Q = k_s·(r_ci + r_cj)) for every robot (each filter is
decentralised: `symmetric`); for moving discs the certificate is only a heuristic (they move between steps).
"""
from __future__ import annotations

import numpy as np

from .common import BaselineMemory, clip_turn, commands, cooperative, course_demand, disc_pairs, next_state

GRID = 13             # turn-rate candidates across [−ū, ū] (besides the nominal)


def barrier(pos_m, course_rad, rho_m, robot, center_m, repulsive_m, n_robots):
    """h per robot (and per candidate when the state has a trailing candidate axis): max over sides of the
    minimum limit-circle clearance over the robot's discs; +inf with no disc. pos (..., 2), course (...)."""
    normal = np.stack([-np.sin(course_rad), np.cos(course_rad)], axis=-1)
    out = []
    for sign in (1.0, -1.0):
        c = pos_m + sign * rho_m[..., None] * normal
        d = np.linalg.norm(center_m - c, axis=-1)
        delta = np.abs(d - rho_m) - repulsive_m
        worst = np.full((n_robots,) + delta.shape[1:], np.inf)
        np.minimum.at(worst, robot, delta)
        out.append(worst)
    return np.maximum(out[0], out[1])


def cbf_filter_step(paths, robots, memory, obstacles, sensed, coordination, options, dt_s):
    mem = BaselineMemory.adopt(memory)
    n = len(mem.w)
    coop = cooperative(paths, robots, mem.w, coordination, options)
    demand = course_demand(coop.course_cmd_rad, robots.course_rad, options.k_theta)
    u_nom, saturated = clip_turn(demand, robots.turn_limit_rps)
    pos = np.asarray(robots.pos_m, float)
    course = np.asarray(robots.course_rad, float)
    speed = np.asarray(robots.speed_mps, float)
    u_max = np.asarray(robots.turn_limit_rps, float)
    rho = speed / u_max
    discs = disc_pairs(robots, obstacles, sensed, options, 2.0 * float(rho.max()) + float(speed.max() * dt_s),
                       "symmetric" if options.avoidance != "off" else "off")
    u = u_nom.copy()
    filtering = np.zeros(n, bool)
    if discs.robot.size:
        r = discs.robot
        watched = np.unique(r)
        h_now = barrier(pos[r], course[r], rho[r], r, discs.center_m, discs.repulsive_m, n)
        cand = np.concatenate([u_nom[:, None], np.linspace(-1.0, 1.0, GRID)[None, :] * u_max[:, None]], axis=1)
        p1, th1 = next_state(pos[r][:, None, :], course[r][:, None], speed[r][:, None], cand[r], dt_s)
        h_next = barrier(p1, th1, rho[r][:, None], r, discs.center_m[:, None, :], discs.repulsive_m[:, None], n)
        alpha = 1.0 - np.exp(-u_max * dt_s)
        ok = h_next >= ((1.0 - alpha) * h_now)[:, None]
        cost = np.where(ok, np.abs(cand - u_nom[:, None]), np.inf)
        pick_ok = np.argmin(cost, axis=1)
        pick_best = np.argmax(h_next, axis=1)
        pick = np.where(np.isfinite(cost.min(axis=1)), pick_ok, pick_best)
        chosen = cand[np.arange(n), pick]
        u[watched] = chosen[watched]
        filtering[watched] = (np.abs(chosen - u_nom) > 1e-12)[watched]
    cmd = commands(coop.course_cmd_rad, u, saturated, coop, coop.wdot, avoiding=filtering,
                   episodes=int(np.count_nonzero(filtering & ~mem.state.get("filtering", np.zeros(n, bool)))))
    return cmd, BaselineMemory(mem.w + coop.wdot * dt_s, demand, {"filtering": filtering})
