"""Geometry and consistency checks of a resolved mission. Each returns Problems naming both things involved.

Inputs are plain arrays in metres; `labels[i]` names vehicle i (e.g. "vehicles[1] (sysid 2, aerosonde)").
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dscvf_gcs.field import limit_circle_clearance

from . import limits as L
from .errors import Problem

CURVATURE_WARN_FRACTION = 0.10   # warn when the path's tightest radius is within 10 % of ρ


def check_curvature(where: str, path_radius_min_m: float, rho_m: np.ndarray, labels: list[str],
                    members: np.ndarray) -> list[Problem]:
    """The path's tightest radius 1/κ_max against each vehicle's ρ (R1): error if tighter, warning if within 10 %.
    One message per kind, naming every vehicle concerned."""
    too_tight = [i for i in members if path_radius_min_m < rho_m[i]]
    close = [i for i in members if rho_m[i] <= path_radius_min_m < (1.0 + CURVATURE_WARN_FRACTION) * rho_m[i]]
    out = []
    if too_tight:
        need = max(rho_m[i] for i in too_tight)
        out.append(Problem("error", where,
                           f"the path's tightest turn radius {path_radius_min_m:.4g} m is below the minimum turning "
                           f"radius of {_radii(too_tight, rho_m, labels)}. Fix: enlarge the path (tightest radius "
                           f">= {need:.4g} m), or lower those vehicles' speed / raise their roll limit"))
    if close:
        out.append(Problem("warning", where,
                           f"the path's tightest turn radius {path_radius_min_m:.4g} m is within 10 % of the minimum "
                           f"turning radius of {_radii(close, rho_m, labels)}: expect turn-rate saturation"))
    return out


def _radii(idx, rho_m, labels) -> str:
    return ", ".join(f"{labels[i]} ({rho_m[i]:.4g} m)" for i in idx)


def check_obstacle_pairs(center_m: np.ndarray, radius_m: np.ndarray, names: list[str], k_s: float,
                         safety_radius_max_m: float, guard: str = "off") -> list[Problem]:
    """Overlapping obstacles, and the paper's Assumption 2 (gap between two obstacles < r_i + r_j + 2 r_c).
    Overlapping discs are an error unless `field.guard: towers` flies them (tower-guard.md), a warning then."""
    out = []
    if len(radius_m) < 2:
        return out
    i_all, j_all = np.triu_indices(len(radius_m), 1)
    d = np.hypot(*(center_m[i_all] - center_m[j_all]).T)
    both_r = radius_m[i_all] + radius_m[j_all]
    need = k_s * both_r + 2.0 * safety_radius_max_m
    for p in np.flatnonzero(d < need):
        i, j = int(i_all[p]), int(j_all[p])
        both = f"obstacles {names[i]} and {names[j]}"
        if d[p] < both_r[p] and guard not in ("towers", "towers+aircraft"):
            out.append(Problem("error", f"obstacles[{j}]",
                               f"{both} overlap (centres {d[p]:.4g} m apart, radii sum {both_r[p]:.4g} m): their "
                               "repulsive boundaries merge and the paper's field may steer into one while avoiding "
                               "the other. Fix: replace them by one enclosing disc, or set field.guard: towers"))
        elif d[p] < both_r[p]:
            out.append(Problem("warning", f"obstacles[{j}]",
                               f"{both} overlap (centres {d[p]:.4g} m apart, radii sum {both_r[p]:.4g} m): their "
                               "repulsive boundaries merge; consider one enclosing disc"))
        else:
            out.append(Problem("warning", f"obstacles[{j}]",
                               f"{both} are {d[p]:.4g} m apart, closer than k_s(r_i + r_j) + 2 r_c = {need[p]:.4g} m "
                               "(the paper's Assumption 2): a vehicle may not fit between them"))
    return out


def check_starts_vs_obstacles(pos_m, course_rad, rho_m, safety_radius_m, labels, center_m, radius_m, names,
                              k_s: float) -> list[Problem]:
    """Assumption 3: neither limit circle of a start pose may cut an inflated obstacle (δ± > 0, R4)."""
    out = []
    if len(radius_m) == 0:
        return out
    r_q = k_s * radius_m[None, :] + safety_radius_m[:, None]                     # (N, M), R3
    d_plus, d_minus = limit_circle_clearance(pos_m[:, None, :], course_rad[:, None], rho_m[:, None],
                                             center_m[None, :, :], r_q)
    inside = np.hypot(*(pos_m[:, None, :] - center_m[None, :, :]).transpose(2, 0, 1)) < r_q
    for i, j in zip(*np.nonzero((d_plus <= 0) | (d_minus <= 0))):
        what = ("starts inside the repulsive disc" if inside[i, j] else
                f"starts so close that its {'left' if d_plus[i, j] <= 0 else 'right'} turning circle cuts the "
                "repulsive disc")
        out.append(Problem("error", f"vehicles[{i}].start",
                           f"{labels[i]} {what} of obstacle {names[j]} (r_Q = {r_q[i, j]:.4g} m; δ+ = "
                           f"{d_plus[i, j]:.4g} m, δ- = {d_minus[i, j]:.4g} m; the paper's Assumption 3 needs both "
                           "> 0). Fix: move the start or turn its course_deg away from the obstacle"))
    return out


def check_start_separation(pos_m: np.ndarray, safety_radius_m: np.ndarray, labels: list[str]) -> list[Problem]:
    out = []
    i_all, j_all = np.triu_indices(len(pos_m), 1)
    d = np.hypot(*(pos_m[i_all] - pos_m[j_all]).T)
    need = safety_radius_m[i_all] + safety_radius_m[j_all]
    for p in np.flatnonzero(d < need):
        i, j = int(i_all[p]), int(j_all[p])
        out.append(Problem("error", f"vehicles[{j}].start.pos_m",
                           f"{labels[j]} starts {d[p]:.4g} m from {labels[i]}, inside their safety discs "
                           f"({need[p]:.4g} m). Fix: move one start"))
    return out


START_LAG_S = 0.8   # an autopilot's turn-command lag (gains.HEADING_LAG_S): a full turn starts this late


def check_start_turns(pos_m, course_rad, turn_radius_m, ground_speed_m_s, safety_radius_m, labels, period_s,
                      lag_s: float = START_LAG_S) -> list[Problem]:
    """Aircraft that start so close that no pair of full turns keeps them apart: for every side of each (left or
    right) the two limit circles come within r_ci + r_cj once the lag is allowed (field/separation.py's certificate,
    h = ‖c_i − c_j‖ − ρ_i − ρ_j − r_ci − r_cj − (v_i + v_j)·(dt + lag) < 0 for all four). From such a start the
    separation guard has nothing to hold and two aircraft engaged together turn onto their paths through each
    other (decisions/separation-guard.md)."""
    from dscvf_gcs.field.separation import side_centres
    out = []
    n = len(pos_m)
    if n < 2:
        return out
    i_all, j_all = np.triu_indices(n, 1)
    margin = (ground_speed_m_s[i_all] + ground_speed_m_s[j_all]) * (period_s + lag_s)
    best = np.full(len(i_all), -np.inf)
    for si in (-1.0, 1.0):
        ci = side_centres(pos_m, course_rad, turn_radius_m, si)
        for sj in (-1.0, 1.0):
            cj = side_centres(pos_m, course_rad, turn_radius_m, sj)
            h = (np.hypot(*(ci[i_all] - cj[j_all]).T) - turn_radius_m[i_all] - turn_radius_m[j_all]
                 - safety_radius_m[i_all] - safety_radius_m[j_all] - margin)
            best = np.maximum(best, h)
    for p in np.flatnonzero(best < 0):
        i, j = int(i_all[p]), int(j_all[p])
        d = float(np.hypot(*(pos_m[i] - pos_m[j])))
        abreast = safety_radius_m[i] + safety_radius_m[j] + margin[p]     # each turning away from the other
        out.append(Problem("error", f"vehicles[{j}].start",
                           f"{labels[j]} starts {d:.4g} m from {labels[i]}: no pair of full turns keeps them "
                           f"{safety_radius_m[i] + safety_radius_m[j]:.3g} m apart once the autopilot's {lag_s:g} s "
                           f"lag is allowed (turn radii {turn_radius_m[i]:.3g} and {turn_radius_m[j]:.3g} m; "
                           f"{-best[p]:.3g} m short). Fix: start them further apart (abreast on one course: at least "
                           f"{abreast:.3g} m) or on diverging courses"))
    return out


def check_sysids(sysids: list[int]) -> list[Problem]:
    out = []
    for sysid, count in Counter(sysids).items():
        if count > 1:
            idx = [k for k, s in enumerate(sysids) if s == sysid]
            out.append(Problem("error", f"vehicles[{idx[1]}].sysid",
                               f"sysid {sysid} is used by vehicles {idx} (a MAVLink system id must be unique). "
                               "Fix: give each vehicle its own sysid in 1..254"))
    return out


def check_connected(n: int, edges: list[tuple[int, int]], labels: list[str]) -> list[Problem]:
    """DSCVF.md "Frames and symbols": the coordination graph must be connected (a breadth-first search; n <= 254)."""
    if n <= 1:
        return []
    neighbours: list[list[int]] = [[] for _ in range(n)]
    for a, b in edges:
        neighbours[a].append(b)
        neighbours[b].append(a)
    part = [-1] * n
    count = 0
    for root in range(n):
        if part[root] >= 0:
            continue
        part[root], queue = count, [root]
        while queue:
            for j in neighbours[queue.pop()]:
                if part[j] < 0:
                    part[j] = count
                    queue.append(j)
        count += 1
    if count == 1:
        return []
    lonely = [labels[i] for i in range(n) if part[i] != part[0]]
    return [Problem("error", "coordination.graph",
                    f"the graph is disconnected ({count} parts): {', '.join(lonely)} cannot reach {labels[0]}. "
                    "Fix: add edges joining the parts")]


MAX_CONFLICT_GROUP = 64   # planned-conflict check only for fleets up to this size per path (pairs × samples)
CONFLICT_CHUNK_VALUES = 2_000_000   # distances held at once (16 MB)


def check_planned_conflicts(paths, path_index: np.ndarray, w_star: np.ndarray, safety_radius_m: np.ndarray,
                            k_s: float, labels: list[str]) -> list[Problem]:
    """Vehicles on one closed path whose virtual points f(t + w*_i), f(t + w*_j) come closer than their inter-robot
    repulsive radius k_s(r_ci + r_cj) (section 4) at some t: perfect coordination itself makes them meet (a
    self-crossing path, or equal offsets), so avoidance has to separate them on every lap. Warning."""
    out = []
    for k, path in enumerate(paths):
        members = np.nonzero(path_index == k)[0]
        if path.period_w is None or not 2 <= len(members) <= MAX_CONFLICT_GROUP:
            continue
        a, b = np.triu_indices(len(members), 1)
        a, b = members[a], members[b]
        r_q = k_s * (safety_radius_m[a] + safety_radius_m[b])
        # Sample finely enough that a point moves at most r_q/4 between samples.
        speed = float(np.max(np.hypot(*path.df(path.sample_w(720)).T)))
        count = int(np.clip(np.ceil(path.period_w * speed / (0.25 * np.min(r_q))), 720, 20000))
        t = np.linspace(0.0, path.period_w, count, endpoint=False)[:, None]
        points = path.f(t + w_star[members])                              # (T, members, 2)
        slot = {int(m): k for k, m in enumerate(members)}
        sa, sb = np.array([slot[int(m)] for m in a]), np.array([slot[int(m)] for m in b])
        closest, when = np.empty(len(a)), np.empty(len(a), dtype=int)
        chunk = max(1, CONFLICT_CHUNK_VALUES // count)                   # pairs at a time: bounded memory
        for lo in range(0, len(a), chunk):
            hi = min(lo + chunk, len(a))
            dist = np.hypot(*(points[:, sa[lo:hi]] - points[:, sb[lo:hi]]).transpose(2, 0, 1))   # (T, chunk)
            when[lo:hi] = np.argmin(dist, axis=0)
            closest[lo:hi] = dist[when[lo:hi], np.arange(hi - lo)]
        for p in np.nonzero(closest < r_q)[0]:
            where_m = points[when[p], sa[p]]
            out.append(Problem("warning", "coordination.offsets",
                               f"with the planned offsets the virtual points of {labels[a[p]]} and {labels[b[p]]} "
                               f"pass within {closest[p]:.3g} m of each other near ({where_m[0]:.4g}, "
                               f"{where_m[1]:.4g}) m, inside their repulsive radius {r_q[p]:.3g} m: avoidance must "
                               "separate them on every lap. Fix: choose offsets whose differences do not bring both "
                               "to a self-crossing of the path together"))
    return out


def _towers_near(pts: np.ndarray, center_m: np.ndarray, r_q: np.ndarray) -> np.ndarray:
    """Indices of the towers whose disc r_q reaches the bounding box of the path points (the others cannot touch it)."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    gap = np.maximum(np.maximum(lo - center_m, center_m - hi), 0.0)        # (M, 2) distance to the box per axis
    return np.flatnonzero(np.hypot(gap[:, 0], gap[:, 1]) < r_q)


@dataclass
class PathBlock:
    """An obstacle whose repulsive disc covers part of a closed path: what any pass of it costs in path error.

    Along the track (arc length s) the distance y to the path has |y''| ≤ 1/ρ' with 1/ρ' = 1/ρ + κ/(1 − κ·D): the
    turn rate ū at the planned speed V (ρ = V/ū) relative to a path frame that bends at most κ/(1 − κy) there. From
    the pass's farthest point (y' = 0, y ≥ D) y(s) ≥ D − s²/(2ρ') both ways, whatever the controller."""
    path: int                  # path index
    obstacle: int              # obstacle index
    point_m: np.ndarray        # the path point nearest the obstacle's centre
    deviation_m: float         # D: the least distance off the path abeam the centre (on the cheaper side)
    side: str                  # that side of the direction of travel: "left", "right" or "either"
    turn_radius_m: float       # ρ' (0 when the path bends round the disc tighter than 1/D there)
    lap_m: float               # the path's length per period

    def off_path_length_m(self, threshold_m: float) -> float:
        """Least length of track flown farther than threshold_m off the path in one pass: 2·√(2ρ'·(D − t))."""
        return 2.0 * math.sqrt(2.0 * self.turn_radius_m * max(self.deviation_m - threshold_m, 0.0))

    def percentile_floor_m(self, percentile: float) -> float:
        """The path error one pass per lap keeps exceeded over (100 − percentile) % of the lap's length (the inverse
        of off_path_length_m): at constant speed no lap's path-error percentile is below it."""
        length = (1.0 - percentile / 100.0) * self.lap_m
        if self.turn_radius_m <= 0:
            return 0.0
        return max(0.0, self.deviation_m - length ** 2 / (8.0 * self.turn_radius_m))


def path_blocks(paths, path_index: np.ndarray, speed_mps: np.ndarray, turn_limit_rps: np.ndarray,
                safety_radius_m: np.ndarray, center_m: np.ndarray, radius_m: np.ndarray, k_s: float,
                count: int = 8192) -> list[PathBlock]:
    """Obstacles standing on a closed path: repulsive radius r_Q = k_s·r + r_c (R3, the smallest r_c on the path);
    abeam the centre a pass is at least D = r_Q − |s| off the path (s: the centre's offset from it). ρ is the
    smallest V/ū on the path (PathBlock)."""
    out = []
    for k, path in enumerate(paths):
        members = np.flatnonzero(np.asarray(path_index) == k)
        if path.period_w is None or len(members) == 0 or len(radius_m) == 0:
            continue
        w = path.sample_w(count)
        pts, d1 = path.f(w), path.df(w)
        lap_m = float(np.sum(np.hypot(*np.diff(np.vstack([pts, pts[:1]]), axis=0).T)))
        rho = float(np.min(np.asarray(speed_mps)[members] / np.asarray(turn_limit_rps)[members]))
        r_c = float(np.min(np.asarray(safety_radius_m)[members]))
        for j in _towers_near(pts, center_m, k_s * np.asarray(radius_m) + r_c):
            rel = center_m[j] - pts
            at = int(np.argmin(np.hypot(rel[:, 0], rel[:, 1])))
            r_q = k_s * float(radius_m[j]) + r_c
            if math.hypot(*rel[at]) >= r_q:
                continue
            tangent = d1[at] / max(float(np.hypot(*d1[at])), 1e-12)
            offset = float(tangent[0] * rel[at, 1] - tangent[1] * rel[at, 0])      # + left of the travel
            side = "either" if abs(offset) < 0.01 * r_q else ("right" if offset > 0 else "left")
            deviation = r_q - abs(offset)
            kappa = float(path.curvature_1pm(w[at:at + 1])[0])
            bend = 1.0 - kappa * deviation
            radius = 1.0 / (1.0 / rho + kappa / bend) if bend > 0 else 0.0
            out.append(PathBlock(k, j, pts[at].copy(), deviation, side, radius, lap_m))
    return out


SHAPE_SAMPLES = 4096            # samples of a closed path's period for the shape checks
RETRACE_PARALLEL_SIN = math.sin(math.radians(10.0))   # strands this parallel, one sample spacing apart: one track
RETRACE_MIN_FRACTION = 0.01     # of the lap: a retrace shorter than this is a tangential touch, not refused here


def check_path_shape(path, where: str, hint: str = "") -> list[Problem]:
    """A closed path must move everywhere (|f′(w)| ≥ MIN_PATH_SPEED_RATIO of its largest: at a cusp the direction to
    follow is undefined and the w rate needed to keep abreast, V/|f′|, unbounded) and must not retrace itself (two
    parts of one lap on the same track: vehicles meet head-on there and the nearest w is ambiguous). A crossing,
    as a figure-eight's, is not a retrace: the strands meet at an angle. Vectorised, one k-d tree."""
    if path.period_w is None:
        return []       # a line moves at a constant |f′| > 0 (line.py refuses start_m == end_m)
    fix = f" Fix: {hint}" if hint else " Fix: correct the path's parameters"
    w = path.sample_w(SHAPE_SAMPLES)
    pts, d1 = path.f(w), path.df(w)
    speed = np.hypot(d1[:, 0], d1[:, 1])
    top = float(np.max(speed))
    if not (np.all(np.isfinite(pts)) and math.isfinite(top) and top > 0):
        return [Problem("error", where, f"the path does not move (|f′(w)| = 0 everywhere).{fix}")]
    k = int(np.argmin(speed))
    if speed[k] < L.MIN_PATH_SPEED_RATIO * top:
        return [Problem("error", where,
                        f"the path stops at w = {w[k]:.4g}, near ({pts[k, 0]:.4g}, {pts[k, 1]:.4g}) m: |f′(w)| falls "
                        f"to {100 * speed[k] / top:.2g} % of its largest (below {100 * L.MIN_PATH_SPEED_RATIO:g} %, a "
                        f"cusp: there is no direction to follow).{fix}")]
    seg = np.hypot(*np.diff(np.vstack([pts, pts[:1]]), axis=0).T)
    lap_m = float(np.sum(seg))
    arc = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    eps_m = float(np.max(seg))
    pairs = cKDTree(pts).query_pairs(eps_m, output_type="ndarray")
    if len(pairs) == 0:
        return []
    i, j = pairs[:, 0], pairs[:, 1]
    gap = np.abs(arc[i] - arc[j])
    gap = np.minimum(gap, lap_m - gap)
    tangent = d1 / speed[:, None]
    cross = np.abs(tangent[i, 0] * tangent[j, 1] - tangent[i, 1] * tangent[j, 0])
    same = (gap > max(20.0 * eps_m, 0.02 * lap_m)) & (cross < RETRACE_PARALLEL_SIN)
    on_other = np.unique(np.concatenate([i[same], j[same]]))
    retraced_m = float(np.sum(seg[on_other]))
    if retraced_m <= RETRACE_MIN_FRACTION * lap_m:
        return []
    at = on_other[0]
    return [Problem("error", where,
                    f"the path retraces itself: {retraced_m:.4g} m of its {lap_m:.4g} m lap lie on another part of "
                    f"the same lap (e.g. near ({pts[at, 0]:.4g}, {pts[at, 1]:.4g}) m): vehicles there fly one track "
                    f"and their place on the path is ambiguous.{fix}")]


COVER_SAMPLES = 2048


def check_towers_cover_paths(paths, path_index: np.ndarray, safety_radius_m: np.ndarray, center_m: np.ndarray,
                             radius_m: np.ndarray, names: list[str], k_s: float,
                             path_where: list[str]) -> list[Problem]:
    """Towers whose repulsive discs (r_Q = k_s·r + r_c, the smallest r_c on the path) cover more than
    MAX_TOWER_COVER_FRACTION of a closed path's length: no pass of them follows the path (the path-error floor of
    PathBlock assumes a way round within the path's reach), and a disc covering all of it leaves nothing to fly."""
    out = []
    if len(radius_m) == 0:
        return out
    for k, path in enumerate(paths):
        members = np.flatnonzero(np.asarray(path_index) == k)
        if path.period_w is None or len(members) == 0:
            continue
        pts = path.f(path.sample_w(COVER_SAMPLES))
        seg = np.hypot(*np.diff(np.vstack([pts, pts[:1]]), axis=0).T)
        r_q = k_s * radius_m + float(np.min(safety_radius_m[members]))
        near = _towers_near(pts, center_m, r_q)
        if len(near) == 0:
            continue
        dist = np.hypot(pts[None, :, 0] - center_m[near, 0, None], pts[None, :, 1] - center_m[near, 1, None])
        inside = dist < r_q[near, None]                                    # (towers near, K)
        share = inside @ seg / float(np.sum(seg))
        union = float(np.any(inside, axis=0) @ seg) / float(np.sum(seg))
        if union <= L.MAX_TOWER_COVER_FRACTION:
            continue
        which = [names[near[j]] for j in np.flatnonzero(share > 0)]
        worst = int(near[np.argmax(share)])
        subject = (f"the repulsive disc of obstacle {which[0]} (k_s r + r_c) covers" if len(which) == 1 else
                   f"the repulsive discs of obstacles {', '.join(which)} (k_s r + r_c) cover")
        amount = ("all" if union >= 1.0 else
                  f"{100 * union:.3g} % (more than {100 * L.MAX_TOWER_COVER_FRACTION:g} %)")
        out.append(Problem("error", f"obstacles[{worst}]",
                           f"{subject} {amount} of the length of {path_where[k]}: the vehicles would fly round the "
                           "tower, not the path, and no pass of it rejoins the path. Fix: move or shrink the "
                           "obstacle, or move the path away from it"))
    return out
