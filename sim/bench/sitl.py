"""SITL speed: real-time factor of the JSBSim fleet with telemetry streaming to a pymavlink client.

    python -m sim.bench.sitl [--sizes 1 4 16] [--window 10] [--workers K] [--out runs/bench_sitl.json]

For each fleet size N the rig (`python -m sim.rig.fleet --count N --speedup max --single-port P`, default workers)
runs as fast as it can while this process drains every packet with pymavlink on the GCS port. The real-time
factor is vehicle time advanced / wall time over the measurement window, from the vehicles' own time_boot_ms
(the slowest aircraft counts). Prints a table and writes JSON. Targets on a 2-core machine: >= 50x for one
aircraft, >= 10x for 16 (the machine may be shared: numbers drop with other load).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from dscvf_gcs.protocol import parse_ready_line  # noqa: E402
from sim.rig.fleet import default_workers  # noqa: E402
from pymavlink import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TARGETS = {1: 50.0, 16: 10.0}


def measure(count: int, window_s: float, workers: int | None = None, warmup_s: float = 2.0) -> dict:
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = gcs.port.getsockname()[1]
    workers = workers or default_workers(count)
    rig = subprocess.Popen([sys.executable, "-m", "sim.rig.fleet", "--count", str(count), "--speedup", "max",
                            "--single-port", str(port), "--workers", str(workers)], cwd=ROOT,
                           stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        ready = parse_ready_line(rig.stdout.readline())
        if ready is None:
            raise RuntimeError(f"the rig did not start for N = {count}")
        first: dict[int, tuple[float, int]] = {}
        last: dict[int, tuple[float, int]] = {}
        packets = 0
        start = time.monotonic()
        measure_from, end = start + warmup_s, start + warmup_s + window_s
        while (now := time.monotonic()) < end:
            msg = gcs.recv_match(blocking=True, timeout=0.1)
            if msg is None:
                continue
            t_ms = getattr(msg, "time_boot_ms", None)
            if now < measure_from or t_ms is None:
                continue
            packets += 1
            sysid = msg.get_srcSystem()
            first.setdefault(sysid, (now, t_ms))
            last[sysid] = (now, t_ms)
        factors = []
        for sysid in ready["sysids"]:
            if sysid not in first or last[sysid][0] <= first[sysid][0]:
                factors.append(0.0)
                continue
            wall = last[sysid][0] - first[sysid][0]
            factors.append((last[sysid][1] - first[sysid][1]) / 1000.0 / wall)
        return {"aircraft": count, "workers": min(workers, count), "rtf_min": min(factors),
                "rtf_mean": sum(factors) / len(factors), "aircraft_sim_s_per_wall_s": sum(factors),
                "timed_packets_per_s": packets / window_s, "window_s": window_s}
    finally:
        stop_rig(rig)
        gcs.close()


def stop_rig(rig: subprocess.Popen) -> None:
    """SIGINT to the rig's process group (it was started with start_new_session), SIGKILL after 20 s."""
    os.killpg(rig.pid, signal.SIGINT)
    try:
        rig.wait(20)
    except subprocess.TimeoutExpired:
        os.killpg(rig.pid, signal.SIGKILL)
        rig.wait()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.sitl", description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 4, 16], help="fleet sizes N")
    p.add_argument("--window", type=float, default=10.0, help="measurement window per size, wall seconds")
    p.add_argument("--workers", type=int, help="worker processes (default: the launcher's default)")
    p.add_argument("--out", default="runs/bench_sitl.json", help="JSON result file (directories are created)")
    args = p.parse_args(argv)
    rows = [measure(n, args.window, args.workers) for n in args.sizes]
    print(f"{'N':>4} {'workers':>7} {'RTF min':>9} {'RTF mean':>9} {'aircraft-s/s':>13} {'pkts/s':>8} target")
    for r in rows:
        target = TARGETS.get(r["aircraft"])
        verdict = "" if target is None else f">= {target:g}x {'ok' if r['rtf_min'] >= target else 'MISSED'}"
        print(f"{r['aircraft']:>4} {r['workers']:>7} {r['rtf_min']:>9.1f} {r['rtf_mean']:>9.1f} "
              f"{r['aircraft_sim_s_per_wall_s']:>13.1f} {r['timed_packets_per_s']:>8.0f} {verdict}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump({"benchmark": "SITL real-time factor, telemetry streamed to a pymavlink client",
                   "speedup": "max", "cpu_count": os.cpu_count(), "load_avg_1min": os.getloadavg()[0],
                   "rows": rows}, fh, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
