"""The JSBSim SITL rig (`dscvf-sitl`, fleet.py): aircraft (vehicle.py: JSBSim model, autopilot, wind) behind
ArduPlane-compatible MAVLink endpoints (mavlink_endpoint.py). Of the ground station's package it uses only
dscvf_gcs.protocol (signing, ports, the ready line) and dscvf_gcs.mission (to read a mission's fleet).

Nothing is imported here (the rig's worker processes import the aircraft when they spawn them).
"""
