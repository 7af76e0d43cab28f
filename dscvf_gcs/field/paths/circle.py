"""Circle: f(w) = c + R·(sin w, cos w) clockwise (the paper's Fig. 4 path, R = 5), or c + R·(cos w, sin w)
counter-clockwise."""
from __future__ import annotations

import numpy as np

from .base import Path


class Circle(Path):
    period_w = 2.0 * np.pi

    def __init__(self, radius_m: float, center_m: tuple[float, float] = (0.0, 0.0), clockwise: bool = True):
        if not radius_m > 0:
            raise ValueError(f"circle radius_m must be > 0, got {radius_m}")
        self.radius_m = float(radius_m)
        self.center_m = np.asarray(center_m, dtype=float)
        self.clockwise = bool(clockwise)

    def _sc(self, w):
        w = np.asarray(w, dtype=float)
        return np.sin(w), np.cos(w)

    def f(self, w):
        s, c = self._sc(w)
        xy = (s, c) if self.clockwise else (c, s)
        return self.center_m + self.radius_m * np.stack(xy, axis=-1)

    def df(self, w):
        s, c = self._sc(w)
        xy = (c, -s) if self.clockwise else (-s, c)
        return self.radius_m * np.stack(xy, axis=-1)

    def d2f(self, w):
        s, c = self._sc(w)
        xy = (-s, -c) if self.clockwise else (-c, -s)
        return self.radius_m * np.stack(xy, axis=-1)
