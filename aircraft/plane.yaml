# A generic fixed-wing flown by its own autopilot (ArduPlane, PX4): no JSBSim model, so the rig cannot fly it.
# Connected (--connect), the ground station takes the limits from the autopilot's parameters: ROLL_LIMIT_DEG,
# AIRSPEED_MIN / AIRSPEED_CRUISE / AIRSPEED_MAX (FW_R_LIM, FW_AIRSPD_MIN/TRIM/MAX on PX4); WP_LOITER_RAD is recorded.
# The values below are conservative defaults for `dscvf-gcs validate` (a low bank limit and a high top speed give
# the largest turning radius): ArduPlane's defaults are ROLL_LIMIT_DEG 45, AIRSPEED_MIN 9, AIRSPEED_CRUISE 22,
# AIRSPEED_MAX 22, WP_LOITER_RAD 60.
name: plane
description: generic fixed-wing, limits from the connected autopilot (conservative defaults for validate)
limits_from_autopilot: true
cruise_airspeed_mps: 22.0
min_airspeed_mps: 15.0
max_airspeed_mps: 30.0
roll_limit_deg: 35.0
safety_radius_m: 15.0
loiter_radius_m: 80.0
