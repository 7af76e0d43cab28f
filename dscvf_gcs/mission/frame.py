"""The mission's local frame: WGS-84 geodetic ↔ ENU metres about the origin (pymap3d), and course ↔ heading.

Course θ is CCW from east (DSCVF.md); MAVLink heading is clockwise from north: hdg = (90° − θ) mod 360°.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d


@dataclass(frozen=True)
class LocalFrame:
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float = 0.0

    def to_enu(self, lat_deg, lon_deg, alt_amsl_m):
        """Geodetic → (east_m, north_m, up_m), vectorised."""
        e, n, u = pymap3d.geodetic2enu(np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float),
                                       np.asarray(alt_amsl_m, dtype=float), self.lat_deg, self.lon_deg,
                                       self.alt_amsl_m)
        return np.asarray(e), np.asarray(n), np.asarray(u)

    def to_geodetic(self, east_m, north_m, up_m=0.0):
        """(east_m, north_m, up_m) → (lat_deg, lon_deg, alt_amsl_m), vectorised."""
        lat, lon, alt = pymap3d.enu2geodetic(np.asarray(east_m, dtype=float), np.asarray(north_m, dtype=float),
                                             np.asarray(up_m, dtype=float), self.lat_deg, self.lon_deg,
                                             self.alt_amsl_m)
        return np.asarray(lat), np.asarray(lon), np.asarray(alt)


def course_rad_to_heading_deg(course_rad):
    """θ (rad, CCW from east) → compass heading in [0, 360) degrees."""
    return np.mod(90.0 - np.degrees(course_rad), 360.0)


def heading_deg_to_course_rad(heading_deg):
    """Compass heading (deg) → θ in (−π, π] rad, CCW from east."""
    theta = np.radians(90.0 - np.asarray(heading_deg, dtype=float))
    return np.pi - np.mod(np.pi - theta, 2.0 * np.pi)


def wind_velocity_mps(speed_mps: float, from_deg: float) -> np.ndarray:
    """ENU air-mass velocity (east, north) of a wind blowing FROM compass direction from_deg."""
    toward = np.radians(from_deg + 180.0)
    return speed_mps * np.array([np.sin(toward), np.cos(toward)])
