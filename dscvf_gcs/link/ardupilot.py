"""ArduPlane dialect (AUTOPILOT_MAVLINK.md, ArduPlane modes and commands)."""

from dscvf_gcs.field import physics
from dscvf_gcs.link import mav
from dscvf_gcs.link.acks import AckResult
from dscvf_gcs.link.commander import Commander, _finite
from dscvf_gcs.link.registry import ARDUPLANE_MODES

MODE_NUMBERS = {name: number for number, name in ARDUPLANE_MODES.items()}
TURN_RADIUS_PARAMS = ("ROLL_LIMIT_DEG", "AIRSPEED_CRUISE", "AIRSPEED_MIN", "AIRSPEED_MAX", "WP_LOITER_RAD")


class ArduPlaneCommander(Commander):
    dialect = "ardupilot"
    guided_mode = "GUIDED"
    supports_bank = True

    def mode_request(self, mode: str) -> tuple[list[float], int]:
        name = str(mode).upper()
        if name not in MODE_NUMBERS:
            raise ValueError(f"mode {mode!r} is not an ArduPlane mode; use one of {sorted(MODE_NUMBERS)}")
        number = MODE_NUMBERS[name]
        return [mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number], number

    def set_airspeed(self, airspeed_mps: float, timeout_s: float = 3.0) -> AckResult:
        """GUIDED_CHANGE_SPEED (COMMAND_INT): param1 0 = airspeed, param2 m/s (AIRSPEED_MIN..MAX else FAILED)."""
        speed = _finite("airspeed_mps", airspeed_mps, "pass an airspeed in m/s")
        if speed <= 0:
            raise ValueError(f"airspeed_mps must be > 0 (got {speed})")
        msg = self.command_int(mav.MAV_CMD_GUIDED_CHANGE_SPEED, [0, speed, 0, 0])
        return self._blocking(mav.MAV_CMD_GUIDED_CHANGE_SPEED, lambda c: msg, timeout_s, "GUIDED_CHANGE_SPEED")

    def set_altitude(self, alt_rel_m: float, timeout_s: float = 3.0) -> AckResult:
        """GUIDED_CHANGE_ALTITUDE (COMMAND_INT): z metres above home (frame GLOBAL_RELATIVE_ALT)."""
        alt = _finite("alt_rel_m", alt_rel_m, "pass an altitude in metres above home")
        if alt <= 0:
            raise ValueError(f"alt_rel_m must be > 0 metres above home (got {alt}); ArduPlane DENIES 0 or -1")
        msg = self.command_int(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, [0, 0, 0, 0], z=alt,
                               frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT)
        return self._blocking(mav.MAV_CMD_GUIDED_CHANGE_ALTITUDE, lambda c: msg, timeout_s,
                              "GUIDED_CHANGE_ALTITUDE")


def turn_radius_m(params: dict, airspeed_mps: float | None = None) -> float:
    """rho = V^2 / (g tan(phi_max)) from ROLL_LIMIT_DEG and AIRSPEED_CRUISE (or a given speed)."""
    roll_limit_deg = params.get("ROLL_LIMIT_DEG")
    speed = airspeed_mps if airspeed_mps is not None else params.get("AIRSPEED_CRUISE")
    if roll_limit_deg is None or speed is None:
        raise ValueError("turn_radius_m needs ROLL_LIMIT_DEG and AIRSPEED_CRUISE (read_params them first)")
    return float(physics.turn_radius_m(roll_limit_deg, speed))
