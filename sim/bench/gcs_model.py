"""Calibration of the kinematic GCS model (sim/kinematic/gcs.py) against the JSBSim rig.

    python -m sim.bench.gcs_model steps [--out runs/bench_gcs_model_steps.json]
    python -m sim.bench.gcs_model compare MISSION RUN_DIR [MISSION RUN_DIR ...] [--out runs/bench_gcs_model.json]

`steps`: one rig aircraft (sim.rig.vehicle.SimVehicle: JSBSim and the rig's autopilot, no MAVLink) in GUIDED,
wings level at cruise, gets bank steps (SET_ATTITUDE_TARGET's guided_roll) and airspeed steps; the model's lags
(sim/kinematic/aircraft.py: ROLL_TAU_S after the rig's 90°/s slew; AIRSPEED_TAU_S with AIRSPEED_ACCEL_MPS2) are
the least-squares fits of those responses, and the table shows the 63 % times of the rig and of the model.
`compare`: each mission flown by fly_plan for the duration of the rig's run (RUN_DIR/summary.json of
`dscvf-gcs --mission MISSION --speedup 5 --duration 300 -q --out RUN_DIR`), predicted against flown.
Prints tables and writes JSON. A benchmark, not a test (tests/test_kinematic_gcs.py tests the model).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

BANK_STEPS_DEG = (30.0, -30.0, 0.0, 15.0)
AIRSPEED_STEPS_MPS = (26.0, 22.0, 18.0, 24.0)
INNER_DT_S = 1.0 / 120.0


def _rig_vehicle():
    from sim.rig.vehicle import SimVehicle, load_profile

    v = SimVehicle(load_profile("aerosonde"), 1, -35.3632621, 149.1652374, 584.0, 0.0, 0.0, 100.0, 90.0)
    v.autopilot.set_mode("GUIDED")
    for _ in range(int(8.0 / INNER_DT_S)):         # wings level, settled
        v.autopilot.guided_roll(0.0)
        v.step(INNER_DT_S)
    return v


def _t63(t, x, x0, target) -> float:
    reached = (np.asarray(x) - x0) / (target - x0) >= 1.0 - math.exp(-1.0)
    return float(t[np.argmax(reached)]) if reached.any() else math.nan


def bank_model(phi0_deg, target_deg, n, tau_s, slew_dps, dt_s=INNER_DT_S) -> np.ndarray:
    """The model's bank response: the demand slewed at slew_dps, the bank first order behind it."""
    phi, demand, out = phi0_deg, phi0_deg, []
    for _ in range(n):
        demand += float(np.clip(target_deg - demand, -slew_dps * dt_s, slew_dps * dt_s))
        phi += (demand - phi) * (1.0 - math.exp(-dt_s / tau_s))
        out.append(phi)
    return np.array(out)


def airspeed_model(v0, target, n, tau_s, accel_mps2, dt_s) -> np.ndarray:
    v, out = v0, []
    for _ in range(n):
        v += float(np.clip((target - v) / tau_s, -accel_mps2, accel_mps2)) * dt_s
        out.append(v)
    return np.array(out)


def steps() -> dict:
    from sim.kinematic.aircraft import ROLL_SLEW_DPS

    v = _rig_vehicle()
    ap = v.autopilot
    bank = []
    for target in BANK_STEPS_DEG:
        phi0, t, phi = math.degrees(v.roll_rad), [], []
        for k in range(int(3.0 / INNER_DT_S)):
            ap.guided_roll(math.radians(target))
            v.step(INNER_DT_S)
            t.append((k + 1) * INNER_DT_S)
            phi.append(math.degrees(v.roll_rad))
        bank.append((phi0, target, np.array(t), np.array(phi)))
    taus = np.arange(0.05, 0.6, 0.005)
    cost = [sum(np.sum((bank_model(p0, tg, len(t), tau, ROLL_SLEW_DPS) - p) ** 2) for p0, tg, t, p in bank)
            for tau in taus]
    roll_tau = float(taus[int(np.argmin(cost))])
    dt = 1.0 / 40.0
    speed = []
    for target in AIRSPEED_STEPS_MPS:
        ap.guided_speed(target)
        v0, t, s = v.airspeed_mps, [], []
        for k in range(int(15.0 / dt)):
            ap.guided_roll(0.0)
            v.step(dt)
            t.append((k + 1) * dt)
            s.append(v.airspeed_mps)
        speed.append((v0, target, np.array(t), np.array(s)))
    best = min(((sum(np.sum((airspeed_model(v0, tg, len(t), tau, a, dt) - s) ** 2) for v0, tg, t, s in speed), tau, a)
                for tau in np.arange(0.3, 4.0, 0.05) for a in np.arange(0.5, 4.0, 0.1)))
    _, speed_tau, accel = best
    rows = []
    for p0, tg, t, p in bank:
        m = bank_model(p0, tg, len(t), roll_tau, ROLL_SLEW_DPS)
        rows.append({"kind": "bank_deg", "from": p0, "to": tg, "t63_rig_s": _t63(t, p, p0, tg),
                     "t63_model_s": _t63(t, m, p0, tg), "rms_error": float(np.sqrt(np.mean((m - p) ** 2)))})
    for v0, tg, t, s in speed:
        m = airspeed_model(v0, tg, len(t), speed_tau, accel, dt)
        rows.append({"kind": "airspeed_mps", "from": v0, "to": tg, "t63_rig_s": _t63(t, s, v0, tg),
                     "t63_model_s": _t63(t, m, v0, tg), "rms_error": float(np.sqrt(np.mean((m - s) ** 2)))})
    rows.append(_course_step())
    return {"roll_tau_s": roll_tau, "roll_slew_dps": ROLL_SLEW_DPS, "airspeed_tau_s": float(speed_tau),
            "airspeed_accel_mps2": float(accel), "steps": rows}


def _course_step(step_deg: float = 60.0, seconds: float = 20.0) -> dict:
    """A GUIDED_CHANGE_HEADING step on the rig and in the model (its constants as shipped), calm air."""
    from dscvf_gcs.field.physics import G_MPS2
    from sim.kinematic.aircraft import STEP_S, FixedWingFleet

    v = _rig_vehicle()
    accel = G_MPS2 * math.tan(math.radians(40.0))
    v.autopilot.guided_course(v.course_deg % 360.0, accel)     # hold the course until the roll setpoints expire
    v.step(v.autopilot.params["GUIDED_TIMEOUT"] + 2.0)
    c0 = v.course_deg
    v.autopilot.guided_course((c0 + step_deg) % 360.0, accel)
    t, rig = [], []
    for k in range(int(seconds / STEP_S)):
        v.step(STEP_S)
        t.append((k + 1) * STEP_S)
        rig.append((v.course_deg - c0 + 180.0) % 360.0 - 180.0)
    fleet = FixedWingFleet(pos_m=np.zeros((1, 2)), heading_rad=[0.0], bank_rad=[0.0], airspeed_mps=[v.airspeed_mps],
                           roll_limit_rad=math.radians(40.0), airspeed_min_mps=17.0, airspeed_max_mps=30.0,
                           wind_enu_mps=(0.0, 0.0))
    model = []
    for _ in t:        # compass +60° is a right turn: ENU −60°
        fleet.step(STEP_S, fleet.bank_demand_for_course([-math.radians(step_deg)], [math.atan(accel / G_MPS2)]),
                   fleet.airspeed_mps)
        model.append(-math.degrees(fleet.course_rad()[0]))
    t, rig, model = np.array(t), np.array(rig), np.array(model)
    return {"kind": "course_deg", "from": 0.0, "to": step_deg, "t63_rig_s": _t63(t, rig, 0.0, step_deg),
            "t63_model_s": _t63(t, model, 0.0, step_deg), "rms_error": float(np.sqrt(np.mean((model - rig) ** 2)))}


def compare(pairs) -> list[dict]:
    from dscvf_gcs.mission import load_plan
    from sim.kinematic.gcs import fly_plan

    out = []
    for mission, run_dir in pairs:
        flown = json.loads((Path(run_dir) / "summary.json").read_text())
        predicted = fly_plan(load_plan(mission), duration_s=round(float(flown["sim_time_s"])))
        row = {"mission": mission, "duration_s": predicted["sim_time_s"],
               "rig_control_rate_hz": flown["control_rate_hz"].get("achieved")}
        for key in ("path_error_free_p95_m", "path_error_p95_m", "coordination_error_free_max",
                    "coordination_error_max", "min_separation_m", "min_obstacle_clearance_m",
                    "separation_violations", "obstacle_violations", "curvature_violations"):
            row[key] = {"predicted": predicted["fleet"][key], "flown": flown["fleet"][key]}
        out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.gcs_model", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("steps", help="the rig's bank and airspeed step responses, fitted")
    s.add_argument("--out", default="runs/bench_gcs_model_steps.json")
    c = sub.add_parser("compare", help="fly_plan against the rig's run folders")
    c.add_argument("pairs", nargs="+", metavar="MISSION RUN_DIR")
    c.add_argument("--out", default="runs/bench_gcs_model.json")
    args = p.parse_args(argv)
    if args.what == "steps":
        result = steps()
        print(f"fit: roll tau {result['roll_tau_s']:.3f} s after a {result['roll_slew_dps']:g} deg/s slew; airspeed "
              f"tau {result['airspeed_tau_s']:.2f} s, |dV/dt| <= {result['airspeed_accel_mps2']:.1f} m/s^2")
        print(f"{'step':<14} {'from':>7} {'to':>6} {'t63 rig':>8} {'t63 model':>10} {'rms':>6}")
        for r in result["steps"]:
            print(f"{r['kind']:<14} {r['from']:7.2f} {r['to']:6.1f} {r['t63_rig_s']:8.3f} {r['t63_model_s']:10.3f} "
                  f"{r['rms_error']:6.2f}")
    else:
        if len(args.pairs) % 2:
            p.error("compare takes pairs: MISSION RUN_DIR [MISSION RUN_DIR ...]. Fix: give a run folder per mission")
        result = compare(list(zip(args.pairs[::2], args.pairs[1::2])))
        print(f"{'mission':<26} {'figure':<28} {'predicted':>10} {'flown':>10}")
        for row in result:
            for key, v in row.items():
                if isinstance(v, dict):
                    fmt = lambda x: "-" if x is None else f"{x:10.3f}"  # noqa: E731
                    print(f"{row['mission']:<26} {key:<28} {fmt(v['predicted'])} {fmt(v['flown'])}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
