"""Mission schema (YAML → pydantic v2 models). Unknown keys are errors (`extra="forbid"`) so typos are caught.

Conventions (one each, named in the keys):
- Positions are local ENU metres about `origin` (x east, y north); `*_m` keys are metres.
- `course_deg` is DSCVF.md's course θ: the ground-velocity direction in degrees, counter-clockwise from east
  (0 = east, 90 = north). It is NOT a compass heading (MAVLink hdg = (90° − θ) mod 360°).
- `wind.from_deg` is the compass direction the wind blows FROM (meteorological, like MAVLink WIND), clockwise
  from north.
- Altitudes `alt_m` / `altitude_m` are metres above the origin (the origin's `alt_amsl_m` is the ground).
- Coordination `edges` and the per-vehicle order of `offsets` refer to vehicles: edges by sysid, offsets in the
  order the vehicles are listed. Vehicle order is also the priority of the paper's avoidance rule (section 4).

Example (see missions/*.yaml):

    name: loiter
    origin: {lat_deg: -35.3632621, lon_deg: 149.1652374, alt_amsl_m: 584}
    path: {type: circle, radius_m: 250, center_m: [0, 0], clockwise: true}
    field: {length_scale_m: auto, k_c: 10}
    coordination: {graph: ring, offsets: even}    # graph: none flies each alone; offsets: {spacing_m: 150} on a line
    obstacles: [{center_m: [250, 0], radius_m: 40, name: tower}]
    vehicles:
      - {sysid: 1, type: aerosonde, start: {pos_m: [0, 250], course_deg: 0}}
      - {sysid: 2, speed_mps: 1.0, turn_rate_limit_rps: 1.0, safety_radius_m: 0.05, start: {...}}  # paper robot
    control: {rate_hz: 10, command: heading, altitude_m: 100, settle_time_s: 60, duration_s: 300}
    wind: {speed_mps: 3, from_deg: 270, turbulence: light}
"""
from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Union

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    PrivateAttr,
    Tag,
    model_validator,
)

from . import limits as L


# ---------------------------------------------------------------- constrained numbers with our own messages
def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


def _greater(lo: float):
    def check(v: float) -> float:
        if not (math.isfinite(v) and v > lo):
            raise ValueError(f"must be > {lo:g}")
        return v
    return check


def _at_least(lo: float):
    def check(v: float) -> float:
        if not (math.isfinite(v) and v >= lo):
            raise ValueError(f"must be >= {lo:g}")
        return v
    return check


def _within(lo: float, hi: float):
    def check(v: float) -> float:
        if not (lo <= v <= hi):
            raise ValueError(f"must be >= {lo:g} and <= {hi:g}")
        return v
    return check


def _at_least_below(lo: float, hi: float):
    def check(v: float) -> float:
        if not (lo <= v < hi):
            raise ValueError(f"must be >= {lo:g} and < {hi:g}")
        return v
    return check


def _greater_at_most(lo: float, hi: float):
    def check(v: float) -> float:
        if not (lo < v <= hi):
            raise ValueError(f"must be > {lo:g} and <= {hi:g}")
        return v
    return check


Finite = Annotated[float, AfterValidator(_finite)]
Positive = Annotated[float, AfterValidator(_greater(0.0))]
NonNegative = Annotated[float, AfterValidator(_at_least(0.0))]
# Lengths and coordinates in metres: within the local frame's MAX_DISTANCE_M (limits.py).
Coordinate = Annotated[float, AfterValidator(_within(-L.MAX_DISTANCE_M, L.MAX_DISTANCE_M))]
Length = Annotated[float, AfterValidator(_greater_at_most(0.0, L.MAX_DISTANCE_M))]
Point2 = tuple[Coordinate, Coordinate]
Duration = Annotated[float, AfterValidator(_within(0.0, L.MAX_DURATION_S))]
RobotSpeed = Annotated[float, AfterValidator(_greater_at_most(0.0, L.MAX_ROBOT_SPEED_MPS))]
RobotTurnRate = Annotated[float, AfterValidator(_greater_at_most(0.0, L.MAX_ROBOT_TURN_RATE_RPS))]


def _name(v: str) -> str:
    if len(v) > L.MAX_NAME_CHARS or any(ch in v for ch in "/\\") or not v.isprintable():
        raise ValueError(f"must be at most {L.MAX_NAME_CHARS} printable characters without / or \\ (it names the "
                         f"run folder; got {v[:80]!r}). Fix: give a short name such as loiter")
    return v


def _profile_name(v: str) -> str:
    if not (0 < len(v) <= L.MAX_NAME_CHARS and all(ch.isalnum() or ch in "_-" for ch in v)):
        raise ValueError(f"must be an aircraft profile name: letters, digits, _ or - (got {v[:80]!r}). Fix: use "
                         "the name of a file aircraft/<type>.yaml, e.g. aerosonde")
    return v


def _positive_or_inf(v: float) -> float:
    if not (v > 0):
        raise ValueError("must be > 0 (or .inf for unlimited)")
    return v


def _auto_or_positive(v: Any) -> Any:
    if v == "auto":
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and 0 < v <= L.MAX_DISTANCE_M):
        raise ValueError(f"must be 'auto' or a length in metres > 0 and <= {L.MAX_DISTANCE_M:g} (got {v!r})")
    return float(v)


def _yaml_off(v: Any) -> Any:
    """YAML 1.1 reads an unquoted `off` as false: take it as the option "off"."""
    return "off" if v is False else v


def _gamma(v: Any) -> Any:
    if v in ("adaptive", "adaptive-unlatched", "reachable"):
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
        raise ValueError(f"must be 'adaptive', 'adaptive-unlatched', 'reachable' or a fixed level >= 0 (got {v!r})")
    return float(v)


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ---------------------------------------------------------------- sections
class Origin(Strict):
    """Geodetic origin of the local ENU frame (WGS-84)."""
    lat_deg: Annotated[float, AfterValidator(_within(-90.0, 90.0))]
    lon_deg: Annotated[float, AfterValidator(_within(-180.0, 180.0))]
    alt_amsl_m: Finite = 0.0


class CirclePath(Strict):
    """f(w) = c + R(sin w, cos w) clockwise, c + R(cos w, sin w) counter-clockwise."""
    type: Literal["circle"]
    radius_m: Length
    center_m: Point2 = (0.0, 0.0)
    clockwise: bool = True


class EllipsePath(Strict):
    """Semi-axes along x and y before the CCW rotation; clockwise like the circle."""
    type: Literal["ellipse"]
    semi_axis_x_m: Length
    semi_axis_y_m: Length
    center_m: Point2 = (0.0, 0.0)
    rotation_deg: Finite = 0.0
    clockwise: bool = True


class LissajousPath(Strict):
    """f(w) = (A_x sin(a w + δx) + c_x, A_y sin(b w + δy) + c_y); integer a, b."""
    type: Literal["lissajous"]
    amplitude_m: tuple[Length, Length]
    frequency: tuple[Annotated[int, Field(ge=1, le=L.MAX_LISSAJOUS_FREQUENCY)],
                     Annotated[int, Field(ge=1, le=L.MAX_LISSAJOUS_FREQUENCY)]]
    phase_rad: tuple[Finite, Finite] = (0.0, 0.0)
    center_m: Point2 = (0.0, 0.0)


class LinePath(Strict):
    """Open straight path; w in [0, 2π] spans start_m → end_m and it continues beyond."""
    type: Literal["line"]
    start_m: Point2
    end_m: Point2


class SplinePath(Strict):
    """Closed C² periodic cubic spline through the waypoints, in flying order; 2π per lap."""
    type: Literal["spline"]
    waypoints_m: Annotated[list[Point2], Field(min_length=3, max_length=L.MAX_WAYPOINTS)]


PathSpec = Annotated[Union[CirclePath, EllipsePath, LissajousPath, LinePath, SplinePath], Field(discriminator="type")]
PATH_TAGS = ("circle", "ellipse", "lissajous", "line", "spline")


class FieldSettings(Strict):
    """DSCVF gains and options; a key left out takes dscvf_gcs.field.FieldOptions' default (the paper's Fig. 4), except
    in an aircraft mission: its gains are derived (mission/gains.py) and its options beyond the paper are the loiter
    mission's (resolve.AIRCRAFT_OPTION_DEFAULTS).
    Gains and γ are in normalised units (positions divided by ℓ, R2)."""
    length_scale_m: Annotated[Any, BeforeValidator(_auto_or_positive)] = "auto"   # auto: path.extent_m() / 5
    k1: NonNegative | None = None
    k2: NonNegative | None = None
    k_c: NonNegative | None = None
    k_r: NonNegative | None = None
    k_s: NonNegative | None = None
    k_theta: Positive | None = None
    gamma: Annotated[Any, BeforeValidator(_gamma)] = None
    reactive: Literal["default", "literal"] | None = None
    bump: Literal["constant", "smooth"] | None = None
    bump_a: NonNegative | None = None
    bump_b: NonNegative | None = None
    bump_smooth_l: Positive | None = None
    law: Literal["paper", "feedforward"] | None = None
    avoidance: Annotated[Literal["paper", "symmetric", "off"], BeforeValidator(_yaml_off)] | None = None
    sensing_range_m: Annotated[float, AfterValidator(_positive_or_inf)] | None = None
    wdot_max: Positive | None = None
    exit_margin: NonNegative | None = None
    trigger: Literal["static", "relative"] | None = None      # beyond DSCVF.md: moving discs by relative motion
    trigger_horizon_turns: Positive | None = None              # relative trigger's look-ahead (fraction of a turn)
    gamma_margin_m: NonNegative | None = None                  # beyond DSCVF.md: latched level this far outside Q
    w_episode: Literal["paper", "abreast"] | None = None       # beyond DSCVF.md: w keeps up while avoiding
    guard: Annotated[Literal["off", "towers", "aircraft", "towers+aircraft"],
                     BeforeValidator(_yaml_off)] | None = None   # beyond DSCVF.md: u keeps a full turn clear of the
    # towers in reach (field/guard.py), pairs of commanded aircraft keep a certificate (field/separation.py)
    separation_lag_s: NonNegative | None = None    # `aircraft` guard: latency + roll-in lag in its margin (s)


class EdgesGraph(Strict):
    edges: Annotated[list[tuple[int, int]], Field(min_length=1, max_length=L.MAX_EDGES)]   # pairs of sysids


def _str_or(other: str):
    """Callable discriminator: a string takes the named branch, anything else the other (one error list only)."""
    return Discriminator(lambda v: "by-name" if isinstance(v, str) else other)


class SpacingOffsets(Strict):
    """Offsets by arc length: vehicle i's virtual point starts spacing_m·i metres along the path ahead of vehicle
    0's (w*_i from the path's own |f′|); on a closed path the N − 1 gaps must fit in one lap."""
    spacing_m: Length


GraphSpec = Annotated[Union[Annotated[Literal["ring", "complete", "line", "none"], Tag("by-name")],
                            Annotated[EdgesGraph, Tag("by-edges")]], _str_or("by-edges")]
OffsetsSpec = Annotated[Union[Annotated[Literal["even"], Tag("by-name")],
                              Annotated[SpacingOffsets, Tag("by-spacing")],
                              Annotated[Annotated[list[Finite], Field(max_length=L.MAX_VEHICLES)], Tag("by-list")]],
                        Discriminator(lambda v: "by-name" if isinstance(v, str) else
                                      "by-spacing" if isinstance(v, (dict, SpacingOffsets)) else "by-list")]


class CoordinationSettings(Strict):
    # ring | line | complete | none (independent vehicles: no consensus, empty Laplacian) | {edges: [[sysid, sysid]]}
    graph: GraphSpec = "ring"
    # w*_i in vehicle order (w units); even: w*_i = i·period/N (closed paths); {spacing_m: s}: s metres of arc
    # length between consecutive vehicles (open or closed paths)
    offsets: OffsetsSpec = "even"


class Start(Strict):
    pos_m: Point2
    course_deg: Finite                       # θ, CCW from east (see the module docstring)
    alt_m: Finite | None = None              # default: control.altitude_m


class Vehicle(Strict):
    """An aircraft by `type` (a profile in aircraft/<type>.yaml), or a paper robot by speed_mps + turn_rate_limit_rps.
    The optional keys override the profile (the stricter of profile and autopilot is the caller's job)."""
    sysid: Annotated[int, AfterValidator(_within(1, 254))]            # MAVLink system id (255 is the GCS)
    type: Annotated[str, AfterValidator(_profile_name)] | None = None
    speed_mps: RobotSpeed | None = None               # paper robot: constant ground speed v
    turn_rate_limit_rps: RobotTurnRate | None = None  # paper robot: ū
    airspeed_mps: Positive | None = None              # aircraft: flown airspeed (default the profile's cruise)
    roll_limit_deg: Annotated[float, AfterValidator(_at_least_below(L.MIN_ROLL_LIMIT_DEG, 90.0))] | None = None
    safety_radius_m: Length | None = None             # r_c (required for a paper robot)
    altitude_m: Finite | None = None                  # default control.altitude_m
    path: PathSpec | None = None                      # own path; default the mission's path
    start: Start | None = None                        # required on a rig; with --connect: where it is when engaged
    w0: Finite | None = None                          # default: nearest point of the path, on the lap of w*_i

    @model_validator(mode="after")
    def _kind(self):
        robot = self.speed_mps is not None or self.turn_rate_limit_rps is not None
        if self.type is not None and robot:
            raise ValueError("has both type and speed_mps/turn_rate_limit_rps. Fix: give either type (an aircraft "
                             "profile) or speed_mps + turn_rate_limit_rps (a paper robot), not both")
        if self.type is None:
            missing = [k for k in ("speed_mps", "turn_rate_limit_rps", "safety_radius_m") if getattr(self, k) is None]
            if missing:
                raise ValueError(f"a paper robot (no type) needs {', '.join(missing)}. Fix: add them, or give "
                                 "type: <profile> for an aircraft")
            extra = [k for k in ("airspeed_mps", "roll_limit_deg") if getattr(self, k) is not None]
            if extra:
                raise ValueError(f"{', '.join(extra)} only apply to an aircraft. Fix: remove them or give "
                                 "type: <profile>")
        return self

    @property
    def is_aircraft(self) -> bool:
        return self.type is not None


class ControlSettings(Strict):
    rate_hz: Annotated[float, AfterValidator(_within(L.MIN_RATE_HZ, L.MAX_RATE_HZ))] = 10.0
    command: Literal["heading", "bank"] = "heading"
    altitude_m: Finite = 100.0            # aircraft: ALTITUDE_FLOOR_M..ALTITUDE_CEILING_M (resolve.py)
    settle_time_s: Duration = 60.0
    duration_s: Annotated[float, AfterValidator(_greater_at_most(0.0, L.MAX_DURATION_S))] = 300.0


class WindSettings(Strict):
    speed_mps: Annotated[float, AfterValidator(_within(0.0, L.MAX_WIND_MPS))] = 0.0
    from_deg: Annotated[float, AfterValidator(_within(0.0, 360.0))] = 0.0   # compass, where the wind comes from
    turbulence: Literal["none", "light", "moderate"] = "none"


class Obstacle(Strict):
    center_m: Point2
    radius_m: Length
    name: Annotated[str, Field(max_length=L.MAX_NAME_CHARS)] | None = None


class Mission(Strict):
    name: Annotated[str, Field(min_length=1), AfterValidator(_name)]
    description: str | None = None
    origin: Origin | None = None          # required when any vehicle is an aircraft
    path: PathSpec
    field: FieldSettings = FieldSettings()
    coordination: CoordinationSettings = CoordinationSettings()
    obstacles: Annotated[list[Obstacle], Field(max_length=L.MAX_OBSTACLES)] = []
    vehicles: Annotated[list[Vehicle], Field(min_length=1, max_length=L.MAX_VEHICLES)]
    control: ControlSettings = ControlSettings()
    wind: WindSettings = WindSettings()

    _source: str = PrivateAttr(default="<mission>")   # file name for messages, set by load.py

    @property
    def source(self) -> str:
        return self._source


def all_field_names() -> set[str]:
    """Every key the schema knows (for 'did you mean' hints on typos)."""
    names: set[str] = set()
    for model in (Origin, CirclePath, EllipsePath, LissajousPath, LinePath, SplinePath, FieldSettings, EdgesGraph,
                  SpacingOffsets, CoordinationSettings, Start, Vehicle, ControlSettings, WindSettings, Obstacle,
                  Mission):
        names.update(model.model_fields)
    return names
