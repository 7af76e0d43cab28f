"""Scale of the ground station: decision-step cost from 4 to 254 aircraft, the state bus's cost, latency, bandwidth
and failover between shards (station/shard.py, link/bus.py), and optionally a rig flight in shards.

1. step: the station's decision (station/decide.py `Decider.decide`, the whole fleet picture: what one process and
   every shard step) on N aircraft spaced on one circle with a ring graph (sim.bench.gcs's fleet mission), flown
   kinematically at the control rate; ms per step, its CPU share at the control rate, µs per aircraft. Per shard
   count S the exchange adds, per step, N/S states packed and put and N − N/S received and checked (measured below).
2. exchange: a second process (tests' peer style: a StateBus of its own) publishes N states at the control rate
   over Zenoh on loopback; this process receives them: publication → arrival latency p50/p99/max (one host: one
   clock), the payload bandwidth per aircraft, and the CPU (process time) per message on each side.
3. failover: a peer shard process is SIGKILLed; the time from the kill to this process's `shard_lost` (its token
   vanished: the others then mark its aircraft silent), over K trials.
4. --flight N S: `dscvf-gcs --shards S` on an N-aircraft fleet mission at --speedup (default 1), and the same in
   one process: late steps, coordination and path errors, separations, each GCS process's CPU.

    python -m sim.bench.scale [--sizes 4 16 64 128 254] [--exchange 4 64 254] [--failover 5]
                              [--flight 64 2 --duration 120] [--out runs/bench_scale.json]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
RATE_HZ = 10.0
SPACING_M = 220.0               # along the fleet mission's circle (254 aircraft: 8.9 km radius, within 20 km)


def _setup(count: int, tmp: Path):
    from dscvf_gcs.mission import load_plan
    from dscvf_gcs.station.setup import setup_from_plan
    from sim.bench.gcs import fleet_mission

    # SPACING_M apart along the circle: the start check wants a pair of full turns to keep them apart
    path = fleet_mission(count, max(SPACING_M * count / (2 * math.pi), 400.0), tmp / f"fleet-{count}.yaml")
    return setup_from_plan(load_plan(path)), path


def measure_step(count: int, steps: int, tmp: Path) -> dict:
    """Decider.decide on the whole fleet picture, flown kinematically (course turns at the commanded rate)."""
    from dscvf_gcs import field as fld
    from dscvf_gcs.station.decide import Decider, FleetPicture
    from sim.kinematic import arc_step

    setup, _ = _setup(count, tmp)
    dec = Decider.from_setup(setup)
    n = dec.n
    pos = np.array([setup.paths[a.path_index].f(np.array(a.w_star)) for a in setup.aircraft], dtype=float)
    tangent = np.array([setup.paths[a.path_index].df(np.array(a.w_star)) for a in setup.aircraft], dtype=float)
    course = np.arctan2(tangent[:, 1], tangent[:, 0])
    v = np.array([a.airspeed_mps for a in setup.aircraft], dtype=float)
    memory = fld.FieldMemory.initial(dec.w_star.copy())
    joined = np.zeros(n, dtype=bool)
    dt = 1.0 / setup.rate_hz
    times, cpu = [], []
    for k in range(steps + 20):
        pic = FleetPicture(pos_m=pos, course_rad=course, ground_speed_mps=v, airspeed_mps=v,
                           turn_rate_rps=np.zeros(n), known=np.ones(n, bool), stale=np.zeros(n, bool),
                           controlled=np.ones(n, bool), age_s=np.full(n, 0.05),
                           wind_speed_mps=np.full(n, setup.wind_speed_mps),
                           roll_limit_deg=np.array([a.roll_limit_deg for a in setup.aircraft]), dt_s=dt)
        t0, c0 = time.perf_counter(), time.process_time()
        out = dec.decide(pic, memory, joined)
        t1, c1 = time.perf_counter(), time.process_time()
        if k >= 20:
            times.append(t1 - t0)
            cpu.append(c1 - c0)
        memory, joined = out.memory, out.joined
        pos, course = arc_step(pos, course, v, np.asarray(out.commands.turn_rate_cmd_rps, dtype=float), dt)
    ms = 1e3 * np.median(times)
    return {"n": count, "steps": steps, "rate_hz": float(setup.rate_hz), "median_ms_per_step": float(ms),
            "p99_ms_per_step": float(1e3 * np.percentile(times, 99)),
            "cpu_share_at_rate": float(np.median(cpu) * setup.rate_hz),
            "us_per_aircraft": float(1e3 * ms / count)}


def measure_codec(messages: int = 20000) -> dict:
    """µs to pack one state and to check one (link/bus.py encode / decode)."""
    from dscvf_gcs.link.bus import AircraftState, decode, encode

    s = AircraftState(sysid=7, shard=1, seq=1, vehicle_time_s=10.0, stale_age_s=0.05, east_m=100.0, north_m=-50.0,
                      course_rad=1.0, ground_speed_mps=20.0, airspeed_mps=19.0, turn_rate_rps=0.1, engaged=True, w=2.0,
                      w_star=0.0, mode="GUIDED")
    t0 = time.perf_counter()
    for _ in range(messages):
        data = encode(s)
    t1 = time.perf_counter()
    for _ in range(messages):
        decode(data)
    t2 = time.perf_counter()
    return {"encode_us": 1e6 * (t1 - t0) / messages, "decode_us": 1e6 * (t2 - t1) / messages, "bytes": len(data)}


PEER = r"""
import math, sys, time, os
from dscvf_gcs.link.bus import AircraftState, StateBus
listen, count, rate, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
bus = StateBus("bench scale", 2, listen=[listen]).open()
print("ready", flush=True)
sys.stdin.readline()
c0, t_end, k = time.process_time(), time.monotonic() + seconds, 0
nxt = time.monotonic()
while time.monotonic() < t_end:
    for s in range(1, count + 1):
        bus.publish(AircraftState(sysid=s, shard=2, seq=0, vehicle_time_s=k / rate, stale_age_s=0.02,
                                  east_m=float(s), north_m=0.0, course_rad=0.0, ground_speed_mps=20.0,
                                  airspeed_mps=20.0, turn_rate_rps=0.0, engaged=True, w=0.1 * k, w_star=0.0,
                                  mode="GUIDED"))
    k += 1
    nxt += 1.0 / rate
    time.sleep(max(0.0, nxt - time.monotonic()))
print("cpu", time.process_time() - c0, bus.counters.published, flush=True)
time.sleep(0.5)
bus.close()
"""


def _free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _peer(args: list[str], code: str = PEER) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-c", code, *args], cwd=ROOT, env=env, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    line = proc.stdout.readline().strip()
    if line != "ready":
        raise RuntimeError(f"bus peer did not start: {proc.stderr.read()[-500:]}")
    return proc


def measure_exchange(count: int, seconds: float) -> dict:
    """A peer process publishes `count` states at RATE_HZ for `seconds`; latency and cost of receiving them here."""
    from dscvf_gcs.link.bus import StateBus

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    proc = _peer([endpoint, str(count), str(RATE_HZ), str(seconds)])
    latencies: list[float] = []
    try:
        with StateBus("bench scale", 1, connect=[endpoint]) as bus:
            orig = bus._on_sample

            def timed(sysid, sample):
                orig(sysid, sample)
                got = bus._latest.get(sysid)
                if got is not None:
                    latencies.append(got.received_wall_s - got.state.sent_wall_s)

            bus._on_sample = timed
            bus.subscribe(range(1, count + 1))
            deadline = time.monotonic() + 20.0
            while len(bus.alive_shards) == 0 and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.5)
            c0 = time.process_time()
            proc.stdin.write("go\n")
            proc.stdin.flush()
            out = proc.stdout.readline().split()
            cpu_rx = time.process_time() - c0
            received, bytes_in = bus.counters.received, bus.counters.bytes_in
    finally:
        proc.wait(timeout=30)
    lat = np.array(latencies[len(latencies) // 10:])        # the first tenth: connection warm-up
    cpu_tx, sent = float(out[1]), int(out[2])
    return {"n": count, "rate_hz": RATE_HZ, "seconds": seconds, "sent": sent, "received": received,
            "latency_ms": {"p50": float(1e3 * np.percentile(lat, 50)), "p99": float(1e3 * np.percentile(lat, 99)),
                           "max": float(1e3 * lat.max())},
            "payload_bytes_per_s_per_aircraft": bytes_in / seconds / count,
            "tx_cpu_us_per_message": 1e6 * cpu_tx / max(sent, 1),
            "rx_cpu_us_per_message": 1e6 * cpu_rx / max(received, 1),
            "tx_cpu_share": cpu_tx / seconds, "rx_cpu_share": cpu_rx / seconds}


TOKEN_PEER = r"""
import sys, time
from dscvf_gcs.link.bus import StateBus
bus = StateBus("bench scale", 2, listen=[sys.argv[1]]).open()
print("ready", flush=True)
time.sleep(3600)
"""


def measure_failover(trials: int) -> dict:
    """Kill → this process's shard_lost, per trial (ms)."""
    from dscvf_gcs.link.bus import StateBus

    out = []
    for _ in range(trials):
        endpoint = f"tcp/127.0.0.1:{_free_port()}"
        proc = _peer([endpoint], TOKEN_PEER)
        lost = {}
        try:
            with StateBus("bench scale", 1, connect=[endpoint],
                          on_shard=lambda k, alive, lost=lost: None if alive else lost.setdefault(
                              k, time.monotonic())) as bus:
                deadline = time.monotonic() + 20.0
                while 2 not in bus.alive_shards and time.monotonic() < deadline:
                    time.sleep(0.02)
                time.sleep(0.3)
                t_kill = time.monotonic()
                os.killpg(proc.pid, signal.SIGKILL)
                deadline = time.monotonic() + 30.0
                while 2 not in lost and time.monotonic() < deadline:
                    time.sleep(0.001)
                if 2 in lost:
                    out.append(1e3 * (lost[2] - t_kill))
        finally:
            proc.wait(timeout=10)
    arr = np.array(out)
    return {"trials": trials, "detected": len(out), "ms": out,
            "median_ms": float(np.median(arr)) if len(arr) else None, "max_ms": float(arr.max()) if len(arr) else None}


def _cpu_of(pid: int) -> float:
    """utime + stime of a process (s), 0 when gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def flight(count: int, shards: int, duration_s: float, speedup: float, tmp: Path) -> dict:
    """One rig flight with --shards (shards > 1) or one process; its merged summary's figures and CPU."""
    _, mission = _setup(count, tmp)
    out = tmp / f"flight-{count}-{shards}"
    cmd = [sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(mission), "--duration", f"{duration_s:g}",
           "--speedup", f"{speedup:g}", "--out", str(out), "-q", "--no-plots"]
    if shards > 1:
        cmd += ["--shards", str(shards)]
    env = dict(os.environ, MPLBACKEND="Agg", JSBSIM_DEBUG="0", PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    gcs_pids: set[int] = set()
    cpu_s: dict[int, float] = {}
    while proc.poll() is None:                  # the GCS processes' own CPU (not the rig's)
        pids = [proc.pid] if shards == 1 else _shard_pids(out)
        for pid in pids:
            gcs_pids.add(pid)
            cpu_s[pid] = max(cpu_s.get(pid, 0.0), _cpu_of(pid))
        time.sleep(0.5)
    summary = json.loads((out / "summary.json").read_text())
    rate = summary["control_rate_hz"]
    fleet = summary["fleet"]
    return {"n": count, "shards": shards, "speedup": speedup, "duration_s": duration_s,
            "late_steps": rate.get("late_steps"), "missed_steps": rate.get("missed_steps"),
            "steps": rate.get("steps"), "starved": rate.get("starved"),
            "coordination_error_max": fleet.get("coordination_error_max"),
            "coordination_error_free_max": fleet.get("coordination_error_free_max"),
            "path_error_p95_m": fleet.get("path_error_p95_m"), "min_separation_m": fleet.get("min_separation_m"),
            "separation_violations": fleet.get("separation_violations"),
            "gcs_cpu_s": {str(k): v for k, v in cpu_s.items()}, "wall_s": summary.get("wall_time_s"),
            "exchange": [s.get("exchange_latency_wall_s") for s in summary.get("shard", []) if s]
            if shards > 1 else None, "exit": proc.returncode}


def _shard_pids(out: Path) -> list[int]:
    try:
        return list(json.loads((out / "shards.json").read_text())["pids"])
    except (OSError, ValueError, KeyError):
        return []


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.scale", description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="*", default=[4, 16, 64, 128, 254])
    p.add_argument("--steps", type=int, default=100, help="timed decision steps per size")
    p.add_argument("--shards", type=int, nargs="+", default=[1, 2, 4], help="shard counts of the step table")
    p.add_argument("--exchange", type=int, nargs="*", default=[4, 64, 254], help="aircraft published by the peer")
    p.add_argument("--seconds", type=float, default=10.0, help="exchange measurement length (wall s)")
    p.add_argument("--failover", type=int, default=5, help="failover trials (0: none)")
    p.add_argument("--flight", type=int, nargs=2, default=None, metavar=("N", "S"),
                   help="fly N aircraft on the rig in S shards and in one process")
    p.add_argument("--duration", type=float, default=120.0, help="--flight vehicle seconds")
    p.add_argument("--speedup", type=float, default=1.0, help="--flight speed-up")
    p.add_argument("--out", default="runs/bench_scale.json")
    args = p.parse_args(argv)
    result: dict = {"benchmark": "scale", "rate_hz": RATE_HZ}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        codec = result["codec"] = measure_codec()
        print(f"state message: {codec['bytes']} B, encode {codec['encode_us']:.1f} µs, "
              f"decode {codec['decode_us']:.1f} µs")
        exchange = []
        if args.exchange:
            print(f"\n{'N':>5} {'latency p50 ms':>15} {'p99 ms':>8} {'max ms':>8} {'B/s/aircraft':>13} "
                  f"{'tx µs/msg':>10} {'rx µs/msg':>10} {'recv/sent':>10}")
        for n in args.exchange:
            r = measure_exchange(n, args.seconds)
            exchange.append(r)
            lat = r["latency_ms"]
            print(f"{n:>5} {lat['p50']:>15.2f} {lat['p99']:>8.2f} {lat['max']:>8.2f} "
                  f"{r['payload_bytes_per_s_per_aircraft']:>13.0f} {r['tx_cpu_us_per_message']:>10.1f} "
                  f"{r['rx_cpu_us_per_message']:>10.1f} {r['received']:>5}/{r['sent']:<5}")
        result["exchange"] = exchange
        tx_us = np.median([r["tx_cpu_us_per_message"] for r in exchange]) if exchange else codec["encode_us"]
        rx_us = np.median([r["rx_cpu_us_per_message"] for r in exchange]) if exchange else codec["decode_us"]
        steps = []
        if args.sizes:
            print(f"\n{'N':>5} {'S':>3} {'decide ms':>10} {'p99 ms':>8} {'µs/aircraft':>12} {'exchange ms':>12} "
                  f"{'shard CPU at rate':>18}")
        for n in args.sizes:
            r = measure_step(n, args.steps, tmp)
            for s in args.shards:
                if s > n:
                    continue
                own = math.ceil(n / s)
                exch_ms = 0.0 if s == 1 else 1e-3 * (own * tx_us + (n - own) * rx_us)
                row = dict(r, shards=s, own=own, exchange_ms_per_step=exch_ms,
                           shard_cpu_share=r["cpu_share_at_rate"] + exch_ms * 1e-3 * r["rate_hz"])
                steps.append(row)
                print(f"{n:>5} {s:>3} {r['median_ms_per_step']:>10.2f} {r['p99_ms_per_step']:>8.2f} "
                      f"{r['us_per_aircraft']:>12.1f} {exch_ms:>12.2f} {row['shard_cpu_share']:>18.3f}")
        result["step"] = steps
        if args.failover:
            f = result["failover"] = measure_failover(args.failover)
            print(f"\nfailover (SIGKILL -> shard_lost): median {f['median_ms']:.1f} ms, max {f['max_ms']:.1f} ms "
                  f"({f['detected']}/{f['trials']})")
        if args.flight:
            n, s = args.flight
            flights = result["flight"] = [flight(n, s, args.duration, args.speedup, tmp),
                                          flight(n, 1, args.duration, args.speedup, tmp)]
            print(f"\n{'N':>4} {'S':>3} {'late':>5} {'missed':>7} {'steps':>6} {'coord max':>10} {'free max':>9} "
                  f"{'path p95':>9} {'min sep':>8} {'GCS CPU s':>22}")
            for r in flights:
                cpu = "+".join(f"{v:.0f}" for v in r["gcs_cpu_s"].values())
                print(f"{r['n']:>4} {r['shards']:>3} {r['late_steps']!s:>5} {r['missed_steps']!s:>7} "
                      f"{r['steps']!s:>6} {r['coordination_error_max'] or float('nan'):>10.3f} "
                      f"{r['coordination_error_free_max'] or float('nan'):>9.3f} "
                      f"{r['path_error_p95_m'] or float('nan'):>9.1f} {r['min_separation_m'] or float('nan'):>8.1f} "
                      f"{cpu:>22}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
