"""Vectorised kinematic fleet simulator: constant-speed unicycles driven by `dscvf_gcs.field.dscvf_step`.

Each step: the field is evaluated once for the whole fleet, the commanded turn rate u is held for dt and every robot
flies the exact arc (DSCVF.md section 6: exact-arc integration, u held per step). Minimum distances are checked
continuously between steps (sim.kinematic.metrics.ContinuousMonitor). All robots are passed to the field as cooperative
sensed discs (section 4).

    python -m sim.kinematic --mission missions/paper_circle.yaml --out runs/x [--gamma 2] [--no-plots]
    python -m sim.kinematic --mission missions/loiter.yaml --model gcs [--wind SPEED FROM_DEG]   (gcs.py)
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np

from dscvf_gcs.field import Coordination, FieldMemory, FieldOptions, Obstacles, RobotStates, Sensed, dscvf_step
from dscvf_gcs.field.paths import Line
from sim.kinematic import metrics

# ---------------------------------------------------------------- integration

def arc_step(pos_m, course_rad, speed_mps, turn_rate_rps, dt_s):
    """Exact unicycle motion over dt with u held: the chord has length v·dt·sinc(u·dt/2) and points along
    θ + u·dt/2 (the same as x += v/u·(sin(θ+u dt) − sin θ), y −= v/u·(cos(θ+u dt) − cos θ), safe as u → 0)."""
    half_turn = 0.5 * np.asarray(turn_rate_rps) * dt_s
    chord_m = np.asarray(speed_mps) * dt_s * np.sinc(half_turn / np.pi)
    mid = np.asarray(course_rad) + half_turn
    new_pos = np.asarray(pos_m) + np.stack([chord_m * np.cos(mid), chord_m * np.sin(mid)], axis=-1)
    return new_pos, np.asarray(course_rad) + 2.0 * half_turn


# ---------------------------------------------------------------- scenario

@dataclass
class Scenario:
    """Everything one kinematic run needs, in the field's own types (SI units)."""
    name: str
    paths: list
    robots: RobotStates            # initial state: pos_m / course_rad are the starts
    obstacles: Obstacles
    coordination: Coordination
    options: FieldOptions
    w0: np.ndarray
    duration_s: float
    settle_s: float
    dt_s: float
    sysids: np.ndarray = None
    types: list = None

    def __post_init__(self):
        n = len(self.w0)
        if self.sysids is None:
            self.sysids = np.arange(1, n + 1)
        if self.types is None:
            self.types = ["unicycle"] * n
        if not self.dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {self.dt_s}. Fix: pass --dt with a positive step in seconds")
        if not self.duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}. Fix: pass --duration > 0")


def default_dt_s(options: FieldOptions, rate_hz: float | None = None) -> float:
    """The mission's control period, but k_θ·dt ≤ 0.2 (DSCVF.md section 6) and never coarser than 20 ms."""
    dt_s = min(0.2 / float(options.k_theta), 0.02)
    return dt_s if rate_hz is None else min(dt_s, 1.0 / float(rate_hz))


def apply_overrides(options: FieldOptions, gamma=None, reactive=None, law=None, avoidance=None,
                    bump=None) -> FieldOptions:
    """CLI options override the mission's field options."""
    changes = {}
    if gamma is not None:
        changes["gamma"] = parse_gamma(gamma)
    for key, value in (("reactive", reactive), ("law", law), ("avoidance", avoidance), ("bump", bump)):
        if value is not None:
            changes[key] = value
    return dataclasses.replace(options, **changes) if changes else options


def parse_gamma(text):
    if isinstance(text, (int, float)):
        return float(text)
    if text in ("adaptive", "adaptive-unlatched", "reachable"):
        return text
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"gamma: {text!r} is not valid. "
                         "Fix: use adaptive, adaptive-unlatched, reachable or a number") from None


# ---------------------------------------------------------------- results

MAX_RECORDED_VALUES = 4_000_000      # samples × robots kept in memory (the continuous checks see every step)
ALL_PAIRS_MAX_N = 64                 # all-pairs coordination statistics only for fleets up to this size


@dataclass
class RunResult:
    scenario: Scenario
    t_s: np.ndarray                # (T,) recorded sample times
    pos_m: np.ndarray              # (T, N, 2)
    course_rad: np.ndarray         # (T, N)
    w: np.ndarray                  # (T, N)
    gamma: np.ndarray              # (T, N) latched γ (nan when not avoiding)
    path_error_m: np.ndarray       # (T, N) distance to own virtual point
    turn_rate_cmd_rps: np.ndarray  # (T, N)
    avoiding: np.ndarray           # (T, N) bool
    monitor: metrics.ContinuousMonitor
    counters: dict = field(default_factory=dict)
    wall_time_s: float = 0.0


class PathEval:
    """f / df of each robot's own path at its w. The robots of each distinct path are grouped once per run;
    straight lines (S1–S4 give every robot its own) are evaluated for all their robots at once with Line's own
    arithmetic, f = start + w·f′ and f′ constant, so the values are bit-identical to calling each Line (a per-path
    loop over 256 lines was a third of a big S4 run)."""

    def __init__(self, paths, path_index):
        index = np.asarray(path_index)
        n = index.size
        self.line = np.zeros(n, dtype=bool)
        self.start_m = np.zeros((n, 2))
        self.d1 = np.zeros((n, 2))
        self.groups = []                                   # (path, robot indices) of the non-line paths
        for p in np.unique(index):
            sel = np.flatnonzero(index == p)
            path = paths[int(p)]
            if type(path) is Line:
                self.line[sel] = True
                self.start_m[sel] = path.start_m
                self.d1[sel] = path.df(np.zeros(1))[0]
            else:
                self.groups.append((path, sel))
        self.all_lines = bool(self.line.all())

    def f(self, w):
        w = np.asarray(w, dtype=float)
        if self.all_lines:
            return self.start_m + w[:, None] * self.d1
        out = np.empty((w.size, 2))
        out[self.line] = self.start_m[self.line] + w[self.line][:, None] * self.d1[self.line]
        for path, sel in self.groups:
            out[sel] = path.f(w[sel])
        return out

    def df(self, w):
        w = np.asarray(w, dtype=float)
        if self.all_lines:
            return self.d1.copy()
        out = np.empty((w.size, 2))
        out[self.line] = self.d1[self.line]
        for path, sel in self.groups:
            out[sel] = path.df(w[sel])
        return out


def run(scenario: Scenario, record_hz: float = 50.0, progress: bool = False, controller=None) -> RunResult:
    """Fly the scenario for its duration with the real field (or ``controller``, a callable with the signature of
    ``dscvf_step``, e.g. a benchmark baseline); return recorded series and continuous metrics."""
    step = dscvf_step if controller is None else controller
    sc = scenario
    dt = float(sc.dt_s)
    n_steps = int(round(sc.duration_s / dt))
    n = len(sc.w0)
    rb = sc.robots
    speed = np.asarray(rb.speed_mps, dtype=float)
    u_max = np.asarray(rb.turn_limit_rps, dtype=float)
    pos = np.array(rb.pos_m, dtype=float)
    course = np.array(rb.course_rad, dtype=float)
    robots = dataclasses.replace(rb, pos_m=pos, course_rad=course)
    # the others as the GCS senses the aircraft it commands (station/loop.py): position and ground velocity, no
    # course rate (`trigger: relative` judges them by their motion; without it the model lost separations the rig
    # keeps)
    sensed = Sensed(pos_m=pos, radius_m=np.asarray(rb.safety_radius_m, dtype=float),
                    priority=np.asarray(rb.priority), cooperative=np.ones(n, dtype=bool), vel_mps=np.zeros((n, 2)))
    memory = FieldMemory.initial(np.asarray(sc.w0, dtype=float))
    monitor = metrics.ContinuousMonitor(rb.safety_radius_m, sc.obstacles.center_m, sc.obstacles.radius_m,
                                        float(sc.options.k_s), dt)

    every = max(1, int(round(1.0 / (record_hz * dt))))
    every = max(every, int(np.ceil((n_steps + 1) * n / MAX_RECORDED_VALUES)))     # bound the memory of big fleets
    n_rec = n_steps // every + 1
    rec = {k: np.full((n_rec, n), np.nan) for k in ("course", "w", "gamma", "perr", "u")}
    rec_pos = np.full((n_rec, n, 2), np.nan)
    rec_avoid = np.zeros((n_rec, n), dtype=bool)
    rec_t = np.arange(n_rec) * every * dt

    c = {"saturated_steps": np.zeros(n), "avoiding_steps": np.zeros(n), "degenerate_steps": np.zeros(n),
         "curvature_violations": np.zeros(n), "max_abs_u": np.zeros(n), "flown_m": np.zeros(n),
         "virtual_m": np.zeros(n), "episodes": 0, "compute_s": 0.0, "steps": n_steps}
    path_eval = PathEval(sc.paths, rb.path_index)
    f_prev = path_eval.f(memory.w)
    wall0 = time.perf_counter()
    for k in range(n_steps + 1):
        robots.pos_m = pos
        robots.course_rad = course
        sensed.pos_m = pos
        sensed.vel_mps = np.stack([speed * np.cos(course), speed * np.sin(course)], axis=-1)
        t0 = time.perf_counter()
        cmd, memory_next = step(sc.paths, robots, memory, sc.obstacles, sensed, sc.coordination,
                                      sc.options, dt)
        c["compute_s"] += time.perf_counter() - t0
        u = np.asarray(cmd.turn_rate_cmd_rps, dtype=float)
        if k % every == 0:
            r = k // every
            rec_pos[r], rec["course"][r], rec["w"][r] = pos, course, memory.w
            rec["gamma"][r], rec["perr"][r], rec["u"][r] = cmd.gamma, cmd.path_error_m, u
            rec_avoid[r] = cmd.avoiding
        if k == n_steps:
            break
        abs_u = np.abs(u)
        c["max_abs_u"] = np.maximum(c["max_abs_u"], abs_u)
        c["curvature_violations"] += abs_u > u_max * (1.0 + 1e-9)
        c["saturated_steps"] += cmd.saturated
        c["avoiding_steps"] += cmd.avoiding
        c["degenerate_steps"] += cmd.degenerate
        c["episodes"] += int(cmd.episodes_started)
        new_pos, new_course = arc_step(pos, course, speed, u, dt)
        monitor.add_step(pos, new_pos, course, speed, u)
        memory = memory_next
        f_now = path_eval.f(memory.w)
        c["virtual_m"] += np.linalg.norm(f_now - f_prev, axis=1)
        c["flown_m"] += speed * dt
        f_prev = f_now
        pos, course = new_pos, metrics.wrap_pi(new_course)
        if progress and k % max(1, n_steps // 10) == 0:
            print(f"  {sc.name}: {100 * k / n_steps:3.0f} %", file=sys.stderr)
    monitor.flush()
    wall = time.perf_counter() - wall0
    return RunResult(scenario=sc, t_s=rec_t, pos_m=rec_pos, course_rad=rec["course"], w=rec["w"],
                     gamma=rec["gamma"], path_error_m=rec["perr"], turn_rate_cmd_rps=rec["u"],
                     avoiding=rec_avoid, monitor=monitor, counters=c, wall_time_s=wall)


# ---------------------------------------------------------------- summary

QUIET_S = 5.0   # coordination is judged "between obstacle passes" this long after the last avoidance

def summarize(result: RunResult) -> dict:
    """summary.json content (ARCHITECTURE.md keys where they apply; DSCVF.md section 7 metrics)."""
    sc = result.scenario
    rb = sc.robots
    c = result.counters
    n = len(sc.w0)
    mon = result.monitor
    speed = np.asarray(rb.speed_mps, dtype=float)
    u_max = np.asarray(rb.turn_limit_rps, dtype=float)
    after = result.t_s >= sc.settle_s          # statistics "after settle" are null when the run is shorter

    edges_i, edges_j = metrics.laplacian_edges(sc.coordination.laplacian)
    all_i, all_j = np.triu_indices(n if n <= ALL_PAIRS_MAX_N else 0, k=1)
    w_star = np.asarray(sc.coordination.w_star, dtype=float)
    e_edges = metrics.pair_errors(result.w, w_star, edges_i, edges_j)          # (T, E)
    e_all = metrics.pair_errors(result.w, w_star, all_i, all_j)                # (T, P)
    # metres along the path: |f′| averaged over both robots of the pair
    path_eval = PathEval(sc.paths, rb.path_index)
    speed_w = np.stack([np.linalg.norm(path_eval.df(w_t), axis=1) for w_t in result.w])      # (T, N)
    e_edges_m = e_edges * 0.5 * (speed_w[:, edges_i] + speed_w[:, edges_j])
    e_all_m = e_all * 0.5 * (speed_w[:, all_i] + speed_w[:, all_j])

    # true distance to the path at the recorded samples
    true_err = np.full_like(result.path_error_m, np.nan)
    for i in range(n):
        path = sc.paths[int(rb.path_index[i])]
        true_err[:, i] = metrics.true_path_distance_m(path, result.pos_m[:, i], result.w[:, i])

    # "quiet": after settle and no robot avoiding during the preceding QUIET_S (coordination should recover)
    any_avoid = result.avoiding.any(axis=1)
    window = max(1, int(round(QUIET_S / max(result.t_s[1] - result.t_s[0], 1e-12)))) if result.t_s.size > 1 else 1
    recent = np.convolve(any_avoid.astype(float), np.ones(window), mode="full")[:any_avoid.size] > 0
    quiet = after & ~recent

    sampled_sep = _sampled_min_separation(result)
    min_sep = np.where(np.isfinite(mon.min_separation_m), mon.min_separation_m, sampled_sep)
    steps = max(c["steps"], 1)
    aircraft = []
    for i in range(n):
        incident = (edges_i == i) | (edges_j == i)
        ce = e_edges[after][:, incident]
        ce_m = e_edges_m[after][:, incident]
        perr = metrics.stats_rms_p95_max(result.path_error_m[after, i])
        terr = metrics.stats_rms_p95_max(true_err[after, i])
        aircraft.append({
            "sysid": int(sc.sysids[i]), "type": sc.types[i],
            "speed_mps": float(speed[i]),
            "turn_radius_m": float(speed[i] / u_max[i]),
            "turn_rate_limit_dps": float(np.degrees(u_max[i])),
            "max_turn_rate_cmd_dps": float(np.degrees(c["max_abs_u"][i])),
            "path_error_m": perr,
            "true_path_error_m": terr,
            "coordination_error": _coord_stats(ce, ce_m) if incident.any() else dict(NO_EDGES),
            "min_separation_m": _finite(min_sep[i]),
            "min_obstacle_clearance_m": _finite(mon.min_obstacle_clearance_m[i]),
            "min_repulsive_margin_m": _finite(mon.min_repulsive_margin_m[i]),
            "avoidance_active_frac": float(c["avoiding_steps"][i] / steps),
            "saturation_frac": float(c["saturated_steps"][i] / steps),
            "degenerate_steps": int(c["degenerate_steps"][i]),
            "curvature_violations": int(c["curvature_violations"][i]),
            "distance_flown_m": float(c["flown_m"][i]),
            "virtual_distance_m": float(c["virtual_m"][i]),
            "detour_ratio": float(c["flown_m"][i] / c["virtual_m"][i]) if c["virtual_m"][i] > 0 else None,
        })
    fleet = {
        "min_separation_m": _finite(np.min(min_sep)) if n > 1 else None,
        "min_obstacle_clearance_m": _finite(np.min(mon.min_obstacle_clearance_m)),
        "min_repulsive_margin_m": _finite(np.min(mon.min_repulsive_margin_m)),
        "separation_violations": int(mon.separation_violations),
        "obstacle_violations": int(mon.obstacle_violations),
        "repulsive_disc_entries": int(mon.repulsive_entries),
        "curvature_violations": int(np.sum(c["curvature_violations"])),
        "failsafe_events": 0,
        "episodes": int(c["episodes"]),
        "degenerate_steps": int(np.sum(c["degenerate_steps"])),
        "saturation_frac": float(np.mean(c["saturated_steps"]) / steps),
        "avoidance_active_frac": float(np.mean(c["avoiding_steps"]) / steps),
        "detour_ratio": float(np.sum(c["flown_m"]) / np.sum(c["virtual_m"])) if np.sum(c["virtual_m"]) > 0
        else None,
        "path_error_m": metrics.stats_rms_p95_max(result.path_error_m[after]),
        "true_path_error_m": metrics.stats_rms_p95_max(true_err[after]),
        "coordination_error_edges": _coord_stats(e_edges[after], e_edges_m[after]) if edges_i.size
        else dict(NO_EDGES),
        "coordination_error_all_pairs": _coord_stats(e_all[after], e_all_m[after]),
        "coordination_error_quiet_all_pairs": _coord_stats(e_all[quiet], e_all_m[quiet]),
        "coordination_error_final_all_pairs_max": float(np.max(np.abs(e_all[-1]))) if e_all.size else None,
        "compute_us_per_robot_step": float(1e6 * c["compute_s"] / (steps * n)),
    }
    opts = sc.options
    return {
        "mission": sc.name, "simulator": "kinematic",
        "sim_time_s": float(c["steps"] * sc.dt_s), "wall_time_s": float(result.wall_time_s),
        "speedup": float(c["steps"] * sc.dt_s / result.wall_time_s) if result.wall_time_s > 0 else None,
        "dt_s": float(sc.dt_s), "settle_s": float(sc.settle_s),
        "control_rate_hz": {"target": 1.0 / sc.dt_s, "achieved": 1.0 / sc.dt_s},
        "options": {k: (v if isinstance(v, (str, int, float, bool)) else str(v))
                    for k, v in dataclasses.asdict(opts).items()},
        "aircraft": aircraft, "fleet": fleet,
    }


def _finite(x):
    x = float(x)
    return x if np.isfinite(x) else None


NO_EDGES = {"rms": None, "max": None, "rms_m": None, "max_m": None}   # no edge (graph: none, a lone vehicle)


def _coord_stats(err_w, err_m) -> dict:
    a = metrics.stats_rms_p95_max(err_w)
    b = metrics.stats_rms_p95_max(err_m)
    return {"rms": a["rms"], "max": a["max"], "rms_m": b["rms"], "max_m": b["max"]}


def _sampled_min_separation(result: RunResult) -> np.ndarray:
    """Nearest-neighbour disc separation at the recorded samples (fallback for robots never near another)."""
    n = result.pos_m.shape[1]
    r_c = np.asarray(result.scenario.robots.safety_radius_m, dtype=float)
    if n < 2:
        return np.full(n, np.inf)
    from scipy.spatial import cKDTree
    best = np.full(n, np.inf)
    for pos in result.pos_m:
        d, j = cKDTree(pos).query(pos, k=2)
        best = np.minimum(best, d[:, 1] - r_c - r_c[j[:, 1]])
    return best


def write_outputs(result: RunResult, out_dir, plots: bool = True) -> dict:
    """summary.json, trajectories.npz and (optionally) plots/*.png into out_dir."""
    out = FsPath(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(result)
    if plots:
        gamma_written = bool(np.isfinite(np.asarray(result.gamma, dtype=float)).any())
        summary["plots"] = {"gamma_png": "written" if gamma_written else
                            "not written: no avoidance episode latched a γ during the run"}
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=2, allow_nan=False))
    np.savez_compressed(out / "trajectories.npz", t_s=result.t_s, pos_m=result.pos_m,
                        course_rad=result.course_rad, w=result.w, gamma=result.gamma,
                        path_error_m=result.path_error_m, turn_rate_cmd_rps=result.turn_rate_cmd_rps,
                        avoiding=result.avoiding, sysid=np.asarray(result.scenario.sysids))
    if plots:
        from sim.kinematic import plots as plotting
        plotting.plot_run(result, out / "plots")
    return summary


def json_safe(x):
    """Plain JSON types; non-finite numbers become null (JSON has no inf/nan)."""
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


# ---------------------------------------------------------------- missions

def scenario_from_plan(plan, dt_s=None, duration_s=None, seed=None, start_jitter_m=0.0, **overrides) -> Scenario:
    """A kinematic Scenario from a resolved mission Plan (dscvf_gcs.mission). Robots fly at their nominal speed
    (airspeed for aircraft: the kinematic model has no wind) with the Plan's ū (R1, already for V_ground,max)."""
    options = apply_overrides(plan.options, **overrides)
    robots = plan.robot_states()
    if start_jitter_m:
        if not start_jitter_m > 0:
            raise ValueError(f"start_jitter_m must be >= 0, got {start_jitter_m}. Fix: give a distance in metres")
        rng = np.random.default_rng(seed)
        robots.pos_m = robots.pos_m + rng.normal(0.0, start_jitter_m, robots.pos_m.shape)
    control = plan.mission.control
    return Scenario(name=plan.mission.name, paths=plan.paths, robots=robots, obstacles=plan.obstacles(),
                    coordination=plan.coordination(), options=options, w0=np.asarray(plan.w0, dtype=float),
                    duration_s=float(control.duration_s if duration_s is None else duration_s),
                    settle_s=float(control.settle_time_s),
                    dt_s=float(default_dt_s(options, control.rate_hz) if dt_s is None else dt_s),
                    sysids=np.asarray(plan.sysids), types=list(plan.vehicle_types))


def scenario_from_mission(mission_file, dt_s=None, duration_s=None, seed=None, start_jitter_m=0.0,
                          **overrides) -> Scenario:
    """Load + resolve a mission file into a kinematic Scenario; CLI overrides applied to the field options."""
    from dscvf_gcs.mission import load_plan
    return scenario_from_plan(load_plan(mission_file), dt_s=dt_s, duration_s=duration_s, seed=seed,
                              start_jitter_m=start_jitter_m, **overrides)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim.kinematic", description=__doc__.splitlines()[0])
    p.add_argument("--mission", required=True, help="mission YAML file")
    p.add_argument("--gamma", help="adaptive | adaptive-unlatched | reachable | NUMBER (overrides the mission)")
    p.add_argument("--reactive", choices=["default", "literal"])
    p.add_argument("--law", choices=["paper", "feedforward"])
    p.add_argument("--avoidance", choices=["paper", "symmetric", "off"])
    p.add_argument("--bump", choices=["constant", "smooth"])
    p.add_argument("--duration", type=float, help="simulated seconds (default: the mission's duration)")
    p.add_argument("--dt", type=float, help="step in seconds (default: min(1/control.rate_hz, 0.2/k_theta, 0.02))")
    p.add_argument("--seed", type=int, default=0, help="seed of the start jitter (the run is otherwise deterministic)")
    p.add_argument("--start-jitter-m", type=float, default=0.0, help="Gaussian start-position noise (m), seeded")
    p.add_argument("--out", default=None, help="output folder (default runs/<mission>-kin-<UTC stamp>)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--model", choices=["unicycle", "gcs"], default="unicycle",
                   help="unicycle: constant-speed robots on the bare field (default); gcs: the ground station's "
                        "decision code on the fixed-wing model with roll-in lag and wind (sim/kinematic/gcs.py; "
                        "--dt is then the model's step, default 1/40 s)")
    p.add_argument("--wind", type=float, nargs=2, metavar=("SPEED", "FROM_DEG"),
                   help="--model gcs: a constant wind instead of the mission's (m/s, compass degrees it blows from)")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.model == "gcs":
        if args.start_jitter_m:
            parser.error("--start-jitter-m goes with --model unicycle. Fix: drop it with --model gcs")
        from sim.kinematic import gcs
        return gcs.main_args(args)
    if args.wind is not None:
        parser.error("--wind goes with --model gcs (the unicycle model has no wind). Fix: add --model gcs")
    try:
        sc = scenario_from_mission(args.mission, dt_s=args.dt, duration_s=args.duration, seed=args.seed,
                                   start_jitter_m=args.start_jitter_m, gamma=args.gamma, reactive=args.reactive,
                                   law=args.law, avoidance=args.avoidance, bump=args.bump)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = args.out or f"runs/{sc.name}-kin-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"
    print(f"{sc.name}: {len(sc.w0)} robots, {sc.duration_s:g} s at dt {sc.dt_s:g} s", file=sys.stderr)
    result = run(sc, progress=True)
    summary = write_outputs(result, out, plots=not args.no_plots)
    f = summary["fleet"]
    print(f"wrote {out}: min separation {f['min_separation_m']}, min obstacle clearance "
          f"{f['min_obstacle_clearance_m']}, repulsive-disc entries {f['repulsive_disc_entries']}, "
          f"curvature violations {f['curvature_violations']}, episodes {f['episodes']}, "
          f"{f['compute_us_per_robot_step']:.1f} µs/robot-step")
    return 0


if __name__ == "__main__":
    sys.exit(main())
