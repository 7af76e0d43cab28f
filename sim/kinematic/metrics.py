"""Run metrics of the kinematic fleet (DSCVF.md section 7), pure numpy.

Two parts:
- continuous minimum distances between steps: each robot flies an exact circular arc per step (u held), so
  robot–obstacle distance is computed exactly on the arc, robot–robot as a rigorous lower bound;
- statistics of recorded series (path error, coordination error, saturation, detour ...).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from dscvf_gcs.field.cooperative import laplacian_edges as _edge_array
from dscvf_gcs.field.heading import wrap_angle as wrap_pi  # noqa: F401  (wrap to (−π, π], the field's)
from dscvf_gcs.metrics import stats_rms_p95_max as _stats

TWO_PI = 2.0 * np.pi
# Below this |u·dt| an arc is treated as its chord, minus the chord-deviation bound (kept conservative).
STRAIGHT_TURN_RAD = 1e-4


def arc_deviation_bound_m(speed_mps, turn_rate_rps, dt_s):
    """Upper bound of the distance between the arc point at time t and the chord point interpolated linearly in
    time: |p''|·dt²/8 = v·|u|·dt²/8 (it is also the bound of the arc's sagitta)."""
    return np.asarray(speed_mps) * np.abs(turn_rate_rps) * dt_s * dt_s / 8.0


def _point_segment_distance(a, b, point):
    ab = b - a
    ap = point - a
    len2 = np.sum(ab * ab, axis=-1)
    s = np.clip(np.sum(ap * ab, axis=-1) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)
    closest = a + s[..., None] * ab
    return np.linalg.norm(point - closest, axis=-1)


def arc_point_distance_m(p0_m, p1_m, course0_rad, speed_mps, turn_rate_rps, dt_s, point_m):
    """Minimum distance over one step from a robot flying the exact arc (p0 → p1, u held) to a fixed point.

    Exact: project the point onto the turning circle; if that direction lies in the arc's angular span the distance
    is |‖o − C‖ − R|, else the nearer endpoint. Nearly straight arcs (|u·dt| < 1e-4) use the chord minus the
    deviation bound. All inputs broadcast; positions have a trailing axis of 2.
    """
    p0 = np.asarray(p0_m, dtype=float)
    p1 = np.asarray(p1_m, dtype=float)
    o = np.asarray(point_m, dtype=float)
    theta = np.asarray(course0_rad, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    u = np.asarray(turn_rate_rps, dtype=float)
    shape = np.broadcast_shapes(p0.shape[:-1], o.shape[:-1], theta.shape, v.shape, u.shape)
    p0, p1, o = (np.broadcast_to(x, shape + (2,)) for x in (p0, p1, o))
    theta, v, u = (np.broadcast_to(x, shape) for x in (theta, v, u))

    straight = np.abs(u * dt_s) < STRAIGHT_TURN_RAD
    d_chord = _point_segment_distance(p0, p1, o) - arc_deviation_bound_m(v, u, dt_s)

    u_safe = np.where(straight, 1.0, u)
    radius_signed = v / u_safe                      # > 0: turning left (centre on the left normal)
    normal = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
    center = p0 + radius_signed[..., None] * normal
    rel0 = p0 - center
    relo = o - center
    alpha0 = np.arctan2(rel0[..., 1], rel0[..., 0])
    beta = np.arctan2(relo[..., 1], relo[..., 0])
    swept = np.mod((beta - alpha0) * np.sign(u_safe), TWO_PI)
    in_span = (swept <= np.abs(u_safe) * dt_s) | (np.abs(u_safe) * dt_s >= TWO_PI)
    d_circle = np.abs(np.linalg.norm(relo, axis=-1) - np.abs(radius_signed))
    d_ends = np.minimum(np.linalg.norm(o - p0, axis=-1), np.linalg.norm(o - p1, axis=-1))
    d_arc = np.where(in_span, d_circle, d_ends)
    return np.where(straight, np.maximum(d_chord, 0.0), d_arc)


def arc_pair_distance_lower_bound_m(p0_i, p1_i, dev_i_m, p0_j, p1_j, dev_j_m):
    """Rigorous lower bound of the distance between two robots over one step: the closest approach of the two chords
    travelled linearly in time (relative motion), minus both arcs' deviation bounds (``arc_deviation_bound_m``)."""
    d0 = np.asarray(p0_i) - np.asarray(p0_j)
    dd = (np.asarray(p1_i) - np.asarray(p1_j)) - d0        # relative displacement over the step
    dd2 = np.sum(dd * dd, axis=-1)
    s = np.clip(-np.sum(d0 * dd, axis=-1) / np.where(dd2 > 0, dd2, 1.0), 0.0, 1.0)
    closest = np.linalg.norm(d0 + s[..., None] * dd, axis=-1)
    return np.maximum(closest - np.asarray(dev_i_m) - np.asarray(dev_j_m), 0.0)


class ContinuousMonitor:
    """Minimum separation and obstacle clearance of a fleet, checked continuously over every step.

    Feed it every step (``add_step``); it buffers a chunk and evaluates it vectorised. Per robot it keeps:
    min separation (centre distance − r_ci − r_cj), min clearance to obstacle edges (distance − r_j − r_c) and the
    min margin to the repulsive discs (distance − r_Q, r_Q = k_s·r_j + r_c; R3). Violations count entries (a pair
    going from ≥ 0 to < 0). Robot pairs are all pairs for small fleets, else kd-tree candidates per chunk; a robot
    that never comes near another keeps +inf (the caller falls back to sampled nearest distances).
    """

    DENSE_PAIRS_MAX_N = 64

    def __init__(self, safety_radius_m, obstacle_center_m, obstacle_radius_m, k_s: float,
                 dt_s: float, chunk_steps: int = 256, pair_watch_m: float | None = None):
        self.r_c = np.asarray(safety_radius_m, dtype=float)
        self.n = self.r_c.size
        self.obs_c = np.asarray(obstacle_center_m, dtype=float).reshape(-1, 2)
        self.obs_r = np.asarray(obstacle_radius_m, dtype=float).reshape(-1)
        self.r_q = k_s * self.obs_r[None, :] + self.r_c[:, None]          # (N, M) R3
        self.dt_s = float(dt_s)
        m = max(self.obs_r.size, 1)
        self.chunk_steps = int(max(1, min(chunk_steps, 400_000 // (self.n * m))))
        self.pair_watch_m = float(pair_watch_m if pair_watch_m is not None else 4.0 * self.r_c.max() + 1e-9)
        self.min_separation_m = np.full(self.n, np.inf)
        self.min_obstacle_clearance_m = np.full(self.n, np.inf)
        self.min_repulsive_margin_m = np.full(self.n, np.inf)
        self.separation_violations = 0
        self.obstacle_violations = 0
        self.repulsive_entries = 0
        self._prev_pair_bad = np.zeros(0, dtype=np.int64)
        self._prev_obs_bad = np.zeros((self.n, self.obs_r.size), dtype=bool)
        self._prev_q_bad = np.zeros((self.n, self.obs_r.size), dtype=bool)
        self._buf: list[tuple] = []
        if self.n <= self.DENSE_PAIRS_MAX_N:
            self._dense_i, self._dense_j = np.triu_indices(self.n, k=1)

    def add_step(self, p0_m, p1_m, course0_rad, speed_mps, turn_rate_rps):
        self._buf.append((np.array(p0_m, dtype=float), np.array(p1_m, dtype=float), np.array(course0_rad, float),
                          np.array(speed_mps, float), np.array(turn_rate_rps, float)))
        if len(self._buf) >= self.chunk_steps:
            self.flush()

    def flush(self):
        if not self._buf:
            return
        p0, p1, th, v, u = (np.stack(x) for x in zip(*self._buf))    # (K, N, 2), (K, N)
        self._buf = []
        if self.obs_r.size:
            self._obstacles(p0, p1, th, v, u)
        if self.n > 1:
            self._pairs(p0, p1, v, u)

    def _obstacles(self, p0, p1, th, v, u):
        d = arc_point_distance_m(p0[:, :, None, :], p1[:, :, None, :], th[:, :, None], v[:, :, None],
                                 u[:, :, None], self.dt_s, self.obs_c[None, None, :, :])    # (K, N, M)
        clearance = d - self.obs_r[None, None, :] - self.r_c[None, :, None]
        margin = d - self.r_q[None, :, :]
        self.min_obstacle_clearance_m = np.minimum(self.min_obstacle_clearance_m, clearance.min(axis=(0, 2)))
        self.min_repulsive_margin_m = np.minimum(self.min_repulsive_margin_m, margin.min(axis=(0, 2)))
        self.obstacle_violations += self._count_entries(clearance < 0, "_prev_obs_bad")
        self.repulsive_entries += self._count_entries(margin < 0, "_prev_q_bad")

    def _count_entries(self, bad, attr):
        prev = getattr(self, attr)
        seq = np.concatenate([prev[None], bad], axis=0)
        setattr(self, attr, bad[-1])
        return int(np.count_nonzero(seq[1:] & ~seq[:-1]))

    def _candidate_pairs(self, p0, v):
        if self.n <= self.DENSE_PAIRS_MAX_N:
            return self._dense_i, self._dense_j
        reach = 2.0 * float(v.max()) * self.dt_s * p0.shape[0]
        pairs = cKDTree(p0[0]).query_pairs(self.pair_watch_m + reach, output_type="ndarray")
        return pairs[:, 0], pairs[:, 1]

    def _pairs(self, p0, p1, v, u):
        i, j = self._candidate_pairs(p0, v)
        if i.size == 0:
            self._prev_pair_bad = self._prev_pair_bad[:0]
            return
        dev = arc_deviation_bound_m(v, u, self.dt_s)                          # (K, N)
        d = arc_pair_distance_lower_bound_m(p0[:, i], p1[:, i], dev[:, i], p0[:, j], p1[:, j], dev[:, j])
        sep = d - self.r_c[i] - self.r_c[j]                                   # (K, P)
        sep_min = sep.min(axis=0)
        np.minimum.at(self.min_separation_m, i, sep_min)
        np.minimum.at(self.min_separation_m, j, sep_min)
        codes = i.astype(np.int64) * self.n + j
        bad = sep < 0
        if not bad.any():
            self._prev_pair_bad = codes[:0]
            return
        for k in range(bad.shape[0]):                                         # violations are rare: sparse sets
            now = codes[bad[k]]
            self.separation_violations += int(np.setdiff1d(now, self._prev_pair_bad).size)
            self._prev_pair_bad = now


# ---------------------------------------------------------------- statistics of recorded series

def stats_rms_p95_max(values) -> dict:
    """{rms, p95, max} of |values| over the finite ones (dscvf_gcs.metrics.stats_rms_p95_max); nan entries when
    there are none."""
    x = np.asarray(values, dtype=float)
    return _stats(x[np.isfinite(x)], empty=float("nan"))


def true_path_distance_m(path, points_m, w_hint, samples: int = 4000, newton_steps: int = 3):
    """Distance from points (T, 2) to a path: nearest of a dense sample (one period for closed paths, else around the
    hint range of w), refined with Newton steps on d/dw ‖f(w) − p‖² = 0 (kept only where it improves)."""
    pts = np.asarray(points_m, dtype=float).reshape(-1, 2)
    w_hint = np.asarray(w_hint, dtype=float).reshape(-1)
    if path.period_w is not None:
        w_grid = path.sample_w(samples)
    else:
        lo, hi = float(np.min(w_hint)), float(np.max(w_hint))
        pad = 0.25 * (hi - lo) + 1.0
        w_grid = np.linspace(lo - pad, hi + pad, samples)
    grid_pts = path.f(w_grid)
    dist, idx = cKDTree(grid_pts).query(pts)
    w = w_grid[idx]
    for _ in range(newton_steps):
        r = path.f(w) - pts
        d1 = path.df(w)
        d2 = path.d2f(w)
        g = np.sum(r * d1, axis=-1)
        h = np.sum(d1 * d1, axis=-1) + np.sum(r * d2, axis=-1)
        w_new = w - np.where(h > 1e-12, g / np.where(h > 1e-12, h, 1.0), 0.0)
        d_new = np.linalg.norm(path.f(w_new) - pts, axis=-1)
        better = d_new < dist
        w = np.where(better, w_new, w)
        dist = np.where(better, d_new, dist)
    return dist


def pair_errors(w, w_star, i, j):
    """w_i − w_j − Δ_ij for the pair lists i, j; w may be (T, N)."""
    w = np.asarray(w, dtype=float)
    w_star = np.asarray(w_star, dtype=float)
    return (w[..., i] - w[..., j]) - (w_star[i] - w_star[j])


def laplacian_edges(laplacian):
    """Undirected edge list (i < j) of a Laplacian as (i, j) index arrays (dscvf_gcs.field.cooperative's edges)."""
    edges = _edge_array(laplacian)
    return edges[:, 0], edges[:, 1]
