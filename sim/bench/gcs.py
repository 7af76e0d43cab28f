"""GCS loop latency: telemetry receipt -> setpoint sent, measured from the run's own fleet.tlog
(BENCHMARKS.md "SITL-side benchmarks").

    python -m sim.bench.gcs [--sizes 4 16] [--duration 60] [--speedup 1] [--out runs/bench_gcs.json]

For each fleet size N this flies `dscvf-gcs` exactly as a user would (embedded SITL, a generated mission with N
Aerosondes evenly spaced on a circle, no obstacle) and reads the tlog it wrote, which holds every received packet and
every packet the GCS sent, each with its wall-clock timestamp. For every steering setpoint (GUIDED_CHANGE_HEADING
COMMAND_INT or SET_ATTITUDE_TARGET) to aircraft X, the latency is its send time minus the receipt time of the latest
GLOBAL_POSITION_INT from X: the age of the telemetry the command was computed from, i.e. waiting for the control
tick plus the field step plus the send. Prints median / p99 per N and writes JSON. Not a test: nothing is asserted.

How to read it: the positions stream at the control rate (10 Hz vehicle time), so the latency is the phase between
the telemetry and the control step (anywhere in one telemetry interval, also printed) plus the step up to the send.
A loop ticking at a fixed phase makes that phase a constant of the run, drawn by the start-up timing, so the median
differs from run to run of one fleet (docs/design/decisions/aligned-tick.md). At a high speed-up a
position can arrive while the step runs, so "the latest position" is then newer than the one the step used and the
figure is a lower bound.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
GCS_SYSID = 255
CMD_GUIDED_CHANGE_HEADING = 43002
LOITER_TEMPLATE = ROOT / "missions" / "loiter.yaml"


def fleet_mission(count: int, radius_m: float, path: Path) -> Path:
    """The loiter mission with `count` aircraft evenly spaced on a circle of radius_m and no obstacle."""
    mission = yaml.safe_load(LOITER_TEMPLATE.read_text())
    mission["name"] = f"bench-gcs-{count}"
    mission["path"] = {"type": "circle", "radius_m": radius_m, "center_m": [0, 0], "clockwise": True}
    mission["obstacles"] = []
    vehicles = []
    for i in range(count):
        w = 2.0 * math.pi * i / count                      # clockwise circle: f(w) = R (sin w, cos w)
        pos = [radius_m * math.sin(w), radius_m * math.cos(w)]
        course_deg = math.degrees(math.atan2(-math.sin(w), math.cos(w)))   # tangent f'(w) = R (cos w, -sin w)
        vehicles.append({"sysid": i + 1, "type": "aerosonde",
                         "start": {"pos_m": [round(pos[0], 2), round(pos[1], 2)], "course_deg": round(course_deg, 3)}})
    mission["vehicles"] = vehicles
    path.write_text(yaml.safe_dump(mission, sort_keys=False))
    return path


def setpoint_latencies_s(tlog: Path) -> np.ndarray:
    """Send time of each steering setpoint minus receipt time of the target's latest GLOBAL_POSITION_INT."""
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    last_position_s: dict[int, float] = {}
    out = []
    while (msg := log.recv_match()) is not None:
        kind, src = msg.get_type(), msg.get_srcSystem()
        if kind == "GLOBAL_POSITION_INT" and src != GCS_SYSID:
            last_position_s[src] = msg._timestamp
        elif src == GCS_SYSID and (kind == "SET_ATTITUDE_TARGET" or
                                   (kind == "COMMAND_INT" and msg.command == CMD_GUIDED_CHANGE_HEADING)):
            seen = last_position_s.get(msg.target_system)
            if seen is not None:
                out.append(msg._timestamp - seen)
    return np.asarray(out, dtype=float)


def position_intervals_s(tlog: Path) -> np.ndarray:
    """Wall time between consecutive GLOBAL_POSITION_INT receipts of each aircraft (all aircraft pooled)."""
    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    stamps: dict[int, list[float]] = {}
    while (msg := log.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        if msg.get_srcSystem() != GCS_SYSID:
            stamps.setdefault(msg.get_srcSystem(), []).append(msg._timestamp)
    gaps = [np.diff(v) for v in stamps.values() if len(v) > 1]
    return np.concatenate(gaps) if gaps else np.zeros(0)


def measure(count: int, duration_s: float, speedup: float, radius_m: float) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-gcs-") as tmp:
        mission = fleet_mission(count, radius_m, Path(tmp) / "mission.yaml")
        run_dir = Path(tmp) / "run"
        proc = subprocess.run(["dscvf-gcs", "--mission", str(mission), "--duration", f"{duration_s:g}",
                               "--speedup", f"{speedup:g}", "--out", str(run_dir), "--no-plots", "-q"],
                              cwd=ROOT, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"dscvf-gcs failed for N = {count}: {proc.stderr[-2000:]}")
        lat = setpoint_latencies_s(run_dir / "fleet.tlog")
        intervals = position_intervals_s(run_dir / "fleet.tlog")
        summary = json.loads((run_dir / "summary.json").read_text())
    if lat.size == 0:
        raise RuntimeError(f"no steering setpoint in the tlog for N = {count}")
    ms = lat * 1e3
    return {"aircraft": count, "setpoints": int(lat.size), "latency_ms_median": float(np.median(ms)),
            "latency_ms_p99": float(np.percentile(ms, 99)), "latency_ms_max": float(ms.max()),
            "telemetry_interval_ms_median": float(np.median(intervals) * 1e3) if intervals.size else None,
            "control_rate_hz": summary.get("control_rate_hz"), "speedup": speedup, "duration_s": duration_s}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[4, 16])
    p.add_argument("--duration", type=float, default=60.0, help="vehicle seconds under control per size")
    p.add_argument("--speedup", type=float, default=1.0, help="embedded SITL speed-up (1 = real time)")
    p.add_argument("--radius", type=float, default=600.0, help="circle radius in metres (keeps aircraft apart)")
    p.add_argument("--out", default="runs/bench_gcs.json")
    args = p.parse_args(argv)
    rows = [measure(n, args.duration, args.speedup, args.radius) for n in args.sizes]
    print(f"{'N':>4} {'setpoints':>10} {'median ms':>10} {'p99 ms':>8} {'max ms':>8} {'rate Hz':>8} "
          f"{'telemetry interval ms':>22}")
    for r in rows:
        rate = (r["control_rate_hz"] or {}).get("achieved")
        interval = r["telemetry_interval_ms_median"]
        print(f"{r['aircraft']:>4} {r['setpoints']:>10} {r['latency_ms_median']:>10.1f} {r['latency_ms_p99']:>8.1f} "
              f"{r['latency_ms_max']:>8.1f} {rate if rate is None else round(rate, 2)!s:>8} "
              f"{'—' if interval is None else f'{interval:.1f}':>22}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"benchmark": "GCS loop latency, telemetry receipt to setpoint sent",
                               "cpu_count": os.cpu_count(), "load_avg_1min": os.getloadavg()[0], "rows": rows},
                              indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
