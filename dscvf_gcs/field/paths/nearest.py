"""The path parameter nearest to a point (section 1: w is never wrapped, so a closed path's w is put on a lap)."""
from __future__ import annotations

import numpy as np

from .base import Path

BRANCH_TOL_FRACTION = 0.02   # branches of a self-crossing path within 2 % of its extent count as equally near


def nearest_w(path: Path, pos_m, count: int = 3600, w_range: tuple[float, float] | None = None,
              lap_of: float | None = None, course_rad: float | None = None, beyond: bool = False) -> float:
    """w of the path point nearest to pos_m: `count` samples (over one period, or w_range), then Newton on
    f′·(f − p) = 0 within a sample of the nearest one (beyond: an open path's w may leave the sampled span, as a
    start past a line's end does). With course_rad, of the branches about equally near (a self-crossing
    path) the one whose tangent best matches the course. With lap_of, on the lap closest to that w."""
    p = np.asarray(pos_m, dtype=float)
    ws = path.sample_w(count, w_range)
    dist = np.hypot(*(path.f(ws) - p).T)
    best = int(np.argmin(dist))
    if course_rad is not None and len(ws) > 2:
        padded = np.pad(dist, 1, mode="wrap" if path.period_w is not None and w_range is None else "edge")
        local_min = np.flatnonzero((dist <= padded[:-2]) & (dist <= padded[2:]))
        near = local_min[dist[local_min] <= dist.min() + BRANCH_TOL_FRACTION * path.extent_m(w_range)]
        if len(near) > 1:
            tangent = path.df(ws[near])
            along = tangent @ np.array([np.cos(course_rad), np.sin(course_rad)]) / np.hypot(*tangent.T)
            best = int(near[np.argmax(along)])
    step = (ws[1] - ws[0]) if len(ws) > 1 else 1.0
    lo, hi = ws[best] - step, ws[best] + step
    if beyond:
        lo, hi = -np.inf, np.inf
    elif path.period_w is None or w_range is not None:
        lo, hi = max(lo, ws[0]), min(hi, ws[-1])
    w = float(ws[best])
    for _ in range(8):
        rel = path.f(w) - p
        d1, d2 = path.df(w), path.d2f(w)
        slope = float(d1 @ d1 + d2 @ rel)
        if slope <= 0:
            break
        w = float(np.clip(w - float(d1 @ rel) / slope, lo, hi))
    if lap_of is not None:
        w = lap_aligned(w, lap_of, path.period_w)
    return w


def lap_aligned(w_near: float, target_w: float, period_w: float | None) -> float:
    """w_near shifted by whole periods to lie closest to target_w."""
    if period_w is None:
        return w_near
    return w_near + period_w * round((target_w - w_near) / period_w)
