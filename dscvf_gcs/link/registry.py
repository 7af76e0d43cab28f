"""Vehicle registry by sysid, built from vehicle heartbeats; source binding, duplicate-sysid and reconnect/reboot
detection.

AUTOPILOT_MAVLINK.md (Identity): heartbeats of GCSs and other components (type GCS, autopilot INVALID, payloads)
never register a vehicle. With `allowed_sysids` (the mission's) other sysids are counted, never registered.

Binding (AUTOPILOT_MAVLINK.md, Identity and hostile links): a vehicle is bound to the source - connection, peer
address and autopilot component - of its first heartbeat. A packet claiming its sysid from any other source is
counted and dropped (a `foreign_source` event, rate-limited), never taken as its telemetry, its mode or a reason to
refuse commands. A vehicle heartbeat from elsewhere is remembered as a rival claim: the supervisor does not engage
an aircraft whose sysid another source claimed within DUPLICATE_WINDOW_S (two aircraft with one sysid are refused
at engagement, never mid-flight). The binding moves only to the same connection and host after the bound source
has been silent for REBIND_AFTER_S (a tcpin client reconnecting from a new port, an autopilot restarted).
Inconsistent telemetry from the bound source itself (time_boot_ms going back repeatedly, repeated position jumps:
two aircraft behind one radio) marks the sysid duplicate: it is no longer steered, only handed back.
Other ground stations: a GCS heartbeat that is not this GCS's own (sysid, compid and the session token it sends as
custom_mode, fleet.py) is another GCS on the network - ArduPilot forwards a GCS's heartbeat to its other channels
(MAVLink routing), so one heard from an aircraft's link means another GCS is connected to that aircraft. Each is
reported once, and again each time it is heard over one more aircraft's link (`other_gcs`). Each source remembers
the latest one heard through it, which a vehicle's snapshot carries (`other_gcs_on_link`); the supervisor does not
engage an aircraft already in GUIDED while another GCS is on its link (it may be flying it), nor before it has
listened OTHER_GCS_LISTEN_S for one.
time_boot_ms advancing by more than MAX_CLOCK_RATE times the wall time since the last position (plus
CLOCK_JUMP_MARGIN_MS) starts a new timeline (`clock_jump`), as a reboot does: a stale backlog flushed at once, or a
corrupt stamp. The clock estimate is clamped at MAX_CLOCK_RATE (station/timing.py), and a clock that then goes back
counts as an inconsistency (two clocks interleaving).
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
REBIND_AFTER_S = LOST_AFTER_S  # the bound source silent this long: a new source on the same connection and host
FOREIGN_EVENT_PERIOD_S = 10.0  # foreign_source events: one per new source, then at most one per sysid per period
FOREIGN_SOURCES_KEPT = 16      # distinct foreign sources remembered per sysid (the rest are counted as "others")
MAX_CLOCK_RATE = 100.0         # a vehicle clock never runs faster than this against the wall clock (SITL speed-up)
CLOCK_JUMP_MARGIN_MS = 5000    # ... plus this much (a burst of queued packets, a sender's stamp jitter)
OTHER_GCS_WINDOW_S = 5.0       # another GCS heard on an aircraft's link this recently is "on its link"
OTHER_GCS_KEPT = 64            # distinct other GCS identities remembered (the rest counted)
OTHER_GCS_LISTEN_S = 2.5       # a vehicle heard for less than this (wall) may not have let us hear them yet: GCSs
                               # send heartbeats at 1 Hz, so an aircraft already GUIDED waits this long (supervisor)

ARDUPLANE_MODES = {0: "MANUAL", 1: "CIRCLE", 2: "STABILIZE", 3: "TRAINING", 4: "ACRO", 5: "FBWA", 6: "FBWB",
                   7: "CRUISE", 8: "AUTOTUNE", 10: "AUTO", 11: "RTL", 12: "LOITER", 13: "TAKEOFF",
                   14: "AVOID_ADSB", 15: "GUIDED", 17: "QSTABILIZE", 18: "QHOVER", 19: "QLOITER", 20: "QLAND",
                   21: "QRTL", 22: "QAUTOTUNE", 23: "QACRO", 24: "THERMAL", 25: "LOITER_ALT_QLAND"}
PX4_MAIN_MODES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE"}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                      9: "PRECLAND", 10: "VTOL_TAKEOFF",
                      19: "GUIDED_COURSE", 20: "DESCEND"}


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
    source: tuple = ()                     # (connection index, peer address) it is bound to (module docstring)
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
    foreign_packets: int = 0               # packets claiming this sysid from another source: dropped
    rival_heartbeat_wall_s: float = -math.inf   # latest vehicle heartbeat claiming this sysid from another source
    rival_source: str = ""                 # ... and where it came from
    clock_jumps: int = 0                   # positions dropped: time_boot_ms advanced faster than any clock runs
    other_gcs_wall_s: float = -math.inf    # the latest heartbeat of another GCS that came over its link
    other_gcs: str = ""                    # ... which one

    def other_gcs_on_link(self, wall_now_s: float) -> str:
        """The other ground station heard over this vehicle's link within OTHER_GCS_WINDOW_S ('' if none)."""
        return self.other_gcs if wall_now_s - self.other_gcs_wall_s < OTHER_GCS_WINDOW_S else ""

    def rival_claim(self, wall_now_s: float) -> str:
        """Where another vehicle claiming this sysid was heard within DUPLICATE_WINDOW_S ('' if nowhere)."""
        if wall_now_s - self.rival_heartbeat_wall_s < DUPLICATE_WINDOW_S:
            return self.rival_source
        return ""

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
    """Per-sysid bookkeeping for binding and duplicate detection (not part of the snapshot)."""
    bound: tuple = ()                                     # (connection, address, compid) the vehicle is bound to
    bound_rx_wall_s: float = 0.0                          # the latest packet from the bound source
    foreign: dict = field(default_factory=dict)           # foreign (connection, address, compid) -> packets
    foreign_event_wall_s: float = -math.inf               # the latest foreign_source event
    foreign_unreported: int = 0                           # foreign packets since that event
    back_jumps: deque = field(default_factory=deque)      # wall times of time_boot_ms going back
    pos_jumps: deque = field(default_factory=deque)       # wall times of impossible position jumps


class VehicleRegistry:
    """Thread-safe registry; the receiver thread feeds it, everybody else reads snapshots."""

    def __init__(self, on_event: Callable[[dict], None] | None = None,
                 on_reconnect: Callable[[int, str], None] | None = None, allowed_sysids: set[int] | None = None,
                 own_gcs: tuple = (mav.GCS_SYSID, mav.GCS_COMPID, None)):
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
        self.allowed_sysids = None if allowed_sysids is None else frozenset(int(s) for s in allowed_sysids)
        self.unknown_sysids: dict[int, int] = {}     # sysid not in allowed_sysids -> vehicle heartbeats (<= 255 keys)
        self.unknown_autopilots: dict[int, str] = {}  # its autopilot_flavour
        self.unknown_versions: dict[int, tuple] = {}  # its AUTOPILOT_VERSION (major, minor, patch), when it sent one
        self.foreign_packets = 0
        self.own_gcs = tuple(own_gcs)                 # (sysid, compid, heartbeat token) of this GCS
        self.other_gcs: dict[tuple, dict] = {}        # (sysid, compid, token) -> what was heard of it
        self.invited_gcs: set[tuple] = set()          # (sysid, compid, token) of --forward peers (forward.py)
        self.invited_heartbeats = 0                   # their heartbeats heard back over an aircraft's link
        self._gcs_by_source: dict[tuple, tuple] = {}  # (connection, address) -> (wall s, which) of the latest one

    # -- reading -----------------------------------------------------------------------------------------
    def sysids(self) -> set[int]:
        with self._lock:
            return set(self._tracks)

    def snapshot(self, sysid: int) -> VehicleTrack:
        with self._lock:
            track = self._tracks.get(sysid)
            if track is None:
                known = sorted(self._tracks) or "none yet"
                others = f"; heard but not in the mission: {sorted(self.unknown_sysids)}" if self.unknown_sysids else ""
                raise KeyError(f"sysid {sysid} has sent no vehicle heartbeat (known sysids: {known}{others})")
            snap = copy.copy(track)     # params is replaced, never mutated (PARAM_VALUE): safe to share
            heard = self._gcs_by_source.get(track.source)
            if heard is not None:       # another GCS heard over this vehicle's link (module docstring)
                snap.other_gcs_wall_s, snap.other_gcs = heard
            return snap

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
            bound = self._checks[sysid].bound
            self._checks[sysid] = _Consistency(bound=bound, bound_rx_wall_s=time.time())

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
        if track is None:
            self.unregistered_packets += 1
            if mtype == "AUTOPILOT_VERSION" and sysid in self.unknown_sysids:   # names its sysid parameter
                sw = int(msg.flight_sw_version)
                self.unknown_versions[sysid] = (sw >> 24 & 0xFF, sw >> 16 & 0xFF, sw >> 8 & 0xFF)
            return
        checks = self._checks[sysid]
        if (connection, tuple(address), compid) != checks.bound:
            if (connection, tuple(address)) == checks.bound[:2]:
                self.unregistered_packets += 1       # another component of the vehicle (camera, gimbal): not its
                return                               # telemetry, not foreign either
            self._foreign(track, checks, (connection, tuple(address), compid), mtype, wall_s, events)
            return
        checks.bound_rx_wall_s = wall_s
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
            if msg.type == mav.MAV_TYPE_GCS:
                self._gcs_heartbeat(connection, address, msg, sysid, compid, wall_s, events)
            return
        key = (connection, tuple(address), compid)
        track = self._tracks.get(sysid)
        if track is None:
            if self.allowed_sysids is not None and sysid not in self.allowed_sysids:
                if sysid not in self.unknown_sysids:
                    events.append(dict(event="unknown_vehicle", sysid=sysid, connection=connection,
                                       address=list(address), hint="not in the mission: never registered nor "
                                                                  "commanded; add it to the mission to fly it"))
                self.unknown_sysids[sysid] = self.unknown_sysids.get(sysid, 0) + 1
                self.unknown_autopilots[sysid] = autopilot_flavour(msg.autopilot)
                return
            track = self._tracks[sysid] = VehicleTrack(sysid=sysid, compid=compid, first_seen_wall_s=wall_s)
            self._checks[sysid] = _Consistency(bound=key, bound_rx_wall_s=wall_s)
            events.append(dict(event="vehicle_seen", sysid=sysid, compid=compid, connection=connection,
                               address=list(address), autopilot=autopilot_flavour(msg.autopilot),
                               vehicle_type=int(msg.type)))
        checks = self._checks[sysid]
        if key != checks.bound:
            if not self._may_rebind(checks, key, wall_s):
                track.rival_heartbeat_wall_s = wall_s
                track.rival_source = _describe(key)
                self._foreign(track, checks, key, "HEARTBEAT", wall_s, events)
                return
            events.append(dict(event="vehicle_rebound", sysid=sysid, old=_describe(checks.bound), new=_describe(key),
                               silent_s=round(wall_s - checks.bound_rx_wall_s, 2)))
            checks.bound = key
            track.compid = compid
        checks.bound_rx_wall_s = wall_s
        gap_s = wall_s - track.last_heartbeat_wall_s
        if track.last_heartbeat_wall_s and gap_s > RECONNECT_GAP_S:
            track.reconnects += 1
            events.append(dict(event="vehicle_reconnected", sysid=sysid, gap_s=round(gap_s, 2)))
            reconnects.append((sysid, "heartbeat_gap"))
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

    def _gcs_heartbeat(self, connection, address, msg, sysid, compid, wall_s, events) -> None:
        identity = (sysid, compid, int(msg.custom_mode))
        if identity == self.own_gcs:
            return                                   # our own, echoed back (a broadcast network)
        if identity in self.invited_gcs:             # a --forward peer routed back by an aircraft: invited
            self.invited_heartbeats += 1
            return
        where = (connection, tuple(address))
        if where in self._gcs_by_source or len(self._gcs_by_source) < OTHER_GCS_KEPT:
            self._gcs_by_source[where] = (wall_s, f"sysid {sysid} comp {compid}")
        carriers = [t for t in self._tracks.values() if t.source == where]
        known = self.other_gcs.get(identity)
        if known is None and len(self.other_gcs) >= OTHER_GCS_KEPT:
            return
        if known is None:
            known = self.other_gcs[identity] = dict(sysid=sysid, compid=compid, heartbeats=0, via=[])
        via = sorted(set(known["via"]) | {t.sysid for t in carriers})
        if known["heartbeats"] == 0 or via != known["via"]:     # once, then once per aircraft link it is heard on
            events.append(dict(event="other_gcs", sysid=sysid, compid=compid, connection=connection,
                               address=list(address), via_aircraft=via,
                               hint="another ground station is on the network: if it commands these aircraft "
                                    "too, two commanders fight; stop one of them"))
        known["heartbeats"] += 1
        known["last_wall_s"] = wall_s
        known["via"] = via

    def _may_rebind(self, checks: _Consistency, key: tuple, wall_s: float) -> bool:
        """The bound source went silent and the new one is on the same connection and host (module docstring)."""
        (conn, addr, _), (old_conn, old_addr, _) = key, checks.bound
        same_host = conn == old_conn and addr[:1] == old_addr[:1]
        return same_host and wall_s - checks.bound_rx_wall_s > REBIND_AFTER_S

    def _foreign(self, track, checks: _Consistency, key: tuple, mtype: str, wall_s: float, events) -> None:
        """A packet claiming this sysid from a source it is not bound to: counted and dropped."""
        self.foreign_packets += 1
        track.foreign_packets += 1
        new_source = key not in checks.foreign
        if new_source and len(checks.foreign) >= FOREIGN_SOURCES_KEPT:
            key, new_source = ("others",), False
        checks.foreign[key] = checks.foreign.get(key, 0) + 1
        checks.foreign_unreported += 1
        if new_source or wall_s - checks.foreign_event_wall_s >= FOREIGN_EVENT_PERIOD_S:
            events.append(dict(event="foreign_source", sysid=track.sysid, source=_describe(key), message=mtype,
                               packets=checks.foreign_unreported, total=track.foreign_packets,
                               bound=_describe(checks.bound),
                               hint="dropped: not from the link this aircraft was first heard on (a spoofer, a "
                                    "replay, or a second aircraft with the same sysid)"))
            checks.foreign_event_wall_s = wall_s
            checks.foreign_unreported = 0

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
        elif continuous and t_ms - old_ms > (MAX_CLOCK_RATE * max(0.0, wall_s - track.last_position_wall_s) * 1e3
                                             + CLOCK_JUMP_MARGIN_MS):
            # faster than any clock runs: a stale backlog flushed at once (a serial buffer), a sender's restart, or a
            # corrupt stamp. A new timeline, as after a reboot: no jump test across it, and should the clock then go
            # back, that counts as an inconsistency (two clocks interleaving)
            track.clock_jumps += 1
            events.append(dict(event="clock_jump", sysid=track.sysid, ahead_ms=int(t_ms - old_ms),
                               wall_s_since=round(wall_s - track.last_position_wall_s, 3)))
            continuous = False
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


def _describe(key: tuple) -> str:
    if len(key) < 3:
        return "other sources"
    conn, addr, compid = key
    where = f"{addr[0]}:{addr[1]}" if len(addr) >= 2 else str(addr)
    return f"connection {conn} {where} comp {compid}"


def _ground_distance_m(lat1_deg, lon1_deg, lat2_deg, lon2_deg) -> float:
    """Equirectangular distance: accurate to < 0.1 % below a few km (enough for jump detection)."""
    r_m = 6371008.8
    mean_lat = math.radians(0.5 * (lat1_deg + lat2_deg))
    dx = math.radians(lon2_deg - lon1_deg) * math.cos(mean_lat)
    dy = math.radians(lat2_deg - lat1_deg)
    return r_m * math.hypot(dx, dy)
