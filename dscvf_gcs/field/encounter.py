"""Limit-circle clearance against a MOVING disc (option `trigger: relative`; extends DSCVF.md section 2, R4).

The paper's trigger (R4, δ± ≤ 0) asks: does a full left / right turn started now still miss the inflated disc? It treats
the disc as static. Closing at v_i + v_j, that question is asked too late: on S1-uav (D = 0) the yielding aircraft
triggers at 53 m, 1.3 s before contact (docs/design/decisions/relative-trigger.md). Reading used here: ask the same
question in time, against the disc's predicted position o_j + v_j·t (constant velocity over the look-ahead):

    δ±_rel = min_{0 ≤ t ≤ T} ‖p±(t) − (o_j + v_j·t)‖ − r_Q,   p±(t) = the full left / right turn started at ξ_i,

    p+(t) = c+ + ρ·(sin(θ + ūt), −cos(θ + ūt)),   p−(t) = c− + ρ·(−sin(θ − ūt), cos(θ − ūt)),   ū = v_i/ρ_i.

The horizon T is the time to turn through `horizon_turns` of a full turn, T = 2π·horizon_turns/ū_i. Default half a
turn: by then the aircraft flies the opposite course, its full turn has reached its farthest point 2ρ from the
start, and any approach still to come is the other disc's own motion, not this robot's escape. A full turn (1) would
bring the turn back through its start point and trigger on discs that reach that point ~2π/ū later (S1-uav
passes far apart, decisions/relative-trigger.md). With v_j = 0 and
one full turn this is exactly R4's δ± (the min over a circle of the distance to a point is |‖o − c‖ − ρ|), which a
test checks.

A disc that turns (Sensed.turn_rate_rps ≠ 0: the GCS gives an aircraft it does not command the coordinated turn of
its measured roll) is predicted on its arc instead, o_j + S·v_j + C·E v_j with S = sin(ω_j t)/ω_j and
C = (1 − cos ω_j t)/ω_j (disc_track). Straight on, a loiterer turning into the robot's path is seen too late and
passed inside 2 r_c (docs/design/decisions/turning-discs.md).

The trigger under `trigger: relative` (dscvf.py): a sensed pair fires when both δ±_rel ≤ (v_i + |v_j|)·dt (the gap
closes at most that much in one step), OR when the paper's static test (R4) fires. The union keeps every trigger of
the paper and adds the earlier ones of closing discs. R4 is kept because the reactive field
flown after the trigger (eq. 13) circulates round the disc's current position, which suits a disc the robot
overtakes (S3) as in the paper, while for a closing disc only the relative test fires in time (the relative test
alone lets S3-paper collide). Approach and recede gates (R6) use the relative velocity ξ̇_i − v_j,
and the side (R8) the relative δ± (a head-on tie still breaks left; `symmetric` still forces s = +1, turn right).

The minimum is taken on `samples` equal steps of the turn angle and refined by the parabola through the smallest
sample and its two neighbours in ‖·‖² (exact while the relative motion is straight over two steps, which is how a
crossing looks at the scale of one step). Vectorised over (pair, sample); normalised units as the rest of the field.
"""
from __future__ import annotations

import numpy as np

SAMPLES = 33       # turn-angle samples over the horizon (a half turn: 5.6° steps)


def _min_refined(d2: np.ndarray) -> np.ndarray:
    """Per row: min of the sampled ‖·‖², refined by the parabola through the smallest sample and its neighbours."""
    k = np.argmin(d2, axis=1)
    rows = np.arange(len(d2))
    y1 = d2[rows, k]
    y0 = d2[rows, np.maximum(k - 1, 0)]
    y2 = d2[rows, np.minimum(k + 1, d2.shape[1] - 1)]
    curv = y0 - 2.0 * y1 + y2
    interior = (k > 0) & (k < d2.shape[1] - 1) & (curv > 0.0)
    drop = np.where(interior, (y2 - y0) ** 2 / (8.0 * np.where(interior, curv, 1.0)), 0.0)
    return np.maximum(y1 - np.minimum(drop, y1), 0.0)


def disc_track(center, vel, turn_rate, t):
    """(x, y), each (P, K): the disc's predicted centre at times t (P, K), flying at vel (P, 2) and turning at
    turn_rate (P,) rad/s (0: straight). On the arc o + ∫R(ωs)v ds = o + S·v + C·Ev, S = sin(ωt)/ω,
    C = (1 − cos ωt)/ω, written with sinc so that ω → 0 is the straight line v·t."""
    w = np.asarray(turn_rate, dtype=float)[:, None]
    sin_t = t * np.sinc(w * t / np.pi)                              # sin(ωt)/ω
    one_cos_t = t * (0.5 * w * t) * np.sinc(w * t / (2.0 * np.pi)) ** 2   # (1 − cos ωt)/ω
    vx, vy = vel[:, 0:1], vel[:, 1:2]
    return center[:, 0:1] + vx * sin_t - vy * one_cos_t, center[:, 1:2] + vy * sin_t + vx * one_cos_t


def relative_clearance(pos, course, rho, speed, center, vel, repulsive, horizon_turns: float = 0.5,
                       samples: int = SAMPLES, disc_turn_rps=None):
    """(δ+_rel, δ−_rel), each (P,): the closest the full left / right turn comes, over the horizon, to the disc
    (center, repulsive) moving at vel, turning at disc_turn_rps (rad/s, CCW positive; None: straight).
    pos, center, vel (P, 2); course, rho, speed, repulsive, disc_turn_rps (P,)."""
    pos = np.asarray(pos, dtype=float)
    center = np.asarray(center, dtype=float)
    vel = np.asarray(vel, dtype=float)
    rho = np.asarray(rho, dtype=float)
    course = np.asarray(course, dtype=float)
    turn_rate = np.asarray(speed, dtype=float) / np.maximum(rho, 1e-300)          # ū = v/ρ
    psi = np.linspace(0.0, 2.0 * np.pi * horizon_turns, samples)                   # angle turned (K,)
    t = psi[None, :] / np.maximum(turn_rate, 1e-300)[:, None]                     # (P, K) seconds to turn it
    t = np.where(turn_rate[:, None] > 0.0, t, 0.0)
    normal = np.stack([-np.sin(course), np.cos(course)], axis=1)
    disc_turn = np.zeros(len(center)) if disc_turn_rps is None else np.asarray(disc_turn_rps, dtype=float)
    disc_x, disc_y = disc_track(center, vel, disc_turn, t)
    out = []
    for sign in (1.0, -1.0):                                      # + left, − right (two sides, not a loop over pairs)
        centre = pos + sign * rho[:, None] * normal
        ang = course[:, None] + sign * psi[None, :]
        px = centre[:, 0:1] + sign * rho[:, None] * np.sin(ang)
        py = centre[:, 1:2] - sign * rho[:, None] * np.cos(ang)
        d2 = (px - disc_x) ** 2 + (py - disc_y) ** 2
        out.append(np.sqrt(_min_refined(d2)) - repulsive)
    return out[0], out[1]


def clearance_bound(pos, course, rho, speed, center, vel, repulsive, horizon_turns: float = 0.5,
                    disc_turn_rps=None):
    """Cheap lower bounds (P,) on (δ+_rel, δ−_rel): the turn stays on its circle (centre c±, radius ρ) and the disc
    on the segment o_j → o_j + v_j·T, so δ± ≥ max(dist(c±, segment) − ρ, 0) − r_Q. A turning disc (disc_turn_rps ≠ 0)
    stays within |v_j|·T of o_j: there dist(c±, o_j) − |v_j|·T stands in for the distance to the segment."""
    pos = np.asarray(pos, dtype=float)
    center = np.asarray(center, dtype=float)
    vel = np.asarray(vel, dtype=float)
    rho = np.asarray(rho, dtype=float)
    course = np.asarray(course, dtype=float)
    horizon_s = 2.0 * np.pi * horizon_turns * rho / np.maximum(np.asarray(speed, dtype=float), 1e-300)
    seg = vel * horizon_s[:, None]
    seg2 = np.maximum(np.sum(seg * seg, axis=1), 1e-300)
    normal = np.stack([-np.sin(course), np.cos(course)], axis=1)
    out = []
    for sign in (1.0, -1.0):
        rel = pos + sign * rho[:, None] * normal - center
        along = np.clip(np.sum(rel * seg, axis=1) / seg2, 0.0, 1.0)
        gap = np.hypot(rel[:, 0] - along * seg[:, 0], rel[:, 1] - along * seg[:, 1])
        if disc_turn_rps is not None:
            ball = np.hypot(rel[:, 0], rel[:, 1]) - np.sqrt(seg2)
            gap = np.where(np.asarray(disc_turn_rps) != 0.0, ball, gap)
        out.append(np.maximum(gap - rho, 0.0) - repulsive)
    return out[0], out[1]
