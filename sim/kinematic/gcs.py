"""The ground station's own decision code flying the fixed-wing model: a prediction of a SITL flight.

Each control step (the mission's control.rate_hz, vehicle time) the fleet picture is sensed from the model as the
station senses it from telemetry (position, ground course and speed, airspeed, roll, the wind; no latency), the
station's Decider (dscvf_gcs/station/decide.py) decides, and its commands reach the model as the link delivers them:
course setpoints when due (the commander's resend rules, dscvf_gcs/link/commander.py), bank setpoints every step,
airspeed setpoints from the ground-speed hold when they changed enough (station/speed.py). Between steps the model
(aircraft.py) flies at the rig's navigation rate; separation and tower clearance are checked continuously on every
model step (metrics.ContinuousMonitor), the GCS's own figures (path error, coordination, curvature) come from the
GCS's FleetMetrics fed exactly as a flight feeds it (dscvf_gcs/metrics.py).

Every aircraft is engaged at its start (the plan's start point and course, wings level at its planned airspeed): the
rig's take-over from the loiter is not modelled.

    python -m sim.kinematic --mission missions/loiter.yaml --model gcs [--duration S] [--wind SPEED FROM_DEG]
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from dscvf_gcs.field import FieldMemory
from dscvf_gcs.field.cooperative import laplacian_edges
from dscvf_gcs.field.heading import wrap_angle
from dscvf_gcs.field.physics import G_MPS2
from dscvf_gcs.link.commander import COURSE_KEEPALIVE_S, COURSE_MIN_PERIOD_S, COURSE_RESEND_DEG
from dscvf_gcs.metrics import FleetMetrics, StepSample
from dscvf_gcs.mission.frame import wind_velocity_mps
from dscvf_gcs.station.decide import Decider, FleetPicture, SpeedHold, ground_speed_hold
from dscvf_gcs.station.laws import (
    SPEED_LEAD_S,
    SPEED_MARGIN_MPS,
    SPEED_MIN_PERIOD_S,
    SPEED_RESEND_MPS,
    turn_rate_from_roll_rps,
)
from dscvf_gcs.station.setup import recover_time_s, setup_from_plan
from sim.kinematic import metrics
from sim.kinematic.aircraft import (
    AIRSPEED_ACCEL_MPS2,
    AIRSPEED_TAU_S,
    COURSE_TAU_S,
    ROLL_SLEW_DPS,
    ROLL_TAU_S,
    STEP_S,
    FixedWingFleet,
)


@dataclasses.dataclass
class GcsFlight:
    """A flight of fly_plan: the summary plus the recorded series (for plots and trajectories.npz)."""
    summary: dict
    t_s: np.ndarray                # (T,)
    pos_m: np.ndarray              # (T, N, 2)
    course_rad: np.ndarray         # (T, N)
    w: np.ndarray                  # (T, N)
    gamma: np.ndarray              # (T, N)
    path_error_m: np.ndarray       # (T, N)
    turn_rate_cmd_rps: np.ndarray  # (T, N)
    avoiding: np.ndarray           # (T, N) bool
    bank_rad: np.ndarray           # (T, N)
    airspeed_mps: np.ndarray       # (T, N)


def fly_plan(plan, *, duration_s=None, wind_speed_mps=None, wind_from_deg=None, dt_s=None, seed=0,
             record_hz=10.0) -> dict:
    """Fly a resolved mission (dscvf_gcs.mission.load_plan) with the ground station's decision code on the
    fixed-wing model; the summary (fly_plan_series for the series too). duration_s: vehicle seconds (default the
    mission's control.duration_s); wind_speed_mps / wind_from_deg: a constant wind instead of the mission's (the
    station still plans with the mission's, and senses this one as the autopilot's WIND estimate); dt_s: the model's
    step (default the rig's navigation step, 1/40 s; the control step is a whole number of them); seed: the model is
    deterministic, the seed is recorded only; record_hz: rate of the recorded series."""
    return fly_plan_series(plan, duration_s=duration_s, wind_speed_mps=wind_speed_mps, wind_from_deg=wind_from_deg,
                           dt_s=dt_s, seed=seed, record_hz=record_hz).summary


def fly_plan_series(plan, *, duration_s=None, wind_speed_mps=None, wind_from_deg=None, dt_s=None, seed=0,
                    record_hz=10.0) -> GcsFlight:
    """fly_plan with the recorded series."""
    setup = setup_from_plan(plan)        # ValueError (named field and fix) for robots or a missing origin
    duration = float(setup.duration_s if duration_s is None else duration_s)
    if not duration > 0:
        raise ValueError(f"duration_s must be > 0 vehicle seconds, got {duration_s}. Fix: e.g. 300")
    step_s = float(STEP_S if dt_s is None else dt_s)
    if not step_s > 0:
        raise ValueError(f"dt_s must be > 0 seconds, got {dt_s}. Fix: e.g. 0.025")
    if not record_hz > 0:
        raise ValueError(f"record_hz must be > 0, got {record_hz}. Fix: e.g. 10")
    wind_speed = float(setup.wind_speed_mps if wind_speed_mps is None else wind_speed_mps)
    wind_from = float(setup.wind_from_deg if wind_from_deg is None else wind_from_deg)
    if not (math.isfinite(wind_speed) and wind_speed >= 0 and math.isfinite(wind_from)):
        raise ValueError(f"wind: speed {wind_speed_mps} m/s from {wind_from_deg} deg is not valid. Fix: a speed "
                         ">= 0 and a compass direction in degrees")
    wind_enu = wind_velocity_mps(wind_speed, wind_from)
    n = len(setup.aircraft)
    period_s = 1.0 / setup.rate_hz
    n_sub = max(1, int(round(period_s / step_s)))
    step_s = period_s / n_sub
    n_steps = int(round(duration / period_s))
    decider = Decider.from_setup(setup)
    r_c = decider.safety_radius_m
    roll_limit_deg = np.array([a.roll_limit_deg for a in setup.aircraft], dtype=float)
    lateral_accel = G_MPS2 * np.tan(np.radians(roll_limit_deg))
    lo = np.array([a.min_airspeed_mps for a in setup.aircraft]) + SPEED_MARGIN_MPS
    hi = np.array([a.max_airspeed_mps for a in setup.aircraft]) - SPEED_MARGIN_MPS
    planned = decider.planned_airspeed_mps
    start_course = np.asarray(plan.start_course_rad, dtype=float)
    fleet = FixedWingFleet(pos_m=np.asarray(plan.start_pos_m, dtype=float), heading_rad=start_course,
                           bank_rad=np.zeros(n), airspeed_mps=planned, roll_limit_rad=np.radians(roll_limit_deg),
                           airspeed_min_mps=[a.min_airspeed_mps for a in setup.aircraft],
                           airspeed_max_mps=[a.max_airspeed_mps for a in setup.aircraft], wind_enu_mps=wind_enu)
    fm = FleetMetrics(safety_radius_m=r_c, obstacle_center_m=setup.obstacle_center_m,
                      obstacle_radius_m=setup.obstacle_radius_m, edges=laplacian_edges(setup.laplacian),
                      w_star=decider.w_star, settle_time_s=setup.settle_time_s, recover_time_s=recover_time_s(setup))
    monitor = metrics.ContinuousMonitor(r_c, decider.obstacles.center_m, decider.obstacles.radius_m,
                                        float(setup.options.k_s), step_s)
    memory = FieldMemory.initial(decider.w_star.copy())
    memory.w = decider.initial_w(memory.w, [], list(range(n)), fleet.pos_m)
    joined = np.zeros(n, dtype=bool)
    holds = [SpeedHold() for _ in range(n)]
    course_held = np.full(n, np.nan)               # the course setpoint the autopilot holds (ENU)
    course_sent_t = np.full(n, -np.inf)
    airspeed_sp = planned.copy()
    speed_sent = np.full(n, np.nan)
    speed_sent_t = np.full(n, -np.inf)
    bank_demand = np.zeros(n)
    ones, zeros = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
    sensed_wind = np.full(n, max(wind_speed, setup.wind_speed_mps))   # the station: max(WIND estimate, mission)
    every = max(1, int(round(setup.rate_hz / record_hz)))
    rec = {k: [] for k in ("t", "pos", "course", "w", "gamma", "perr", "u", "avoid", "bank", "airspeed")}
    pairs_i, pairs_j = np.triu_indices(n, k=1)
    closest = {"separation_m": math.inf}
    closest_tower = {"clearance_m": math.inf}
    episodes = 0
    t_s = 0.0
    t_ctrl_s = 0.0
    wall0 = time.perf_counter()
    for k in range(n_steps + 1):
        # sense: what the telemetry tells the station (no latency: nothing to dead-reckon)
        course, speed, airspeed = fleet.course_rad(), fleet.ground_speed_mps(), fleet.airspeed_mps.copy()
        roll = fleet.bank_rad.copy()
        turn_rate = turn_rate_from_roll_rps(roll, airspeed)
        pic = FleetPicture(pos_m=fleet.pos_m.copy(), course_rad=course, ground_speed_mps=speed, airspeed_mps=airspeed,
                           turn_rate_rps=turn_rate, known=ones, stale=zeros, controlled=ones, age_s=np.zeros(n),
                           wind_speed_mps=sensed_wind, roll_limit_deg=roll_limit_deg,
                           dt_s=0.0 if k == 0 else period_s, wind_enu_mps=np.tile(wind_enu, (n, 1)))
        dec = decider.decide(pic, memory, joined)
        memory, joined = dec.memory, dec.joined
        c = dec.commands
        episodes += int(c.episodes_started)
        t_ctrl_s += pic.dt_s
        fm.record(StepSample(
            t_s=t_ctrl_s, pos_m=pic.pos_m, measured=ones, controlled=ones, w=dec.w,
            path_error_m=np.asarray(c.path_error_m, dtype=float), avoiding=np.asarray(c.avoiding, dtype=bool),
            roll_rad=roll, turn_rate_cmd_rps=np.asarray(c.turn_rate_cmd_rps, dtype=float), turn_limit_rps=dec.u_bar,
            bank_cmd_rad=np.abs(dec.bank_cmd), bank_limit_rad=np.radians(dec.roll_limit),
            metres_per_w=dec.metres_per_w, phase=dec.phase))
        if k % every == 0:
            for key, value in (("t", t_s), ("pos", pic.pos_m), ("course", course), ("w", dec.w),
                               ("gamma", c.gamma), ("perr", c.path_error_m), ("u", c.turn_rate_cmd_rps),
                               ("avoid", c.avoiding), ("bank", roll), ("airspeed", airspeed)):
                rec[key].append(np.array(value, copy=True))
        if k == n_steps:
            break
        # command: as the link delivers it
        if setup.command == "bank":
            bank_demand = np.where(np.isfinite(dec.bank_cmd), dec.bank_cmd, bank_demand)
        else:
            change_deg = np.degrees(np.abs(wrap_angle(dec.course_setpoint_rad - course_held)))
            age = t_s - course_sent_t
            due = (~np.isfinite(course_held) | (age >= COURSE_KEEPALIVE_S)
                   | ((change_deg > COURSE_RESEND_DEG) & (age >= COURSE_MIN_PERIOD_S - 1e-6)))
            due &= np.isfinite(dec.course_setpoint_rad)
            course_held = np.where(due, dec.course_setpoint_rad, course_held)
            course_sent_t = np.where(due, t_s, course_sent_t)
        for i in range(n):
            v_raw = ground_speed_hold(holds[i], t_s, float(dec.speed_target[i]),
                                      float(course[i] + SPEED_LEAD_S * turn_rate[i]), float(speed[i]), wind_enu,
                                      float(lo[i]), float(hi[i]))
            v_cmd = float(np.clip(v_raw, lo[i], hi[i]))
            if np.isfinite(speed_sent[i]) and (abs(v_cmd - speed_sent[i]) <= SPEED_RESEND_MPS
                                               or t_s - speed_sent_t[i] < SPEED_MIN_PERIOD_S):
                continue
            speed_sent[i], speed_sent_t[i], airspeed_sp[i] = v_cmd, t_s, v_cmd
        # fly the control period at the model's step; every step is checked (continuous separation, clearance)
        for _ in range(n_sub):
            if setup.command != "bank":
                bank_demand = fleet.bank_demand_for_course(course_held, np.arctan(lateral_accel / G_MPS2))
            p0, c0, v0 = fleet.pos_m.copy(), fleet.course_rad(), fleet.ground_speed_mps()
            fleet.step(step_s, bank_demand, airspeed_sp)
            t_s += step_s
            p1 = fleet.pos_m
            monitor.add_step(p0, p1, c0, v0, wrap_angle(fleet.course_rad() - c0) / step_s)
            if n > 1:
                sep = np.hypot(*(p1[pairs_i] - p1[pairs_j]).T) - r_c[pairs_i] - r_c[pairs_j]
                m = int(np.argmin(sep))
                if sep[m] < closest["separation_m"]:
                    closest = {"separation_m": float(sep[m]), "sysids": [setup.sysids[pairs_i[m]],
                                                                        setup.sysids[pairs_j[m]]], "t_s": t_s}
            if len(setup.obstacle_radius_m):
                d = (np.hypot(*(p1[:, None, :] - decider.obstacles.center_m[None]).transpose(2, 0, 1))
                     - decider.obstacles.radius_m[None, :] - r_c[:, None])
                i, j = np.unravel_index(int(np.argmin(d)), d.shape)
                if d[i, j] < closest_tower["clearance_m"]:
                    closest_tower = {"clearance_m": float(d[i, j]), "sysid": setup.sysids[i],
                                     "obstacle": setup.obstacle_names[j] if j < len(setup.obstacle_names)
                                     else f"obstacle {j}", "t_s": t_s}
    monitor.flush()
    wall_s = time.perf_counter() - wall0
    summary = _summary(setup, fm, monitor, closest, closest_tower, episodes, t_ctrl_s, wall_s, step_s, wind_speed,
                       wind_from, seed)
    series = {k: np.array(v) for k, v in rec.items()}
    return GcsFlight(summary=summary, t_s=series["t"], pos_m=series["pos"], course_rad=series["course"],
                     w=series["w"], gamma=series["gamma"], path_error_m=series["perr"],
                     turn_rate_cmd_rps=series["u"], avoiding=series["avoid"].astype(bool), bank_rad=series["bank"],
                     airspeed_mps=series["airspeed"])


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def _summary(setup, fm, monitor, closest, closest_tower, episodes, t_ctrl_s, wall_s, step_s, wind_speed, wind_from,
             seed) -> dict:
    """summary.json of a predicted flight: the GCS's keys (FleetMetrics), separation and clearance continuous."""
    fleet = fm.fleet_summary()
    fleet.update({
        "min_separation_m": _finite(np.min(monitor.min_separation_m)) if len(setup.aircraft) > 1 else None,
        "min_obstacle_clearance_m": _finite(np.min(monitor.min_obstacle_clearance_m, initial=math.inf)),
        "min_repulsive_margin_m": _finite(np.min(monitor.min_repulsive_margin_m, initial=math.inf)),
        "separation_violations": int(monitor.separation_violations),
        "obstacle_violations": int(monitor.obstacle_violations),
        "repulsive_disc_entries": int(monitor.repulsive_entries),
        "episodes": int(episodes),
    })
    aircraft = []
    for i, a in enumerate(setup.aircraft):
        entry = {"sysid": a.sysid, "type": a.type, "roll_limit_deg": a.roll_limit_deg}
        entry.update(fm.aircraft_summary(i))
        entry["min_separation_m"] = _finite(monitor.min_separation_m[i])
        entry["min_obstacle_clearance_m"] = _finite(monitor.min_obstacle_clearance_m[i])
        aircraft.append(entry)
    return {
        "mission": setup.name, "simulator": "kinematic-gcs", "sim_time_s": float(t_ctrl_s),
        "wall_time_s": float(wall_s), "dt_s": float(step_s), "control_rate_hz": float(setup.rate_hz),
        "command": setup.command, "settle_s": float(setup.settle_time_s), "seed": int(seed),
        "wind": {"speed_mps": float(wind_speed), "from_deg": float(wind_from)},
        "model": {"roll_tau_s": ROLL_TAU_S, "roll_slew_dps": ROLL_SLEW_DPS, "course_tau_s": COURSE_TAU_S,
                  "airspeed_tau_s": AIRSPEED_TAU_S, "airspeed_accel_mps2": AIRSPEED_ACCEL_MPS2},
        "closest_pair": {k: (_finite(v) if k in ("separation_m", "t_s") else v) for k, v in closest.items()},
        "closest_obstacle": {k: (_finite(v) if k in ("clearance_m", "t_s") else v) for k, v in closest_tower.items()},
        "aircraft": aircraft, "fleet": fleet,
    }


def write_outputs(flight: GcsFlight, plan, out_dir, plots: bool = True) -> dict:
    """summary.json, trajectories.npz and (optionally) plots/*.png into out_dir, as a kinematic run writes them."""
    import json
    from pathlib import Path

    from sim.kinematic.simulator import RunResult, json_safe, scenario_from_plan

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = flight.summary
    (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=2, allow_nan=False))
    np.savez_compressed(out / "trajectories.npz", t_s=flight.t_s, pos_m=flight.pos_m, course_rad=flight.course_rad,
                        w=flight.w, gamma=flight.gamma, path_error_m=flight.path_error_m,
                        turn_rate_cmd_rps=flight.turn_rate_cmd_rps, avoiding=flight.avoiding,
                        bank_rad=flight.bank_rad, airspeed_mps=flight.airspeed_mps,
                        sysid=np.asarray(plan.sysids))
    if plots:
        from sim.kinematic import plots as plotting

        scenario = scenario_from_plan(plan, dt_s=summary["dt_s"], duration_s=max(summary["sim_time_s"], 1e-3))
        plotting.plot_run(RunResult(scenario=scenario, t_s=flight.t_s, pos_m=flight.pos_m,
                                    course_rad=flight.course_rad, w=flight.w, gamma=flight.gamma,
                                    path_error_m=flight.path_error_m, turn_rate_cmd_rps=flight.turn_rate_cmd_rps,
                                    avoiding=flight.avoiding, monitor=None), out / "plots")
    return summary


def outcome_lines(summary: dict) -> list[str]:
    """The prediction in a few lines (validate --simulate and the CLI); the last one a WARNING when a separation
    or tower violation is predicted."""
    f = summary["fleet"]
    pair, tower = summary.get("closest_pair") or {}, summary.get("closest_obstacle") or {}
    fmt = lambda x: "-" if x is None else f"{x:.1f} m"  # noqa: E731
    fmt3 = lambda x: "-" if x is None else f"{x:.3f} rad"  # noqa: E731
    lines = [f"predicted ({summary['simulator']} model, {summary['sim_time_s']:.0f} s, wind "
             f"{summary['wind']['speed_mps']:g} m/s from {summary['wind']['from_deg']:g} deg, {summary['command']}):"]
    if pair.get("sysids"):
        lines.append(f"  closest pair: #{pair['sysids'][0]}-#{pair['sysids'][1]}, separation (distance less both "
                     f"safety radii) {fmt(pair['separation_m'])} at t = {pair['t_s']:.1f} s")
    else:
        lines.append("  closest pair: - (one aircraft)")
    if tower.get("obstacle") is not None:
        lines.append(f"  closest tower: {tower['obstacle']} and #{tower['sysid']}, clearance (less the tower's and "
                     f"the safety radius) {fmt(tower['clearance_m'])} at t = {tower['t_s']:.1f} s")
    lines.append(f"  curvature violations {f['curvature_violations']}, free path error p95 "
                 f"{fmt(f['path_error_free_p95_m'])}, free coordination error max "
                 f"{fmt3(f['coordination_error_free_max'])} (all samples: p95 {fmt(f['path_error_p95_m'])}, "
                 f"max {fmt3(f['coordination_error_max'])})")
    if f["separation_violations"] or f["obstacle_violations"]:
        lines.append(f"WARNING: predicted conflict: {f['separation_violations']} separation and "
                     f"{f['obstacle_violations']} tower violation(s); do not fly this mission as it is")
    return lines


def main_args(args) -> int:
    """`python -m sim.kinematic --model gcs` (simulator.main hands over its parsed arguments)."""
    import sys

    from dscvf_gcs.mission import MissionError, load_plan
    from sim.kinematic.simulator import apply_overrides

    try:
        plan = load_plan(args.mission)
        plan = dataclasses.replace(plan, options=apply_overrides(plan.options, gamma=args.gamma,
                                                                 reactive=args.reactive, law=args.law,
                                                                 avoidance=args.avoidance, bump=args.bump))
        wind = args.wind or (None, None)
        flight = fly_plan_series(plan, duration_s=args.duration, wind_speed_mps=wind[0], wind_from_deg=wind[1],
                                 dt_s=args.dt, seed=args.seed)
    except MissionError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = args.out or f"runs/{plan.mission.name}-kingcs-{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}"
    summary = write_outputs(flight, plan, out, plots=not args.no_plots)
    print(f"wrote {out}", file=sys.stderr)
    print("\n".join(outcome_lines(summary)))
    return 0


EXIT_CONFLICT = 4       # `dscvf-gcs validate --simulate`: a separation or tower violation is predicted


def simulate_main(mission_file, duration_s=None) -> int:
    """`dscvf-gcs validate FILE --simulate` after the checks passed: fly it in this model, print the prediction;
    0, 2 (the model cannot fly it: one line naming why) or EXIT_CONFLICT."""
    import sys

    from dscvf_gcs.mission import load_plan

    try:
        summary = fly_plan(load_plan(mission_file), duration_s=duration_s)
    except ValueError as exc:
        print(f"{mission_file}: --simulate: {exc}", file=sys.stderr)
        return 2
    lines = outcome_lines(summary)
    print("\n".join(lines))
    f = summary["fleet"]
    if f["separation_violations"] or f["obstacle_violations"]:
        return EXIT_CONFLICT
    print(f"{mission_file}: no conflict predicted")
    return 0
