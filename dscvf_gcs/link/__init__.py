"""MAVLink link layer of the ground station: connections, vehicle registry, telemetry, dialects, ACKs."""

from dscvf_gcs.link.acks import AckResult
from dscvf_gcs.link.ardupilot import ArduPlaneCommander, turn_radius_m, TURN_RADIUS_PARAMS
from dscvf_gcs.link.commander import Commander, CommandRefused
from dscvf_gcs.link.fleet import FleetLink
from dscvf_gcs.link.px4 import PX4Commander
from dscvf_gcs.link.registry import VehicleRegistry, VehicleTrack

__all__ = ["AckResult", "ArduPlaneCommander", "Commander", "CommandRefused", "FleetLink", "PX4Commander",
           "TURN_RADIUS_PARAMS", "VehicleRegistry", "VehicleTrack", "turn_radius_m"]
