"""Wind for one JSBSim aircraft: a steady wind plus optional MIL-F-8785C (Dryden-form) turbulence.

JSBSim facts (SITL_JSBSIM.md): `atmosphere/wind-north|east|down-fps` is the air-mass velocity (where it blows
toward); turbulence via `atmosphere/turb-type` 3 (Milspec) with the 20 ft wind speed and a severity index.
MAVLink WIND reports the direction the wind comes FROM.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

FT_PER_M = 1.0 / 0.3048
# MIL-F-8785C probability-of-exceedance index used by JSBSim's milspec turbulence
SEVERITY_INDEX = {"none": 0, "light": 3, "moderate": 4, "severe": 6}


@dataclass(frozen=True)
class Wind:
    speed_mps: float = 0.0       # steady horizontal wind speed
    from_deg: float = 0.0        # direction the wind comes from, clockwise from north
    down_mps: float = 0.0        # steady vertical air-mass velocity, positive down
    turbulence: str = "none"     # none | light | moderate | severe
    seed: int | None = None      # JSBSim's turbulence generator seed (reproducible runs)

    @classmethod
    def from_config(cls, config) -> "Wind":
        """Accepts None (calm), a Wind, or a mapping {speed_mps, from_deg, down_mps, turbulence, seed}."""
        if config is None:
            return cls()
        if isinstance(config, Wind):
            return config
        if not isinstance(config, dict):
            raise TypeError(f"wind: expected a mapping like {{speed_mps: 5, from_deg: 270}}, got {config!r}")
        unknown = set(config) - {"speed_mps", "from_deg", "down_mps", "turbulence", "seed"}
        if unknown:
            raise ValueError(f"wind: unknown field(s) {sorted(unknown)}; allowed: speed_mps, from_deg, down_mps, "
                             "turbulence, seed")
        wind = cls(speed_mps=float(config.get("speed_mps", 0.0)), from_deg=float(config.get("from_deg", 0.0)),
                   down_mps=float(config.get("down_mps", 0.0)), turbulence=str(config.get("turbulence", "none")),
                   seed=config.get("seed"))
        if not (wind.speed_mps >= 0.0 and math.isfinite(wind.speed_mps)):
            raise ValueError(f"wind.speed_mps: must be a finite number >= 0, got {wind.speed_mps}")
        if wind.turbulence not in SEVERITY_INDEX:
            raise ValueError(f"wind.turbulence: '{wind.turbulence}' is not one of {sorted(SEVERITY_INDEX)}")
        return wind

    @property
    def north_mps(self) -> float:
        """Air-mass velocity north (it blows toward from_deg + 180)."""
        return -self.speed_mps * math.cos(math.radians(self.from_deg))

    @property
    def east_mps(self) -> float:
        return -self.speed_mps * math.sin(math.radians(self.from_deg))

    @property
    def ned_mps(self) -> tuple[float, float, float]:
        return self.north_mps, self.east_mps, self.down_mps

    def apply(self, fdm) -> None:
        """Write the wind into a JSBSim executive, after run_ic (run_ic clears the atmosphere's wind)."""
        fdm["atmosphere/wind-north-fps"] = self.north_mps * FT_PER_M
        fdm["atmosphere/wind-east-fps"] = self.east_mps * FT_PER_M
        fdm["atmosphere/wind-down-fps"] = self.down_mps * FT_PER_M
        severity = SEVERITY_INDEX[self.turbulence]
        if severity == 0:
            fdm["atmosphere/turb-type"] = 0
            return
        fdm["atmosphere/turb-type"] = 3
        fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = max(self.speed_mps, 1.0) * FT_PER_M
        fdm["atmosphere/turbulence/milspec/severity"] = severity
        if self.seed is not None:
            fdm["simulation/randomseed"] = int(self.seed)
            fdm["atmosphere/randomseed"] = int(self.seed)
