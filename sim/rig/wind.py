"""Wind for one JSBSim aircraft: a steady wind plus optional MIL-F-8785C (Dryden-form) turbulence.

JSBSim facts (SITL_JSBSIM.md): `atmosphere/wind-north|east|down-fps` is the air-mass velocity (where it blows
toward); `atmosphere/gust-north|east|down-fps` is added to it. MAVLink WIND reports the direction the wind comes FROM.

Turbulence is generated here, one `Gusts` per aircraft, and written to the gust properties; JSBSim's own
(`atmosphere/turb-type` 3, Milspec) stays off. It takes its intensity from the altitude above SEA level (FGWinds
calls Turbulence(AltitudeASL)), so the same flight 100 m above ground got the high-altitude table over a 584 m
field and the boundary-layer model over a sea-level one; and at low altitude its W20 was the mission's wind, so
the severity did nothing there. Measured (JSBSim 1.3.3, Aerosonde at 100 m AGL, 3 m/s wind; sigma north, east,
down): "light" 1.8/2.4/2.3 m/s over the 584 m field, 0.35/0.48/0.30 m/s at sea level, "moderate" the same
0.35/0.48/0.30 at sea level. MIL-F-8785C's light turbulence at 100 m is 1.06/1.06/0.77 m/s, at any field
elevation (dryden_scales).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FT_PER_M = 1.0 / 0.3048
KT_MPS = 1852.0 / 3600.0
# MIL-F-8785C 3.7.3.4 (low altitude): the intensity is set by the wind speed at 20 ft, W20 = 15 kt for light,
# 30 kt for moderate and 45 kt for severe turbulence (sigma_w = 0.1 W20)
W20_BY_SEVERITY_MPS = {"none": 0.0, "light": 15.0 * KT_MPS, "moderate": 30.0 * KT_MPS, "severe": 45.0 * KT_MPS}
LOW_ALTITUDE_MIN_FT = 10.0       # the standard's height functions are clipped at 10 ft ...
LOW_ALTITUDE_MAX_FT = 1000.0     # ... and hold up to 1000 ft AGL; the rig's aircraft fly below (a small UAV's
                                 # ceiling is ~120 m): above it the rig keeps the 1000 ft figures


def dryden_scales(h_agl_m: float, severity: str) -> tuple[float, float, float, float]:
    """(L_u = L_v, L_w in metres; sigma_u = sigma_v, sigma_w in m/s) of MIL-F-8785C's low-altitude model
    (Figs. 10-11) at h_agl_m above ground."""
    h_ft = min(max(h_agl_m * FT_PER_M, LOW_ALTITUDE_MIN_FT), LOW_ALTITUDE_MAX_FT)
    k = 0.177 + 0.000823 * h_ft
    sigma_w = 0.1 * W20_BY_SEVERITY_MPS[severity]
    return (h_ft / k ** 1.2 / FT_PER_M, h_ft / FT_PER_M, sigma_w / k ** 0.4, sigma_w)


class Gusts:
    """Turbulence for ONE aircraft: u along the mean wind, v across it, w down, each a first-order Gauss-Markov
    process with the Dryden correlation times L_u/V, L_v/(2V), L_w/(2V) (the MIL-STD-1797A forms cited by Yeager
    1998), discretised exactly, so each component keeps its sigma whatever the step. Starts in the stationary
    distribution. Linear gusts only: the rotational ones (sigma_p ~ 0.1 rad/s for a 3 m span) are left out."""

    def __init__(self, severity: str, toward_rad: float, seed=None) -> None:
        if severity not in W20_BY_SEVERITY_MPS:
            raise ValueError(f"wind.turbulence: '{severity}' is not one of {sorted(W20_BY_SEVERITY_MPS)}")
        self.severity = severity
        self._cos, self._sin = math.cos(toward_rad), math.sin(toward_rad)
        self._rng = np.random.default_rng(seed)
        self._uvw = None

    def step(self, dt_s: float, airspeed_mps: float, h_agl_m: float) -> tuple[float, float, float]:
        """Advance by dt_s at this true airspeed and height; the gust (north, east, down) in m/s."""
        l_uv, l_w, s_uv, s_w = dryden_scales(h_agl_m, self.severity)
        sigma = (s_uv, s_uv, s_w)
        nu = self._rng.standard_normal(3).tolist()       # scalar maths below: this runs at 40 Hz per aircraft
        if self._uvw is None:
            self._uvw = [s * n for s, n in zip(sigma, nu)]
        else:
            v = max(float(airspeed_mps), 1.0)
            dt = max(float(dt_s), 0.0)
            for k, tau_s in enumerate((l_uv / v, l_uv / (2.0 * v), l_w / (2.0 * v))):
                a = math.exp(-dt / tau_s)
                self._uvw[k] = a * self._uvw[k] + sigma[k] * math.sqrt(1.0 - a * a) * nu[k]
        u, v_, w = self._uvw
        return (self._cos * u - self._sin * v_, self._sin * u + self._cos * v_, w)


@dataclass(frozen=True)
class Wind:
    speed_mps: float = 0.0       # steady horizontal wind speed
    from_deg: float = 0.0        # direction the wind comes from, clockwise from north
    down_mps: float = 0.0        # steady vertical air-mass velocity, positive down
    turbulence: str = "none"     # none | light | moderate | severe
    seed: int | None = None      # the turbulence generator's seed (reproducible runs; None: fresh entropy)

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
        if wind.turbulence not in W20_BY_SEVERITY_MPS:
            raise ValueError(f"wind.turbulence: '{wind.turbulence}' is not one of {sorted(W20_BY_SEVERITY_MPS)}")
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
        """Write the steady wind into a JSBSim executive, after run_ic (run_ic clears the atmosphere's wind);
        JSBSim's own turbulence off (the module docstring), the gusts zeroed until `gusts()` writes them."""
        fdm["atmosphere/wind-north-fps"] = self.north_mps * FT_PER_M
        fdm["atmosphere/wind-east-fps"] = self.east_mps * FT_PER_M
        fdm["atmosphere/wind-down-fps"] = self.down_mps * FT_PER_M
        fdm["atmosphere/turb-type"] = 0
        for axis in ("north", "east", "down"):
            fdm[f"atmosphere/gust-{axis}-fps"] = 0.0

    def gusts(self) -> Gusts | None:
        """A fresh turbulence generator for one aircraft (None in calm air), seeded with `seed`."""
        if self.turbulence == "none":
            return None
        return Gusts(self.turbulence, math.radians(self.from_deg + 180.0), self.seed)
