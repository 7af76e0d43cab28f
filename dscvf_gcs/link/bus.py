"""The fleet's state bus between ground-station shards, over Zenoh (pub/sub, liveliness), peer to peer.

Keys (one mission's bus; `<mission>` is the mission's name with every character outside [A-Za-z0-9_-] made `_`):
- `dscvf/<mission>/uav/<sysid>/state` — one `AircraftState` of an aircraft, put by the shard that commands it, once a
  control step (the mission's rate). A shard subscribes with one key expression per sysid it needs.
- `dscvf/<mission>/shard/<k>` — a liveliness token per running shard k. Zenoh withdraws it when the shard's session
  ends, and when its process dies without a goodbye the peers' transport drops it when the lease expires; every
  subscriber gets a DELETE. `StateBus.alive_shards` is the set of tokens present; `on_shard` reports each change.

Message format, version 2 (`encode` / `decode`): one fixed-layout little-endian struct (`STATE_FORMAT`, 132 bytes):

| field | type | meaning |
|---|---|---|
| `magic` | 2 bytes | `b"DS"` |
| `version` | u8 | 2 |
| `flags` | u8 | bit 0 `engaged` (commanded by its shard, w valid), 1 `stale` (old data: a disc, no velocity), |
| | | 2 `avoiding` (an episode), 3 course setpoint known, 4 airspeed setpoint known, 5 `failsafe_rtl`, 6 home known, |
| | | 7 `ready` (not engaged yet; its shard would engage it now: the fleet's engagement barrier, station/shard.py) |
| `shard` | u16 | the publishing shard's index k |
| `sysid` | u16 | MAVLink system id (1-255); equal to the key's |
| `seq` | u32 | publisher's sequence number (per aircraft, +1 a message) |
| `vehicle_time_s` | f64 | the aircraft's vehicle time (time_boot_ms) the state is dead-reckoned to |
| `stale_age_s` | f32 | the age of the sample behind it when published (s) |
| `sent_wall_s` | f64 | time.time() at publication (the transit time where the hosts' clocks agree) |
| `east_m`, `north_m` | f64 | position in the mission's ENU frame (its `origin`), dead-reckoned to vehicle_time_s |
| `course_rad` | f32 | ground course, ENU (counter-clockwise from east) |
| `ground_speed_mps`, `airspeed_mps` | f32 | measured |
| `turn_rate_rps` | f32 | coordinated turn of the measured roll |
| `w` | f64 | its path coordinate (NaN unless engaged) |
| `gamma` | f32 | the latched γ of its avoidance episode (NaN: none) |
| `roll_limit_deg` | f32 | its bank limit (the stricter of profile and autopilot) |
| `wind_east_mps`, `wind_north_mps` | f32 | its autopilot's wind estimate (else the mission's) |
| `course_setpoint_rad` | f32 | the last course sent to it (ENU; NaN: none) — what it holds if its shard dies |
| `airspeed_setpoint_mps` | f32 | the last airspeed sent (NaN: none) |
| `failsafe_after_s` | f32 | its GCS failsafe's timeout (NaN: no GCS failsafe) |
| `home_east_m`, `home_north_m` | f32 | its home (RTL target), ENU |
| `loiter_radius_m` | f32 | its RTL loiter radius |
| `mode` | 12 bytes | the flight mode's name, ASCII, NUL-padded |
| `w_star` | f64 | its slot w*_i as its shard shared the slots out (station/slots.py; NaN unless engaged) |

A struct, not JSON or msgpack: fixed size (a length check rejects truncation and padding), no parser to exploit,
no dependency, 132 bytes (JSON of the same is about 600), 2 µs to pack and 10 µs to check. A new field is a new
version; a receiver drops versions it does not know. `decode` raises `BadState` (the reason in one line) on
anything malformed or absurd — a wrong size, magic or version, a non-finite required number, a position beyond
10⁶ m, a speed beyond 300 m/s, an age beyond an hour, a sysid outside 1-255 or unlike the key's, a mode not
printable ASCII; the bus drops it, counts it, and reports it at most once per BAD_EVENT_WALL_S per key
(`bus_rejected`), never raising into Zenoh's thread.

Zenoh runs in peer mode with multicast scouting off: `listen` and `connect` are explicit endpoints
(`tcp/127.0.0.1:7447`); peers reached through a connected one are found by gossip.
"""
from __future__ import annotations

import json
import logging
import math
import re
import struct
import threading
import time
from dataclasses import dataclass, field

log = logging.getLogger("dscvf_gcs.link.bus")

VERSION = 2                     # 2: w_star added (1 had none; a shard's slots were not shared)
MAGIC = b"DS"
STATE_FORMAT = "<2sBBHHIdfddd" + "ffff" + "dff" + "ff" + "ff" + "f" + "fff" + "12s" + "d"
STATE_SIZE = struct.calcsize(STATE_FORMAT)
BAD_EVENT_WALL_S = 5.0          # one `bus_rejected` event per key at most this often (the rest are counted)
MAX_POSITION_M = 1.0e6
MAX_SPEED_MPS = 300.0
MAX_AGE_S = 3600.0
MAX_TURN_RATE_RPS = 10.0

F_ENGAGED, F_STALE, F_AVOIDING, F_COURSE_SP, F_AIRSPEED_SP, F_FAILSAFE_RTL, F_HOME, F_READY = (1 << k for k in range(8))


class BadState(ValueError):
    """A state message that is malformed or absurd (the reason in one line)."""


@dataclass
class AircraftState:
    """One aircraft's state as a shard publishes it (the module docstring's table; SI units, ENU)."""
    sysid: int
    shard: int
    seq: int
    vehicle_time_s: float
    stale_age_s: float
    east_m: float
    north_m: float
    course_rad: float
    ground_speed_mps: float
    airspeed_mps: float
    turn_rate_rps: float
    engaged: bool
    w: float = math.nan
    stale: bool = False
    avoiding: bool = False
    gamma: float = math.nan
    roll_limit_deg: float = math.nan
    wind_east_mps: float = 0.0
    wind_north_mps: float = 0.0
    course_setpoint_rad: float = math.nan
    airspeed_setpoint_mps: float = math.nan
    failsafe_after_s: float = math.nan
    failsafe_rtl: bool = False
    home_east_m: float = math.nan
    home_north_m: float = math.nan
    loiter_radius_m: float = 0.0
    mode: str = ""
    sent_wall_s: float = 0.0
    w_star: float = math.nan
    ready: bool = False


def encode(s: AircraftState) -> bytes:
    """The version-2 struct of one state (sent_wall_s as given; StateBus.publish stamps it)."""
    flags = ((F_ENGAGED if s.engaged else 0) | (F_STALE if s.stale else 0) | (F_AVOIDING if s.avoiding else 0)
             | (F_COURSE_SP if math.isfinite(s.course_setpoint_rad) else 0)
             | (F_AIRSPEED_SP if math.isfinite(s.airspeed_setpoint_mps) else 0)
             | (F_FAILSAFE_RTL if s.failsafe_rtl else 0)
             | (F_HOME if math.isfinite(s.home_east_m) and math.isfinite(s.home_north_m) else 0)
             | (F_READY if s.ready and not s.engaged else 0))
    mode = s.mode.encode("ascii", "replace")[:12]
    return struct.pack(
        STATE_FORMAT, MAGIC, VERSION, flags, int(s.shard), int(s.sysid), int(s.seq) & 0xFFFFFFFF,
        float(s.vehicle_time_s), float(s.stale_age_s), float(s.sent_wall_s), float(s.east_m), float(s.north_m),
        float(s.course_rad), float(s.ground_speed_mps), float(s.airspeed_mps), float(s.turn_rate_rps),
        float(s.w), float(s.gamma), float(s.roll_limit_deg), float(s.wind_east_mps), float(s.wind_north_mps),
        float(s.course_setpoint_rad), float(s.airspeed_setpoint_mps), float(s.failsafe_after_s),
        float(s.home_east_m), float(s.home_north_m), float(s.loiter_radius_m), mode, float(s.w_star))


def _finite(name: str, value: float, limit: float) -> float:
    if not math.isfinite(value):
        raise BadState(f"{name} is not finite")
    if abs(value) > limit:
        raise BadState(f"{name} = {value:.6g} beyond ±{limit:g}")
    return value


def decode(data: bytes, key_sysid: int | None = None) -> AircraftState:
    """The state in one message; BadState (the reason) when it is malformed or absurd."""
    if len(data) != STATE_SIZE:
        if len(data) >= 3 and data[:2] == MAGIC and data[2] != VERSION:
            raise BadState(f"version {data[2]} (this station reads {VERSION})")
        raise BadState(f"{len(data)} bytes (a version-{VERSION} state has {STATE_SIZE})")
    (magic, version, flags, shard, sysid, seq, t_s, age_s, sent_s, east, north, course, v_g, v_air, turn, w, gamma,
     roll_lim, wind_e, wind_n, course_sp, air_sp, fs_after, home_e, home_n, loiter_r, mode, w_star) = struct.unpack(
        STATE_FORMAT, data)
    if magic != MAGIC:
        raise BadState(f"magic {magic!r} (not a dscvf state)")
    if version != VERSION:
        raise BadState(f"version {version} (this station reads {VERSION})")
    if not 1 <= sysid <= 255:
        raise BadState(f"sysid {sysid} outside 1-255")
    if key_sysid is not None and sysid != key_sysid:
        raise BadState(f"sysid {sysid} published under the key of sysid {key_sysid}")
    _finite("vehicle_time_s", t_s, 1.0e9)
    if not (math.isfinite(age_s) and 0.0 <= age_s <= MAX_AGE_S):
        raise BadState(f"stale_age_s = {age_s:.6g} outside 0-{MAX_AGE_S:g}")
    _finite("sent_wall_s", sent_s, 1.0e11)
    _finite("east_m", east, MAX_POSITION_M)
    _finite("north_m", north, MAX_POSITION_M)
    _finite("course_rad", course, 100.0)
    for name, v in (("ground_speed_mps", v_g), ("airspeed_mps", v_air)):
        if not (math.isfinite(v) and 0.0 <= v <= MAX_SPEED_MPS):
            raise BadState(f"{name} = {v:.6g} outside 0-{MAX_SPEED_MPS:g}")
    _finite("turn_rate_rps", turn, MAX_TURN_RATE_RPS)
    engaged = bool(flags & F_ENGAGED)
    if engaged:
        _finite("w", w, 1.0e9)
        _finite("w_star", w_star, 1.0e9)
    for name, v, limit in (("gamma", gamma, 1.0e6), ("roll_limit_deg", roll_lim, 90.0),
                           ("wind_east_mps", wind_e, MAX_SPEED_MPS), ("wind_north_mps", wind_n, MAX_SPEED_MPS),
                           ("course_setpoint_rad", course_sp, 100.0), ("airspeed_setpoint_mps", air_sp, MAX_SPEED_MPS),
                           ("failsafe_after_s", fs_after, MAX_AGE_S), ("home_east_m", home_e, MAX_POSITION_M),
                           ("home_north_m", home_n, MAX_POSITION_M), ("loiter_radius_m", loiter_r, MAX_POSITION_M)):
        if math.isfinite(v) and abs(v) > limit:        # NaN: unknown (optional fields)
            raise BadState(f"{name} = {v:.6g} beyond ±{limit:g}")
        if math.isinf(v):
            raise BadState(f"{name} is infinite")
    raw_mode = mode.rstrip(b"\0")
    if any(c < 0x20 or c > 0x7E for c in raw_mode):
        raise BadState("mode is not printable ASCII")
    return AircraftState(
        sysid=sysid, shard=shard, seq=seq, vehicle_time_s=t_s, stale_age_s=age_s, east_m=east, north_m=north,
        course_rad=course, ground_speed_mps=v_g, airspeed_mps=v_air, turn_rate_rps=turn, engaged=engaged,
        w=w if engaged else math.nan, stale=bool(flags & F_STALE), avoiding=bool(flags & F_AVOIDING), gamma=gamma,
        roll_limit_deg=roll_lim, wind_east_mps=wind_e if math.isfinite(wind_e) else 0.0,
        wind_north_mps=wind_n if math.isfinite(wind_n) else 0.0,
        course_setpoint_rad=course_sp if flags & F_COURSE_SP else math.nan,
        airspeed_setpoint_mps=air_sp if flags & F_AIRSPEED_SP else math.nan, failsafe_after_s=fs_after,
        failsafe_rtl=bool(flags & F_FAILSAFE_RTL), home_east_m=home_e if flags & F_HOME else math.nan,
        home_north_m=home_n if flags & F_HOME else math.nan,
        loiter_radius_m=loiter_r if math.isfinite(loiter_r) else 0.0, mode=raw_mode.decode("ascii"),
        sent_wall_s=sent_s, w_star=w_star if engaged else math.nan, ready=bool(flags & F_READY) and not engaged)


def mission_key(name: str) -> str:
    """The mission's name as one key-expression chunk (no `/`, `*`, `$`, `?`, `#`)."""
    chunk = re.sub(r"[^A-Za-z0-9_-]", "_", str(name)) or "_"
    return chunk


def state_key(mission: str, sysid: int) -> str:
    return f"dscvf/{mission_key(mission)}/uav/{int(sysid)}/state"


def shard_key(mission: str, shard: int) -> str:
    return f"dscvf/{mission_key(mission)}/shard/{int(shard)}"


ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|unixsock-stream)/\S+$")


def check_endpoint(endpoint: str, flag: str = "--zenoh") -> str:
    """A Zenoh locator (`tcp/HOST:PORT`); ValueError naming the flag and the fix otherwise."""
    if not ENDPOINT_RE.match(str(endpoint)):
        raise ValueError(f"{flag} {endpoint!r} is not a Zenoh endpoint. Fix: give e.g. tcp/127.0.0.1:7447 "
                         "or tcp/192.168.1.10:7447")
    return str(endpoint)


@dataclass
class Received:
    """The newest state of one aircraft and when it arrived."""
    state: AircraftState
    received_wall_s: float        # time.time() at arrival
    received_mono_s: float        # time.monotonic() at arrival
    count: int = 1
    previous: AircraftState | None = None   # the one before (rates: the w-rate between the two)


@dataclass
class BusCounters:
    published: int = 0
    received: int = 0
    rejected: int = 0
    out_of_order: int = 0
    bytes_out: int = 0
    bytes_in: int = 0
    rejected_by_key: dict = field(default_factory=dict)


class StateBus:
    """One shard's Zenoh session: publishes its aircraft's states, keeps the newest state of each aircraft it
    subscribed to, and the set of live shards (liveliness tokens).

    on_event(kind, **fields): `bus_rejected` (rate-limited per key), `shard_alive`, `shard_lost`; never raises into
    Zenoh's callback threads (a failing sink is logged). on_shard(shard, alive) is called on each token change."""

    def __init__(self, mission: str, shard: int, listen: list[str] | None = None, connect: list[str] | None = None,
                 on_event=None, on_shard=None, token_key: str | None = None):
        self.mission = str(mission)
        self.shard = int(shard)
        self.token_key = token_key or shard_key(self.mission, self.shard)   # a standby declares its own key
        self.listen = [check_endpoint(e, "--zenoh-listen") for e in (listen or [])]
        self.connect = [check_endpoint(e) for e in (connect or [])]
        self._on_event = on_event
        self._on_shard = on_shard
        self._lock = threading.Lock()
        self._latest: dict[int, Received] = {}
        self._subs: dict[int, object] = {}
        self._pubs: dict[int, object] = {}
        self._seq: dict[int, int] = {}
        self._alive: set[int] = set()
        self._lost_wall_s: dict[int, float] = {}
        self._bad_last_wall_s: dict[str, float] = {}
        self.counters = BusCounters()
        self.session = None
        self._token = None
        self._tokens: list = []          # tokens assumed later (assume_shard)
        self._live_sub = None

    # -- session ---------------------------------------------------------------------------------------------
    def open(self) -> "StateBus":
        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        self.session = zenoh.open(conf)
        live = self.session.liveliness()
        self._live_sub = live.declare_subscriber(f"dscvf/{mission_key(self.mission)}/shard/*", self._on_token,
                                                 history=True)
        self._token = live.declare_token(self.token_key)
        return self

    def assume_shard(self, shard: int) -> None:
        """Publish as shard `shard` from now on and hold its token too (a standby taking a dead shard's place:
        the other shards see the token back and its aircraft no longer silent)."""
        self.shard = int(shard)
        self._tokens.append(self.session.liveliness().declare_token(shard_key(self.mission, self.shard)))

    def close(self) -> None:
        """Withdraws the tokens (the others see this shard leave) and closes the session."""
        session, self.session = self.session, None
        if session is None:
            return
        try:
            for token in [self._token, *self._tokens]:
                if token is not None:
                    token.undeclare()
        finally:
            session.close()

    def __enter__(self) -> "StateBus":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- states ------------------------------------------------------------------------------------------------
    def publish(self, state: AircraftState) -> None:
        """Put one own aircraft's state (its seq and sent_wall_s are set here)."""
        sysid = int(state.sysid)
        pub = self._pubs.get(sysid)
        if pub is None:
            pub = self._pubs[sysid] = self.session.declare_publisher(state_key(self.mission, sysid))
        seq = self._seq.get(sysid, 0) + 1
        self._seq[sysid] = seq
        state.seq, state.shard, state.sent_wall_s = seq, self.shard, time.time()
        data = encode(state)
        pub.put(data)
        self.counters.published += 1
        self.counters.bytes_out += len(data)

    def subscribe(self, sysids) -> None:
        """Receive exactly these aircraft (one key expression each); others are undeclared."""
        want = {int(s) for s in sysids}
        for sysid in sorted(set(self._subs) - want):
            self._subs.pop(sysid).undeclare()
        for sysid in sorted(want - set(self._subs)):
            self._subs[sysid] = self.session.declare_subscriber(
                state_key(self.mission, sysid), lambda sample, s=sysid: self._on_sample(s, sample))

    @property
    def subscribed(self) -> set[int]:
        return set(self._subs)

    def latest(self, sysid: int) -> Received | None:
        with self._lock:
            return self._latest.get(int(sysid))

    def _on_sample(self, sysid: int, sample) -> None:
        try:
            data = sample.payload.to_bytes()
            now_wall, now_mono = time.time(), time.monotonic()
            self.counters.bytes_in += len(data)
            try:
                state = decode(data, key_sysid=sysid)
            except BadState as exc:
                self._rejected(str(sample.key_expr), str(exc))
                return
            with self._lock:
                old = self._latest.get(sysid)
                if old is not None and old.state.shard == state.shard and 0 < old.state.seq - state.seq < 2 ** 31:
                    self.counters.out_of_order += 1            # an older message after a newer one: kept out
                    return
                self._latest[sysid] = Received(state, now_wall, now_mono, (old.count + 1) if old else 1,
                                               old.state if old is not None else None)
                self.counters.received += 1
        except Exception as exc:        # nothing raises into Zenoh's thread
            log.error("bus sample of sysid %s not handled: %s: %s", sysid, type(exc).__name__, exc)

    def _rejected(self, key: str, reason: str) -> None:
        self.counters.rejected += 1
        self.counters.rejected_by_key[key] = self.counters.rejected_by_key.get(key, 0) + 1
        now = time.monotonic()
        if now - self._bad_last_wall_s.get(key, -math.inf) >= BAD_EVENT_WALL_S:
            self._bad_last_wall_s[key] = now
            self._event("bus_rejected", key=key, reason=reason, rejected=self.counters.rejected_by_key[key])

    # -- shards' liveliness ------------------------------------------------------------------------------------
    @property
    def alive_shards(self) -> set[int]:
        with self._lock:
            return set(self._alive)

    def lost_wall_s(self, shard: int) -> float | None:
        """time.monotonic() when shard's token went (None: present or never seen)."""
        with self._lock:
            return self._lost_wall_s.get(int(shard))

    def _on_token(self, sample) -> None:
        try:
            import zenoh

            tail = str(sample.key_expr).rsplit("/", 1)[-1]
            if not tail.isdigit():
                self._rejected(str(sample.key_expr), "a shard token that is not a shard index")
                return
            k = int(tail)
            alive = sample.kind == zenoh.SampleKind.PUT
            with self._lock:
                if alive:
                    self._alive.add(k)
                    self._lost_wall_s.pop(k, None)
                else:
                    self._alive.discard(k)
                    self._lost_wall_s[k] = time.monotonic()
            self._event("shard_alive" if alive else "shard_lost", shard=k)
            if self._on_shard is not None:
                self._on_shard(k, alive)
        except Exception as exc:
            log.error("shard token not handled: %s: %s", type(exc).__name__, exc)

    def _event(self, kind: str, **fields) -> None:
        if self._on_event is None:
            return
        try:
            self._on_event(kind, **fields)
        except Exception as exc:
            log.error("bus event %s not recorded: %s: %s", kind, type(exc).__name__, exc)

    def counters_dict(self) -> dict:
        c = self.counters
        return {"published": c.published, "received": c.received, "rejected": c.rejected,
                "out_of_order": c.out_of_order, "bytes_out": c.bytes_out, "bytes_in": c.bytes_in,
                "subscribed": sorted(self._subs), "alive_shards": sorted(self.alive_shards)}
