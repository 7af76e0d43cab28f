# Aerosonde (Beard and McLain 2012, App. E, corrected set); JSBSim model in aerosonde/.
# Level-flight trim of the model: 25 m/s at ~80 % throttle, alpha ~3 deg; stall alpha 0.41 rad.
# Full up elevator (30 deg) trims CL 1.26: 1 g flight down to ~15.9 m/s, so the minimum airspeed keeps a margin.
name: aerosonde
description: Aerosonde small UAV (11 kg, 2.9 m span), Beard and McLain 2012 App. E corrected set
jsbsim_model: aerosonde
cruise_airspeed_mps: 22.0
min_airspeed_mps: 17.0
max_airspeed_mps: 30.0
roll_limit_deg: 40.0
safety_radius_m: 10.0
loiter_radius_m: 80.0
# SITL-only hints for the rig's autopilot (the ground station ignores them)
sitl:
  trim_throttle: 0.75       # throttle integrator start (the spawn settles the real trim)
  turn_pitch_ff_rad: 0.12   # CL / CL_alpha at cruise: extra alpha per (1/cos(phi) - 1)
  roll_yaw_ff_s: 0.097      # aileron per yaw rate, (Cl_r / Cl_da) b / (2 V_cruise) = 1.47 * 2.8956 / 44
  climb_rate_max_mps: 3.0
  sink_rate_max_mps: 3.0
