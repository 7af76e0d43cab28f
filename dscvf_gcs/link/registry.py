"""Vehicle registry by sysid, built from vehicle heartbeats; duplicate-sysid and reconnect/reboot detection.

AUTOPILOT_MAVLINK.md (Identity): heartbeats of GCSs and other components (type GCS, autopilot INVALID, payloads)
never register a vehicle. A sysid heard from two sources at once (another address, connection or autopilot
component) or with inconsistent telemetry (time_boot_ms going back repeatedly, repeated position jumps) is
marked duplicate: the link refuses to command it.
"""

import copy
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from dscvf_gcs.link import mav, telemetry
from dscvf_gcs.link.frame import geodetic_to_enu_m

RECONNECT_GAP_S = 3.0        # heartbeat back after a longer gap: re-request message intervals
LOST_AFTER_S = 3.0           # no heartbeat for longer: vehicle_lost event
DUPLICATE_WINDOW_S = 3.0     # two sources heard within this window claim the same sysid
REBOOT_BACK_MS = 1000        # time_boot_ms going back by more than this: a reboot (once) or a duplicate (repeated)
JUMP_MIN_M = 50.0            # position jumps shorter than this are never called inconsistent
INCONSISTENCY_WINDOW_S = 10.0
INCONSISTENCIES_FOR_DUPLICATE = 2

ARDUPLANE_MODES = {0: "MANUAL", 1: "CIRCLE", 2: "STABILIZE", 3: "TRAINING", 4: "ACRO", 5: "FBWA", 6: "FBWB",
                   7: "CRUISE", 8: "AUTOTUNE", 10: "AUTO", 11: "RTL", 12: "LOITER", 13: "TAKEOFF",
                   14: "AVOID_ADSB", 15: "GUIDED", 17: "QSTABILIZE", 18: "QHOVER", 19: "QLOITER", 20: "QLAND",
                   21: "QRTL", 22: "QAUTOTUNE", 23: "QACRO", 24: "THERMAL", 25: "LOITER_ALT_QLAND"}
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                      9: "PRECLAND", 10: "VTOL_TAKEOFF"}


def autopilot_flavour(autopilot: int) -> str:
    if autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    if autopilot == mav.MAV_AUTOPILOT_PX4:
        return "px4"
    return "unknown"


def mode_name(flavour: str, custom_mode: int) -> str:
    if flavour == "ardupilot":
        return ARDUPLANE_MODES.get(custom_mode, f"MODE_{custom_mode}")
    if flavour == "px4":
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        name = PX4_MAIN_MODES.get(main, f"MAIN_{main}")
        if main == 4:
            return f"AUTO.{PX4_AUTO_SUB_MODES.get(sub, sub)}"
        return name
    return f"MODE_{custom_mode}"


@dataclass
class VehicleTrack:
    """Latest known state of one vehicle, in SI units (angles rad unless named _deg)."""
    sysid: int
    compid: int = 1
    autopilot: str = "unknown"
    vehicle_type: int = 0
    mode: str = ""
    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    armed: bool = False
    source: tuple = ()                     # (connection index, peer address) of the latest heartbeat
    first_seen_wall_s: float = 0.0
    last_heartbeat_wall_s: float = 0.0
    last_position_wall_s: float = 0.0
    lost: bool = False
    time_boot_ms: int | None = None        # of the latest GLOBAL_POSITION_INT
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_amsl_m: float = math.nan
    alt_rel_m: float = math.nan
    vn_mps: float = math.nan
    ve_mps: float = math.nan
    vd_mps: float = math.nan
    course_rad_enu: float = math.nan       # CCW from east, from vn/ve (from yaw when nearly stationary)
    heading_deg: float | None = None
    groundspeed_mps: float = math.nan
    airspeed_mps: float = math.nan
    climb_mps: float = math.nan
    throttle_pct: int | None = None
    roll_rad: float = math.nan
    pitch_rad: float = math.nan
    yaw_rad: float = math.nan
    roll_rate_rps: float = math.nan
    pitch_rate_rps: float = math.nan
    yaw_rate_rps: float = math.nan
    attitude_time_boot_ms: int | None = None
    wind: tuple | None = None              # (from_deg, speed_mps)
    home: tuple | None = None              # (lat_deg, lon_deg, alt_amsl_m)
    battery_voltage_v: float | None = None
    battery_remaining_pct: int | None = None
    params: dict = field(default_factory=dict)
    statustext: str = ""
    duplicate: bool = False
    duplicate_reason: str = ""
    messages_rx: int = 0
    bad_packets: int = 0
    last_bad_reason: str = ""              # why the latest dropped packet was dropped
    reconnects: int = 0
    reboots: int = 0

    @property
    def has_position(self) -> bool:
        return math.isfinite(self.lat_deg)

    def enu_m(self, frame) -> tuple[float, float, float]:
        """(east, north, up) in metres relative to the mission's origin (dscvf_gcs.mission.frame)."""
        if not self.has_position:
            raise ValueError(f"sysid {self.sysid}: no GLOBAL_POSITION_INT received yet, ENU position unknown")
        return geodetic_to_enu_m(frame, self.lat_deg, self.lon_deg, self.alt_amsl_m)


@dataclass
class _Consistency:
    """Per-sysid bookkeeping for duplicate detection (not part of the snapshot)."""
    sources: dict = field(default_factory=dict)           # (connection, address, compid) -> last heartbeat wall s
    back_jumps: deque = field(default_factory=deque)      # wall times of time_boot_ms going back
    pos_jumps: deque = field(default_factory=deque)       # wall times of impossible position jumps


class VehicleRegistry:
    """Thread-safe registry; the receiver thread feeds it, everybody else reads snapshots."""

    def __init__(self, on_event: Callable[[dict], None] | None = None,
                 on_reconnect: Callable[[int, str], None] | None = None):
        self._lock = threading.RLock()
        self.changed = threading.Condition(self._lock)
        self.position_changed = threading.Condition(self._lock)   # only on a new position: a control loop
                                                                   # waiting for fresh ones wakes 1 in ~5 packets
        self._tracks: dict[int, VehicleTrack] = {}
        self._checks: dict[int, _Consistency] = {}
        self._on_event = on_event
        self._on_reconnect = on_reconnect
        self.ignored_heartbeats = 0
        self.unregistered_packets = 0
        self.bad_packets = 0

    # -- reading -----------------------------------------------------------------------------------------
    def sysids(self) -> set[int]:
        with self._lock:
            return set(self._tracks)

    def snapshot(self, sysid: int) -> VehicleTrack:
        with self._lock:
            track = self._tracks.get(sysid)
            if track is None:
                known = sorted(self._tracks) or "none yet"
                raise KeyError(f"sysid {sysid} has sent no vehicle heartbeat (known sysids: {known})")
            return copy.copy(track)     # params is replaced, never mutated (PARAM_VALUE): safe to share

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float, positions_only: bool = False) -> bool:
        """Wait (up to timeout_s) until predicate() holds; predicate runs with the registry locked. positions_only:
        re-check it on new positions only (not on every packet)."""
        deadline = time.monotonic() + timeout_s
        cond = self.position_changed if positions_only else self.changed
        with cond:
            while not predicate():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                cond.wait(min(remaining, 0.1))
            return True

    def track_locked(self, sysid: int) -> VehicleTrack | None:
        """The live track (call only with the registry lock held, e.g. inside wait_until's predicate)."""
        return self._tracks.get(sysid)

    def clear_duplicate(self, sysid: int) -> None:
        """Operator override after the duplicate was resolved (e.g. one aircraft's SYSID_THISMAV changed)."""
        with self._lock:
            self._tracks[sysid].duplicate = False
            self._tracks[sysid].duplicate_reason = ""
            self._checks[sysid] = _Consistency()

    # -- feeding -----------------------------------------------------------------------------------------
    def handle(self, connection: int, address: tuple, msg, wall_s: float | None = None) -> None:
        wall_s = time.time() if wall_s is None else wall_s
        events, reconnects = [], []
        with self.changed:
            self._handle_locked(connection, address, msg, wall_s, events, reconnects)
            self.changed.notify_all()
        self._emit(events)
        for sysid, reason in reconnects:
            if self._on_reconnect is not None:
                self._on_reconnect(sysid, reason)

    def count_bad(self, sysid: int | None) -> None:
        with self._lock:
            self.bad_packets += 1
            if sysid in self._tracks:
                self._tracks[sysid].bad_packets += 1

    def check_timeouts(self, wall_s: float | None = None) -> None:
        wall_s = time.time() if wall_s is None else wall_s
        events = []
        with self._lock:
            for track in self._tracks.values():
                if not track.lost and wall_s - track.last_heartbeat_wall_s > LOST_AFTER_S:
                    track.lost = True
                    events.append(dict(event="vehicle_lost", sysid=track.sysid,
                                       silent_s=round(wall_s - track.last_heartbeat_wall_s, 2)))
        self._emit(events)

    def _emit(self, events: list[dict]) -> None:
        for event in events:
            event.setdefault("wall_s", time.time())
            if self._on_event is not None:
                try:
                    self._on_event(event)
                except Exception:   # a failing event sink never stops the receiver
                    pass

    def _handle_locked(self, connection, address, msg, wall_s, events, reconnects) -> None:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self._heartbeat(connection, address, msg, sysid, compid, wall_s, events, reconnects)
            return
        track = self._tracks.get(sysid)
        if track is None or compid != track.compid:
            self.unregistered_packets += 1
            return
        track.messages_rx += 1
        if mtype == "PARAM_VALUE":
            try:
                name, value = telemetry.param_value(msg)
            except telemetry.BadTelemetry as exc:
                self._bad(track, str(exc))
                return
            track.params = {**track.params, name: value}     # copy-on-write: snapshots share the dict
        elif mtype == "STATUSTEXT":
            text = msg.text.decode(errors="replace") if isinstance(msg.text, bytes) else str(msg.text)
            track.statustext = text.rstrip("\x00")
            events.append(dict(event="statustext", sysid=sysid, severity=int(msg.severity), text=track.statustext))
        elif mtype in telemetry.DECODERS:
            try:
                update = telemetry.DECODERS[mtype](msg)
            except telemetry.BadTelemetry as exc:
                self._bad(track, str(exc))
                return
            if mtype == "GLOBAL_POSITION_INT":
                self._position(track, update, wall_s, events, reconnects)
            else:
                for key, value in update.items():
                    setattr(track, key, value)
                if mtype == "ATTITUDE" and not (track.groundspeed_mps > 0.5):
                    track.course_rad_enu = math.pi / 2 - track.yaw_rad

    def _bad(self, track: VehicleTrack, reason: str = "") -> None:
        self.bad_packets += 1
        track.bad_packets += 1
        track.last_bad_reason = reason

    def _heartbeat(self, connection, address, msg, sysid, compid, wall_s, events, reconnects) -> None:
        if msg.type in mav.NON_VEHICLE_TYPES or msg.autopilot == mav.MAV_AUTOPILOT_INVALID:
            self.ignored_heartbeats += 1
            return
        track = self._tracks.get(sysid)
        if track is None:
            track = self._tracks[sysid] = VehicleTrack(sysid=sysid, compid=compid, first_seen_wall_s=wall_s)
            self._checks[sysid] = _Consistency()
            events.append(dict(event="vehicle_seen", sysid=sysid, compid=compid, connection=connection,
                               address=list(address), autopilot=autopilot_flavour(msg.autopilot),
                               vehicle_type=int(msg.type)))
        else:
            gap_s = wall_s - track.last_heartbeat_wall_s
            if gap_s > RECONNECT_GAP_S:
                track.reconnects += 1
                events.append(dict(event="vehicle_reconnected", sysid=sysid, gap_s=round(gap_s, 2)))
                reconnects.append((sysid, "heartbeat_gap"))
        self._check_sources(track, (connection, tuple(address), compid), wall_s, events)
        if compid != track.compid:
            return     # a second autopilot component of the same sysid: already flagged, keep the first
        track.messages_rx += 1
        flavour = autopilot_flavour(msg.autopilot)
        new_mode = mode_name(flavour, int(msg.custom_mode))
        armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
        if track.mode and new_mode != track.mode:
            events.append(dict(event="mode_changed", sysid=sysid, old=track.mode, new=new_mode))
        if track.last_heartbeat_wall_s and armed != track.armed:
            events.append(dict(event="armed_changed", sysid=sysid, armed=armed))
        if track.lost:
            track.lost = False
        track.autopilot, track.vehicle_type = flavour, int(msg.type)
        track.custom_mode, track.mode, track.base_mode = int(msg.custom_mode), new_mode, int(msg.base_mode)
        track.system_status, track.armed = int(msg.system_status), armed
        track.source = (connection, tuple(address))
        track.last_heartbeat_wall_s = wall_s

    def _check_sources(self, track, key, wall_s, events) -> None:
        sources = self._checks[track.sysid].sources
        sources[key] = wall_s
        for old in [k for k, t in sources.items() if wall_s - t > DUPLICATE_WINDOW_S]:
            del sources[old]
        if len(sources) > 1:
            described = [f"connection {c} {a[0]}:{a[1]} comp {p}" for c, a, p in sources]
            self._mark_duplicate(track, "two sources claim this sysid: " + "; ".join(described), events)

    def _mark_duplicate(self, track: VehicleTrack, reason: str, events) -> None:
        if track.duplicate:
            return
        track.duplicate, track.duplicate_reason = True, reason
        events.append(dict(event="duplicate_sysid", sysid=track.sysid, reason=reason))

    def _inconsistent(self, track, jumps: deque, wall_s, what: str, events) -> bool:
        jumps.append(wall_s)
        while jumps and wall_s - jumps[0] > INCONSISTENCY_WINDOW_S:
            jumps.popleft()
        if len(jumps) >= INCONSISTENCIES_FOR_DUPLICATE:
            self._mark_duplicate(track, f"inconsistent telemetry: {what} {len(jumps)} times in "
                                        f"{INCONSISTENCY_WINDOW_S:.0f} s", events)
            return True
        return False

    def _position(self, track, update: dict, wall_s, events, reconnects) -> None:
        checks = self._checks[track.sysid]
        t_ms, old_ms = update["time_boot_ms"], track.time_boot_ms
        continuous = old_ms is not None
        if continuous and t_ms < old_ms - REBOOT_BACK_MS:
            if not self._inconsistent(track, checks.back_jumps, wall_s, "time_boot_ms went back", events):
                track.reboots += 1
                events.append(dict(event="vehicle_rebooted", sysid=track.sysid, time_boot_ms=t_ms,
                                   previous_time_boot_ms=old_ms))
                reconnects.append((track.sysid, "reboot"))
            continuous = False
        elif continuous and t_ms < old_ms:
            return     # reordered (older) packet: keep the newer state
        if continuous and track.has_position:
            dist_m = _ground_distance_m(track.lat_deg, track.lon_deg, update["lat_deg"], update["lon_deg"])
            dt_s = (t_ms - old_ms) * 1e-3
            if dist_m > JUMP_MIN_M and dist_m > telemetry.MAX_SPEED_MPS * max(dt_s, 0.0) + JUMP_MIN_M:
                self._inconsistent(track, checks.pos_jumps, wall_s, f"position jumped {dist_m:.0f} m", events)
                events.append(dict(event="position_jump", sysid=track.sysid, distance_m=round(dist_m, 1),
                                   dt_s=round(dt_s, 3)))
        course = update.pop("course_rad_enu")
        for key, value in update.items():
            setattr(track, key, value)
        if course is not None:
            track.course_rad_enu = course
        elif math.isfinite(track.yaw_rad):
            track.course_rad_enu = math.pi / 2 - track.yaw_rad
        track.last_position_wall_s = wall_s
        self.position_changed.notify_all()           # (the registry lock is held: _handle_locked)


def _ground_distance_m(lat1_deg, lon1_deg, lat2_deg, lon2_deg) -> float:
    """Equirectangular distance: accurate to < 0.1 % below a few km (enough for jump detection)."""
    r_m = 6371008.8
    mean_lat = math.radians(0.5 * (lat1_deg + lat2_deg))
    dx = math.radians(lon2_deg - lon1_deg) * math.cos(mean_lat)
    dy = math.radians(lat2_deg - lat1_deg)
    return r_m * math.hypot(dx, dy)
