"""PX4 fixed-wing dialect (AUTOPILOT_MAVLINK.md, PX4): custom_mode = main << 16 | sub << 24.

GUIDED is Guided Course (AUTO sub mode 19, v1.18+) where the firmware accepts it, else OFFBOARD. Course: in Guided
Course GUIDED_CHANGE_HEADING with param1 = 0; in OFFBOARD SET_POSITION_TARGET_GLOBAL_INT streamed (a point ahead on
the desired line plus the velocity along the course).
"""

import math
import time

from dscvf_gcs.link import mav
from dscvf_gcs.link.acks import AckResult
from dscvf_gcs.link.commander import DEFAULT_SPEED_MPS, Commander, _finite
from dscvf_gcs.link.frame import offset_geodetic

mavlink = mav.mavlink

MODES = {"MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "ACRO": (5, 0), "OFFBOARD": (6, 0),
         "STABILIZED": (7, 0), "AUTO.TAKEOFF": (4, 2), "AUTO.LOITER": (4, 3), "AUTO.MISSION": (4, 4),
         "AUTO.RTL": (4, 5), "AUTO.LAND": (4, 6), "AUTO.GUIDED_COURSE": (4, 19)}
ALIASES = {"LOITER": "AUTO.LOITER", "HOLD": "AUTO.LOITER", "RTL": "AUTO.RTL", "MISSION": "AUTO.MISSION",
           "AUTO": "AUTO.MISSION", "TAKEOFF": "AUTO.TAKEOFF", "LAND": "AUTO.LAND", "GUIDED": "OFFBOARD",
           "GUIDED_COURSE": "AUTO.GUIDED_COURSE"}
GUIDED_COURSE = "AUTO.GUIDED_COURSE"
# answers that mean the firmware has no Guided Course (older than v1.18, or a build without it): OFFBOARD instead
NO_GUIDED_COURSE = (mav.MAV_RESULT_DENIED, mav.MAV_RESULT_UNSUPPORTED, mav.MAV_RESULT_FAILED)
OFFBOARD_MIN_PERIOD_S = 0.1       # stream at <= 10 Hz (PX4 wants >= 2 Hz, COM_OF_LOSS_T 1 s)
OFFBOARD_PRIME_S = 1.0            # setpoints streamed before asking for OFFBOARD (PX4 refuses it otherwise)
OFFBOARD_PRIME_HZ = 5.0
POSITION_TARGET_MASK = 0xFC0      # use position + velocity; ignore acceleration, yaw, yaw rate


def custom_mode(main: int, sub: int) -> int:
    return (main << 16) | (sub << 24)


class PX4Commander(Commander):
    dialect = "px4"
    guided_mode = "OFFBOARD"
    supports_bank = False

    def __init__(self, link, sysid: int, rate_clock: str = "vehicle"):
        super().__init__(link, sysid, rate_clock)
        self._offboard_last_s = 0.0
        self.guided_mode = "OFFBOARD"           # until Guided Course is confirmed (set_mode)
        self._guided_course: bool | None = None  # None: not tried yet; False: refused, OFFBOARD from then on

    def mode_request(self, mode: str) -> tuple[list[float], int]:
        name = ALIASES.get(str(mode).upper(), str(mode).upper())
        if name not in MODES:
            raise ValueError(f"mode {mode!r} is not a PX4 mode; use one of {sorted(MODES) + sorted(ALIASES)}")
        main, sub = MODES[name]
        return [mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub], custom_mode(main, sub)

    def _mode_allows_steering(self) -> bool:
        return self.track.mode not in ("", "MANUAL", "STABILIZED", "ACRO", "ALTCTL", "POSCTL")

    def send_course(self, course_deg_cw_from_north: float, lateral_accel_mps2: float,
                    vehicle_time_s: float | None = None) -> None:
        """As the base (rate limits on `rate_clock`, vehicle_time_s forwarded); in OFFBOARD a position target is
        streamed instead (at most 10 Hz, OFFBOARD_MIN_PERIOD_S)."""
        if self.track.mode == "OFFBOARD" and self.steer_stage == "heading":
            self._offboard_course(course_deg_cw_from_north)
            return
        super().send_course(course_deg_cw_from_north, lateral_accel_mps2, vehicle_time_s)

    def set_mode(self, mode: str, timeout_s: float = 5.0) -> AckResult:
        """As the base. GUIDED: Guided Course first; where the firmware refuses it (NO_GUIDED_COURSE), OFFBOARD,
        and OFFBOARD from then on. OFFBOARD is preceded by ~1 s of setpoints along the current course."""
        if str(mode).upper() == "GUIDED" and self._guided_course is not False:
            result = super().set_mode(GUIDED_COURSE, timeout_s)
            if result.ok:
                self._guided_course, self.guided_mode = True, GUIDED_COURSE
                return result
            if result.result not in NO_GUIDED_COURSE or result.detail.startswith("refused"):
                return result
            self._guided_course = False
            self._emit("guided_course_refused", result=result.result, detail=result.detail)
        if ALIASES.get(str(mode).upper(), str(mode).upper()) == "OFFBOARD" and not self.refusal():
            track = self.track
            course = (90.0 - math.degrees(track.course_rad_enu)) % 360.0 if track.has_position else None
            for _ in range(int(OFFBOARD_PRIME_S * OFFBOARD_PRIME_HZ) if course is not None else 0):
                self._offboard_setpoint(course, self.track)
                time.sleep(1.0 / OFFBOARD_PRIME_HZ)
        result = super().set_mode(mode, timeout_s)
        if result.ok and ALIASES.get(str(mode).upper(), str(mode).upper()) == "OFFBOARD":
            self.guided_mode = "OFFBOARD"
        return result

    def _offboard_course(self, course_deg: float) -> None:
        course = _finite("course_deg_cw_from_north", course_deg, "pass degrees clockwise from north") % 360.0
        if self._refused("course"):
            return
        now = time.monotonic()
        track = self.track
        if now - self._offboard_last_s < OFFBOARD_MIN_PERIOD_S or not track.has_position:
            return
        self._offboard_setpoint(course, track)

    def _offboard_setpoint(self, course: float, track) -> None:
        """A point 2 s ahead on the line along `course` plus the velocity along it (PX4 path mode)."""
        now = time.monotonic()
        self._offboard_last_s = now
        speed = track.groundspeed_mps if track.groundspeed_mps > 1.0 else DEFAULT_SPEED_MPS
        north, east = math.cos(math.radians(course)), math.sin(math.radians(course))
        lat, lon = offset_geodetic(track.lat_deg, track.lon_deg, track.alt_amsl_m, 2 * speed * east,
                                   2 * speed * north)
        time_ms = int((now - self._t0) * 1000) & 0xFFFFFFFF
        self._send(mavlink.MAVLink_set_position_target_global_int_message(
            time_ms, self.sysid, self.compid, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_TARGET_MASK,
            round(lat * 1e7), round(lon * 1e7), track.alt_rel_m, speed * north, speed * east, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0))

    def set_airspeed(self, airspeed_mps: float, timeout_s: float = 3.0) -> AckResult:
        """DO_CHANGE_SPEED: param1 0 = airspeed, param2 m/s, param3 -1 = throttle unchanged."""
        speed = _finite("airspeed_mps", airspeed_mps, "pass an airspeed in m/s")
        return self._blocking(mav.MAV_CMD_DO_CHANGE_SPEED,
                              lambda c: self.command_long(mav.MAV_CMD_DO_CHANGE_SPEED, [0, speed, -1], c),
                              timeout_s, "DO_CHANGE_SPEED")

    def set_altitude(self, alt_rel_m: float, timeout_s: float = 3.0) -> AckResult:
        """DO_CHANGE_ALTITUDE: param1 metres AMSL (converted from above-home with the latest telemetry)."""
        alt = _finite("alt_rel_m", alt_rel_m, "pass an altitude in metres above home")
        track = self.track
        offset = track.alt_amsl_m - track.alt_rel_m
        if not math.isfinite(offset):
            raise ValueError(f"sysid {self.sysid}: no GLOBAL_POSITION_INT yet, cannot convert alt_rel_m to AMSL")
        return self._blocking(mav.MAV_CMD_DO_CHANGE_ALTITUDE,
                              lambda c: self.command_long(mav.MAV_CMD_DO_CHANGE_ALTITUDE,
                                                          [alt + offset, mav.MAV_FRAME_GLOBAL], c),
                              timeout_s, "DO_CHANGE_ALTITUDE")
