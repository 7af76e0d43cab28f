"""Ellipse with semi-axes a (along x before rotation) and b, centre c, rotated by rotation_deg (CCW).

Clockwise: f(w) = c + Rot·(a sin w, b cos w) (the circle's convention, a = b = R gives Circle);
counter-clockwise: f(w) = c + Rot·(a cos w, b sin w). Curvature a/b² at the ends of the a-axis, b/a² at the b-axis.
"""
from __future__ import annotations

import numpy as np

from .base import Path


class Ellipse(Path):
    period_w = 2.0 * np.pi

    def __init__(self, semi_axis_x_m: float, semi_axis_y_m: float, center_m=(0.0, 0.0),
                 rotation_deg: float = 0.0, clockwise: bool = True):
        for name, value in (("semi_axis_x_m", semi_axis_x_m), ("semi_axis_y_m", semi_axis_y_m)):
            if not value > 0:
                raise ValueError(f"ellipse {name} must be > 0, got {value}")
        self.semi_axis_x_m = float(semi_axis_x_m)
        self.semi_axis_y_m = float(semi_axis_y_m)
        self.center_m = np.asarray(center_m, dtype=float)
        self.rotation_deg = float(rotation_deg)
        self.clockwise = bool(clockwise)
        ang = np.radians(self.rotation_deg)
        self._rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])

    def _local(self, w, order: int) -> np.ndarray:
        """Unrotated (x, y) derivative of the given order; sin/cos derivatives cycle with period 4."""
        w = np.asarray(w, dtype=float)
        # d^k/dw^k sin w = sin(w + kπ/2), cos likewise.
        shift = order * np.pi / 2.0
        s, c = np.sin(w + shift), np.cos(w + shift)
        x, y = (s, c) if self.clockwise else (c, s)
        return np.stack((self.semi_axis_x_m * x, self.semi_axis_y_m * y), axis=-1)

    def f(self, w):
        return self.center_m + self._local(w, 0) @ self._rot.T

    def df(self, w):
        return self._local(w, 1) @ self._rot.T

    def d2f(self, w):
        return self._local(w, 2) @ self._rot.T
