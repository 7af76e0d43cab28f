# The paper's Fig. 5 experiment scaled to UAVs: the figure (A sin 3w, A sin 2w) with A = 1300 m, whose tightest
# turn radius is 0.0898 A = 117 m = 1.54 rho of an Aerosonde (rho = (22 + 3)^2 / (g tan 40 deg) = 76 m). The two
# no-fly towers keep the figure's positions and radii scaled by the same factor A / 0.6 (r/rho = 2.9 and 5.7, as
# on the platform: 3 and 6). Gains are Fig. 5's (k_c = 1, k_theta = 5, k_s = 1.25) in normalised units.
# Field keys: docs/design/DSCVF.md; one record per option: docs/design/decisions/ (README.md).
name: lissajous
description: four Aerosondes on a scaled Fig. 5 Lissajous figure with two no-fly towers
origin: {lat_deg: -35.3632621, lon_deg: 149.1652374, alt_amsl_m: 584}
path: {type: lissajous, amplitude_m: [1300, 1300], frequency: [3, 2], phase_rad: [0, 0], center_m: [0, 0]}
field:
  length_scale_m: auto     # l, m, auto | > 0: auto = extent / 5 = 260 m (length-scale.md)
  # k_c (coordination), k_theta (1/s), k_s (r_Q = k_s r + r_c): Fig. 5's gains, normalised by l (mission-gains.md)
  # law, k_theta, k1, k2, k_c left out: derived from the aircraft and the path (derived-gains.md; validate prints them)
  k_s: 1.25
  avoidance: paper         # paper (yields to aircraft listed before) | symmetric | off (DSCVF.md section 4)
  trigger: relative        # static | relative: other aircraft judged by their motion (relative-trigger.md)
  guard: towers            # off | towers: no turn gives up the last full turn clear of the towers (tower-guard.md)
coordination:
  graph: ring
  # Five evenly spaced slots, four used: w*_i = pi/20 + i 2pi/5. On this figure two virtual points meet at a
  # self-crossing when their offsets differ by 2pi/3, pi or 4pi/3 (so four-way even spacing would make pairs meet
  # every lap); these differences keep every pair >= 650 m apart under perfect coordination, so avoidance is for the
  # towers and for disturbances, not for a planned conflict. The common pi/20 keeps every start clear of the towers
  # (Assumption 3).
  offsets: [0.1570796327, 1.4137166941, 2.6703537556, 3.9269908170]
obstacles:
  - {name: tower_north, center_m: [0, 1300], radius_m: 217}   # Fig. 5: (1, 1.6), r = 0.1
  - {name: tower_south, center_m: [0, -650], radius_m: 433}   # Fig. 5: (1, 0.7), r = 0.2
# Starts on the figure at w_i(0) = w*_i with the tangent course.
vehicles:
  - {sysid: 1, type: aerosonde, w0: 0.1570796327, start: {pos_m: [590.1876497, 401.7220927], course_deg: 35.4355452}}
  - {sysid: 2, type: aerosonde, w0: 1.4137166941,
     start: {pos_m: [-1158.3084814, 401.7220927], course_deg: -125.6038298}}
  - {sysid: 3, type: aerosonde, w0: 2.6703537556,
     start: {pos_m: [1283.9948427, -1051.7220926], course_deg: 111.7625422}}
  - {sysid: 4, type: aerosonde, w0: 3.9269908170, start: {pos_m: [-919.2388155, 1300], course_deg: 0}}
control: {rate_hz: 10, command: heading, altitude_m: 100, settle_time_s: 120, duration_s: 900}
wind: {speed_mps: 3, from_deg: 270, turbulence: light}
