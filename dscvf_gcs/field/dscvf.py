"""Distributed Safe Cooperative Vector Field: one vectorised control step for N robots (DSCVF.md sections 1-5).

Read top to bottom, `dscvf_step` does:
 1. Normalise (R2): ξ̃ = ξ/ℓ, f̃ = f/ℓ, ρ̃ = v/(ū·ℓ), r̃ = r/ℓ.
 2. Cooperative field X_P = X_pf + k_c·[0, 0, c_i], c = −L(w − w*)                  (eqs. 4-8, cooperative.py)
 3. Candidate (robot, disc) pairs: static obstacles and sensed robots, cKDTree-culled  (section 4, avoidance.py)
 4. Per pair: φ_j, ∇φ_j and the limit-circle clearances δ±                          (eqs. 9-12, limit_circles.py)
 5. Episodes: start on trigger (δ± ≤ v·dt/ℓ, approaching) or inside Q; latch γ_j and s_j;
    end beyond the level by a margin or when course and X_P recede                      (R5, R6, R8, episodes.py)
 6. Reactive fields X_Rj = s·E∇φ − k_r(φ − γ)∇φ, bumps ⊔ / ⊓                         (eq. 13, R7, R9, reactive.py)
 7. Composite 𝔛 = (Π⊔)·X̂_P + Σ⊓·[X̂_R, 0]; degenerate fallback                        (R10, compose.py)
 8. θ_d = atan2(𝔛_2, 𝔛_1), ẇ = (v/ℓ)·𝔛_3/‖𝔛_12‖ clamped (`abreast`: see _wdot_abreast)  (R11, R12)
 9. u = Sat(k_θ·wrap(θ_d − θ)) or the feed-forward law                               (section 5, heading.py);
    `guard: towers` then keeps a full turn clear of every tower within reach                  (guard.py)
10. w ← w + ẇ·dt in the returned memory (`w_substep_s`: in sub-steps); the caller applies u to its robots.

No loop over robots or pairs: everything is flat numpy arrays (pairs merged with the episode table by integer key).
Options beyond DSCVF.md (defaults off = the paper's, bit for bit): `trigger: relative` judges sensed discs in the
frame moving with them (δ± over a look-ahead, approach / recede on the relative velocity; encounter.py; their
velocities come from Sensed.vel_mps), `gamma_margin_m` triggers against r_Q + m and floors the latched γ there,
`gamma: reachable` latches a tower's γ at that circle as a floor (reactive.py; other robots keep the adaptive latch)
`w_episode: abreast` keeps f(w) abreast of an avoiding robot (_wdot_abreast) and `guard: towers` filters u by the
limit-circle certificate of the towers within reach (guard.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import episodes as ep
from .avoidance import KIND_SENSED, candidate_pairs
from .compose import composite, degenerate_turn_sign, unit_rows
from .cooperative import consensus_term, cooperative_field, path_points
from .encounter import clearance_bound, relative_clearance
from .guard import guard_turn
from .heading import feedforward_law, paper_law, wrap_angle
from .limit_circles import limit_circle_clearance
from .options import FieldOptions
from .reactive import (
    bumps_constant,
    bumps_smooth,
    choose_side,
    exit_level,
    floor_gain,
    level,
    margin_level,
    reactive_field,
    start_gamma,
)
from .separation import backup_sides, guard_separation

FD_STEP_N = 1e-6   # feed-forward finite-difference displacement, normalised units


# ---- inputs -------------------------------------------------------------------------------------------------------
@dataclass
class RobotStates:
    pos_m: np.ndarray            # (N, 2) ENU metres
    course_rad: np.ndarray       # (N,) CCW from east
    speed_mps: np.ndarray        # (N,) ground speed v_i
    turn_limit_rps: np.ndarray   # (N,) ū_i > 0
    safety_radius_m: np.ndarray  # (N,) r_c
    priority: np.ndarray         # (N,) int, unique, in [0, 2^20): identity and the paper rule's index
    path_index: np.ndarray       # (N,) int into the list of paths
    static_safety_radius_m: np.ndarray | None = None   # (N,) r_c against static obstacles (R3); None: safety_radius_m


@dataclass
class Obstacles:
    center_m: np.ndarray         # (M, 2)
    radius_m: np.ndarray         # (M,)

    @classmethod
    def none(cls) -> "Obstacles":
        return cls(np.zeros((0, 2)), np.zeros(0))


@dataclass
class Sensed:
    pos_m: np.ndarray            # (K, 2)
    radius_m: np.ndarray         # (K,) safety radius
    priority: np.ndarray         # (K,) int, unique; equal to robot i's priority = robot i itself
    cooperative: np.ndarray      # (K,) bool
    vel_mps: np.ndarray | None = None   # (K, 2) ground velocity (ENU); None = zeros. Used by `trigger: relative`
    turn_rate_rps: np.ndarray | None = None   # (K,) course rate, CCW positive; None = zeros (`trigger: relative`)

    @classmethod
    def none(cls) -> "Sensed":
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64), np.zeros(0, bool))

    @classmethod
    def from_robots(cls, robots: RobotStates) -> "Sensed":
        """Every controlled robot as a cooperative sensed disc (the usual fleet case), velocity v·(cos θ, sin θ)."""
        return cls(np.asarray(robots.pos_m, float).copy(), np.asarray(robots.safety_radius_m, float).copy(),
                   np.asarray(robots.priority).astype(np.int64), np.ones(len(robots.priority), bool),
                   robot_velocities(robots))


def robot_velocities(robots: RobotStates) -> np.ndarray:
    """(N, 2) ground velocity v_i·(cos θ_i, sin θ_i) of the robots (m/s)."""
    speed = np.asarray(robots.speed_mps, float)
    course = np.asarray(robots.course_rad, float)
    return np.stack([speed * np.cos(course), speed * np.sin(course)], axis=-1)


def _cooperative_robots(robots: RobotStates, sensed: Sensed) -> np.ndarray:
    """(N,) bool: the robots that are sensed as cooperative (commanded by the field: they apply its rules)."""
    prio = np.asarray(robots.priority).astype(np.int64)
    coop_prio = np.asarray(sensed.priority)[np.asarray(sensed.cooperative, bool)]
    return np.isin(prio, coop_prio)


def with_robot_velocities(sensed: Sensed, robots: RobotStates) -> Sensed:
    """`sensed` with the velocity of every entry that is one of `robots` (same priority) set to that robot's
    v·(cos θ, sin θ); other entries keep theirs (zeros if none was given)."""
    k = len(sensed.priority)
    vel = np.zeros((k, 2)) if sensed.vel_mps is None else np.array(sensed.vel_mps, dtype=float)
    prio = np.asarray(robots.priority).astype(np.int64)
    if k and len(prio):
        order = np.argsort(prio)
        at = np.minimum(np.searchsorted(prio[order], sensed.priority), len(prio) - 1)
        found = prio[order][at] == sensed.priority
        vel[found] = robot_velocities(robots)[order[at[found]]]
    return Sensed(sensed.pos_m, sensed.radius_m, sensed.priority, sensed.cooperative, vel, sensed.turn_rate_rps)


@dataclass
class Coordination:
    laplacian: sp.spmatrix       # (N, N), from ring_graph / complete_graph / line_graph / edges_graph
    w_star: np.ndarray           # (N,)
    consensus: np.ndarray | None = None   # optional precomputed c (N,) (a distributed caller: c_i from neighbours)


# ---- controller memory and outputs -------------------------------------------------------------------------------
@dataclass
class FieldMemory:
    w: np.ndarray                                            # (N,) virtual coordinates, never wrapped
    episodes: ep.EpisodeTable = field(default_factory=ep.EpisodeTable)   # latched (γ, s) per active pair

    @classmethod
    def initial(cls, w0: np.ndarray) -> "FieldMemory":
        return cls(np.asarray(w0, dtype=float).copy(), ep.EpisodeTable())

    def select(self, robot_index: np.ndarray, robot_priority: np.ndarray) -> "FieldMemory":
        """The memory of a subset of robots (robot_priority: the priorities of those robots)."""
        return FieldMemory(self.w[np.asarray(robot_index)].copy(), self.episodes.select_robots(robot_priority))


@dataclass
class Commands:
    course_cmd_rad: np.ndarray      # (N,) θ_d
    turn_rate_cmd_rps: np.ndarray   # (N,) u, |u| ≤ ū
    wdot: np.ndarray                # (N,) ẇ used to advance w
    saturated: np.ndarray           # (N,) bool
    avoiding: np.ndarray            # (N,) bool: an active episode, or the tower guard changed u (guard.py)
    gamma: np.ndarray               # (N,) largest latched γ of the active episodes, nan if none
    path_error_m: np.ndarray        # (N,) ‖ξ − f(w)‖
    coordination_error: np.ndarray  # (N,) c_i
    degenerate: np.ndarray          # (N,) bool
    episodes_started: int


# ---- argument checks ---------------------------------------------------------------------------------------------
def _arr(name, value, shape, dtype=float):
    a = np.asarray(value, dtype=dtype)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if dtype is float and not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite (no nan/inf)")
    return a


def _ids(name, value, shape):
    a = np.asarray(value)
    if a.shape != shape or (a.size and not np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name} must be an integer array of shape {shape}, got {a.dtype} {a.shape}")
    a = a.astype(np.int64)
    if a.size and (a.min() < 0 or a.max() >= ep.MAX_ID):
        raise ValueError(f"{name} must be in [0, {ep.MAX_ID}), got {a.min()}..{a.max()}")
    ordered = np.sort(a)
    if np.any(ordered[1:] == ordered[:-1]):
        raise ValueError(f"{name} must be unique (each is one robot's identity)")
    return a


def _check(paths, robots, w_mem, obstacles, sensed, coordination, options, dt_s):
    obstacles = Obstacles.none() if obstacles is None else obstacles
    sensed = Sensed.none() if sensed is None else sensed
    if not isinstance(options, FieldOptions):
        raise ValueError("options must be a FieldOptions")
    if not paths:
        raise ValueError("paths must be a non-empty list of Path objects")
    n = np.asarray(robots.pos_m).shape[0] if np.ndim(robots.pos_m) == 2 else -1
    if n < 0:
        raise ValueError(f"robots.pos_m must have shape (N, 2), got {np.shape(robots.pos_m)}")
    r = RobotStates(
        pos_m=_arr("robots.pos_m", robots.pos_m, (n, 2)),
        course_rad=_arr("robots.course_rad", robots.course_rad, (n,)),
        speed_mps=_arr("robots.speed_mps", robots.speed_mps, (n,)),
        turn_limit_rps=_arr("robots.turn_limit_rps", robots.turn_limit_rps, (n,)),
        safety_radius_m=_arr("robots.safety_radius_m", robots.safety_radius_m, (n,)),
        priority=_ids("robots.priority", robots.priority, (n,)),
        path_index=np.asarray(robots.path_index),
        static_safety_radius_m=None if robots.static_safety_radius_m is None else
        _arr("robots.static_safety_radius_m", robots.static_safety_radius_m, (n,)))
    if np.any(r.turn_limit_rps <= 0):
        raise ValueError("robots.turn_limit_rps must be > 0 (ū from the bank limit, R1)")
    if np.any(r.speed_mps < 0):
        raise ValueError("robots.speed_mps must be >= 0")
    if np.any(r.safety_radius_m < 0):
        raise ValueError("robots.safety_radius_m must be >= 0")
    if r.static_safety_radius_m is not None and np.any(r.static_safety_radius_m < 0):
        raise ValueError("robots.static_safety_radius_m must be >= 0")
    if r.path_index.shape != (n,) or (n and (not np.issubdtype(r.path_index.dtype, np.integer)
                                            or r.path_index.min() < 0 or r.path_index.max() >= len(paths))):
        raise ValueError(f"robots.path_index must be (N,) integers in 0..{len(paths) - 1}")
    w = _arr("w_mem.w", w_mem.w, (n,))
    m = np.shape(obstacles.center_m)[0] if np.ndim(obstacles.center_m) == 2 else -1
    o_center = _arr("obstacles.center_m", obstacles.center_m, (max(m, 0), 2))
    o_radius = _arr("obstacles.radius_m", obstacles.radius_m, (max(m, 0),))
    if np.any(o_radius < 0):
        raise ValueError("obstacles.radius_m must be >= 0")
    k = np.shape(sensed.pos_m)[0] if np.ndim(sensed.pos_m) == 2 else -1
    s = Sensed(pos_m=_arr("sensed.pos_m", sensed.pos_m, (max(k, 0), 2)),
               radius_m=_arr("sensed.radius_m", sensed.radius_m, (max(k, 0),)),
               priority=_ids("sensed.priority", sensed.priority, (max(k, 0),)),
               cooperative=np.asarray(sensed.cooperative, dtype=bool),
               vel_mps=np.zeros((max(k, 0), 2)) if sensed.vel_mps is None else
               _arr("sensed.vel_mps", sensed.vel_mps, (max(k, 0), 2)),
               turn_rate_rps=None if sensed.turn_rate_rps is None else
               _arr("sensed.turn_rate_rps", sensed.turn_rate_rps, (max(k, 0),)))
    if s.cooperative.shape != (max(k, 0),):
        raise ValueError(f"sensed.cooperative must have shape {(max(k, 0),)}, got {s.cooperative.shape}")
    if np.any(s.radius_m < 0):
        raise ValueError("sensed.radius_m must be >= 0")
    if coordination.consensus is None:
        if getattr(coordination.laplacian, "shape", None) != (n, n):
            raise ValueError(f"coordination.laplacian must have shape {(n, n)}, "
                             f"got {getattr(coordination.laplacian, 'shape', None)}")
        _arr("coordination.w_star", coordination.w_star, (n,))
    else:
        _arr("coordination.consensus", coordination.consensus, (n,))
    if not (np.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt_s must be a finite number >= 0, got {dt_s!r}")
    return r, w, Obstacles(o_center, o_radius), s


# ---- the field at a state with fixed episodes --------------------------------------------------------------------
def _path_and_pairs(paths, robots, pos_n, w, c, pairs, options):
    """X_P (N, 3) and the path error (N, 2) (eqs. 4-8), the pair levels φ_j (P,) and ∇φ_j (P, 2), and f̃′(w) (N, 2)."""
    f_n, df_n = path_points(paths, robots.path_index, w, options.length_scale_m)
    xp, err = cooperative_field(pos_n, f_n, df_n, c, options)
    phi, grad = level(pos_n[pairs.robot], pairs.center_n, pairs.repulsive_n)
    return xp, err, phi, grad, df_n


def _field(paths, robots, pos_n, w, c, pairs, act, gamma, side, options, pre=None):
    """𝔛 (N, 3), X_P (N, 3) and the path error (N, 2) at (pos_n, w) with the episodes fixed."""
    xp, err, phi, grad, _ = pre or _path_and_pairs(paths, robots, pos_n, w, c, pairs, options)
    k_r, level_gamma, floor_only = options.k_r, gamma[act], False
    if options.gamma == "reachable":         # a lone tower episode: its floor, the push sized to the turn (reactive.py)
        robot = pairs.robot[act]
        floor_only = _reachable(options, pairs)[act] & (np.bincount(robot, minlength=len(pos_n))[robot] == 1)
        level_gamma = np.where(floor_only, _floor_level(options, pairs)[act], level_gamma)
        rho_n = robots.speed_mps[robot] / robots.turn_limit_rps[robot] / options.length_scale_m
        k_r = np.where(floor_only, floor_gain(options.k_r, level_gamma, pairs.repulsive_n[act], rho_n), k_r)
    xr = reactive_field(phi[act], grad[act], level_gamma, side[act], k_r, options.reactive,  # eq. 13, R7
                        floor_only=floor_only)
    if options.bump == "constant":
        cup, cap = bumps_constant(phi[act], options.bump_a, options.bump_b)      # R9
    else:
        cup, cap = bumps_smooth(phi[act], gamma[act], pairs.repulsive_n[act], options.exit_margin,
                                options.bump_smooth_l)
    x = composite(unit_rows(xp), pairs.robot[act], cup, cap, unit_rows(xr))     # R10
    return x, xp, err


def _reachable(options, pairs) -> np.ndarray:
    """Per pair: flown with `gamma: reachable` (static obstacles; sensed discs keep the adaptive latch)."""
    return (pairs.kind != KIND_SENSED) & (options.gamma == "reachable")


def _floor_level(options, pairs) -> np.ndarray:
    """Per pair: `reachable`'s floor, φ on the circle r_Q + gamma_margin_m (0: Q itself)."""
    return margin_level(pairs.repulsive_n, options.gamma_margin_m / options.length_scale_m)


def _other_clearance(robot, delta, n):
    """Per pair: min δ over the same robot's other candidate pairs (inf if none) — the R8 tie rule."""
    m1 = np.full(n, np.inf)
    np.minimum.at(m1, robot, delta)
    at_min = delta == m1[robot]
    count = np.bincount(robot, weights=at_min.astype(float), minlength=n)
    m2 = np.full(n, np.inf)
    np.minimum.at(m2, robot[~at_min], delta[~at_min])
    return np.where(at_min & (count[robot] == 1), m2[robot], m1[robot])


def _new_sides(pairs, dplus, dminus, candidates, n):
    side = choose_side(dplus, dminus, np.inf, np.inf)
    tie = candidates & (np.abs(dplus - dminus) <= 1e-9)
    if np.any(tie):
        side = choose_side(dplus, dminus, _other_clearance(pairs.robot, dplus, n),
                           _other_clearance(pairs.robot, dminus, n))
    return np.where(pairs.forced_side != 0, pairs.forced_side, side)


# ---- the step ----------------------------------------------------------------------------------------------------
def dscvf_step(paths, robots: RobotStates, w_mem: FieldMemory, obstacles: Obstacles, sensed: Sensed,
               coordination: Coordination, options: FieldOptions, dt_s: float):
    """One control step for all robots. Returns (Commands, the updated FieldMemory)."""
    robots, w, obstacles, sensed = _check(paths, robots, w_mem, obstacles, sensed, coordination, options, dt_s)
    n = len(w)
    if n == 0:
        empty = np.zeros(0)
        return Commands(empty, empty, empty, empty.astype(bool), empty.astype(bool), empty, empty, empty,
                        empty.astype(bool), 0), FieldMemory(empty, ep.EpisodeTable())
    scale = options.length_scale_m
    # 1. normalise (R2)
    pos_n = robots.pos_m / scale
    rho_n = robots.speed_mps / robots.turn_limit_rps / scale
    rc_n = robots.safety_radius_m / scale
    rc_static_n = rc_n if robots.static_safety_radius_m is None else robots.static_safety_radius_m / scale
    v_n = robots.speed_mps / scale
    heading = np.stack([np.cos(robots.course_rad), np.sin(robots.course_rad)], axis=1)
    # 2. consensus (section 1) and 3. candidate pairs (section 4)
    c = consensus_term(w, coordination)
    relative = options.trigger == "relative"
    lookahead_s = 2.0 * np.pi * options.trigger_horizon_turns / robots.turn_limit_rps + dt_s if relative else None
    pairs = candidate_pairs(pos_n, rho_n, rc_n, v_n * dt_s, robots.priority, obstacles, sensed, w_mem.episodes, options,
                            lookahead_s, rc_static_n)
    r = pairs.robot
    # 4. pair geometry at the measured state (the trigger against r_Q + gamma_margin_m/ℓ, reactive.py)
    pre = _path_and_pairs(paths, robots, pos_n, w, c, pairs, options)
    xp, _, phi, grad, df_n = pre
    margin = options.gamma_margin_m / scale
    dplus, dminus = limit_circle_clearance(pos_n[r], robots.course_rad[r], rho_n[r], pairs.center_n,
                                           pairs.repulsive_n + margin)
    radial = np.sum(grad * heading[r], axis=1)
    field_away = np.sum(grad * xp[r, :2], axis=1) >= 0.0
    reach_step_n = v_n[r] * dt_s          # sampled trigger: fire one step early (distance flown in dt)
    was, gamma_prev, side_prev = w_mem.episodes.lookup(pairs.code)
    also_fires = False
    if relative:                           # R4 still fires as well: the relative test only ever adds (encounter.py)
        also_fires = (dplus <= reach_step_n) & (dminus <= reach_step_n)
        dplus, dminus, radial, field_away, reach_step_n = _relative_encounters(
            pairs, robots, pos_n, rho_n, v_n, heading, xp, grad, margin, options, dt_s, was,
            (dplus, dminus, radial, field_away, reach_step_n), sensed.turn_rate_rps)
    # 5. episodes (R5, R6, R8)
    inside_q = phi <= 0.0
    gamma_fixed = options.gamma_fixed
    trigger = (dplus <= reach_step_n) & (dminus <= reach_step_n) | also_fires if gamma_fixed is None \
        else phi <= gamma_fixed
    floor = margin_level(pairs.repulsive_n, margin) if margin > 0 else 0.0
    if options.gamma in ("adaptive", "reachable"):
        continuing = gamma_prev
    else:
        continuing = start_gamma(phi, options.gamma, floor)
    new_gamma = start_gamma(phi, options.gamma, floor)
    exit_phi = exit_level(gamma_prev, pairs.repulsive_n, options.exit_margin)
    if options.gamma == "reachable":
        # every pair latches the paper's level (R5); a tower episode that is its robot's only one flies its floor
        # instead (_field), and then leaves on the floor's level exit, only while receding (reactive.py)
        lone = _reachable(options, pairs) & (np.bincount(r[was], minlength=n)[r] <= 1)
        floor_exit = np.where(radial > 0.0, exit_level(floor, pairs.repulsive_n, options.exit_margin), np.inf)
        exit_phi = np.where(lone, floor_exit, exit_phi)
    new_side = _new_sides(pairs, dplus, dminus, ~was, n)
    active, gamma, side, started, ended = ep.update(
        was, gamma_prev, side_prev, phi, inside_q, trigger, radial < 0.0, radial > 0.0,
        field_away, new_gamma, new_side, continuing, exit_phi, pairs.kind == KIND_SENSED)
    table = ep.EpisodeTable(pairs.code[active], gamma[active], side[active])
    act = np.flatnonzero(active)
    # 6-7. reactive fields, bumps and the composite (eq. 13, R7, R9, R10)
    x, xp, err = _field(paths, robots, pos_n, w, c, pairs, act, gamma, side, options, pre)
    # 8. desired course and ẇ (R11, R12), with the degenerate fallback
    norm12 = np.hypot(x[:, 0], x[:, 1])
    degenerate = norm12 < options.degenerate_eps
    course_cmd = np.where(degenerate, robots.course_rad, np.arctan2(x[:, 1], x[:, 0]))
    avoiding = np.bincount(r[act], minlength=n) > 0
    wdot = _wdot(x, err, df_n, c, heading, v_n, avoiding, options)
    w_next = _integrate_w(w, wdot, c, dt_s, paths, robots, pos_n, coordination, pairs, act, gamma, side, heading,
                          v_n, avoiding, options, phi, grad)
    # 9. heading law (section 5); θ̇_d along the w-rate the step integrated: where the step stopped at ẇ's zero
    # (step 10) the ẇ at its start is no rate w flies, and ∂θ_d/∂w grows without bound as ‖X_P12‖ → 0
    wdot_flown = (w_next - w) / dt_s if dt_s > 0 else wdot
    if options.law == "paper":
        u, saturated = paper_law(course_cmd, robots.course_rad, options.k_theta, robots.turn_limit_rps)
    else:
        rate = _course_rate(paths, robots, pos_n, w, c, pairs, act, gamma, side, options, heading, v_n, wdot_flown,
                            course_cmd, degenerate)
        switched = np.bincount(r, weights=(started | ended).astype(float), minlength=n) > 0
        rate = np.where(switched, 0.0, rate)    # a constant-bump switch is a jump: no feed-forward
        u, saturated = feedforward_law(course_cmd, rate, robots.course_rad, options.k_theta, robots.turn_limit_rps)
    if np.any(degenerate):
        sign = degenerate_turn_sign(n, r[act], dplus[act], dminus[act])
        u = np.where(degenerate, sign * robots.turn_limit_rps, u)
        saturated = saturated | degenerate
    if options.guard in ("aircraft", "towers+aircraft"):
        # the pair margin carries the lag (separation_lag_s): the certificate takes the r_c given against static
        # obstacles, which a caller with a lag-margin radius sets to the true r_c (station/laws.py)
        side = backup_sides(np.array([p.turning_sign() for p in paths])[robots.path_index])
        u, changed = guard_separation(u, pos_n, robots.course_rad, v_n, robots.turn_limit_rps, rc_static_n,
                                      _cooperative_robots(robots, sensed), dt_s, options.separation_lag_s,
                                      options.sensing_range_m / scale, side, options.separation_in_file)
        saturated = saturated | (changed & (np.abs(u) >= robots.turn_limit_rps))
        avoiding = avoiding | changed
    if options.guard in ("towers", "towers+aircraft"):
        towers = np.flatnonzero(pairs.kind != KIND_SENSED)      # every tower within reach (candidate_pairs)
        if len(towers):
            # the roll-in of the guard's full turn: each tower's radius grown by v·tower_lag_s (section 8.4)
            grown = pairs.repulsive_n[towers] + v_n[r[towers]] * options.tower_lag_s
            u, changed = guard_turn(u, pos_n, robots.course_rad, v_n, robots.turn_limit_rps, r[towers],
                                    pairs.center_n[towers], grown, dt_s)
            saturated = saturated | (changed & (np.abs(u) >= robots.turn_limit_rps))
            avoiding = avoiding | changed          # the guard turned it away from a tower: it is avoiding
    # outputs and 10. w ← w + ẇ·dt
    gamma_max = np.full(n, -np.inf)
    np.maximum.at(gamma_max, r[act], gamma[act])
    commands = Commands(
        course_cmd_rad=course_cmd, turn_rate_cmd_rps=u, wdot=wdot, saturated=saturated,
        avoiding=avoiding,
        gamma=np.where(np.isfinite(gamma_max), gamma_max, np.nan),
        path_error_m=np.hypot(err[:, 0], err[:, 1]) * scale, coordination_error=np.asarray(c, dtype=float),
        degenerate=degenerate, episodes_started=int(np.count_nonzero(started)))
    return commands, FieldMemory(w_next, table)


def _wdot(x, err, df_n, c, heading, v_n, avoiding, options):
    """Step 8's ẇ = (v/ℓ)·𝔛_3/‖𝔛_12‖ (R11; 0 where degenerate), `abreast` for the avoiding robots, clamped."""
    norm12 = np.hypot(x[:, 0], x[:, 1])
    wdot = np.where(norm12 < options.degenerate_eps, 0.0,
                    v_n * x[:, 2] / np.maximum(norm12, options.degenerate_eps))
    if options.w_episode == "abreast" and np.any(avoiding):
        wdot = np.where(avoiding, _wdot_abreast(err, df_n, c, heading, v_n, options), wdot)
    return np.clip(wdot, -options.wdot_max, options.wdot_max)


def _integrate_w(w, wdot, c, dt_s, paths, robots, pos_n, coordination, pairs, act, gamma, side, heading, v_n,
                 avoiding, options, phi, grad):
    """10. w + ẇ·dt, in sub-steps of at most `w_substep_s` with ẇ re-evaluated at the step's state (the robots where
    they were measured, which ends the interval dt, so the pairs' φ_j and ∇φ_j are the step's; the step's
    episodes): only X_P is evaluated again, at each sub-step's w. Explicit Euler on w is stable only while
    dt·|∂ẇ/∂w| < 2, |∂ẇ/∂w| = (v/ℓ)·k·‖f̃′‖²/‖X_P12‖ (the virtual point's own convergence onto the robot's
    projection, eqs. 4-8): near the path (‖X_P12‖ ≈ ‖f̃′‖) at the UAV gains (k = 2, ℓ = 50 m, 22 m/s on a 250 m
    circle) dt < 0.45 s, but far off it with a consensus term k_c·c ≪ −1 the equilibrium X_P3 = 0 has ‖X_P12‖ ~ 1
    and dt < 0.1 s: Euler then overshoots it every step and w flips back and forth. So every (sub-)step is checked
    with ẇ at its end: where ẇ changed sign the continuous ẇ crossed zero within it and the step stops at the
    (linearly interpolated) zero, as the solution of R11 does (DSCVF.md section 8.6)."""
    steps = max(int(np.ceil(dt_s / options.w_substep_s)) if np.isfinite(options.w_substep_s) else 1, 1)
    h_s = dt_s / steps

    def rate(w_at, c_at):
        f_n, df_n = path_points(paths, robots.path_index, w_at, options.length_scale_m)
        xp, err = cooperative_field(pos_n, f_n, df_n, c_at, options)
        x, _, _ = _field(paths, robots, pos_n, w_at, c_at, pairs, act, gamma, side, options,
                         (xp, err, phi, grad, df_n))
        return _wdot(x, err, df_n, c_at, heading, v_n, avoiding, options)

    w_next = w
    for k in range(steps):
        # a sub-step's ẇ with the consensus of its start (k = 0: the step's own, ẇ as given); its end is checked
        # with the same c, so the check depends on each robot's own w only (separable, as the step)
        c_k = c if k == 0 else consensus_term(w_next, coordination)
        wdot_k = wdot if k == 0 else rate(w_next, c_k)
        wdot_end = rate(w_next + wdot_k * h_s, c_k)
        crossed = wdot_k * wdot_end < 0.0
        share = np.where(crossed, wdot_k / np.where(crossed, wdot_k - wdot_end, 1.0), 1.0)
        w_next = w_next + wdot_k * h_s * share
    return w_next


def _wdot_abreast(e, df_n, c, heading, v_n, options):
    """`w_episode: abreast`: ẇ = (v/ℓ)·(cos χ + k1·e1·f̃1′ + k2·e2·f̃2′ + k_c·c)/‖f̃′‖, with χ the angle between the
    course and the path's tangent at w and e = ξ̃ − f̃(w). It is X_P's own w-rate near the path (eqs. 4-8: X_P3 over
    ‖X_P12‖ ≈ ‖f̃′‖) with the 1 (the robot on its path, flying along it) replaced by cos χ: f(w) stays abreast of
    the robot while it goes round a disc, and the consensus still acts. R10 gives the reactive field a zero
    w-component, so w crawls at ⊔ = a of X_P's rate (and stops inside Q) while the robot flies on; its neighbours
    are then held back by the consensus, and it comes out of the episode with f(w) behind it. e and f̃′ are the step's
    own (_path_and_pairs)."""
    norm = np.maximum(np.hypot(df_n[:, 0], df_n[:, 1]), 1e-12)
    along = np.sum(heading * df_n, axis=1) / norm
    return v_n * (along + options.k1 * e[:, 0] * df_n[:, 0] + options.k2 * e[:, 1] * df_n[:, 1]
                  + options.k_c * c) / norm


def _relative_encounters(pairs, robots, pos_n, rho_n, v_n, heading, xp, grad, margin, options, dt_s, was, static,
                         turn_rate_rps=None):
    """`trigger: relative`: the sensed pairs' δ±, approach / recede gates and step slack in the frame moving with
    the disc (encounter.py). Obstacle pairs keep R4 (static). Returns (δ+, δ−, radial, field_away, step).
    The sampled δ±_rel is computed only where it can matter — active episodes, pairs inside Q, and approaching pairs
    whose cheap lower bound (clearance_bound) would let both turns trigger; elsewhere that lower bound stands in: it
    cannot fire the trigger, the degenerate fallback reads active pairs only, and the R8 tie rule then sees a
    conservative clearance for such a disc."""
    dplus, dminus, radial, field_away, step_n = (np.array(a, copy=True) for a in static)
    mv = np.flatnonzero(pairs.kind == KIND_SENSED)
    if len(mv) == 0:
        return dplus, dminus, radial, field_away, step_n
    r = pairs.robot[mv]
    vel = pairs.vel_n[mv]
    rel_vel = v_n[r, None] * heading[r] - vel                          # ξ̇_i − v_j: approaching when ∇φ·it < 0
    rel_field = v_n[r, None] * unit_rows(xp[r, :2]) - vel              # flying X_P, seen from the disc (R6)
    radial[mv] = np.sum(grad[mv] * rel_vel, axis=1)
    field_away[mv] = np.sum(grad[mv] * rel_field, axis=1) >= 0.0
    step_n[mv] = (v_n[r] + np.hypot(vel[:, 0], vel[:, 1])) * dt_s      # the gap can close this much in one step
    repulsive = pairs.repulsive_n[mv] + margin
    turn = None if turn_rate_rps is None else turn_rate_rps[pairs.target[mv]]
    args = (pos_n[r], robots.course_rad[r], rho_n[r], v_n[r], pairs.center_n[mv], vel, repulsive,
            options.trigger_horizon_turns)
    lb_plus, lb_minus = clearance_bound(*args, disc_turn_rps=turn)
    dplus[mv], dminus[mv] = lb_plus, lb_minus
    inside_q = np.sum(grad[mv] ** 2, axis=1) <= 4.0 * pairs.repulsive_n[mv] ** 2      # ‖∇φ/2‖ ≤ r_Q: a start (R8)
    could_fire = (radial[mv] < 0.0) & (lb_plus <= step_n[mv]) & (lb_minus <= step_n[mv])
    need = np.flatnonzero(was[mv] | inside_q | could_fire)
    if len(need):
        dplus[mv[need]], dminus[mv[need]] = relative_clearance(*(a[need] for a in args[:-1]), args[-1],
                                                               disc_turn_rps=None if turn is None else turn[need])
    return dplus, dminus, radial, field_away, step_n


def _course_rate(paths, robots, pos_n, w, c, pairs, act, gamma, side, options, heading, v_n, wdot, course_cmd,
                 degenerate):
    """θ̇_d by a forward difference of θ_d along (v·(cos θ, sin θ), ẇ), episodes and c held (section 5)."""
    h_s = FD_STEP_N / np.maximum(np.hypot(v_n, wdot), 1e-9)
    pos_h = pos_n + (h_s * v_n)[:, None] * heading
    x_h, *_ = _field(paths, robots, pos_h, w + h_s * wdot, c, pairs, act, gamma, side, options)
    ok = ~degenerate & (np.hypot(x_h[:, 0], x_h[:, 1]) >= options.degenerate_eps)
    rate = wrap_angle(np.arctan2(x_h[:, 1], x_h[:, 0]) - course_cmd) / h_s
    return np.where(ok, rate, 0.0)
