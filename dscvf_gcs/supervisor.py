"""Supervision of each aircraft: engage, take-over, stale telemetry, release; and the watchdog.

One small state machine per sysid, fed with link snapshots (VehicleTrack) by the control loop:

    WAITING --eligible--> ENGAGING --GUIDED confirmed--> ENGAGED <--telemetry back-- STALE
       ^                     |  (ACK + heartbeat)          |  \\--telemetry stops----^
       +------ failed -------+                             +--mode changed, not by us--> TAKEN_OVER (never again)
    any commanded state --release--> RELEASING --> RELEASED (final mode recorded)
    STALE for release_stale_after_s --> RELEASING (LOITER sent blind: a heading setpoint never times out)
    ENGAGED / STALE, sysid found duplicate --> RELEASING (never steered again, handed back at once)

Only ENGAGED aircraft are commanded. A take-over is final: an aircraft whose mode was changed away from the
guided mode by someone else (pilot, fence, RC failsafe) is never commanded again, even if it later shows the
guided mode again - a ground station must not take an aircraft back from its pilot silently (restart the GCS to
fly it again). Aircraft are engaged only from ENGAGE_FROM_MODES, never once the release has begun. The guided
mode is the dialect's (GUIDED on ArduPlane, OFFBOARD on PX4), recorded when the engagement is confirmed.
Decisions are pure functions of the snapshot and the clocks, so they are unit
tested without a link; the blocking MAVLink transactions (set_mode) are run by the service in worker threads.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from enum import Enum
from typing import Callable

from dscvf_gcs.link.registry import OTHER_GCS_LISTEN_S

GUIDED = "GUIDED"
GUIDED_MODES = (GUIDED, "OFFBOARD", "AUTO.GUIDED_COURSE")   # a GCS steers it: ArduPilot; PX4's two (px4.py)
RELEASE_MODE = "LOITER"
# Modes an aircraft is engaged from: autonomous flight the operator handed over (ArduPlane; PX4 names). Never from
# a pilot's mode (MANUAL, FBWA, ...: someone is flying it), a failsafe or landing mode (RTL, QLAND, AUTO.RTL, ...)
# or a take-off: the GCS must not override any of them.
ENGAGE_FROM_MODES = ("LOITER", "CIRCLE", "AUTO", "GUIDED", "AUTO.LOITER", "AUTO.MISSION", "OFFBOARD",
                     "AUTO.GUIDED_COURSE")


class State(str, Enum):
    WAITING = "waiting"          # not (yet) eligible: on the ground, disarmed, slow, or not heard
    ENGAGING = "engaging"        # GUIDED requested, waiting for ACK + heartbeat
    ENGAGED = "engaged"          # commanded by the DSCVF loop
    STALE = "stale"              # engaged, but telemetry stopped: w frozen, a growing disc for the others
    TAKEN_OVER = "taken_over"    # the mode changed away from GUIDED not by us: never commanded again
    RELEASING = "releasing"      # LOITER requested
    RELEASED = "released"        # handed back (LOITER confirmed, or the attempt failed: see the event)
    FAILED = "failed"            # engagement failed too often: left alone

    @property
    def commanded(self) -> bool:
        return self is State.ENGAGED


# A state the GCS is responsible for handing back at the end.
HANDBACK_STATES = (State.ENGAGING, State.ENGAGED, State.STALE)


@dataclass(frozen=True)
class SupervisionLimits:
    """Thresholds of eligibility and staleness (vehicle seconds unless named _wall_s)."""
    min_alt_rel_m: float = 20.0           # airborne: relative altitude above this
    stale_after_s: float = 1.5            # no new position for this long (vehicle time) ...
    stale_min_wall_s: float = 0.3         # ... and at least this long in wall time (a busy 2-core machine
                                          # delays the receiver thread). Short: on a 10x clock 1 s wall was
                                          # 10 vehicle s of steering a dead-reckoned guess; a
                                          # false alarm only holds w and models the aircraft as silent.py's disc
    engage_retry_wall_s: float = 2.0
    engage_attempts: int = 3
    release_stale_after_s: float = 30.0   # stale this long (vehicle time): hand it back (LOITER), never again ...
    release_stale_min_wall_s: float = 5.0  # ... and at least this long in wall time


@dataclass
class Aircraft:
    """Supervision record of one sysid."""
    sysid: int
    min_airspeed_mps: float
    state: State = State.WAITING
    reason: str = ""
    engage_attempts: int = 0
    next_attempt_wall_s: float = 0.0
    engaged_wall_s: float | None = None
    final_mode: str | None = None
    release_result: str | None = None
    guided_mode: str = GUIDED            # the mode the heartbeat shows while the GCS commands it (dialect's)
    stale_since_wall_s: float = 0.0      # when its telemetry was declared lost (a resume needs a heartbeat after it)
    guided_heartbeat_wall_s: float = -math.inf   # the heartbeat that confirmed the engagement (link clock)


def eligibility(track, min_airspeed_mps: float, limits: SupervisionLimits, wall_now_s: float | None = None) -> str:
    """'' when the aircraft may be engaged, else the reason it may not (never arm or take off anything). wall_now_s
    (the link's time.time() clock): a sysid another source claimed this recently is not engaged (registry.py)."""
    if track is None:
        return "not heard"
    if track.duplicate:
        return f"duplicate sysid ({track.duplicate_reason})"
    rival = track.rival_claim(wall_now_s) if wall_now_s is not None and hasattr(track, "rival_claim") else ""
    if rival:
        return (f"duplicate sysid: another vehicle claims it from {rival}; give one of them a new sysid "
                "(SYSID_THISMAV, MAV_SYSID on ArduPilot 4.7) or remove the other source")
    other = (track.other_gcs_on_link(wall_now_s)
             if wall_now_s is not None and hasattr(track, "other_gcs_on_link") else "")
    if other and track.mode in GUIDED_MODES:
        return (f"already in {track.mode} with another ground station ({other}) on its link: it may be flying it; "
                "stop that GCS (or put the aircraft in LOITER) before this one engages it")
    if (wall_now_s is not None and track.mode in GUIDED_MODES
            and wall_now_s - getattr(track, "first_seen_wall_s", -math.inf) < OTHER_GCS_LISTEN_S):
        return f"already in {track.mode}: listening {OTHER_GCS_LISTEN_S:g} s for another ground station first"
    if not track.armed:
        return "disarmed"
    if track.mode not in ENGAGE_FROM_MODES:
        return f"mode {track.mode or 'unknown'} (engaged only from {', '.join(ENGAGE_FROM_MODES)})"
    if track.time_boot_ms is None or not math.isfinite(track.alt_rel_m):
        return "no position yet"
    if track.alt_rel_m <= limits.min_alt_rel_m:
        return f"not airborne (alt_rel {track.alt_rel_m:.1f} m <= {limits.min_alt_rel_m:.0f} m)"
    if not (track.airspeed_mps > min_airspeed_mps):
        return f"airspeed {track.airspeed_mps:.1f} m/s <= min {min_airspeed_mps:.1f} m/s"
    return ""


def telemetry_age_s(track, wall_now_s: float, clock_rate: float) -> tuple[float, float]:
    """(vehicle-time age, wall age) of the latest position."""
    wall_age = max(0.0, wall_now_s - track.last_position_wall_s)
    return wall_age * clock_rate, wall_age


def is_stale(track, wall_now_s: float, clock_rate: float, limits: SupervisionLimits) -> bool:
    age_s, wall_age_s = telemetry_age_s(track, wall_now_s, clock_rate)
    return age_s > limits.stale_after_s and wall_age_s > limits.stale_min_wall_s


class Supervisor:
    """The per-aircraft state machines. `on_event(kind, **fields)` records what happened."""

    def __init__(self, min_airspeed_mps: dict[int, float], limits: SupervisionLimits,
                 on_event: Callable[..., None]):
        self.limits = limits
        self.aircraft = {s: Aircraft(sysid=s, min_airspeed_mps=v) for s, v in min_airspeed_mps.items()}
        self._on_event = on_event
        self._lock = threading.RLock()
        self.failsafe_events = 0
        self.releasing = False           # set by begin_release: nothing is engaged afterwards
        self._pending_release: list[int] = []

    # -- queries -------------------------------------------------------------------------------------------------
    def state(self, sysid: int) -> State:
        return self.aircraft[sysid].state

    def commanded(self, sysid: int) -> bool:
        return self.aircraft[sysid].state.commanded

    def any_engaged_ever(self) -> bool:
        return any(a.engaged_wall_s is not None for a in self.aircraft.values())

    # -- transitions from telemetry ------------------------------------------------------------------------------
    def update(self, sysid: int, track, wall_now_s: float, clock_rate: float, hold: str = "") -> bool:
        """Advance one aircraft's machine from its snapshot; True when it should be engaged now (the caller then
        runs the GUIDED transaction and reports with `engage_result`). hold: a reason not to engage yet (the
        caller's engage gate, e.g. too close to a tower to take over safely); it keeps the aircraft WAITING."""
        with self._lock:
            a = self.aircraft[sysid]
            if a.state is State.WAITING:
                return self._maybe_engage(a, track, wall_now_s, hold)
            if a.state in (State.ENGAGED, State.STALE) and track is not None:
                if getattr(track, "last_heartbeat_wall_s", math.inf) < a.guided_heartbeat_wall_s:
                    # a snapshot taken before the engagement was confirmed (the GUIDED transaction runs on a
                    # worker thread): its mode is the one we changed, not a pilot's (SITL: 1 run in 60 read
                    # the LOITER before our GUIDED as a take-over, 1 ms after the engagement)
                    return False
                if getattr(track, "duplicate", False):
                    # two aircraft behind one sysid (registry.py): neither may be steered; hand it back at once
                    a.state = State.RELEASING
                    a.reason = f"duplicate sysid ({track.duplicate_reason})"
                    self._pending_release.append(sysid)
                    self.failsafe_events += 1
                    self._on_event("duplicate_release", sysid=sysid, reason=track.duplicate_reason)
                    return False
                if track.mode != a.guided_mode:
                    self._taken_over(a, track)
                    return False
                stale = is_stale(track, wall_now_s, clock_rate, self.limits)
                if a.state is State.ENGAGED and stale:
                    a.state = State.STALE
                    a.stale_since_wall_s = wall_now_s
                    self.failsafe_events += 1
                    age_s, wall_age_s = telemetry_age_s(track, wall_now_s, clock_rate)
                    self._on_event("telemetry_lost", sysid=sysid, age_s=round(age_s, 2),
                                   wall_age_s=round(wall_age_s, 2))
                elif (a.state is State.STALE and not stale
                      and getattr(track, "last_heartbeat_wall_s", math.inf) > a.stale_since_wall_s):
                    # heard again, and its mode is known again: a position alone may come before the heartbeat
                    # that shows its failsafe's RTL (SITL, link cut both ways: 0.9 vehicle s of refused commands)
                    a.state = State.ENGAGED
                    self._on_event("telemetry_resumed", sysid=sysid)
                elif a.state is State.STALE and self._stale_too_long(track, wall_now_s, clock_rate):
                    # its last heading setpoint never times out: it would fly straight on for ever
                    a.state = State.RELEASING
                    self._pending_release.append(sysid)
                    age_s, wall_age_s = telemetry_age_s(track, wall_now_s, clock_rate)
                    self._on_event("stale_release", sysid=sysid, age_s=round(age_s, 2),
                                   wall_age_s=round(wall_age_s, 2))
            return False

    def _stale_too_long(self, track, wall_now_s: float, clock_rate: float) -> bool:
        age_s, wall_age_s = telemetry_age_s(track, wall_now_s, clock_rate)
        return age_s > self.limits.release_stale_after_s and wall_age_s > self.limits.release_stale_min_wall_s

    def take_pending_releases(self) -> list[int]:
        """Sysids moved to RELEASING by `update` (telemetry lost too long); the caller runs their release."""
        with self._lock:
            out, self._pending_release = self._pending_release, []
            return out

    def _maybe_engage(self, a: Aircraft, track, wall_now_s: float, hold: str = "") -> bool:
        why_not = eligibility(track, a.min_airspeed_mps, self.limits, wall_now_s) or hold
        if why_not != a.reason:
            if hold and why_not == hold:
                self._on_event("engage_deferred", sysid=a.sysid, reason=hold)
            a.reason = why_not
        if why_not or wall_now_s < a.next_attempt_wall_s or self.releasing:
            return False
        a.state = State.ENGAGING
        a.engage_attempts += 1
        self._on_event("engage_requested", sysid=a.sysid, attempt=a.engage_attempts,
                       mode_before=getattr(track, "mode", None))
        return True

    def _taken_over(self, a: Aircraft, track) -> None:
        a.state = State.TAKEN_OVER
        a.reason = f"mode changed to {track.mode} (not by the GCS)"
        a.final_mode = track.mode
        self.failsafe_events += 1
        self._on_event("takeover", sysid=a.sysid, mode=track.mode, custom_mode=getattr(track, "custom_mode", None))

    def engage_result(self, sysid: int, ok: bool, detail: str, wall_now_s: float | None = None,
                      guided_mode: str | None = None, heartbeat_wall_s: float | None = None) -> None:
        """Outcome of the GUIDED transaction (confirmed by ACK and heartbeat); guided_mode: the mode name the
        heartbeat shows while guided (the dialect's: GUIDED on ArduPlane, OFFBOARD on PX4); heartbeat_wall_s: the
        link's stamp of the heartbeat that showed it - an older snapshot says nothing about the mode since."""
        wall_now_s = time.monotonic() if wall_now_s is None else wall_now_s
        with self._lock:
            a = self.aircraft[sysid]
            if a.state is not State.ENGAGING:     # released meanwhile
                return
            if ok:
                a.state = State.ENGAGED
                a.guided_mode = guided_mode or a.guided_mode
                a.engaged_wall_s = wall_now_s
                if heartbeat_wall_s is not None:
                    a.guided_heartbeat_wall_s = heartbeat_wall_s
                a.reason = ""
                self._on_event("engage", sysid=sysid, result=detail, attempt=a.engage_attempts)
                return
            a.reason = f"GUIDED not confirmed: {detail}"
            self._on_event("engage_failed", sysid=sysid, result=detail, attempt=a.engage_attempts)
            if a.engage_attempts >= self.limits.engage_attempts:
                a.state = State.FAILED
            else:
                a.state = State.WAITING
                a.next_attempt_wall_s = wall_now_s + self.limits.engage_retry_wall_s

    def refuse(self, sysid: int, reason: str) -> None:
        """Never engage this aircraft (the preflight audit refused it, station/audit.py): FAILED, left alone."""
        with self._lock:
            a = self.aircraft[sysid]
            if a.state not in (State.WAITING, State.ENGAGING):
                return
            a.state = State.FAILED
            a.reason = f"preflight audit: {reason}"
        self._on_event("engage_refused", sysid=sysid, reason=reason)

    # -- release -------------------------------------------------------------------------------------------------
    def begin_release(self, also: list[int] | tuple = ()) -> list[int]:
        """Mark every aircraft the GCS is responsible for as RELEASING (and the WAITING / FAILED ones in `also`:
        an engagement that was not confirmed but went through); returns their sysids (once each)."""
        with self._lock:
            self.releasing = True
            sysids = [s for s, a in self.aircraft.items()
                      if a.state in HANDBACK_STATES or (s in also and a.state in (State.WAITING, State.FAILED))]
            for s in sysids:
                self.aircraft[s].state = State.RELEASING
            return sysids

    def release_result(self, sysid: int, ok: bool, detail: str, final_mode: str | None) -> None:
        with self._lock:
            a = self.aircraft[sysid]
            a.state = State.RELEASED
            a.release_result = detail
            a.final_mode = final_mode
        self._on_event("release", sysid=sysid, confirmed=bool(ok), result=detail, final_mode=final_mode)


class Watchdog:
    """Calls `on_stall()` once if `kick()` has not been called for more than `timeout_wall_s`."""

    def __init__(self, timeout_wall_s: float, on_stall: Callable[[float], None], poll_wall_s: float = 0.1):
        self.timeout_wall_s = float(timeout_wall_s)
        self._on_stall = on_stall
        self._poll_wall_s = poll_wall_s
        self._last_kick = time.monotonic()
        self._stop = threading.Event()
        self.tripped = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-watchdog", daemon=True)

    def start(self) -> "Watchdog":
        self._last_kick = time.monotonic()
        self._thread.start()
        return self

    def kick(self) -> None:
        self._last_kick = time.monotonic()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        while not self._stop.wait(self._poll_wall_s):
            silent_s = time.monotonic() - self._last_kick
            if silent_s > self.timeout_wall_s:
                self.tripped.set()
                self._on_stall(silent_s)
                return
