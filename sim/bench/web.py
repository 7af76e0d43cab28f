"""The web map and --forward, measured (BENCHMARKS.md "Web map and forwarding"). Not a test: nothing is asserted.

    python -m sim.bench.web [--quick] [--out runs/bench_web.json]

1. page: the page in headless chromium (Debian's, through Playwright) on a live source of N = 64 aircraft fed at a
   50 Hz loop's pace (the hook's 10 Hz limit applies): websocket frames a second the page received and drew, the
   server's cost to build one frame, and the first paint (navigation start → the first frame drawn) on loopback.
2. loop: `dscvf-gcs` on the embedded rig (loiter.yaml, 4 aircraft) without `--web`, with it and no page, and with
   the page open in chromium for the whole flight (the browser then shares the machine):
   summary.json's control_rate_hz (late and missed steps, starved). On a shared
   2-core machine the two flights differ by the machine's load as much as by the map: compare with the load column.
3. forward: a FleetLink receiving a 16-aircraft rig (`dscvf-sitl --count 16 --single-port`, streams at 10 Hz as the
   GCS requests them) for a window without forwarding, one with `--forward` to a loopback UDP port, and one without
   again: the process's CPU seconds per wall second in each; the forward's cost is the difference.
Targets (the design's): ≥ 5 Hz at 64 aircraft, late steps unchanged, first paint < 1 s, forward < 5 % of a CPU.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
TARGETS = {"page_hz_min": 5.0, "first_paint_ms_max": 1000.0, "forward_cpu_percent_max": 5.0}


def _chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise SystemExit("sim.bench.web: chromium is not installed (apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright
    return sync_playwright, exe


def _open(pw, exe, profile: Path):
    ctx = pw.chromium.launch_persistent_context(str(profile), executable_path=exe, headless=True, args=CHROMIUM_ARGS,
                                                viewport={"width": 1500, "height": 900})
    return ctx, (ctx.pages[0] if ctx.pages else ctx.new_page())


def _setup(count: int, tmp: Path):
    from dscvf_gcs.mission import load_plan
    from dscvf_gcs.station.setup import setup_from_plan
    from sim.bench.gcs import fleet_mission
    return setup_from_plan(load_plan(fleet_mission(count, 60.0 * count / (2 * math.pi) * 1.5, tmp / "m.yaml")))


# ------------------------------------------------------------------------------------------------ 1. the page
def measure_page(count: int, seconds: float) -> dict:
    from dscvf_gcs.web.live import LiveSource
    from dscvf_gcs.web.server import WebServer
    from dscvf_gcs.web.snapshot import Capture, frame, mission_view

    sync_playwright, exe = _chromium()
    with tempfile.TemporaryDirectory(prefix="bench-web-") as tmp:
        setup = _setup(count, Path(tmp))
        view = mission_view(setup)
        src = LiveSource(view)
        w_star = np.array([a.w_star for a in setup.aircraft])
        path = setup.paths[0]
        stop = threading.Event()

        def cap_at(t_s):
            w = w_star + 0.02 * t_s
            n = len(w)
            return Capture(t_s=t_s, pos_m=np.asarray(path.f(w)), course_rad=np.zeros(n), speed_mps=np.full(n, 22.0),
                           w=w, path_error_m=np.full(n, 3.0), coordination_error=np.zeros(n),
                           avoiding=np.zeros(n, dtype=bool), gamma=np.full(n, np.nan), turn_rate_cmd_rps=np.zeros(n),
                           turn_limit_rps=np.full(n, 0.4), controlled=np.ones(n, dtype=bool), states=["engaged"] * n,
                           modes=["GUIDED"] * n, link_age_s=np.full(n, 0.05), rows=[
                               {"sysid": a.sysid, "state": "engaged", "mode": "GUIDED", "airspeed_mps": 22.0,
                                "roll_deg": 0.0, "path_error_m": 3.0, "coordination_error": 0.0, "nearest": "-",
                                "link_age_s": 0.05} for a in setup.aircraft])

        def loop():                                  # a 50 Hz control loop's snapshot hook
            t0 = time.monotonic()
            while not stop.wait(0.02):
                if src.due():
                    src.offer(cap_at(time.monotonic() - t0))

        t = time.perf_counter()
        for k in range(50):
            frame(view, cap_at(k * 0.1))
        build_ms = (time.perf_counter() - t) / 50 * 1e3
        feeder = threading.Thread(target=loop, daemon=True)
        feeder.start()
        time.sleep(0.5)
        try:
            with WebServer(src, "127.0.0.1", 0) as server, sync_playwright() as pw:
                ctx, page = _open(pw, exe, Path(tmp) / "profile")
                try:
                    page.goto(server.url)
                    page.wait_for_function("window.fleetState && window.fleetState.firstPaintMs !== null",
                                           timeout=30000)
                    first_paint_ms = page.evaluate("window.fleetState.firstPaintMs")
                    start = page.evaluate("[window.fleetState.framesReceived, window.fleetState.paints, "
                                          "performance.now()]")
                    time.sleep(seconds)
                    end = page.evaluate("[window.fleetState.framesReceived, window.fleetState.paints, "
                                        "performance.now()]")
                    markers = page.evaluate("Object.keys(window.fleetState.markers).length")
                finally:
                    ctx.close()
        finally:
            stop.set()
    span_s = (end[2] - start[2]) / 1e3
    return {"aircraft": count, "frames_per_s": (end[0] - start[0]) / span_s,
            "paints_per_s": (end[1] - start[1]) / span_s, "markers": markers, "first_paint_ms": first_paint_ms,
            "frame_build_ms": build_ms, "window_s": span_s}


# ------------------------------------------------------------------------------------------------ 2. the loop
def _flight(web: bool, duration_s: float, speedup: float, tmp: Path, page: bool = True) -> dict:
    out = Path(tempfile.mkdtemp(prefix=("web-page-" if page else "web-") if web else "plain-", dir=tmp)) / "run"
    cmd = [sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(ROOT / "missions" / "loiter.yaml"), "--duration",
           f"{duration_s:g}", "--speedup", f"{speedup:g}", "--out", str(out), "--no-plots", "-q"]
    if web:
        cmd += ["--web", "127.0.0.1:0"]
    env = dict(os.environ, MPLBACKEND="Agg", JSBSIM_DEBUG="0", PYTHONPATH=str(ROOT))
    load0 = os.getloadavg()[0]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cpu = {"s": 0.0}
    watcher_stop = threading.Event()

    def watch():                                     # the GCS process's own CPU (not its rig child's)
        tick = os.sysconf("SC_CLK_TCK")
        while not watcher_stop.wait(0.2):
            try:
                fields = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
                cpu["s"] = (int(fields[11]) + int(fields[12])) / tick      # utime + stime
            except (OSError, IndexError, ValueError):
                pass
    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    first_paint_ms = None
    if web and page:
        sync_playwright, exe = _chromium()
        url = _wait_event(out / "events.jsonl", "web_started", proc, 120.0)["url"]
        with sync_playwright() as pw:
            ctx, page = _open(pw, exe, tmp / "profile-flight")
            try:
                page.goto(url)
                page.wait_for_function("window.fleetState && window.fleetState.firstPaintMs !== null", timeout=60000)
                first_paint_ms = page.evaluate("window.fleetState.firstPaintMs")
                while proc.poll() is None:           # the page stays open for the whole flight
                    time.sleep(0.5)
            finally:
                ctx.close()
    _, err = proc.communicate(timeout=600)
    watcher_stop.set()
    watcher.join()
    if proc.returncode != 0:
        raise RuntimeError(f"dscvf-gcs failed ({proc.returncode}): {err[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    rate = summary["control_rate_hz"]
    if web and not page:
        _wait_event(out / "events.jsonl", "web_started", proc, 120.0)
    return {"web": web, "page": bool(web and page), "late_steps": rate["late_steps"],
            "missed_steps": rate["missed_steps"],
            "steps": rate["steps"], "expected_steps": rate["expected_steps"], "starved": rate["starved"],
            "achieved_hz": rate["achieved"], "longest_step_s": rate["longest_step_s"],
            "first_paint_ms": first_paint_ms, "gcs_cpu_s": round(cpu["s"], 2),
            "gcs_cpu_percent": round(100.0 * cpu["s"] / max(summary["wall_time_s"], 1e-9), 1),
            "load_avg_1min": round((load0 + os.getloadavg()[0]) / 2, 2)}


def _wait_event(path: Path, kind: str, proc, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    ev = json.loads(line)
                except ValueError:
                    continue
                if ev.get("event") == kind:
                    return ev
        if proc.poll() is not None:
            raise RuntimeError(f"dscvf-gcs exited before {kind}: {proc.stderr.read()[-2000:]}")
        time.sleep(0.1)
    raise RuntimeError(f"no {kind} event within {timeout_s:.0f} s")


# ------------------------------------------------------------------------------------------------ 3. forward
def measure_forward(count: int, window_s: float) -> dict:
    from dscvf_gcs.link import FleetLink
    from dscvf_gcs.protocol import parse_ready_line

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)      # the "QGC": bound, never read (the kernel drops)
    sink.bind(("127.0.0.1", 0))
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONPATH=str(ROOT))
    rig = subprocess.Popen([sys.executable, "-m", "sim.rig.fleet", "--count", str(count), "--single-port", str(port),
                            "--speedup", "1"], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                           text=True, start_new_session=True)
    rows = []
    try:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            line = rig.stdout.readline()
            if not line:
                raise RuntimeError("the rig exited before its ready line")
            if parse_ready_line(line):
                break
        streams = {"GLOBAL_POSITION_INT": 10.0, "ATTITUDE": 10.0, "VFR_HUD": 4.0, "SYS_STATUS": 1.0, "WIND": 1.0}
        for forward in (False, True, False):
            urls = [f"udpout:127.0.0.1:{sink.getsockname()[1]}"] if forward else None
            link = FleetLink([f"udpin:127.0.0.1:{port}"], None, forward=urls)
            link.start()
            try:
                link.wait_for_vehicles(set(range(1, count + 1)), 30.0)
                for s in sorted(link.registry.sysids()):
                    link.commander(s).request_streams(streams)
                time.sleep(2.0)
                rx0, cpu0, wall0 = link.packets_rx, time.process_time(), time.monotonic()
                time.sleep(window_s)
                cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
                rows.append({"forward": forward, "cpu_percent": 100.0 * cpu / wall,
                             "packets_rx_per_s": (link.packets_rx - rx0) / wall,
                             "packets_out": link.forwarder.packets_out if link.forwarder is not None else 0,
                             "aircraft": len(link.registry.sysids())})
            finally:
                link.close()
    finally:
        os.killpg(rig.pid, 15)
        rig.wait(timeout=30)
        sink.close()
    plain = float(np.mean([r["cpu_percent"] for r in rows if not r["forward"]]))
    fwd = [r for r in rows if r["forward"]][0]
    return {"aircraft": count, "windows": rows, "cpu_percent_without": plain, "cpu_percent_with": fwd["cpu_percent"],
            "forward_cpu_percent": fwd["cpu_percent"] - plain, "packets_rx_per_s": fwd["packets_rx_per_s"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="shorter windows and flights (a smoke run)")
    p.add_argument("--out", default="runs/bench_web.json")
    p.add_argument("--skip", nargs="*", default=[], choices=["page", "loop", "forward"])
    p.add_argument("--repeat", type=int, default=1, help="loop: flights of each kind (interleaved)")
    args = p.parse_args(argv)
    result = {"benchmark": "web map and forwarding", "cpu_count": os.cpu_count(), "targets": TARGETS}
    if "page" not in args.skip:
        result["page"] = measure_page(64, 4.0 if args.quick else 10.0)
    if "loop" not in args.skip:
        with tempfile.TemporaryDirectory(prefix="bench-web-loop-") as tmp:
            duration = 60.0 if args.quick else 150.0
            result["loop"] = []
            for _ in range(args.repeat):      # interleaved: the machine's load drifts between flights
                result["loop"] += [_flight(False, duration, 5.0, Path(tmp)),
                                   _flight(True, duration, 5.0, Path(tmp), page=False),
                                   _flight(True, duration, 5.0, Path(tmp), page=True)]
    if "forward" not in args.skip:
        result["forward"] = measure_forward(16, 5.0 if args.quick else 15.0)
    print(report(result))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print(f"wrote {out}")
    return 0


def report(r: dict) -> str:
    lines = ["| measure | value | target |", "|---|---|---|"]
    if "page" in r:
        pg = r["page"]
        lines += [f"| page frames/s, {pg['aircraft']} aircraft | {pg['frames_per_s']:.1f} "
                  f"(drawn {pg['paints_per_s']:.1f}/s, "
                  f"{pg['markers']} markers) | ≥ {TARGETS['page_hz_min']:g} |",
                  f"| first paint, {pg['aircraft']} aircraft, loopback | {pg['first_paint_ms']:.0f} ms | "
                  f"< {TARGETS['first_paint_ms_max']:g} ms |",
                  f"| server: one frame of {pg['aircraft']} aircraft | {pg['frame_build_ms']:.2f} ms | |"]
    for f in r.get("loop", []):
        kind = "with --web, page open" if f["page"] else ("with --web, no page" if f["web"] else "without --web")
        lines.append(f"| loop {kind}: late / missed steps | "
                     f"{f['late_steps']} / {f['missed_steps']} of {f['steps']} (starved {f['starved']}, load "
                     f"{f['load_avg_1min']}, GCS process {f['gcs_cpu_percent']} % CPU) | unchanged |")
        if f["first_paint_ms"] is not None:
            lines.append(f"| first paint, live flight (4 aircraft) | {f['first_paint_ms']:.0f} ms | "
                         f"< {TARGETS['first_paint_ms_max']:g} ms |")
    if "forward" in r:
        fw = r["forward"]
        lines.append(f"| --forward CPU, {fw['aircraft']} aircraft ({fw['packets_rx_per_s']:.0f} packets/s) | "
                     f"{fw['forward_cpu_percent']:.1f} % of a CPU ({fw['cpu_percent_without']:.1f} → "
                     f"{fw['cpu_percent_with']:.1f} %) | < {TARGETS['forward_cpu_percent_max']:g} % |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
