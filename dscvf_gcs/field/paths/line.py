"""Straight line through start_m and end_m (an open path, period None).

f(w) = start + (w / 2π)·(end − start): w ∈ [0, 2π] spans the given segment (the same "2π per lap" scale as the
closed families) and the line continues beyond it in both directions.
"""
from __future__ import annotations

import numpy as np

from .base import Path


class Line(Path):
    period_w = None
    #: The w range of the given segment, used where a finite sample is needed (extent, curvature).
    segment_w = (0.0, 2.0 * np.pi)

    def __init__(self, start_m, end_m):
        self.start_m = np.asarray(start_m, dtype=float)
        self.end_m = np.asarray(end_m, dtype=float)
        if self.start_m.shape != (2,) or self.end_m.shape != (2,):
            raise ValueError(f"line start_m and end_m must be [x, y] pairs, got {start_m} and {end_m}")
        if not np.linalg.norm(self.end_m - self.start_m) > 0:
            raise ValueError(f"line start_m and end_m must differ, both are {list(start_m)}")
        self._d1 = (self.end_m - self.start_m) / (2.0 * np.pi)

    def f(self, w):
        w = np.asarray(w, dtype=float)
        return self.start_m + w[..., None] * self._d1

    def df(self, w):
        w = np.asarray(w, dtype=float)
        return np.broadcast_to(self._d1, w.shape + (2,)).copy()

    def d2f(self, w):
        w = np.asarray(w, dtype=float)
        return np.zeros(w.shape + (2,))

    def sample_w(self, count: int = 2000, w_range=None):
        return super().sample_w(count, self.segment_w if w_range is None else w_range)
