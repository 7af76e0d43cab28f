"""ArduPlane-compatible MAVLink endpoint for one simulated aircraft (AUTOPILOT_MAVLINK.md is the specification).

The endpoint is protocol only: it owns no socket and no clock. The fleet worker (sim/rig/fleet.py) feeds it the
messages addressed to its aircraft (`handle_message`) and calls `update()` after every vehicle step; the endpoint
writes encoded packets through the `send_bytes` callable it was given. All timing uses the vehicle clock
(`SimVehicle.time_boot_ms`), so a sped-up rig streams at the vehicle's rates, exactly like ArduPilot SITL.

What a client sees (source system = MAV_SYSID, component 1):
- HEARTBEAT at 1 Hz: type FIXED_WING (1), autopilot ARDUPILOTMEGA (3), base_mode with CUSTOM_MODE_ENABLED and
  SAFETY_ARMED, custom_mode = ArduPlane mode number, system_status ACTIVE (CRITICAL while a failsafe is active).
- Streams with ArduPilot-like default rates (DEFAULT_RATES_HZ), changed by MAV_CMD_SET_MESSAGE_INTERVAL (511:
  param2 µs, -1 off, 0 default), queried by MAV_CMD_GET_MESSAGE_INTERVAL (510), one-shot by
  MAV_CMD_REQUEST_MESSAGE (512); REQUEST_DATA_STREAM (66) sets whole groups, as the firmware does.
- Commands with the firmware's results (COMMAND_ACK 0 ACCEPTED, 2 DENIED, 3 UNSUPPORTED, 4 FAILED), see
  `_command`. GUIDED_CHANGE_* as COMMAND_LONG are UNSUPPORTED unless `slew_commands_long=True` (firmware >= 4.5).
- SET_ATTITUDE_TARGET (roll from the quaternion when the mask asks for roll, e.g. 0xC6) in GUIDED only, never ACKed.
- The parameter protocol over `Autopilot.params`; STATUSTEXT (WARNING) on refusals and failsafes.
- The mission protocol for the MISSION, FENCE and RALLY lists, stored per aircraft (sim/rig/mission_protocol.py).
- No MAVFTP: AUTOPILOT_VERSION does not advertise it and every FILE_TRANSFER_PROTOCOL request is answered with a
  NAK (UnknownCommand), so a GCS (MAVProxy, QGC) falls back to the parameter protocol at once.
- Packets whose target_system is another sysid (or target_component another component) are ignored; HEARTBEATs
  from MAV_GCS_SYSID (default 255) feed `Autopilot.gcs_heartbeat` (GCS failsafe).

The GCS failsafe runs on the vehicle clock, as in ArduPilot SITL: with the rig sped up X times, a GCS must send
its heartbeat at 1 Hz of vehicle time (X Hz of wall time), or FS_LONG_TIMEOUT (5 s) expires after 5/X wall seconds.
"""
from __future__ import annotations

import math
import os
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")
from sim.rig.mission_protocol import MissionProtocol  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

COMPONENT_ID = 1                     # MAV_COMP_ID_AUTOPILOT1
GCS_SYSID_DEFAULT = 255

# ArduPlane custom_mode numbers (AUTOPILOT_MAVLINK.md "ArduPlane modes and commands").
MODE_NUMBERS = {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "TRAINING": 3, "ACRO": 4, "FBWA": 5, "FBWB": 6,
                "CRUISE": 7, "AUTOTUNE": 8, "AUTO": 10, "RTL": 11, "LOITER": 12, "TAKEOFF": 13,
                "AVOID_ADSB": 14, "GUIDED": 15, "THERMAL": 24}
MODE_NAMES = {number: name for name, number in MODE_NUMBERS.items()}
SIMULATED_MODES = ("MANUAL", "CIRCLE", "FBWA", "AUTO", "RTL", "LOITER", "TAKEOFF", "GUIDED")
GUIDED_LIKE_MODES = ("AUTO", "RTL", "LOITER", "GUIDED", "CIRCLE", "TAKEOFF", "AVOID_ADSB", "THERMAL")

ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
SEVERITY_WARNING, SEVERITY_INFO = 4, 6

# Message ids the endpoint can stream or send on request.
HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT, ATTITUDE, GLOBAL_POSITION_INT = 0, 1, 2, 24, 30, 33
NAV_CONTROLLER_OUTPUT, VFR_HUD, POSITION_TARGET_GLOBAL_INT, AUTOPILOT_VERSION, WIND = 62, 74, 87, 148, 168
HOME_POSITION = 242

# Default stream rates (Hz, vehicle clock), close to what ArduPilot SITL streams to a GCS.
DEFAULT_RATES_HZ = {HEARTBEAT: 1.0, SYS_STATUS: 1.0, SYSTEM_TIME: 0.2, GPS_RAW_INT: 2.0, ATTITUDE: 10.0,
                    GLOBAL_POSITION_INT: 5.0, NAV_CONTROLLER_OUTPUT: 2.0, VFR_HUD: 4.0,
                    POSITION_TARGET_GLOBAL_INT: 2.0, WIND: 1.0, HOME_POSITION: 0.2}
ONE_SHOT_ONLY = (AUTOPILOT_VERSION,)
MAX_RATE_HZ = 60.0                   # the fleet worker steps every 1/60 s of vehicle time
PARAMS_PER_UPDATE = 5                # PARAM_REQUEST_LIST is answered as a stream, this many a step (300 per vehicle
                                     # s); a new request restarts it, as in ArduPilot, so requests cannot pile up

# REQUEST_DATA_STREAM groups (MAV_DATA_STREAM ids) -> message ids, as ArduPilot maps them.
DATA_STREAM_GROUPS = {1: (), 2: (SYS_STATUS, GPS_RAW_INT, NAV_CONTROLLER_OUTPUT, POSITION_TARGET_GLOBAL_INT),
                      3: (), 6: (GLOBAL_POSITION_INT,), 10: (ATTITUDE,), 11: (VFR_HUD,), 12: (WIND, SYSTEM_TIME)}

# COMMAND ids (numeric: pymavlink's enum is incomplete for some of these).
CMD_NAV_LOITER_UNLIM, CMD_NAV_RETURN_TO_LAUNCH, CMD_NAV_TAKEOFF = 17, 20, 22
CMD_DO_SET_MODE, CMD_DO_CHANGE_SPEED, CMD_DO_REPOSITION = 176, 178, 192
CMD_COMPONENT_ARM_DISARM, CMD_GET_HOME_POSITION = 400, 410
CMD_GET_MESSAGE_INTERVAL, CMD_SET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE = 510, 511, 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
CMD_GUIDED_CHANGE_SPEED, CMD_GUIDED_CHANGE_ALTITUDE, CMD_GUIDED_CHANGE_HEADING = 43000, 43001, 43002
SLEW_COMMANDS = (CMD_GUIDED_CHANGE_SPEED, CMD_GUIDED_CHANGE_ALTITUDE, CMD_GUIDED_CHANGE_HEADING)

FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 0, 3, 5, 6
ABSOLUTE_FRAMES, RELATIVE_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_INT), (FRAME_GLOBAL_RELATIVE_ALT,
                                                                     FRAME_GLOBAL_RELATIVE_ALT_INT)

BASE_MODE_CUSTOM, BASE_MODE_GUIDED, BASE_MODE_STABILIZE, BASE_MODE_MANUAL_INPUT, BASE_MODE_ARMED = 1, 8, 16, 64, 128
STATE_ACTIVE, STATE_CRITICAL = 4, 5
FORCE_DISARM_MAGIC = 21196.0

# SYS_STATUS sensor bits: gyro, accel, mag, abs/diff pressure, GPS, rate/attitude/yaw/z/xy control, motors,
# AHRS, battery, pre-arm checks passed.
SENSORS_PRESENT = 0x1 | 0x2 | 0x4 | 0x8 | 0x10 | 0x20 | 0x400 | 0x800 | 0x1000 | 0x2000 | 0x4000 | 0x8000 | \
    0x200000 | 0x2000000 | 0x10000000
SENSOR_GEOFENCE = 0x100000

# Parameter types as ArduPlane reports them (everything else REAL32).
PARAM_TYPE_REAL32, PARAM_TYPE_INT8, PARAM_TYPE_INT16 = 9, 2, 4
PARAM_TYPES = {"MAV_SYSID": PARAM_TYPE_INT16, "MAV_GCS_SYSID": PARAM_TYPE_INT16, "SYSID_THISMAV": PARAM_TYPE_INT16,
               "SYSID_MYGCS": PARAM_TYPE_INT16, "FS_GCS_ENABL": PARAM_TYPE_INT8, "FS_LONG_ACTN": PARAM_TYPE_INT8,
               "FS_SHORT_ACTN": PARAM_TYPE_INT8, "WP_LOITER_RAD": PARAM_TYPE_INT16}

FIRMWARE_VERSION = (4, 4, 0)         # what AUTOPILOT_VERSION reports (before 4.5: slew commands COMMAND_INT only)
CAPABILITIES = 0x0000FBCF            # MISSION_FLOAT|PARAM_FLOAT|MISSION_INT|COMMAND_INT|SET_ATT|SET_POS_GLOBAL|
                                     # MISSION_FENCE|MISSION_RALLY|MAVLINK2|...; not FTP (0x20)
FTP_OP_NAK, FTP_ERR_UNKNOWN_COMMAND = 129, 7


def _nav_value(nav, key: str, default: float = 0.0) -> float:
    """Autopilot.nav as an object or a mapping; missing keys give the default."""
    if nav is None:
        return default
    value = nav.get(key, default) if isinstance(nav, dict) else getattr(nav, key, default)
    return default if value is None else value


def _wrap360(deg: float) -> float:
    return deg % 360.0


def _as_int(value: float, default: int = -1) -> int:
    """A float command parameter as an integer; NaN/inf (unused parameters) give the default."""
    return int(value) if math.isfinite(value) else default


def _round_finite(value: float) -> float:
    return float(round(value)) if math.isfinite(value) else value


def _clamp_int(value: float, lo: int, hi: int) -> int:
    if not math.isfinite(value):
        return lo
    return int(max(lo, min(hi, round(value))))


def roll_from_quaternion(q) -> float:
    """Euler roll (rad) of a MAVLink quaternion [w, x, y, z]."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))


def attitude_mask_has_roll(type_mask: int) -> bool:
    """ArduPlane reads roll from SET_ATTITUDE_TARGET when, with the mask inverted, the roll(-rate) bit or the
    attitude bit alone is set: 0xC6 (ignore pitch/yaw rates, throttle, 'attitude') means roll only."""
    wanted = (type_mask ^ 0xFF) & 0b10000111
    return bool(wanted & 0b10000001) or wanted == 0b10000000


class MavlinkEndpoint:
    """One aircraft's MAVLink face. `vehicle` follows the SimVehicle contract (sim/rig/vehicle.py)."""

    def __init__(self, vehicle, sysid: int, send_bytes: Callable[[bytes], None], slew_commands_long: bool = False):
        self.vehicle = vehicle
        self.autopilot = vehicle.autopilot
        self.sysid = int(sysid)
        self.slew_commands_long = slew_commands_long
        self._send_bytes = send_bytes
        self.mav = mavlink.MAVLink(self, srcSystem=self.sysid, srcComponent=COMPONENT_ID)
        self._interval_ms: dict[int, float | None] = {mid: 1000.0 / hz for mid, hz in DEFAULT_RATES_HZ.items()}
        self._next_due_ms: dict[int, float] = {mid: 0.0 for mid in DEFAULT_RATES_HZ}
        self._failsafe_seen = 0
        self._sender_map = self._senders()
        self._after_ack: list[int] = []
        self._earliest_due_ms = 0.0
        self._param_stream: list[str] = []    # names still to send for the last PARAM_REQUEST_LIST
        self.missions = MissionProtocol(self.mav, lambda: tuple(self.vehicle.home))
        self.packets_sent = 0
        self.commands_handled = 0

    # ---------------------------------------------------------------- output
    def write(self, data: bytes) -> None:
        """pymavlink's MAVLink object writes encoded packets here."""
        self.packets_sent += 1
        self._send_bytes(bytes(data))

    def _now_ms(self) -> int:
        return int(self.vehicle.time_boot_ms)

    def statustext(self, text: str, severity: int = SEVERITY_WARNING) -> None:
        self.mav.statustext_send(severity, text[:50].encode("ascii", "replace"))

    def _ack(self, msg, command: int, result: int) -> None:
        self.mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    # ---------------------------------------------------------------- streaming
    def update(self) -> None:
        """Send every stream that is due on the vehicle clock; report new failsafe events."""
        now_ms = self._now_ms()
        if self._param_stream:
            names = self._param_names()
            for name in self._param_stream[:PARAMS_PER_UPDATE]:
                self._send_param(name, names.index(name), len(names))
            del self._param_stream[:PARAMS_PER_UPDATE]
        if len(self.autopilot.failsafe_events) > self._failsafe_seen:
            events = self.autopilot.failsafe_events
            while self._failsafe_seen < len(events):
                self._report_failsafe(events[self._failsafe_seen])
                self._failsafe_seen += 1
        if now_ms < self._earliest_due_ms:
            return
        earliest = math.inf
        for mid, interval_ms in self._interval_ms.items():
            if interval_ms is None:
                continue
            due_ms = self._next_due_ms.get(mid, 0.0)
            if now_ms >= due_ms:
                self.send_message(mid)
                # keep the phase, but never burst to catch up
                due_ms += interval_ms
                if due_ms <= now_ms:
                    due_ms = now_ms + interval_ms
                self._next_due_ms[mid] = due_ms
            earliest = min(earliest, due_ms)
        self._earliest_due_ms = earliest

    def _report_failsafe(self, event) -> None:
        """Autopilot.failsafe_events entries are (time_s, kind, action), e.g. (12.0, 'gcs', 'RTL')."""
        try:
            _, kind, action = event
        except (TypeError, ValueError):
            kind, action = str(event), ""
        if kind == "gcs":
            self.statustext(f"Failsafe. Long event on: GCS lost, action {action}")
        elif kind.endswith("_cleared"):
            self.statustext("Long failsafe cleared", SEVERITY_INFO)
        else:
            self.statustext(f"Failsafe. {kind} event: {action}")

    def send_message(self, mid: int) -> bool:
        """Encode and send one message by id; False if this endpoint does not produce it."""
        sender = self._sender_map.get(mid)
        if sender is None:
            return False
        sender()
        return True

    def _senders(self) -> dict:
        return {HEARTBEAT: self._send_heartbeat, SYS_STATUS: self._send_sys_status, SYSTEM_TIME: self._send_system_time,
                GPS_RAW_INT: self._send_gps_raw_int, ATTITUDE: self._send_attitude,
                GLOBAL_POSITION_INT: self._send_global_position_int, NAV_CONTROLLER_OUTPUT: self._send_nav_controller,
                VFR_HUD: self._send_vfr_hud, POSITION_TARGET_GLOBAL_INT: self._send_position_target,
                WIND: self._send_wind, HOME_POSITION: self._send_home_position,
                AUTOPILOT_VERSION: self._send_autopilot_version}

    def mode_number(self) -> int:
        return MODE_NUMBERS.get(self.autopilot.mode, 0)

    def base_mode(self) -> int:
        mode = self.autopilot.mode
        flags = BASE_MODE_CUSTOM | BASE_MODE_MANUAL_INPUT   # stick mixing on, as the default
        if getattr(self.vehicle, "armed", True):       # a crashed vehicle reports disarmed
            flags |= BASE_MODE_ARMED
        if mode != "MANUAL":
            flags |= BASE_MODE_STABILIZE
        if mode in GUIDED_LIKE_MODES:
            flags |= BASE_MODE_GUIDED
        return flags

    def _send_heartbeat(self) -> None:
        failsafe = bool(getattr(self.autopilot, "failsafe_active", False))
        self.mav.heartbeat_send(mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, self.base_mode(),
                                self.mode_number(), STATE_CRITICAL if failsafe else STATE_ACTIVE, 3)

    def _send_sys_status(self) -> None:
        # present = enabled = healthy; GEOFENCE healthy but absent, as ArduPilot reports a fence-less plane
        self.mav.sys_status_send(SENSORS_PRESENT, SENSORS_PRESENT, SENSORS_PRESENT | SENSOR_GEOFENCE,
                                 200, 12600, 1000, 90, 0, 0, 0, 0, 0, 0)

    def _send_system_time(self) -> None:
        self.mav.system_time_send(0, self._now_ms())

    def _send_gps_raw_int(self) -> None:
        v = self.vehicle
        self.mav.gps_raw_int_send(self._now_ms() * 1000, 3, int(round(v.lat_deg * 1e7)), int(round(v.lon_deg * 1e7)),
                                  int(round(v.alt_amsl_m * 1000)), 121, 200,
                                  _clamp_int(v.groundspeed_mps * 100, 0, 65534),
                                  _clamp_int(_wrap360(v.course_deg) * 100, 0, 35999), 10)

    def _send_attitude(self) -> None:
        v = self.vehicle
        self.mav.attitude_send(self._now_ms(), v.roll_rad, v.pitch_rad, math.remainder(v.yaw_rad, 2 * math.pi),
                               v.p_rps, v.q_rps, v.r_rps)

    def _send_global_position_int(self) -> None:
        v = self.vehicle
        hdg_cdeg = _clamp_int(_wrap360(math.degrees(v.yaw_rad)) * 100, 0, 35999)
        self.mav.global_position_int_send(self._now_ms(), int(round(v.lat_deg * 1e7)), int(round(v.lon_deg * 1e7)),
                                          int(round(v.alt_amsl_m * 1000)), int(round(v.alt_rel_m * 1000)),
                                          _clamp_int(v.vn_mps * 100, -32768, 32767),
                                          _clamp_int(v.ve_mps * 100, -32768, 32767),
                                          _clamp_int(v.vd_mps * 100, -32768, 32767), hdg_cdeg)

    def _send_nav_controller(self) -> None:
        nav = getattr(self.autopilot, "nav", None)
        self.mav.nav_controller_output_send(
            float(_nav_value(nav, "nav_roll")), float(_nav_value(nav, "nav_pitch")),
            _clamp_int(_nav_value(nav, "nav_bearing"), -32768, 32767),
            _clamp_int(_nav_value(nav, "target_bearing"), -32768, 32767),
            _clamp_int(_nav_value(nav, "wp_dist"), 0, 65535), float(_nav_value(nav, "alt_error")),
            float(_nav_value(nav, "aspd_error")), float(_nav_value(nav, "xtrack_error")))

    def _send_vfr_hud(self) -> None:
        v = self.vehicle
        self.mav.vfr_hud_send(v.airspeed_mps, v.groundspeed_mps, _clamp_int(_wrap360(math.degrees(v.yaw_rad)), 0, 359),
                              _clamp_int(v.throttle_frac * 100, 0, 100), v.alt_amsl_m, -v.vd_mps)

    def _send_position_target(self) -> None:
        """Where the navigation controller is heading (ArduPlane sends next_WP_loc, AMSL, position only)."""
        nav = getattr(self.autopilot, "nav", None)
        lat = _nav_value(nav, "target_lat_deg", None)
        lon = _nav_value(nav, "target_lon_deg", None)
        if lat is None or lon is None:
            lat, lon = self.vehicle.lat_deg, self.vehicle.lon_deg
        alt_amsl_m = _nav_value(nav, "target_alt_amsl_m", None)
        if alt_amsl_m is None:
            alt_amsl_m = self.vehicle.alt_amsl_m + float(_nav_value(nav, "alt_error"))
        self.mav.position_target_global_int_send(self._now_ms(), FRAME_GLOBAL_INT, 0xFF8, int(round(lat * 1e7)),
                                                 int(round(lon * 1e7)), alt_amsl_m, 0, 0, 0, 0, 0, 0, 0, 0)

    def _send_wind(self) -> None:
        v = self.vehicle
        self.mav.wind_send(_wrap360(v.wind_from_deg), v.wind_speed_mps, 0.0)

    def _send_home_position(self) -> None:
        lat, lon, alt = self.vehicle.home
        self.mav.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                    0, 0, 0, [1, 0, 0, 0], 0, 0, 0, self._now_ms() * 1000)

    def _send_autopilot_version(self) -> None:
        major, minor, patch = FIRMWARE_VERSION
        flight_sw = (major << 24) | (minor << 16) | (patch << 8) | 255   # FIRMWARE_VERSION_TYPE_OFFICIAL
        self.mav.autopilot_version_send(CAPABILITIES, flight_sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                        self.sysid)

    # ---------------------------------------------------------------- intervals
    def message_interval_us(self, mid: int) -> int:
        """MESSAGE_INTERVAL semantics: -1 off (or not streamable), else the interval in µs."""
        interval_ms = self._interval_ms.get(mid)
        return -1 if interval_ms is None else int(round(interval_ms * 1000))

    def set_message_interval(self, mid: int, interval_us: float) -> int:
        if mid not in self._sender_map or mid in ONE_SHOT_ONLY:
            return FAILED
        if interval_us < 0:
            self._interval_ms[mid] = None
        elif interval_us == 0:
            hz = DEFAULT_RATES_HZ.get(mid)
            self._interval_ms[mid] = None if hz is None else 1000.0 / hz
        else:
            self._interval_ms[mid] = max(interval_us / 1000.0, 1000.0 / MAX_RATE_HZ)
        self._next_due_ms[mid] = self._now_ms()
        self._earliest_due_ms = 0.0
        return ACCEPTED

    def _request_data_stream(self, msg) -> None:
        groups = DATA_STREAM_GROUPS.keys() if msg.req_stream_id == 0 else (msg.req_stream_id,)
        for group in groups:
            for mid in DATA_STREAM_GROUPS.get(group, ()):
                if msg.start_stop == 0 or msg.req_message_rate == 0:
                    self._interval_ms[mid] = None
                else:
                    self._interval_ms[mid] = max(1000.0 / msg.req_message_rate, 1000.0 / MAX_RATE_HZ)
                self._next_due_ms[mid] = self._now_ms()
        self._earliest_due_ms = 0.0

    # ---------------------------------------------------------------- input
    def accepts(self, msg) -> bool:
        """Addressed to this aircraft (or broadcast)?"""
        target_system = getattr(msg, "target_system", 0)
        if target_system not in (0, self.sysid):
            return False
        return getattr(msg, "target_component", 0) in (0, COMPONENT_ID)

    def handle_message(self, msg) -> None:
        """Process one decoded message from any link (ignored when addressed elsewhere)."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.get_srcSystem() == self._gcs_sysid():
                self.autopilot.gcs_heartbeat(self._now_ms() / 1000.0)
            return
        if kind == "BAD_DATA" or not self.accepts(msg):
            return
        if self.missions.handle(msg):
            return
        handler = {"COMMAND_LONG": self._command_long, "COMMAND_INT": self._command_int,
                   "SET_MODE": self._set_mode_message, "SET_ATTITUDE_TARGET": self._set_attitude_target,
                   "PARAM_REQUEST_LIST": self._param_request_list, "PARAM_REQUEST_READ": self._param_request_read,
                   "PARAM_SET": self._param_set, "REQUEST_DATA_STREAM": self._request_data_stream,
                   "SET_POSITION_TARGET_GLOBAL_INT": self._set_position_target_global_int,
                   "FILE_TRANSFER_PROTOCOL": self._file_transfer_protocol}.get(kind)
        if handler is not None:
            handler(msg)

    def _gcs_sysid(self) -> int:
        params = self.autopilot.params
        return int(params.get("MAV_GCS_SYSID", params.get("SYSID_MYGCS", GCS_SYSID_DEFAULT)))

    def _command_long(self, msg) -> None:
        self.commands_handled += 1
        if msg.command in SLEW_COMMANDS or msg.command == CMD_DO_REPOSITION:
            if not self.slew_commands_long:
                self._ack(msg, msg.command, UNSUPPORTED)   # firmware < 4.5: these exist as COMMAND_INT only
                return
            frame = FRAME_GLOBAL_RELATIVE_ALT
            scale = 1e7 if msg.command == CMD_DO_REPOSITION else 1.0      # degrees -> degE7
            x, y = _as_int(_round_finite(msg.param5 * scale), 0), _as_int(_round_finite(msg.param6 * scale), 0)
            result = self._command(msg.command, frame, msg.param1, msg.param2, msg.param3, msg.param4, x, y,
                                   msg.param7, msg)
        else:
            result = self._command(msg.command, FRAME_GLOBAL_RELATIVE_ALT, msg.param1, msg.param2, msg.param3,
                                   msg.param4, msg.param5, msg.param6, msg.param7, msg)
        self._ack(msg, msg.command, result)
        self._send_after_ack()

    def _command_int(self, msg) -> None:
        self.commands_handled += 1
        result = self._command(msg.command, msg.frame, msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y,
                               msg.z, msg)
        self._ack(msg, msg.command, result)
        self._send_after_ack()

    def _send_after_ack(self) -> None:
        while self._after_ack:
            self.send_message(self._after_ack.pop(0))

    # ---------------------------------------------------------------- commands
    def _command(self, command: int, frame: int, p1: float, p2: float, p3: float, p4: float, x, y, z: float,
                 msg) -> int:
        """The firmware's result for one command (COMMAND_INT field names; COMMAND_LONG maps param5..7 to x, y, z)."""
        if command == CMD_DO_SET_MODE:
            return self._set_mode(_as_int(p1, 0), _as_int(p2))
        if command == CMD_SET_MESSAGE_INTERVAL:
            return self.set_message_interval(_as_int(p1), p2 if math.isfinite(p2) else 0)
        if command == CMD_GET_MESSAGE_INTERVAL:
            self.mav.message_interval_send(_as_int(p1, 0) & 0xFFFF, self.message_interval_us(_as_int(p1)))
            return ACCEPTED
        if command == CMD_REQUEST_MESSAGE:
            if _as_int(p1) not in self._sender_map:
                return FAILED
            self._after_ack.append(_as_int(p1))   # the firmware queues it: it follows the ACK
            return ACCEPTED
        if command == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send_autopilot_version()
            return ACCEPTED
        if command == CMD_GET_HOME_POSITION:
            self._send_home_position()
            return ACCEPTED
        if command == CMD_GUIDED_CHANGE_HEADING:
            return self._guided_change_heading(p1, p2, p3)
        if command == CMD_GUIDED_CHANGE_SPEED:
            return self._guided_change_speed(p1, p2)
        if command == CMD_GUIDED_CHANGE_ALTITUDE:
            return self._guided_change_altitude(frame, z)
        if command == CMD_DO_REPOSITION:
            return self._do_reposition(frame, p2, p3, x, y, z)
        if command == CMD_DO_CHANGE_SPEED:
            return self._do_change_speed(p1, p2)
        if command == CMD_NAV_LOITER_UNLIM:
            return ACCEPTED if self.autopilot.set_mode("LOITER") else FAILED
        if command == CMD_NAV_RETURN_TO_LAUNCH:
            return ACCEPTED if self.autopilot.set_mode("RTL") else FAILED
        if command == CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p1, p2)
        if command == CMD_NAV_TAKEOFF:
            return FAILED       # ArduPlane: a takeoff command needs a QuadPlane; fixed-wings take off in TAKEOFF/AUTO
        return UNSUPPORTED

    def _set_mode(self, base_mode: int, custom_mode: int) -> int:
        if not base_mode & BASE_MODE_CUSTOM:
            return DENIED
        name = MODE_NAMES.get(custom_mode)
        if name is None:
            self.statustext(f"No such mode {custom_mode}")
            return FAILED
        if name not in SIMULATED_MODES:
            self.statustext(f"Mode change to {name} failed: not simulated")
            return FAILED
        if not self.autopilot.set_mode(name):
            self.statustext(f"Mode change to {name} failed")
            return FAILED
        return ACCEPTED

    def _set_mode_message(self, msg) -> None:
        # ArduPilot ACKs the SET_MODE message with a COMMAND_ACK whose command is the message id (11).
        self._ack(msg, mavlink.MAVLINK_MSG_ID_SET_MODE, self._set_mode(msg.base_mode, msg.custom_mode))

    def _in_guided(self) -> bool:
        return self.autopilot.mode == "GUIDED"

    def _guided_change_heading(self, heading_type: float, heading_deg: float, accel_mps2: float) -> int:
        if not self._in_guided():
            return FAILED
        if not (0.0 <= heading_deg < 360.0):
            return DENIED
        kind = _as_int(heading_type)
        if kind == 2:                       # HEADING_TYPE_DEFAULT: back to normal GUIDED
            self.autopilot.guided_clear_heading()
            return ACCEPTED
        if kind not in (0, 1):
            return DENIED
        # param3 is a lateral acceleration (m/s^2); the firmware floors it at 0.05. Type 1 (yaw heading) is flown
        # as a course: the rig's heading loop has no separate yaw-heading mode.
        accel = float(accel_mps2) if math.isfinite(accel_mps2) else 0.05
        if self.autopilot.guided_course(heading_deg, max(accel, 0.05)) is False:
            return FAILED
        return ACCEPTED

    def _guided_change_speed(self, speed_type: float, airspeed_mps: float) -> int:
        if not self._in_guided():
            return FAILED
        if _as_int(speed_type) != 0:        # only airspeed
            return DENIED
        return ACCEPTED if self.autopilot.guided_speed(float(airspeed_mps)) else FAILED

    def _alt_rel_m(self, frame: int, alt_m: float) -> float | None:
        if frame in RELATIVE_FRAMES:
            return float(alt_m)
        if frame in ABSOLUTE_FRAMES:
            return float(alt_m) - float(self.vehicle.home[2])
        return None

    def _guided_change_altitude(self, frame: int, alt_m: float) -> int:
        if not self._in_guided():
            return FAILED
        if alt_m == -1.0 or alt_m == 0.0:
            return DENIED
        alt_rel_m = self._alt_rel_m(frame, alt_m)
        if alt_rel_m is None:
            return DENIED                   # terrain and local frames are not supported
        return ACCEPTED if self.autopilot.guided_altitude(alt_rel_m) else FAILED

    def _do_reposition(self, frame: int, flags: float, radius_m: float, lat_e7, lon_e7, alt_m: float) -> int:
        lat_e7, lon_e7 = int(lat_e7), int(lon_e7)
        if not (-900000000 <= lat_e7 <= 900000000 and -1800000000 <= lon_e7 <= 1800000000):
            return DENIED
        if lat_e7 == 0 and lon_e7 == 0:
            return DENIED                   # Location::sanitize would replace it: the firmware refuses
        alt_rel_m = None
        if math.isfinite(alt_m):
            if alt_m == 0.0 and frame in RELATIVE_FRAMES:
                return DENIED
            alt_rel_m = self._alt_rel_m(frame, alt_m)
            if alt_rel_m is None:
                return DENIED
        change_mode = bool(_as_int(flags, 0) & 1)
        if not (change_mode or self._in_guided()):
            return FAILED
        radius = float(radius_m) if math.isfinite(radius_m) and radius_m > 0 else None
        self.autopilot.reposition(lat_e7 / 1e7, lon_e7 / 1e7, radius_m=radius, alt_rel_m=alt_rel_m)
        return ACCEPTED

    def _do_change_speed(self, speed_type: float, speed_mps: float) -> int:
        if self.autopilot.mode not in ("GUIDED", "AUTO", "RTL", "LOITER", "CIRCLE"):
            return FAILED
        if _as_int(speed_type) != 0 or not speed_mps > 0:
            return FAILED                   # the rig changes airspeed only (no minimum-groundspeed mode)
        return ACCEPTED if self.autopilot.guided_speed(float(speed_mps)) else FAILED

    def _arm_disarm(self, arm: float, force: float) -> int:
        if arm == 1.0:
            return ACCEPTED                 # already armed: the firmware accepts and does nothing
        if arm == 0.0:
            if force == FORCE_DISARM_MAGIC:
                self.statustext("Disarm refused: forced disarm not simulated")
                return DENIED
            self.statustext("Disarm refused: flying")
            return FAILED
        return UNSUPPORTED

    def _set_attitude_target(self, msg) -> None:
        if not self._in_guided():
            return                          # the firmware ignores it outside GUIDED (no ACK either way)
        if attitude_mask_has_roll(msg.type_mask):
            self.autopilot.guided_roll(roll_from_quaternion(msg.q))

    def _set_position_target_global_int(self, msg) -> None:
        """On Plane only the altitude of SET_POSITION_TARGET_GLOBAL_INT is used, in GUIDED."""
        if not self._in_guided() or msg.type_mask & 0x4:       # POSITION_TARGET_TYPEMASK_Z_IGNORE
            return
        alt_rel_m = self._alt_rel_m(msg.coordinate_frame, msg.alt)
        if alt_rel_m is None:
            self.statustext("Invalid coord frame in SET_POSTION_TARGET_GLOBAL_INT")
            return
        self.autopilot.guided_altitude(alt_rel_m)

    def _file_transfer_protocol(self, msg) -> None:
        """MAVFTP is not simulated: NAK UnknownCommand for the request's opcode (payload header: seq u16, session,
        opcode, size, req_opcode, burst_complete, padding, offset u32; then data)."""
        request = bytes(msg.payload)
        seq = (request[0] | request[1] << 8) + 1 & 0xFFFF
        header = bytes([seq & 0xFF, seq >> 8, request[2], FTP_OP_NAK, 1, request[3], 0, 0, 0, 0, 0, 0])
        payload = header + bytes([FTP_ERR_UNKNOWN_COMMAND])
        self.mav.file_transfer_protocol_send(0, msg.get_srcSystem(), msg.get_srcComponent(),
                                             list(payload.ljust(251, b"\0")))

    # ---------------------------------------------------------------- parameters
    def _param_names(self) -> list[str]:
        return sorted(self.autopilot.params)

    def _send_param(self, name: str, index: int, count: int) -> None:
        value = float(self.autopilot.params[name])
        self.mav.param_value_send(name.encode("ascii"), value, PARAM_TYPES.get(name, PARAM_TYPE_REAL32), count, index)

    def _param_request_list(self, msg) -> None:
        self._param_stream = self._param_names()      # sent by update(), PARAMS_PER_UPDATE a step

    def _param_request_read(self, msg) -> None:
        names = self._param_names()
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index], msg.param_index, len(names))
            return
        name = _param_id(msg.param_id)
        if name in self.autopilot.params:
            self._send_param(name, names.index(name), len(names))

    def _param_set(self, msg) -> None:
        """Taken within the parameter's range (autopilot.PARAM_RANGES); refused otherwise and always for NaN/inf:
        the answer is then the unchanged value, as ArduPilot answers a set it does not take, and a STATUSTEXT
        naming the parameter and its range. Unknown names get no answer, as from the firmware."""
        name = _param_id(msg.param_id)
        if name not in self.autopilot.params:
            return
        refusal = self.autopilot.set_param(name, float(msg.param_value))
        if refusal is not None:
            self.statustext(refusal)
        names = self._param_names()
        self._send_param(name, names.index(name), len(names))


def _param_id(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\x00", 1)[0].strip()
