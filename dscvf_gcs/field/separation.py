"""Separation guard between the robots the field commands (option `guard: aircraft` / `towers+aircraft`; not in
DSCVF.md; docs/design/decisions/separation-guard.md).

The avoidance field (R4-R10) certifies a disc only while it holds still; another aircraft moves, so two aircraft can
still meet, e.g. one coming back to its path from a detour across another's. This guard keeps a certificate per pair
of commanded robots that does not depend on where their paths are.

Backup: both robots turning right at full rate (u = −ū: the rules of the air) fly their right limit circles. Their
centres c = p + ρ·(sin θ, −cos θ) then stand still, and every point of one circle stays at least
‖c_i − c_j‖ − ρ_i − ρ_j from every point of the other. So

    h_ij = ‖c_i − c_j‖ − ρ_i − ρ_j − (r_ci + r_cj) − m_ij ≥ 0

certifies that the pair can keep its two safety radii apart for ever (m_ij: the margin below).

Keeping h ≥ 0. A centre moves along its robot's heading: ċ = (v + ρu)·(cos θ, sin θ), so each robot moves only its
own. With n̂ the unit vector from c_j to c_i, ḣ = n̂·ċ_i − n̂·ċ_j. Each robot keeps its own share at least −(λ/2)·h
(λ = DECAY_TURN_RATES·ū_i), so that ḣ ≥ −λ·h and h stays positive when both apply the rule. Robot i's share is
(v_i + ρ_i u_i)·k, with k = n̂·(cos θ_i, sin θ_i):
- k ≥ 0: any u satisfies it;
- k < 0: it bounds u from above, u_i ≤ ū_i·(λ·h / (2·v_i·|k|) − 1). The robot must turn right at least this much.
  The bound is ≥ −ū whenever h ≥ 0, so the full right turn always satisfies it.

The guard applies the smallest bound over the robot's certified pairs (h ≥ 0); u above it is lowered to it.

Not guarded:
- A pair that is not certified (h < 0: already within ~2(ρ_i + ρ_j) when first sensed, or at engagement). Forcing
  it would make both circle for ever. The field's episodes handle it, as before.
- A pair with a robot that is not cooperative (taken over, silent: Sensed.cooperative false). It follows no rule,
  so no certificate between the two exists; it is avoided by the field and its disc (silent.py).

The guarantee assumes:
- both robots apply this rule;
- each knows the other's position, course, speed and turn limit, with sensing range ≥ 2(ρ_i + ρ_j) + r_ci + r_cj +
  m, so that a pair is certified when it comes into range;
- the latency of that knowledge plus the roll-in lag within lag_s;
- constant speed (ρ fixed).

m_ij = (v_i + v_j)·(dt + lag_s): how far the two centres can move (each at most 2v) before the backup takes hold.
In discrete time the bound is evaluated at the measured state and held for one step (O(dt²) inside the margin). The
tower guard runs after this one and takes precedence: towers do not move.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

DECAY_TURN_RATES = 4.0   # λ = this · ū: h may decay at most that fast (a larger λ binds later, nearer h = 0)


def right_centres(pos, course, rho):
    """(N, 2) centres of the right (clockwise) limit circles."""
    return side_centres(pos, course, rho, -1.0)


def side_centres(pos, course, rho, side):
    """(N, 2) centres of the limit circles on each robot's backup side (+1 left, −1 right)."""
    side = np.broadcast_to(np.asarray(side, dtype=float), np.shape(course))
    return pos + (side * rho)[:, None] * np.stack([-np.sin(course), np.cos(course)], axis=-1)


def backup_sides(path_turning: np.ndarray) -> np.ndarray:
    """Each robot's backup side: the outside of its closed path (left on a clockwise loop, right on a
    counter-clockwise one), where aircraft flying the path in formation keep their circles apart; right (the rules
    of the air) on open paths and figures whose turning cancels. Constant per path, so never switched in flight."""
    turning = np.asarray(path_turning, dtype=float)
    return np.where(turning < 0, 1.0, -1.0)


def separation_bound(pos, course, speed, turn_limit, safety_radius, cooperative, dt_s, lag_s, sensing_range,
                     side=None, in_file=False):
    """Per robot the largest turn rate the guard allows (+inf: unconstrained) and its smallest certified h (+inf
    when it has no certified pair), all robots backing up to the right (see separation_floor)."""
    n = len(pos)
    floor, h_min = separation_floor(pos, course, speed, turn_limit, safety_radius, cooperative, dt_s, lag_s,
                                    sensing_range, np.full(n, -1.0) if side is None else side, in_file)
    return -floor, h_min


def separation_floor(pos, course, speed, turn_limit, safety_radius, cooperative, dt_s, lag_s, sensing_range,
                     side, in_file=False):
    """Per robot the least σ·u the guard allows (σ its backup side; −inf: unconstrained) and its smallest certified
    h (+inf when it has no certified pair). One unit system throughout; cooperative (N,) bool: robots that apply the
    rule. With the backup u = σ·ū the centre c = p + σρ·n stands still (ċ = (v − σρu)·t); robot i's share of ḣ,
    (v − σρu)·k ≥ −(λ/2)·h, holds for any u when k ≥ 0 and needs σu ≥ ū·(1 − λh/(2v|k|)) when k < 0."""
    n = len(pos)
    floor, h_min = np.full(n, -np.inf), np.full(n, np.inf)
    coop = np.flatnonzero(cooperative)
    if len(coop) < 2:
        return floor, h_min
    rho = speed / turn_limit
    side = np.broadcast_to(np.asarray(side, dtype=float), (n,))
    centre = side_centres(pos, course, rho, side)
    margin_step = speed * (dt_s + lag_s)
    # the bound is below +ū only while λh < 4·v·|k|, i.e. h < 4ρ|k|/DECAY_TURN_RATES (|k| ≤ 2 in file), and
    # ‖Δr‖ ≤ 2ρ: farther pairs never bind
    reach = (2.0 + 8.0 / DECAY_TURN_RATES) * rho.max() + 2.0 * safety_radius.max() + 2.0 * margin_step.max()
    pairs = cKDTree(centre[coop]).query_pairs(min(reach, sensing_range + 2.0 * rho.max()), output_type="ndarray")
    if len(pairs) == 0:
        return floor, h_min
    i, j = coop[pairs[:, 0]], coop[pairs[:, 1]]
    gap = centre[i] - centre[j]
    dist = np.hypot(gap[:, 0], gap[:, 1])
    in_range = np.hypot(*(pos[i] - pos[j]).T) <= sensing_range
    spread, e_hat, file = offsets_spread(pos, centre, turn_limit, side, i, j, 2.0 * (speed[i] + speed[j]) * dt_s)
    file &= bool(in_file)
    # in file (same side, same ū: the two circles turn as one rigid body) ‖Δc‖ − ‖Δr‖, else ‖Δc‖ − ρ_i − ρ_j
    h = (dist - np.where(file, spread, rho[i] + rho[j]) - safety_radius[i] - safety_radius[j] - margin_step[i]
         - margin_step[j])
    # a certified pair stays guarded through the one-step slack its margin holds ((v_i + v_j)·dt: the floor is
    # evaluated at the measured state and held for a step, so h can dip by O(dt²) where k crosses 0), with h taken
    # as 0 there (the full turn to the side)
    ok = in_range & (h >= -(speed[i] + speed[j]) * dt_s) & (dist > 0.0)
    if not np.any(ok):
        return floor, h_min
    i, j, h, file, e_hat = i[ok], j[ok], np.maximum(h[ok], 0.0), file[ok], e_hat[ok]
    n_hat = gap[ok] / dist[ok][:, None]
    for a, sign in ((i, 1.0), (j, -1.0)):                   # each robot of the pair, its own share
        t_a = np.stack([np.cos(course[a]), np.sin(course[a])], axis=-1)
        k = sign * np.sum(n_hat * t_a, axis=1)
        # in file the offset's share joins: −ê·(ṙ − σū·J·r) = −ρ(σu − ū)·ê·t (ê = 0 at Δr = 0: the worst −1 below)
        along = np.sum(e_hat * t_a, axis=1)
        k = np.where(file, k + np.where(np.any(e_hat != 0.0, axis=1), sign * along, -1.0), k)
        lam = DECAY_TURN_RATES * turn_limit[a]
        need = np.where(k < 0.0, turn_limit[a] * (1.0 - lam * h / (2.0 * speed[a] * np.maximum(-k, 1e-12))),
                        -np.inf)
        need = np.where(need > -turn_limit[a], need, -np.inf)          # at or below −ū: no bound
        np.maximum.at(floor, a, need)
        np.minimum.at(h_min, a, h)
    return floor, h_min


def offsets_spread(pos, centre, turn_limit, side, i, j, near=0.0, tol=1e-9):
    """Per pair (i, j) ‖Δr‖ (r = p − c: each robot's offset from its backup centre), ê = Δr/‖Δr‖ ((0, 0) where
    ‖Δr‖ ≤ near: ‖Δr‖ has a corner at 0, and within a step's reach of it the sign of ê flips from step to step)
    and whether the pair is in file: both back up to the same side at the same ū, so that the two offsets turn
    together at σū and ‖Δr‖ stays as it is while both turn (DSCVF.md 8.7)."""
    r = pos - centre
    d = r[i] - r[j]
    spread = np.hypot(d[:, 0], d[:, 1])
    e_hat = np.where((spread > np.maximum(near, 1e-12))[:, None], d / np.maximum(spread, 1e-300)[:, None], 0.0)
    file = (side[i] == side[j]) & (np.abs(turn_limit[i] - turn_limit[j]) <= tol * np.maximum(turn_limit[i],
                                                                                          turn_limit[j]))
    return spread, e_hat, file


def guard_separation(u, pos, course, speed, turn_limit, safety_radius, cooperative, dt_s, lag_s, sensing_range,
                     side=None, in_file=False):
    """u (N,) moved to the separation floor on each robot's backup side (default: right); returns (u, changed)."""
    n = len(u)
    side = np.full(n, -1.0) if side is None else np.broadcast_to(np.asarray(side, dtype=float), (n,))
    floor, _ = separation_floor(pos, course, speed, turn_limit, safety_radius, cooperative, dt_s, lag_s,
                                sensing_range, side, in_file)
    signed = np.minimum(np.maximum(side * u, floor), turn_limit)
    new_u = side * signed
    return new_u, np.abs(new_u - u) > 1e-12
