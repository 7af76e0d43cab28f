"""One flight, start to end: the links (or the embedded SITL rig), the station, the run folder; always the hand-back,
the summary and the rig's stop, whatever fails (ARCHITECTURE.md "Run folder")."""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from dscvf_gcs.station.loop import GroundStation
from dscvf_gcs.station.report import build_summary
from dscvf_gcs.station.setup import ControlSetup
from dscvf_gcs.station.timing import heartbeat_period_s
from dscvf_gcs.station.unheard import nobody_heard

log = logging.getLogger("dscvf_gcs.station")

# the run folder during the flight (ARCHITECTURE.md "Run folder"): summary.json and history.npz rewritten every
# CHECKPOINT_WALL_S, each less often when writing it would take more than CHECKPOINT_COST_FRACTION of the wall time
# (both grow with the flight: 30 ms for a 3-minute history of 4 aircraft, 340 ms for 30 minutes)
CHECKPOINT_WALL_S = 2.0
CHECKPOINT_COST_FRACTION = 0.02


@dataclass
class FlightOptions:
    mission_path: str
    connect: list[str]                    # empty: embedded SITL
    duration_s: float | None              # vehicle seconds under control; None: until Ctrl-C
    speedup: float = 1.0                  # embedded SITL speed-up (also the first guess of the vehicle clock rate)
    plots: bool = True
    status: bool = True
    wait_vehicles_wall_s: float = 60.0
    engage_timeout_wall_s: float = 90.0
    watchdog_wall_s: float = 3.0
    sitl_args: list[str] = field(default_factory=list)
    signing_key_path: str | None = None   # MAVLink 2 signing key file (protocol.py); the embedded SITL gets it too
    set_failsafe: bool = False            # the preflight audit (station/audit.py): set the failsafe where it fails
    no_failsafe_ok: bool = False          # engage despite failsafe refusals, with a warning
    audit_print: str = "table"            # the audit on stdout: "table", "brief" (embedded rig) or "none" (-q)
    progress: bool = False                # one progress line every 10 vehicle s on stderr (no terminal: status.py)
    web: tuple | None = None              # (host, port) of the web map (web/server.py), None: none
    web_tiles: str | None = None          # the map's tile URL template
    forward: list[str] = field(default_factory=list)   # --forward URLs (link/forward.py)
    shard: object | None = None           # --shard K/N: a ShardSpec (station/shard.py); None: the whole fleet
    zenoh_connect: list[str] = field(default_factory=list)   # --zenoh: the state bus's peers (link/bus.py)
    zenoh_listen: list[str] = field(default_factory=list)    # --zenoh-listen


def run_mission(setup: ControlSetup, recorder, opts: FlightOptions, stop_event: threading.Event,
                teardown_event: threading.Event | None = None) -> int:
    """Fly one mission into the run folder; always releases, writes the summary, stops the embedded SITL.

    teardown_event (optional) is set from the start of the flight loop on: from then on a caller's signal handler
    must not raise KeyboardInterrupt (cli.py) - the hand-back, the run folder and the SITL stop are bounded and
    must not be cut short. Returns the exit code: 0 for a normal end (duration, Ctrl-C), 1 for a fatal error."""
    from dscvf_gcs.embedded_sitl import EmbeddedSitl
    from dscvf_gcs.link import FleetLink
    from dscvf_gcs.recorder import History
    from dscvf_gcs.status import LiveStatus, ProgressLine

    wall0 = time.monotonic()
    teardown = teardown_event if teardown_event is not None else threading.Event()
    sitl = link = station = checkpoint = web = bus = publisher = None
    exit_code = 0
    fatal = None

    def link_event(ev: dict) -> None:
        ev = dict(ev)
        kind = ev.pop("event", "link")
        if kind == "recording_failed":        # the tlog stopped (disk full): kept with the run's other failures
            recorder.record_failure(str(ev.get("file")), ev.get("reason"))
            return
        recorder.event(kind, **ev)

    try:
        key = None
        if opts.signing_key_path is not None:
            from dscvf_gcs.protocol import SigningKeyError
            from dscvf_gcs.protocol import load_signing_key as load_key
            try:
                key = load_key(opts.signing_key_path)
            except SigningKeyError as exc:
                raise SetupError(f"--signing-key: {exc}") from None
        own = list(setup.sysids)
        if opts.shard is not None:            # one shard: its own aircraft on its links, the rest over the bus
            from dscvf_gcs.station.shard import owners
            own = [s for s, k in zip(setup.sysids, owners(len(setup.sysids), opts.shard.count))
                   if k == opts.shard.index]
        urls = list(opts.connect)
        if not urls:
            sitl_args = list(opts.sitl_args) + (["--signing-key", str(opts.signing_key_path)] if key else [])
            sitl = EmbeddedSitl(opts.mission_path, speedup=opts.speedup, extra_args=sitl_args,
                                log_path=recorder.run_dir / "sitl.log")
            urls = sitl.start()
            recorder.event("sitl_started", urls=urls, ready_line=sitl.ready_line, pid=sitl.proc.pid)
        try:
            link = FleetLink(urls, str(recorder.tlog_path), allowed_sysids=set(own), on_event=link_event,
                             # --speedup is the first guess of the clock rate with --connect too: at 1 s wall
                             # before the rate is measured, a sped-up SITL's GCS failsafe (5 vehicle s) would fire
                             # during the parameter reads and send the fleet to RTL
                             heartbeat_period_s=heartbeat_period_s(opts.speedup),
                             course_rate_clock="vehicle", signing_key=key, forward=opts.forward)
            link.start()
            recorder.event("link_signing", signed=key is not None)
        except ValueError as exc:          # a bad --connect (URL, device, baud): the message names it and the fix
            raise SetupError(str(exc)) from None
        except OSError as exc:             # a --forward that cannot be opened
            if not opts.forward:
                raise
            raise SetupError(str(exc)) from None
        if link.forwarder is not None:
            recorder.event("forward_started", urls=link.forwarder.urls)
        station = GroundStation(setup, link, recorder.event, opts.duration_s,
                                clock_rate_hint=opts.speedup,
                                watchdog_wall_s=opts.watchdog_wall_s,
                                engage_timeout_wall_s=opts.engage_timeout_wall_s, history=History(setup.sysids))
        if opts.shard is not None:
            bus = _start_bus(setup, station, opts, recorder)
        checkpoint = Checkpoint(setup, station, opts, recorder, wall0)
        if opts.web is not None:
            web = _start_web(setup, station, opts, recorder)
        if link.forwarder is not None:
            link.forwarder.commanded = station.supervisor.commanded
        if opts.shard is None and (opts.zenoh_listen or opts.zenoh_connect):   # the fleet's state for a standby
            publisher = _start_publisher(setup, station, opts, recorder)
        if stop_event.is_set():
            raise KeyboardInterrupt
        seen = _wait_vehicles(link, own, opts.wait_vehicles_wall_s, stop_event)
        if not seen:
            raise SetupError(nobody_heard(link, own, opts.wait_vehicles_wall_s, urls))
        station.set_failsafe, station.no_failsafe_ok = opts.set_failsafe, opts.no_failsafe_ok
        station.audit_sink = lambda st: _write_json(recorder.run_dir / "audit.json", st.audit_report())
        station.prepare(wait_wall_s=1.0)
        _print_audit(station, opts)
        if station.audits and not any(not a.blocking(opts.no_failsafe_ok) for a in station.audits.values()) \
                and len(station.audits) == len(own):
            raise SetupError("no aircraft passed the preflight audit (audit.json): "
                             + "; ".join(f"sysid {a.sysid}: {a.blocking(opts.no_failsafe_ok)[0].message}"
                                         for a in station.audits.values()))
        watcher = threading.Thread(target=_forward_stop, args=(stop_event, station), daemon=True)
        watcher.start()
        station.wall_start_s = time.monotonic()
        teardown.set()            # aircraft may be engaged from here on: no KeyboardInterrupt any more
        with LiveStatus(station, opts.duration_s, enabled=opts.status, title=setup.name), \
                ProgressLine(station, opts.duration_s, enabled=opts.progress):
            station.run()
        if station.fatal:
            exit_code = 1
    except KeyboardInterrupt:
        recorder.event("interrupted", phase="flight" if teardown.is_set() else "startup")
    except SetupError as exc:             # the user's to fix: the message, no traceback
        log.error("%s", exc)
        fatal = f"SetupError: {exc}"
        recorder.event("fatal", error=fatal)
        exit_code = 2
    except Exception as exc:
        log.exception("flight failed")
        fatal = f"{type(exc).__name__}: {exc}"
        recorder.event("fatal", error=fatal)
        exit_code = 1
    finally:
        teardown.set()
        try:
            if station is not None:
                station.release_all("fatal" if fatal else "exit")   # once: a no-op after the loop's own release
                station.wait_released()
                if station.remote is not None:      # the others: these aircraft are no longer commanded
                    station.remote.publish_released(station)
            if publisher is not None:        # after the hand-back: a standby then takes nothing over
                publisher.close()
            if checkpoint is not None:
                checkpoint.stop()
            if web is not None:
                web.stop()
            if sitl is not None and sitl.log_failed:
                recorder.record_failure("sitl.log", sitl.log_failed)
            _write_run_folder(setup, station, opts, recorder, time.monotonic() - wall0, fatal)
        finally:
            try:
                if bus is not None:
                    bus.close()
                if link is not None:
                    link.close()
            finally:
                if sitl is not None:
                    code = sitl.stop()
                    recorder.event("sitl_stopped", exit_code=code)
    return exit_code


def _start_bus(setup: ControlSetup, station, opts: FlightOptions, recorder):
    """The state bus (link/bus.py) and the station's remote rows (station/shard.py); a bad endpoint or a port that
    cannot be listened on is a SetupError, before any engagement."""
    try:
        from dscvf_gcs.link.bus import StateBus
        from dscvf_gcs.station.shard import RemoteFleet
    except ImportError as exc:
        raise SetupError(f"--shard needs eclipse-zenoh ({exc}). Fix: pip install 'dscvf-gcs[zenoh]'") from None
    try:
        bus = StateBus(setup.name, opts.shard.index, listen=opts.zenoh_listen, connect=opts.zenoh_connect,
                       on_event=recorder.event).open()
    except ValueError as exc:
        raise SetupError(str(exc)) from None
    except Exception as exc:              # zenoh's own error (an endpoint in use, an unreachable interface)
        raise SetupError(f"--zenoh/--zenoh-listen: the state bus did not open: {exc}. Fix: give a free port "
                         "(--zenoh-listen tcp/127.0.0.1:PORT) and peers that exist") from None
    station.remote = RemoteFleet(setup, opts.shard, bus, on_event=recorder.event)
    recorder.event("bus_started", shard=opts.shard.label, own_sysids=station.remote.own_sysids,
                   listen=opts.zenoh_listen, connect=opts.zenoh_connect,
                   interest_range_m=round(station.remote.range_m, 1))
    return bus


def _start_publisher(setup: ControlSetup, station, opts: FlightOptions, recorder):
    """The fleet's state on the bus for a hot standby (station/standby.py); a bus that cannot be opened is a
    SetupError, before any engagement."""
    from dscvf_gcs.station.standby import PrimaryPublisher
    try:
        publisher = PrimaryPublisher(setup, opts.zenoh_listen, opts.zenoh_connect, on_event=recorder.event).open()
    except ImportError:
        raise SetupError("--zenoh needs Zenoh. Fix: pip install 'dscvf-gcs[zenoh]'") from None
    except Exception as exc:
        raise SetupError(f"--zenoh-listen/--zenoh: the bus cannot be opened ({type(exc).__name__}: {exc}). Fix: "
                         "give a free local endpoint, e.g. --zenoh-listen tcp/0.0.0.0:7447") from None
    publisher.attach(station)
    recorder.event("bus_started", listen=opts.zenoh_listen, connect=opts.zenoh_connect, role="primary")
    return publisher


def _start_web(setup: ControlSetup, station, opts: FlightOptions, recorder):
    """The web map's server on its own thread, fed by the loop's snapshot hook (web/live.py); its address is
    printed and recorded (`web_started`). A port that cannot be served is a SetupError, before any engagement."""
    import sys

    try:
        from dscvf_gcs.web.live import LiveSource
        from dscvf_gcs.web.server import WebServer, exposure_warning
        from dscvf_gcs.web.snapshot import mission_view
    except ImportError as exc:
        raise SetupError(f"--web needs aiohttp ({exc}). Fix: pip install 'dscvf-gcs[web]'") from None
    host, port = opts.web
    source = LiveSource(mission_view(setup), recorder.run_dir)
    server = WebServer(source, host, port, tiles_url=opts.web_tiles)
    try:
        server.start()
    except OSError as exc:
        raise SetupError(str(exc)) from None
    station.snapshot_sink = source.hook
    warning = exposure_warning(host, server.port)
    if warning:
        print(warning, file=sys.stderr, flush=True)
    print(f"dscvf-gcs: web map on {server.url}", file=sys.stderr, flush=True)
    recorder.event("web_started", url=server.url, host=host, port=server.port, exposed=warning is not None)
    return server


class Checkpoint:
    """The run folder kept usable during the flight, on a thread of its own (off the control loop): summary.json
    (`"complete": false`) and history.npz every CHECKPOINT_WALL_S (less often as they grow), both replaced
    atomically, and the count of the events the recorder held back. A SIGKILL leaves the last few seconds; a
    checkpoint that fails is skipped."""

    def __init__(self, setup: ControlSetup, station, opts: FlightOptions, recorder, wall0_s: float):
        self.setup, self.station, self.opts, self.recorder, self.wall0_s = setup, station, opts, recorder, wall0_s
        self.written = 0              # partial summaries written
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="run-folder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        due_s = {"summary": 0.0, "history": 0.0}
        while not self._stop.wait(CHECKPOINT_WALL_S):
            try:
                self.recorder.report_suppressed()
                # the history first: a summary on disk has its history beside it, as fresh or fresher
                if self.station.history is not None and self.station.history.t_s \
                        and time.monotonic() >= due_s["history"] and not self.recorder.file_failed("history.npz"):
                    due_s["history"] = self._timed(lambda: self.recorder.write_history(self.station.history))
                if time.monotonic() >= due_s["summary"]:
                    due_s["summary"] = self._timed(self._write_summary)
            except Exception as exc:   # a summary built while the loop changes what it reads: the next one
                self.recorder.event("checkpoint_failed", error=f"{type(exc).__name__}: {exc}")

    def _timed(self, write) -> float:
        """write(); when the next one is due (its cost at most CHECKPOINT_COST_FRACTION of the wall time)."""
        t0 = time.monotonic()
        write()
        cost_s = time.monotonic() - t0
        return time.monotonic() + cost_s / CHECKPOINT_COST_FRACTION

    def _write_summary(self) -> None:
        summary = partial_summary(self.setup, self.station, self.opts, self.recorder, time.monotonic() - self.wall0_s)
        if self.recorder.write_summary(summary, final=False) is not None:
            self.written += 1

    def stop(self, timeout_wall_s: float = 10.0) -> None:
        self._stop.set()
        self._thread.join(timeout=timeout_wall_s)


def partial_summary(setup: ControlSetup, station, opts: FlightOptions, recorder, wall_time_s: float) -> dict:
    """summary.json during the flight: the full keys so far, `"complete": false`."""
    summary = build_summary(setup, station, opts, wall_time_s)
    _add_shard(summary, station)
    summary.update(recorder.recording_status())
    summary.update(complete=False, written_wall_s=round(wall_time_s, 3))
    return summary


def _add_shard(summary: dict, station) -> None:
    """summary.json's `shard` and each remote aircraft's `owner_shard` (its figures are its owner's to report)."""
    remote = getattr(station, "remote", None)
    if remote is None:
        return
    summary["shard"] = remote.summary()
    owner = dict(zip(remote.setup.sysids, (int(k) for k in remote.owner)))
    for entry in summary.get("aircraft", []):
        entry["owner_shard"] = owner.get(entry.get("sysid"))


class SetupError(Exception):
    """A problem with what the user asked for (e.g. a --connect URL), found before any aircraft is engaged."""


def _write_run_folder(setup: ControlSetup, station, opts: FlightOptions, recorder, wall_time_s: float,
                      fatal: str | None) -> None:
    """summary.json (always: a short one when the flight never started or the full one cannot be built), then
    history.npz and the plots; each part on its own, so one failure never loses the others."""
    from dscvf_gcs.recorder import write_plots

    summary = None
    if station is not None:
        try:
            summary = build_summary(setup, station, opts, wall_time_s)
            _add_shard(summary, station)
            if fatal and not summary.get("fatal"):
                summary["fatal"], summary["stop_reason"] = fatal, summary.get("stop_reason") or "fatal"
            summary["stop_reason"] = summary.get("stop_reason") or "interrupted"   # stopped before it flew
        except Exception as exc:
            log.exception("summary failed")
            recorder.event("summary_failed", error=f"{type(exc).__name__}: {exc}")
            fatal = fatal or f"summary failed: {type(exc).__name__}: {exc}"
    if station is not None and station.history is not None and station.history.t_s:
        recorder.write_history(station.history)        # before the summary: it reports a failure of this too
    if summary is None:
        write_short_summary(setup, opts, recorder, wall_time_s, fatal, station)
    else:
        _add_audit(summary, station)
        if opts.plots and station.history is not None:
            from dscvf_gcs.recorder import gamma_plot_note
            note = gamma_plot_note(station.history)
            summary["plots"] = {"gamma_png": note or "written"}
            if note:
                recorder.event("plot_skipped", plot="gamma.png", reason=note)
        summary.update(recorder.recording_status())
        summary.update(complete=True, written_wall_s=round(wall_time_s, 3))
        recorder.write_summary(summary)
    if station is None or station.history is None:
        return
    try:
        if opts.plots:
            write_plots(recorder.plots_dir, station.history, _path_points(setup), setup.obstacle_center_m,
                        setup.obstacle_radius_m,
                        setup.options.k_s * setup.obstacle_radius_m + max(a.safety_radius_m for a in setup.aircraft))
    except Exception as exc:   # the plots are a convenience: the summary is already written
        recorder.event("plots_failed", error=f"{type(exc).__name__}: {exc}")
        if isinstance(exc, OSError):
            recorder.record_failure("plots", exc)


def write_short_summary(setup: ControlSetup, opts: FlightOptions, recorder, wall_time_s: float, fatal: str | None,
                        station=None) -> None:
    """summary.json's short form: a flight that never started, or whose full summary cannot be built."""
    summary = {"mission": setup.name, "sim_time_s": station.t_ctrl_s if station is not None else 0.0,
               "wall_time_s": wall_time_s, "speedup": opts.speedup,
               "control_rate_hz": {"target": setup.rate_hz, "achieved": 0.0}, "aircraft": [], "fleet": {},
               "stop_reason": ((station.stop_reason if station is not None else None)
                               or ("fatal" if fatal else "interrupted")),
               "fatal": fatal or (station.fatal if station is not None else None), "command": setup.command,
               "connect": list(opts.connect) or "embedded"}
    if station is not None:
        _add_audit(summary, station)
    summary.update(recorder.recording_status())
    summary.update(complete=True, written_wall_s=round(wall_time_s, 3))
    recorder.write_summary(summary)


def _write_json(path, data: dict) -> None:
    """Written whole, then renamed over the old one: a reader never sees half a file."""
    import json
    import os

    from dscvf_gcs.recorder import json_safe
    tmp = path.with_suffix(".json.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        json.dump(json_safe(data), fh, indent=2)
    os.replace(tmp, path)


def _print_audit(station: GroundStation, opts: FlightOptions) -> None:
    """The audit on the console: the table with --connect, a brief form for the embedded rig, nothing with -q (the
    refusals are logged as errors either way)."""
    from dscvf_gcs.station import audit
    rows = [station.audits[s] for s in station.sysids if s in station.audits]
    if opts.audit_print == "none" or not rows:
        return
    text = (audit.format_table(rows, opts.no_failsafe_ok) if opts.audit_print == "table"
            else audit.brief(rows, opts.no_failsafe_ok))
    print(text, flush=True)


def _add_audit(summary: dict, station) -> None:
    """summary.json's `audit` (the options, what was refused, overridden, set and warned) and each aircraft's
    `audit` verdict."""
    audits = getattr(station, "audits", {})
    if not audits:
        return
    ok = station.no_failsafe_ok
    summary["audit"] = {
        "file": "audit.json", "set_failsafe": bool(station.set_failsafe), "no_failsafe_ok": bool(ok),
        "verdicts": {str(s): audits[s].verdict(ok) for s in sorted(audits)},
        "refused": sorted(s for s, a in audits.items() if a.blocking(ok)),
        "overridden": sorted(s for s, a in audits.items() if a.overridden),
        "failsafe_set": {str(s): audits[s].failsafe_set for s in sorted(audits) if audits[s].failsafe_set},
        "warnings": [f"sysid {a.sysid}: {'engaged despite: ' if c.verdict == 'refuse' else ''}{c.message}"
                     for a in audits.values() for c in (a.refusals() if a.overridden else []) + a.warnings()
                     if c.message and c.message != "not heard"],
    }
    for entry in summary.get("aircraft", []):
        a = audits.get(entry.get("sysid"))
        entry["audit"] = a.verdict(ok) if a is not None else "not audited"


def _wait_vehicles(link, sysids, timeout_wall_s: float, stop_event: threading.Event) -> set[int]:
    """wait_for_vehicles in short slices so Ctrl-C is honoured while waiting."""
    deadline = time.monotonic() + timeout_wall_s
    seen: set[int] = set()
    while time.monotonic() < deadline and not stop_event.is_set():
        seen = link.wait_for_vehicles(set(sysids), min(0.5, max(0.0, deadline - time.monotonic())))
        if seen == set(sysids):
            break
    if stop_event.is_set():
        raise KeyboardInterrupt
    return seen


def _forward_stop(stop_event: threading.Event, station: GroundStation) -> None:
    while not station.stop_event.is_set():
        if stop_event.wait(0.1):
            station.request_stop("sigint")
            return


def _path_points(setup: ControlSetup) -> list[np.ndarray]:
    pts = []
    for path in setup.paths:
        try:
            pts.append(path.f(path.sample_w(1000)))
        except ValueError:            # open path without a range: skip its drawing
            continue
    return pts
