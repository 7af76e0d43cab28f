"""What every baseline shares: the cooperative GVF, the turn-rate clip, disc pairs and the Commands it returns.

Every baseline is a controller with exactly `dscvf_step`'s signature
`(paths, robots, memory, obstacles, sensed, coordination, options, dt_s) -> (Commands, memory)`; its memory has a
`.w` (integrated with the cooperative field, R11, so coordination can be compared) and `demand_rps`, the turn rate it
asked for before the clip at ū (the benchmark reports the demanded-but-clipped part).
Units: the field math is in normalised units (÷ℓ, R2), as in `dscvf_gcs.field`; discs and turns are in metres.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from dscvf_gcs.field import Commands, wrap_angle
from dscvf_gcs.field.cooperative import consensus_term, cooperative_field, path_points
from dscvf_gcs.field.guard import arc_step

ROBOT_DISC_OFFSET = 1 << 20     # disc ids: obstacles 0..M−1, sensed robots ROBOT_DISC_OFFSET + priority


@dataclass
class BaselineMemory:
    w: np.ndarray                                     # (N,) virtual coordinates, never wrapped
    demand_rps: np.ndarray | None = None              # (N,) turn rate demanded last step (before the clip)
    state: dict = field(default_factory=dict)         # the baseline's own latched state

    @classmethod
    def adopt(cls, memory) -> "BaselineMemory":
        """The baseline's memory from whatever the caller passed first (e.g. a FieldMemory from sim.kinematic)."""
        if isinstance(memory, cls):
            return memory
        return cls(np.asarray(memory.w, dtype=float).copy())


@dataclass
class Cooperative:
    """The cooperative GVF at the measured state (DSCVF.md section 1, R11, R12), normalised units."""
    xp: np.ndarray          # (N, 3) X_P
    course_cmd_rad: np.ndarray
    wdot: np.ndarray        # (N,) (v/ℓ)·X_P3/‖X_P12‖, clamped (R11)
    path_error_m: np.ndarray
    c: np.ndarray           # consensus term c_i
    degenerate: np.ndarray


def cooperative(paths, robots, w, coordination, options) -> Cooperative:
    c = consensus_term(w, coordination)
    f_n, df_n = path_points(paths, np.asarray(robots.path_index), w, options.length_scale_m)
    pos_n = np.asarray(robots.pos_m, dtype=float) / options.length_scale_m
    xp, err = cooperative_field(pos_n, f_n, df_n, c, options)
    norm12 = np.hypot(xp[:, 0], xp[:, 1])
    degenerate = norm12 < options.degenerate_eps
    course = np.where(degenerate, robots.course_rad, np.arctan2(xp[:, 1], xp[:, 0]))
    v_n = np.asarray(robots.speed_mps, dtype=float) / options.length_scale_m
    wdot = np.clip(np.where(degenerate, 0.0, v_n * xp[:, 2] / np.maximum(norm12, options.degenerate_eps)),
                   -options.wdot_max, options.wdot_max)
    return Cooperative(xp, course, wdot, np.hypot(err[:, 0], err[:, 1]) * options.length_scale_m, c, degenerate)


def course_demand(course_cmd_rad, course_rad, k_theta):
    """The paper law's turn-rate demand k_θ·wrap(θ_d − θ) before saturation (section 5)."""
    return k_theta * wrap_angle(np.asarray(course_cmd_rad) - np.asarray(course_rad))


def clip_turn(demand_rps, turn_limit_rps):
    """(u, saturated): every baseline gets the same limit ū; a demand beyond it is clipped (and counted)."""
    u = np.clip(demand_rps, -turn_limit_rps, turn_limit_rps)
    return u, np.abs(demand_rps) > turn_limit_rps


@dataclass
class Discs:
    """Candidate (robot, disc) pairs, flat arrays, metres: the robot index, the disc centre, r_Q and its id."""
    robot: np.ndarray
    center_m: np.ndarray
    repulsive_m: np.ndarray
    disc_id: np.ndarray

    @property
    def code(self) -> np.ndarray:
        """A unique int64 per (robot, disc) (robot index × 2^21 + disc id)."""
        return self.robot.astype(np.int64) * (2 * ROBOT_DISC_OFFSET) + self.disc_id


def _near(pos_m, centers_m, reach_m):
    if len(centers_m) == 0 or len(pos_m) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    m = cKDTree(pos_m).sparse_distance_matrix(cKDTree(centers_m), reach_m, output_type="ndarray")
    return m["i"].astype(np.int64), m["j"].astype(np.int64)


def disc_pairs(robots, obstacles, sensed, options, reach_m: float, rule: str) -> Discs:
    """Static obstacles (r_Q = k_s·r_j + r_c, R3) and sensed robots (r_Q = k_s·(r_ci + r_cj), section 4) whose r_Q
    edge is within ``reach_m`` of a robot. ``rule``: `paper` (yield to lower priorities; non-cooperative discs are
    avoided by everybody), `symmetric` (every other robot), `off` (static obstacles only)."""
    pos = np.asarray(robots.pos_m, dtype=float)
    r_c = np.asarray(robots.safety_radius_m, dtype=float)
    o_c = np.asarray(obstacles.center_m, dtype=float).reshape(-1, 2)
    o_r = np.asarray(obstacles.radius_m, dtype=float).reshape(-1)
    parts = []
    if o_r.size:
        i, j = _near(pos, o_c, reach_m + float(options.k_s * o_r.max() + r_c.max()))
        r_q = options.k_s * o_r[j] + r_c[i]
        keep = np.linalg.norm(pos[i] - o_c[j], axis=1) - r_q <= reach_m
        parts.append((i[keep], o_c[j[keep]], r_q[keep], j[keep]))
    s_pos = np.asarray(sensed.pos_m, dtype=float).reshape(-1, 2)
    if rule != "off" and len(s_pos):
        s_r = np.asarray(sensed.radius_m, dtype=float)
        s_pri = np.asarray(sensed.priority, dtype=np.int64)
        coop = np.asarray(sensed.cooperative, dtype=bool)
        i, k = _near(pos, s_pos, reach_m + float(options.k_s * (r_c.max() + s_r.max())))
        pri = np.asarray(robots.priority, dtype=np.int64)[i]
        allowed = s_pri[k] != pri
        if rule == "paper":
            allowed &= (s_pri[k] < pri) | ~coop[k]
        r_q = options.k_s * (r_c[i] + s_r[k])
        allowed &= np.linalg.norm(pos[i] - s_pos[k], axis=1) - r_q <= reach_m
        parts.append((i[allowed], s_pos[k[allowed]], r_q[allowed], ROBOT_DISC_OFFSET + s_pri[k[allowed]]))
    if not parts:
        return Discs(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int64))
    return Discs(*(np.concatenate(x) for x in zip(*parts)))


def commands(course_cmd_rad, u, saturated, coop: Cooperative, wdot, avoiding=None, gamma=None, episodes=0):
    """The shared Commands dataclass; fields that do not apply are False / nan / 0."""
    n = len(u)
    return Commands(
        course_cmd_rad=np.asarray(course_cmd_rad, dtype=float), turn_rate_cmd_rps=np.asarray(u, dtype=float),
        wdot=np.asarray(wdot, dtype=float), saturated=np.asarray(saturated, dtype=bool),
        avoiding=np.zeros(n, bool) if avoiding is None else np.asarray(avoiding, dtype=bool),
        gamma=np.full(n, np.nan) if gamma is None else np.asarray(gamma, dtype=float),
        path_error_m=coop.path_error_m, coordination_error=np.asarray(coop.c, dtype=float),
        degenerate=coop.degenerate, episodes_started=int(episodes))


def next_state(pos_m, course_rad, speed_mps, turn_rate_rps, dt_s):
    """Exact arc over dt with u held (the same motion as sim.kinematic.arc_step); broadcasts over candidates."""
    return arc_step(pos_m, course_rad, speed_mps, turn_rate_rps, dt_s)


def lookup(sorted_codes, values, codes, missing):
    """values[k] where sorted_codes[k] == codes, else ``missing`` (sparse latched state by pair code)."""
    if len(sorted_codes) == 0:
        return np.full(len(codes), missing, dtype=float), np.zeros(len(codes), bool)
    k = np.clip(np.searchsorted(sorted_codes, codes), 0, len(sorted_codes) - 1)
    hit = sorted_codes[k] == codes
    return np.where(hit, values[k], missing), hit
