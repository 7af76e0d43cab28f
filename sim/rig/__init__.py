"""The JSBSim SITL rig (`dscvf-sitl`, fleet.py): aircraft (vehicle.py: JSBSim model, autopilot, wind) behind
ArduPlane-compatible MAVLink endpoints (mavlink_endpoint.py).

Nothing is imported here (the rig's worker processes import the aircraft when they spawn them).
"""
