"""Online flight metrics for summary.json (ARCHITECTURE.md "summary.json", DSCVF.md section 7).

Fed once per control step with arrays over the mission fleet (vehicle time). Separation and obstacle clearance are
checked continuously between samples: positions are interpolated linearly between two steps and the closest
approach on that segment is used, so a crossing between samples is not missed.

"Free" figures: `path_error_free_m` uses only the settled samples of an aircraft that has no active
avoidance episode and had none in the previous T_recover seconds; `coordination_error_free` only the settled
samples when no controlled aircraft of the fleet is avoiding. T_recover is per aircraft, given by the caller (the
ground station uses one full turn at the turn limit, 2π/ū = 2π·ρ/V_ground,max). A detour around an obstacle on
the path moves the aircraft off its path by design (DSCVF.md sections 2-3); these keys measure the tracking
between detours, the original keys measure everything.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def segment_min_distance_m(d0: np.ndarray, d1: np.ndarray) -> np.ndarray:
    """Minimum of |d0 + s·(d1 − d0)| over s in [0, 1]; d0, d1 of shape (..., 2)."""
    delta = d1 - d0
    denom = np.sum(delta * delta, axis=-1)
    s = np.where(denom > 0.0, -np.sum(d0 * delta, axis=-1) / np.where(denom > 0.0, denom, 1.0), 0.0)
    s = np.clip(s, 0.0, 1.0)
    closest = d0 + s[..., None] * delta
    return np.hypot(closest[..., 0], closest[..., 1])


def stats_rms_p95_max(samples, empty=None) -> dict:
    """{"rms", "p95", "max"} of |samples| (any shape); `empty` for each when there are none (None: JSON null)."""
    x = np.abs(np.asarray(samples, dtype=float))
    if x.size == 0:
        return {"rms": empty, "p95": empty, "max": empty}
    return {"rms": float(np.sqrt(np.mean(x * x))), "p95": float(np.percentile(x, 95)), "max": float(np.max(x))}


def _rms_max(samples) -> dict:
    stats = stats_rms_p95_max(samples)
    return {"rms": stats["rms"], "max": stats["max"]}


def _min_or_none(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)


def _max_or_none(values: list) -> float | None:
    values = [v for v in values if v is not None]
    return float(max(values)) if values else None


@dataclass
class StepSample:
    """What the control loop observed and commanded at one step (arrays of shape (N,) or (N, 2))."""

    t_s: float                       # vehicle time of the step
    pos_m: np.ndarray                # (N, 2) measured ENU position (latency-compensated)
    measured: np.ndarray             # (N,) bool: a fresh measurement exists (not stale, ever seen)
    controlled: np.ndarray           # (N,) bool: engaged and commanded this step
    w: np.ndarray                    # (N,) virtual coordinates
    path_error_m: np.ndarray         # (N,)
    avoiding: np.ndarray             # (N,) bool
    roll_rad: np.ndarray             # (N,) measured roll
    turn_rate_cmd_rps: np.ndarray    # (N,)
    turn_limit_rps: np.ndarray       # (N,) ū used this step
    bank_cmd_rad: np.ndarray         # (N,) bank the command corresponds to, atan(u·V_air/g)
    bank_limit_rad: np.ndarray       # (N,) φ_max
    metres_per_w: np.ndarray         # (N,) |f'(w)|: path metres per unit of w
    phase: np.ndarray | None = None  # (N,) the consensus' phase s(w) (station/phase.py: spacing in time); None: w
    roll_limit_rad: np.ndarray | None = None   # (N,) the autopilot's bank limit the flown roll is judged against
                                               # (default bank_limit_rad)


@dataclass
class FleetMetrics:
    """Accumulates per-aircraft and fleet metrics; `aircraft_summary` and `fleet_summary` give the JSON parts."""

    safety_radius_m: np.ndarray      # (N,) r_c
    obstacle_center_m: np.ndarray    # (M, 2)
    obstacle_radius_m: np.ndarray    # (M,)
    edges: np.ndarray                # (E, 2) int: coordination graph edges
    w_star: np.ndarray               # (N,) offsets reference
    settle_time_s: float
    recover_time_s: np.ndarray | float = 0.0   # (N,) T_recover after an avoidance episode (free metrics)
    _prev: StepSample | None = None
    _engage_t_s: np.ndarray = field(default=None)  # type: ignore[assignment]
    _path_err: list = field(default_factory=list)
    _coord_w: list = field(default_factory=list)
    _coord_m: list = field(default_factory=list)
    _path_err_free: list = field(default_factory=list)
    _coord_w_free: list = field(default_factory=list)
    _coord_m_free: list = field(default_factory=list)
    _spacing: list = field(default_factory=list)
    _spacing_free: list = field(default_factory=list)
    _last_avoid_t_s: np.ndarray = field(default=None)  # type: ignore[assignment]
    _min_sep_m: np.ndarray = field(default=None)  # type: ignore[assignment]
    _min_clear_m: np.ndarray = field(default=None)  # type: ignore[assignment]
    _pair_in_violation: np.ndarray = field(default=None)  # type: ignore[assignment]
    _obst_in_violation: np.ndarray = field(default=None)  # type: ignore[assignment]
    _controlled_steps: np.ndarray = field(default=None)  # type: ignore[assignment]
    _avoiding_steps: np.ndarray = field(default=None)  # type: ignore[assignment]
    _max_roll_rad: np.ndarray = field(default=None)  # type: ignore[assignment]
    _roll_over_steps: np.ndarray = field(default=None)  # type: ignore[assignment]
    _roll_over_max_rad: np.ndarray = field(default=None)  # type: ignore[assignment]
    _max_u_rps: np.ndarray = field(default=None)  # type: ignore[assignment]
    _min_limit_rps: np.ndarray = field(default=None)  # type: ignore[assignment]
    separation_violations: int = 0
    obstacle_violations: int = 0
    curvature_violations: int = 0
    failsafe_events: int = 0
    steps: int = 0
    first_t_s: float | None = None
    last_t_s: float | None = None

    def __post_init__(self) -> None:
        n = len(self.safety_radius_m)
        m = len(self.obstacle_radius_m)
        self.safety_radius_m = np.asarray(self.safety_radius_m, dtype=float)
        self.obstacle_center_m = np.asarray(self.obstacle_center_m, dtype=float).reshape(m, 2)
        self.obstacle_radius_m = np.asarray(self.obstacle_radius_m, dtype=float)
        self.edges = np.asarray(self.edges, dtype=int).reshape(-1, 2)
        self.w_star = np.asarray(self.w_star, dtype=float)
        self._engage_t_s = np.full(n, np.nan)
        self._path_err = [[] for _ in range(n)]
        self._coord_w = [[] for _ in range(n)]
        self._coord_m = [[] for _ in range(n)]
        self._path_err_free = [[] for _ in range(n)]
        self._coord_w_free = [[] for _ in range(n)]
        self._coord_m_free = [[] for _ in range(n)]
        self._spacing = [[] for _ in range(n)]
        self._spacing_free = [[] for _ in range(n)]
        self._last_avoid_t_s = np.full(n, -np.inf)
        self.recover_time_s = np.broadcast_to(np.asarray(self.recover_time_s, dtype=float), (n,)).copy()
        if np.any(~np.isfinite(self.recover_time_s)) or np.any(self.recover_time_s < 0):
            raise ValueError(f"recover_time_s must be finite and >= 0 seconds (got {self.recover_time_s}); "
                             "pass e.g. 2*pi/turn_limit_rps")
        self._min_sep_m = np.full(n, np.inf)
        self._min_clear_m = np.full(n, np.inf)
        self._pair_in_violation = np.zeros((n, n), dtype=bool)
        self._obst_in_violation = np.zeros((n, m), dtype=bool)
        self._controlled_steps = np.zeros(n, dtype=int)
        self._avoiding_steps = np.zeros(n, dtype=int)
        self._max_roll_rad = np.zeros(n)
        self._roll_over_steps = np.zeros(n, dtype=int)
        self._roll_over_max_rad = np.zeros(n)
        self._max_u_rps = np.zeros(n)
        self._min_limit_rps = np.full(n, np.inf)

    # -- feeding -------------------------------------------------------------------------------------------------
    def record(self, s: StepSample) -> None:
        self.steps += 1
        if self.first_t_s is None:
            self.first_t_s = s.t_s
        self.last_t_s = s.t_s
        newly = s.controlled & np.isnan(self._engage_t_s)
        self._engage_t_s[newly] = s.t_s
        self._record_control(s)
        self._record_coordination(s)
        if self._prev is not None:
            self._record_separation(self._prev, s)
            self._record_clearance(self._prev, s)
        self._prev = s

    def _settled(self, s: StepSample) -> np.ndarray:
        return s.controlled & (s.t_s - self._engage_t_s >= self.settle_time_s)

    def _record_control(self, s: StepSample) -> None:
        c = s.controlled
        self._controlled_steps[c] += 1
        self._avoiding_steps[c & s.avoiding] += 1
        self._max_roll_rad[c] = np.maximum(self._max_roll_rad[c], np.abs(s.roll_rad[c]))
        # the roll flown (ATTITUDE) beyond the autopilot's limit: the commands may be inside it and the aircraft not
        limit = s.bank_limit_rad if s.roll_limit_rad is None else s.roll_limit_rad
        excess = np.where(c, np.abs(s.roll_rad) - limit, 0.0)
        over = c & (excess > 0)
        self._roll_over_steps[over] += 1
        self._roll_over_max_rad[over] = np.maximum(self._roll_over_max_rad[over], excess[over])
        self._max_u_rps[c] = np.maximum(self._max_u_rps[c], np.abs(s.turn_rate_cmd_rps[c]))
        self._min_limit_rps[c] = np.minimum(self._min_limit_rps[c], s.turn_limit_rps[c])
        # Curvature (DSCVF.md section 5): |u| <= ū and |φ_cmd| <= φ_max, with round-off slack only.
        over_u = np.abs(s.turn_rate_cmd_rps) > s.turn_limit_rps * (1.0 + 1e-9) + 1e-12
        over_bank = np.abs(s.bank_cmd_rad) > s.bank_limit_rad * (1.0 + 1e-9) + 1e-12
        self.curvature_violations += int(np.count_nonzero(c & (over_u | over_bank)))
        settled = self._settled(s)
        avoiding = c & s.avoiding
        self._last_avoid_t_s[avoiding] = s.t_s
        free = settled & ~avoiding & (s.t_s - self._last_avoid_t_s >= self.recover_time_s)
        for i in np.flatnonzero(settled):
            self._path_err[i].append(float(s.path_error_m[i]))
        for i in np.flatnonzero(free):
            self._path_err_free[i].append(float(s.path_error_m[i]))

    def _record_coordination(self, s: StepSample) -> None:
        if len(self.edges) == 0:
            return
        settled = self._settled(s)
        a, b = self.edges[:, 0], self.edges[:, 1]
        live = settled[a] & settled[b]
        worst_w = self._worst_edge(s.w, a, b, live)
        phase = s.w if s.phase is None else s.phase
        worst_s = worst_w if s.phase is None else self._worst_edge(phase, a, b, live)
        fleet_free = not np.any(s.controlled & s.avoiding)
        for i in np.flatnonzero(np.isfinite(worst_w)):
            self._coord_w[i].append(float(worst_w[i]))
            self._coord_m[i].append(float(worst_w[i] * s.metres_per_w[i]))
            self._spacing[i].append(float(worst_s[i]))
            if fleet_free:
                self._coord_w_free[i].append(float(worst_w[i]))
                self._coord_m_free[i].append(float(worst_w[i] * s.metres_per_w[i]))
                self._spacing_free[i].append(float(worst_s[i]))

    def _worst_edge(self, x, a, b, live) -> np.ndarray:
        """Per aircraft, the largest |x_a − x_b − Δ_ab| over its live graph edges (−inf without one)."""
        err = np.abs(x[a] - x[b] - (self.w_star[a] - self.w_star[b]))
        worst = np.full(len(x), -np.inf)
        np.maximum.at(worst, a[live], err[live])
        np.maximum.at(worst, b[live], err[live])
        return worst

    def _record_separation(self, p: StepSample, s: StepSample) -> None:
        n = len(s.w)
        if n < 2:
            return
        ok = p.measured & s.measured
        ia, ib = np.triu_indices(n, k=1)
        pair_ok = ok[ia] & ok[ib]
        if not np.any(pair_ok):
            return
        ia, ib = ia[pair_ok], ib[pair_ok]
        d0 = p.pos_m[ia] - p.pos_m[ib]
        d1 = s.pos_m[ia] - s.pos_m[ib]
        sep = segment_min_distance_m(d0, d1) - self.safety_radius_m[ia] - self.safety_radius_m[ib]
        np.minimum.at(self._min_sep_m, ia, sep)
        np.minimum.at(self._min_sep_m, ib, sep)
        bad = sep < 0.0
        was = self._pair_in_violation[ia, ib]
        self.separation_violations += int(np.count_nonzero(bad & ~was))
        self._pair_in_violation[ia, ib] = bad

    def _record_clearance(self, p: StepSample, s: StepSample) -> None:
        m = len(self.obstacle_radius_m)
        ok = p.measured & s.measured
        if m == 0 or not np.any(ok):
            return
        idx = np.flatnonzero(ok)
        d0 = p.pos_m[idx, None, :] - self.obstacle_center_m[None, :, :]
        d1 = s.pos_m[idx, None, :] - self.obstacle_center_m[None, :, :]
        clear = segment_min_distance_m(d0, d1) - self.obstacle_radius_m[None, :] - self.safety_radius_m[idx, None]
        self._min_clear_m[idx] = np.minimum(self._min_clear_m[idx], clear.min(axis=1))
        bad = clear < 0.0
        was = self._obst_in_violation[idx]
        self.obstacle_violations += int(np.count_nonzero(bad & ~was))
        self._obst_in_violation[idx] = bad

    def add_failsafe_event(self) -> None:
        self.failsafe_events += 1

    # -- results -------------------------------------------------------------------------------------------------
    def aircraft_summary(self, i: int) -> dict:
        """The metric keys of one aircraft entry of summary.json (the caller adds identity and link counters)."""
        steps = int(self._controlled_steps[i])
        coord_w = stats_rms_p95_max(self._coord_w[i])
        coord_m = stats_rms_p95_max(self._coord_m[i])
        free_w = stats_rms_p95_max(self._coord_w_free[i])
        free_m = stats_rms_p95_max(self._coord_m_free[i])
        limit = self._min_limit_rps[i]
        return {
            "max_roll_deg_observed": float(np.degrees(self._max_roll_rad[i])),
            "roll_over_limit_steps": int(self._roll_over_steps[i]),
            "roll_over_limit_frac": (int(self._roll_over_steps[i]) / steps) if steps else 0.0,
            "roll_over_limit_max_deg": float(np.degrees(self._roll_over_max_rad[i])),
            "max_turn_rate_cmd_dps": float(np.degrees(self._max_u_rps[i])),
            "turn_rate_limit_dps": _min_or_none(np.degrees(limit)),
            "path_error_m": stats_rms_p95_max(self._path_err[i]),
            "coordination_error": {"rms": coord_w["rms"], "max": coord_w["max"],
                                   "rms_m": coord_m["rms"], "max_m": coord_m["max"]},
            "path_error_free_m": stats_rms_p95_max(self._path_err_free[i]),
            "coordination_error_free": {"rms": free_w["rms"], "max": free_w["max"],
                                        "rms_m": free_m["rms"], "max_m": free_m["max"]},
            "spacing_error": _rms_max(self._spacing[i]),
            "spacing_error_free": _rms_max(self._spacing_free[i]),
            "free_recover_time_s": float(self.recover_time_s[i]),
            "path_error_samples": {"settled": len(self._path_err[i]), "free": len(self._path_err_free[i])},
            "coordination_samples": {"settled": len(self._coord_w[i]), "free": len(self._coord_w_free[i])},
            "min_separation_m": _min_or_none(self._min_sep_m[i]),
            "min_obstacle_clearance_m": _min_or_none(self._min_clear_m[i]),
            "avoidance_active_frac": (self._avoiding_steps[i] / steps) if steps else 0.0,
            "controlled_steps": steps,
        }

    def fleet_summary(self) -> dict:
        """Fleet keys; the worst aircraft's path-error p95 and coordination max, all and free, for a quick read."""
        n = len(self.safety_radius_m)
        worst = lambda key, samples: _max_or_none(  # noqa: E731
            [stats_rms_p95_max(samples[i])[key] for i in range(n)])
        return {
            "path_error_p95_m": worst("p95", self._path_err),
            "path_error_free_p95_m": worst("p95", self._path_err_free),
            "coordination_error_max": worst("max", self._coord_w),
            "coordination_error_free_max": worst("max", self._coord_w_free),
            "spacing_error_max": worst("max", self._spacing),
            "spacing_error_free_max": worst("max", self._spacing_free),
            "min_separation_m": _min_or_none(np.min(self._min_sep_m, initial=np.inf)),
            "min_obstacle_clearance_m": _min_or_none(np.min(self._min_clear_m, initial=np.inf)),
            "separation_violations": int(self.separation_violations),
            "obstacle_violations": int(self.obstacle_violations),
            "curvature_violations": int(self.curvature_violations),
            "roll_max_deg": float(np.degrees(np.max(self._max_roll_rad, initial=0.0))),
            "roll_over_limit_steps": int(np.sum(self._roll_over_steps)),
            "roll_over_limit_frac": float(np.sum(self._roll_over_steps)) / max(int(np.sum(self._controlled_steps)), 1),
            "roll_over_limit_max_deg": float(np.degrees(np.max(self._roll_over_max_rad, initial=0.0))),
            "failsafe_events": int(self.failsafe_events),
        }

    def controlled_time_s(self) -> float:
        if self.first_t_s is None or self.last_t_s is None:
            return 0.0
        return float(self.last_t_s - self.first_t_s)
