"""`dscvf-gcs --mission FILE --shards N`: one mission flown by N local shard processes (station/shard.py) on the
embedded JSBSim rig in N worker processes, into one run folder.

The rig serves each aircraft on a TCP port of its own (`dscvf-sitl --base-port 0 --workers N`); shard K is
`dscvf-gcs --shard K/N --connect tcp:... (its own aircraft) --zenoh-listen tcp/127.0.0.1:P_K --zenoh (the others'
endpoints)`, its run folder `shard-K/` and its console `shard-K.log`. Each shard is its own process group: Ctrl-C is
forwarded to every shard (each hands its aircraft back to LOITER), a shard that dies leaves its aircraft to their
autopilots (the last course they were sent, then their GCS failsafe) and the other shards see them silent. The rig
outlives a shard (it exits with this launcher). At the end `summary.json` merges the shards' (`merge_summaries`).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

SHARD_STOP_WALL_S = 60.0          # after a forwarded Ctrl-C, a shard has this long to hand back before SIGKILL


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def shard_commands(args, urls_by_sysid: dict[int, str], sysids: list[int], out_dir: Path, ports: list[int]) -> list:
    """The N shard command lines (argv lists)."""
    from dscvf_gcs.station.shard import owners

    n = int(args.shards)
    owner = owners(len(sysids), n)
    cmds = []
    for k in range(1, n + 1):
        own = [s for s, o in zip(sysids, owner) if o == k]
        cmd = [sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(args.mission), "--shard", f"{k}/{n}",
               "--speedup", f"{args.speedup:g}", "--out", str(out_dir / f"shard-{k}"), "-q",
               "--zenoh-listen", f"tcp/127.0.0.1:{ports[k - 1]}"]
        for j in range(1, n + 1):
            if j != k:
                cmd += ["--zenoh", f"tcp/127.0.0.1:{ports[j - 1]}"]
        for s in own:
            cmd += ["--connect", urls_by_sysid[s]]
        if args.duration is not None:
            cmd += ["--duration", f"{args.duration:g}"]
        for flag in ("no_plots", "set_failsafe", "no_failsafe_ok"):
            if getattr(args, flag):
                cmd.append("--" + flag.replace("_", "-"))
        if args.signing_key:
            cmd += ["--signing-key", str(args.signing_key)]
        cmds.append(cmd)
    return cmds


def shards_main(args, argv: list[str]) -> int:
    """Run the N shards (module docstring); the exit code is the worst shard's."""
    from dscvf_gcs.embedded_sitl import EmbeddedSitl
    from dscvf_gcs.mission import MissionError, load_plan
    from dscvf_gcs.recorder import RunFolderError, check_new_run_dir, default_run_dir
    from dscvf_gcs.station.setup import rig_refusal, setup_from_plan
    from dscvf_gcs.station.shard import ShardError, owners

    try:
        plan = load_plan(args.mission)
        setup = setup_from_plan(plan)
    except MissionError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"{args.mission}: {exc}", file=sys.stderr)
        return 2
    refusal = rig_refusal(plan, "jsbsim")
    if refusal:
        print(f"{args.mission}: {refusal}", file=sys.stderr)
        return 2
    try:
        owners(len(setup.sysids), args.shards)
    except ShardError as exc:
        print(f"dscvf-gcs: {exc}", file=sys.stderr)
        return 2
    try:
        out = Path(check_new_run_dir(args.out) if args.out else default_run_dir(setup.name))
        out.mkdir(parents=True, exist_ok=True)
    except (RunFolderError, OSError) as exc:
        print(f"dscvf-gcs: --out: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    old = {s: signal.signal(s, lambda signum, _f: stop.set()) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    wall0 = time.monotonic()
    sitl_args = ["--workers", str(args.shards)]
    if args.signing_key:
        sitl_args += ["--signing-key", str(args.signing_key)]
    sitl = EmbeddedSitl(args.mission, speedup=args.speedup, extra_args=sitl_args, log_path=out / "sitl.log",
                        tcp_only=True)
    procs: list[subprocess.Popen] = []
    logs = []
    try:
        urls = sitl.start()
        sysids = sitl.ready["sysids"]
        urls_by_sysid = dict(zip(sysids, urls))
        ports = [free_tcp_port() for _ in range(args.shards)]
        cmds = shard_commands(args, urls_by_sysid, list(setup.sysids), out, ports)
        env = dict(os.environ, MPLBACKEND="Agg", JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
        for k, cmd in enumerate(cmds, start=1):
            log = open(out / f"shard-{k}.log", "w", encoding="utf-8")
            logs.append(log)
            procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                          env=env, start_new_session=True))
        _write_json(out / "shards.json", {"shards": args.shards, "pids": [p.pid for p in procs],
                                          "zenoh_ports": ports, "rig_pid": sitl.proc.pid,
                                          "own_sysids": {str(k): [s for s, o in zip(setup.sysids, owners(
                                              len(setup.sysids), args.shards)) if o == k]
                                              for k in range(1, args.shards + 1)}})
        print(f"dscvf-gcs: {args.shards} shards started (pids {', '.join(str(p.pid) for p in procs)}); "
              f"run folder {out}", file=sys.stderr, flush=True)
        forwarded_at = None
        while any(p.poll() is None for p in procs):
            if stop.is_set() and forwarded_at is None:
                forwarded_at = time.monotonic()
                for p in procs:
                    _signal_group(p, signal.SIGINT)
            if forwarded_at is not None and time.monotonic() - forwarded_at > SHARD_STOP_WALL_S:
                for p in procs:
                    _signal_group(p, signal.SIGKILL)
            time.sleep(0.2)
    except RuntimeError as exc:         # the rig did not start
        print(f"dscvf-gcs: {exc}", file=sys.stderr)
        return 1
    finally:
        for p in procs:
            if p.poll() is None:
                _signal_group(p, signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=SHARD_STOP_WALL_S)
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                p.wait()
        sitl.stop()
        for log in logs:
            log.close()
        for s, h in old.items():
            signal.signal(s, h)
    codes = [p.returncode for p in procs]
    summaries = []
    for k in range(1, args.shards + 1):
        try:
            summaries.append(json.loads((out / f"shard-{k}" / "summary.json").read_text()))
        except (OSError, ValueError):
            summaries.append(None)
    merged = merge_summaries(summaries, time.monotonic() - wall0, codes)
    _write_json(out / "summary.json", merged)
    bad = [k for k, c in enumerate(codes, start=1) if c != 0]
    note = "" if not bad else f" - shard(s) {', '.join(map(str, bad))} failed (exit {codes}), see shard-K.log"
    print(f"dscvf-gcs: run folder {out} (summary.json merged from {args.shards} shards){note}")
    return 0 if not bad else max(1, max(c for c in codes if c is not None) if any(codes) else 1)


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _write_json(path: Path, data: dict) -> None:
    from dscvf_gcs.recorder import json_safe
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(json_safe(data), indent=2), encoding="utf-8")
    os.replace(tmp, path)


def merge_summaries(summaries: list, wall_time_s: float, exit_codes: list) -> dict:
    """The fleet's summary.json from the shards' (None: a shard that left none).

    Each aircraft's entry is its owner shard's (`owner_shard`). Fleet: the worst path-error p95, coordination and
    roll over those entries, the smallest separation and clearance; violations: the largest count any shard saw (a
    shard sees every pair with one of its own aircraft, and the pairs of remote ones it follows, so a cross-shard
    pair is counted by both); failsafe events summed. control_rate_hz: the shards' sums, starved when any was."""
    present = [s for s in summaries if s]
    aircraft = []
    for k, s in enumerate(summaries, start=1):
        if s:
            aircraft += [a for a in s.get("aircraft", []) if a.get("owner_shard") == k]
    aircraft.sort(key=lambda a: a.get("sysid", 0))

    def worst(values, fn=max):
        vals = [v for v in values if isinstance(v, (int, float))]
        return fn(vals) if vals else None

    def fleet_of(key, fn=max):
        return worst((s.get("fleet", {}).get(key) for s in present), fn)

    rates = [s.get("control_rate_hz", {}) for s in present]
    rate = {"target": worst((r.get("target") for r in rates)),
            "per_shard": rates}
    for key in ("steps", "expected_steps", "missed_steps", "late_steps"):
        rate[key] = sum(int(r.get(key, 0) or 0) for r in rates)
    rate["achieved"] = worst((r.get("achieved") for r in rates), min)
    rate["starved"] = any(bool(r.get("starved")) for r in rates)
    fleet = {
        "path_error_p95_m": worst(a.get("path_error_m", {}).get("p95") for a in aircraft),
        "path_error_free_p95_m": worst(a.get("path_error_free_m", {}).get("p95") for a in aircraft),
        "coordination_error_max": worst(a.get("coordination_error", {}).get("max") for a in aircraft),
        "coordination_error_free_max": worst(a.get("coordination_error_free", {}).get("max") for a in aircraft),
        "min_separation_m": worst((a.get("min_separation_m") for a in aircraft), min),
        "min_obstacle_clearance_m": worst((a.get("min_obstacle_clearance_m") for a in aircraft), min),
        "separation_violations": fleet_of("separation_violations"),
        "obstacle_violations": fleet_of("obstacle_violations"),
        "curvature_violations": fleet_of("curvature_violations"),
        "roll_max_deg": worst(a.get("max_roll_deg_observed") for a in aircraft),
        "failsafe_events": sum(int(s.get("fleet", {}).get("failsafe_events", 0) or 0) for s in present),
    }
    first = present[0] if present else {}
    return {"mission": first.get("mission"), "shards": len(summaries),
            "sim_time_s": worst((s.get("sim_time_s") for s in present), min), "wall_time_s": wall_time_s,
            "speedup": first.get("speedup"), "speedup_measured": first.get("speedup_measured"),
            "control_rate_hz": rate, "aircraft": aircraft, "fleet": fleet,
            "stop_reason": [s.get("stop_reason") if s else "no summary" for s in summaries],
            "fatal": [s.get("fatal") if s else None for s in summaries], "exit_codes": exit_codes,
            "command": first.get("command"), "connect": "embedded (shards)",
            "shard": [s.get("shard") if s else None for s in summaries],
            "complete": all(bool(s and s.get("complete")) for s in summaries)}
