"""Benchmark: DSCVF against the strongest baselines on the scenario suite S0–S7 (BENCHMARKS.md).

    python -m sim.bench [--quick] [--out DIR] [--families S1 S4] [--scales paper uav] [--methods dscvf cbf]
                        [--seeds K] [--max-duration S] [--no-plots] [--engine local|ray] [--workers K]
    python -m sim.bench --cost [--sizes 10 100 1000] [--out DIR]
    python -m sim.bench merge OUT DIR1 DIR2 ...      (one report from runs made in parallel)

Every method flies the same seeded scenarios in the kinematic simulator (sim.kinematic.run) behind `dscvf_step`'s
signature, with the same turn-rate limit ū: a demand beyond ū is clipped and counted. Prints method × scenario
tables (violations, success rate, min separation / clearance, path and coordination errors, detour ratio,
saturation, clipped demand), writes DIR/bench.json, DIR/tables.md and DIR/plots/*.png. Each flight is one sim.engine
task (a local process pool or Ray tasks; a flight whose process died is run again); bench.json is rewritten with the
finished runs as they come (`complete: false` until the end and after an interrupt). `--cost` times each
controller per aircraft-step for N = 10, 100, 1000 (single thread) and fits the growth exponent.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path as FsPath

os.environ.setdefault("OMP_NUM_THREADS", "1")      # single-thread benchmarks (pyrvo may use OpenMP)

import numpy as np  # noqa: E402

from dscvf_gcs.field import Sensed, dscvf_step, with_robot_velocities, wrap_angle  # noqa: E402
from sim import kinematic  # noqa: E402
from sim.bench import scenarios  # noqa: E402
from sim.bench.baselines.cbf_filter import cbf_filter_step  # noqa: E402
from sim.bench.baselines.composite_gvf import composite_gvf_step  # noqa: E402
from sim.bench.baselines.gvf_only import gvf_only_step  # noqa: E402
from sim.bench.baselines.orca import orca_step  # noqa: E402
from sim.engine import ENGINES  # noqa: E402
from sim.kinematic import metrics  # noqa: E402

# ---------------------------------------------------------------- methods
SAFETY_RADIUS = object()     # a dscvf_variant value: the fleet's largest safety radius r_c (metres)


def dscvf_variant(**changes):
    """`dscvf_step` with FieldOptions changed (the DSCVF.md options: γ ≡ 1, γ ≡ 2, literal eq. 13, ...)."""
    cache = {}

    def step(paths, robots, memory, obstacles, sensed, coordination, options, dt_s):
        r_c = float(np.max(robots.safety_radius_m, initial=0.0))
        key = (options, r_c)
        if key not in cache:
            cache[key] = dataclasses.replace(options, **{k: r_c if v is SAFETY_RADIUS else v
                                                         for k, v in changes.items()})
        options = cache[key]
        if options.trigger == "relative":        # the fleet's sensed discs move: v·(cos θ, sin θ) as seen
            sensed = with_robot_velocities(sensed, robots)
        return dscvf_step(paths, robots, memory, obstacles, sensed, coordination, options, dt_s)
    step.__name__ = "dscvf_" + "_".join(f"{k}_{'r_c' if v is SAFETY_RADIUS else v}" for k, v in changes.items())
    return step


METHODS = {
    "dscvf": dscvf_variant(),                                   # adaptive latched γ, paper rule (the default)
    "dscvf-sym": dscvf_variant(avoidance="symmetric"),
    "gamma=1": dscvf_variant(gamma=1.0),
    "gamma=2": dscvf_variant(gamma=2.0),
    "literal": dscvf_variant(reactive="literal"),
    "unlatched": dscvf_variant(gamma="adaptive-unlatched"),
    # beyond DSCVF.md (field options, off by default): the relative-motion trigger for moving discs and a latched-γ
    # margin of one safety radius r_c (0.2 m at paper scale, 10 m at UAV scale)
    "dscvf-rel": dscvf_variant(trigger="relative"),
    "dscvf-rel-sym": dscvf_variant(trigger="relative", avoidance="symmetric"),
    "dscvf-margin": dscvf_variant(gamma_margin_m=SAFETY_RADIUS),
    "dscvf-rel-margin": dscvf_variant(trigger="relative", gamma_margin_m=SAFETY_RADIUS),
    # w kept abreast while avoiding; with it, a tower's level at the circle the trigger certified (gamma: reachable)
    # and the relative trigger: the options missions/loiter.yaml flies (docs/design/decisions/gamma-reachable.md)
    "dscvf-abreast": dscvf_variant(w_episode="abreast"),
    "dscvf-rel-reach": dscvf_variant(trigger="relative", gamma="reachable", w_episode="abreast"),
    # the turn command keeps a full turn clear of the towers being avoided (docs/design/decisions/tower-guard.md):
    # alone on the paper's field, and with the options above (what missions/loiter.yaml flies)
    "dscvf-guard": dscvf_variant(guard="towers"),
    "dscvf-rel-reach-guard": dscvf_variant(trigger="relative", gamma="reachable", w_episode="abreast", guard="towers"),
    # and pairs of commanded aircraft keep a right-turn certificate (docs/design/decisions/separation-guard.md)
    "dscvf-rel-reach-guard-sep": dscvf_variant(trigger="relative", gamma="reachable", w_episode="abreast",
                                               guard="towers+aircraft"),
    "gvf-only": gvf_only_step,
    "composite": composite_gvf_step,
    "cbf": cbf_filter_step,
    "orca": orca_step,
}


# ---------------------------------------------------------------- instrumented controller (clip count, S7)
class Instrumented:
    """Wraps a controller: enforces and counts the clip at ū, and applies S7's perturbations — course noise on
    the measured course, telemetry loss (the controller is not called; the autopilot holds the last course
    setpoint with the paper law, w is held), latency (the controller sees the state latency_s old) and a
    first-order lag of the applied turn rate (the autopilot's roll response)."""

    def __init__(self, controller, perturb: dict | None = None, seed: int = 0):
        self.controller = controller
        self.perturb = dict(perturb or {})
        self.rng = np.random.default_rng(seed + 7919)
        self.history = []
        self.last_cmd = None
        self.u_applied = None
        self.stats = {"steps": 0, "clipped_steps": 0.0, "demand_abs": 0.0, "excess_abs": 0.0, "overlimit": 0,
                      "lost_steps": 0}

    def _seen(self, robots, sensed, dt_s):
        pos, course = np.array(robots.pos_m, float), np.array(robots.course_rad, float)
        lag_steps = int(round(self.perturb.get("latency_s", 0.0) / dt_s))
        self.history.append((pos, course))
        if len(self.history) > lag_steps + 1:
            self.history.pop(0)
        pos, course = self.history[0]
        noise = self.perturb.get("course_noise_rad", 0.0)
        if noise:
            course = course + self.rng.normal(0.0, noise, course.shape)
        seen = dataclasses.replace(robots, pos_m=pos, course_rad=course)
        seen_sensed = Sensed(pos, sensed.radius_m, sensed.priority, sensed.cooperative) if lag_steps else sensed
        return seen, seen_sensed

    def __call__(self, paths, robots, memory, obstacles, sensed, coordination, options, dt_s):
        u_max = np.asarray(robots.turn_limit_rps, float)
        seen, seen_sensed = self._seen(robots, sensed, dt_s)
        lost = self.last_cmd is not None and self.rng.random() < self.perturb.get("loss_prob", 0.0)
        if lost:                                    # telemetry gap: hold w, the autopilot holds the setpoint
            self.stats["lost_steps"] += 1
            cmd = dataclasses.replace(self.last_cmd)
            demand = options.k_theta * wrap_angle(cmd.course_cmd_rad - robots.course_rad)
            cmd.turn_rate_cmd_rps = np.clip(demand, -u_max, u_max)
            cmd.episodes_started = 0
            memory_next = memory
        else:
            cmd, memory_next = self.controller(paths, seen, memory, obstacles, seen_sensed, coordination, options,
                                               dt_s)
            demand = getattr(memory_next, "demand_rps", None)
            if demand is None:                      # dscvf_step: the paper law's demand (section 5)
                demand = options.k_theta * wrap_angle(cmd.course_cmd_rad - seen.course_rad)
                demand = np.where(cmd.degenerate, cmd.turn_rate_cmd_rps, demand)
            self.last_cmd = cmd
        u = np.asarray(cmd.turn_rate_cmd_rps, float)
        over = np.abs(u) > u_max * (1.0 + 1e-9)
        self.stats["overlimit"] += int(np.count_nonzero(over))
        u = np.clip(u, -u_max, u_max)
        tau = self.perturb.get("lag_tau_s", 0.0)
        if tau:
            self.u_applied = u if self.u_applied is None else self.u_applied + (u - self.u_applied) * (
                1.0 - np.exp(-dt_s / tau))
            u = self.u_applied
        demand = np.abs(np.asarray(demand, float))
        self.stats["steps"] += 1
        self.stats["clipped_steps"] += float(np.mean(demand > u_max * (1.0 + 1e-9)))
        self.stats["demand_abs"] += float(np.sum(demand))
        self.stats["excess_abs"] += float(np.sum(np.maximum(demand - u_max, 0.0)))
        cmd = dataclasses.replace(cmd, turn_rate_cmd_rps=u)
        return cmd, memory_next


# ---------------------------------------------------------------- one run
CLOSED_PROGRESS_FRAC = 0.5    # closed paths: an aircraft that made less than half of v·T round the loop is stuck
def closed_path_progress_m(path, points_m, samples: int = 4000):
    """Arc length made along a closed path by sampled positions (T, 2) or (T, N, 2): the nearest path point is
    tracked along the curve (searched only near the previous one, so self-crossing paths such as the Lissajous
    figure do not jump branches) and unwrapped by the perimeter — how far round the loop the aircraft really got,
    whatever its virtual point did."""
    from scipy.spatial import cKDTree
    grid = path.f(path.sample_w(samples))
    seg = np.linalg.norm(np.diff(np.vstack([grid, grid[:1]]), axis=0), axis=1)
    s_grid = np.concatenate([[0.0], np.cumsum(seg[:-1])])
    pts = np.asarray(points_m, float)
    single = pts.ndim == 2
    pts = pts[:, None, :] if single else pts
    pts = pts[np.all(np.isfinite(pts), axis=(1, 2))]
    step = np.max(np.linalg.norm(np.diff(pts, axis=0), axis=2), initial=0.0)
    half = int(min(samples // 4, 3 * step / max(seg.min(), 1e-12) + 20))
    offsets = np.arange(-half, half + 1)
    idx = cKDTree(grid).query(pts[0])[1]                     # (N,) start: the global nearest point
    unwrapped = idx.astype(np.int64)
    for p in pts[1:]:
        cand = (unwrapped[:, None] + offsets[None, :]) % samples
        d = np.linalg.norm(grid[cand] - p[:, None, :], axis=2)
        unwrapped = unwrapped + offsets[np.argmin(d, axis=1)]
    laps, rem = np.divmod(unwrapped, samples)
    first = idx
    progress = laps * seg.sum() + s_grid[rem] - s_grid[first]
    return float(progress[0]) if single else progress


def _progress_and_error(built, result):
    """Per robot: distance made along its own path (projection on an open line; arc length round a closed path)
    and the final true path error."""
    sc = built.scenario
    final = result.pos_m[-1]
    progress = np.full(len(sc.w0), np.nan)
    err = np.empty(len(sc.w0))
    for i in range(len(sc.w0)):
        path = sc.paths[int(sc.robots.path_index[i])]
        if path.period_w is None:               # the open paths of the suite are straight lines
            d1 = path.df(np.array(0.0))
            d1 = d1 / np.linalg.norm(d1)
            rel = final[i] - path.f(np.array(0.0))
            err[i] = abs(rel[0] * d1[1] - rel[1] * d1[0])
            progress[i] = float(np.dot(final[i] - result.pos_m[0, i], d1))
        else:
            err[i] = metrics.true_path_distance_m(path, final[i][None], result.w[-1, i:i + 1])[0]
    for p_idx in np.unique(sc.robots.path_index):             # closed paths: all robots of one path at once
        path = sc.paths[int(p_idx)]
        sel = np.flatnonzero(sc.robots.path_index == p_idx)
        if path.period_w is not None:
            progress[sel] = closed_path_progress_m(path, result.pos_m[:, sel])
    return progress, err


def run_one(method: str, built, max_duration_s: float | None = None) -> dict:
    sc = built.scenario
    full_duration_s = sc.duration_s
    if max_duration_s is not None and sc.duration_s > max_duration_s:
        sc = dataclasses.replace(sc, duration_s=float(max_duration_s))
        built = dataclasses.replace(built, scenario=sc)
    wrapped = Instrumented(METHODS[method], built.perturb, built.seed)
    result = kinematic.run(sc, record_hz=10.0, controller=wrapped)
    s = kinematic.summarize(result)
    f = s["fleet"]
    progress, final_err = _progress_and_error(built, result)
    if built.goal_progress_m is not None:         # open paths: past the goal and back on the line at the end
        scale = sc.duration_s / full_duration_s
        reached = (progress >= np.asarray(built.goal_progress_m) * scale) & (final_err <= built.back_on_path_m)
    else:                                          # closed paths: kept going round (no deadlock, no circling)
        reached = progress >= CLOSED_PROGRESS_FRAC * np.asarray(sc.robots.speed_mps) * sc.duration_s
    st = wrapped.stats
    violations = f["separation_violations"] + f["obstacle_violations"]
    return {
        "method": method, "scenario": built.spec.name, "family": built.spec.family, "scale": built.spec.scale,
        "seed": built.seed, "n": len(sc.w0), "violations": violations,
        "separation_violations": f["separation_violations"], "obstacle_violations": f["obstacle_violations"],
        "success": bool(violations == 0 and f["curvature_violations"] == 0 and reached.all()),
        "reached_frac": float(np.mean(reached)), "deadlocked": int(np.count_nonzero(~reached)),
        "min_separation_m": f["min_separation_m"], "min_clearance_m": f["min_obstacle_clearance_m"],
        "path_error_rms_m": f["path_error_m"]["rms"], "true_path_error_rms_m": f["true_path_error_m"]["rms"],
        "true_path_error_p95_m": f["true_path_error_m"]["p95"],
        "coordination_rms_w": f["coordination_error_edges"]["rms"] if np.any(sc.coordination.w_star) else None,
        "coordination_quiet_max_w": f["coordination_error_quiet_all_pairs"]["max"]
        if np.any(sc.coordination.w_star) else None,
        "detour_ratio": f["detour_ratio"], "saturation_frac": st["clipped_steps"] / max(st["steps"], 1),
        "clipped_demand_frac": st["excess_abs"] / st["demand_abs"] if st["demand_abs"] > 0 else 0.0,
        "controller_overlimit": st["overlimit"], "curvature_violations": f["curvature_violations"],
        "lost_steps": st["lost_steps"], "episodes": f["episodes"],
        "avoidance_active_frac": f["avoidance_active_frac"],
        "compute_us_per_robot_step": f["compute_us_per_robot_step"], "notes": built.notes,
        "_result": result,
    }


# ---------------------------------------------------------------- aggregation and tables
def _mean(vals):
    v = [x for x in vals if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def _min(vals):
    v = [x for x in vals if x is not None and np.isfinite(x)]
    return float(np.min(v)) if v else None


def aggregate(runs: list[dict]) -> dict:
    """Over the seeds of one (method, scenario)."""
    return {
        "runs": len(runs), "success_rate": float(np.mean([r["success"] for r in runs])),
        "violations": float(np.mean([r["violations"] for r in runs])),
        "runs_with_violation": int(sum(r["violations"] > 0 for r in runs)),
        "min_separation_m": _min(r["min_separation_m"] for r in runs),
        "min_clearance_m": _min(r["min_clearance_m"] for r in runs),
        "path_error_rms_m": _mean(r["path_error_rms_m"] for r in runs),
        "true_path_error_rms_m": _mean(r["true_path_error_rms_m"] for r in runs),
        "coordination_rms_w": _mean(r["coordination_rms_w"] for r in runs),
        "detour_ratio": _mean(r["detour_ratio"] for r in runs),
        "saturation_frac": _mean(r["saturation_frac"] for r in runs),
        "clipped_demand_frac": _mean(r["clipped_demand_frac"] for r in runs),
        "deadlocked": float(np.mean([r["deadlocked"] for r in runs])),
        "episodes": _mean(r["episodes"] for r in runs),
        "curvature_violations": int(sum(r["curvature_violations"] for r in runs)),
        "controller_overlimit": int(sum(r["controller_overlimit"] for r in runs)),
        "compute_us_per_robot_step": _mean(r["compute_us_per_robot_step"] for r in runs),
    }


TABLES = [  # (aggregate key, title, format)
    ("success_rate", "Success rate (no violation, no curvature violation, no aircraft stuck: open paths past the "
                     "goal and back on the line, closed paths ≥ ½·v·T round the loop)",
     "{:.2f}"),
    ("violations", "Violations per run (separation + obstacle entries, continuous check)", "{:.2f}"),
    ("min_separation_m", "Minimum separation (m, disc edge to disc edge; < 0 is a violation)", "{:.3g}"),
    ("min_clearance_m", "Minimum obstacle clearance (m, minus r_c; < 0 is a violation)", "{:.3g}"),
    ("true_path_error_rms_m", "True path error RMS (m)", "{:.3g}"),
    ("coordination_rms_w", "Coordination error RMS on graph edges (w units)", "{:.3g}"),
    ("detour_ratio", "Detour ratio (distance flown / virtual path distance)", "{:.3f}"),
    ("saturation_frac", "Turn-rate saturation (fraction of aircraft-steps whose demand exceeded ū)", "{:.3f}"),
    ("clipped_demand_frac", "Clipped demand (Σ(|u_demand| − ū)+ / Σ|u_demand|)", "{:.3f}"),
]


def _fmt(x, fmt):
    return "—" if x is None else fmt.format(x)


def tables_markdown(agg: dict, methods: list[str], scenario_names: list[str]) -> str:
    out = []
    for key, title, fmt in TABLES:
        out.append(f"#### {title}\n")
        out.append("| scenario | " + " | ".join(methods) + " |")
        out.append("|---|" + "---|" * len(methods))
        for name in scenario_names:
            cells = [_fmt(agg.get((m, name), {}).get(key), fmt) for m in methods]
            out.append(f"| {name} | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def family_summary_markdown(runs: list[dict], methods: list[str]) -> str:
    """Success rate and violations per family (all rows and seeds pooled)."""
    fams = sorted({r["family"] for r in runs})
    out = ["| family | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for fam in fams:
        cells = []
        for m in methods:
            rs = [r for r in runs if r["family"] == fam and r["method"] == m]
            cells.append(f"{np.mean([r['success'] for r in rs]):.2f} / {np.mean([r['violations'] for r in rs]):.2f}"
                         if rs else "—")
        out.append(f"| {fam} | " + " | ".join(cells) + " |")
    return "\n".join(out)


# ---------------------------------------------------------------- plots
def plot_scenario(results: dict, out_png):
    """One panel per method: trajectories of the first seed (small fleets only)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.kinematic import plots
    names = list(results)
    cols = min(5, len(names))
    rows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        plots.draw_trajectories(ax, results[name], title=name, show_boundaries=False)
        ax.legend().set_visible(False)
        if all(p.period_w is None for p in results[name].scenario.paths):
            ax.set_aspect("auto")               # straight-line encounters: let the lateral deviation show
    for ax in axes.ravel()[len(names):]:
        ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(out_png, dpi=80)
    plt.close(fig)


def plot_success(runs, methods, out_png):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fams = sorted({r["family"] for r in runs})
    fig, ax = plt.subplots(figsize=(12, 4))
    width = 0.8 / max(len(methods), 1)
    for k, m in enumerate(methods):
        vals = [np.mean([r["success"] for r in runs if r["family"] == f and r["method"] == m] or [np.nan])
                for f in fams]
        ax.bar(np.arange(len(fams)) + k * width, vals, width, label=m)
    ax.set_xticks(np.arange(len(fams)) + 0.4 - width / 2)
    ax.set_xticklabels(fams)
    ax.set_ylabel("success rate")
    ax.legend(fontsize=7, ncol=5)
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------- the quality benchmark
def flight_task(spec, seed: int, quick: bool, method: str, max_duration_s, keep_result: bool) -> dict:
    """One sim.engine task: one method flying one seed of one scenario row; its run row (with `_result`, the
    RunResult for the plots, when keep_result)."""
    t0 = time.perf_counter()
    r = run_one(method, scenarios.build(spec, seed, quick=quick), max_duration_s)
    if not keep_result:
        del r["_result"]
    r["task_wall_s"] = time.perf_counter() - t0
    return r


def suite_jobs(specs, methods, seeds=None, quick=False, max_duration_s=None, plots=True) -> dict:
    """(row, seed, method) -> flight_task arguments, in the order the tables list them."""
    jobs = {}
    for k, spec in enumerate(specs):
        for seed in range(seeds if seeds is not None else (1 if quick else spec.seeds)):
            for j, m in enumerate(methods):
                jobs[(k, seed, j)] = (spec, seed, quick, m, max_duration_s, plots and seed == 0)
    return jobs


def run_suite(specs, methods, seeds=None, quick=False, max_duration_s=None, out_dir=None, plots=True,
              progress=True, engine="local", workers=1, on_run=None) -> dict:
    """Every (row, seed, method) flight as one sim.engine task; runs in table order whatever order they finish in.
    on_run(runs so far) is called as each finishes (the streamed bench.json). A flight that raises is a failed run
    row with its error; a flight whose process died is run again (sim.engine.RETRIES) before it counts as lost."""
    from sim import engine as bench_engine
    out = FsPath(out_dir) if out_dir else None
    if out and plots:
        (out / "plots").mkdir(parents=True, exist_ok=True)
    jobs = suite_jobs(specs, methods, seeds, quick, max_duration_s, plots)
    done = {}
    first = {}                                           # row index -> {method: RunResult of seed 0}
    for key, outcome in bench_engine.run(flight_task, jobs, engine, workers):
        spec, seed, _, m = jobs[key][:4]
        if isinstance(outcome, bench_engine.Done):
            r = outcome.value
            result = r.pop("_result", None)
            if result is not None:
                first.setdefault(key[0], {})[m] = result
        else:
            r = {"method": m, "scenario": spec.name, "family": spec.family, "scale": spec.scale, "seed": seed,
                 "error": outcome.error, "lost": isinstance(outcome, bench_engine.Lost)}
        if outcome.attempts > 1:
            r["attempts"] = outcome.attempts
        done[key] = r
        if progress:
            print(f"{spec.name} seed {seed} {m:>10}: " + (f"error {r['error']}" if "error" in r else
                  f"viol {r['violations']:>3} success {r['success']!s:>5} min sep "
                  f"{_fmt(r['min_separation_m'], '{:.3g}'):>7} clear {_fmt(r['min_clearance_m'], '{:.3g}'):>7} "
                  f"({r['task_wall_s']:.1f} s)"), file=sys.stderr)
        if on_run is not None:
            on_run([done[k] for k in sorted(done)])
    runs = [done[k] for k in sorted(done)]
    if out and plots:
        for k, results in sorted(first.items()):
            if len(next(iter(results.values())).scenario.w0) <= 64:
                ordered = {m: results[m] for m in methods if m in results}
                plot_scenario(ordered, out / "plots" / f"{specs[k].name}.png")
    flown = [r for r in runs if "error" not in r]
    names = list(dict.fromkeys(r["scenario"] for r in flown))
    agg = {(m, s): aggregate([r for r in flown if r["method"] == m and r["scenario"] == s])
           for m in methods for s in names}
    if out and plots and flown:
        plot_success(flown, methods, out / "plots" / "success_by_family.png")
    return {"runs": runs, "aggregate": agg, "scenarios": names, "methods": list(methods),
            "errors": [r for r in runs if "error" in r]}


# ---------------------------------------------------------------- cost
def time_controller(method: str, n: int, steps: int, warmup: int, dt_s: float = 0.1) -> dict:
    """µs per aircraft-step of one controller on sim.bench.field's fleet (UAV scale, 20 towers, avoidance on)."""
    from sim.bench import field as bench_field
    per_step, _, _ = bench_field.time_steps(METHODS[method], n, steps, warmup, "paper", dt_s)
    us = 1e6 * per_step / n
    return {"method": method, "n": n, "steps": steps, "median_us_per_aircraft_step": float(np.median(us)),
            "p99_us_per_aircraft_step": float(np.percentile(us, 99)),
            "median_ms_per_fleet_step": float(np.median(per_step) * 1e3)}


def growth_exponent(rows) -> float | None:
    """Slope of log(fleet-step time) against log N (1 = linear; < 1 while a fixed per-call cost dominates)."""
    if len(rows) < 2:
        return None
    n = np.log([r["n"] for r in rows])
    t = np.log([r["median_ms_per_fleet_step"] for r in rows])
    return float(np.polyfit(n, t, 1)[0])


def run_cost(methods, sizes, steps, warmup) -> dict:
    out = {}
    print(f"{'method':>10} {'N':>6} {'median µs/ac-step':>18} {'p99 µs/ac-step':>15} {'ms/fleet-step':>14}")
    for m in methods:
        rows = []
        for n in sizes:
            row = time_controller(m, n, steps, warmup)
            rows.append(row)
            print(f"{m:>10} {n:>6} {row['median_us_per_aircraft_step']:>18.2f} "
                  f"{row['p99_us_per_aircraft_step']:>15.2f} {row['median_ms_per_fleet_step']:>14.3f}")
        out[m] = {"rows": rows, "growth_exponent": growth_exponent(rows),
                  "marginal_exponent": growth_exponent(rows[-2:])}
        print(f"{m:>10} growth exponent {out[m]['growth_exponent']} (last two sizes "
              f"{out[m]['marginal_exponent']})")
    return out


def cost_markdown(cost: dict) -> str:
    sizes = [r["n"] for r in next(iter(cost.values()))["rows"]]
    head = " | ".join(f"N={n} median / p99" for n in sizes)
    out = [f"| method | {head} | exponent (all sizes) | exponent (last two) |",
           "|---|" + "---|" * (len(sizes) + 2)]
    for m, c in cost.items():
        cells = " | ".join(f"{r['median_us_per_aircraft_step']:.2f} / {r['p99_us_per_aircraft_step']:.2f}"
                           for r in c["rows"])
        exp = " | ".join("—" if c[k] is None else f"{c[k]:.2f}" for k in ("growth_exponent", "marginal_exponent"))
        out.append(f"| {m} | {cells} | {exp} |")
    return "\n".join(out)


# ---------------------------------------------------------------- CLI
def build_parser():
    p = argparse.ArgumentParser(prog="python -m sim.bench", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="the quick subset of the suite, one seed per row")
    p.add_argument("--cost", action="store_true", help="controller cost per aircraft-step against N instead")
    p.add_argument("--out", default=None, help="output folder (default runs/bench-<UTC stamp>)")
    p.add_argument("--families", nargs="+", help="only these families (S0 .. S7)")
    p.add_argument("--scales", nargs="+", choices=sorted(scenarios.SCALES), help="only these scales")
    p.add_argument("--scenarios", nargs="+", help="only these scenario names (see the printed table)")
    p.add_argument("--methods", nargs="+", help=f"subset of {', '.join(METHODS)}")
    p.add_argument("--seeds", type=int, help="seeds per scenario row (default: the table's; 1 with --quick)")
    p.add_argument("--max-duration", type=float, help="cap each run's simulated seconds (open-path goals scale)")
    p.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000], help="--cost: fleet sizes")
    p.add_argument("--steps", type=int, default=100, help="--cost: timed steps per size")
    p.add_argument("--warmup", type=int, default=50, help="--cost: untimed steps first")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--engine", choices=ENGINES, default="local", help="local process pool or Ray tasks (one a flight)")
    p.add_argument("--workers", type=int, default=1, help="parallel flights (1: in this process)")
    return p


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["merge"]:
        return merge_main(argv[1:])
    args = build_parser().parse_args(argv)
    methods = args.methods or list(METHODS)
    if args.workers < 1:
        print("error: --workers must be >= 1. Fix: e.g. --workers 2", file=sys.stderr)
        return 2
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        print(f"error: --methods {unknown[0]!r} is unknown. Fix: use some of {', '.join(METHODS)}", file=sys.stderr)
        return 2
    out = FsPath(args.out or f"runs/bench-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}")
    out.mkdir(parents=True, exist_ok=True)
    if args.cost:
        cost = run_cost(methods, args.sizes, args.steps, args.warmup)
        md = cost_markdown(cost)
        print(md)
        (out / "cost.md").write_text(md + "\n")
        (out / "cost.json").write_text(json.dumps({"benchmark": "controller cost", "single_thread": True,
                                                   "methods": cost}, indent=1))
        print(f"wrote {out}/cost.json, cost.md", file=sys.stderr)
        return 0
    specs = scenarios.suite(quick=args.quick, families=args.families, scales=args.scales)
    if args.scenarios:
        specs = [s for s in specs if s.name in args.scenarios]
    if not specs:
        print("error: no scenario matches the filters. Fix: check --families/--scales/--scenarios", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    head = {"benchmark": "control quality", "quick": args.quick, "methods": methods,
            "scenarios": [s.to_dict() | {"name": s.name} for s in specs], "engine": args.engine,
            "workers": args.workers}
    stream = Streamer(out, head, t0)
    try:
        res = run_suite(specs, methods, seeds=args.seeds, quick=args.quick, max_duration_s=args.max_duration,
                        out_dir=out, plots=not args.no_plots, engine=args.engine, workers=args.workers,
                        on_run=stream)
    except KeyboardInterrupt:                      # keep what has finished: bench.json with complete: false
        stream.write(stream.runs)
        print(f"interrupted; {out}/bench.json holds the {len(stream.runs)} finished runs", file=sys.stderr)
        return 130
    doc = {**head, "complete": True,
           "aggregate": [{"method": m, "scenario": s, **a} for (m, s), a in res["aggregate"].items()],
           "runs": res["runs"], "errors": len(res["errors"]), "wall_time_s": time.perf_counter() - t0}
    write_report(doc, out)
    print(f"wrote {out}/bench.json, tables.md" + ("" if args.no_plots else ", plots/"), file=sys.stderr)
    return 0


WRITE_EVERY_S = 2.0     # the streamed bench.json is rewritten at most this often while runs finish


class Streamer:
    """on_run for run_suite: bench.json with the finished runs (`complete: false`, no aggregate yet)."""

    def __init__(self, out: FsPath, head: dict, t0: float):
        self.out, self.head, self.t0, self.written, self.runs = out, head, t0, 0.0, []

    def __call__(self, runs: list[dict]) -> None:
        self.runs = runs
        if time.perf_counter() - self.written >= WRITE_EVERY_S:
            self.write(runs)

    def write(self, runs: list[dict]) -> None:
        doc = {**self.head, "complete": False, "aggregate": [], "runs": runs,
               "wall_time_s": time.perf_counter() - self.t0}
        tmp = self.out / "bench.json.tmp"
        tmp.write_text(json.dumps(kinematic.json_safe(doc), indent=1, allow_nan=False))
        tmp.replace(self.out / "bench.json")
        self.written = time.perf_counter()


def write_report(doc: dict, out: FsPath) -> str:
    """DIR/bench.json and DIR/tables.md (printed too) from a benchmark document."""
    methods = doc["methods"]
    agg = {(a["method"], a["scenario"]): a for a in doc["aggregate"]}
    names = [s["name"] for s in doc["scenarios"] if any(k[1] == s["name"] for k in agg)]
    flown = [r for r in doc["runs"] if "error" not in r]
    md = "### Success rate / violations per run, per family\n\n" + \
        family_summary_markdown(flown, methods) + "\n\n" + tables_markdown(agg, methods, names)
    print(md)
    (out / "tables.md").write_text(md)
    (out / "bench.json").write_text(json.dumps(kinematic.json_safe(doc), indent=1, allow_nan=False))
    return md


def merge_main(argv=None) -> int:
    """`python -m sim.bench merge OUT IN1 IN2 ...`: one report from several bench.json (e.g. parallel runs); a later
    input replaces an earlier one's results for the same (method, scenario)."""
    argv = list(sys.argv[2:] if argv is None else argv)
    usage = "usage: python -m sim.bench merge OUT IN1 [IN2 ...]  (each IN a run folder holding bench.json)"
    if not argv or argv[0] in ("-h", "--help"):
        print(usage)
        return 0 if argv else 2
    out, *inputs = argv
    missing = [d for d in inputs if not (FsPath(d) / "bench.json").is_file()]
    if not inputs or missing:
        print(f"{usage}\nerror: {'no input folders' if not inputs else f'no bench.json in {missing}'}",
              file=sys.stderr)
        return 2
    docs = [json.loads((FsPath(d) / "bench.json").read_text()) for d in inputs]
    methods = list(dict.fromkeys(m for d in docs for m in d["methods"]))
    scen = {s["name"]: s for d in docs for s in d["scenarios"]}
    agg = {(a["method"], a["scenario"]): a for d in docs for a in d["aggregate"]}
    runs = {}
    for d in docs:
        replaced = {(a["method"], a["scenario"]) for a in d["aggregate"]}
        runs = {k: r for k, r in runs.items() if k[:2] not in replaced}
        runs.update({(r["method"], r["scenario"], r["seed"]): r for r in d["runs"]})
    merged = {"benchmark": "control quality", "quick": any(d["quick"] for d in docs), "methods": methods,
              "scenarios": list(scen.values()), "aggregate": list(agg.values()), "runs": list(runs.values()),
              "wall_time_s": sum(d["wall_time_s"] for d in docs), "merged_from": [str(d) for d in inputs]}
    FsPath(out).mkdir(parents=True, exist_ok=True)
    write_report(merged, FsPath(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
