"""Geometry and consistency checks of a resolved mission. Each returns Problems naming both things involved.

Inputs are plain arrays in metres; `labels[i]` names vehicle i (e.g. "vehicles[1] (sysid 2, aerosonde)").
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import connected_components

from dscvf_gcs.field import edges_graph, limit_circle_clearance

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
                         safety_radius_max_m: float) -> list[Problem]:
    """Overlapping obstacles, and the paper's Assumption 2 (gap between two obstacles < r_i + r_j + 2 r_c)."""
    out = []
    for i in range(len(radius_m)):
        for j in range(i + 1, len(radius_m)):
            d = float(np.hypot(*(center_m[i] - center_m[j])))
            both = f"obstacles {names[i]} and {names[j]}"
            need = k_s * (radius_m[i] + radius_m[j]) + 2.0 * safety_radius_max_m
            if d < radius_m[i] + radius_m[j]:
                out.append(Problem("warning", f"obstacles[{j}]",
                                   f"{both} overlap (centres {d:.4g} m apart, radii sum "
                                   f"{radius_m[i] + radius_m[j]:.4g} m): their repulsive boundaries merge; "
                                   "consider one enclosing disc"))
            elif d < need:
                out.append(Problem("warning", f"obstacles[{j}]",
                                   f"{both} are {d:.4g} m apart, closer than k_s(r_i + r_j) + 2 r_c = {need:.4g} m "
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
    for i in range(len(pos_m)):
        for j in range(i + 1, len(pos_m)):
            d = float(np.hypot(*(pos_m[i] - pos_m[j])))
            if d < safety_radius_m[i] + safety_radius_m[j]:
                out.append(Problem("error", f"vehicles[{j}].start.pos_m",
                                   f"{labels[j]} starts {d:.4g} m from {labels[i]}, inside their safety discs "
                                   f"({safety_radius_m[i] + safety_radius_m[j]:.4g} m). Fix: move one start"))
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
    """DSCVF.md "Frames and symbols": the coordination graph must be connected."""
    if n <= 1:
        return []
    count, component = connected_components(edges_graph(n, edges) != 0, directed=False)
    if count == 1:
        return []
    lonely = [labels[i] for i in range(n) if component[i] != component[0]]
    return [Problem("error", "coordination.graph",
                    f"the graph is disconnected ({count} parts): {', '.join(lonely)} cannot reach {labels[0]}. "
                    "Fix: add edges joining the parts")]


MAX_CONFLICT_GROUP = 64   # planned-conflict check only for fleets up to this size per path (pairs × samples)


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
        fa, fb = path.f(t + w_star[a]), path.f(t + w_star[b])            # (T, P, 2)
        dist = np.hypot(*(fa - fb).transpose(2, 0, 1))                    # (T, P)
        when = np.argmin(dist, axis=0)
        for p in np.nonzero(dist[when, np.arange(len(a))] < r_q)[0]:
            where_m = fa[when[p], p]
            out.append(Problem("warning", "coordination.offsets",
                               f"with the planned offsets the virtual points of {labels[a[p]]} and {labels[b[p]]} "
                               f"pass within {dist[when[p], p]:.3g} m of each other near ({where_m[0]:.4g}, "
                               f"{where_m[1]:.4g}) m, inside their repulsive radius {r_q[p]:.3g} m: avoidance must "
                               "separate them on every lap. Fix: choose offsets whose differences do not bring both "
                               "to a self-crossing of the path together"))
    return out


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
        for j in range(len(radius_m)):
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
