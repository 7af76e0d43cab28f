"""The path interface of the catalogue (DSCVF.md "Frames and symbols": a C² curve f(w) with f′, f″).

Every family is one small module exposing a class with this interface; all methods are vectorised over w.
Positions are ENU metres; w is the (unbounded) path parameter.
"""
from __future__ import annotations

import numpy as np


class Path:
    """Base class: subclasses implement ``f``, ``df`` and ``d2f`` for arrays of w."""

    #: Parameter period for closed paths (f(w + period_w) == f(w)), None for open paths.
    period_w: float | None = None

    def f(self, w: np.ndarray) -> np.ndarray:
        """Points f(w), shape (..., 2) in metres."""
        raise NotImplementedError

    def df(self, w: np.ndarray) -> np.ndarray:
        """First derivative f′(w), shape (..., 2), metres per unit w."""
        raise NotImplementedError

    def d2f(self, w: np.ndarray) -> np.ndarray:
        """Second derivative f″(w), shape (..., 2)."""
        raise NotImplementedError

    # Derived quantities shared by every family.
    def turning_sign(self) -> int:
        """+1 for a closed path that winds counter-clockwise (its total turning +2π per lap), −1 clockwise, 0 for
        an open path or a figure whose turning cancels (a figure eight). Cached: a path does not change."""
        cached = getattr(self, "_turning_sign", None)
        if cached is None:
            cached = 0
            if self.period_w is not None:
                w = np.linspace(0.0, self.period_w, 4097)
                d1 = self.df(w)
                heading = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
                turns = (heading[-1] - heading[0]) / (2.0 * np.pi)
                cached = int(np.sign(round(turns)))
            self._turning_sign = cached
        return cached

    def curvature_1pm(self, w: np.ndarray) -> np.ndarray:
        """Unsigned curvature |f′ × f″| / |f′|³ in 1/m."""
        w = np.asarray(w, dtype=float)
        return np.abs(_signed_curvature_1pm(self.df(w), self.d2f(w)))

    def ground_per_progress(self, w: np.ndarray, pos_m: np.ndarray, course_rad: np.ndarray,
                            cos_min: float) -> np.ndarray:
        """Ground distance flown per metre of progress of the foot point f(w) along the path: the Frenet
        kinematics of the projection, ṡ = V_g·cos χ / (1 − κ·e_n), inverted. χ is the course against the
        tangent, e_n the offset to the tangent's left, κ the signed curvature (> 0 turning left). cos χ is
        floored at cos_min (a course across or against the path makes no progress at any speed), 1 − κ·e_n at 0
        (beyond the centre of curvature)."""
        w = np.asarray(w, dtype=float)
        d1, d2 = self.df(w), self.d2f(w)
        speed = np.maximum(np.hypot(d1[..., 0], d1[..., 1]), 1e-12)
        tx, ty = d1[..., 0] / speed, d1[..., 1] / speed
        kappa = _signed_curvature_1pm(d1, d2)
        e = np.asarray(pos_m, dtype=float) - self.f(w)
        e_n = -ty * e[..., 0] + tx * e[..., 1]
        cos_chi = tx * np.cos(course_rad) + ty * np.sin(course_rad)
        return np.maximum(1.0 - kappa * e_n, 0.0) / np.clip(cos_chi, cos_min, 1.0)

    def sample_w(self, count: int = 2000, w_range: tuple[float, float] | None = None) -> np.ndarray:
        """Parameter samples covering one period (closed) or ``w_range`` (open)."""
        if w_range is None:
            if self.period_w is None:
                raise ValueError("open path: give w_range")
            w_range = (0.0, self.period_w)
        return np.linspace(w_range[0], w_range[1], count, endpoint=self.period_w is None)

    def max_curvature_1pm(self, w_range: tuple[float, float] | None = None, count: int = 4000) -> float:
        return float(np.max(self.curvature_1pm(self.sample_w(count, w_range))))

    def extent_m(self, w_range: tuple[float, float] | None = None) -> float:
        """Half of the larger side of the bounding box (a characteristic size, e.g. for the length scale ℓ)."""
        pts = self.f(self.sample_w(2000, w_range))
        span = pts.max(axis=0) - pts.min(axis=0)
        return float(0.5 * span.max())


def _signed_curvature_1pm(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """(f′ × f″) / |f′|³ in 1/m, > 0 where the path turns left."""
    cross = d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0]
    return cross / np.maximum(np.hypot(d1[..., 0], d1[..., 1]), 1e-12) ** 3
