"""The ground-station control loop: telemetry → DSCVF → setpoints, in vehicle time (ARCHITECTURE.md "Time").

Each step, at the mission's control rate in VEHICLE time (time_boot_ms):
1. sense: snapshot every mission aircraft from the link, estimate each vehicle clock's rate, supervise (engage /
   take-over / stale, supervisor.py), dead-reckon each sample to the vehicle's "now", measure the vehicle dt;
2. decide (decide.py, pure: the kinematic model runs the same code): one `dscvf_step` for the whole fleet, w
   integrated with the measured dt (R11); aircraft not commanded keep their w frozen, leave the graph and are sensed
   as non-cooperative discs; silent ones are steered blind (blind.py);
3. command: heading (course θ + τ·ψ̇) or bank (φ = atan(ψ̇·V_air/g)), where ψ̇ = u·V_g/V_air turns the ground course
   at the field's u in wind (R1), and the ground-speed target of the speed law (decide.py, speed.py);
4. record: metrics, history and the live status rows.
"""
from __future__ import annotations

import logging
import math
import statistics
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from dscvf_gcs.field.cooperative import laplacian_edges
from dscvf_gcs.metrics import FleetMetrics, StepSample
from dscvf_gcs.station.blind import BlindSteeringMixin
from dscvf_gcs.station.decide import Decider, Decision, FleetPicture, SpeedHold
from dscvf_gcs.station.engage import EngagementMixin
from dscvf_gcs.station.lag import HeadingLagFit
from dscvf_gcs.station.laws import (
    G_MPS2,
    SPEED_LEAD_S,
    autopilot_bank_cap_deg,
    compass_course_deg,
    dead_reckon,
    turn_rate_from_roll_rps,
    wrap_pi,
)
from dscvf_gcs.station.report import nearest_labels
from dscvf_gcs.station.setup import ControlSetup, recover_time_s
from dscvf_gcs.station.speed import SpeedHoldMixin
from dscvf_gcs.station.timing import (
    MAX_DT_PERIODS,
    TICK_WINDOW_PERIODS,
    ClockRate,
    LoopTiming,
    heartbeat_period_s,
)
from dscvf_gcs.supervisor import State, SupervisionLimits, Supervisor, Watchdog, is_stale, telemetry_age_s

log = logging.getLogger("dscvf_gcs.station")

EVENT_REPEAT_WALL_S = 5.0        # a repeated per-aircraft problem (bad telemetry, a failed setpoint) is recorded
                                 # at most this often


@dataclass
class AircraftLive:
    """Mutable per-aircraft bookkeeping of the loop (not shared with other threads except via the status copy)."""
    roll_limit_deg: float
    lateral_accel_mps2: float
    clock: ClockRate
    airspeed_min_mps: float = 0.0          # the speed law's range: the profile's, within the autopilot's
    airspeed_max_mps: float = math.inf     # AIRSPEED_MIN/MAX when read (engage.py _read_limits)
    t_now_s: float | None = None           # vehicle time of the last step
    w_ready: bool = False
    joined: bool = False                   # has been within r_c of f(w): the progress feed-forward's gate
    last_bank_t_s: float = -math.inf
    last_speed_mps: float | None = None
    last_speed_t_s: float = -math.inf
    speed_in_flight: bool = False
    speed_hold: SpeedHold = field(default_factory=SpeedHold)   # the ground-speed PI (decide.ground_speed_hold)
    failsafe_params: dict = field(default_factory=dict)   # FS_* / RTL_RADIUS read at start (silent.py)
    silent: object | None = None                 # silent.SilentTrack while its telemetry is lost
    silent_sample: int | None = None             # the time_boot_ms it was built from
    silent_checked: bool = False                 # its first fresh position after the loss was checked
    w_blind: float | None = None                 # w it is steered blind on while silent (its w itself is frozen)


@dataclass
class Picture:
    """What one step knows of the fleet (sense), (N,) arrays in mission order."""
    tracks: list
    states: list
    known: np.ndarray            # a usable position
    stale: np.ndarray            # by the supervisor, or old data of an aircraft it does not command
    old_data: np.ndarray
    controlled: np.ndarray       # engaged with a w: commanded this step
    pos: np.ndarray              # as received (ENU m)
    course: np.ndarray
    speed: np.ndarray
    airspeed: np.ndarray
    roll: np.ndarray
    age_s: np.ndarray
    turn_rate: np.ndarray        # of the measured roll
    pos_dr: np.ndarray           # dead-reckoned to the vehicle's now
    course_dr: np.ndarray
    dt_s: float                  # vehicle time since the last step (clipped, R11)


class GroundStation(EngagementMixin, BlindSteeringMixin, SpeedHoldMixin):
    """Runs the control loop until stopped (Ctrl-C, --duration, fatal error, watchdog), then releases."""

    def __init__(self, setup: ControlSetup, link, on_event, duration_s: float | None, clock_rate_hint: float = 1.0,
                 limits: SupervisionLimits | None = None, watchdog_wall_s: float = 3.0,
                 engage_timeout_wall_s: float = 60.0, history=None, status=None):
        from dscvf_gcs import field as fld

        self.fld = fld
        self.setup = setup
        self.link = link
        self._on_event = on_event
        self._event_last_wall_s: dict[tuple, float] = {}
        self.duration_s = duration_s
        self.history = history
        self.status = status
        self.engage_timeout_wall_s = engage_timeout_wall_s
        n = len(setup.aircraft)
        self.n = n
        self.sysids = setup.sysids
        self.supervisor = Supervisor({a.sysid: a.min_airspeed_mps for a in setup.aircraft},
                                     limits or SupervisionLimits(), self._supervisor_event)
        self.live = [AircraftLive(roll_limit_deg=a.roll_limit_deg,
                                  lateral_accel_mps2=G_MPS2 * math.tan(math.radians(float(autopilot_bank_cap_deg(
                                      a.roll_limit_deg, a.max_airspeed_mps, setup.wind_speed_mps)))),
                                  clock=ClockRate(clock_rate_hint), airspeed_min_mps=a.min_airspeed_mps,
                                  airspeed_max_mps=a.max_airspeed_mps) for a in setup.aircraft]
        self.clock_rate_hint = clock_rate_hint
        self.decider = Decider.from_setup(setup)     # the decision law (decide.py)
        self.w_star = self.decider.w_star           # one array: the slots are shared out at engagement (slots.py)
        self.memory = fld.FieldMemory.initial(self.w_star.copy())
        self.metrics = FleetMetrics(
            safety_radius_m=np.array([a.safety_radius_m for a in setup.aircraft]),
            obstacle_center_m=setup.obstacle_center_m, obstacle_radius_m=setup.obstacle_radius_m,
            edges=laplacian_edges(setup.laplacian), w_star=self.w_star, settle_time_s=setup.settle_time_s,
            recover_time_s=recover_time_s(setup))
        self.obstacles = self.decider.obstacles
        self.t_ctrl_s = 0.0                     # vehicle time under control
        self.timing = LoopTiming(setup.rate_hz)  # steps, late and missed ones (timing.py)
        self.iterations = 0
        self._used_position_wall_s: dict[int, float] = {}   # arrival stamps of the samples the last step commanded
        self.stop_reason: str | None = None
        self.fatal: str | None = None
        self.stop_event = threading.Event()
        self._released = threading.Event()
        self._release_lock = threading.Lock()
        self._workers = ThreadPoolExecutor(max_workers=max(2, min(8, n)), thread_name_prefix="gcs-txn")
        self.watchdog = Watchdog(watchdog_wall_s, self._on_stall)
        self.step_failure_wall_s = float(watchdog_wall_s)   # a control step failing this long is fatal
        self._step_failing_since: float | None = None
        self._release_threads: list[threading.Thread] = []
        self.wall_start_s = time.monotonic()
        self.wall_first_engage_s: float | None = None
        self.rows: list[dict] = []              # live status rows (read by the status display)
        self.snapshot_sink = None               # callable(station, pic, dec) after each step (web/live.py)
        self.remote = None                      # a RemoteFleet (station/shard.py) when this station is one shard
        self.last_commands = None
        self.field_radius_m = self.decider.field_radius_m          # r_c + V_ground,max·TRACKING_LAG_S
        self.safety_radius_m = self.decider.safety_radius_m        # r_c
        self.path_index = self.decider.path_index
        self.static_radius_m = self.decider.static_radius_m
        self.static_radius_step_m = self.static_radius_m.copy()     # as given to the field at the last step
        self.lag_fit = HeadingLagFit(n, setup.rate_hz)              # the heading loop's lag, from the flight

    @property
    def own_sysids(self) -> list[int]:
        """The sysids this station commands: the mission's, or a shard's share (station/shard.py)."""
        return list(self.sysids) if self.remote is None else list(self.remote.own_sysids)

    # -- events --------------------------------------------------------------------------------------------------
    def event(self, kind: str, **fields) -> None:
        """Record an event; a failing sink (disk full, a closed file) is logged, never raised: recording must not
        stop the control loop or the hand-back."""
        try:
            self._on_event(kind, **fields)
        except Exception as exc:
            log.error("event %s not recorded: %s: %s", kind, type(exc).__name__, exc)

    def event_limited(self, kind: str, **fields) -> None:
        """`event` for a problem that may repeat every step: at most once per EVENT_REPEAT_WALL_S per kind and
        sysid."""
        now = time.monotonic()
        key = (kind, fields.get("sysid"))
        if now - self._event_last_wall_s.get(key, -math.inf) >= EVENT_REPEAT_WALL_S:
            self._event_last_wall_s[key] = now
            self.event(kind, **fields)

    def _supervisor_event(self, kind: str, **fields) -> None:
        fields.setdefault("vehicle_time_s", round(self.t_ctrl_s, 3))
        self.event(kind, **fields)

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        self.stop_event.set()

    def _on_stall(self, silent_wall_s: float) -> None:
        self.fatal = f"control loop stalled for {silent_wall_s:.1f} s wall"
        self.supervisor.failsafe_events += 1
        self.event("watchdog", silent_wall_s=round(silent_wall_s, 2))
        self.request_stop("watchdog")
        self.release_all("watchdog")


    # -- main loop -----------------------------------------------------------------------------------------------
    def run(self) -> None:
        self.watchdog.start()
        next_tick = time.monotonic()
        try:
            while not self.stop_event.is_set():
                now = time.monotonic()
                if not self._tick_due(now, next_tick):
                    continue
                now = time.monotonic()
                if not self._guarded_step(now):      # the loop is alive: not a stall
                    self.watchdog.kick()
                    next_tick = now + 1.0 / (self.setup.rate_hz * self._fleet_clock_rate())
                    continue
                self.pace_heartbeats()
                self.iterations += 1
                self.watchdog.kick()
                period_wall = 1.0 / (self.setup.rate_hz * self._fleet_clock_rate())
                next_tick += period_wall
                if next_tick < now:
                    next_tick = now + period_wall
                self._check_end(now)
        except Exception as exc:
            self.fatal = f"{type(exc).__name__}: {exc}"
            log.exception("control loop failed")
            self.event("fatal", error=self.fatal)
            self.request_stop("fatal")
        finally:
            self.watchdog.stop()
            self.release_all(self.stop_reason or "end")
            self._workers.shutdown(wait=True, cancel_futures=False)

    def _tick_due(self, now: float, next_tick: float) -> bool:
        """True to step now. Positions stream at the control rate but at their own phase, so a fixed tick reads
        them up to a period old (sim.bench.gcs: 40-90 ms at 1x). In the window next_tick ± TICK_WINDOW_PERIODS
        periods (one period long: one position of each aircraft falls in it) the step is taken as soon as every
        aircraft the last step commanded has a position received inside the window and newer than the one it
        used; at the window's end without (telemetry loss: the stale checks apply). Waits at most 50 ms a call."""
        window = TICK_WINDOW_PERIODS / (self.setup.rate_hz * self._fleet_clock_rate())
        wait_fresh = getattr(self.link, "wait_for_positions", None)
        opens = next_tick - window if wait_fresh is not None else next_tick
        if now < opens:
            self.stop_event.wait(min(opens - now, 0.05))
            return False
        if wait_fresh is None or now >= next_tick + window:
            return True
        opened_wall_s = time.time() - (now - opens)       # positions carry their arrival on the time.time() clock
        newer_than = {s: max(t, opened_wall_s) for s, t in self._used_position_wall_s.items()}
        return wait_fresh(newer_than, min(next_tick + window - now, 0.05))

    def _guarded_step(self, now: float) -> bool:
        """One step; an exception (one bad input the per-aircraft checks missed) skips the step - the autopilots
        hold their last setpoints - and is fatal only when steps keep failing for step_failure_wall_s."""
        try:
            self.step(now)
        except Exception as exc:
            first = self._step_failing_since is None
            if first:
                self._step_failing_since = now
                log.exception("control step failed")
            failing_s = now - self._step_failing_since
            if failing_s > self.step_failure_wall_s:
                raise RuntimeError(f"control step failing for {failing_s:.1f} s wall; last error: "
                                   f"{type(exc).__name__}: {exc}") from exc
            self.event_limited("step_failed", error=f"{type(exc).__name__}: {exc}")
            return False
        if self._step_failing_since is not None:
            self.event("step_recovered", failed_wall_s=round(now - self._step_failing_since, 3))
            self._step_failing_since = None
        return True

    def _check_end(self, now: float) -> None:
        if self.duration_s is not None and self.t_ctrl_s >= self.duration_s:
            self.request_stop("duration")
        if not self.supervisor.any_engaged_ever() and now - self.wall_start_s > self.engage_timeout_wall_s:
            why = "; ".join(f"{s}: {a.reason or a.state.value}" for s, a in self.supervisor.aircraft.items())
            self.fatal = (f"no aircraft engaged within {self.engage_timeout_wall_s:.0f} s wall ({why}). Fix: fly "
                          "them armed and airborne in LOITER, CIRCLE or AUTO before starting the GCS")
            self.event("fatal", error=self.fatal)
            self.request_stop("fatal")
        handback = [a for a in self.supervisor.aircraft.values()
                    if a.state in (State.WAITING, State.ENGAGING, State.ENGAGED, State.STALE)]
        if self.supervisor.any_engaged_ever() and not handback:
            self.request_stop("no aircraft left to control")

    def _fleet_clock_rate(self) -> float:
        rates = [lv.clock.rate for lv in self.live]
        return float(statistics.median(rates)) if rates else self.clock_rate_hint   # (np.median: 0.3 ms a call)

    def _snapshot(self, sysid: int):
        try:
            return self.link.vehicle(sysid)
        except KeyError:
            return None

    def pace_heartbeats(self) -> None:
        """GCS heartbeat period of the link: GCS_HEARTBEAT_VEHICLE_S of vehicle time at the measured clock rate
        (≈ the SITL speed-up), 1 s wall for a real-time fleet (AUTOPILOT_MAVLINK.md)."""
        period = heartbeat_period_s(self._fleet_clock_rate())
        if hasattr(self.link, "heartbeat_period_s") and abs(period - self.link.heartbeat_period_s) > 0.01 * period:
            self.link.heartbeat_period_s = period

    def step(self, wall_now: float) -> None:
        """One control iteration (public for tests): sense → decide → command → record."""
        pic = self._sense()
        remote = self.remote
        if remote is not None:          # one shard of the fleet: the other shards' aircraft from the state bus
            remote.merge(self, pic)
        if not np.any(pic.controlled if remote is None else pic.controlled & remote.own):
            self._update_rows(pic, None)
            self._hand_snapshot(pic, None)
            if remote is not None:
                remote.publish(self, pic, None)
            return
        dec = self._decide(pic)
        self._command(pic, dec)
        if remote is not None:
            remote.publish(self, pic, dec)
        self._record(pic, dec)
        self._hand_snapshot(pic, dec)

    def _hand_snapshot(self, pic: Picture, dec: Decision | None) -> None:
        """Hand the step to the web map (it copies what it shows, at most at its update rate; never raises)."""
        if self.snapshot_sink is not None:
            try:
                self.snapshot_sink(self, pic, dec)
            except Exception as exc:
                self.event_limited("snapshot_failed", error=f"{type(exc).__name__}: {exc}")

    def _sense(self) -> Picture:
        """Snapshot, measure and supervise every aircraft; dead-reckon; the measured vehicle dt (R11)."""
        n = self.n
        wall_epoch = time.time()      # tracks carry arrival stamps on the time.time() clock (link/connection.py)
        tracks = [self._snapshot(s) for s in self.sysids]
        pos, course, speed = np.full((n, 2), np.nan), np.zeros(n), np.zeros(n)
        airspeed = np.array([a.airspeed_mps for a in self.setup.aircraft], dtype=float)
        roll, age_s, t_now = np.zeros(n), np.zeros(n), np.full(n, np.nan)
        known = np.zeros(n, dtype=bool)
        for i, tr in enumerate(tracks):
            if tr is None or tr.time_boot_ms is None or not tr.has_position:
                continue
            try:
                m = self._measure(i, tr, wall_epoch)
            except Exception as exc:    # one aircraft's absurd sample: it is left out of this step, the rest fly
                self.event_limited("telemetry_rejected", sysid=self.sysids[i], reason=f"{type(exc).__name__}: {exc}")
                continue
            age_s[i], t_now[i], pos[i], course[i], speed[i], roll[i] = m[:6]
            airspeed[i] = m[6] if m[6] is not None else airspeed[i]
            known[i] = True
        states = self._supervise(tracks, known, pos, course, speed, airspeed, wall_epoch)
        engaged = np.array([st is State.ENGAGED for st in states]) & known
        # stale: by the supervisor, or by the age of the data for aircraft it does not command (taken over, not
        # engaged, released): every old sample is a disc r_c + v_max·age at its last position, never extrapolated
        old_data = np.array([tracks[i] is not None and known[i]
                             and is_stale(tracks[i], wall_epoch, self.live[i].clock.rate, self.supervisor.limits)
                             for i in range(n)], dtype=bool)
        stale = (np.array([st is State.STALE for st in states]) | old_data) & known
        # latency compensation: dead-reckon each sample to the vehicle's current time
        turn_rate = turn_rate_from_roll_rps(roll, airspeed)
        pos_dr, course_dr = dead_reckon(np.where(known[:, None], pos, 0.0), course, speed, turn_rate,
                                        np.where(stale, 0.0, age_s))
        dt_raw_s = self._vehicle_dt_s(engaged, known & ~stale, t_now)
        self._init_w(np.flatnonzero(engaged), pos_dr, np.flatnonzero(known & ~engaged))
        controlled = engaged & np.array([lv.w_ready for lv in self.live])
        self._used_position_wall_s = {self.sysids[i]: float(getattr(tracks[i], "last_position_wall_s", 0.0))
                                      for i in np.flatnonzero(controlled)}
        if np.any(controlled):
            self.timing.add(dt_raw_s)
        return Picture(tracks=tracks, states=states, known=known, stale=stale, old_data=old_data,
                       controlled=controlled, pos=pos, course=course, speed=speed, airspeed=airspeed, roll=roll,
                       age_s=age_s, turn_rate=turn_rate, pos_dr=pos_dr, course_dr=wrap_pi(course_dr),
                       dt_s=float(np.clip(dt_raw_s, 0.0, MAX_DT_PERIODS / self.setup.rate_hz)))

    def _supervise(self, tracks, known, pos, course, speed, airspeed, wall_epoch) -> list:
        """Supervision (supervisor.py): may submit GUIDED transactions and hand-backs; the states after it."""
        holds = self._engage_holds(known, pos, course, speed, airspeed, tracks, states_before=[
            self.supervisor.state(s) for s in self.sysids])
        if self.remote is not None:          # one shard: the fleet's first engagement together (station/shard.py)
            holds = self.remote.fleet_barrier(self, tracks, holds, wall_epoch)
        for i, sysid in enumerate(self.sysids):
            if self.supervisor.update(sysid, tracks[i], wall_epoch, self.live[i].clock.rate, hold=holds[i]):
                self._workers.submit(self._engage, i, sysid)
        for sysid in self.supervisor.take_pending_releases():      # stale too long: LOITER, sent blind
            self._workers.submit(self._release_one, sysid)
        return [self.supervisor.state(s) for s in self.sysids]

    def _vehicle_dt_s(self, engaged, fresh, t_now) -> float:
        """Vehicle time since the last step: the median over the engaged aircraft of their own clocks (R11)."""
        dts = [t_now[i] - self.live[i].t_now_s for i in np.flatnonzero(engaged)
               if self.live[i].t_now_s is not None and self.live[i].w_ready]
        for i in np.flatnonzero(fresh):
            self.live[i].t_now_s = t_now[i]
        return float(statistics.median(dts)) if dts else 0.0

    def _decide(self, pic: Picture) -> Decision:
        """The decision of this step (decide.py) on the sensed picture, with the silent aircraft's discs and blind
        rows (blind.py: they need the link's records); the station keeps its outputs."""
        n = self.n
        fp = FleetPicture(
            pos_m=pic.pos_dr, course_rad=pic.course_dr, ground_speed_mps=pic.speed, airspeed_mps=pic.airspeed,
            turn_rate_rps=pic.turn_rate, known=pic.known, stale=pic.stale, controlled=pic.controlled,
            age_s=pic.age_s, wind_speed_mps=np.array([self._wind_speed(tr) for tr in pic.tracks]),
            roll_limit_deg=np.array([lv.roll_limit_deg for lv in self.live]), dt_s=pic.dt_s,
            wind_enu_mps=np.array([self._wind_vector(tr) for tr in pic.tracks]).reshape(n, 2),
            airspeed_min_mps=np.array([lv.airspeed_min_mps for lv in self.live]),
            airspeed_max_mps=np.array([lv.airspeed_max_mps for lv in self.live]))
        u_bar = self.decider.turn_limits(fp)
        # moves the rows of silent aircraft in pic.pos_dr (= fp.pos_m) to their disc's centre
        fp.silent_extra_m = self._silent_discs(pic.tracks, pic.states, pic.known & ~pic.old_data, pic.pos,
                                               pic.course, pic.speed, u_bar, fp.wind_speed_mps, pic.age_s,
                                               pic.pos_dr)
        if self.remote is not None:     # remote aircraft whose shard vanished (station/shard.py)
            self.remote.silent_discs(fp.silent_extra_m, pic.pos_dr, pic.age_s)
        # blind steering (blind.py): a silent aircraft is steered on its hypothesis, on a w of its own (its w stays
        # frozen, R11), with its own r_c: the hypothesis' uncertainty is in the others' disc only
        fp.blind, fp.robot_pos_m, fp.robot_course_rad, fp.robot_speed_mps, fp.w_field = self._blind_rows(
            pic.states, pic.stale, pic.age_s, np.where(pic.known[:, None], pic.pos_dr, self._virtual_points()),
            pic.course_dr, np.maximum(pic.speed, 1.0))
        fp.blind_radius_m = np.full(n, np.nan)
        for i in np.flatnonzero(fp.blind):
            fp.blind_radius_m[i] = self.live[i].silent.steered_radius(float(pic.age_s[i]))
        dec = self.decider.decide(fp, self.memory, np.array([lv.joined for lv in self.live]))
        for i in np.flatnonzero(dec.blind & np.isfinite(dec.w_stepped)):
            self.live[i].w_blind = float(dec.w_stepped[i])
        for i in np.flatnonzero(dec.joined):
            self.live[i].joined = True
        self.static_radius_step_m = dec.static_radius_m
        self.memory, self.last_commands = dec.memory, dec.commands
        self.t_ctrl_s += pic.dt_s
        return dec

    def _command(self, pic: Picture, dec: Decision) -> None:
        """Setpoints to the commanded aircraft (one aircraft's failure never stops the others'), then the blind."""
        finite = np.isfinite(dec.heading_rate) & np.isfinite(dec.bank_cmd) & np.isfinite(pic.course_dr)
        for i in np.flatnonzero(pic.controlled):
            sysid = self.sysids[i]
            if not self.supervisor.commanded(sysid):     # taken over or released since this step's snapshot
                continue
            if not finite[i]:
                self.event_limited("setpoint_rejected", sysid=sysid, reason="non-finite field output")
                continue
            try:
                self._send(i, dec.bank_cmd[i], dec.course_setpoint_rad[i], pic.tracks[i].time_boot_ms * 1e-3)
                self._schedule_speed(i, pic.tracks[i], pic.course_dr[i] + SPEED_LEAD_S * pic.turn_rate[i],
                                     pic.speed[i], dec.speed_target[i])
            except Exception as exc:
                self.event_limited("setpoint_failed", sysid=sysid, error=f"{type(exc).__name__}: {exc}")
        for i in np.flatnonzero(dec.blind & finite):
            self._send_blind(i, dec.heading_rate[i], dec.robot_course[i], pic.tracks[i], pic.age_s[i])

    def _record(self, pic: Picture, dec: Decision) -> None:
        """Metrics, history and the live status rows."""
        c = dec.commands
        known = pic.known
        sample = StepSample(
            t_s=self.t_ctrl_s, pos_m=np.where(known[:, None], pic.pos_dr, 0.0), measured=known & ~pic.stale,
            controlled=pic.controlled, w=dec.w, path_error_m=np.asarray(c.path_error_m, dtype=float),
            avoiding=np.asarray(c.avoiding, dtype=bool), roll_rad=pic.roll,
            turn_rate_cmd_rps=np.asarray(c.turn_rate_cmd_rps, dtype=float), turn_limit_rps=dec.u_bar,
            bank_cmd_rad=np.abs(dec.bank_cmd), bank_limit_rad=np.radians(dec.roll_limit),
            metres_per_w=dec.metres_per_w, phase=dec.phase)
        self.metrics.record(sample)
        if self.setup.command == "heading":
            self.lag_fit.add(self.t_ctrl_s, pic.course_dr, dec.course_setpoint_rad, pic.controlled & ~pic.stale,
                             pic.roll, dec.roll_limit)
        if self.history is not None:
            self.history.append(self.t_ctrl_s, np.where(known[:, None], pic.pos_dr, np.nan), pic.controlled,
                                c.path_error_m, c.coordination_error, c.gamma, np.degrees(pic.roll),
                                np.degrees(dec.bank_cmd), dec.w, course_deg=np.degrees(pic.course_dr),
                                course_cmd_deg=np.degrees(np.asarray(c.course_cmd_rad, dtype=float)),
                                turn_rate_cmd_dps=np.degrees(np.asarray(c.turn_rate_cmd_rps, dtype=float)),
                                wdot=np.asarray(c.wdot, dtype=float))
        self._update_rows(pic, c)

    def _measure(self, i: int, tr, wall_epoch: float) -> tuple:
        """(age_s, vehicle time now, ENU (e, n), course, ground speed, roll, airspeed or None) of one aircraft;
        ValueError when a value the field needs is not finite (it would make dscvf_step refuse the whole fleet)."""
        rate = self.live[i].clock.add(tr.last_position_wall_s, tr.time_boot_ms)
        age_s, _ = telemetry_age_s(tr, wall_epoch, rate)
        e, nth, _ = tr.enu_m(self.setup.origin)
        course = tr.course_rad_enu if math.isfinite(tr.course_rad_enu) else 0.0
        speed = math.hypot(tr.vn_mps, tr.ve_mps) if math.isfinite(tr.vn_mps) else 0.0
        airspeed = float(tr.airspeed_mps) if math.isfinite(tr.airspeed_mps) and tr.airspeed_mps > 1.0 else None
        roll = tr.roll_rad if math.isfinite(tr.roll_rad) else 0.0
        values = dict(age_s=age_s, time_boot_ms=tr.time_boot_ms, east_m=e, north_m=nth, course_rad=course,
                      ground_speed_mps=speed, roll_rad=roll)
        bad = [k for k, v in values.items() if not math.isfinite(float(v))]
        if bad:
            raise ValueError(f"non-finite {', '.join(bad)} in the telemetry of sysid {tr.sysid}")
        return (float(age_s), tr.time_boot_ms * 1e-3 + float(age_s), (float(e), float(nth)), float(course),
                float(speed), float(roll), airspeed)

    def _virtual_points(self) -> np.ndarray:
        """f_i(w_i): a stand-in position for an aircraft not heard yet (it is not commanded)."""
        w = np.asarray(self.memory.w, dtype=float)
        return np.array([self.setup.paths[a.path_index].f(np.array(w[i])) for i, a in enumerate(self.setup.aircraft)])

    def _wind_speed(self, track) -> float:
        if track is not None and track.wind is not None:
            return max(float(track.wind[1]), self.setup.wind_speed_mps)
        return self.setup.wind_speed_mps

    def _init_w(self, engaged_idx: np.ndarray, pos_m: np.ndarray, waiting_idx=()) -> None:
        """w of a newly engaged aircraft: nearest point of its path, on the lap that best matches the aircraft
        already flying (or its own w*_i), so coordination does not chase whole laps (section 1); the slots of the
        aircraft not flying yet are shared out by their order along the path first (slots.py)."""
        new = [i for i in engaged_idx if not self.live[i].w_ready]
        if not new:
            return
        ready = [j for j in range(self.n) if self.live[j].w_ready]
        waiting = [int(i) for i in waiting_idx if not self.live[i].w_ready]
        before = self.w_star.copy()
        own = None if self.remote is None else set(int(i) for i in np.flatnonzero(self.remote.own))
        w = self.decider.initial_w(self.memory.w, ready, new, pos_m, waiting_known=waiting, shareable=own)
        self.metrics.w_star[:] = self.w_star
        if not np.array_equal(before, self.w_star):
            self.event("slots_assigned", w_star={str(self.sysids[i]): float(self.w_star[i]) for i in range(self.n)},
                       w_star_before={str(self.sysids[i]): float(before[i]) for i in range(self.n)})
        for i in new:
            self.live[i].w_ready = True
            self.event("w_initialised", sysid=self.sysids[i], w=float(w[i]), w_star=float(self.w_star[i]))
        self.memory.w = w

    def _sensed(self, pos_m, known, controlled, stale, age_s, silent_extra_m, course_rad, speed_mps, turn_rate_rps):
        """The sensed discs of the step (Decider.sensed)."""
        return self.decider.sensed(pos_m, known, controlled, stale, age_s, silent_extra_m, course_rad, speed_mps,
                                   turn_rate_rps)

    # -- setpoints -----------------------------------------------------------------------------------------------
    def _send(self, i: int, bank_rad: float, course_setpoint_rad: float, sample_vehicle_s: float) -> None:
        """Bank every step, or the course θ + τ·u (decide.py); sample_vehicle_s (the time_boot_ms of this step's
        sample) is the course's stamp on the vehicle clock for the commander's rate limits, both dialects
        (ARCHITECTURE.md Time). The sample's own stamp, not time_boot_ms + age: that estimate jitters with the
        receive latency times the speed-up and sent fewer commands (docs/design/decisions/heading-setpoint.md)."""
        lv = self.live[i]
        sysid = self.sysids[i]
        cmd = self.link.commander(sysid)
        t = lv.t_now_s if lv.t_now_s is not None else self.t_ctrl_s
        if self.setup.command == "bank":
            cmd.send_bank(float(bank_rad))      # every step: the control rate is >= BANK_MIN_RATE_HZ
            lv.last_bank_t_s = t
            return
        hdg = float(compass_course_deg(course_setpoint_rad))
        cmd.send_course(hdg, lv.lateral_accel_mps2, vehicle_time_s=sample_vehicle_s)   # sent when due

    def _update_rows(self, pic: Picture, commands) -> None:
        """The live status rows (status.py)."""
        rows = []
        labels = nearest_labels(pic.pos_dr, pic.known, self.safety_radius_m, self.setup, self.sysids)
        for i, sysid in enumerate(self.sysids):
            tr = pic.tracks[i]
            rows.append(dict(
                sysid=sysid, state=pic.states[i].value, mode=(tr.mode if tr else "-"),
                airspeed_mps=(tr.airspeed_mps if tr else math.nan),
                roll_deg=(math.degrees(tr.roll_rad) if tr and math.isfinite(tr.roll_rad) else math.nan),
                path_error_m=(float(commands.path_error_m[i]) if commands is not None else math.nan),
                coordination_error=(float(commands.coordination_error[i]) if commands is not None else math.nan),
                nearest=labels[i], link_age_s=(float(pic.age_s[i]) if pic.known[i] else math.nan)))
        self.rows = rows
