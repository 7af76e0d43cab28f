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

log = logging.getLogger("dscvf_gcs.station")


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


def run_mission(setup: ControlSetup, recorder, opts: FlightOptions, stop_event: threading.Event,
                teardown_event: threading.Event | None = None) -> int:
    """Fly one mission into the run folder; always releases, writes the summary, stops the embedded SITL.

    teardown_event (optional) is set from the start of the flight loop on: from then on a caller's signal handler
    must not raise KeyboardInterrupt (cli.py) - the hand-back, the run folder and the SITL stop are bounded and
    must not be cut short. Returns the exit code: 0 for a normal end (duration, Ctrl-C), 1 for a fatal error."""
    from dscvf_gcs.embedded_sitl import EmbeddedSitl
    from dscvf_gcs.link import FleetLink
    from dscvf_gcs.recorder import History
    from dscvf_gcs.status import LiveStatus

    wall0 = time.monotonic()
    teardown = teardown_event if teardown_event is not None else threading.Event()
    sitl = link = station = None
    exit_code = 0
    fatal = None

    def link_event(ev: dict) -> None:
        ev = dict(ev)
        kind = ev.pop("event", "link")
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
        urls = list(opts.connect)
        if not urls:
            sitl_args = list(opts.sitl_args) + (["--signing-key", str(opts.signing_key_path)] if key else [])
            sitl = EmbeddedSitl(opts.mission_path, speedup=opts.speedup, extra_args=sitl_args,
                                log_path=recorder.run_dir / "sitl.log")
            urls = sitl.start()
            recorder.event("sitl_started", urls=urls, ready_line=sitl.ready_line, pid=sitl.proc.pid)
        try:
            link = FleetLink(urls, str(recorder.tlog_path), allowed_sysids=set(setup.sysids), on_event=link_event,
                             # --speedup is the first guess of the clock rate with --connect too: at 1 s wall
                             # before the rate is measured, a sped-up SITL's GCS failsafe (5 vehicle s) would fire
                             # during the parameter reads and send the fleet to RTL
                             heartbeat_period_s=heartbeat_period_s(opts.speedup),
                             course_rate_clock="vehicle", signing_key=key)
            link.start()
            recorder.event("link_signing", signed=key is not None)
        except ValueError as exc:          # a bad --connect (URL, device, baud): the message names it and the fix
            raise SetupError(str(exc)) from None
        station = GroundStation(setup, link, recorder.event, opts.duration_s,
                                clock_rate_hint=opts.speedup,
                                watchdog_wall_s=opts.watchdog_wall_s,
                                engage_timeout_wall_s=opts.engage_timeout_wall_s, history=History(setup.sysids))
        if stop_event.is_set():
            raise KeyboardInterrupt
        seen = _wait_vehicles(link, setup.sysids, opts.wait_vehicles_wall_s, stop_event)
        if not seen:
            raise RuntimeError(f"no vehicle of the mission (sysids {setup.sysids}) was heard within "
                               f"{opts.wait_vehicles_wall_s:.0f} s on {urls}. Fix: check --connect and the "
                               "vehicles' SYSID_THISMAV")
        station.set_failsafe, station.no_failsafe_ok = opts.set_failsafe, opts.no_failsafe_ok
        station.audit_sink = lambda st: _write_json(recorder.run_dir / "audit.json", st.audit_report())
        station.prepare(wait_wall_s=1.0)
        _print_audit(station, opts)
        if station.audits and not any(not a.blocking(opts.no_failsafe_ok) for a in station.audits.values()) \
                and len(station.audits) == len(setup.sysids):
            raise SetupError("no aircraft passed the preflight audit (audit.json): "
                             + "; ".join(f"sysid {a.sysid}: {a.blocking(opts.no_failsafe_ok)[0].message}"
                                         for a in station.audits.values()))
        watcher = threading.Thread(target=_forward_stop, args=(stop_event, station), daemon=True)
        watcher.start()
        station.wall_start_s = time.monotonic()
        teardown.set()            # aircraft may be engaged from here on: no KeyboardInterrupt any more
        with LiveStatus(station, opts.duration_s, enabled=opts.status, title=setup.name):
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
            _write_run_folder(setup, station, opts, recorder, time.monotonic() - wall0, fatal)
        finally:
            try:
                if link is not None:
                    link.close()
            finally:
                if sitl is not None:
                    code = sitl.stop()
                    recorder.event("sitl_stopped", exit_code=code)
    return exit_code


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
            if fatal and not summary.get("fatal"):
                summary["fatal"], summary["stop_reason"] = fatal, summary.get("stop_reason") or "fatal"
        except Exception as exc:
            log.exception("summary failed")
            recorder.event("summary_failed", error=f"{type(exc).__name__}: {exc}")
            fatal = fatal or f"summary failed: {type(exc).__name__}: {exc}"
    if summary is None:
        summary = {"mission": setup.name, "sim_time_s": station.t_ctrl_s if station is not None else 0.0,
                   "wall_time_s": wall_time_s, "speedup": opts.speedup,
                   "control_rate_hz": {"target": setup.rate_hz, "achieved": 0.0}, "aircraft": [], "fleet": {},
                   "stop_reason": ((station.stop_reason if station is not None else None)
                                   or ("fatal" if fatal else "interrupted")),
                   "fatal": fatal or (station.fatal if station is not None else None), "command": setup.command,
                   "connect": list(opts.connect) or "embedded"}
    if station is not None:
        _add_audit(summary, station)
    recorder.write_summary(summary)
    if station is None or station.history is None:
        return
    try:
        if station.history.t_s:
            station.history.save(recorder.run_dir / "history.npz")
        if opts.plots:
            write_plots(recorder.plots_dir, station.history, _path_points(setup), setup.obstacle_center_m,
                        setup.obstacle_radius_m,
                        setup.options.k_s * setup.obstacle_radius_m + max(a.safety_radius_m for a in setup.aircraft))
    except Exception as exc:   # history and plots are a convenience: the summary is already written
        recorder.event("plots_failed", error=f"{type(exc).__name__}: {exc}")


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
