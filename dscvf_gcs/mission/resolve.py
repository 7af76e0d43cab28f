"""Turn a validated Mission into the arrays the field needs (a Plan), running every check on the way.

Vehicle order is the robot index i (and the paper rule's priority, section 4). Aircraft limits follow R1 with
V_ground,max = V_air + |W|; paper robots use ρ = v / ū directly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np
import scipy.sparse as sp

from dscvf_gcs.field import Coordination, FieldOptions, Obstacles, RobotStates, edges_graph, even_offsets
from dscvf_gcs.field.paths import Path, make_path, nearest_w

from . import checks, gains
from . import limits as L
from .errors import MissionError, Problem
from .frame import LocalFrame
from .profiles import (
    AircraftProfile,
    available_types,
    find_profile,
    load_profile_file,
    profile_dirs,
    turn_radius_m,
    turn_rate_limit_rps,
)
from .schema import EdgesGraph, Mission, SpacingOffsets

AUTO_SCALE_DIVISOR = 5.0   # auto ℓ = path.extent_m() / 5: a 5 m-radius circle (the paper's Fig. 4) gets ℓ = 1 (R2)


@dataclass
class Plan:
    """Everything a simulator or the GCS needs to fly a mission. Arrays are (N,) in vehicle order unless noted."""
    mission: Mission
    paths: list[Path]
    options: FieldOptions
    sysids: np.ndarray                 # int
    vehicle_types: list[str]           # profile name, or "robot"
    labels: list[str]                  # for messages, e.g. "vehicles[1] (sysid 2, aerosonde)"
    speed_mps: np.ndarray              # nominal speed: airspeed flown (aircraft) or v (robot)
    ground_speed_max_mps: np.ndarray   # V_air + |W| (aircraft), v (robot)
    turn_limit_rps: np.ndarray         # ū (R1)
    turn_radius_m: np.ndarray          # ρ = V_ground,max / ū
    roll_limit_deg: np.ndarray         # nan for paper robots
    safety_radius_m: np.ndarray        # r_c
    priority: np.ndarray               # int, = vehicle order
    path_index: np.ndarray             # int into paths
    altitude_m: np.ndarray             # flown altitude above the origin
    start_pos_m: np.ndarray            # (N, 2)
    start_course_rad: np.ndarray       # θ, CCW from east
    start_alt_m: np.ndarray
    obstacle_center_m: np.ndarray      # (M, 2)
    obstacle_radius_m: np.ndarray      # (M,)
    obstacle_names: list[str]
    edges: list[tuple[int, int]]       # vehicle-index pairs
    laplacian: sp.csr_matrix           # (N, N)
    w_star: np.ndarray
    w0: np.ndarray
    frame: LocalFrame | None
    profiles: dict[str, AircraftProfile] = field(default_factory=dict)
    warnings: list[Problem] = field(default_factory=list)
    derivation: gains.Derivation | None = None   # the derived default gains (aircraft missions), with the reasons

    @property
    def n(self) -> int:
        return len(self.sysids)

    @property
    def source(self) -> str:
        return self.mission.source

    # ---- the field's input dataclasses (built on demand; the caller fills in measured state) ----
    def obstacles(self) -> Obstacles:
        return Obstacles(center_m=self.obstacle_center_m.copy(), radius_m=self.obstacle_radius_m.copy())

    def coordination(self) -> Coordination:
        return Coordination(laplacian=self.laplacian, w_star=self.w_star.copy())

    def robot_states(self, pos_m=None, course_rad=None, speed_mps=None, turn_limit_rps=None) -> RobotStates:
        """RobotStates at the start poses (nominal speed), or at the given measured state."""
        return RobotStates(
            pos_m=np.array(self.start_pos_m if pos_m is None else pos_m, dtype=float),
            course_rad=np.array(self.start_course_rad if course_rad is None else course_rad, dtype=float),
            speed_mps=np.array(self.speed_mps if speed_mps is None else speed_mps, dtype=float),
            turn_limit_rps=np.array(self.turn_limit_rps if turn_limit_rps is None else turn_limit_rps, dtype=float),
            safety_radius_m=self.safety_radius_m.copy(), priority=self.priority.copy(),
            path_index=self.path_index.copy())

    def plan_text(self) -> str:
        from .report import plan_text
        return plan_text(self)


def start_w(path: Path, point_m: np.ndarray, w_near: float, course_rad: float | None = None) -> float:
    """w of a start: the nearest path point on the lap closest to w_near, the branch matching course_rad."""
    return nearest_w(path, point_m, count=4096, lap_of=w_near, course_rad=course_rad, beyond=True)


def named_edges(graph, n: int) -> list[tuple[int, int]]:
    """Edge lists of the named graphs (the same as dscvf_gcs.field's ring/line/complete builders; none: no edge)."""
    if graph == "none":
        return []
    if graph == "line" or (graph == "ring" and n <= 2):
        return [(i, i + 1) for i in range(n - 1)]
    if graph == "ring":
        return [(i, (i + 1) % n) for i in range(n)]
    return [(i, j) for i in range(n) for j in range(i + 1, n)]   # complete


def resolve_mission(mission: Mission, extra_profile_dirs: list[FsPath] | None = None) -> Plan:
    """Resolve and check a mission; raises MissionError listing every error (warnings go to Plan.warnings)."""
    problems: list[Problem] = []
    vehicles = mission.vehicles
    n = len(vehicles)
    paths, path_index, path_where = _paths(mission, problems)
    limits = _limits(mission, profile_dirs(mission.source, extra_profile_dirs), problems)
    if any(v.is_aircraft for v in vehicles) and mission.origin is None:
        problems.append(Problem("error", "origin", "is required when vehicles are aircraft (type: ...). Fix: add "
                                "origin: {lat_deg: ..., lon_deg: ..., alt_amsl_m: ...}"))
    problems += checks.check_sysids([v.sysid for v in vehicles])
    edges = _edges(mission, problems)
    options, derivation = _options(mission, paths, limits, edges, problems)
    independent = mission.coordination.graph == "none"     # no consensus: each vehicle flies its own field
    if not independent:
        problems += checks.check_connected(n, edges, limits.labels)
    w_star = _offsets(mission, paths[0], problems)

    start_pos, start_course = _starts(mission, paths, path_index, w_star, problems)
    start_alt = np.array([limits.altitude_m[i] if v.start is None or v.start.alt_m is None else v.start.alt_m
                          for i, v in enumerate(vehicles)], dtype=float)
    w0 = np.array([v.w0 if v.w0 is not None else
                   start_w(paths[path_index[i]], start_pos[i], w_star[i], start_course[i])
                   for i, v in enumerate(vehicles)], dtype=float)
    obstacle_center = np.array([o.center_m for o in mission.obstacles], dtype=float).reshape(-1, 2)
    obstacle_radius = np.array([o.radius_m for o in mission.obstacles], dtype=float)
    obstacle_names = [o.name or f"obstacles[{j}]" for j, o in enumerate(mission.obstacles)]

    # Geometry, only with complete vehicle data (a missing profile is already an error).
    if options is not None and not np.any(np.isnan(limits.turn_radius_m)):
        rho, rc, labels = limits.turn_radius_m, limits.safety_radius_m, limits.labels
        for k, path in enumerate(paths):
            kappa = path.max_curvature_1pm()
            radius_min = math.inf if kappa <= 0 else 1.0 / kappa
            problems += checks.check_curvature(path_where[k], radius_min, rho, labels, np.nonzero(path_index == k)[0])
        problems += checks.check_obstacle_pairs(obstacle_center, obstacle_radius, obstacle_names, options.k_s,
                                                float(np.max(rc)), options.guard)
        problems += checks.check_towers_cover_paths(paths, path_index, rc, obstacle_center, obstacle_radius,
                                                    obstacle_names, options.k_s, path_where)
        if all(v.start is not None for v in vehicles):     # else noted in _starts
            problems += checks.check_starts_vs_obstacles(start_pos, start_course, rho, rc, labels, obstacle_center,
                                                         obstacle_radius, obstacle_names, options.k_s)
            problems += checks.check_start_separation(start_pos, rc, labels)
            air = np.array([v.is_aircraft for v in vehicles])
            if air.sum() > 1 and not any(p.level == "error" and p.where.endswith("start.pos_m") for p in problems):
                idx = np.flatnonzero(air)
                found = checks.check_start_turns(start_pos[idx], start_course[idx], rho[idx],
                                                 limits.ground_speed_max_mps[idx], rc[idx],
                                                 [labels[k] for k in idx], 1.0 / mission.control.rate_hz)
                problems += [_renumber(p, idx) for p in found]
        if not independent:     # without consensus the offsets are not held: no planned meeting to warn of
            problems += checks.check_planned_conflicts(paths, path_index, w_star, rc, options.k_s, labels)

    if any(p.level == "error" for p in problems):
        raise MissionError(mission.source, problems)
    frame = None if mission.origin is None else LocalFrame(mission.origin.lat_deg, mission.origin.lon_deg,
                                                           mission.origin.alt_amsl_m)
    return Plan(mission=mission, paths=paths, options=options, sysids=np.array([v.sysid for v in vehicles]),
                vehicle_types=limits.types, labels=limits.labels, speed_mps=limits.speed_mps,
                ground_speed_max_mps=limits.ground_speed_max_mps, turn_limit_rps=limits.turn_limit_rps,
                turn_radius_m=limits.turn_radius_m, roll_limit_deg=limits.roll_limit_deg,
                safety_radius_m=limits.safety_radius_m, priority=np.arange(n), path_index=path_index,
                altitude_m=limits.altitude_m, start_pos_m=start_pos, start_course_rad=start_course,
                start_alt_m=start_alt, obstacle_center_m=obstacle_center, obstacle_radius_m=obstacle_radius,
                obstacle_names=obstacle_names, edges=edges, laplacian=edges_graph(n, edges), w_star=w_star, w0=w0,
                frame=frame, profiles=limits.profiles, warnings=problems, derivation=derivation)


def _starts(mission: Mission, paths, path_index, w_star, problems: list[Problem]):
    """(start_pos_m (N, 2), start_course_rad (N,)). A vehicle without `start` (flown with --connect: it starts where
    it is when engaged) is placed on its path at its offset w*_i, along the path, and noted: the start checks are
    skipped for the fleet."""
    pos, course = np.zeros((len(mission.vehicles), 2)), np.zeros(len(mission.vehicles))
    missing = []
    for i, v in enumerate(mission.vehicles):
        if v.start is not None:
            pos[i], course[i] = v.start.pos_m, math.radians(v.start.course_deg)
            continue
        path, w = paths[path_index[i]], np.array([w_star[i]])
        pos[i] = path.f(w)[0]
        tangent = path.df(w)[0]
        course[i] = math.atan2(tangent[1], tangent[0])
        missing.append(i)
    if missing:
        where = ", ".join(f"vehicles[{i}]" for i in missing)
        problems.append(Problem("note", f"{where}.start",
                                "none given: the aircraft starts where it is when engaged (dscvf-gcs --connect); "
                                "the start checks (start clear of towers, starts apart) are skipped and w0 is its "
                                "offset on the path. A rig (dscvf-sitl, dscvf-gcs without --connect) needs a start"))
    return pos, course


def _renumber(problem: Problem, idx) -> Problem:
    """A problem found on a subset of the vehicles, with its `vehicles[k]` renamed to the mission's index."""
    import re
    where = re.sub(r"vehicles\[(\d+)\]", lambda m: f"vehicles[{int(idx[int(m.group(1))])}]", problem.where)
    return Problem(problem.level, where, problem.message)


def _paths(mission: Mission, problems: list[Problem]):
    """The mission's path (index 0) plus each vehicle's own, one Path per distinct spec (at most MAX_PATHS);
    (paths, path_index, where-names). Each path's shape is checked (checks.check_path_shape)."""
    spec = mission.path.model_dump()
    try:
        paths = [make_path(spec)]
    except ValueError as exc:
        raise MissionError(mission.source, [Problem("error", "path", _with_fix(exc))]) from None
    problems += checks.check_path_shape(paths[0], "path", _shape_hint(spec))
    path_index = np.zeros(len(mission.vehicles), dtype=int)
    path_where = ["path"]
    specs = [spec]
    for i, v in enumerate(mission.vehicles):
        if v.path is None:
            continue
        own = v.path.model_dump()
        if own in specs:
            path_index[i] = specs.index(own)
            continue
        if len(specs) >= L.MAX_PATHS:
            problems.append(Problem("error", f"vehicles[{i}].path",
                                    f"more than {L.MAX_PATHS} distinct paths in one mission (validate checks each "
                                    "on thousands of samples). Fix: let vehicles share paths"))
            break
        try:
            paths.append(make_path(own))
        except ValueError as exc:
            problems.append(Problem("error", f"vehicles[{i}].path", _with_fix(exc)))
            continue
        specs.append(own)
        path_index[i] = len(paths) - 1
        path_where.append(f"vehicles[{i}].path")
        problems += checks.check_path_shape(paths[-1], path_where[-1], _shape_hint(own))
    return paths, path_index, path_where


def _shape_hint(spec: dict) -> str:
    if spec.get("type") == "lissajous":
        return ("change phase_rad or frequency (with a = b, phases equal modulo pi collapse the figure to a "
                "segment; [1, 3] with zero phases is an open curve flown back and forth)")
    if spec.get("type") == "spline":
        return "give waypoints_m that go round a loop without doubling back on it"
    return "correct the path's parameters"


def _with_fix(exc: Exception) -> str:
    text = str(exc)
    return text if "Fix:" in text else f"{text}. Fix: correct the path's parameters"


@dataclass
class _Limits:
    """Per-vehicle speeds and turning limits (R1); nan where a profile is missing."""
    labels: list[str]
    types: list[str]
    speed_mps: np.ndarray
    ground_speed_max_mps: np.ndarray
    turn_limit_rps: np.ndarray
    turn_radius_m: np.ndarray
    roll_limit_deg: np.ndarray
    safety_radius_m: np.ndarray
    altitude_m: np.ndarray
    profiles: dict[str, AircraftProfile]


def _limits(mission: Mission, dirs: list[FsPath], problems: list[Problem]) -> _Limits:
    n = len(mission.vehicles)
    nan = lambda: np.full(n, np.nan)  # noqa: E731
    out = _Limits([], [], nan(), nan(), nan(), nan(), nan(), nan(), nan(), {})
    wind_mps = mission.wind.speed_mps
    for i, v in enumerate(mission.vehicles):
        out.labels.append(f"vehicles[{i}] (sysid {v.sysid}, {v.type or 'robot'})")
        out.types.append(v.type or "robot")
        out.altitude_m[i] = mission.control.altitude_m if v.altitude_m is None else v.altitude_m
        if not v.is_aircraft:   # paper robot: ρ = v / ū
            out.speed_mps[i] = out.ground_speed_max_mps[i] = v.speed_mps
            out.turn_limit_rps[i] = v.turn_rate_limit_rps
            out.turn_radius_m[i] = v.speed_mps / v.turn_rate_limit_rps
            out.safety_radius_m[i] = v.safety_radius_m
            continue
        profile = out.profiles.get(v.type) or _load_profile(v.type, dirs, i, problems)
        if profile is None:
            continue
        out.profiles[v.type] = profile
        if profile.limits_from_autopilot and not any("limits_from_autopilot" in p.message for p in problems):
            problems.append(Problem("note", f"vehicles[{i}].type", f"{v.type}: limits_from_autopilot; validate checks "
                                    f"the profile's conservative defaults (bank {profile.roll_limit_deg:g} deg, "
                                    f"airspeed {profile.min_airspeed_mps:g}..{profile.max_airspeed_mps:g} m/s, cruise "
                                    f"{profile.cruise_airspeed_mps:g} m/s); flown with --connect the autopilot's "
                                    "ROLL_LIMIT_DEG, AIRSPEED_MIN/CRUISE/MAX replace them"))
        airspeed = profile.cruise_airspeed_mps if v.airspeed_mps is None else v.airspeed_mps
        roll = profile.roll_limit_deg if v.roll_limit_deg is None else v.roll_limit_deg
        problems += _aircraft_problems(i, v.type, profile, airspeed, roll, wind_mps, out.labels[i], problems)
        out.speed_mps[i] = airspeed
        out.ground_speed_max_mps[i] = airspeed + wind_mps          # V_ground,max (R1)
        out.roll_limit_deg[i] = roll
        out.turn_limit_rps[i] = turn_rate_limit_rps(roll, airspeed + wind_mps)
        out.turn_radius_m[i] = turn_radius_m(roll, airspeed + wind_mps)
        out.safety_radius_m[i] = profile.safety_radius_m if v.safety_radius_m is None else v.safety_radius_m
        if out.safety_radius_m[i] < profile.safety_radius_m:
            problems.append(Problem("error", f"vehicles[{i}].safety_radius_m",
                                    f"{out.safety_radius_m[i]:g} m is below the {v.type} profile's "
                                    f"{profile.safety_radius_m:g} m (the aircraft's size and tracking margin). Fix: "
                                    "leave it out or give a larger radius"))
    problems += _envelope_problems(mission)
    return out


def _envelope_problems(mission: Mission) -> list[Problem]:
    """Aircraft fly between ALTITUDE_FLOOR_M and ALTITUDE_CEILING_M above the origin (decisions/altitude-floor.md);
    aircraft missions run at most MAX_AIRCRAFT_RATE_HZ. Paper robots are planar: no altitude."""
    out = []
    aircraft = [(i, v) for i, v in enumerate(mission.vehicles) if v.is_aircraft]
    if not aircraft:
        return out
    checked = []
    if any(v.altitude_m is None for _, v in aircraft):
        checked.append(("control.altitude_m", mission.control.altitude_m))
    checked += [(f"vehicles[{i}].altitude_m", v.altitude_m) for i, v in aircraft if v.altitude_m is not None]
    checked += [(f"vehicles[{i}].start.alt_m", v.start.alt_m) for i, v in aircraft
                if v.start is not None and v.start.alt_m is not None]
    for where, alt_m in checked:
        if alt_m < L.ALTITUDE_FLOOR_M:
            out.append(Problem("error", where,
                               f"{alt_m:g} m is below the aircraft altitude floor of {L.ALTITUDE_FLOOR_M:g} m above "
                               "the origin's ground (the altitude loop sags up to 25 m in turns and airspeed changes; "
                               f"decisions/altitude-floor.md). Fix: fly at {L.ALTITUDE_FLOOR_M:g} m or higher"))
        elif alt_m > L.ALTITUDE_CEILING_M:
            out.append(Problem("error", where,
                               f"{alt_m:g} m is above the {L.ALTITUDE_CEILING_M:g} m ceiling (above the origin) of "
                               "the small UAVs flown. Fix: give the altitude in metres above the origin's ground"))
    if mission.control.rate_hz > L.MAX_AIRCRAFT_RATE_HZ:
        out.append(Problem("error", "control.rate_hz",
                           f"{mission.control.rate_hz:g} Hz is above {L.MAX_AIRCRAFT_RATE_HZ:g} Hz for aircraft (the "
                           "telemetry is requested at this rate: 80 B a step per aircraft fills a 57.6 kbaud radio "
                           "at 50 Hz). Fix: use e.g. 10"))
    return out


def _aircraft_problems(i, type_name, profile, airspeed, roll, wind_mps, label, found) -> list[Problem]:
    out = []
    if not profile.min_airspeed_mps <= airspeed <= profile.max_airspeed_mps:
        out.append(Problem("error", f"vehicles[{i}].airspeed_mps",
                           f"{airspeed:g} m/s is outside the {type_name} profile's range "
                           f"{profile.min_airspeed_mps:g}..{profile.max_airspeed_mps:g} m/s. Fix: choose an airspeed "
                           "in that range or leave it out (cruise)"))
    if roll > profile.roll_limit_deg:
        out.append(Problem("error", f"vehicles[{i}].roll_limit_deg",
                           f"{roll:g} exceeds the {type_name} profile's roll limit {profile.roll_limit_deg:g} deg. "
                           f"Fix: use at most {profile.roll_limit_deg:g} or leave it out"))
    if wind_mps >= airspeed and not any(p.where == "wind.speed_mps" for p in found):
        out.append(Problem("error", "wind.speed_mps",
                           f"{wind_mps:g} m/s is not below the airspeed {airspeed:g} m/s of {label}: it cannot make "
                           "headway. Fix: lower the wind or raise airspeed_mps"))
    return out


DERIVED_KEYS = ("law", "k_theta", "k1", "k2", "k_c")
# An aircraft mission's options beyond the paper left out: the ones the loiter mission flies (decisions/README.md),
# since the paper's defaults enter towers and other aircraft under an autopilot's lag (decisions/derived-gains.md)
AIRCRAFT_OPTION_DEFAULTS = {"trigger": "relative", "gamma": "reachable", "w_episode": "abreast",
                            "guard": "towers+aircraft"}


def _options(mission: Mission, paths: list[Path], limits: "_Limits", edges, problems: list[Problem]):
    """FieldOptions from the keys given; for an aircraft mission the gains left out are derived from the aircraft's
    physics and the paths' geometry (gains.py), the rest keep the field library's defaults (the paper's). Auto ℓ is
    extent/5 (R2), raised where the w update would not stay monotone. Returns (options, derivation or None)."""
    settings = mission.field.model_dump(exclude_none=True, exclude={"length_scale_m"})
    scale = mission.field.length_scale_m
    auto_scale_m = paths[0].extent_m() / AUTO_SCALE_DIVISOR
    length_scale_m = auto_scale_m if scale == "auto" else float(scale)
    aircraft = [i for i, v in enumerate(mission.vehicles) if v.is_aircraft]
    derivation = None
    if aircraft and len(aircraft) == len(mission.vehicles) and not np.any(np.isnan(limits.turn_radius_m)):
        stats = gains.path_stats(paths)
        vehicles = _derivation_vehicles(limits)
        lam = gains.laplacian_lambda_max(edges_graph(len(mission.vehicles), edges))
        derivation = gains.derive(stats, vehicles, lam, mission.control.rate_hz, auto_scale_m)
        given = set(settings)
        if "k1" in given and "k2" not in given:
            settings["k2"] = settings["k1"]
        if "k2" in given and "k1" not in given:
            settings["k1"] = settings["k2"]
        defaults = {"law": derivation.law, "k_theta": derivation.k_theta, "k1": derivation.k_path,
                    "k2": derivation.k_path, "k_c": derivation.k_c}
        for key in DERIVED_KEYS:
            settings.setdefault(key, defaults[key])
        for key, value in AIRCRAFT_OPTION_DEFAULTS.items():
            if key == "gamma" and "gamma_margin_m" in given:
                continue
            settings.setdefault(key, value)
        if scale == "auto" and not given & {"k1", "k2", "k_c"}:
            length_scale_m = derivation.length_scale_m
        elif scale == "auto":   # gains given: the floor of ℓ for those gains
            k_path = max(settings["k1"], settings["k2"])
            length_scale_m = max(auto_scale_m, gains.min_length_scale_m(
                vehicles.ground_speed_max_mps, k_path, settings["k_c"], lam, stats, 1.0 / mission.control.rate_hz))
    try:
        options = FieldOptions(length_scale_m=length_scale_m, **settings)
    except ValueError as exc:
        problems.append(Problem("error", "field", f"{exc}. Fix: correct that field setting"))
        return None, derivation
    if derivation is not None:
        problems += _loop_problems(mission, paths, limits, edges, options, derivation)
    return options, derivation


def _derivation_vehicles(limits: "_Limits") -> gains.Vehicles:
    """The fastest ground speed, the widest turn and the longest lag of the fleet: one set of gains for all."""
    lags = [p.heading_lag_s for p in limits.profiles.values() if p.heading_lag_s is not None]
    return gains.Vehicles(ground_speed_max_mps=float(np.max(limits.ground_speed_max_mps)),
                          turn_radius_m=float(np.max(limits.turn_radius_m)),
                          heading_lag_s=max(lags) if lags else gains.HEADING_LAG_S)


def _loop_problems(mission, paths, limits, edges, options: FieldOptions, derivation) -> list[Problem]:
    """The loops the mission's gains make with its aircraft (gains.predict): an unstable heading loop or w update is
    an error, a thin margin or a field that asks for more turn than the aircraft has a warning."""
    stats = gains.path_stats(paths)
    vehicles = _derivation_vehicles(limits)
    lam = gains.laplacian_lambda_max(edges_graph(len(mission.vehicles), edges))
    k_path = max(options.k1, options.k2)
    pred = gains.predict(options.k_theta, k_path, options.k_c, options.length_scale_m, options.law, stats, vehicles,
                         lam, mission.control.rate_hz)
    derivation.prediction = pred
    out = []
    lag = vehicles.heading_lag_s
    if pred.heading_margin_deg <= 0:
        period_s = 4.0 * lag
        out.append(Problem("error", "field.k_theta",
                           f"{options.k_theta:g} 1/s makes the heading loop unstable with the autopilot's {lag:g} s "
                           f"turn lag (phase margin {pred.heading_margin_deg:.0f} deg): the bank command would swing "
                           f"between its limits every ~{period_s:.2g} s. Fix: leave k_theta out (derived: "
                           f"{derivation.k_theta:.3g}) or use at most "
                           f"{math.radians(90.0 - gains.HEADING_MARGIN_WARN_DEG) / lag:.3g}"))
    elif pred.heading_margin_deg < gains.HEADING_MARGIN_WARN_DEG:
        out.append(Problem("warning", "field.k_theta",
                           f"{options.k_theta:g} 1/s leaves the heading loop {pred.heading_margin_deg:.0f} deg of "
                           f"phase margin against the {lag:g} s turn lag (the bank command will ring). Fix: leave it "
                           f"out (derived: {derivation.k_theta:.3g})"))
    if not math.isnan(pred.path_margin_deg) and pred.path_margin_deg < gains.HEADING_MARGIN_WARN_DEG:
        level = "error" if pred.path_margin_deg <= 0 else "warning"
        out.append(Problem(level, "field.k1",
                           f"k1/k2 {k_path:g} converge onto the path within {pred.convergence_m:.3g} m, too fast for "
                           f"the heading loop (path-loop phase margin {pred.path_margin_deg:.0f} deg): the aircraft "
                           f"would weave about its path. Fix: leave k1 and k2 out (derived: {derivation.k_path:.3g})"))
    given = set(mission.field.model_dump(exclude_none=True))
    if pred.field_turn_share > 1.0 and given & {"k1", "k2"}:   # derived: only a path near ρ (checks.py warns)
        out.append(Problem("warning", "field.k1",
                           f"k1/k2 {k_path:g} (convergence within {pred.convergence_m:.3g} m) plus the path's own "
                           f"curvature ask for {pred.field_turn_share:.2f} x the turn an aircraft of radius "
                           f"{vehicles.turn_radius_m:.3g} m can fly: it will saturate and overshoot its path. Fix: "
                           f"leave k1 and k2 out (derived: {derivation.k_path:.3g}) or give a path with wider turns"))
    if pred.w_rate_period >= 2.0:
        out.append(Problem("error", "field",
                           f"the w update is unstable at {mission.control.rate_hz:g} Hz: with k1/k2 {k_path:g}, k_c "
                           f"{options.k_c:g} and length scale {options.length_scale_m:.4g} m its rate times the "
                           f"control period is {pred.w_rate_period:.2f} (>= 2), so w would run away. Fix: leave the "
                           f"gains and length_scale_m out (derived), or raise control.rate_hz"))
    elif pred.w_rate_period > gains.W_RATE_PERIOD_MAX:
        out.append(Problem("warning", "field",
                           f"the w update overshoots at {mission.control.rate_hz:g} Hz (rate x period "
                           f"{pred.w_rate_period:.2f} > {gains.W_RATE_PERIOD_MAX:g}): spacing errors will alternate in "
                           f"sign step to step. Fix: leave the gains and length_scale_m out (derived), or raise "
                           f"control.rate_hz"))
    return out


def _edges(mission: Mission, problems: list[Problem]) -> list[tuple[int, int]]:
    """Vehicle-index edge list of the coordination graph; `edges:` name vehicles by sysid."""
    graph = mission.coordination.graph
    if not isinstance(graph, EdgesGraph):
        return named_edges(graph, len(mission.vehicles))
    sysid_index = {v.sysid: i for i, v in enumerate(mission.vehicles)}
    edges = set()
    for k, (a, b) in enumerate(graph.edges):
        unknown = [s for s in (a, b) if s not in sysid_index]
        if unknown:
            problems.append(Problem("error", f"coordination.graph.edges[{k}]",
                                    f"[{a}, {b}] names sysid {unknown[0]}, which is no vehicle of this mission "
                                    f"(sysids: {sorted(sysid_index)}). Fix: use vehicle sysids"))
        elif a == b:
            problems.append(Problem("error", f"coordination.graph.edges[{k}]",
                                    f"[{a}, {b}] joins a vehicle to itself. Fix: remove it"))
        else:
            i, j = sysid_index[a], sysid_index[b]
            edges.add((min(i, j), max(i, j)))
    return sorted(edges)


def _offsets(mission: Mission, path: Path, problems: list[Problem]) -> np.ndarray:
    """w* (section 1): even over one period of the mission's path, by arc-length spacing, or the list given (vehicle
    order)."""
    n = len(mission.vehicles)
    offsets = mission.coordination.offsets
    if offsets == "even":
        if path.period_w is None:
            problems.append(Problem("error", "coordination.offsets",
                                    "even offsets need a closed path, but the path is open (a line). Fix: give "
                                    "{spacing_m: 150} (metres along the path between consecutive vehicles) or a "
                                    "list with one w* per vehicle"))
            return np.zeros(n)
        return even_offsets(n, path.period_w)
    if isinstance(offsets, SpacingOffsets):
        return _spacing_offsets(path, n, offsets.spacing_m, problems)
    if len(offsets) != n:
        problems.append(Problem("error", "coordination.offsets",
                                f"has {len(offsets)} values for {n} vehicles. Fix: give exactly one w* per vehicle, "
                                "in vehicle order (or use even)"))
        return np.zeros(n)
    return np.asarray(offsets, dtype=float)


SPACING_SAMPLES = 8192    # samples of |f′| for the arc length of offsets: {spacing_m}


def _spacing_offsets(path: Path, n: int, spacing_m: float, problems: list[Problem]) -> np.ndarray:
    """w*_i with arc length s(w*_i) = i·spacing_m from w = 0, s(w) = ∫|f′| (trapezoids). On a closed path the
    N spacings must fit in one lap (the last vehicle stays a spacing behind the first)."""
    want_m = np.arange(n, dtype=float) * spacing_m
    if path.period_w is None:
        w_end = max(want_m[-1] / max(float(np.hypot(*path.df(np.zeros(1))[0])), 1e-12), 1.0)
        for _ in range(60):       # extend the grid until it covers the last offset
            w = np.linspace(0.0, w_end, SPACING_SAMPLES)
            s = _arc_length_m(path, w)
            if s[-1] >= want_m[-1]:
                break
            w_end *= 2.0
        return np.interp(want_m, s, w)
    w = np.linspace(0.0, path.period_w, SPACING_SAMPLES)
    s = _arc_length_m(path, w)
    if n * spacing_m > s[-1]:
        problems.append(Problem("error", "coordination.offsets.spacing_m",
                                f"{n} vehicles x {spacing_m:g} m = {n * spacing_m:.5g} m does not fit in the path's "
                                f"lap length {s[-1]:.5g} m. Fix: give spacing_m <= {s[-1] / n:.5g} m, or use even"))
        return even_offsets(n, path.period_w)      # a stand-in, so the checks after it stay quiet
    return np.interp(want_m, s, w)


def _arc_length_m(path: Path, w: np.ndarray) -> np.ndarray:
    speed = np.hypot(*path.df(w).T)
    return np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(w))])


def _load_profile(type_name: str, dirs: list[FsPath], i: int, problems: list[Problem]) -> AircraftProfile | None:
    found = find_profile(type_name, dirs)
    if found is None:
        known = available_types(dirs)
        problems.append(Problem("error", f"vehicles[{i}].type",
                                f"no aircraft profile {type_name!r} (looked for {type_name}.yaml in the aircraft "
                                f"folders). Fix: use one of {known or 'the types in aircraft/'} or add the profile"))
        return None
    try:
        return load_profile_file(found)
    except MissionError as exc:
        problems.append(Problem("error", f"vehicles[{i}].type",
                                f"its profile is invalid: {exc}. Fix: correct the profile file"))
        return None
