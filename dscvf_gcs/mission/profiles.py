"""Aircraft profiles (aircraft/<type>.yaml) and the turning limits they imply (DSCVF.md "Frames and symbols", R1).

A coordinated turn at bank φ gives ω = g·tan φ / V. Over ground in wind W the worst case is V_ground,max = V_air + |W|:
ū = g·tan φ_max / V_ground,max and ρ = V_ground,max / ū = V_ground,max² / (g·tan φ_max). Paper robots: ρ = v / ū.
"""
from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from dscvf_gcs.field import physics

from .errors import MissionError, Problem, from_validation_error
from .reader import load_yaml_file
from .schema import Positive

PROJECT_AIRCRAFT_DIR = Path(__file__).resolve().parents[2] / "aircraft"


class AircraftProfile(BaseModel):
    """One aircraft type. `sitl` is free-form settings for the JSBSim rig (the GCS does not read it); `jsbsim_model`
    only the rig reads (a real aircraft's profile has none). With `limits_from_autopilot` the profile's limits are
    conservative defaults for validate and the connected autopilot's ROLL_LIMIT_DEG, AIRSPEED_MIN / AIRSPEED_CRUISE /
    AIRSPEED_MAX replace them when flown (station/engage.py `autopilot_limits`)."""
    model_config = ConfigDict(extra="forbid")
    name: str
    description: str | None = None
    cruise_airspeed_mps: Positive
    min_airspeed_mps: Positive
    max_airspeed_mps: Positive
    roll_limit_deg: Positive
    safety_radius_m: Positive
    jsbsim_model: str | None = None
    limits_from_autopilot: bool = False
    loiter_radius_m: Positive | None = None     # the autopilot's own loiter radius (release, WP_LOITER_RAD)
    heading_lag_s: Positive | None = None       # turn-command lag (roll-in + link); unset: 0.8 s (gains.py)
    sitl: dict | None = None

    @model_validator(mode="after")
    def _ordered(self):
        if not self.roll_limit_deg < 90:
            raise ValueError(f"roll_limit_deg must be < 90 (got {self.roll_limit_deg}). Fix: give the bank limit "
                             "in degrees, e.g. 35")
        if not self.min_airspeed_mps <= self.cruise_airspeed_mps <= self.max_airspeed_mps:
            raise ValueError(f"airspeeds must satisfy min <= cruise <= max (got {self.min_airspeed_mps}, "
                             f"{self.cruise_airspeed_mps}, {self.max_airspeed_mps}). Fix: correct min_airspeed_mps, "
                             "cruise_airspeed_mps or max_airspeed_mps")
        return self


def turn_rate_limit_rps(roll_limit_deg, ground_speed_max_mps) -> float:
    """ū = g·tan φ_max / V_ground,max (R1), for one aircraft (field/physics.py)."""
    return float(physics.turn_rate_limit_rps(roll_limit_deg, ground_speed_max_mps))


def turn_radius_m(roll_limit_deg, ground_speed_max_mps) -> float:
    """ρ = V_ground,max² / (g·tan φ_max) (R1), for one aircraft (field/physics.py)."""
    return float(physics.turn_radius_m(roll_limit_deg, ground_speed_max_mps))


def profile_dirs(mission_source: str | None = None, extra: list[Path] | None = None) -> list[Path]:
    """Where aircraft/<type>.yaml is looked up: `extra` first, then aircraft/ beside the mission's folder, then the
    project's aircraft/."""
    dirs = [Path(d) for d in (extra or [])]
    if mission_source and not mission_source.startswith("<"):
        dirs.append(Path(mission_source).resolve().parent.parent / "aircraft")
    dirs.append(PROJECT_AIRCRAFT_DIR)
    unique: list[Path] = []
    for d in dirs:
        if d not in unique:
            unique.append(d)
    return unique


def load_profile_file(path: Path) -> AircraftProfile:
    source = str(path)
    data = load_yaml_file(path)      # bounded, like a mission file (reader.py)
    if not isinstance(data, dict):
        raise MissionError(source, [Problem("error", "(top level)", "an aircraft profile must be a YAML mapping. "
                                            "Fix: see aircraft/aerosonde.yaml")])
    try:
        return AircraftProfile.model_validate(data)
    except ValidationError as exc:
        raise MissionError(source, from_validation_error(exc, set(AircraftProfile.model_fields), ())) from None


def find_profile(type_name: str, dirs: list[Path]) -> Path | None:
    for d in dirs:
        candidate = d / f"{type_name}.yaml"
        if candidate.is_file():
            return candidate
    return None


def available_types(dirs: list[Path]) -> list[str]:
    return sorted({p.stem for d in dirs if d.is_dir() for p in d.glob("*.yaml")})
