"""The one place a campaign knows its flight model: fly(plan, duration_s, seed) -> the figures of one flight.

The model is the kinematic fleet (sim.kinematic: unicycles at the nominal airspeed, the exact arc per step) stepped
at the mission's control rate, as the ground station steps the field. The figures follow summary.json's fleet keys
(ARCHITECTURE.md): path errors are the distance to the own virtual point, "free" outside avoidance and one full turn
(2π/ū) after it; coordination is the worst |w_i − w_j − Δ_ij| over the graph's edges, null without edges.
"""
from __future__ import annotations

import math

import numpy as np

MODEL = "kinematic"
SETTLE_FRACTION_MAX = 0.5    # statistics start after the mission's settle time, but at most half-way through


def fly(plan, duration_s: float, seed: int, plot_dir=None) -> dict:
    """Fly a resolved mission Plan for duration_s; the figures of the flight (plus trajectory plots in plot_dir)."""
    from sim.kinematic import metrics, run, scenario_from_plan

    rate_hz = float(plan.mission.control.rate_hz)
    scenario = scenario_from_plan(plan, dt_s=1.0 / rate_hz, duration_s=duration_s, seed=seed)
    scenario.settle_s = min(scenario.settle_s, SETTLE_FRACTION_MAX * duration_s)
    result = run(scenario)
    mon = result.monitor
    after = result.t_s >= scenario.settle_s
    free = after[:, None] & ~_near_avoidance(result, np.asarray(scenario.robots.turn_limit_rps, dtype=float))
    perr = result.path_error_m
    edges_i, edges_j = metrics.laplacian_edges(scenario.coordination.laplacian)
    coord_w = coord_m = None
    if len(edges_i):
        err = np.abs(metrics.pair_errors(result.w[after], scenario.coordination.w_star, edges_i, edges_j))
        speed_w = np.stack([np.hypot(*_df(scenario, w_t).T) for w_t in result.w[after]])
        err_m = err * 0.5 * (speed_w[:, edges_i] + speed_w[:, edges_j])
        coord_w, coord_m = _max(err), _max(err_m)
    return {
        "model": MODEL,
        "separation_violations": int(mon.separation_violations),
        "obstacle_violations": int(mon.obstacle_violations),
        "curvature_violations": int(np.sum(result.counters["curvature_violations"])),
        "min_separation_m": _finite(np.min(mon.min_separation_m)) if plan.n > 1 else None,
        "min_obstacle_clearance_m": _finite(np.min(mon.min_obstacle_clearance_m)) if len(plan.obstacle_names)
        else None,
        "path_error_p95_m": _p95(perr[after]),
        "path_error_free_p95_m": _p95(perr[free]),
        "path_error_free_max_m": _max(perr[free]),
        "coordination_error_max": coord_w,
        "coordination_error_max_m": coord_m,
        "avoidance_active_frac": float(np.mean(result.avoiding)),
        "episodes": int(result.counters["episodes"]),
        "flight_s": float(duration_s),
        "settle_s": float(scenario.settle_s),
        "wall_s": float(result.wall_time_s),
        "plots": _plot(result, plot_dir) if plot_dir is not None else [],
    }


def _df(scenario, w):
    from sim.kinematic.simulator import PathEval
    return PathEval(scenario.paths, scenario.robots.path_index).df(w)


def _near_avoidance(result, turn_limit_rps: np.ndarray) -> np.ndarray:
    """(T, N): avoiding, or within one full turn 2π/ū after an episode."""
    avoid = np.asarray(result.avoiding, dtype=bool)
    if result.t_s.size < 2:
        return avoid
    dt = float(result.t_s[1] - result.t_s[0])
    out = np.zeros_like(avoid)
    for i in range(avoid.shape[1]):
        window = max(1, int(math.ceil(2.0 * math.pi / turn_limit_rps[i] / dt)))
        out[:, i] = np.convolve(avoid[:, i].astype(float), np.ones(window + 1), mode="full")[:avoid.shape[0]] > 0
    return out


def _plot(result, plot_dir) -> list[str]:
    from pathlib import Path as FsPath

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.kinematic.plots import draw_trajectories
    out = FsPath(plot_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_trajectories(ax, result, title=result.scenario.name)
    fig.tight_layout()
    file = out / f"{result.scenario.name}-trajectories.png"
    fig.savefig(file, dpi=100)
    plt.close(fig)
    return [file.name]


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _p95(values):
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.percentile(x, 95)) if x.size else None


def _max(values):
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else None
