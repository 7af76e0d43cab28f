"""Closed C² periodic cubic spline through user waypoints (metres), in the order given.

Knots are placed by chord length and scaled so that w ∈ [0, 2π) is one lap (period 2π); f′ and f″ are the
spline's own derivatives, so the curve is C² everywhere including the seam.
"""
from __future__ import annotations

import numpy as np

from .base import Path


class Spline(Path):
    period_w = 2.0 * np.pi

    def __init__(self, waypoints_m):
        pts = np.asarray(waypoints_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
            raise ValueError(f"spline waypoints_m must be a list of at least 3 [x, y] points, got shape {pts.shape}")
        if np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]  # a repeated first point is accepted; the spline closes itself
        closed = np.vstack([pts, pts[:1]])
        chord_m = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        if np.any(chord_m <= 0):
            bad = int(np.argmin(chord_m))
            raise ValueError(f"spline waypoints_m[{bad}] and the next waypoint coincide; remove the duplicate")
        if pts.shape[0] < 3:
            raise ValueError("spline waypoints_m needs at least 3 distinct points")
        knots_w = np.concatenate([[0.0], np.cumsum(chord_m)]) * (2.0 * np.pi / chord_m.sum())
        knots_w[-1] = 2.0 * np.pi
        self.waypoints_m = pts
        self.knots_w = knots_w
        # imported on first use: scipy.interpolate alone takes 0.5-1.5 s to import, most of `dscvf-gcs validate`'s
        # 2 s bound for a mission without a spline (ARCHITECTURE.md "Mission files: what validate refuses")
        from scipy.interpolate import CubicSpline
        self._spline = CubicSpline(knots_w, closed, bc_type="periodic")

    def _eval(self, w, order: int):
        w = np.asarray(w, dtype=float)
        return self._spline(np.mod(w, self.period_w), order)

    def f(self, w):
        return self._eval(w, 0)

    def df(self, w):
        return self._eval(w, 1)

    def d2f(self, w):
        return self._eval(w, 2)
