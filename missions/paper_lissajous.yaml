# The paper's Fig. 5 platform experiment (DSCVF.md section 6): four robots on the Lissajous figure
# f(w) = (0.6 sin 3w + 1, 0.6 sin 2w + 1), v = 0.1 m/s, turn limit 3 rad/s (rho = 0.033 m), k_c = 1, k_theta = 5,
# k_s = 1.25, two repulsive circles, 200 s, inter-robot avoidance on. Kinematic simulator only.
# Field keys and the values of section 6: docs/design/DSCVF.md; the options beyond the paper stay off (defaults).
name: paper_lissajous
description: DSCVF paper Fig. 5 - Lissajous, 4 robots, two obstacles, inter-robot avoidance
path: {type: lissajous, amplitude_m: [0.6, 0.6], frequency: [3, 2], phase_rad: [0, 0], center_m: [1, 1]}
field:
  length_scale_m: 1        # the paper's own units (R2)
  k_c: 1
  k_theta: 5
  k_s: 1.25
  gamma: adaptive
  avoidance: paper
coordination:
  graph: ring              # our choice: the paper does not print the Fig. 5 graph
  # Our choice (the paper does not print the offsets): five evenly spaced slots, four used, w*_i = pi/20 + i 2pi/5.
  # Two virtual points on this figure meet at a self-crossing when their offsets differ by 2pi/3, pi or 4pi/3, so
  # four-way even spacing (pi/2) would make two pairs meet at (1, 1) on every lap; with these offsets every pair
  # stays >= 0.3 m apart under perfect coordination (missions/lissajous.yaml is this mission scaled to UAVs).
  offsets: [0.1570796327, 1.4137166941, 2.6703537556, 3.9269908170]
obstacles:
  # Reading: r = 0.1 and 0.2 are the obstacle radii r_j; the repulsive radius is r_Q = k_s r_j + r_c.
  - {name: fig5_top, center_m: [1, 1.6], radius_m: 0.1}
  - {name: fig5_bottom, center_m: [1, 0.7], radius_m: 0.2}
# Our choice: r_c = 0.02 m; start on the path at w_i(0) = w*_i + pi with the tangent course (as for Fig. 4).
vehicles:
  - {sysid: 1, speed_mps: 0.1, turn_rate_limit_rps: 3.0, safety_radius_m: 0.02, w0: 3.2986722863,
     start: {pos_m: [0.7276057000, 1.1854102000], course_deg: 144.5645}}
  - {sysid: 2, speed_mps: 0.1, turn_rate_limit_rps: 3.0, safety_radius_m: 0.02, w0: 4.5553093477,
     start: {pos_m: [1.5346039100, 1.1854102000], course_deg: -54.3962}}
  - {sysid: 3, speed_mps: 0.1, turn_rate_limit_rps: 3.0, safety_radius_m: 0.02, w0: 5.8119464091,
     start: {pos_m: [0.4073870000, 0.5145898000], course_deg: 68.2375}}
  - {sysid: 4, speed_mps: 0.1, turn_rate_limit_rps: 3.0, safety_radius_m: 0.02, w0: 7.0685834706,
     start: {pos_m: [1.4242640687, 1.6], course_deg: 180}}
control:
  rate_hz: 100             # dt = 10 ms: k_theta dt = 0.05
  settle_time_s: 0
  duration_s: 200
