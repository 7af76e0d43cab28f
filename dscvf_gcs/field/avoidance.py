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
The obstacle tree is memoised by content (the centres' bytes and ℓ), so the caller need not keep anything.
Options beyond DSCVF.md: `gamma_margin_m` (m/ℓ normalised) grows every reach by m (the trigger is against r_Q + m); with
`trigger: relative` a sensed disc moving at |v_j| is a candidate out to the reach plus |v_j|·(T + dt), the distance
it can close during the look-ahead T (encounter.py) and one step (``lookahead_s`` per robot, from the caller).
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
    vel_n: np.ndarray        # (P, 2) disc velocity, normalised per second (zeros for static obstacles)


def _empty_pairs() -> PairSet:
    none = np.zeros(0, np.int64)
    return PairSet(none, none, none, np.zeros((0, 2)), np.zeros(0), none, np.zeros(0), np.zeros((0, 2)))


_TREE_MEMO: dict = {}
_TREE_MEMO_SIZE = 16


def obstacle_tree(obstacles, scale_m: float) -> cKDTree:
    """cKDTree of the normalised obstacle centres, built once per obstacle set (small memo keyed by content)."""
    tag = (float(scale_m), obstacles.center_m.shape, obstacles.center_m.tobytes())
    tree = _TREE_MEMO.get(tag)
    if tree is None:
        if len(_TREE_MEMO) >= _TREE_MEMO_SIZE:
            _TREE_MEMO.pop(next(iter(_TREE_MEMO)))
        tree = _TREE_MEMO[tag] = cKDTree(obstacles.center_m / scale_m)
    return tree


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


def _lookup(sorted_ids, order, ids):
    """Index into the original array of each id (and whether it exists); sorted_ids = ids_all[order]."""
    if len(sorted_ids) == 0:
        return np.zeros(len(ids), np.int64), np.zeros(len(ids), bool)
    at = np.minimum(np.searchsorted(sorted_ids, ids), len(sorted_ids) - 1)
    return order[at], sorted_ids[at] == ids


def candidate_pairs(pos_n, rho_n, rc_n, step_n, robot_priority, obstacles, sensed, table, options,
                    lookahead_s=None, rc_static_n=None) -> PairSet:
    """Pairs within reach (step_n: distance flown per step, normalised) plus the active episodes' pairs.
    lookahead_s (N,): per robot, the relative trigger's horizon plus one step (None: static trigger).
    rc_static_n (N,): the robots' r_c against static obstacles (None: rc_n, as against sensed discs)."""
    scale = options.length_scale_m
    gamma_fixed = options.gamma_fixed
    margin = options.gamma_margin_m / scale
    rc_static_n = rc_n if rc_static_n is None else rc_static_n
    robot_tree = cKDTree(pos_n)
    obs_center_n = obstacles.center_m / scale
    obs_rq_n = options.k_s * obstacles.radius_m / scale
    sen_pos_n = sensed.pos_m / scale
    sen_rc_n = sensed.radius_m / scale
    sen_vel_n = sensed.vel_mps / scale
    sen_speed_n = np.hypot(sen_vel_n[:, 0], sen_vel_n[:, 1])
    use_sensed = len(sen_pos_n) > 0 and options.avoidance != "off"

    # static obstacles within reach (R3 radii)
    ri, oj = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if len(obs_center_n):
        max_reach = float(_reach(rho_n.max(), obs_rq_n.max() + rc_static_n.max() + margin, gamma_fixed, step_n.max()))
        ri, oj = _pairs_within(robot_tree, obstacle_tree(obstacles, scale), max_reach)
    # sensed discs within reach and sensing range
    si, sj = np.zeros(0, np.int64), np.zeros(0, np.int64)
    if use_sensed:
        rq_max = options.k_s * (rc_n.max() + sen_rc_n.max()) + margin
        closing = 0.0 if lookahead_s is None else float(sen_speed_n.max() * lookahead_s.max())
        max_dist = min(float(_reach(rho_n.max(), rq_max, gamma_fixed, step_n.max() + closing)),
                       options.sensing_range_m / scale)
        si, sj = _pairs_within(robot_tree, cKDTree(sen_pos_n), max_dist)
    if len(ri) == 0 and len(si) == 0 and len(table) == 0:
        return _empty_pairs()

    # active episodes are always candidates, mapped back to this step's indices
    e_robot, e_kind, e_target = ep.decode(table.code)
    order = np.argsort(robot_priority)
    e_idx, e_ok = _lookup(robot_priority[order], order, e_robot)
    e_obs = e_ok & (e_kind == KIND_OBSTACLE) & (e_target < len(obs_center_n))
    if use_sensed:
        s_order = np.argsort(sensed.priority)
        e_sidx, s_found = _lookup(sensed.priority[s_order], s_order, e_target)
        e_sen = e_ok & (e_kind == KIND_SENSED) & s_found
    else:
        e_sidx, e_sen = e_target, np.zeros(len(e_target), bool)

    # obstacle pairs: new ones must be within reach (exact per-pair test)
    o_robot = np.concatenate([ri, e_idx[e_obs]])
    o_target = np.concatenate([oj, e_target[e_obs]])
    o_rq = obs_rq_n[o_target] + rc_static_n[o_robot] if len(o_target) else np.zeros(0)
    o_keep = np.ones(len(o_robot), bool)
    if len(ri):
        rel = pos_n[ri] - obs_center_n[oj]
        o_keep[:len(ri)] = np.hypot(rel[:, 0], rel[:, 1]) <= _reach(rho_n[ri], o_rq[:len(ri)] + margin,
                                                                     gamma_fixed, step_n[ri])
    # sensed pairs: the rule and the sensing range for all, the reach for new ones
    s_robot = np.concatenate([si, e_idx[e_sen]])
    s_target = np.concatenate([sj, e_sidx[e_sen]]).astype(np.int64)
    s_keep = np.zeros(len(s_robot), bool)
    s_rq = np.zeros(len(s_robot))
    if len(s_robot):
        s_prio = sensed.priority[s_target]
        s_coop = sensed.cooperative[s_target]
        s_rq = options.k_s * (rc_n[s_robot] + sen_rc_n[s_target])
        rel = pos_n[s_robot] - sen_pos_n[s_target]
        dist_n = np.hypot(rel[:, 0], rel[:, 1])
        s_keep = _sensed_allowed(robot_priority[s_robot], s_prio, s_coop, options.avoidance)
        s_keep &= dist_n <= options.sensing_range_m / scale
        new_step = step_n[si] if lookahead_s is None else step_n[si] + sen_speed_n[sj] * lookahead_s[si]
        s_keep[:len(si)] &= dist_n[:len(si)] <= _reach(rho_n[si], s_rq[:len(si)] + margin, gamma_fixed, new_step)

    o_sel, s_sel = np.flatnonzero(o_keep), np.flatnonzero(s_keep)
    robot = np.concatenate([o_robot[o_sel], s_robot[s_sel]])
    kind = np.concatenate([np.zeros(len(o_sel), np.int64), np.ones(len(s_sel), np.int64)])
    target = np.concatenate([o_target[o_sel], s_target[s_sel]])
    target_id = np.concatenate([o_target[o_sel], sensed.priority[s_target[s_sel]].astype(np.int64)])
    center_n = np.concatenate([obs_center_n[o_target[o_sel]].reshape(-1, 2), sen_pos_n[s_target[s_sel]].reshape(-1, 2)])
    repulsive_n = np.concatenate([o_rq[o_sel], s_rq[s_sel]])
    vel_n = np.concatenate([np.zeros((len(o_sel), 2)), sen_vel_n[s_target[s_sel]].reshape(-1, 2)])
    forced = np.zeros(len(robot))
    if options.avoidance == "symmetric" and len(s_sel):
        forced[len(o_sel):] = np.where(sensed.cooperative[s_target[s_sel]], 1.0, 0.0)

    code, first = np.unique(ep.encode(robot_priority[robot], kind, target_id), return_index=True)
    return PairSet(robot[first], kind[first], target[first], center_n[first], repulsive_n[first], code,
                   forced[first], vel_n[first])
