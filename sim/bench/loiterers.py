"""Passing an aircraft that does not avoid: the paper's trigger against `trigger: relative` on the rig's own tracks.

    python -m sim.bench.loiterers [--mission missions/loiter.yaml] [--record 150] [--out runs/bench_loiterers.json]
    python -m sim.bench.loiterers --synthetic [--out runs/bench_loiterers_synthetic.json]

An aircraft the ground station does not command (still waiting in LOITER, taken over, in RTL round its home) moves,
and the field sees it as a disc. This records the JSBSim rig's aircraft loitering where the mission starts them
(`sim.rig.fleet`, GLOBAL_POSITION_INT over MAVLink, `--record` vehicle seconds: the spiral out from the loiter centre
and the settled loiter), then replays each track as the other aircraft against one commanded aircraft in the kinematic
model: it starts `--backs` metres of path before the loiter centre, `--offsets` seconds into the track, flies the
mission's field with the GCS's radii and a roll-in (ROLL_IN_DELAY_S, then first order ROLL_IN_TAU_S), and the
closest centre distance is compared with 2 r_c. Starts where the GCS would not take the aircraft over (its engage
gate: a full turn must clear every tower's repulsive disc by ENGAGE_LEAD_S of flight) are skipped (counted).
`--synthetic` replaces the rig's tracks by ideal loiters (loiter_track: `--radius` m at the aircraft's cruise,
clockwise as ArduPlane's default and counter-clockwise) centred on the path `--before` metres of path ahead of the
first tower, every 30° of phase: the loiterer next to the tower, where the two episodes overlap. Methods (both
modes): the mission's options with the paper's trigger; with the relative one, the loiterer's turn rate known (as the
GCS gives it, from the roll of an aircraft it does not command); the same predicting it straight on; and that with
`guard: off` (the mission without the tower guard, docs/design/decisions/tower-guard.md).
Prints a table and writes JSON. A benchmark, not a test: tests/test_field_encounters.py and tests/test_field_guard.py
assert the synthetic cases.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from dscvf_gcs.field import Coordination, FieldMemory, RobotStates, Sensed, dscvf_step  # noqa: E402
from dscvf_gcs.mission import load_plan, start_w  # noqa: E402
from dscvf_gcs.protocol import parse_ready_line  # noqa: E402
from dscvf_gcs.station.laws import TRACKING_LAG_S, engage_clearance_m, static_safety_radius_m  # noqa: E402
from sim.bench.sitl import stop_rig  # noqa: E402
from pymavlink import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
ROLL_IN_DELAY_S = 0.3        # the autopilot realises a turn rate ~0.8 s late (missions/loiter.yaml): delay ...
ROLL_IN_TAU_S = 0.5          # ... then first order
STEP_S = 0.05


def record_tracks(mission: Path, record_s: float, speedup: float = 10.0) -> dict[int, np.ndarray]:
    """The rig's aircraft as they fly from the start (no GCS commands; a GCS heartbeat every vehicle second):
    sysid -> (T, 5) rows of vehicle time s, east m, north m, v_east, v_north (m/s)."""
    plan = load_plan(mission)
    frame, count = plan.frame, len(plan.sysids)
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = gcs.port.getsockname()[1]
    rig = subprocess.Popen([sys.executable, "-m", "sim.rig.fleet", "--mission", str(mission), "--speedup", str(speedup),
                            "--single-port", str(port), "--base-port", "0"], cwd=ROOT,
                           env=dict(os.environ, JSBSIM_DEBUG="0"), stdout=subprocess.PIPE, text=True,
                           start_new_session=True)
    rows: dict[int, list] = {}
    try:
        while parse_ready_line(rig.stdout.readline() or "x") is None:
            if rig.poll() is not None:
                raise RuntimeError("the rig did not start")
        beat, deadline = 0.0, time.monotonic() + 4.0 * record_s / speedup + 30.0
        while time.monotonic() < deadline:
            if time.monotonic() - beat > 1.0 / speedup:
                gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
                beat = time.monotonic()
            msg = gcs.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.1)
            if msg is None:
                continue
            e, n, _ = frame.to_enu(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3)
            track = rows.setdefault(msg.get_srcSystem(), [])
            track.append((msg.time_boot_ms * 1e-3, float(e), float(n), msg.vy * 1e-2, msg.vx * 1e-2))
            if len(rows) == count and all(r[-1][0] - r[0][0] >= record_s for r in rows.values()):
                break
    finally:
        stop_rig(rig)
        gcs.close()
    out = {}
    for sysid, r in rows.items():
        a = np.array(r, dtype=float)
        a[:, 0] -= a[0, 0]
        out[sysid] = a
    return out


def loiter_track(centre_m, radius_m: float = 80.0, speed_mps: float = 22.0, phase_rad: float = 0.0,
                 clockwise: bool = True, duration_s: float = 200.0) -> np.ndarray:
    """An ideal loiter about centre_m from phase_rad round it (80 m: the rig's WP_LOITER_RAD for the Aerosonde):
    rows t, e, n, v_e, v_n at STEP_S."""
    t = np.arange(0.0, duration_s, STEP_S)
    rate = (-1.0 if clockwise else 1.0) * speed_mps / radius_m
    a = phase_rad + rate * t
    return np.column_stack([t, centre_m[0] + radius_m * np.cos(a), centre_m[1] + radius_m * np.sin(a),
                            -radius_m * rate * np.sin(a), radius_m * rate * np.cos(a)])


def path_w_before(plan, point_m, before_m: float) -> float:
    """w on the plan's first path before_m metres of path before the path point nearest point_m."""
    path = plan.paths[plan.path_index[0]]
    w_c = start_w(path, np.asarray(point_m, dtype=float), 0.0)
    return w_c - before_m / float(np.hypot(*path.df(np.array(w_c))))


def path_point_before(plan, point_m, before_m: float) -> np.ndarray:
    """The point of the plan's first path before_m metres of path before the path point nearest point_m."""
    path = plan.paths[plan.path_index[0]]
    return np.array(path.f(np.array([path_w_before(plan, point_m, before_m)]))[0], dtype=float)


def roll_in_flight(plan, options, back_m: float, near_m, duration_s: float = 40.0, other=None,
                   static_radius_m: float | None = None) -> dict:
    """One commanded aircraft (the plan's first: path, safety radius r_c, ū at its highest ground speed, flown at
    that speed; kinematic with the roll-in lag and the GCS's radii: r_c + v·TRACKING_LAG_S, and
    static_safety_radius_m against the towers) starts back_m of path before the path point nearest near_m, on its
    path and along it. other(t) -> (e, n, v_e, v_n) or None: another aircraft, a non-cooperative disc of the same
    radius with that velocity. Returns the flight at the STEP_S steps: "t_s", "pos_m" (T, 2), "w" (T,),
    "avoiding" (T,), "path_error_m" (T,), "other_m" (T, 2) or None, and "r_c_m", "start_clearance_m" (the start's
    full-turn clearance to the towers' repulsive discs less ENGAGE_LEAD_S of flight: < 0, the GCS's engage gate
    would not take it over there). static_radius_m: r_c against the towers instead of the GCS's."""
    path = plan.paths[plan.path_index[0]]
    speed_mps, u_bar = float(plan.ground_speed_max_mps[0]), float(plan.turn_limit_rps[0])
    obstacles = plan.obstacles()
    w0 = path_w_before(plan, near_m, back_m)
    pos = np.array(path.f(np.array([w0]))[0], dtype=float)
    tangent = path.df(np.array([w0]))[0]
    course, u_now = float(math.atan2(tangent[1], tangent[0])), 0.0
    queued = [0.0] * int(round(ROLL_IN_DELAY_S / STEP_S))
    r_c = float(plan.safety_radius_m[0])
    r_field = r_c + speed_mps * TRACKING_LAG_S
    r_static = float(static_safety_radius_m(r_c, r_field, options) if static_radius_m is None else static_radius_m)
    start_clear = float(np.min(engage_clearance_m(pos[None], [course], [speed_mps], [speed_mps / u_bar],
                                                  obstacles.center_m, options.k_s * obstacles.radius_m + r_static),
                               initial=math.inf))
    memory = FieldMemory.initial(np.array([w0]))
    coordination = Coordination(laplacian=np.zeros((1, 1)), w_star=np.zeros(1))
    rows = {"t_s": [], "pos_m": [], "w": [], "avoiding": [], "path_error_m": [], "other_m": []}
    for k in range(int(duration_s / STEP_S)):
        t = k * STEP_S
        sensed = Sensed.none()
        if other is not None:
            o = np.asarray(other(t), dtype=float)
            sensed = Sensed(o[None, :2], np.array([r_field]), np.array([1]), np.array([False]), o[None, 2:4],
                            o[4:5] if len(o) > 4 else None)
            rows["other_m"].append(o[:2])
        robots = RobotStates(pos[None], np.array([course]), np.array([speed_mps]),
                             np.array([u_bar]), np.array([r_field]), np.array([0]),
                             np.array([plan.path_index[0]]), np.array([r_static]))
        cmd, memory = dscvf_step(plan.paths, robots, memory, obstacles, sensed, coordination, options, STEP_S)
        queued.append(float(cmd.turn_rate_cmd_rps[0]))
        u_now += (queued.pop(0) - u_now) * STEP_S / ROLL_IN_TAU_S
        course += u_now * STEP_S
        pos = pos + speed_mps * STEP_S * np.array([math.cos(course), math.sin(course)])
        for key, value in (("t_s", t + STEP_S), ("pos_m", pos), ("w", float(memory.w[0])),
                           ("avoiding", bool(cmd.avoiding[0])), ("path_error_m", float(cmd.path_error_m[0]))):
            rows[key].append(value)
    out = {k: np.array(v) for k, v in rows.items()}
    out["other_m"] = out["other_m"] if other is not None else None
    out.update(r_c_m=r_c, start_clearance_m=start_clear)
    return out


def track_turn_rate_rps(track: np.ndarray) -> np.ndarray:
    """The track's course rate (rad/s, CCW positive) from its velocities (rows t, e, n, v_e, v_n)."""
    course = np.unwrap(np.arctan2(track[:, 4], track[:, 3]))
    return np.gradient(course, track[:, 0]) if len(track) > 1 else np.zeros(len(track))


def encounter(plan, options, track: np.ndarray, t_off_s: float, back_m: float, duration_s: float = 40.0,
              near_m=None, turning: bool = False):
    """roll_in_flight against the track (rows t, e, n, v_e, v_n) replayed from t_off_s, starting back_m of path
    before the path point nearest near_m (default: the track's first position, where the rig's aircraft entered
    LOITER); turning: the field is also given the track's turn rate (Sensed.turn_rate_rps). Returns (closest
    centre distance m, tower clearance m: distance − radius − r_c as in summary.json, the start's clearance to the
    towers' repulsive discs m)."""
    near_m = track[0, 1:3] if near_m is None else near_m
    cols = [track[:, c] for c in (1, 2, 3, 4)] + ([track_turn_rate_rps(track)] if turning else [])
    flight = roll_in_flight(plan, options, back_m, near_m, duration_s,
                            other=lambda t: [np.interp(t_off_s + t, track[:, 0], col) for col in cols])
    closest = float(np.min(np.hypot(*(flight["pos_m"] - flight["other_m"]).T)))
    return closest, tower_clearance_m(plan, flight), flight["start_clearance_m"]


def tower_clearance_m(plan, flight) -> float:
    """The flight's smallest distance to a tower minus its radius and r_c (summary.json's clearance), inf if none."""
    obstacles = plan.obstacles()
    if not len(obstacles.radius_m):
        return math.inf
    d = np.hypot(*(flight["pos_m"][:, None, :] - obstacles.center_m[None]).transpose(2, 0, 1))
    return float(np.min(d - obstacles.radius_m[None])) - flight["r_c_m"]


def _cases(args, plan):
    """(label dict, track, t_off_s, back_m, near_m) per encounter."""
    if not args.synthetic:
        tracks = record_tracks(Path(args.mission), args.record)
        return [({"sysid": sysid, "back_m": back, "offset_s": t_off}, track, t_off, back, None)
                for sysid, track in sorted(tracks.items()) for back in args.backs for t_off in args.offsets]
    tower = plan.obstacles().center_m[0]
    speed = float(plan.speed_mps[0])                    # the loiterer at cruise (airspeed)
    cases = []
    for before in args.before:
        centre = path_point_before(plan, tower, before)
        for clockwise in (True, False):
            for phase in range(0, 360, 30):
                track = loiter_track(centre, args.radius, speed, np.radians(phase), clockwise)
                cases.append(({"before_m": before, "clockwise": clockwise, "phase_deg": phase}, track, 0.0,
                              args.backs[0], centre))
    return cases


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.loiterers", description=__doc__.splitlines()[0])
    p.add_argument("--mission", default=str(ROOT / "missions" / "loiter.yaml"))
    p.add_argument("--record", type=float, default=140.0, help="vehicle seconds of rig tracks to record")
    p.add_argument("--offsets", type=float, nargs="+", default=list(range(0, 100, 5)),
                   help="seconds into each track at which the encounter starts")
    p.add_argument("--backs", type=float, nargs="+", default=[400.0, 250.0],
                   help="metres of path between the commanded aircraft's start and the loiter centre")
    p.add_argument("--synthetic", action="store_true", help="ideal loiters next to the first tower instead")
    p.add_argument("--before", type=float, nargs="+", default=[160.0, 190.0, 220.0, 250.0, 280.0],
                   help="--synthetic: metres of path between the loiter centre and the tower")
    p.add_argument("--radius", type=float, default=80.0, help="--synthetic: loiter radius, m")
    p.add_argument("--out", default=None, help="default runs/bench_loiterers[_synthetic].json")
    args = p.parse_args(argv)
    if not args.synthetic and max(args.offsets) + 40.0 > args.record:
        p.error(f"--record must cover the last offset + 40 s of encounter ({max(args.offsets) + 40.0:g} s)")
    out = args.out or f"runs/bench_loiterers{'_synthetic' if args.synthetic else ''}.json"
    plan = load_plan(args.mission)
    if args.synthetic and not len(plan.obstacles().radius_m):
        p.error(f"--synthetic needs a tower in the mission; {args.mission} has none")
    cases = _cases(args, plan)
    relative = dataclasses.replace(plan.options, trigger="relative")
    methods = {"static": (dataclasses.replace(plan.options, trigger="static"), True),   # (options, turn rate)
               "relative": (relative, True),
               "relative, straight": (relative, False),
               "relative, straight, no guard": (dataclasses.replace(relative, guard="off"), False)}
    limit_m = 2 * float(plan.safety_radius_m[0])
    rows = []
    for name, (options, turning) in methods.items():
        closest, towers, skipped, runs = [], [], 0, []
        for label, track, t_off, back, near in cases:
            d, tower, start_clear = encounter(plan, options, track, t_off, back, near_m=near, turning=turning)
            if start_clear < 0:
                skipped += 1
                continue
            closest.append(d)
            towers.append(tower)
            runs.append({**label, "closest_m": round(d, 2), "tower_clearance_m": round(tower, 2)})
        c, tw = np.array(closest), np.array(towers)
        rows.append({"method": name, "encounters": len(c), "skipped_not_engageable": skipped,
                     "closer_than_2rc": int(np.sum(c < limit_m)), "closest_m": float(c.min()),
                     "p10_m": float(np.percentile(c, 10)), "tower_entries": int(np.sum(tw < 0.0)),
                     "tower_clearance_min_m": float(tw.min()), "runs": runs})
    print(f"{'method':<28} {'encounters':>10} {'< 2 r_c':>8} {'closest m':>10} {'p10 m':>7} {'tower < 0':>9} "
          f"{'tower clearance m':>18}")
    for r in rows:
        print(f"{r['method']:<28} {r['encounters']:>10} {r['closer_than_2rc']:>8} {r['closest_m']:>10.1f} "
              f"{r['p10_m']:>7.1f} {r['tower_entries']:>9} {r['tower_clearance_min_m']:>18.1f}")
    print("(starts skipped where the GCS's engage gate would not take the aircraft over: "
          + ", ".join(f"{r['skipped_not_engageable']} ({r['method']})" for r in rows)
          + "; tower clearance = distance − radius − r_c, < 0 is a violation)")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", encoding="utf-8") as fh:
        json.dump({"benchmark": "passing a loitering aircraft that does not avoid", "mission": args.mission,
                   "synthetic": args.synthetic, "record_s": None if args.synthetic else args.record,
                   "limit_m": limit_m, "rows": rows}, fh, indent=2)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
