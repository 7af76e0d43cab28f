"""Field gains from the aircraft's physics and the path's geometry, and the predicted loops of any gains
(DSCVF.md section 9, "Derived gains"; decisions/derived-gains.md).

The field's direction does not depend on ℓ (R2): X_P,12 = (f′ − k·φ)/ℓ, so the path gain k = |f′|/d turns an
aircraft e metres off its path onto it at atan(e/d), with d a convergence distance in metres. The consensus moves a
virtual point at v·k_c·c/|f′| w-units per second, so k_c = |f′|/(v·T_c) gives a spacing time constant T_c in
seconds. Both are then the same flight at every path size. What sets d and T_c:
- the heading loop: an autopilot realises a turn command τ late (roll-in and link), so the heading law's crossover
  k_θ = π/(4τ) keeps 45° of phase margin (the loop k_θ·e^(−sτ)/s);
- the path loop closes around it, at most 1/CONVERGENCE_BANDWIDTH_RATIO of that crossover: d ≥ ratio·V/k_θ;
- the field's own turns, 2/(3√3)/d at most for χ = atan(e/d), plus the path's curvature stay within
  FIELD_TURN_SHARE of the aircraft's 1/ρ;
- the explicit w update (dscvf.py step 10) stays monotone: its rate (v/ℓ)·(k·|f̃′|max + k_c·λ_max/|f̃′|min) times
  one control period ≤ W_RATE_PERIOD_MAX; ℓ is raised above extent/5 where it would not be.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

HEADING_LAG_S = 0.8                 # an autopilot's turn-command lag when its profile gives none (lag-margin.md)
HEADING_PHASE_MARGIN_DEG = 45.0     # the heading law's crossover keeps this much phase against the lag
CONVERGENCE_BANDWIDTH_RATIO = 5.0   # the path loop closes this many times slower than the heading loop
FIELD_TURN_SHARE = 0.8              # the converging field turns at most this share of 1/ρ (the rest: gusts, lag)
STREAMLINE_CURVATURE = 2.0 / (3.0 * math.sqrt(3.0))   # max curvature × d of the streamlines of χ = atan(e/d)
SPACING_TIME_S = 1.0                # the consensus's fastest mode: this time constant in seconds
W_RATE_PERIOD_MAX = 1.0             # w update's rate × control period (Euler: < 2 stable, < 1 monotone)
HEADING_MARGIN_WARN_DEG = 30.0      # a predicted loop with less phase margin than this is warned about
PATH_SAMPLES = 4000


@dataclass(frozen=True)
class PathStats:
    """What the gains need of the mission's paths (all of them: the worst case of each)."""
    speed_min_m: float        # min |f′| over a period (open: the given segment), metres per w unit
    speed_median_m: float
    speed_max_m: float
    curvature_max_1pm: float


def path_stats(paths) -> PathStats:
    mins, meds, maxs, kappas = [], [], [], []
    for path in paths:
        w = path.sample_w(PATH_SAMPLES)
        d1 = path.df(w)
        speed = np.hypot(d1[:, 0], d1[:, 1])
        med = float(np.median(speed))
        mins.append(max(float(np.min(speed)), 0.2 * med))    # a near-cusp sample does not set the whole path's gain
        meds.append(med)
        maxs.append(float(np.max(speed)))
        kappas.append(float(np.max(path.curvature_1pm(w))))
    return PathStats(min(mins), float(np.median(meds)), max(maxs), max(kappas))


@dataclass(frozen=True)
class Vehicles:
    """The aircraft side of the derivation: the fastest ground speed and the widest turn set the gains."""
    ground_speed_max_mps: float
    turn_radius_m: float
    heading_lag_s: float


@dataclass
class Derivation:
    """The derived defaults and why (validate prints `text`)."""
    law: str
    k_theta: float
    k_path: float
    k_c: float
    length_scale_m: float
    convergence_m: float
    notes: list[str] = field(default_factory=list)
    prediction: "LoopPrediction | None" = None    # the loops of the gains flown (derived or given)


def heading_gain(heading_lag_s: float) -> float:
    """k_θ whose loop k_θ·e^(−sτ)/s keeps HEADING_PHASE_MARGIN_DEG: crossover ω = k_θ, margin 90° − k_θ·τ."""
    return math.radians(90.0 - HEADING_PHASE_MARGIN_DEG) / heading_lag_s


def convergence_distance_m(vehicles: Vehicles, k_theta: float, stats: PathStats) -> float:
    """d: the path loop CONVERGENCE_BANDWIDTH_RATIO below the heading loop, and the field's turns within
    FIELD_TURN_SHARE of 1/ρ beyond the path's own curvature (a path too tight for that keeps the loop bound; validate
    refuses paths tighter than ρ)."""
    d_loop = CONVERGENCE_BANDWIDTH_RATIO * vehicles.ground_speed_max_mps / k_theta
    spare_1pm = FIELD_TURN_SHARE / vehicles.turn_radius_m - stats.curvature_max_1pm
    d_turn = STREAMLINE_CURVATURE / spare_1pm if spare_1pm > 0 else d_loop
    return max(d_loop, d_turn)


def w_rate_1ps(speed_mps: float, length_scale_m: float, k_path: float, k_c: float, lambda_max: float,
               stats: PathStats) -> float:
    """Upper bound of |∂ẇ/∂w| on the path (R11): (v/ℓ)·(k·|f̃′|max + k_c·λ_max/|f̃′|min)."""
    ell = length_scale_m
    return (speed_mps / ell) * (k_path * stats.speed_max_m / ell + k_c * lambda_max * ell / stats.speed_min_m)


def min_length_scale_m(speed_mps: float, k_path: float, k_c: float, lambda_max: float, stats: PathStats,
                       period_s: float) -> float:
    """The smallest ℓ whose w update is monotone at this control period. The path term's rate falls as 1/ℓ², the
    consensus term's does not depend on ℓ: solve v·k·|f′|max/ℓ² = W_RATE_PERIOD_MAX/dt − v·k_c·λ_max/|f′|min."""
    budget = W_RATE_PERIOD_MAX / period_s - speed_mps * k_c * lambda_max / stats.speed_min_m
    if budget <= 0 or k_path == 0:
        return 0.0
    return math.sqrt(speed_mps * k_path * stats.speed_max_m / budget)


def derive(stats: PathStats, vehicles: Vehicles, lambda_max: float, rate_hz: float,
           auto_length_scale_m: float) -> Derivation:
    """Defaults for law, k_θ, k1 = k2, k_c and the auto ℓ (DSCVF.md section 9)."""
    v = vehicles.ground_speed_max_mps
    k_theta = heading_gain(vehicles.heading_lag_s)
    d = convergence_distance_m(vehicles, k_theta, stats)
    k_path = stats.speed_min_m / d
    k_c = stats.speed_median_m / (v * SPACING_TIME_S * max(1.0, lambda_max / 4.0))
    # the consensus alone must fit the w budget too: its rate v·k_c·λ/|f′|min does not fall with ℓ
    k_c = min(k_c, 0.5 * W_RATE_PERIOD_MAX * rate_hz * stats.speed_min_m / (v * max(lambda_max, 1e-9)))
    ell = max(auto_length_scale_m, min_length_scale_m(v, k_path, k_c, lambda_max, stats, 1.0 / rate_hz))
    notes = [f"heading lag {vehicles.heading_lag_s:g} s -> k_theta {k_theta:.3g} 1/s "
             f"({HEADING_PHASE_MARGIN_DEG:g} deg phase margin)",
             f"convergence distance {d:.4g} m at {v:.3g} m/s (turn radius {vehicles.turn_radius_m:.4g} m) -> "
             f"k1 = k2 {k_path:.3g}",
             f"spacing time constant {SPACING_TIME_S:g} s (graph lambda_max {lambda_max:.3g}) -> k_c {k_c:.3g}"]
    if ell > auto_length_scale_m * (1 + 1e-9):
        notes.append(f"length scale raised from {auto_length_scale_m:.4g} m to {ell:.4g} m so the w update stays "
                     f"monotone at {rate_hz:g} Hz")
    return Derivation("feedforward", k_theta, k_path, k_c, ell, d, notes)


@dataclass(frozen=True)
class LoopPrediction:
    """Margins of the loops a set of gains makes with an aircraft (validate reports them)."""
    heading_margin_deg: float     # the heading law against the lag
    path_margin_deg: float        # the path loop (cross-track) around the heading loop; nan if it never crosses
    convergence_m: float          # d = |f′|min / k, the stiffest point of the paths
    field_turn_share: float       # (2/(3√3)/d + κ_max)·ρ: 1 uses the whole turn limit to converge
    w_rate_period: float          # w update's rate × control period


def predict(k_theta: float, k_path: float, k_c: float, length_scale_m: float, law: str, stats: PathStats,
            vehicles: Vehicles, lambda_max: float, rate_hz: float) -> LoopPrediction:
    tau = vehicles.heading_lag_s
    v = vehicles.ground_speed_max_mps
    heading_pm = 90.0 - math.degrees(k_theta * tau)
    d = stats.speed_min_m / k_path if k_path > 0 else math.inf
    path_pm = _path_margin_deg(k_theta, tau, v, d, law) if math.isfinite(d) else math.nan
    share = (STREAMLINE_CURVATURE / d + stats.curvature_max_1pm) * vehicles.turn_radius_m
    rate = w_rate_1ps(v, length_scale_m, k_path, k_c, lambda_max, stats) / rate_hz
    return LoopPrediction(heading_pm, path_pm, d, share, rate)


def _path_margin_deg(k_theta: float, tau_s: float, v_mps: float, d_m: float, law: str) -> float:
    """Phase margin of the cross-track loop L = (v/(d·s))·T(s), T the heading loop closed round the lag:
    T = k·e^(−sτ)/(s + k·e^(−sτ)) (paper law) or (s + k)·e^(−sτ)/(s + k·e^(−sτ)) (the feed-forward of θ̇_d)."""
    omega = np.logspace(-4, 2, 6000)
    s = 1j * omega
    delay = np.exp(-s * tau_s)
    num = (s + k_theta) * delay if law == "feedforward" else k_theta * delay
    loop = (v_mps / (d_m * s)) * num / (s + k_theta * delay)
    mag = np.abs(loop)
    cross = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    if len(cross) == 0:
        return math.nan
    phase = np.unwrap(np.angle(loop))
    return float(180.0 + np.degrees(phase[cross[0]]))


def laplacian_lambda_max(laplacian) -> float:
    """Largest eigenvalue of the graph Laplacian (0 for no edges)."""
    dense = laplacian.toarray() if hasattr(laplacian, "toarray") else np.asarray(laplacian)
    if dense.size == 0:
        return 0.0
    return float(np.max(np.linalg.eigvalsh(dense)))
