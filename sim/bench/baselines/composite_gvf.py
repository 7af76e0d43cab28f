"""Composite GVF of Yao et al. TAC 2022 with FIXED reactive and repulsive boundaries and smooth bumps (baseline).

Per (robot, disc) pair, normalised units (R2):
- repulsive boundary Q: ‖ξ − o‖ = r_Q (R3); the reactive path the robot circulates on: ‖ξ − o‖ = r_M = r_Q + ρ;
  the reactive boundary R: ‖ξ − o‖ = r_R = r_Q + 2ρ. Fixed: no adaptive γ, no limit-circle trigger.
- X_R = s·E∇φ − k_r·(φ − γ_M)·∇φ with φ = ‖ξ − o‖² − r_Q², γ_M = r_M² − r_Q² (eq. 13 with R7's level).
- Smooth zero-in/one-out weight λ(φ) = h(φ_R − φ)/(h(φ_R − φ) + h(φ)), h(x) = exp(−l/x) for x > 0
  (Yao TAC 2022 bumps; λ = 1 on Q, 0 outside R). On the reactive path λ < 1, so where the path field points
  away from the disc the blend turns outward and the robot leaves (a λ = 1 plateau out to r_M would trap it).
- 𝔛 = Π_j(1 − λ_j)·X̂_P + Σ_j λ_j·[X̂_Rj, 0] (R10's composition with smooth bumps); θ_d and ẇ as in R11, R12.
- Side s latched while the robot is inside R (entered): s = +1 (counter-clockwise) when the disc is on the robot's
  left at entry, −1 otherwise, so the robot keeps the disc on the side where it first saw it.
Sensed robots are discs too (r_Q = k_s·(r_ci + r_cj)), under FieldOptions.avoidance (paper rule by default).
"""
from __future__ import annotations

import numpy as np

from .common import BaselineMemory, clip_turn, commands, cooperative, course_demand, disc_pairs, lookup

MARGIN_RHO = 1.0      # r_M = r_Q + 1·ρ: the reactive path
BOUNDARY_RHO = 2.0    # r_R = r_Q + 2·ρ: the reactive boundary
BUMP_L = 0.1          # smoothness l of the bumps, as a fraction of the band φ_R − φ_M


def _h(x):
    return np.where(x > 0.0, np.exp(-1.0 / np.maximum(x, 1e-300)), 0.0)


def smooth_weight(phi, phi_m, phi_r, l=BUMP_L):  # noqa: E741  (the paper's l)
    """λ: 1 for φ ≤ φ_m, 0 for φ ≥ φ_r, C∞ in between (the step uses φ_m = 0, the repulsive boundary)."""
    band = np.maximum(phi_r - phi_m, 1e-12)
    a = _h((phi_r - phi) / (l * band))
    b = _h((phi - phi_m) / (l * band))
    return a / np.maximum(a + b, 1e-300)


def composite_gvf_step(paths, robots, memory, obstacles, sensed, coordination, options, dt_s):
    mem = BaselineMemory.adopt(memory)
    n = len(mem.w)
    ell = options.length_scale_m
    coop = cooperative(paths, robots, mem.w, coordination, options)
    rho_m = np.asarray(robots.speed_mps, float) / np.asarray(robots.turn_limit_rps, float)
    discs = disc_pairs(robots, obstacles, sensed, options, BOUNDARY_RHO * float(rho_m.max()), options.avoidance)
    r = discs.robot
    rel = (np.asarray(robots.pos_m, float)[r] - discs.center_m) / ell
    r_q = discs.repulsive_m / ell
    r_m = r_q + MARGIN_RHO * rho_m[r] / ell
    r_r = r_q + BOUNDARY_RHO * rho_m[r] / ell
    phi = np.sum(rel * rel, axis=1) - r_q ** 2
    inside_r = phi < r_r ** 2 - r_q ** 2
    # the latched side (entered R) or a new one from where the disc is relative to the course
    codes = discs.code
    side_prev, had = lookup(mem.state.get("codes", np.zeros(0, np.int64)), mem.state.get("sides", np.zeros(0)),
                            codes, 0.0)
    th = np.asarray(robots.course_rad, float)[r]
    cross = np.cos(th) * (-rel[:, 1]) - np.sin(th) * (-rel[:, 0])   # heading × (o − ξ): > 0 disc on the left
    side = np.where(had, side_prev, np.where(cross > 0.0, 1.0, -1.0))
    lam = np.where(inside_r, smooth_weight(phi, 0.0, r_r ** 2 - r_q ** 2), 0.0)
    grad = 2.0 * rel
    level_err = phi - (r_m ** 2 - r_q ** 2)
    xr = np.stack([-side * grad[:, 1] - options.k_r * level_err * grad[:, 0],
                   side * grad[:, 0] - options.k_r * level_err * grad[:, 1]], axis=1)
    xr /= np.maximum(np.linalg.norm(xr, axis=1), 1e-300)[:, None]
    xp_hat = coop.xp / np.maximum(np.linalg.norm(coop.xp, axis=1), 1e-300)[:, None]
    keep = np.ones(n)
    np.multiply.at(keep, r, 1.0 - lam)
    x = keep[:, None] * xp_hat
    x[:, 0] += np.bincount(r, weights=lam * xr[:, 0], minlength=n)
    x[:, 1] += np.bincount(r, weights=lam * xr[:, 1], minlength=n)
    norm12 = np.hypot(x[:, 0], x[:, 1])
    degenerate = norm12 < options.degenerate_eps
    course_cmd = np.where(degenerate, robots.course_rad, np.arctan2(x[:, 1], x[:, 0]))
    v_n = np.asarray(robots.speed_mps, float) / ell
    wdot = np.clip(np.where(degenerate, 0.0, v_n * x[:, 2] / np.maximum(norm12, options.degenerate_eps)),
                   -options.wdot_max, options.wdot_max)
    demand = course_demand(course_cmd, robots.course_rad, options.k_theta)
    u, saturated = clip_turn(demand, robots.turn_limit_rps)
    order = np.argsort(codes[inside_r])
    state = {"codes": codes[inside_r][order], "sides": side[inside_r][order]}
    avoiding = np.bincount(r, weights=(lam > 0).astype(float), minlength=n) > 0
    started = int(np.count_nonzero(inside_r & ~had))
    coop.degenerate = degenerate
    cmd = commands(course_cmd, u, saturated, coop, wdot, avoiding=avoiding, episodes=started)
    return cmd, BaselineMemory(mem.w + wdot * dt_s, demand, state)
