"""MAVLink link layer of the ground station: connections, vehicle registry, telemetry, dialects, ACKs.

The names below (`from dscvf_gcs.link import FleetLink`) are imported from their module on first use, so importing
one link module (dscvf_gcs.link.frame, dscvf_gcs.link.signing, ...) does not import the others or pymavlink.
"""
from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {                            # name -> the link module that defines it
    "AckResult": "acks",
    "ArduPlaneCommander": "ardupilot", "TURN_RADIUS_PARAMS": "ardupilot", "turn_radius_m": "ardupilot",
    "Commander": "commander", "CommandRefused": "commander",
    "FleetLink": "fleet",
    "PX4Commander": "px4",
    "VehicleRegistry": "registry", "VehicleTrack": "registry",
}

__all__ = ["AckResult", "ArduPlaneCommander", "Commander", "CommandRefused", "FleetLink", "PX4Commander",
           "TURN_RADIUS_PARAMS", "VehicleRegistry", "VehicleTrack", "turn_radius_m"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:                  # not an export: a submodule not imported yet, or a typo
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value             # later look-ups do not come here again
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:
    from dscvf_gcs.link.acks import AckResult
    from dscvf_gcs.link.ardupilot import TURN_RADIUS_PARAMS, ArduPlaneCommander, turn_radius_m
    from dscvf_gcs.link.commander import Commander, CommandRefused
    from dscvf_gcs.link.fleet import FleetLink
    from dscvf_gcs.link.px4 import PX4Commander
    from dscvf_gcs.link.registry import VehicleRegistry, VehicleTrack
