"""The JSBSim rig leg of a campaign: chosen accepted aircraft missions flown one at a time by the real ground station
with its embedded SITL (`python3 -m dscvf_gcs.cli --mission F --speedup 5 -q --out D`), figures read from
D/summary.json."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path as FsPath

import numpy as np

SPEEDUP = 5.0
TIMEOUT_MARGIN = 3.0      # wall-clock allowance: the flight at SPEEDUP, this many times over, plus start-up
START_S = 120.0


def choose(rows: list[dict], count: int, seed: int) -> list[dict]:
    """`count` accepted, flown, aircraft-only missions, chosen by the seed."""
    pool = [r for r in rows if r.get("flight") and "robot" not in r.get("airframes", ["robot"])]
    if not pool or count <= 0:
        return []
    pick = np.random.default_rng([int(seed), 1]).choice(len(pool), size=min(count, len(pool)), replace=False)
    return [pool[int(k)] for k in sorted(pick)]


def fly_sitl(mission_file, out_dir, duration_s: float) -> dict:
    """One rig flight; the fleet figures of its summary.json, or {'error': ...}."""
    out_dir = FsPath(out_dir)
    cmd = [sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(mission_file), "--speedup", f"{SPEEDUP:g}",
           "--duration", f"{duration_s:g}", "-q", "--no-plots", "--out", str(out_dir)]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True,
                              timeout=START_S + TIMEOUT_MARGIN * duration_s / SPEEDUP)
    except subprocess.TimeoutExpired:
        return {"error": "timed out"}
    summary_file = out_dir / "summary.json"
    if not summary_file.exists():
        tail = (proc.stderr or proc.stdout or "").strip().splitlines()[-1:] or ["no output"]
        return {"error": f"exit {proc.returncode}: {tail[0]}"}
    fleet = json.loads(summary_file.read_text()).get("fleet", {})
    keys = ("separation_violations", "obstacle_violations", "curvature_violations", "min_separation_m",
            "min_obstacle_clearance_m", "path_error_p95_m", "path_error_free_p95_m", "coordination_error_max",
            "failsafe_events")
    return {"model": "jsbsim-sitl", "exit": proc.returncode, **{k: fleet.get(k) for k in keys}}
