"""The one place a campaign knows its flight model: fly(plan, duration_s, seed) -> the figures of one flight.

The model is the ground station's own decision code flying the fixed-wing model (sim.kinematic.gcs.fly_plan: the
rig's roll and course lags, the speed law, the wind; decisions/kinematic-gcs-model.md), every aircraft engaged at its
start. The figures are summary.json's fleet keys (ARCHITECTURE.md), from the GCS's own FleetMetrics: path errors are
the distance to the own virtual point, "free" outside avoidance and one full turn (2π/ū) after it; coordination is
the worst |w_i − w_j − Δ_ij| over the graph's edges (null without edges), spacing the same on the consensus' phase
(spacing in time in strong wind); separation and tower clearance are checked continuously on every model step.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

MODEL = "kinematic-gcs"
SETTLE_FRACTION_MAX = 0.5    # statistics start after the mission's settle time, but at most half-way through


def fly(plan, duration_s: float, seed: int, plot_dir=None) -> dict:
    """Fly a resolved mission Plan for duration_s; the figures of the flight (plus trajectory plots in plot_dir)."""
    from sim.kinematic.gcs import fly_plan_series

    control = plan.mission.control
    settle_s = min(float(control.settle_time_s), SETTLE_FRACTION_MAX * float(duration_s))
    mission = plan.mission.model_copy(update={"control": control.model_copy(update={"settle_time_s": settle_s})})
    plan = dataclasses.replace(plan, mission=mission)
    flight = fly_plan_series(plan, duration_s=duration_s, seed=seed)
    summary = flight.summary
    f, aircraft = summary["fleet"], summary["aircraft"]
    return {
        "model": MODEL,
        "separation_violations": int(f["separation_violations"]),
        "obstacle_violations": int(f["obstacle_violations"]),
        "curvature_violations": int(f["curvature_violations"]),
        "min_separation_m": f["min_separation_m"] if plan.n > 1 else None,
        "min_obstacle_clearance_m": f["min_obstacle_clearance_m"] if len(plan.obstacle_names) else None,
        "path_error_p95_m": f["path_error_p95_m"],
        "path_error_free_p95_m": f["path_error_free_p95_m"],
        "path_error_free_max_m": _max([a["path_error_free_m"]["max"] for a in aircraft]),
        "coordination_error_max": f["coordination_error_max"],
        "coordination_error_max_m": _max([a["coordination_error"]["max_m"] for a in aircraft]),
        "spacing_error_max": f.get("spacing_error_max"),
        "avoidance_active_frac": float(np.mean([a["avoidance_active_frac"] for a in aircraft])),
        "episodes": int(f.get("episodes", 0)),
        "flight_s": float(duration_s),
        "settle_s": settle_s,
        "wall_s": float(summary["wall_time_s"]),
        "plots": _plot(flight, plan, plot_dir) if plot_dir is not None else [],
    }


def _plot(flight, plan, plot_dir) -> list[str]:
    from pathlib import Path as FsPath

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.kinematic.plots import draw_trajectories
    from sim.kinematic.simulator import RunResult, scenario_from_plan
    scenario = scenario_from_plan(plan, dt_s=flight.summary["dt_s"], duration_s=max(flight.summary["sim_time_s"],
                                                                                     1e-3))
    result = RunResult(scenario=scenario, t_s=flight.t_s, pos_m=flight.pos_m, course_rad=flight.course_rad,
                       w=flight.w, gamma=flight.gamma, path_error_m=flight.path_error_m,
                       turn_rate_cmd_rps=flight.turn_rate_cmd_rps, avoiding=flight.avoiding, monitor=None)
    out = FsPath(plot_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_trajectories(ax, result, title=scenario.name)
    fig.tight_layout()
    file = out / f"{scenario.name}-trajectories.png"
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
