"""Hot standby (ARCHITECTURE.md "Hot standby"; docs/design/decisions/hot-standby.md).

    dscvf-gcs --mission FILE --connect URL ... --zenoh-listen tcp/0.0.0.0:7447          (the primary)
    dscvf-gcs --standby --mission FILE --connect URL ... --zenoh tcp/PRIMARY:7447       (the standby)

The primary publishes every aircraft's state on the state bus (link/bus.py) each control step (`PrimaryPublisher`,
a snapshot sink of the loop) and holds the liveliness token of shard 0. The standby follows: it opens its own links
to the aircraft MUTED (link/connection.py: every packet of a link passes `Connection.send`, which sends nothing while
muted: no GCS heartbeat, no stream or parameter request, no command), subscribes to every mission aircraft's state
and keeps the last two of each (w and its rate ẇ on the vehicle clock).

When the primary's token ends, the standby takes over once all of these hold (`takeover_verdict`):
- the token has been absent for TOKEN_ABSENT_WALL_S and no state of the primary arrived since it went (a token
  flapping back, or states still coming, is a live primary);
- no heartbeat of another ground station came over the standby's own links after the token went (where the links
  carry the primary's heartbeats — a shared radio network, a router — a partitioned primary still sending is seen).
Then it unmutes the links and builds a ground station (loop.py) that commands, without a mode change, exactly the
aircraft the primary was commanding (its last state `engaged`) that its own link shows in GUIDED now, with
w_i = the published w_i + ẇ_i·(its vehicle time now − the state's), the consensus going on from there; every other
aircraft (the pilot took it back, not engaged yet, released) is never commanded by the standby. From then on it is
the ground station: the normal stale, take-over, exit and LOITER hand-back rules apply. A primary that ends
normally publishes its aircraft as released before its token goes: the standby then takes nothing over.

The standby never commands while it sees the primary's token; what a partition of the bus alone (both alive,
both with links to the aircraft) can still do is in the decision record.
"""
from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from dscvf_gcs.link.bus import AircraftState, StateBus, mission_key
from dscvf_gcs.supervisor import GUIDED, State

log = logging.getLogger("dscvf_gcs.station.standby")

PRIMARY_SHARD = 0                 # the primary's token: shard 0 of a one-shard fleet
TOKEN_ABSENT_WALL_S = 0.15        # the token absent this long (and no state since) before a take-over
FOLLOW_POLL_WALL_S = 0.01         # the follower's loop period
PRIMARY_WAIT_WALL_S = 30.0        # the standby waits this long for a primary on the bus, then refuses to run
W_RATE_MAX_GAP_S = 2.0            # ẇ from two states at most this far apart (vehicle s); else w is held
HEARTBEAT_GRACE_S = 0.05          # a heartbeat arriving this soon after an instant may have been sent before it


def standby_token_key(mission: str) -> str:
    """The standby's own liveliness key: outside `shard/*`, so no shard counts it as one."""
    return f"dscvf/{mission_key(mission)}/standby/{os.getpid()}"


# ---------------------------------------------------------------- the primary's side
class PrimaryPublisher:
    """The primary's bus: a snapshot sink of the loop (loop.py `snapshot_sink`) publishing each aircraft's state once
    a step; `close()` publishes every aircraft as not engaged (a normal end) and withdraws the token."""

    def __init__(self, setup, listen: list[str], connect: list[str] | None = None, on_event=None):
        self.setup = setup
        self.bus = StateBus(setup.name, PRIMARY_SHARD, listen=listen, connect=connect, on_event=on_event)
        self.last: dict[int, AircraftState] = {}
        self.chained = None               # the sink it replaced (the web map's)

    def open(self) -> "PrimaryPublisher":
        self.bus.open()
        return self

    def attach(self, station) -> None:
        self.chained, station.snapshot_sink = station.snapshot_sink, self

    def __call__(self, station, pic, dec) -> None:
        if self.chained is not None:
            self.chained(station, pic, dec)
        for state in states_of_step(station, pic, dec):
            self.bus.publish(state)
            self.last[state.sysid] = state

    def close(self) -> None:
        try:
            for state in self.last.values():      # a normal end: the aircraft are handed back, not to be taken over
                state.engaged = False
                state.w = math.nan
                self.bus.publish(state)
        finally:
            self.bus.close()


def states_of_step(station, pic, dec) -> list[AircraftState]:
    """The bus states of one control step (link/bus.py's table), for every aircraft with a position."""
    out = []
    w_now = np.asarray(station.memory.w, dtype=float)
    for i, sysid in enumerate(station.sysids):
        tr = pic.tracks[i]
        if not pic.known[i] or tr is None:
            continue
        lv = station.live[i]
        engaged = bool(pic.controlled[i])
        course_sp = float(dec.course_setpoint_rad[i]) if dec is not None and engaged else math.nan
        out.append(AircraftState(
            sysid=int(sysid), shard=PRIMARY_SHARD, seq=0,
            vehicle_time_s=float(tr.time_boot_ms) * 1e-3 + float(pic.age_s[i]), stale_age_s=float(pic.age_s[i]),
            east_m=float(pic.pos_dr[i, 0]), north_m=float(pic.pos_dr[i, 1]), course_rad=float(pic.course_dr[i]),
            ground_speed_mps=float(pic.speed[i]), airspeed_mps=float(pic.airspeed[i]),
            turn_rate_rps=float(pic.turn_rate[i]), engaged=engaged, w=float(w_now[i]) if engaged else math.nan,
            w_star=float(station.w_star[i]) if engaged else math.nan,
            stale=bool(pic.stale[i]), roll_limit_deg=float(lv.roll_limit_deg),
            course_setpoint_rad=course_sp if math.isfinite(course_sp) else math.nan, mode=str(tr.mode or "")))
    return out


# ---------------------------------------------------------------- the standby's side
@dataclass
class Followed:
    """The primary's last two states of one aircraft (w and ẇ on the vehicle clock)."""
    last: AircraftState | None = None
    before: AircraftState | None = None
    received_wall_s: float = -math.inf      # time.time() of the last one's arrival

    def add(self, state: AircraftState, received_wall_s: float) -> None:
        if self.last is not None and state.seq == self.last.seq and state.shard == self.last.shard:
            return
        self.before, self.last, self.received_wall_s = self.last, state, received_wall_s

    def w_rate(self) -> float:
        """ẇ between the last two states (0 when not both engaged or too far apart)."""
        a, b = self.before, self.last
        if a is None or b is None or not (a.engaged and b.engaged):
            return 0.0
        dt = b.vehicle_time_s - a.vehicle_time_s
        if not 0.0 < dt <= W_RATE_MAX_GAP_S:
            return 0.0
        return (b.w - a.w) / dt

    def w_at(self, vehicle_time_s: float) -> float:
        """The published w carried to vehicle_time_s at ẇ (held when that time is not after the state's)."""
        s = self.last
        gap = vehicle_time_s - s.vehicle_time_s
        return float(s.w + self.w_rate() * min(max(gap, 0.0), W_RATE_MAX_GAP_S))


def takeover_verdict(token_alive: bool, token_lost_wall_s: float | None, last_state_wall_s: float,
                     other_gcs_wall_s: float, now_wall_s: float) -> str:
    """'' when the standby may take over now, else why not (one line). Times on the time.time() clock."""
    if token_alive or token_lost_wall_s is None:
        return "the primary's token is present"
    if now_wall_s - token_lost_wall_s < TOKEN_ABSENT_WALL_S:
        return f"the token has been gone {now_wall_s - token_lost_wall_s:.2f} s (< {TOKEN_ABSENT_WALL_S:g} s)"
    if now_wall_s - last_state_wall_s < TOKEN_ABSENT_WALL_S:
        return "states of the primary still arrive without its token (the primary lives)"
    if primary_heard_after(other_gcs_wall_s, token_lost_wall_s):
        return "another ground station's heartbeat came over our links after the token went (the primary lives)"
    return ""


def primary_heard_after(other_gcs_wall_s: float, since_wall_s: float) -> bool:
    """A heartbeat of another ground station (its session token not ours: link/registry.py) that arrived after
    since_wall_s, beyond what was already on its way (HEARTBEAT_GRACE_S)."""
    return other_gcs_wall_s > since_wall_s + HEARTBEAT_GRACE_S


class Follower:
    """The standby's view of the primary: its token, its aircraft's states (bus thread → `poll`)."""

    def __init__(self, bus: StateBus | None, sysids: list[int], shard: int = PRIMARY_SHARD):
        self.bus = bus
        self.sysids = list(sysids)
        self.shard = int(shard)          # the primary's token: 0 for a whole-fleet primary, K for shard K
        self.followed = {s: Followed() for s in self.sysids}
        self.token_lost_wall_s: float | None = None
        self.states_received = 0

    def on_shard(self, shard: int, alive: bool) -> None:      # Zenoh's thread
        if shard != self.shard:
            return
        if alive:
            self.token_lost_wall_s = None
        else:
            self.token_lost_wall_s = time.time()

    @property
    def token_alive(self) -> bool:
        return self.shard in self.bus.alive_shards

    def poll(self) -> None:
        for sysid in self.sysids:
            got = self.bus.latest(sysid)
            if got is not None and got.state.shard == self.shard:
                before = self.followed[sysid].last
                self.followed[sysid].add(got.state, got.received_wall_s)
                if self.followed[sysid].last is not before:
                    self.states_received += 1

    def ended_normally(self, now_wall_s: float) -> bool:
        """The token gone TOKEN_ABSENT_WALL_S with every followed aircraft last published not engaged: the primary
        handed them back (its normal end). Nothing is to be taken over whatever its links still carry (its last
        heartbeats can come after its token)."""
        lost = self.token_lost_wall_s
        return (lost is not None and not self.token_alive and now_wall_s - lost >= TOKEN_ABSENT_WALL_S
                and all(f.last is None or not f.last.engaged for f in self.followed.values())
                and any(f.last is not None for f in self.followed.values()))

    def last_state_wall_s(self) -> float:
        return max((f.received_wall_s for f in self.followed.values()), default=-math.inf)


def refuse_links(urls: list[str]) -> str:
    """Why these --connect URLs cannot be followed without sending ('' when they can)."""
    if not urls:
        return ("--standby needs its own links to the aircraft: give --connect URL for each (e.g. tcp:HOST:5760, "
                "or udpin:0.0.0.0:14551 where a router sends the fleet)")
    for url in urls:
        if url.startswith("udpout:"):
            return (f"--connect {url}: a udpout link hears its aircraft only after sending to it, and a standby "
                    "sends nothing while the primary lives. Fix: udpin:PORT where the router or radio sends the "
                    "fleet, or tcp:HOST:PORT")
    return ""


def seed_station(station, follower: Follower, on_event) -> dict:
    """Set the new ground station up as the primary left the fleet: the aircraft the primary commanded and that are
    in GUIDED on our link are ENGAGED with the published w carried on at ẇ; every other one is never commanded.
    Returns the take-over's record (the `standby_takeover` event's fields)."""
    engaged, left = [], {}
    w = np.asarray(station.memory.w, dtype=float).copy()
    for i, sysid in enumerate(station.sysids):
        if sysid not in follower.followed:        # another shard's aircraft: a remote row (station/shard.py)
            continue
        f = follower.followed[sysid]
        track = station._snapshot(sysid)
        a = station.supervisor.aircraft[sysid]
        why = ("no state from the primary" if f.last is None else
               "not commanded by the primary" if not f.last.engaged else
               "not heard on our link" if track is None or track.time_boot_ms is None else
               f"in {track.mode}, not {GUIDED} (the pilot has it)" if track.mode != GUIDED else "")
        if why:
            a.state, a.reason = State.TAKEN_OVER, f"standby: {why}"
            a.final_mode = getattr(track, "mode", None)
            left[sysid] = why
            continue
        w[i] = f.w_at(track.time_boot_ms * 1e-3)
        if math.isfinite(f.last.w_star):         # the slot the primary gave it (slots.py), not the mission's
            station.w_star[i] = f.last.w_star
            station.metrics.w_star[i] = f.last.w_star
        lv = station.live[i]
        lv.w_ready = True
        if math.isfinite(f.last.roll_limit_deg):
            lv.roll_limit_deg = min(lv.roll_limit_deg, f.last.roll_limit_deg)
        a.state, a.reason = State.ENGAGED, ""
        a.engaged_wall_s = time.monotonic()
        a.guided_heartbeat_wall_s = getattr(track, "last_heartbeat_wall_s", -math.inf)
        engaged.append(sysid)
        on_event("standby_engaged", sysid=sysid, w=float(w[i]), w_published=float(f.last.w),
                 w_rate=f.w_rate(), published_vehicle_time_s=f.last.vehicle_time_s,
                 vehicle_time_s=track.time_boot_ms * 1e-3)
    station.memory.w = w
    return {"engaged": engaged, "left_alone": left}


class Commanding:
    """The standby's snapshot sink once it commands: records the first step that commanded aircraft, and stands
    down when a heartbeat of another ground station arrives over its links after the take-over (the primary lives
    behind a partition of the bus): the links are muted again, its aircraft left to the primary, the loop stopped."""

    def __init__(self, link, takeover_wall_s: float, on_first, on_stand_down):
        self.link = link
        self.takeover_wall_s = takeover_wall_s
        self.on_first, self.on_stand_down = on_first, on_stand_down
        self.first_wall_s: float | None = None
        self.stood_down = False

    def __call__(self, station, pic, dec) -> None:
        if self.stood_down:
            return
        heard = max((getattr(tr, "other_gcs_wall_s", -math.inf) for tr in pic.tracks if tr is not None),
                    default=-math.inf)
        if primary_heard_after(heard, self.takeover_wall_s):
            self.stood_down = True
            for conn in self.link.connections:
                conn.muted = True
            for a in station.supervisor.aircraft.values():      # nothing of ours to hand back: the primary has them
                if a.state in (State.ENGAGED, State.STALE, State.ENGAGING):
                    a.state, a.reason = State.TAKEN_OVER, "standby: the primary's heartbeat is on the link again"
            station.request_stop("stood down")
            self.on_stand_down(heard)
            return
        if self.first_wall_s is None and dec is not None and np.any(pic.controlled):
            self.first_wall_s = time.time()
            self.on_first(self.first_wall_s)


def run_standby(setup, recorder, opts, stop_event: threading.Event, teardown_event: threading.Event,
                primary_wait_wall_s: float = PRIMARY_WAIT_WALL_S) -> int:
    """Follow the primary muted; take over when it ends (module docstring); then fly as the ground station.
    Returns the exit code (2: no bus or no primary on it, nothing sent)."""
    from dscvf_gcs.link import FleetLink
    from dscvf_gcs.recorder import History
    from dscvf_gcs.station.flight import Checkpoint, SetupError, _write_run_folder
    from dscvf_gcs.station.loop import GroundStation
    from dscvf_gcs.station.timing import heartbeat_period_s

    wall0 = time.monotonic()
    endpoint = ", ".join(opts.zenoh_connect)
    spec = getattr(opts, "shard", None)            # --shard K/N: the standby of shard K (its aircraft only)
    followed = list(setup.sysids)
    if spec is not None:
        from dscvf_gcs.station.shard import owners
        followed = [s for s, k in zip(setup.sysids, owners(len(setup.sysids), spec.count)) if k == spec.index]
    primary = "primary" if spec is None else f"shard {spec.label}"

    link = bus = station = checkpoint = None
    fatal = None
    exit_code = 0
    events = recorder.event

    def link_event(ev: dict) -> None:
        ev = dict(ev)
        events(ev.pop("event", "link"), **ev)

    try:
        try:
            link = FleetLink(list(opts.connect), str(recorder.tlog_path), allowed_sysids=set(followed),
                             on_event=link_event, heartbeat_period_s=heartbeat_period_s(opts.speedup),
                             course_rate_clock="vehicle")
        except ValueError as exc:
            raise SetupError(str(exc)) from None
        for conn in link.connections:             # before start(): the housekeeping thread's first heartbeat too
            conn.muted = True
        link.start()
        follower = Follower(None, followed, shard=PRIMARY_SHARD if spec is None else spec.index)
        try:
            bus = StateBus(setup.name, 0xFFFF, connect=list(opts.zenoh_connect), listen=list(opts.zenoh_listen),
                           on_event=lambda kind, **f: events(kind, **f),
                           on_shard=follower.on_shard, token_key=standby_token_key(setup.name))
            follower.bus = bus
            bus.open()
        except ImportError:
            raise SetupError("--standby needs Zenoh (the state bus). Fix: pip install 'dscvf-gcs[zenoh]'") from None
        except Exception as exc:
            raise SetupError(f"--zenoh {endpoint}: the bus cannot be opened ({type(exc).__name__}: {exc}). Fix: "
                             "give the primary's endpoint, e.g. tcp/192.168.1.10:7447") from None
        bus.subscribe(setup.sysids)
        # built while following (it sends nothing): the take-over only seeds it
        station = GroundStation(setup, link, events, opts.duration_s, clock_rate_hint=opts.speedup,
                                watchdog_wall_s=opts.watchdog_wall_s,
                                engage_timeout_wall_s=opts.engage_timeout_wall_s, history=History(setup.sysids))
        deadline = time.monotonic() + primary_wait_wall_s
        while not follower.token_alive:
            if stop_event.wait(0.05):
                raise KeyboardInterrupt
            if time.monotonic() > deadline:
                raise SetupError(f"--standby: no {primary} on the bus at {endpoint} within {primary_wait_wall_s:g} s "
                                 "(the standby follows a running primary and never takes over one it has not "
                                 "seen). Fix: start the primary with --zenoh-listen first, and give that endpoint")
        events("standby_following", endpoint=endpoint, sysids=followed,
               shard=None if spec is None else spec.label)
        print(f"dscvf-gcs standby: following the {primary} of {setup.name} on {endpoint}, links muted",
              file=sys.stderr, flush=True)
        verdict_before = None
        while True:                                      # follow, muted
            if stop_event.wait(FOLLOW_POLL_WALL_S):
                raise KeyboardInterrupt
            follower.poll()
            now = time.time()
            other = max((getattr(link.vehicle(s), "other_gcs_wall_s", -math.inf) for s in followed
                         if _heard(link, s)), default=-math.inf)
            verdict = takeover_verdict(follower.token_alive, follower.token_lost_wall_s,
                                       follower.last_state_wall_s(), other, now)
            if not verdict or follower.ended_normally(now):
                break
            if follower.token_lost_wall_s is not None and verdict != verdict_before:
                events("standby_holding", reason=verdict)
            verdict_before = verdict
        lost_wall_s = follower.token_lost_wall_s
        if spec is not None:         # from here on it is shard K: the others' aircraft are remote rows
            from dscvf_gcs.station.shard import RemoteFleet
            bus.assume_shard(spec.index)
            station.remote = RemoteFleet(setup, spec, bus, on_event=events)
        took = seed_station(station, follower, events)
        decided_wall_s = time.time()
        events("standby_takeover", primary_lost_wall_s=lost_wall_s, decided_after_s=decided_wall_s - lost_wall_s,
               muted_packets=sum(c.muted_packets for c in link.connections),
               states_followed=follower.states_received, **took)
        if not took["engaged"]:
            events("standby_nothing_to_take", left_alone=took["left_alone"])
            print("dscvf-gcs standby: the primary ended with no aircraft to take over", file=sys.stderr)
            station.stop_reason = "nothing to take over"
            return 0

        def first_command(wall_s: float) -> None:
            events("standby_commanding", after_primary_lost_s=round(wall_s - lost_wall_s, 3))
            print(f"dscvf-gcs standby: took over {len(took['engaged'])} aircraft, first commands "
                  f"{wall_s - lost_wall_s:.3f} s after the primary's token ended", file=sys.stderr, flush=True)
        def stand_down(heard_wall_s: float) -> None:
            events("standby_stood_down", heard_after_takeover_s=round(heard_wall_s - decided_wall_s, 3))
            print("dscvf-gcs standby: another ground station's heartbeat is on the links after the take-over: the "
                  "primary lives; links muted, aircraft left to it", file=sys.stderr, flush=True)
        station.snapshot_sink = Commanding(link, decided_wall_s, first_command, stand_down)
        for conn in link.connections:             # from here on it is the ground station
            conn.muted = False
        checkpoint = Checkpoint(setup, station, opts, recorder, wall0)
        watcher = threading.Thread(target=_forward_stop, args=(stop_event, station), daemon=True)
        watcher.start()
        station.wall_start_s = time.monotonic()
        teardown_event.set()
        station.run()
        if station.fatal:
            exit_code = 1
    except KeyboardInterrupt:
        events("interrupted", phase="flight" if teardown_event.is_set() else "following")
    except SetupError as exc:
        log.error("%s", exc)
        print(f"dscvf-gcs: {exc}", file=sys.stderr)
        fatal = f"SetupError: {exc}"
        events("fatal", error=fatal)
        exit_code = 2
    except Exception as exc:
        log.exception("standby failed")
        fatal = f"{type(exc).__name__}: {exc}"
        events("fatal", error=fatal)
        exit_code = 1
    finally:
        teardown_event.set()
        try:
            if station is not None:
                station.release_all("fatal" if fatal else "exit")   # only what it commands (never while muted)
                station.wait_released()
            if checkpoint is not None:
                checkpoint.stop()
            _write_run_folder(setup, station, opts, recorder, time.monotonic() - wall0, fatal)
        finally:
            try:
                if bus is not None:
                    bus.close()
            finally:
                if link is not None:
                    link.close()
    return exit_code


def _heard(link, sysid: int) -> bool:
    try:
        link.vehicle(sysid)
        return True
    except KeyError:
        return False


def _forward_stop(stop_event: threading.Event, station) -> None:
    while not station.stop_event.is_set():
        if stop_event.wait(0.1):
            station.request_stop("signal")
            return
