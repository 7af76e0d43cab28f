# Aerosonde-XL: the Aerosonde Froude-scaled 1.5x in length (37 kg, 4.34 m span); JSBSim model in aerosonde_xl/.
# Level-flight trim of the model: 30.6 m/s at ~80 % throttle (the Aerosonde's 25 m/s point x sqrt(1.5)).
name: aerosonde_xl
description: Aerosonde scaled 1.5x in length under Froude similarity (37 kg, 4.3 m span)
jsbsim_model: aerosonde_xl
cruise_airspeed_mps: 27.0
min_airspeed_mps: 21.0
max_airspeed_mps: 36.0
roll_limit_deg: 35.0
safety_radius_m: 15.0
loiter_radius_m: 150.0
sitl:
  trim_throttle: 0.75       # throttle integrator start (the spawn settles the real trim)
  turn_pitch_ff_rad: 0.12   # CL / CL_alpha at cruise: extra alpha per (1/cos(phi) - 1)
  roll_yaw_ff_s: 0.118      # aileron per yaw rate, (Cl_r / Cl_da) b / (2 V_cruise) = 1.47 * 4.343 / 54
  climb_rate_max_mps: 3.5
  sink_rate_max_mps: 3.5
