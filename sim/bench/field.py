"""Cost benchmark of `dscvf_step`: µs per robot-step against fleet size (BENCHMARKS.md S6, single thread).

N robots fly one closed circle at a constant spacing along the path (so density is the same for every N), with
~20 obstacles on and near the path and inter-robot avoidance on (paper rule by default). The fleet is flown by the
kinematic integrator for a warm-up so avoidance episodes are live, then every further step of `dscvf_step` is timed.

    python -m sim.bench.field [--sizes 10 100 1000] [--steps 500] [--avoidance paper] [--out runs/bench_field.json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from dscvf_gcs.field import (
    Coordination,
    FieldMemory,
    FieldOptions,
    Obstacles,
    RobotStates,
    Sensed,
    dscvf_step,
    even_offsets,
    ring_graph,
)
from dscvf_gcs.field.paths import Circle
from dscvf_gcs.field.physics import turn_rate_limit_rps
from sim.kinematic import arc_step

# UAV-scale fleet (BENCHMARKS.md): 20 m/s, 35° bank, 10 m safety radius, 40 m towers.
SPEED_MPS = 20.0
ROLL_LIMIT_DEG = 35.0
SAFETY_RADIUS_M = 10.0
SPACING_M = 200.0                 # along the path between neighbours
OBSTACLE_RADIUS_M = 40.0
N_OBSTACLES = 20


def _place_obstacles(path, radius_m, starts_m, rng):
    """N_OBSTACLES discs on or near the path (±30 m), none within 80 m of a start (no robot starts inside Q)."""
    tree = cKDTree(starts_m)
    centers = []
    for _ in range(100 * N_OBSTACLES):
        w = rng.uniform(0, path.period_w)
        c = path.f(w) * (radius_m + rng.uniform(-30.0, 30.0)) / radius_m
        if tree.query(c)[0] >= 80.0:
            centers.append(c)
        if len(centers) == N_OBSTACLES:
            break
    return np.array(centers).reshape(-1, 2)


def make_fleet(n: int, avoidance: str, seed: int = 0):
    """Paths, robot states, memory, obstacles, sensed and coordination for N robots on one circle."""
    rng = np.random.default_rng(seed)
    radius_m = max(n * SPACING_M / (2 * np.pi), 400.0)
    path = Circle(radius_m)
    u_max = float(turn_rate_limit_rps(ROLL_LIMIT_DEG, SPEED_MPS))
    w_star = even_offsets(n, path.period_w)
    w0 = w_star.copy()
    pos = path.f(w0) + rng.normal(0.0, 5.0, (n, 2))
    tangent = path.df(w0)
    course = np.arctan2(tangent[:, 1], tangent[:, 0]) + rng.normal(0.0, 0.1, n)
    robots = RobotStates(pos_m=pos, course_rad=course, speed_mps=np.full(n, SPEED_MPS),
                         turn_limit_rps=np.full(n, u_max), safety_radius_m=np.full(n, SAFETY_RADIUS_M),
                         priority=np.arange(n), path_index=np.zeros(n, dtype=int))
    centers = _place_obstacles(path, radius_m, pos, rng)
    obstacles = Obstacles(center_m=centers, radius_m=np.full(len(centers), OBSTACLE_RADIUS_M))
    sensed = Sensed(pos_m=pos, radius_m=robots.safety_radius_m, priority=robots.priority,
                    cooperative=np.ones(n, dtype=bool))
    coordination = Coordination(laplacian=ring_graph(n), w_star=w_star)
    options = FieldOptions(length_scale_m=path.extent_m() / 5.0, avoidance=avoidance, k_theta=2.0,
                           sensing_range_m=1000.0)
    return [path], robots, FieldMemory.initial(w0), obstacles, sensed, coordination, options


def time_steps(step, n: int, steps: int, warmup_steps: int, avoidance: str = "paper", dt_s: float = 0.1):
    """Fly make_fleet(n) with `step` (dscvf_step's signature); (wall seconds per timed step, avoiding fraction per
    timed step, obstacle count). Shared by this benchmark and sim.bench's per-method cost."""
    paths, robots, memory, obstacles, sensed, coordination, options = make_fleet(n, avoidance)
    per_step_s = []
    avoiding = []
    for k in range(warmup_steps + steps):
        sensed.pos_m = robots.pos_m
        t0 = time.perf_counter()
        cmd, memory = step(paths, robots, memory, obstacles, sensed, coordination, options, dt_s)
        elapsed = time.perf_counter() - t0
        if k >= warmup_steps:
            per_step_s.append(elapsed)
            avoiding.append(float(np.mean(cmd.avoiding)))
        robots.pos_m, robots.course_rad = arc_step(robots.pos_m, robots.course_rad, robots.speed_mps,
                                                   cmd.turn_rate_cmd_rps, dt_s)
    return np.asarray(per_step_s), np.asarray(avoiding), int(obstacles.radius_m.size)


def bench_size(n: int, steps: int, warmup_steps: int, avoidance: str, dt_s: float = 0.1) -> dict:
    per_step_s, avoiding, n_obstacles = time_steps(dscvf_step, n, steps, warmup_steps, avoidance, dt_s)
    us = 1e6 * per_step_s / n
    return {"n": n, "steps": steps, "median_us_per_robot_step": float(np.median(us)),
            "p99_us_per_robot_step": float(np.percentile(us, 99)),
            "median_ms_per_fleet_step": float(np.median(per_step_s) * 1e3),
            "avoiding_frac": float(np.mean(avoiding)), "obstacles": n_obstacles,
            "avoidance": avoidance}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.field", description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000])
    p.add_argument("--steps", type=int, default=500, help="timed steps per size (the median is over these)")
    p.add_argument("--warmup", type=int, default=100, help="untimed steps first (episodes become active)")
    p.add_argument("--avoidance", choices=["paper", "symmetric", "off"], default="paper")
    p.add_argument("--out", default="runs/bench_field.json", help="JSON result file")
    args = p.parse_args(argv)
    rows = []
    print(f"{'N':>6} {'median µs/robot-step':>21} {'p99 µs/robot-step':>18} {'ms/fleet-step':>14} "
          f"{'avoiding':>9}")
    for n in args.sizes:
        row = bench_size(n, args.steps, args.warmup, args.avoidance)
        rows.append(row)
        print(f"{n:>6} {row['median_us_per_robot_step']:>21.2f} {row['p99_us_per_robot_step']:>18.2f} "
              f"{row['median_ms_per_fleet_step']:>14.3f} {row['avoiding_frac']:>9.3f}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump({"benchmark": "dscvf_step cost", "single_thread": True, "rows": rows}, fh, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
