"""`dscvf-gcs` command line (ARCHITECTURE.md "Interfaces").

    dscvf-gcs --mission FILE [--connect URL ...] [--duration S] [--speedup X] [--out DIR] [--signing-key FILE]
              [--set-failsafe] [--no-failsafe-ok] [--no-plots] [--web [HOST:]PORT] [--web-tiles URL]
              [--forward URL ...] [--zenoh-listen ENDPOINT ...] [--zenoh ENDPOINT ...] [-v|-q]
    dscvf-gcs --mission FILE --shard K/N --connect URL ... [--zenoh ENDPOINT ...] [--zenoh-listen ENDPOINT ...]
    dscvf-gcs --mission FILE --shards N [--duration S] [--speedup X] [--out DIR]
    dscvf-gcs --standby --mission FILE [--shard K/N] --connect URL ... --zenoh ENDPOINT [--standby-wait S]
    dscvf-gcs validate FILE [--simulate [--duration S]]
    dscvf-gcs replay RUN_FOLDER [--web [HOST:]PORT] [--web-tiles URL]

No --connect: the embedded SITL fleet of the mission is started on loopback and always stopped.
Ctrl-C (SIGINT, SIGTERM, SIGHUP) or the end of --duration: every aircraft is released (LOITER, confirmed), the run
folder is written, exit 0. A Ctrl-C while the mission loads stops before the run folder is made; a second Ctrl-C
later during startup stops waiting; once aircraft may be engaged further signals are recorded and ignored until the
hand-back is done (it is bounded). --out must be a new or empty folder that can be written (else exit 2 before
anything starts).
Before engaging, each aircraft's failsafe and envelope parameters are audited (station/audit.py, audit.json).
Exit codes: 0 normal end, 1 fatal error during the flight (aircraft released), 2 bad input (also: no aircraft
passed the preflight audit).
"""
from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from pathlib import Path

FIRMWARES = ("jsbsim", "arduplane", "px4")
FIRMWARE_EXAMPLES = {"arduplane": "ardupilot/build/sitl/bin/arduplane",
                     "px4": "PX4-Autopilot/build/px4_sitl_default/bin/px4"}


def _run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dscvf-gcs", description="Fly a fixed-wing fleet with the DSCVF over MAVLink. "
                                "Also: 'dscvf-gcs validate FILE' checks a mission and prints the resolved plan.")
    p.add_argument("--mission", required=True, metavar="FILE", help="mission YAML (e.g. missions/loiter.yaml)")
    p.add_argument("--connect", action="append", default=[], metavar="URL",
                   help="pymavlink URL of a fleet link (repeatable), e.g. udpin:0.0.0.0:14550 or "
                        "tcp:127.0.0.1:5760; without it the embedded SITL fleet is started")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="vehicle seconds under control before release (default: the mission's control.duration_s)")
    p.add_argument("--speedup", type=float, default=1.0, metavar="X",
                   help="embedded SITL speed-up (default 1); with --connect: the first guess of the "
                        "vehicle clock rate (it is then measured from time_boot_ms)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="run folder, new or empty (default runs/<mission>-<UTC stamp>/)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing: sign every packet and accept only signed ones (RADIO_STATUS excepted); "
                        "FILE holds the passphrase set on the autopilots (key = its SHA-256, as MAVProxy's "
                        "'signing setup') or the key as 64 hex characters; the embedded SITL gets it too")
    p.add_argument("--set-failsafe", action="store_true",
                   help="preflight audit: where the GCS failsafe is not on with RTL, set FS_GCS_ENABL 1 and "
                        "FS_LONG_ACTN 1 (RTL) (PX4: NAV_DLL_ACT 2), read them back and record the old values "
                        "(audit.json, events, summary.json); a set not read back refuses the aircraft")
    p.add_argument("--no-failsafe-ok", action="store_true",
                   help="preflight audit: engage aircraft whose failsafe would let them fly on if this GCS died "
                        "(or whose parameters could not be read) anyway, with a warning in the log and "
                        "summary.json")
    p.add_argument("--firmware", choices=FIRMWARES, default="jsbsim",
                   help="the embedded SITL: jsbsim (the project's rig, default), arduplane or px4 (real ArduPlane / "
                        "PX4 SIH SITL instances from --binary, taken up to LOITER first; "
                        "docs/design/ARDUPILOT_SITL.md)")
    p.add_argument("--binary", metavar="PATH",
                   help="--firmware arduplane: the arduplane SITL executable; px4: the px4 of a SITL build tree")
    p.add_argument("--lag-from", default=None, metavar="RUN",
                   help="course setpoints θ + τ·u with each aircraft's heading-loop τ identified in the run folder "
                        "RUN (its summary.json's heading_lag.tau_s, per sysid) instead of the default 2.5 s")
    p.add_argument("--no-plots", action="store_true", help="do not write plots/*.png")
    p.add_argument("--web", default=None, metavar="[HOST:]PORT",
                   help="serve the live web map there (default host 127.0.0.1; another host has no "
                        "authentication: a warning is printed); needs the web extra (aiohttp)")
    p.add_argument("--web-tiles", default=None, metavar="URL",
                   help="map tiles under the web map, a URL template with {z} {x} {y} (default: none, the "
                        "mission's local frame alone)")
    p.add_argument("--forward", action="append", default=[], metavar="URL",
                   help="relay every aircraft's MAVLink to another ground station (repeatable, pymavlink URL, e.g. "
                        "udpout:127.0.0.1:14550), as MAVProxy's --out; what it sends goes to the aircraft it "
                        "addresses and its commands are reported (forward_command events)")
    p.add_argument("--shard", default=None, metavar="K/N",
                   help="fly shard K of N: the K-th of N contiguous blocks of the mission's aircraft (mission order) "
                        "over this process's --connect links; the others' state comes over the Zenoh state bus "
                        "(needs pip install 'dscvf-gcs[zenoh]')")
    p.add_argument("--shards", type=int, default=None, metavar="N",
                   help="start the embedded SITL rig in N worker processes and N local shard processes for the "
                        "mission; one run folder: shard-K/ each, summary.json merged")
    p.add_argument("--zenoh", action="append", default=[], metavar="ENDPOINT",
                   help="a state-bus peer to connect to (repeatable, Zenoh locator, e.g. tcp/192.168.1.10:7447); "
                        "peer mode, no multicast scouting; with --standby: the primary's --zenoh-listen endpoint")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="where this station's state bus listens (repeatable, e.g. tcp/0.0.0.0:7447): a shard's, or "
                        "a whole-fleet station's that publishes the fleet's state for a hot standby")
    p.add_argument("--standby", action="store_true",
                   help="hot standby: follow the primary (with --shard K/N: shard K) over --zenoh with the --connect "
                        "links muted (nothing sent), take its aircraft over when it ends (station/standby.py)")
    p.add_argument("--standby-wait", type=float, default=30.0, metavar="S",
                   help="--standby: wall seconds to wait for the primary on the bus before refusing (default 30)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    g.add_argument("-q", "--quiet", action="store_true", help="no live status; only errors and the final line")
    return p


def _validate(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="dscvf-gcs validate", description="check a mission, print the resolved plan",
        epilog="exit status: 0 valid (and with --simulate no conflict predicted), 1 invalid, 2 --simulate cannot "
               "fly this mission (e.g. robots, no origin), 3 internal error, 4 --simulate predicts a separation or "
               "tower violation")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--simulate", action="store_true",
                   help="after the checks pass, fly the mission in the kinematic model running the ground station's "
                        "own decision code (sim/kinematic/gcs.py) and print the predicted closest pair, tower "
                        "clearance, curvature violations, free path error p95 and coordination error")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="--simulate: vehicle seconds to fly (default: the mission's control.duration_s)")
    args = p.parse_args(argv)
    if args.duration is not None and not (args.duration > 0 and args.simulate):
        p.error(f"--duration {args.duration}: give --simulate and a duration > 0 vehicle seconds. Fix: e.g. "
                "--simulate --duration 300")
    from dscvf_gcs.mission import validate_main

    code = validate_main(args.file)
    if code != 0 or not args.simulate:
        return code
    from sim.kinematic.gcs import simulate_main

    return simulate_main(args.file, args.duration)


def _check_args(p: argparse.ArgumentParser, args) -> None:
    if args.duration is not None and not args.duration > 0:
        p.error(f"--duration must be > 0 vehicle seconds (got {args.duration}). Fix: e.g. --duration 300")
    if not args.speedup > 0:
        p.error(f"--speedup must be > 0 (got {args.speedup}). Fix: e.g. --speedup 10")
    if args.firmware != "jsbsim" and (args.binary is None or args.connect):
        example = FIRMWARE_EXAMPLES[args.firmware]
        p.error(f"--firmware {args.firmware} starts SITL instances of that firmware itself: it needs --binary PATH "
                f"and no --connect. Fix: e.g. --firmware {args.firmware} --binary {example}")
    if args.binary is not None and args.firmware == "jsbsim":
        p.error("--binary goes with --firmware arduplane or px4. Fix: add --firmware arduplane (or px4), or drop "
                "--binary")
    if args.web is not None:
        from dscvf_gcs.web.server import WebAddressError, parse_address
        try:
            args.web = parse_address(args.web)
        except WebAddressError as exc:
            p.error(str(exc))
    _check_shard_args(p, args)
    if args.standby:
        from dscvf_gcs.station.standby import refuse_links
        refusal = ("--standby needs the primary's bus: give --zenoh ENDPOINT, the primary's --zenoh-listen (e.g. "
                   "tcp/192.168.1.10:7447)" if not args.zenoh else refuse_links(args.connect))
        if refusal:
            p.error(refusal)
        if args.forward or args.web is not None or args.firmware != "jsbsim" or args.shards:
            p.error("--standby takes --connect, --zenoh, --shard, --duration, --speedup, --out and -q/-v only. "
                    "Fix: drop --forward, --web, --firmware and --shards")
    if args.web_tiles is not None and not all(k in args.web_tiles for k in ("{z}", "{x}", "{y}")):
        p.error(f"--web-tiles {args.web_tiles!r}: a tile URL template needs {{z}}, {{x}} and {{y}}. Fix: e.g. "
                "--web-tiles 'https://tiles.example/{z}/{x}/{y}.png'")


def _check_shard_args(p: argparse.ArgumentParser, args) -> None:
    from dscvf_gcs.station.shard import ShardError, parse_shard

    if args.shard is not None and args.shards is not None:
        p.error("--shard K/N runs one shard, --shards N starts N of them: give one. Fix: drop --shard or --shards")
    if args.shard is not None:
        try:
            args.shard = parse_shard(args.shard)
        except ShardError as exc:
            p.error(str(exc))
        if not args.connect:
            p.error("--shard flies its share of the aircraft over its own links: it needs --connect URL. Fix: "
                    "add --connect for its aircraft, or use --shards N for a local SITL fleet")
    if args.shards is not None:
        if args.shards < 1:
            p.error(f"--shards {args.shards}: at least 1. Fix: e.g. --shards 2")
        if args.connect or args.firmware != "jsbsim" or args.web is not None or args.forward:
            p.error("--shards N starts its own JSBSim rig and shards: it takes no --connect, --firmware, --web or "
                    "--forward. Fix: run --shard K/N --connect URL per shard for those")
    if (args.zenoh or args.zenoh_listen) and args.shards is not None:
        p.error("--shards N chooses loopback endpoints itself: it takes no --zenoh/--zenoh-listen. Fix: drop them, "
                "or run --shard K/N per shard")
    from dscvf_gcs.link.bus import check_endpoint
    try:
        for e in args.zenoh:
            check_endpoint(e, "--zenoh")
        for e in args.zenoh_listen:
            check_endpoint(e, "--zenoh-listen")
    except ValueError as exc:
        p.error(str(exc))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "validate":
        return _validate(argv[1:])
    if argv and argv[0] == "replay":
        from dscvf_gcs.web.replay import replay_main
        return replay_main(argv[1:])
    p = _run_parser()
    args = p.parse_args(argv)
    level = logging.DEBUG if args.verbose else (logging.ERROR if args.quiet else logging.WARNING)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    _check_args(p, args)
    if args.shards is not None:
        from dscvf_gcs.shards import shards_main
        return shards_main(args, argv)

    stop_event = threading.Event()
    teardown_event = threading.Event()      # set by run_mission once aircraft may be engaged
    run: dict = {}                          # the run's recorder (once its folder exists), setup and options

    def on_signal(signum, _frame):
        name = signal.Signals(signum).name
        recorder = run.get("recorder")
        if stop_event.is_set() and recorder is None:
            return                           # still loading the mission (bounded): it stops before the run folder
        if stop_event.is_set() and not teardown_event.is_set():
            raise KeyboardInterrupt          # a second Ctrl-C during startup: stop waiting (e.g. for the SITL)
        if stop_event.is_set():
            # during the flight or the hand-back: never cut the release short (it is bounded; SIGKILL still works)
            recorder.event("signal_ignored", signal=name, reason="releasing the aircraft")
            print("dscvf-gcs: handing the aircraft back (LOITER), please wait", file=sys.stderr)
            return
        if recorder is not None:
            recorder.event("signal", signal=name)
        stop_event.set()

    # from the start (Ctrl-C in the first second is a clean stop, not a traceback); SIGHUP too: a closed terminal
    # must release the aircraft like Ctrl-C, not kill the GCS mid-flight
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    # a file size limit (ulimit -f) fails the write with EFBIG - the recording degrades (recorder.py) - instead of
    # killing the GCS mid-flight
    old[signal.SIGXFSZ] = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:
        return _fly(args, argv, stop_event, teardown_event, run)
    except KeyboardInterrupt:       # only before any aircraft can be engaged (teardown_event)
        if "recorder" in run:
            _startup_interrupted(run)
        print("dscvf-gcs: interrupted before the flight started; no aircraft was engaged", file=sys.stderr)
        return 0
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _fly(args, argv: list[str], stop_event: threading.Event, teardown_event: threading.Event,
         run: dict) -> int:
    """Load the mission, make the run folder (one clear error if it cannot be used), fly."""
    from dscvf_gcs.mission import MissionError, load_plan
    from dscvf_gcs.recorder import RunFolderError, RunRecorder, check_new_run_dir, default_run_dir
    from dscvf_gcs.station.flight import FlightOptions, run_mission
    from dscvf_gcs.station.setup import rig_refusal, setup_from_plan

    try:
        plan = load_plan(args.mission)
        setup = setup_from_plan(plan)
        if args.lag_from:
            from dscvf_gcs.station.lag import taus_from_run
            taus = taus_from_run(args.lag_from, setup.sysids)
            for a in setup.aircraft:
                a.heading_tau_s = taus[a.sysid]
    except MissionError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except ValueError as exc:
        print(str(exc) if str(exc).startswith("--lag-from") else f"{args.mission}: {exc}", file=sys.stderr)
        return 2
    refusal = None if args.connect else rig_refusal(plan, args.firmware)
    if refusal:
        print(f"{args.mission}: {refusal}", file=sys.stderr)
        return 2
    duration_s = args.duration if args.duration is not None else setup.duration_s
    if stop_event.is_set():
        raise KeyboardInterrupt
    run_dir = args.out or "runs"
    try:
        run_dir = check_new_run_dir(args.out) if args.out else default_run_dir(setup.name)
        recorder = run["recorder"] = RunRecorder(run_dir)
        recorder.write_resolved_mission(_resolved(plan, setup))
    except RunFolderError as exc:
        print(f"dscvf-gcs: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:          # a name too long, a read-only disk: nothing is engaged yet
        print(f"dscvf-gcs: --out {run_dir}: cannot write there ({exc.strerror or exc}). Fix: give a "
              "folder you can write to, with a shorter name, on a disk with free space", file=sys.stderr)
        return 2
    recorder.event("start", mission=setup.name, argv=argv, duration_s=duration_s, speedup=args.speedup,
                   connect=args.connect or "embedded")
    run["setup"] = setup
    sitl_args = ["--firmware", args.firmware, "--binary", args.binary] if args.firmware != "jsbsim" else []
    run["opts"] = FlightOptions(mission_path=args.mission, connect=args.connect, duration_s=duration_s,
                                sitl_args=sitl_args,
                                speedup=args.speedup, plots=not args.no_plots, signing_key_path=args.signing_key,
                                status=not args.quiet and sys.stderr.isatty(), set_failsafe=args.set_failsafe,
                                no_failsafe_ok=args.no_failsafe_ok,
                                progress=not args.quiet and not sys.stderr.isatty(), web=args.web,
                                web_tiles=args.web_tiles, forward=args.forward, shard=args.shard,
                                zenoh_connect=args.zenoh, zenoh_listen=args.zenoh_listen,
                                audit_print="none" if args.quiet else ("table" if args.connect else "brief"))
    try:
        if args.standby:
            from dscvf_gcs.station.standby import run_standby
            code = run_standby(setup, recorder, run["opts"], stop_event, teardown_event,
                               primary_wait_wall_s=args.standby_wait)
        else:
            code = run_mission(setup, recorder, run["opts"], stop_event, teardown_event)
    finally:
        recorder.event("exit", run_dir=str(recorder.run_dir))
        recorder.close()
    late = late_loop_warning(recorder.run_dir / "summary.json")
    if late:
        print(late, file=sys.stderr)
    failed = "" if code == 0 else " - FAILED, see events.jsonl"
    lost = "" if not recorder.failures else (" - recording incomplete: "
                                              + ", ".join(f["file"] for f in recorder.failures))
    print(f"dscvf-gcs: run folder {recorder.run_dir} (summary.json){failed}{lost}")
    return code


def _startup_interrupted(run: dict) -> None:
    """A second Ctrl-C before run_mission took over: the short summary (nothing was engaged), if none is there."""
    from dscvf_gcs.station.flight import write_short_summary

    recorder = run["recorder"]
    if not recorder.summary_path.exists() and "opts" in run:
        recorder.event("interrupted", phase="startup")
        write_short_summary(run["setup"], run["opts"], recorder, 0.0, None)
    recorder.close()


def late_loop_warning(summary_path) -> str | None:
    """The starved-loop warning of a run (station/timing.py starved_warning), None when the loop kept up."""
    from dscvf_gcs.station.timing import starved_warning
    try:
        rate = json.loads(Path(summary_path).read_text())["control_rate_hz"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return starved_warning(rate) if isinstance(rate, dict) else None


def _resolved(plan, setup) -> dict:
    try:
        from dscvf_gcs.mission import resolved_dict

        return resolved_dict(plan)
    except Exception:            # the mission package's own dump is preferred; ours is the fallback
        return setup.resolved


if __name__ == "__main__":
    sys.exit(main())
