"""The rig's autopilot: ArduPlane-like modes on a Beard and McLain ch. 6 successive-loop structure.

Pure Python, no MAVLink, no JSBSim: the vehicle feeds it sensor values and applies its surface commands.
Two rates (SITL_JSBSIM.md "Autopilot structure"):
  inner(...)  every 1/120 s step: roll (aileron PI-D on phi), pitch (elevator PI-D on theta), rudder
              (yaw damper about the coordinated-turn yaw rate + PI on the lateral specific force: ball-centred
              coordination, as ArduPlane's yaw controller does with its accelerometer).
  outer(...)  every 3rd step (40 Hz): navigation (course, loiter, RTL), altitude -> pitch (with the
              1/cos(phi) lift term), airspeed -> throttle, failsafes, mode logic.
Sign conventions: +aileron rolls right, +elevator pitches nose down, +rudder yaws nose left.
Angles are radians inside; courses are clockwise from north (MAVLink). Airspeeds are equivalent airspeed (EAS),
as ArduPlane's AIRSPEED_* parameters and VFR_HUD are.

ArduPlane behaviour modelled (AUTOPILOT_MAVLINK.md):
- Loiters (LOITER, RTL, GUIDED without a command) use ArduPlane's L1 loiter (NAVL1_PERIOD, NAVL1_DAMPING) on a
  radius scaled by (TAS/EAS)^2 as the firmware does (loiter_radius_effective_m); WP_LOITER_RAD > 0 clockwise.
- GUIDED with no command: loiter about where GUIDED was entered or about the last reposition point.
- guided_course: MAV_CMD_GUIDED_CHANGE_HEADING; proportional course-error -> turn rate -> bank (first order,
  tau COURSE_TAU_S, no integrator: nothing to reset on a new command), bank limit min(atan(a/g),
  ROLL_LIMIT_DEG); no timeout.
- guided_roll: SET_ATTITUDE_TARGET roll-only, clamped to ROLL_LIMIT_DEG, dropped GUIDED_TIMEOUT s after the last one.
- CIRCLE: no navigation, a constant bank of ROLL_LIMIT_DEG / 3 to the right (ArduPlane's CIRCLE mode).
- RTL: back to home at RTL_ALTITUDE (< 0: keep the current altitude), then loiter there (RTL_RADIUS, 0 ->
  WP_LOITER_RAD). AUTO has no mission in the rig: it navigates like RTL (ArduPlane with an empty mission).
- TAKEOFF (already airborne): hold course and climb to TKOFF_ALT, then loiter there.
- FBWA with no pilot input: wings level, hold altitude and AIRSPEED_CRUISE. MANUAL: the trimmed surfaces of the
  spawn (centred sticks), throttle held.
- GCS failsafe (ArduPlane's parameter documentation): FS_GCS_ENABL 0 off, 1 (and 2) in every mode, 3 only in AUTO;
  armed by the first GCS heartbeat, fires when none arrived for FS_LONG_TIMEOUT s. FS_LONG_ACTN: 0 "continue":
  stay in an auto mode (AUTO, GUIDED, LOITER, TAKEOFF, RTL), RTL from MANUAL/FBWA/CIRCLE; 1 RTL; 2 glide (FBWA,
  wings level, throttle off, pitch holds AIRSPEED_CRUISE); 3 (parachute, not modelled) and others -> RTL.
  Rig default FS_LONG_ACTN = 1 (ArduPlane's default is 0, which leaves a GUIDED aircraft on its stale course).
  A returning heartbeat clears the failsafe but, as in ArduPlane, does not restore the previous mode. Only the
  long GCS failsafe is modelled (FS_SHORT_* are listed for parameter-reading clients but unused; no RC link).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from dscvf_gcs.field.physics import G_MPS2, turn_radius_m

MODE_NUMBERS = {"MANUAL": 0, "CIRCLE": 1, "FBWA": 5, "AUTO": 10, "RTL": 11, "LOITER": 12, "TAKEOFF": 13,
                "GUIDED": 15}
MODE_NAMES = {number: name for name, number in MODE_NUMBERS.items()}
AUTO_MODES = ("AUTO", "GUIDED", "LOITER", "TAKEOFF", "RTL")    # FS_LONG_ACTN 0 continues in these

INNER_DT_S = 1.0 / 120.0
OUTER_DIVIDER = 3                 # outer loops at 120 / 3 = 40 Hz
COURSE_TAU_S = 2.5                # GUIDED heading loop, first order (AUTOPILOT_MAVLINK.md: 2-3 s at 20 m/s)
AILERON_MAX_RAD = 0.3491          # surface travel in the models (fcs/*-cmd-norm = 1): aileron, rudder +/-20 deg,
RUDDER_MAX_RAD = 0.3491           # elevator +/-30 deg
ELEVATOR_MAX_RAD = 0.5236

# inner-loop gains, designed at cruise and scheduled with 1/EAS^2 (Beard and McLain ch. 6.3)
ROLL_KP, ROLL_KI, ROLL_KD = 1.2, 1.0, 0.06          # aileron per rad, per rad*s, per rad/s
ROLL_I_ZONE_RAD = math.radians(5.0)
ROLL_I_RATE_RPS = math.radians(2.0)
ROLL_SLEW_RPS = math.radians(90.0)    # bank-demand slew (a roll-rate limit, as ArduPlane's roll time constant)
PITCH_KP, PITCH_KI, PITCH_KD = 3.0, 4.0, 0.45         # elevator per rad, per rad*s, per rad/s
PITCH_I_ZONE_RAD = math.radians(3.0)
YAW_KR, SLIP_KP, SLIP_KI = 0.3, 1.0, 0.7             # rudder per rad/s, per g of lateral specific force, per g*s
# outer loops
ALT_K_PER_S = 0.25                # climb-rate demand per metre of altitude error
CLIMB_ACCEL_MPS2 = 1.0            # slew of the climb-rate demand
GAMMA_KP, GAMMA_KI = 1.0, 0.4     # pitch from flight-path error (climb-rate error / airspeed)
THR_KP, THR_KI = 0.06, 0.04       # throttle per m/s, per m
THR_CLIMB_FF = 0.04               # throttle per m/s of climb-rate demand
THR_CLIMB_KP = 0.04               # throttle per m/s of climb-rate error (energy coupling, TECS in spirit)
GLIDE_KP, GLIDE_KI = 0.03, 0.01   # glide: pitch per m/s of airspeed excess


def default_params(profile: dict, sysid: int) -> dict[str, float]:
    """ArduPlane-named parameters (floats) from an aircraft profile; FS_GCS_ENABL is 1 on the rig."""
    loiter_radius_m = float(profile.get("loiter_radius_m", 80.0))
    return {
        "SYSID_THISMAV": float(sysid), "MAV_SYSID": float(sysid), "MAV_GCS_SYSID": 255.0,
        "SYSID_MYGCS": 255.0, "SYSID_ENFORCE": 0.0, "MAV_OPTIONS": 0.0,   # GCS sysid not enforced (defaults)
        "FENCE_ENABLE": 0.0, "FENCE_ACTION": 1.0,                        # no fence (ArduPlane's defaults)
        "ROLL_LIMIT_DEG": float(profile["roll_limit_deg"]),
        "PTCH_LIM_MAX_DEG": 20.0, "PTCH_LIM_MIN_DEG": -25.0,
        "AIRSPEED_CRUISE": float(profile["cruise_airspeed_mps"]),
        "AIRSPEED_MIN": float(profile["min_airspeed_mps"]),
        "AIRSPEED_MAX": float(profile["max_airspeed_mps"]),
        "WP_LOITER_RAD": loiter_radius_m, "RTL_RADIUS": 0.0, "RTL_ALTITUDE": 100.0, "TKOFF_ALT": 50.0,
        "THR_MAX": 100.0, "THR_MIN": 0.0,
        "NAVL1_PERIOD": 17.0, "NAVL1_DAMPING": 0.75, "NAVL1_LIM_BANK": 0.0,
        "FS_GCS_ENABL": 1.0, "FS_LONG_TIMEOUT": 5.0, "FS_LONG_ACTN": 1.0, "FS_SHORT_TIMEOUT": 1.5,
        "FS_SHORT_ACTN": 0.0, "GUIDED_TIMEOUT": 3.0,
    }


# Every parameter's accepted range for PARAM_SET (SITL_JSBSIM.md "Parameters"): ArduPlane's documented @Range (or
# the span of its @Values) where the firmware documents one; the rig's own bound, marked (rig), where it does not.
# Non-finite values are never taken. THR_MIN 1e30 once drove the throttle to 1e28 and the aircraft into the ground.
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "SYSID_THISMAV": (1.0, 255.0), "MAV_SYSID": (1.0, 255.0), "MAV_GCS_SYSID": (1.0, 255.0),
    "SYSID_MYGCS": (1.0, 255.0),
    "ROLL_LIMIT_DEG": (0.0, 90.0), "PTCH_LIM_MAX_DEG": (0.0, 90.0), "PTCH_LIM_MIN_DEG": (-90.0, 0.0),
    "AIRSPEED_CRUISE": (5.0, 100.0),                   # (rig) none documented; AIRSPEED_MIN/MAX's range
    "AIRSPEED_MIN": (5.0, 100.0), "AIRSPEED_MAX": (5.0, 100.0),
    "WP_LOITER_RAD": (-32767.0, 32767.0), "RTL_RADIUS": (-32767.0, 32767.0),
    "RTL_ALTITUDE": (-1.0, 32767.0),                   # (rig) none documented; -1 keeps the current altitude
    "TKOFF_ALT": (0.0, 200.0),
    "THR_MAX": (0.0, 100.0), "THR_MIN": (-100.0, 100.0),
    "NAVL1_PERIOD": (1.0, 60.0), "NAVL1_DAMPING": (0.6, 1.0), "NAVL1_LIM_BANK": (0.0, 89.0),
    "FS_GCS_ENABL": (0.0, 3.0), "FS_LONG_TIMEOUT": (1.0, 300.0), "FS_LONG_ACTN": (0.0, 5.0),
    "FS_SHORT_TIMEOUT": (1.0, 100.0), "FS_SHORT_ACTN": (0.0, 4.0), "GUIDED_TIMEOUT": (0.0, 10.0),
    "SYSID_ENFORCE": (0.0, 1.0), "MAV_OPTIONS": (0.0, 255.0),   # MAV_OPTIONS: a bitmask (bit 0 enforces the GCS sysid)
    "FENCE_ENABLE": (0.0, 1.0), "FENCE_ACTION": (0.0, 7.0),
}
# the parameters the rig reports as integers (mavlink_endpoint.PARAM_TYPES): a PARAM_SET value is rounded first
INTEGER_PARAMS = ("SYSID_THISMAV", "MAV_SYSID", "MAV_GCS_SYSID", "SYSID_MYGCS", "FS_GCS_ENABL", "FS_LONG_ACTN",
                  "FS_SHORT_ACTN", "WP_LOITER_RAD", "SYSID_ENFORCE", "MAV_OPTIONS", "FENCE_ENABLE", "FENCE_ACTION")


def param_refusal(name: str, value: float) -> str | None:
    """Why a PARAM_SET of `name` to `value` is refused (a short text naming the parameter and its range, as the
    STATUSTEXT the rig sends), or None when it is taken. `name` must be a known parameter."""
    lo, hi = PARAM_RANGES[name]
    if not math.isfinite(value) or not lo <= value <= hi:
        return f"{name} {value:.6g} refused: range {lo:g}..{hi:g}"
    return None


@dataclass
class NavOutput:
    """What NAV_CONTROLLER_OUTPUT and POSITION_TARGET_GLOBAL_INT report (degrees, metres, m/s)."""
    nav_roll: float = 0.0          # demanded bank, deg
    nav_pitch: float = 0.0         # demanded pitch, deg
    nav_bearing: float = 0.0       # demanded course, deg
    target_bearing: float = 0.0    # bearing to the navigation target, deg
    wp_dist: float = 0.0           # distance to the navigation target, m
    alt_error: float = 0.0         # target - current altitude, m
    aspd_error: float = 0.0        # target - current airspeed, m/s
    xtrack_error: float = 0.0      # loiter: distance - radius, m
    target_lat_deg: float | None = None
    target_lon_deg: float | None = None
    target_alt_amsl_m: float | None = None


class EquirectangularFrame:
    """North/east metres about a reference point: equirectangular with the WGS-84 radii of curvature there (not the
    mission's tangent-plane LocalFrame of dscvf_gcs/mission/frame.py: plain floats, cheap at the autopilot's rate).
    Local scale is exact to ~1e-4 within 10 km; positions differ from a tangent-plane ENU by < d^2/R. Targets and
    positions arrive as lat/lon and go through this one frame, so navigation is self-consistent."""

    def __init__(self, lat0_deg: float, lon0_deg: float, alt0_amsl_m: float) -> None:
        a_m, e2 = 6378137.0, 6.69437999014e-3
        s = math.sin(math.radians(lat0_deg))
        w = math.sqrt(1.0 - e2 * s * s)
        self.lat0_deg, self.lon0_deg, self.alt0_amsl_m = lat0_deg, lon0_deg, alt0_amsl_m
        self.m_per_deg_lat = math.radians(a_m * (1.0 - e2) / w ** 3)
        self.m_per_deg_lon = math.radians(a_m / w * math.cos(math.radians(lat0_deg)))

    def to_ne(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        return ((lat_deg - self.lat0_deg) * self.m_per_deg_lat, (lon_deg - self.lon0_deg) * self.m_per_deg_lon)

    def to_latlon(self, north_m: float, east_m: float) -> tuple[float, float]:
        return (self.lat0_deg + north_m / self.m_per_deg_lat, self.lon0_deg + east_m / self.m_per_deg_lon)


def _wrap_pi(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class Autopilot:
    """One aircraft's autopilot. The vehicle calls `outer` at 40 Hz and `inner` at 120 Hz."""

    def __init__(self, profile: dict, sysid: int, frame: EquirectangularFrame, trim_throttle: float = 0.7,
                 turn_pitch_ff_rad: float = 0.12) -> None:
        self.params: dict[str, float] = default_params(profile, sysid)
        self.frame = frame                         # home frame: (0, 0) is home, altitudes relative to home
        sitl = profile.get("sitl", {}) or {}
        self.climb_rate_max_mps = float(sitl.get("climb_rate_max_mps", 3.0))
        self.sink_rate_max_mps = float(sitl.get("sink_rate_max_mps", 3.0))
        self.turn_pitch_ff_rad = float(sitl.get("turn_pitch_ff_rad", turn_pitch_ff_rad))
        self.roll_yaw_ff_s = float(sitl.get("roll_yaw_ff_s", 0.0))
        self.failsafe_events: list[tuple[float, str, str]] = []
        self.failsafe_active = False
        self.nav = NavOutput()
        self.mode = "LOITER"
        self.t_s = 0.0
        # latest sensor values (set by outer)
        self.north_m = self.east_m = self.alt_rel_m = 0.0
        self.course_rad = 0.0
        self.groundspeed_mps = self.eas_mps = self.tas_mps = float(profile["cruise_airspeed_mps"])
        self.climb_mps = 0.0
        self._gain_scale = 1.0
        # demands shared between the loops
        self.roll_cmd_rad = 0.0
        self._roll_slewed_rad = 0.0
        self._roll_cmd_rate_rps = 0.0
        self.pitch_cmd_rad = 0.0
        self._pitch_cmd_rate_rps = 0.0
        self.throttle = float(sitl.get("trim_throttle", trim_throttle))
        self._manual = False
        self._nav_course_rad = 0.0
        # integrators (inner ones start at zero; the vehicle's settle phase fills them with trim)
        self._i_roll = self._i_pitch = self._i_slip = 0.0
        self._i_gamma = 0.0
        self._climb_cmd_mps = 0.0
        self._i_thr = self.throttle
        self._i_glide = -0.03
        self._pitch_trim_rad = 0.05                # pitch in level flight at cruise (updated after settling)
        self._trim_surfaces_rad = (0.0, 0.0, 0.0)
        self._last_gcs_hb_s: float | None = None
        self._reset_targets()
        self._loiter_n = self._loiter_e = 0.0
        self._loiter_radius_m = self.params["WP_LOITER_RAD"]
        self._course_cmd_rad: float | None = None
        self._course_bank_limit_rad = 0.0
        self._roll_guided_rad: float | None = None
        self._roll_guided_t_s = 0.0
        self._glide = False
        self._takeoff_done = False

    # ------------------------------------------------------------------ commands (contract)
    def set_mode(self, mode) -> bool:
        """Change mode by name ('GUIDED') or ArduPlane number (15). Entering LOITER/CIRCLE/GUIDED centres on the
        current position; re-selecting the current mode keeps its state (a retried DO_SET_MODE must not drop a
        heading command). Returns False for an unknown mode."""
        name = MODE_NAMES.get(int(mode)) if isinstance(mode, (int, float)) else str(mode).upper()
        if name not in MODE_NUMBERS:
            return False
        if name == self.mode and not self._glide:
            return True                  # ArduPlane: re-selecting the current mode changes nothing
        self.mode = name
        self._reset_targets()
        self._glide = False
        self._course_cmd_rad = None
        self._roll_guided_rad = None
        self._takeoff_done = False
        self._manual = name == "MANUAL"
        self._loiter_here(self.params["WP_LOITER_RAD"])
        if name in ("RTL", "AUTO"):
            self._loiter_n = self._loiter_e = 0.0
            rtl_radius = self.params["RTL_RADIUS"]
            self._loiter_radius_m = rtl_radius if rtl_radius != 0.0 else self.params["WP_LOITER_RAD"]
            if self.params["RTL_ALTITUDE"] >= 0.0:
                self.alt_target_m = self.params["RTL_ALTITUDE"]
        elif name == "TAKEOFF":
            self._course_cmd_rad = self.course_rad
            self.alt_target_m = max(self.alt_rel_m, self.params["TKOFF_ALT"])
        return True

    def guided_course(self, course_deg: float, lateral_accel_mps2: float) -> bool:
        """GUIDED_CHANGE_HEADING (course over ground). False outside GUIDED or for a course outside [0, 360)."""
        if self.mode != "GUIDED" or not (0.0 <= course_deg < 360.0) or not math.isfinite(lateral_accel_mps2):
            return False
        accel_mps2 = max(float(lateral_accel_mps2), 0.0)
        self._course_cmd_rad = math.radians(course_deg)
        self._course_bank_limit_rad = min(math.atan(accel_mps2 / G_MPS2), self._roll_limit_rad())
        return True

    def guided_clear_heading(self) -> None:
        """Heading type 2: drop the course setpoint, loiter about the guided point again."""
        self._course_cmd_rad = None

    def guided_roll(self, roll_rad: float) -> bool:
        """SET_ATTITUDE_TARGET roll only (GUIDED); clamped to ROLL_LIMIT_DEG; expires after GUIDED_TIMEOUT."""
        if self.mode != "GUIDED" or not math.isfinite(roll_rad):
            return False
        limit = self._roll_limit_rad()
        self._roll_guided_rad = _clip(float(roll_rad), -limit, limit)
        self._roll_guided_t_s = self.t_s
        return True

    def guided_speed(self, airspeed_mps: float) -> bool:
        """New target airspeed (until the next mode change); False outside AIRSPEED_MIN..AIRSPEED_MAX."""
        if not (self.params["AIRSPEED_MIN"] <= airspeed_mps <= self.params["AIRSPEED_MAX"]):
            return False
        self.airspeed_target_mps = float(airspeed_mps)
        return True

    def guided_altitude(self, alt_rel_m: float) -> bool:
        """New target altitude above home (m); False if not finite."""
        if not math.isfinite(alt_rel_m):
            return False
        self.alt_target_m = float(alt_rel_m)
        return True

    def reposition(self, lat_deg: float, lon_deg: float, radius_m: float | None = None,
                   alt_rel_m: float | None = None) -> None:
        """DO_REPOSITION: GUIDED, loiter about (lat, lon) at radius_m (None/0: WP_LOITER_RAD; < 0 anticlockwise)."""
        if self.mode != "GUIDED":
            self.set_mode("GUIDED")
        self._course_cmd_rad = None
        self._roll_guided_rad = None
        self._loiter_n, self._loiter_e = self.frame.to_ne(lat_deg, lon_deg)
        radius = self.params["WP_LOITER_RAD"] if not radius_m else float(radius_m)
        if self.params["WP_LOITER_RAD"] < 0.0 and radius > 0.0:
            radius = -radius           # a positive radius keeps the direction WP_LOITER_RAD sets
        self._loiter_radius_m = radius
        if alt_rel_m is not None and math.isfinite(alt_rel_m):
            self.alt_target_m = float(alt_rel_m)

    def gcs_heartbeat(self, t_s: float | None = None) -> None:
        """A heartbeat from the GCS (sysid MAV_GCS_SYSID); t_s on the vehicle clock (default: now)."""
        self._last_gcs_hb_s = self.t_s if t_s is None else float(t_s)
        if self.failsafe_active:
            self.failsafe_active = False
            self.failsafe_events.append((self._last_gcs_hb_s, "gcs_cleared", self.mode))

    def set_param(self, name: str, value: float) -> str | None:
        """A PARAM_SET of a known parameter: taken (rounded for the integer ones) when within PARAM_RANGES, else
        refused with the reason (param_refusal) and the old value kept."""
        if name in INTEGER_PARAMS and math.isfinite(value):
            value = float(round(value))
        refusal = param_refusal(name, value)
        if refusal is None:
            self.params[name] = float(value)
        return refusal

    # ------------------------------------------------------------------ state
    @property
    def mode_number(self) -> int:
        return MODE_NUMBERS[self.mode]

    @property
    def loiter_center_ne(self) -> tuple[float, float]:
        return self._loiter_n, self._loiter_e

    @property
    def loiter_radius_m(self) -> float:
        return self._loiter_radius_m

    def init_trim(self, pitch_trim_rad: float, elevator_rad: float, throttle: float, aileron_rad: float = 0.0,
                  rudder_rad: float = 0.0) -> None:
        """Seed the integrators with a trim point (the vehicle measures one while settling)."""
        self._pitch_trim_rad = pitch_trim_rad
        self._trim_surfaces_rad = (aileron_rad, elevator_rad, rudder_rad)
        self._i_gamma = 0.0
        self._climb_cmd_mps = 0.0
        self._i_pitch = -elevator_rad / PITCH_KI
        self._i_roll = aileron_rad / ROLL_KI
        self._i_slip = rudder_rad / SLIP_KI
        self._i_thr = self.throttle = throttle

    # ------------------------------------------------------------------ loops
    def outer(self, t_s: float, north_m: float, east_m: float, alt_rel_m: float, vn_mps: float, ve_mps: float,
              vd_mps: float, eas_mps: float, tas_mps: float, roll_rad: float, pitch_rad: float) -> None:
        """Navigation, altitude, airspeed and failsafes (40 Hz). Sets roll_cmd_rad, pitch_cmd_rad, throttle."""
        dt_s = t_s - self.t_s if t_s > self.t_s else 0.0
        self.t_s = t_s
        self.north_m, self.east_m, self.alt_rel_m = north_m, east_m, alt_rel_m
        self.groundspeed_mps = math.hypot(vn_mps, ve_mps)
        if self.groundspeed_mps > 0.5:
            self.course_rad = math.atan2(ve_mps, vn_mps)
        self.eas_mps, self.tas_mps = eas_mps, tas_mps
        self.climb_mps = -vd_mps
        # inner-loop gain schedule: surface effectiveness grows with dynamic pressure ~ EAS^2
        self._gain_scale = _clip((self.params["AIRSPEED_CRUISE"] / max(eas_mps, 5.0)) ** 2, 0.4, 2.5)
        self._check_gcs_failsafe()
        if self.mode == "TAKEOFF" and not self._takeoff_done and alt_rel_m >= self.alt_target_m - 2.0:
            self._takeoff_done = True
            self._course_cmd_rad = None
            self._loiter_here(self.params["WP_LOITER_RAD"])
        roll_cmd = self._lateral()
        rate = (roll_cmd - self.roll_cmd_rad) / dt_s if dt_s > 0.0 else 0.0
        self._roll_cmd_rate_rps = _clip(rate, -ROLL_SLEW_RPS, ROLL_SLEW_RPS)
        self.roll_cmd_rad = roll_cmd
        if self._glide:
            self._glide_longitudinal(dt_s, roll_rad)
        else:
            self._longitudinal(dt_s, roll_rad)
        self._update_nav_output()

    def inner(self, roll_rad: float, pitch_rad: float, p_rps: float, q_rps: float, r_rps: float,
              ny_g: float) -> tuple[float, float, float]:
        """Attitude loops (120 Hz). Returns (aileron, elevator, rudder) in radians of deflection."""
        if self._manual:
            return self._trim_surfaces_rad              # MANUAL with centred sticks: the trimmed surfaces
        dt_s = INNER_DT_S
        scale = self._gain_scale
        tan_roll = math.tan(_clip(roll_rad, -1.2, 1.2))
        # roll: PI on phi, D on p
        # bank demand slewed at ROLL_SLEW_RPS (ArduPlane's roll time constant limits the roll rate the same way)
        step = ROLL_SLEW_RPS * dt_s
        self._roll_slewed_rad += _clip(self.roll_cmd_rad - self._roll_slewed_rad, -step, step)
        e_roll = self._roll_slewed_rad - roll_rad
        # integrate only near a steady setpoint: the integrator holds trims, it must not learn a ramping demand
        if abs(e_roll) < ROLL_I_ZONE_RAD and abs(self._roll_cmd_rate_rps) < ROLL_I_RATE_RPS:
            self._i_roll = _clip(self._i_roll + e_roll * dt_s, -0.1 / ROLL_KI, 0.1 / ROLL_KI)
        # + the aileron that balances the yaw-rate rolling moment of a turn (Cl_r r against Cl_da): the
        #   overbanking tendency, which otherwise shows as a bank overshoot after every roll-in
        aileron = scale * (ROLL_KP * e_roll + ROLL_KI * self._i_roll - ROLL_KD * p_rps) - self.roll_yaw_ff_s * r_rps
        # pitch: PI on theta, D on q less the steady-turn pitch rate r*tan(phi) (ArduPlane's roll feed-forward)
        # and less the demanded pitch rate (no lag behind a ramping demand)
        e_pitch = self.pitch_cmd_rad - pitch_rad
        if abs(e_pitch) < PITCH_I_ZONE_RAD:
            self._i_pitch = _clip(self._i_pitch + e_pitch * dt_s, -0.4 / PITCH_KI, 0.4 / PITCH_KI)
        q_ref = r_rps * tan_roll + self._pitch_cmd_rate_rps
        elevator = scale * (-(PITCH_KP * e_pitch + PITCH_KI * self._i_pitch) + PITCH_KD * (q_rps - q_ref))
        # rudder: yaw damper about the coordinated-turn rate g sin(phi) cos(theta) / V, plus PI driving the body-y
        # specific force ny to zero (sideslip beta > 0 gives ny < 0, and -rudder yaws the nose right into it)
        r_turn = G_MPS2 * math.sin(roll_rad) * math.cos(pitch_rad) / max(self.tas_mps, 5.0)
        self._i_slip = _clip(self._i_slip + ny_g * dt_s, -0.15 / SLIP_KI, 0.15 / SLIP_KI)
        rudder = scale * (YAW_KR * (r_rps - r_turn) + SLIP_KP * ny_g + SLIP_KI * self._i_slip)
        return (_clip(aileron, -AILERON_MAX_RAD, AILERON_MAX_RAD), _clip(elevator, -ELEVATOR_MAX_RAD, ELEVATOR_MAX_RAD),
                _clip(rudder, -RUDDER_MAX_RAD, RUDDER_MAX_RAD))

    # ------------------------------------------------------------------ internals
    def _roll_limit_rad(self) -> float:
        return math.radians(_clip(self.params["ROLL_LIMIT_DEG"], 1.0, 80.0))

    def _reset_targets(self) -> None:
        self.alt_target_m = getattr(self, "alt_rel_m", 0.0)
        self.airspeed_target_mps = self.params["AIRSPEED_CRUISE"]
        self.airspeed_demand_mps = self.airspeed_target_mps       # target raised by the turn stall margin

    def _loiter_here(self, radius_m: float) -> None:
        self._loiter_n, self._loiter_e = self.north_m, self.east_m
        self._loiter_radius_m = radius_m

    def _check_gcs_failsafe(self) -> None:
        enable = int(self.params["FS_GCS_ENABL"])
        if enable == 0 or self._last_gcs_hb_s is None or self.failsafe_active:
            return
        if self.t_s - self._last_gcs_hb_s <= self.params["FS_LONG_TIMEOUT"]:
            return
        if enable == 3 and self.mode != "AUTO":
            return
        self.failsafe_active = True
        action = int(self.params["FS_LONG_ACTN"])
        if action == 0 and self.mode in AUTO_MODES:
            kind = "continue"
        elif action == 2:
            self.set_mode("FBWA")
            self._glide = True
            kind = "glide"
        else:
            self.set_mode("RTL")
            kind = "RTL"
        self.failsafe_events.append((self.t_s, "gcs", kind))

    def _lateral(self) -> float:
        """Bank demand (rad) for the current mode."""
        limit = self._roll_limit_rad()
        mode = self.mode
        if mode == "MANUAL" or mode == "FBWA":
            return 0.0
        if mode == "CIRCLE":
            return limit / 3.0
        if mode == "GUIDED" and self._roll_guided_rad is not None:
            if self.t_s - self._roll_guided_t_s <= self.params["GUIDED_TIMEOUT"]:
                self._nav_course_rad = self.course_rad
                return self._roll_guided_rad
            self._roll_guided_rad = None            # timed out: back to normal GUIDED
        if self._course_cmd_rad is not None and mode in ("GUIDED", "TAKEOFF"):
            return self._course_hold(limit)
        return self._loiter(limit)

    def _course_hold(self, limit_rad: float) -> float:
        """Proportional course error -> turn rate (first order, COURSE_TAU_S) -> bank (coordinated turn)."""
        error = _wrap_pi(self._course_cmd_rad - self.course_rad)
        self._nav_course_rad = self._course_cmd_rad
        rate_rps = error / COURSE_TAU_S
        bank_rad = math.atan(self.tas_mps * rate_rps / G_MPS2)
        bank_limit = min(self._course_bank_limit_rad, limit_rad) if self.mode == "GUIDED" else limit_rad
        return _clip(bank_rad, -bank_limit, bank_limit)

    def loiter_radius_effective_m(self) -> float:
        """The radius actually flown: ArduPlane's L1 loiter scales it with (TAS/EAS)^2 so the bank needed stays
        what it is at sea level; with NAVL1_LIM_BANK > 0 it keeps at least the radius that bank allows."""
        radius = abs(self._loiter_radius_m)
        eas2tas_sq = (self.tas_mps / max(self.eas_mps, 1.0)) ** 2
        bank_limit_deg = _clip(self.params["NAVL1_LIM_BANK"], 0.0, 89.0)
        if bank_limit_deg <= 0.0:
            return radius * eas2tas_sq
        sea_level_radius = float(turn_radius_m(bank_limit_deg, self.airspeed_target_mps))
        return radius * eas2tas_sq if sea_level_radius > radius else max(sea_level_radius * eas2tas_sq, radius)

    def _loiter(self, limit_rad: float) -> float:
        """ArduPlane's L1 loiter (AP_L1_Control, Park et al. L1 guidance), written for the NE frame: a capture
        law that aims at the centre from outside, and on the circle a PD on the radial error plus the centripetal
        acceleration; the lateral acceleration gives the bank, a = g tan(phi). Positive = right turn."""
        p = self.params
        direction = -1.0 if self._loiter_radius_m < 0.0 else 1.0      # +1 clockwise seen from above
        radius = self.loiter_radius_effective_m()
        period_s, damping = max(p["NAVL1_PERIOD"], 1.0), _clip(p["NAVL1_DAMPING"], 0.4, 1.0)
        omega = 2.0 * math.pi / period_s
        v_n, v_e = self.groundspeed_mps * math.cos(self.course_rad), self.groundspeed_mps * math.sin(self.course_rad)
        v_g = max(self.groundspeed_mps, 1.0)
        l1_dist_m = damping * period_s * v_g / math.pi
        dn, de = self.north_m - self._loiter_n, self.east_m - self._loiter_e
        dist = max(math.hypot(dn, de), 0.1)
        un, ue = dn / dist, de / dist                                 # unit vector centre -> aircraft
        v_cross = un * v_e - ue * v_n                                 # > 0: velocity points right of inward
        v_inward = -(un * v_n + ue * v_e)
        nu = _clip(math.atan2(v_cross, v_inward), -0.5 * math.pi, 0.5 * math.pi)
        accel_capture = 4.0 * damping ** 2 * v_g ** 2 / l1_dist_m * math.sin(nu)
        xtrack_m = dist - radius
        v_tangent = direction * v_cross                               # speed along the loiter direction
        accel_pd = omega ** 2 * xtrack_m - 2.0 * damping * omega * v_inward
        if v_inward < 0.0 and v_tangent < 0.0:
            accel_pd = max(accel_pd, 0.0)                             # flying the wrong way: don't turn back out
        accel_centripetal = v_tangent ** 2 / max(0.5 * radius, dist)
        accel_circle = direction * (accel_pd + accel_centripetal)
        capture = xtrack_m > 0.0 and direction * accel_capture < direction * accel_circle
        accel = accel_capture if capture else accel_circle
        # reported nav bearing: toward the centre while capturing, the circle's tangent once on it
        bearing_out = math.atan2(ue, un)
        self._nav_course_rad = bearing_out + math.pi if capture else bearing_out + direction * 0.5 * math.pi
        bank_rad = math.atan(accel / G_MPS2)
        return _clip(bank_rad, -limit_rad, limit_rad)

    def _longitudinal(self, dt_s: float, roll_rad: float) -> None:
        """Altitude -> climb rate -> pitch (with the 1/cos(phi) lift term); airspeed -> throttle."""
        if self.mode == "MANUAL":
            return
        p = self.params
        v = max(self.tas_mps, 5.0)
        climb_target = _clip(ALT_K_PER_S * (self.alt_target_m - self.alt_rel_m), -self.sink_rate_max_mps,
                             self.climb_rate_max_mps)
        step = CLIMB_ACCEL_MPS2 * dt_s           # vertical acceleration limit: no pitch jump on a new altitude
        self._climb_cmd_mps += _clip(climb_target - self._climb_cmd_mps, -step, step)
        climb_cmd = self._climb_cmd_mps
        gamma_err = (climb_cmd - self.climb_mps) / v
        self._i_gamma = _clip(self._i_gamma + GAMMA_KI * gamma_err * dt_s, -0.2, 0.2)
        cos_roll = max(math.cos(roll_rad), 0.3)
        lift_ff = self.turn_pitch_ff_rad * (p["AIRSPEED_CRUISE"] / max(self.eas_mps, 5.0)) ** 2 * (1.0 / cos_roll - 1.0)
        pitch = self._pitch_trim_rad + math.asin(_clip(climb_cmd / v, -0.5, 0.5)) + GAMMA_KP * gamma_err \
            + self._i_gamma + lift_ff
        pitch = _clip(pitch, math.radians(p["PTCH_LIM_MIN_DEG"]), math.radians(p["PTCH_LIM_MAX_DEG"]))
        self._pitch_cmd_rate_rps = (pitch - self.pitch_cmd_rad) / dt_s if dt_s > 0.0 else 0.0
        self.pitch_cmd_rad = pitch
        # throttle
        thr_lo, thr_hi = p["THR_MIN"] / 100.0, p["THR_MAX"] / 100.0
        # stall margin in turns: never below AIRSPEED_MIN * sqrt(load factor) (TECS does the same)
        v_floor = p["AIRSPEED_MIN"] * math.sqrt(1.0 / cos_roll)
        self.airspeed_demand_mps = max(self.airspeed_target_mps, v_floor)
        v_err = self.airspeed_demand_mps - self.eas_mps
        self._i_thr = _clip(self._i_thr + THR_KI * v_err * dt_s, thr_lo, thr_hi)
        self.throttle = _clip(self._i_thr + THR_KP * v_err + THR_CLIMB_FF * climb_cmd
                              + THR_CLIMB_KP * (climb_cmd - self.climb_mps), thr_lo, thr_hi)

    def _glide_longitudinal(self, dt_s: float, roll_rad: float) -> None:
        """Failsafe glide: throttle off, pitch holds AIRSPEED_CRUISE (nose down when slow)."""
        v_err = self.eas_mps - self.params["AIRSPEED_CRUISE"]
        self._i_glide = _clip(self._i_glide + GLIDE_KI * v_err * dt_s, -0.3, 0.2)
        self.pitch_cmd_rad = _clip(self._i_glide + GLIDE_KP * v_err, math.radians(self.params["PTCH_LIM_MIN_DEG"]),
                                   math.radians(self.params["PTCH_LIM_MAX_DEG"]))
        self.throttle = 0.0
        self.alt_target_m = self.alt_rel_m

    def _update_nav_output(self) -> None:
        nav = self.nav
        nav.nav_roll = math.degrees(self.roll_cmd_rad)
        nav.nav_pitch = math.degrees(self.pitch_cmd_rad)
        nav.nav_bearing = math.degrees(self._nav_course_rad) % 360.0
        dn, de = self._loiter_n - self.north_m, self._loiter_e - self.east_m
        nav.target_bearing = math.degrees(math.atan2(de, dn)) % 360.0
        nav.wp_dist = math.hypot(dn, de)
        nav.alt_error = self.alt_target_m - self.alt_rel_m
        nav.aspd_error = self.airspeed_demand_mps - self.eas_mps
        loitering = self._course_cmd_rad is None and self.mode not in ("MANUAL", "FBWA", "CIRCLE")
        nav.xtrack_error = nav.wp_dist - self.loiter_radius_effective_m() if loitering else 0.0
        nav.target_lat_deg, nav.target_lon_deg = self.frame.to_latlon(self._loiter_n, self._loiter_e)
        nav.target_alt_amsl_m = self.frame.alt0_amsl_m + self.alt_target_m
