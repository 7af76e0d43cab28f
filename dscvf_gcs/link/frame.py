"""Geodetic -> local ENU for the link's tracks, through the mission's frame (dscvf_gcs.mission.frame, pymap3d).

`frame` may be the mission's LocalFrame, any object with lat_deg / lon_deg / alt_amsl_m (e.g. the mission's
Origin), or a (lat_deg, lon_deg, alt_amsl_m) tuple.
"""

from dscvf_gcs.mission.frame import LocalFrame


def as_local_frame(frame) -> LocalFrame:
    if isinstance(frame, LocalFrame):
        return frame
    if isinstance(frame, (tuple, list)) and len(frame) == 3:
        return LocalFrame(float(frame[0]), float(frame[1]), float(frame[2]))
    if all(hasattr(frame, n) for n in ("lat_deg", "lon_deg", "alt_amsl_m")):
        return LocalFrame(float(frame.lat_deg), float(frame.lon_deg), float(frame.alt_amsl_m))
    raise TypeError(f"frame {frame!r}: expected the mission's LocalFrame, an origin with lat_deg / lon_deg / "
                    f"alt_amsl_m, or a (lat_deg, lon_deg, alt_amsl_m) tuple")


def geodetic_to_enu_m(frame, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
    east, north, up = as_local_frame(frame).to_enu(lat_deg, lon_deg, alt_amsl_m)
    return float(east), float(north), float(up)


def offset_geodetic(lat_deg: float, lon_deg: float, alt_amsl_m: float, east_m: float, north_m: float):
    """The point east_m / north_m from (lat, lon): used for DO_REPOSITION carrots and offboard targets."""
    lat, lon, _ = LocalFrame(lat_deg, lon_deg, alt_amsl_m).to_geodetic(east_m, north_m, 0.0)
    return float(lat), float(lon)
