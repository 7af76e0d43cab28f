# The paper's Fig. 4 scenario (DSCVF.md section 6): four unicycle robots on the circle f(w) = (5 sin w, 5 cos w)
# (clockwise), ring graph, one obstacle, v = 1 m/s and turn limits 1, 2, 3, 4 rad/s. Kinematic simulator only.
# Panels (b), (c) of Fig. 4 are the same scenario with field.gamma set to 1 or 2.
# Field keys and the values of section 6: docs/design/DSCVF.md; the options beyond the paper stay off (defaults).
name: paper_circle
description: DSCVF paper Fig. 4 - circle, 4 robots, one obstacle (adaptive gamma)
path: {type: circle, radius_m: 5, center_m: [0, 0], clockwise: true}
field:
  length_scale_m: 1        # the paper's own units (R2)
  k1: 1
  k2: 1
  k_c: 10
  k_r: 1
  k_s: 1
  k_theta: 100
  gamma: adaptive
  bump: constant
  bump_a: 0.1
  bump_b: 0.9
coordination:
  graph: ring
  offsets: [0.5, 1.0, 1.5, 2.0]    # w*_i = 0.5 i, i = 1..4
obstacles:
  # Repulsive boundary (x - 5)^2 + y^2 - 1 = 0, i.e. r_Q = 1. With k_s = 1 and the robots' r_c = 0.01,
  # r_Q = k_s r + r_c = 1 exactly when radius_m = 1 - r_c = 0.99.
  - {name: fig4_obstacle, center_m: [5, 0], radius_m: 0.99}
# Our choice (not given by the paper): start on the path at w_i(0) = w*_i + pi with the tangent course:
# pos = (5 sin w0, 5 cos w0), course_deg = -w0 (CCW from east).
vehicles:
  - {sysid: 1, speed_mps: 1.0, turn_rate_limit_rps: 1.0, safety_radius_m: 0.01, w0: 3.6415926536,
     start: {pos_m: [-2.3971276930, -4.3879128095], course_deg: 151.3521102435}}
  - {sysid: 2, speed_mps: 1.0, turn_rate_limit_rps: 2.0, safety_radius_m: 0.01, w0: 4.1415926536,
     start: {pos_m: [-4.2073549240, -2.7015115293], course_deg: 122.7042204869}}
  - {sysid: 3, speed_mps: 1.0, turn_rate_limit_rps: 3.0, safety_radius_m: 0.01, w0: 4.6415926536,
     start: {pos_m: [-4.9874749330, -0.3536860083], course_deg: 94.0563307304}}
  - {sysid: 4, speed_mps: 1.0, turn_rate_limit_rps: 4.0, safety_radius_m: 0.01, w0: 5.1415926536,
     start: {pos_m: [-4.5464871341, 2.0807341827], course_deg: 65.4084409738}}
control:
  rate_hz: 500             # dt = 2 ms: k_theta dt = 0.2 (DSCVF.md section 6)
  settle_time_s: 0
  duration_s: 100
