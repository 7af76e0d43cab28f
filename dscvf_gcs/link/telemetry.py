"""Decode telemetry messages into SI-unit field updates for a VehicleTrack (AUTOPILOT_MAVLINK.md, Telemetry).

Pure functions: message -> dict of VehicleTrack attribute updates. Absurd values raise BadTelemetry, so the
caller counts the packet as bad and drops it (NaN, latitude outside ±90°, speeds above 200 m/s, ...).
"""

import math

MAX_SPEED_MPS = 200.0
MAX_WIND_MPS = 100.0
ALT_RANGE_M = (-1000.0, 50000.0)


class BadTelemetry(ValueError):
    pass


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise BadTelemetry(f"{name}: non-finite value {v!r}")


def _speed_ok(name: str, speed_mps: float, limit_mps: float = MAX_SPEED_MPS) -> None:
    if abs(speed_mps) > limit_mps:
        raise BadTelemetry(f"{name}: {speed_mps:.1f} m/s exceeds {limit_mps:.0f} m/s")


def course_enu_rad(vn_mps: float, ve_mps: float) -> float:
    """Course over ground, counter-clockwise from east (ENU convention of dscvf_gcs.field)."""
    return math.atan2(vn_mps, ve_mps)


def global_position_int(msg) -> dict:
    lat_deg, lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
    alt_amsl_m, alt_rel_m = msg.alt * 1e-3, msg.relative_alt * 1e-3
    vn, ve, vd = msg.vx * 1e-2, msg.vy * 1e-2, msg.vz * 1e-2
    if not -90.0 <= lat_deg <= 90.0 or not -180.0 <= lon_deg <= 180.0:
        raise BadTelemetry(f"GLOBAL_POSITION_INT: lat {lat_deg} / lon {lon_deg} outside ±90 / ±180 deg")
    if not ALT_RANGE_M[0] <= alt_amsl_m <= ALT_RANGE_M[1]:
        raise BadTelemetry(f"GLOBAL_POSITION_INT: altitude {alt_amsl_m:.0f} m AMSL is absurd")
    groundspeed = math.hypot(vn, ve)
    _speed_ok("GLOBAL_POSITION_INT ground speed", math.hypot(groundspeed, vd))
    out = dict(lat_deg=lat_deg, lon_deg=lon_deg, alt_amsl_m=alt_amsl_m, alt_rel_m=alt_rel_m,
               vn_mps=vn, ve_mps=ve, vd_mps=vd, groundspeed_mps=groundspeed, time_boot_ms=int(msg.time_boot_ms),
               heading_deg=None if msg.hdg == 65535 else msg.hdg * 1e-2)
    out["course_rad_enu"] = course_enu_rad(vn, ve) if groundspeed > 0.5 else None  # None: keep from yaw
    return out


def attitude(msg) -> dict:
    _finite("ATTITUDE", msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
    if abs(msg.roll) > 2 * math.pi or abs(msg.pitch) > 2 * math.pi or abs(msg.yaw) > 2 * math.pi:
        raise BadTelemetry(f"ATTITUDE: angle out of range (roll {msg.roll}, pitch {msg.pitch}, yaw {msg.yaw} rad)")
    return dict(roll_rad=msg.roll, pitch_rad=msg.pitch, yaw_rad=msg.yaw, roll_rate_rps=msg.rollspeed,
                pitch_rate_rps=msg.pitchspeed, yaw_rate_rps=msg.yawspeed,
                attitude_time_boot_ms=int(msg.time_boot_ms))


def vfr_hud(msg) -> dict:
    _finite("VFR_HUD", msg.airspeed, msg.groundspeed, msg.alt, msg.climb)
    _speed_ok("VFR_HUD airspeed", msg.airspeed)
    _speed_ok("VFR_HUD groundspeed", msg.groundspeed)
    return dict(airspeed_mps=float(msg.airspeed), throttle_pct=int(msg.throttle), climb_mps=float(msg.climb))


def wind(msg) -> dict:
    _finite("WIND", msg.direction, msg.speed, msg.speed_z)
    _speed_ok("WIND speed", msg.speed, MAX_WIND_MPS)
    return dict(wind=(float(msg.direction) % 360.0, float(msg.speed)))   # (from_deg, speed_mps)


def sys_status(msg) -> dict:
    return dict(battery_voltage_v=msg.voltage_battery * 1e-3 if msg.voltage_battery != 65535 else None,
                battery_remaining_pct=msg.battery_remaining if msg.battery_remaining >= 0 else None)


def home_position(msg) -> dict:
    lat_deg, lon_deg = msg.latitude * 1e-7, msg.longitude * 1e-7
    if not -90.0 <= lat_deg <= 90.0 or not -180.0 <= lon_deg <= 180.0:
        raise BadTelemetry(f"HOME_POSITION: lat {lat_deg} / lon {lon_deg} outside ±90 / ±180 deg")
    return dict(home=(lat_deg, lon_deg, msg.altitude * 1e-3))


def param_value(msg) -> tuple[str, float]:
    name = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
    name = name.rstrip("\x00")
    _finite(f"PARAM_VALUE {name}", msg.param_value)
    return name, float(msg.param_value)


DECODERS = {
    "GLOBAL_POSITION_INT": global_position_int,
    "ATTITUDE": attitude,
    "VFR_HUD": vfr_hud,
    "WIND": wind,
    "SYS_STATUS": sys_status,
    "HOME_POSITION": home_position,
}
