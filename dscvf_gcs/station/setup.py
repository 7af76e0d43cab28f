"""The station's view of a resolved mission: per-aircraft limits and the fleet's paths, towers, graph and options."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dscvf_gcs.station.laws import HEADING_LOOP_TAU_S, turn_limit_rps


@dataclass
class AircraftSetup:
    """What the loop needs of one aircraft (from the resolved plan)."""
    sysid: int
    type: str
    path_index: int
    safety_radius_m: float
    roll_limit_deg: float            # the profile's / mission's; the autopilot's ROLL_LIMIT_DEG may be stricter
    airspeed_mps: float              # flown (commanded) airspeed
    min_airspeed_mps: float
    max_airspeed_mps: float
    altitude_m: float                # above the origin
    w_star: float
    limits_from_autopilot: bool = False   # the profile's limits are defaults: the autopilot's replace them (engage.py)
    heading_tau_s: float = HEADING_LOOP_TAU_S   # the course setpoint's τ (θ + τ·u); --lag-from: identified (lag.py)


@dataclass
class ControlSetup:
    name: str
    origin: tuple[float, float, float]            # lat_deg, lon_deg, alt_amsl_m
    paths: list                                   # dscvf_gcs.field.paths.Path
    aircraft: list[AircraftSetup]
    obstacle_center_m: np.ndarray                 # (M, 2)
    obstacle_radius_m: np.ndarray                 # (M,)
    obstacle_names: list[str]
    laplacian: object                             # scipy sparse (N, N)
    options: object                               # dscvf_gcs.field.FieldOptions
    rate_hz: float = 10.0
    command: str = "heading"                      # heading | bank
    settle_time_s: float = 60.0
    duration_s: float = 300.0
    wind_speed_mps: float = 0.0
    wind_from_deg: float = 0.0
    resolved: dict = field(default_factory=dict)  # written to mission.resolved.yaml

    @property
    def sysids(self) -> list[int]:
        return [a.sysid for a in self.aircraft]


def setup_from_plan(plan) -> ControlSetup:
    """The loop's view of a resolved mission (dscvf_gcs.mission.resolve_mission's Plan)."""
    mission = plan.mission
    robots = [plan.labels[i] for i, t in enumerate(plan.vehicle_types) if t == "robot"]
    if robots:
        raise ValueError(f"{robots[0]}: the ground station flies aircraft only. Fix: give it type: <profile> "
                         "(e.g. aerosonde) instead of speed_mps / turn_rate_limit_rps")
    if plan.frame is None:
        raise ValueError("origin: the ground station needs the mission origin. Fix: add origin: {lat_deg, lon_deg, "
                         "alt_amsl_m}")
    aircraft = []
    for i, sysid in enumerate(plan.sysids):
        prof = plan.profiles[plan.vehicle_types[i]]
        aircraft.append(AircraftSetup(
            sysid=int(sysid), type=plan.vehicle_types[i], path_index=int(plan.path_index[i]),
            safety_radius_m=float(plan.safety_radius_m[i]), roll_limit_deg=float(plan.roll_limit_deg[i]),
            airspeed_mps=float(plan.speed_mps[i]), min_airspeed_mps=float(prof.min_airspeed_mps),
            max_airspeed_mps=float(prof.max_airspeed_mps), altitude_m=float(plan.altitude_m[i]),
            w_star=float(plan.w_star[i]), limits_from_autopilot=bool(prof.limits_from_autopilot)))
    frame = plan.frame
    control = mission.control
    resolved = {
        "mission": mission.model_dump(mode="json"),
        "resolved": {
            "length_scale_m": float(plan.options.length_scale_m),
            "field_options": {k: (v if not isinstance(v, float) or math.isfinite(v) else str(v))
                              for k, v in plan.options.__dict__.items()},
            "edges_sysids": [[int(plan.sysids[a]), int(plan.sysids[b])] for a, b in plan.edges],
            "vehicles": [{"sysid": int(plan.sysids[i]), "type": plan.vehicle_types[i],
                          "airspeed_mps": float(plan.speed_mps[i]),
                          "ground_speed_max_mps": float(plan.ground_speed_max_mps[i]),
                          "turn_limit_rps": float(plan.turn_limit_rps[i]),
                          "turn_radius_m": float(plan.turn_radius_m[i]),
                          "roll_limit_deg": float(plan.roll_limit_deg[i]),
                          "safety_radius_m": float(plan.safety_radius_m[i]),
                          "w_star": float(plan.w_star[i]), "path_index": int(plan.path_index[i])}
                         for i in range(plan.n)],
        },
    }
    return ControlSetup(
        name=mission.name, origin=(frame.lat_deg, frame.lon_deg, frame.alt_amsl_m), paths=list(plan.paths),
        aircraft=aircraft, obstacle_center_m=np.asarray(plan.obstacle_center_m, dtype=float).reshape(-1, 2),
        obstacle_radius_m=np.asarray(plan.obstacle_radius_m, dtype=float), obstacle_names=list(plan.obstacle_names),
        laplacian=plan.laplacian, options=plan.options, rate_hz=float(control.rate_hz), command=control.command,
        settle_time_s=float(control.settle_time_s), duration_s=float(control.duration_s),
        wind_speed_mps=float(mission.wind.speed_mps), wind_from_deg=float(mission.wind.from_deg), resolved=resolved)


def rig_refusal(plan, firmware: str | None = None) -> str | None:
    """Why the mission cannot fly on a rig (no --connect), or None: every aircraft needs a start (it is spawned
    there), and the JSBSim rig a profile with a jsbsim_model (--firmware arduplane or px4 flies any fixed-wing
    profile)."""
    for i, v in enumerate(plan.mission.vehicles):
        if v.start is None:
            return (f"vehicles[{i}].start: missing; a rig spawns each aircraft at its start. Fix: add start: "
                    "{pos_m: [x, y], course_deg: ...}, or fly real aircraft with --connect URL")
    if firmware not in ("arduplane", "px4"):
        for name, profile in plan.profiles.items():
            if not profile.jsbsim_model:
                return (f"type {name}: aircraft/{name}.yaml has no jsbsim_model, so the JSBSim rig cannot fly it. "
                        "Fix: fly the real aircraft with --connect URL, ArduPlane SITL with --firmware arduplane "
                        "--binary PATH, or use a profile with a model (aerosonde)")
    return None


def recover_time_s(setup) -> np.ndarray:
    """T_recover of the free metrics (metrics.py): one full turn at the turn limit, 2π/ū = 2π·ρ/V_ground,max
    (R1, at the planned airspeed and the mission wind): after a detour the aircraft needs up to a reversal and
    a turn back onto the path before its tracking is judged again (19 s for the Aerosonde in 3 m/s wind)."""
    u_bar = turn_limit_rps([a.roll_limit_deg for a in setup.aircraft], [a.airspeed_mps for a in setup.aircraft],
                           setup.wind_speed_mps)
    return 2.0 * np.pi / u_bar
