"""SimVehicle: one aircraft of the SITL rig = JSBSim 6-DoF model + our autopilot + wind + geodesy.

Contract (shared with sim/rig/mavlink_endpoint.py): spawned airborne at cruise, armed, in LOITER about its start point;
`step(dt_s)` advances by whole 1/120 s substeps (fractions carry over); state in SI units and WGS-84 degrees;
`time_boot_ms` is the vehicle clock (sim time since spawn).
"""
from __future__ import annotations

import math
from pathlib import Path

import pymap3d
import yaml

from sim.rig.autopilot import (
    AILERON_MAX_RAD,
    ELEVATOR_MAX_RAD,
    OUTER_DIVIDER,
    RUDDER_MAX_RAD,
    Autopilot,
    EquirectangularFrame,
)
from sim.rig.jsbsim_model import AIRCRAFT_DIR, FT_PER_M, M_PER_FT, STEP_RATE_HZ, JSBSimModel
from sim.rig.wind import Wind

REQUIRED_PROFILE_FIELDS = ("name", "jsbsim_model", "cruise_airspeed_mps", "min_airspeed_mps", "max_airspeed_mps",
                           "roll_limit_deg")
SITL_PROFILE_FIELDS = {"trim_throttle", "turn_pitch_ff_rad", "roll_yaw_ff_s", "climb_rate_max_mps", "sink_rate_max_mps"}
SETTLE_S = 8.0                   # trim-finding flight before spawn (JSBSim's trim fails on electric models)
SETTLE_MIN_AGL_M = 100.0         # the settle flight happens at least this high
CRASH_ALT_M = 0.3                # below this height above home the airframe touches the ground


def _check_profile(profile: dict) -> None:
    if not isinstance(profile, dict):
        raise TypeError(f"profile: expected a mapping loaded from aircraft/<type>.yaml, got {type(profile).__name__}")
    missing = [k for k in REQUIRED_PROFILE_FIELDS if k not in profile]
    if missing:
        raise ValueError(f"profile '{profile.get('name', '?')}': missing field(s) {missing}; "
                         "see aircraft/aerosonde.yaml for a complete profile")
    lo, cruise, hi = (float(profile[k]) for k in ("min_airspeed_mps", "cruise_airspeed_mps", "max_airspeed_mps"))
    if not (0.0 < lo <= cruise <= hi):
        raise ValueError(f"profile '{profile['name']}': need 0 < min_airspeed_mps <= cruise_airspeed_mps <= "
                         f"max_airspeed_mps, got {lo}, {cruise}, {hi}")
    unknown = set(profile.get("sitl") or {}) - SITL_PROFILE_FIELDS
    if unknown:
        raise ValueError(f"profile '{profile['name']}': unknown sitl field(s) {sorted(unknown)}; allowed: "
                         f"{sorted(SITL_PROFILE_FIELDS)}")
    if not (0.0 < float(profile["roll_limit_deg"]) < 80.0):
        raise ValueError(f"profile '{profile['name']}': roll_limit_deg must be in (0, 80), got "
                         f"{profile['roll_limit_deg']}")


class SimVehicle:
    """One aircraft: JSBSim model + Autopilot, stepped at 120 Hz."""

    def __init__(self, profile: dict, sysid: int, origin_lat_deg: float, origin_lon_deg: float,
                 origin_alt_amsl_m: float, start_east_m: float, start_north_m: float, start_alt_agl_m: float,
                 start_heading_deg: float, wind=None, aircraft_root=None) -> None:
        _check_profile(profile)
        if not (1 <= int(sysid) <= 254):
            raise ValueError(f"sysid: must be 1..254 (255 is the GCS), got {sysid}")
        if not start_alt_agl_m > 0.0:
            raise ValueError(f"start_alt_agl_m: the rig spawns airborne; give a height above ground > 0, "
                             f"got {start_alt_agl_m}")
        self.profile = profile
        self.sysid = int(sysid)
        self.wind = Wind.from_config(wind)
        lat, lon, _ = pymap3d.enu2geodetic(start_east_m, start_north_m, 0.0, origin_lat_deg, origin_lon_deg,
                                           origin_alt_amsl_m)
        self.home = (float(lat), float(lon), float(origin_alt_amsl_m))   # ground below the start point
        self.frame = EquirectangularFrame(*self.home)
        self.model = JSBSimModel(profile["jsbsim_model"], aircraft_root)
        self.crashed = False
        self._bind_nodes()
        self.autopilot = Autopilot(profile, self.sysid, self.frame)
        self._gusts = None                        # calm while the spawn finds its trim
        self._spawn(start_alt_agl_m, start_heading_deg)
        self._gusts = self.wind.gusts()           # this aircraft's own turbulence (sim/rig/wind.py), None in calm air

    # ------------------------------------------------------------------ set-up
    def _bind_nodes(self) -> None:
        n = self.model.node
        get = {name: n(prop).get_double_value for name, prop in {
            "lat": "position/lat-geod-deg", "lon": "position/long-gc-deg", "h_ft": "position/h-sl-ft",
            "vn": "velocities/v-north-fps", "ve": "velocities/v-east-fps", "vd": "velocities/v-down-fps",
            "phi": "attitude/phi-rad", "theta": "attitude/theta-rad", "psi": "attitude/psi-rad",
            "p": "velocities/p-rad_sec", "q": "velocities/q-rad_sec", "r": "velocities/r-rad_sec",
            "beta": "aero/beta-rad", "ny": "accelerations/Ny", "alpha": "aero/alpha-rad", "vt": "velocities/vt-fps",
            "ve_eas": "velocities/ve-fps", "elevator": "fcs/elevator-pos-rad", "aileron": "fcs/aileron-pos-rad",
            "rudder": "fcs/rudder-pos-rad", "throttle": "fcs/throttle-pos-norm"}.items()}
        self._set_aileron = n("fcs/aileron-cmd-norm").set_double_value
        self._set_elevator = n("fcs/elevator-cmd-norm").set_double_value
        self._set_rudder = n("fcs/rudder-cmd-norm").set_double_value
        self._set_throttle = n("fcs/throttle-cmd-norm").set_double_value
        self._set_gust_n = n("atmosphere/gust-north-fps").set_double_value
        self._set_gust_e = n("atmosphere/gust-east-fps").set_double_value
        self._set_gust_d = n("atmosphere/gust-down-fps").set_double_value
        self._bind_getters(get)

    def _bind_getters(self, get: dict) -> None:
        self._get = get
        g = get
        self._g_lat, self._g_lon, self._g_h = g["lat"], g["lon"], g["h_ft"]
        self._g_vn, self._g_ve, self._g_vd = g["vn"], g["ve"], g["vd"]
        self._g_phi, self._g_theta = g["phi"], g["theta"]
        self._g_p, self._g_q, self._g_r, self._g_beta = g["p"], g["q"], g["r"], g["beta"]
        self._g_vt, self._g_eas, self._g_ny = g["vt"], g["ve_eas"], g["ny"]

    def _spawn(self, alt_agl_m: float, heading_deg: float) -> None:
        """Fly SETTLE_S wings-level at cruise to find trim, then restart from the start point in that trim."""
        model, ap, wind = self.model, self.autopilot, self.wind
        lat, lon, ground_m = self.home
        alt_amsl_m = ground_m + alt_agl_m
        settle_amsl_m = ground_m + max(alt_agl_m, SETTLE_MIN_AGL_M)   # room for the settling transient
        cruise_eas = float(self.profile["cruise_airspeed_mps"])

        def tas_for_eas(eas_mps: float, at_amsl_m: float) -> float:
            model.init_airborne(lat, lon, at_amsl_m, eas_mps, heading_deg, ground_m, 0.05, wind.ned_mps)
            return eas_mps * model["velocities/vt-fps"] / max(model["velocities/ve-fps"], 1e-6)

        tas_per_eas_start = tas_for_eas(cruise_eas, alt_amsl_m) / cruise_eas
        model.init_airborne(lat, lon, settle_amsl_m, tas_for_eas(cruise_eas, settle_amsl_m), heading_deg, ground_m,
                            0.05, wind.ned_mps)
        wind.apply(model.fdm)
        self._k = 0
        self._pending = 0.0
        self._outer()
        ap.set_mode("FBWA")
        for _ in range(int(SETTLE_S * STEP_RATE_HZ)):
            self._substep()
        if self.crashed:
            raise RuntimeError(f"aircraft '{self.profile['name']}' could not settle into level flight; "
                               "check the profile's airspeeds against the JSBSim model")
        g = self._get
        alpha = g["alpha"]()
        ap.init_trim(pitch_trim_rad=alpha, elevator_rad=g["elevator"](), throttle=g["throttle"](),
                     aileron_rad=g["aileron"](), rudder_rad=g["rudder"]())
        tas_mps = g["ve_eas"]() * M_PER_FT * tas_per_eas_start         # the settled EAS, at the start altitude
        model.init_airborne(lat, lon, alt_amsl_m, tas_mps, heading_deg, ground_m, alpha, wind.ned_mps)
        wind.apply(model.fdm)
        self._set_throttle(ap.throttle)
        self._k = 0
        self._pending = 0.0
        ap.t_s = 0.0
        self._outer()
        ap.set_mode("LOITER")
        self._outer()

    # ------------------------------------------------------------------ stepping
    def step(self, dt_s: float) -> None:
        """Advance by dt_s of sim time in 1/120 s substeps (the remainder carries to the next call)."""
        if not dt_s >= 0.0:
            raise ValueError(f"dt_s: must be >= 0, got {dt_s}")
        self._pending += dt_s * STEP_RATE_HZ
        n = int(self._pending + 1e-6)
        self._pending -= n
        for _ in range(n):
            self._substep()

    def _substep(self) -> None:
        if self.crashed:
            self._k += 1                          # the clock runs on; the wreck does not move
            return
        if self._k % OUTER_DIVIDER == 0:
            if self._check_crash():
                self._k += 1
                return
            self._outer()
        phi, theta = self._g_phi(), self._g_theta()
        aileron, elevator, rudder = self.autopilot.inner(phi, theta, self._g_p(), self._g_q(), self._g_r(),
                                                         self._g_ny())
        self._set_aileron(aileron / AILERON_MAX_RAD)
        self._set_elevator(elevator / ELEVATOR_MAX_RAD)
        self._set_rudder(rudder / RUDDER_MAX_RAD)
        self.model.fdm.run()
        self._k += 1

    def _check_crash(self) -> bool:
        """Ground contact (flat terrain at the home altitude) or a non-finite state ends the flight: the
        vehicle freezes where it hit, disarmed, instead of letting JSBSim integrate a wreck into NaNs."""
        alt_rel_m = self._g_h() * M_PER_FT - self.home[2]
        if alt_rel_m > CRASH_ALT_M and math.isfinite(alt_rel_m):
            return False
        self.crashed = True
        frozen = {name: get() for name, get in self._get.items()}
        frozen = {name: (value if math.isfinite(value) else 0.0) for name, value in frozen.items()}
        frozen["h_ft"] = self.home[2] * FT_PER_M
        for name in ("vn", "ve", "vd", "p", "q", "r", "vt", "ve_eas", "throttle", "alpha", "beta", "ny"):
            frozen[name] = 0.0
        self._bind_getters({name: (lambda value=value: value) for name, value in frozen.items()})
        self.autopilot.failsafe_events.append((self.sim_time_s, "crash", "disarmed"))
        return True

    def _outer(self) -> None:
        ap = self.autopilot
        north_m, east_m = self.frame.to_ne(self._g_lat(), self._g_lon())
        alt_rel_m, tas_mps = self._g_h() * M_PER_FT - self.home[2], self._g_vt() * M_PER_FT
        ap.outer(self._k / STEP_RATE_HZ, north_m, east_m, alt_rel_m,
                 self._g_vn() * M_PER_FT, self._g_ve() * M_PER_FT, self._g_vd() * M_PER_FT,
                 self._g_eas() * M_PER_FT, tas_mps, self._g_phi(), self._g_theta())
        self._set_throttle(ap.throttle)
        if self._gusts is not None:
            north, east, down = self._gusts.step(OUTER_DIVIDER / STEP_RATE_HZ, tas_mps, alt_rel_m)
            self._set_gust_n(north * FT_PER_M)
            self._set_gust_e(east * FT_PER_M)
            self._set_gust_d(down * FT_PER_M)

    # ------------------------------------------------------------------ state (SI, WGS-84)
    @property
    def armed(self) -> bool:
        """Armed from spawn; disarmed once it hit the ground (see crashed)."""
        return not self.crashed

    @property
    def time_boot_ms(self) -> int:
        return int(self._k * 1000 // STEP_RATE_HZ)

    @property
    def sim_time_s(self) -> float:
        return self._k / STEP_RATE_HZ

    @property
    def lat_deg(self) -> float:
        return self._g_lat()

    @property
    def lon_deg(self) -> float:
        return self._g_lon()

    @property
    def alt_amsl_m(self) -> float:
        return self._g_h() * M_PER_FT

    @property
    def alt_rel_m(self) -> float:
        return self._g_h() * M_PER_FT - self.home[2]

    @property
    def north_m(self) -> float:
        """North of home in the autopilot's frame."""
        return self.frame.to_ne(self._g_lat(), self._g_lon())[0]

    @property
    def east_m(self) -> float:
        return self.frame.to_ne(self._g_lat(), self._g_lon())[1]

    @property
    def vn_mps(self) -> float:
        return self._g_vn() * M_PER_FT

    @property
    def ve_mps(self) -> float:
        return self._g_ve() * M_PER_FT

    @property
    def vd_mps(self) -> float:
        return self._g_vd() * M_PER_FT

    @property
    def roll_rad(self) -> float:
        return self._g_phi()

    @property
    def pitch_rad(self) -> float:
        return self._g_theta()

    @property
    def yaw_rad(self) -> float:
        return self._get["psi"]()

    @property
    def p_rps(self) -> float:
        return self._g_p()

    @property
    def q_rps(self) -> float:
        return self._g_q()

    @property
    def r_rps(self) -> float:
        return self._g_r()

    @property
    def alpha_rad(self) -> float:
        return self._get["alpha"]()

    @property
    def beta_rad(self) -> float:
        return self._g_beta()

    @property
    def airspeed_mps(self) -> float:
        """Equivalent airspeed (what ArduPlane reports in VFR_HUD and controls to)."""
        return self._g_eas() * M_PER_FT

    @property
    def true_airspeed_mps(self) -> float:
        return self._g_vt() * M_PER_FT

    @property
    def groundspeed_mps(self) -> float:
        return math.hypot(self._g_vn(), self._g_ve()) * M_PER_FT

    @property
    def course_deg(self) -> float:
        return math.degrees(math.atan2(self._g_ve(), self._g_vn())) % 360.0

    @property
    def throttle_frac(self) -> float:
        return self._get["throttle"]()

    @property
    def wind_from_deg(self) -> float:
        return self.wind.from_deg % 360.0

    @property
    def wind_speed_mps(self) -> float:
        return self.wind.speed_mps

    def __repr__(self) -> str:
        return (f"SimVehicle(sysid={self.sysid}, type={self.profile['name']}, mode={self.autopilot.mode}, "
                f"t={self.sim_time_s:.2f}s)")


def load_profile(name: str, aircraft_root=None) -> dict:
    """Read aircraft/<name>.yaml (the rig's own profiles)."""
    root = Path(aircraft_root) if aircraft_root is not None else AIRCRAFT_DIR
    path = root / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in root.glob("*.yaml"))
        raise FileNotFoundError(f"aircraft type '{name}': no {path}; known types: {known}")
    with open(path, encoding="utf-8") as fh:
        profile = yaml.safe_load(fh)
    _check_profile(profile)
    return profile


def bench(aircraft: str = "aerosonde", sim_seconds: float = 60.0, fleet: int = 16) -> dict:
    """Steps per CPU second (process time, robust to a shared machine): raw JSBSim, one SimVehicle (JSBSim +
    autopilot), and a fleet of SimVehicles in one process."""
    import time

    profile = load_profile(aircraft)
    raw = JSBSimModel(profile["jsbsim_model"])
    raw.init_airborne(47.0, 8.0, 3000.0, 25.0, 0.0, 0.0, 0.05)     # open loop, high enough not to hit ground
    raw["fcs/throttle-cmd-norm"] = 0.8
    raw["fcs/elevator-cmd-norm"] = -0.25                           # about the 25 m/s trim (-7.6 deg of 30)
    n = int(sim_seconds * STEP_RATE_HZ)
    t0 = time.process_time()
    for _ in range(n):
        raw.run()
    raw_sps = n / (time.process_time() - t0)
    if not math.isfinite(raw["position/h-sl-ft"]):
        raise RuntimeError("bench: the open-loop model diverged; the raw figure would be meaningless")
    vehicle = SimVehicle(profile, 1, 47.0, 8.0, 0.0, 0.0, 0.0, 100.0, 0.0)
    t0 = time.process_time()
    vehicle.step(sim_seconds)
    one_sps = n / (time.process_time() - t0)
    vehicles = [SimVehicle(profile, i + 1, 47.0, 8.0, 0.0, 300.0 * i, 0.0, 100.0, 0.0) for i in range(fleet)]
    t0 = time.process_time()
    for _ in range(int(sim_seconds * 10)):
        for v in vehicles:
            v.step(0.1)
    fleet_sps = fleet * n / (time.process_time() - t0)
    return {"aircraft": aircraft, "raw_jsbsim_steps_per_s": raw_sps, "vehicle_steps_per_s": one_sps,
            "vehicle_realtime_x": one_sps / STEP_RATE_HZ, "fleet": fleet, "fleet_aircraft_steps_per_s": fleet_sps,
            "fleet_realtime_x_one_core": fleet_sps / STEP_RATE_HZ / fleet}


def main(argv=None) -> int:
    """`python -m sim.rig.vehicle [aircraft]`: print the step-rate benchmark (one core)."""
    import json
    import sys

    args = sys.argv[1:] if argv is None else argv
    result = bench(args[0] if args else "aerosonde")
    for key, value in result.items():
        print(f"{key:32s} {value:.1f}" if isinstance(value, float) else f"{key:32s} {value}")
    print(json.dumps(result))
    return 0


__all__ = ["SimVehicle", "load_profile", "bench", "FT_PER_M"]

if __name__ == "__main__":
    raise SystemExit(main())
