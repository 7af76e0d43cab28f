"""How far below its commanded altitude the rig's aircraft sags under the commands the GCS sends (the measurement
behind the mission altitude floor, docs/design/decisions/altitude-floor.md).

    python -m sim.bench.altitude_sag [--type aerosonde] [--altitude 100] [--duration 240] [--seeds 1 2 3]

One JSBSim aircraft (sim/rig/vehicle.py, our ArduPlane-like autopilot) in GUIDED at --altitude above the ground, wind
3 m/s, for each turbulence level and seed, flies three programmes for --duration vehicle seconds: course reversals
of 170° every 8 s at the full roll limit ("turns"), airspeed steps between the ends of the GCS's speed-law range
(cruise ± 5 m/s, decisions/speed-law-spacing.md) every 30 s ("speed"), and both at once ("both"). Prints the lowest
and highest altitude relative to the command. A benchmark, not a test.
"""
from __future__ import annotations

import argparse
import math
import sys

import yaml

from sim.rig.fleet import AIRCRAFT_ROOT
from sim.rig.vehicle import SimVehicle

SPEED_LAW_SPAN_MPS = 5.0      # the GCS's speed law moves the airspeed at most this far from cruise


def fly(profile: dict, programme: str, turbulence: str, seed: int, altitude_m: float, duration_s: float):
    wind = {"speed_mps": 3.0, "from_deg": 270.0, "turbulence": turbulence, "seed": seed}
    v = SimVehicle(profile, 1, -35.3632621, 149.1652374, 584.0, 0.0, 0.0, altitude_m, 0.0, wind=wind)
    ap = v.autopilot
    ap.set_mode("GUIDED")
    ap.guided_altitude(altitude_m)
    v.step(20.0)                                  # settle
    cruise = float(profile["cruise_airspeed_mps"])
    slow = max(cruise - SPEED_LAW_SPAN_MPS, float(profile["min_airspeed_mps"]) + 0.5)
    fast = min(cruise + SPEED_LAW_SPAN_MPS, float(profile["max_airspeed_mps"]) - 0.5)
    low = high = 0.0
    for k in range(int(duration_s * 10)):
        if programme != "speed" and k % 80 == 0:
            turn = 170.0 if (k // 80) % 2 else -170.0
            ap.guided_course((math.degrees(ap.course_rad) + turn) % 360.0, 50.0)   # 50 m/s²: the roll limit binds
        if programme != "turns" and k % 300 == 0:
            ap.guided_speed(slow if (k // 300) % 2 else fast)
        v.step(0.1)
        low, high = min(low, v.alt_rel_m - altitude_m), max(high, v.alt_rel_m - altitude_m)
    return low, high, v.crashed


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.altitude_sag", description=__doc__.splitlines()[0])
    p.add_argument("--type", default="aerosonde")
    p.add_argument("--altitude", type=float, default=100.0)
    p.add_argument("--duration", type=float, default=240.0)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    args = p.parse_args(argv)
    profile = yaml.safe_load((AIRCRAFT_ROOT / f"{args.type}.yaml").read_text())
    print(f"{args.type} at {args.altitude:g} m, wind 3 m/s, {args.duration:g} s per flight: altitude - command, m")
    print(f"  {'programme':9s} {'turbulence':10s} {'seed':>4s} {'lowest':>7s} {'highest':>7s}")
    for programme in ("turns", "speed", "both"):
        for turbulence in ("none", "light", "moderate"):
            for seed in (args.seeds[:1] if turbulence == "none" else args.seeds):
                low, high, crashed = fly(profile, programme, turbulence, seed, args.altitude, args.duration)
                print(f"  {programme:9s} {turbulence:10s} {seed:4d} {low:7.2f} {high:7.2f}"
                      f"{'  CRASHED' if crashed else ''}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
