"""One ground-station shard: a share of the mission's aircraft flown over its own links, the rest brought in from the
state bus (link/bus.py) as remote rows of the fleet picture (ARCHITECTURE.md "Shards").

The split (`owners`): mission order in N contiguous blocks, shard k (1-based) owning aircraft
⌊(k−1)·n/N⌋ … ⌊k·n/N⌋−1. Deterministic from the mission file alone (every shard computes the same split without
talking), and a ring or chain graph written in mission order crosses a block boundary only at its ends.

The field step is separable (the fleet step equals per-aircraft calls on local data: tests/test_field_separability.py),
so a shard steps the whole fleet picture and commands only its own rows. A remote row is
- cooperative and in the graph while its owner publishes it engaged and fresh: its slot w* is the published one (each
  shard shares out only its own aircraft's slots at engagement, slots.py: two shards never take one slot), its w the
  published one, advanced
  over the exchange's latency by the w-rate of its last two messages (half a period apart at least, within the
  mission's |ẇ| bound), and never integrated here (R11: the owner's);
- dead-reckoned over the latency on its published course, ground speed and turn rate; its age is the published
  sample age plus the latency in vehicle seconds (time since publication × the fleet's clock rate): the stale-age
  handling absorbs the exchange the same way it absorbs a radio's;
- a stale disc r_c + v_max·age (old data, decide.py) when its owner says so or nothing came for `stale_after_s`;
- silent when the liveliness token of the shard that last published it vanishes: the disc of silent.py from its last
  published state — it holds the course it was last sent (published), then its own GCS failsafe (timeout, RTL and
  home, published) — exactly as the station models its own silent aircraft.
A remote aircraft is never commanded by this shard: its sysid is not on this shard's links (FleetLink's allowed
sysids are the own ones), the supervisor never hears it, and `publish` covers own aircraft only.

The first engagement is the fleet's (`fleet_barrier`): a shard whose own aircraft could be engaged holds them,
publishing them `ready`, until every other aircraft of the mission is published ready or engaged (or for
FLEET_BARRIER_WALL_S), so the shards engage as one process engages its fleet — together, from where the aircraft
are. Shards start and audit their links at their own pace (seconds apart on a busy host); groups engaged seconds
apart join a formation already flying, up to a slot spacing off, and the consensus takes a minute to close that.
Later joins (an aircraft heard late, re-engaged) never wait.

Subscriptions (`wanted`): own aircraft's graph neighbours always, and every other aircraft that may come within the
interest range of an own aircraft (sensing_range_m when the mission sets one, else `interest_range_m`) before the
next review: an aircraft d metres away closes at most at 2·v_max, so it is dropped only while d exceeds the range by
2·v_max·REVIEW_S, and subscribed again before it could have closed the gap (d − range)/(2·v_max) later.
"""
from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass

import numpy as np

from dscvf_gcs.link.bus import AircraftState, StateBus
from dscvf_gcs.mission.frame import heading_deg_to_course_rad
from dscvf_gcs.silent import Failsafe, SilentTrack
from dscvf_gcs.station.laws import HEADING_LOOP_TAU_S, dead_reckon, turn_limit_rps

REVIEW_S = 1.0                   # vehicle s between reviews of the subscriptions
FLEET_BARRIER_WALL_S = 20.0      # the first engagement waits at most this long for the other shards' aircraft
INTEREST_TURNS = 1.0             # interest range without a sensing range: this many full turns of closing flight
WDOT_MAX_AGE_S = 2.0             # the w-rate is taken from two messages at most this far apart (vehicle s) ...
WDOT_MIN_PERIODS = 0.5           # ... and at least this many control periods apart


class ShardError(ValueError):
    """A bad --shard / --shards (the message names the flag and the fix)."""


@dataclass(frozen=True)
class ShardSpec:
    index: int                   # k, 1-based
    count: int                   # N

    @property
    def label(self) -> str:
        return f"{self.index}/{self.count}"


def parse_shard(text: str) -> ShardSpec:
    """`K/N` with 1 ≤ K ≤ N."""
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not m:
        raise ShardError(f"--shard {text!r} is not K/N. Fix: e.g. --shard 1/2 (the first of two shards)")
    k, n = int(m.group(1)), int(m.group(2))
    if not 1 <= k <= n:
        raise ShardError(f"--shard {text}: K must be 1..{n}. Fix: e.g. --shard 1/{n}")
    return ShardSpec(k, n)


def owners(n_aircraft: int, count: int) -> np.ndarray:
    """(n,) the owning shard (1-based) of each aircraft in mission order: N contiguous blocks (module docstring)."""
    if count < 1:
        raise ShardError(f"--shards {count}: at least 1. Fix: e.g. --shards 2")
    if count > n_aircraft:
        raise ShardError(f"{count} shards for {n_aircraft} aircraft: a shard needs at least one. Fix: at most "
                         f"--shards {n_aircraft}")
    i = np.arange(n_aircraft)
    return (i * count) // n_aircraft + 1


def interest_range_m(setup) -> float:
    """The distance within which another aircraft matters to an own one: the mission's sensing range when finite,
    else INTEREST_TURNS full turns of closing flight at 2·v_max plus the repulsive discs k_s·(r_i + r_j) (R3),
    with the lag-margin radii."""
    rng = float(getattr(setup.options, "sensing_range_m", math.inf))
    if math.isfinite(rng):
        return rng
    v_max = max(a.max_airspeed_mps for a in setup.aircraft) + float(setup.wind_speed_mps)
    u_min = min(float(turn_limit_rps(a.roll_limit_deg, a.max_airspeed_mps, setup.wind_speed_mps))
                for a in setup.aircraft)
    r_field = max(a.safety_radius_m for a in setup.aircraft) + v_max * 1.5
    return INTEREST_TURNS * 2.0 * math.pi / u_min * 2.0 * v_max + float(setup.options.k_s) * 2.0 * r_field


def wdot_limit(setup) -> float:
    """The largest |ẇ| an aircraft of the mission can follow (laws.wdot_bound, as the Decider's options)."""
    from dscvf_gcs.station.laws import wdot_bound

    return float(min(setup.options.wdot_max, wdot_bound(
        setup.paths, max(a.max_airspeed_mps for a in setup.aircraft) + setup.wind_speed_mps)))


def neighbours(laplacian, own: np.ndarray) -> np.ndarray:
    """(n,) bool: aircraft with a graph edge to an own aircraft."""
    lap = laplacian.tocsr() if hasattr(laplacian, "tocsr") else np.asarray(laplacian)
    dense = lap.toarray() if hasattr(lap, "toarray") else lap
    linked = (np.abs(dense[own]) > 0).any(axis=0)
    return linked & ~own


@dataclass
class RemoteRow:
    """What this shard holds of one remote aircraft between messages."""
    state: AircraftState | None = None
    received_wall_s: float = 0.0
    wdot: float = 0.0
    silent: SilentTrack | None = None          # built when its publisher's token vanished
    silent_vehicle_s: float = 0.0              # the published vehicle time the silent model starts from
    silent_wall_s: float = 0.0                 # when the token vanished (time.monotonic)


class RemoteFleet:
    """The station's remote rows and its own aircraft's publication (the loop calls merge, silent_discs, publish)."""

    def __init__(self, setup, spec: ShardSpec, bus: StateBus, on_event=None):
        self.setup = setup
        self.spec = spec
        self.bus = bus
        self.on_event = on_event
        n = len(setup.aircraft)
        self.owner = owners(n, spec.count)
        self.own = self.owner == spec.index
        self.remote = ~self.own
        self.own_sysids = [s for s, o in zip(setup.sysids, self.own) if o]
        self.index = {s: i for i, s in enumerate(setup.sysids)}
        self.neighbours = neighbours(setup.laplacian, self.own)
        self.range_m = interest_range_m(setup)
        self.v_max_mps = max(a.max_airspeed_mps for a in setup.aircraft) + float(setup.wind_speed_mps)
        self.wdot_min_dt_s = WDOT_MIN_PERIODS / float(setup.rate_hz)
        self.wdot_max = wdot_limit(setup)
        self.rows = [RemoteRow() for _ in range(n)]
        self._next_review_s = -math.inf       # vehicle time of the next subscription review
        self._recheck_s = np.full(n, -math.inf)   # vehicle time before which a dropped aircraft cannot be in range
        self.latency_s: list[float] = []      # wall s from publication to arrival of each remote state (the last)
        self.silent_events = 0
        self.steps = 0
        self._last_own: dict[int, AircraftState] = {}    # the last state published of each own aircraft
        self.ready_own: set[int] = set()      # own aircraft held only by the fleet's barrier (published `ready`)
        self.wave_done = False                # the fleet's first engagement has happened (or timed out)
        self._barrier_since_wall_s: float | None = None
        self.bus.subscribe(self._initial())

    def _initial(self) -> list[int]:
        """Every remote aircraft at first (nothing is known of where they are)."""
        return [s for s, r in zip(self.setup.sysids, self.remote) if r]

    def _event(self, kind: str, **fields) -> None:
        if self.on_event is not None:
            self.on_event(kind, **fields)

    # -- sense: the remote rows ----------------------------------------------------------------------------------
    def merge(self, station, pic) -> None:
        """Fill the remote rows of the station's Picture (loop.py) from the newest bus states; set their w in the
        station's memory (the published w, advanced over the latency)."""
        rate = float(station._fleet_clock_rate())
        now_wall = time.time()
        alive = self.bus.alive_shards
        limits = station.supervisor.limits
        w = np.array(station.memory.w, dtype=float)
        for i in np.flatnonzero(self.remote):
            got = self.bus.latest(self.setup.sysids[i])
            row = self.rows[i]
            if got is None:
                continue
            s = got.state
            if row.state is None or s.seq != row.state.seq or s.shard != row.state.shard:
                self._new_state(row, s, got.previous, got.received_wall_s)
            latency_wall_s = max(0.0, now_wall - s.sent_wall_s)     # same clock on loopback; NTP across hosts
            extra_s = latency_wall_s * rate
            age = s.stale_age_s + extra_s
            silent = s.shard not in alive and self.bus.lost_wall_s(s.shard) is not None
            if silent and row.silent is None and s.engaged:
                self._go_silent(i, row, s, station)
            if not silent and row.silent is not None:
                row.silent = None
                self._event("remote_resumed", sysid=s.sysid, shard=s.shard)
            stale = s.stale or silent or (extra_s > limits.stale_after_s
                                          and latency_wall_s > limits.stale_min_wall_s)
            pic.known[i] = True
            pic.stale[i] = stale
            pic.old_data[i] = stale and row.silent is None
            pic.pos[i] = (s.east_m, s.north_m)
            pic.course[i], pic.speed[i], pic.airspeed[i] = s.course_rad, s.ground_speed_mps, s.airspeed_mps
            pic.turn_rate[i] = s.turn_rate_rps
            pic.age_s[i] = age if row.silent is None else self._silent_age(row, s, now_wall, rate)
            if stale:
                pic.pos_dr[i], pic.course_dr[i] = pic.pos[i], s.course_rad
            else:
                p, c = dead_reckon(pic.pos[i][None, :], np.array([s.course_rad]), np.array([s.ground_speed_mps]),
                                   np.array([s.turn_rate_rps]), extra_s)
                pic.pos_dr[i], pic.course_dr[i] = p[0], float(c[0])
            engaged = s.engaged and not stale and math.isfinite(s.w)
            pic.controlled[i] = engaged
            if engaged:
                w[i] = s.w + row.wdot * extra_s
                station.live[i].w_ready = True          # the lap alignment of own new aircraft counts it
                # its slot as its owner shared its own out (slots.py): the consensus is on w − w*, so both ends of a
                # cross-shard edge must hold the same w*
                station.w_star[i] = s.w_star
                station.metrics.w_star[i] = s.w_star
            if math.isfinite(s.roll_limit_deg) and s.roll_limit_deg > 0:
                station.live[i].roll_limit_deg = float(s.roll_limit_deg)
        station.memory.w = w
        del self.latency_s[:-20000]
        self.steps += 1
        self._review(pic, time.monotonic() * rate)       # vehicle seconds at the fleet's clock rate

    def _new_state(self, row: RemoteRow, s: AircraftState, old: AircraftState | None,
                   received_wall_s: float) -> None:
        first = row.state is None
        dt = s.vehicle_time_s - old.vehicle_time_s if old is not None else 0.0
        if (old is not None and old.engaged and s.engaged and old.shard == s.shard
                and self.wdot_min_dt_s <= dt <= WDOT_MAX_AGE_S):
            # two samples of one clock at least half a period apart (the owner's w moves on every step, its vehicle
            # time only with fresh telemetry), within the fleet's bound on |ẇ| (laws.wdot_bound)
            row.wdot = float(np.clip((s.w - old.w) / dt, -self.wdot_max, self.wdot_max))
        elif not s.engaged:
            row.wdot = 0.0
        row.state, row.received_wall_s = s, received_wall_s
        self.latency_s.append(max(0.0, received_wall_s - s.sent_wall_s))
        if first:
            self._event("remote_heard", sysid=s.sysid, shard=s.shard)

    def _go_silent(self, i: int, row: RemoteRow, s: AircraftState, station) -> None:
        """Its shard's token vanished: the silent.py disc from its last published state."""
        a = self.setup.aircraft[i]
        wind = np.array([s.wind_east_mps, s.wind_north_mps])
        u_bar = float(turn_limit_rps(s.roll_limit_deg if math.isfinite(s.roll_limit_deg) else a.roll_limit_deg,
                                     max(s.airspeed_mps, a.airspeed_mps), float(np.hypot(*wind))))
        home = (s.home_east_m, s.home_north_m) if math.isfinite(s.home_east_m) else None
        if not math.isfinite(s.failsafe_after_s):
            fs = Failsafe(after_s=None, rtl=False)
        else:
            fs = Failsafe(after_s=float(s.failsafe_after_s), rtl=s.failsafe_rtl, home_m=home,
                          loiter_radius_m=s.loiter_radius_m)
        sp = s.course_setpoint_rad if math.isfinite(s.course_setpoint_rad) else None
        v_cmd = s.airspeed_setpoint_mps if math.isfinite(s.airspeed_setpoint_mps) else None
        row.silent = SilentTrack((s.east_m, s.north_m), s.course_rad, max(s.airspeed_mps, 1.0), u_bar, sp, v_cmd,
                                 wind, fs, a.max_airspeed_mps + float(np.hypot(*wind)), HEADING_LOOP_TAU_S)
        row.silent_wall_s = time.monotonic()
        self.silent_events += 1
        self._event("remote_silent", sysid=s.sysid, shard=s.shard, failsafe_after_s=fs.after_s,
                    failsafe_rtl=fs.rtl, home_known=home is not None,
                    course_setpoint_known=sp is not None,
                    token_lost_s=round(row.silent_wall_s - (self.bus.lost_wall_s(s.shard) or row.silent_wall_s), 3))

    @staticmethod
    def _silent_age(row: RemoteRow, s: AircraftState, now_wall: float, rate: float) -> float:
        """Vehicle seconds since its last published state (the silent model's clock: the state was dead-reckoned
        to its vehicle's now, and its shard's heartbeats to the aircraft stopped with it)."""
        return max(0.0, now_wall - s.sent_wall_s) * rate

    def silent_discs(self, extra_m: np.ndarray, pos_dr: np.ndarray, age_s: np.ndarray) -> None:
        """The silent remote rows' discs (blind.py's convention: the extra radius, the row's position moved to the
        disc's centre)."""
        for i in np.flatnonzero(self.remote):
            row = self.rows[i]
            if row.silent is None:
                continue
            centre, extra_m[i] = row.silent.disc(float(age_s[i]))
            pos_dr[i] = centre

    # -- subscriptions -------------------------------------------------------------------------------------------
    def wanted(self, pic, t_s: float) -> set[int]:
        """Remote sysids this shard needs (module docstring): graph neighbours, and the others that are, or may be
        by the next review, within the interest range of an own aircraft."""
        own_pos = pic.pos_dr[self.own & pic.known]
        keep = set()
        margin_m = 2.0 * self.v_max_mps * REVIEW_S
        for i in np.flatnonzero(self.remote):
            sysid = self.setup.sysids[i]
            if self.neighbours[i]:
                keep.add(sysid)
                continue
            if not pic.known[i] or len(own_pos) == 0:
                if t_s >= self._recheck_s[i]:
                    keep.add(sysid)
                continue
            d = float(np.min(np.hypot(*(own_pos - pic.pos_dr[i]).T)))
            if d <= self.range_m + margin_m or t_s >= self._recheck_s[i]:
                keep.add(sysid)
                if d > self.range_m + margin_m:     # looked at again: in range or not before the gap can close
                    self._recheck_s[i] = t_s + (d - self.range_m) / (2.0 * self.v_max_mps)
            else:
                self._recheck_s[i] = max(self._recheck_s[i], t_s + (d - self.range_m) / (2.0 * self.v_max_mps))
        return keep

    def _review(self, pic, t_s: float) -> None:
        if t_s < self._next_review_s:
            return
        self._next_review_s = t_s + REVIEW_S
        want = self.wanted(pic, t_s)
        if want != self.bus.subscribed:
            self.bus.subscribe(want)

    # -- the fleet's first engagement ----------------------------------------------------------------------------
    def fleet_barrier(self, station, tracks, holds: list[str], wall_now_s: float) -> list[str]:
        """holds (one reason per aircraft, '' to engage) with the own aircraft that could be engaged now held
        while another shard's aircraft is neither ready nor engaged (module docstring)."""
        from dscvf_gcs.supervisor import State, eligibility

        if self.wave_done:
            self.ready_own = set()
            return holds
        sup = station.supervisor
        own = np.flatnonzero(self.own)
        if any(sup.state(self.setup.sysids[i]) is not State.WAITING for i in own):
            self.wave_done = True                 # one of ours engaged (or was taken over): the wave has begun
            self.ready_own = set()
            return holds
        self.ready_own = {int(i) for i in own if not holds[i] and not eligibility(
            tracks[i], sup.aircraft[self.setup.sysids[i]].min_airspeed_mps, sup.limits, wall_now_s)}
        missing = []
        for i in np.flatnonzero(self.remote):
            got = self.bus.latest(self.setup.sysids[i])
            if got is None or not (got.state.engaged or got.state.ready):
                missing.append(int(self.setup.sysids[i]))
        if not self.ready_own:
            return holds
        now = time.monotonic()
        if self._barrier_since_wall_s is None:
            self._barrier_since_wall_s = now
        waited = now - self._barrier_since_wall_s
        if not missing or waited > FLEET_BARRIER_WALL_S:
            self._event("fleet_ready" if not missing else "fleet_barrier_timeout", missing=missing,
                        waited_wall_s=round(waited, 3))
            self.wave_done = True
            return holds
        out = list(holds)
        for i in self.ready_own:
            out[i] = (f"waiting for the other shards' aircraft to be ready (at most {FLEET_BARRIER_WALL_S:g} s): "
                      f"the fleet engages together")        # one engage_deferred event per wait
        return out

    # -- publish: own aircraft -----------------------------------------------------------------------------------
    def publish(self, station, pic, dec) -> None:
        """One state per own aircraft with a position (each step, after the commands)."""
        commands = dec.commands if dec is not None else None
        w = dec.w if dec is not None else np.asarray(station.memory.w, dtype=float)
        for i in np.flatnonzero(self.own & pic.known):
            sysid = self.setup.sysids[i]
            lv = station.live[i]
            tr = pic.tracks[i]
            try:
                state = self._own_state(station, i, sysid, lv, tr, pic, w, commands)
                self.bus.publish(state)
                self._last_own[sysid] = state
            except Exception as exc:        # one aircraft's state never stops the loop or the others'
                station.event_limited("bus_publish_failed", sysid=sysid, error=f"{type(exc).__name__}: {exc}")

    def _own_state(self, station, i, sysid, lv, tr, pic, w, commands) -> AircraftState:
        wind = station._wind_vector(tr)
        held = None
        try:
            held = station.link.commander(sysid).held_course_deg
        except Exception:
            held = None
        params = lv.failsafe_params
        home = None
        if tr is not None and tr.home is not None:
            from dscvf_gcs.link.frame import geodetic_to_enu_m
            e, nth, _ = geodetic_to_enu_m(self.setup.origin, *tr.home)
            home = (float(e), float(nth))
        fs = Failsafe.from_ardupilot(params, home, tr.mode if tr is not None else "GUIDED") if params else None
        controlled = bool(pic.controlled[i])
        return AircraftState(
            sysid=sysid, shard=self.spec.index, seq=0,
            vehicle_time_s=float(lv.t_now_s) if lv.t_now_s is not None else 0.0,
            stale_age_s=float(min(max(pic.age_s[i], 0.0), 3600.0)),
            east_m=float(pic.pos_dr[i][0]), north_m=float(pic.pos_dr[i][1]), course_rad=float(pic.course_dr[i]),
            ground_speed_mps=float(pic.speed[i]), airspeed_mps=float(pic.airspeed[i]),
            turn_rate_rps=float(pic.turn_rate[i]), engaged=controlled,
            w=float(w[i]) if controlled else math.nan, w_star=float(station.w_star[i]) if controlled else math.nan,
            ready=(not controlled) and int(i) in self.ready_own,
            stale=bool(pic.stale[i]),
            avoiding=bool(commands.avoiding[i]) if commands is not None else False,
            gamma=float(commands.gamma[i]) if commands is not None else math.nan,
            roll_limit_deg=float(lv.roll_limit_deg), wind_east_mps=float(wind[0]), wind_north_mps=float(wind[1]),
            course_setpoint_rad=float(heading_deg_to_course_rad(held)) if held is not None else math.nan,
            airspeed_setpoint_mps=float(lv.last_speed_mps) if lv.last_speed_mps is not None else math.nan,
            failsafe_after_s=(float(fs.after_s) if fs is not None and fs.after_s is not None else math.nan),
            failsafe_rtl=bool(fs is not None and fs.rtl),
            home_east_m=home[0] if home else math.nan, home_north_m=home[1] if home else math.nan,
            loiter_radius_m=float(fs.loiter_radius_m) if fs is not None else 0.0,
            mode=(tr.mode or "") if tr is not None else "")

    def publish_released(self, station) -> None:
        """After the hand-back: each own aircraft once more, not engaged and stale, in the mode it was left in —
        the others then keep out of a disc r_c + v_max·age at its last position (it may do anything now), not the
        silent model of a commanded aircraft."""
        from dataclasses import replace

        for sysid, last in list(self._last_own.items()):
            track = station._snapshot(sysid)
            mode = (getattr(track, "mode", None) or last.mode)[:12]
            try:
                self.bus.publish(replace(last, engaged=False, w=math.nan, stale=True, avoiding=False, mode=mode))
            except Exception as exc:
                station.event_limited("bus_publish_failed", sysid=sysid, error=f"{type(exc).__name__}: {exc}")

    # -- report --------------------------------------------------------------------------------------------------
    def summary(self) -> dict:
        """summary.json's `shard`."""
        lat = np.array(self.latency_s[-20000:], dtype=float)
        return {"index": self.spec.index, "count": self.spec.count, "own_sysids": self.own_sysids,
                "split": "mission order, contiguous blocks",
                "interest_range_m": round(self.range_m, 1),
                "exchange_latency_wall_s": ({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                                             "max": float(lat.max()), "samples": int(lat.size)} if lat.size else None),
                "remote_silent_events": self.silent_events, "bus": self.bus.counters_dict()}
