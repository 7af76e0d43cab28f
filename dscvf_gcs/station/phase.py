"""Spacing in time on a closed path in strong wind (docs/design/decisions/wind-spacing.md).

DSCVF's consensus holds w_i − w_j = Δ_ij (section 1), which needs every aircraft at one ground speed. In a wind
where no one ground speed is flyable on every course of the path (laws.ground_speed_band_mps is empty), the ground
speed must swing each lap; w spacing then cannot stay constant, and a consensus on w pushes each virtual point off
its aircraft along the path instead (path error). What stays constant is the spacing in time. The phase

    s(w) = P·τ(w)/τ(P),  τ(w) = ∫ |f′(w)| / g(w) dw,

with g the ground-speed profile closest to the planned speed that the path can fly, advances at one rate for every
aircraft flying g; the consensus is then taken on s (c = −L(s(w) − w*)), so even offsets are even in time. Where
one ground speed is flyable everywhere g is constant and s(w) = w exactly: the paper's consensus.
"""
from __future__ import annotations

import numpy as np

from dscvf_gcs.station.laws import ground_speed_band_mps

PHASE_SAMPLES = 512        # samples of w over one period


class PhaseMap:
    """s(w) of one closed path for a wind and an airspeed band; `identity` where g is constant."""

    def __init__(self, path, wind_enu_mps, airspeed_lo_mps: float, airspeed_hi_mps: float, planned_mps: float):
        self.period_w = path.period_w
        w = np.linspace(0.0, self.period_w, PHASE_SAMPLES + 1)
        d1 = path.df(w)
        metres_per_w = np.hypot(d1[:, 0], d1[:, 1])
        course = np.arctan2(d1[:, 1], d1[:, 0])
        lo, hi = ground_speed_band_mps(airspeed_lo_mps, airspeed_hi_mps, wind_enu_mps, course[:-1])
        self.identity = lo <= hi
        if self.identity:
            self.w_grid = self.s_grid = w
            self.ground_speed_grid_mps = np.full_like(w, float(np.clip(planned_mps, lo, hi)))
            return
        # each course's own flyable range, and the profile nearest the middle of the fleet band
        band = np.array([ground_speed_band_mps(airspeed_lo_mps, airspeed_hi_mps, wind_enu_mps, np.array([c]))
                         for c in course])
        g = np.clip(0.5 * (lo + hi), band[:, 0], band[:, 1])
        dtau = 0.5 * (metres_per_w[1:] / g[1:] + metres_per_w[:-1] / g[:-1]) * np.diff(w)
        tau = np.concatenate([[0.0], np.cumsum(dtau)])
        self.w_grid = w
        self.s_grid = self.period_w * tau / tau[-1]
        self.ground_speed_grid_mps = g

    def s(self, w) -> np.ndarray:
        """The phase of w (never wrapped, like w: s(w + P) = s(w) + P)."""
        w = np.asarray(w, dtype=float)
        if self.identity:
            return w.copy()
        laps = np.floor(w / self.period_w)
        return laps * self.period_w + np.interp(w - laps * self.period_w, self.w_grid, self.s_grid)

    def ds_dw(self, w) -> np.ndarray:
        w = np.asarray(w, dtype=float)
        if self.identity:
            return np.ones_like(w)
        slope = np.diff(self.s_grid) / np.diff(self.w_grid)
        k = np.clip(np.searchsorted(self.w_grid, np.mod(w, self.period_w), side="right") - 1, 0, len(slope) - 1)
        return slope[k]

    def ground_speed_mps(self, w) -> np.ndarray:
        """The planned ground speed g at w (the speed law's centre)."""
        w = np.asarray(w, dtype=float)
        return np.interp(np.mod(w, self.period_w), self.w_grid, self.ground_speed_grid_mps)
