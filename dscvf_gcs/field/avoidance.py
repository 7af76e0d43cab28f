"""Candidate (robot, disc) pairs for avoidance (DSCVF.md sections 2 and 4), culled with cKDTree.

A pair can start an episode only within its reach d ≤ max(2ρ_i + r_Q + v·dt/ℓ, √(γ_fixed + r_Q²)) (both limit circles
must touch the inflated disc, or the robot enters a fixed R_j), so only pairs within reach are candidates; pairs
of active episodes are always kept (their episode is ended by its own test, not by culling). The per-pair test
is exact, so the pair set of robot i does not depend on the rest of the fleet.

Discs: static obstacles (r_Q = k_s·r_j + r_ci, R3) and sensed moving discs at their current position
(r_Q = k_s·(r_ci + r_cj)) within ``sensing_range_m``. Rules for sensed cooperative robots (section 4):
`paper` — a robot avoids those with a lower priority (the lowest never yields); `symmetric` — everybody avoids
everybody, side fixed to s = +1 (circulate counter-clockwise around the other = turn right; a head-on pair passes
left-to-left, rules of the air); `off` — no sensed discs at all. Non-cooperative discs are avoided by all
(unless `off`) with the δ side rule. A sensed entry with the robot's own priority is the robot itself.
The obstacle tree is cached on the Obstacles object, keyed by the centres' bytes and ℓ.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from . import episodes as ep

KIND_OBSTACLE = 0
KIND_SENSED = 1


@dataclass
class PairSet:
    robot: np.ndarray        # (P,) robot index
    kind: np.ndarray         # (P,) KIND_OBSTACLE | KIND_SENSED
    target: np.ndarray       # (P,) index into obstacles or sensed
    center_n: np.ndarray     # (P, 2) disc centre, normalised
    repulsive_n: np.ndarray  # (P,) r_Q, normalised
    code: np.ndarray         # (P,) episode key, sorted unique
    forced_side: np.ndarray  # (P,) +1 where the symmetric rule fixes the side, else 0


def _empty_pairs() -> PairSet:
    none = np.zeros(0, np.int64)
    return PairSet(none, none, none, np.zeros((0, 2)), np.zeros(0), none, np.zeros(0))


def obstacle_tree(obstacles, scale_m: float) -> cKDTree:
    """cKDTree of the normalised obstacle centres, built once per obstacle set (memo on the object)."""
    tag = (scale_m, obstacles.center_m.tobytes())
    cached = getattr(obstacles, "_tree_memo", None)
    if cached is None or cached[0] != tag:
        cached = (tag, cKDTree(obstacles.center_m / scale_m))
        object.__setattr__(obstacles, "_tree_memo", cached)
    return cached[1]


def _pairs_within(robot_tree: cKDTree, other_tree: cKDTree, max_dist: float):
    if not np.isfinite(max_dist) or max_dist <= 0 or other_tree.n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    found = robot_tree.sparse_distance_matrix(other_tree, max_dist, output_type="ndarray")
    return found["i"].astype(np.int64), found["j"].astype(np.int64)


def _reach(rho_n, repulsive_n, gamma_fixed, step_n):
    reach = 2.0 * rho_n + repulsive_n + step_n
    if gamma_fixed is not None:
        reach = np.maximum(reach, np.sqrt(gamma_fixed + repulsive_n ** 2))
    return reach * (1.0 + 1e-9) + 1e-12


def _sensed_allowed(robot_priority, sensed_priority, cooperative, mode):
    not_self = sensed_priority != robot_priority
    if mode == "off":
        return np.zeros(len(not_self), bool)
    if mode == "symmetric":
        return not_self
    return not_self & (~cooperative | (sensed_priority < robot_priority))


def candidate_pairs(pos_n, rho_n, rc_n, step_n, robot_priority, obstacles, sensed, table, options) -> PairSet:
    """Pairs within reach (step_n: distance flown per step, normalised) plus the active episodes' pairs."""
    scale = options.length_scale_m
    gamma_fixed = options.gamma_fixed
    n = len(pos_n)
    robot_tree = cKDTree(pos_n)
    obs_center_n = obstacles.center_m / scale
    obs_rq_base = options.k_s * obstacles.radius_m / scale
    sen_pos_n = sensed.pos_m / scale
    sen_rc_n = sensed.radius_m / scale

    # static obstacles within reach (R3 radii)
    ri, oj = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if len(obs_center_n):
        max_reach = float(np.max(_reach(rho_n.max(), obs_rq_base.max() + rc_n.max(), gamma_fixed, step_n.max())))
        ri, oj = _pairs_within(robot_tree, obstacle_tree(obstacles, scale), max_reach)
    # sensed discs within reach and sensing range
    si, sj = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if len(sen_pos_n) and options.avoidance != "off":
        rq_max = options.k_s * (rc_n.max() + sen_rc_n.max())
        max_dist = min(float(np.max(_reach(rho_n.max(), rq_max, gamma_fixed, step_n.max()))), options.sensing_range_m / scale)
        si, sj = _pairs_within(robot_tree, cKDTree(sen_pos_n), max_dist)

    if len(ri) == 0 and len(si) == 0 and len(table) == 0:
        return _empty_pairs()
    # active episodes are always candidates (mapped back to this step's indices)
    e_robot, e_kind, e_target = ep.decode(table.code)
    order = np.argsort(robot_priority)
    at = np.minimum(np.searchsorted(robot_priority[order], e_robot), n - 1)
    e_ok = robot_priority[order][at] == e_robot
    e_idx = order[at]
    e_obs = e_ok & (e_kind == KIND_OBSTACLE) & (e_target < len(obs_center_n))
    e_sen = e_ok & (e_kind == KIND_SENSED)
    s_idx = np.zeros(int(e_sen.sum()), np.int64)
    if len(sen_pos_n) and e_sen.any():
        s_order = np.argsort(sensed.priority)
        s_at = np.minimum(np.searchsorted(sensed.priority[s_order], e_target[e_sen]), len(s_order) - 1)
        s_found = sensed.priority[s_order][s_at] == e_target[e_sen]
        s_idx = s_order[s_at]
        keep = np.flatnonzero(e_sen)[s_found]
        e_sen = np.zeros_like(e_sen)
        e_sen[keep] = True
        s_idx = s_idx[s_found]
    else:
        e_sen[:] = False

    robot = np.concatenate([ri, e_idx[e_obs], si, e_idx[e_sen]])
    kind = np.concatenate([np.zeros(len(ri) + int(e_obs.sum()), np.int64),
                           np.ones(len(si) + int(e_sen.sum()), np.int64)])
    target = np.concatenate([oj, e_target[e_obs], sj, s_idx]).astype(np.int64)
    is_obs = kind == KIND_OBSTACLE
    t_obs = np.where(is_obs, target, 0)
    t_sen = np.where(is_obs, 0, target)

    center_n = np.where(is_obs[:, None], obs_center_n[t_obs] if len(obs_center_n) else 0.0,
                        sen_pos_n[t_sen] if len(sen_pos_n) else 0.0)
    repulsive_n = np.where(is_obs, (obs_rq_base[t_obs] if len(obs_center_n) else 0.0) + rc_n[robot],
                           options.k_s * (rc_n[robot] + (sen_rc_n[t_sen] if len(sen_pos_n) else 0.0)))
    rel = pos_n[robot] - center_n
    dist_n = np.hypot(rel[:, 0], rel[:, 1])
    # exact per-pair tests: reach (new pairs only), sensing range and the avoidance rule (sensed pairs)
    n_new_obs = len(ri)
    keep = np.ones(len(robot), bool)
    keep[:n_new_obs] = dist_n[:n_new_obs] <= _reach(rho_n[ri], repulsive_n[:n_new_obs], gamma_fixed, step_n[ri])
    new_sen = np.zeros(len(robot), bool)
    new_sen[n_new_obs + int(e_obs.sum()):n_new_obs + int(e_obs.sum()) + len(si)] = True
    keep &= ~new_sen | (dist_n <= _reach(rho_n[robot], repulsive_n, gamma_fixed, step_n[robot]))
    if len(sen_pos_n):
        sen_prio = sensed.priority[t_sen]
        coop = sensed.cooperative[t_sen]
        allowed = _sensed_allowed(robot_priority[robot], sen_prio, coop, options.avoidance)
        in_range = dist_n <= options.sensing_range_m / scale
        keep &= is_obs | (allowed & in_range)
        target_id = np.where(is_obs, target, sen_prio)
        forced = np.where(~is_obs & coop & (options.avoidance == "symmetric"), 1.0, 0.0)
    else:
        target_id = target
        forced = np.zeros(len(robot))

    code = ep.encode(robot_priority[robot], kind, target_id)[keep]
    code, first = np.unique(code, return_index=True)
    sel = np.flatnonzero(keep)[first]
    return PairSet(robot[sel], kind[sel], target[sel], center_n[sel].reshape(-1, 2), repulsive_n[sel], code,
                   forced[sel])
