# The default demo: four Aerosondes evenly spaced on a 250 m loiter circle with a 40 m no-fly tower standing ON the
# circle, light wind. rho = (22 + 3)^2 / (g tan 40 deg) = 76 m. Records: docs/design/decisions/ (README.md).
name: loiter
description: four Aerosondes, cooperative loiter on a 250 m circle around an on-path tower, light wind
origin: {lat_deg: -35.3632621, lon_deg: 149.1652374, alt_amsl_m: 584}
path: {type: circle, radius_m: 250, center_m: [0, 0], clockwise: true}
field:
  length_scale_m: auto     # l, m, auto | > 0: auto = extent / 5 = 50 m, gains in units of l (length-scale.md)
  # law: paper | feedforward; k_theta (1/s, > 0); k1, k2 (path gains, >= 0). A turn is realised ~0.8 s late: the
  # feed-forward law with a ~1 rad/s crossover, path convergence R / (k1 v) = 5.7 s (mission-gains.md)
  law: feedforward
  k_theta: 1.0
  k1: 2.0
  k2: 2.0
  # trigger: static | relative. relative: other aircraft are judged by their motion over trigger_horizon_turns (turns,
  # (0, 1], default 0.5); one not commanded on the arc of its roll (relative-trigger.md, turning-discs.md)
  trigger: relative
  # gamma: adaptive | adaptive-unlatched | reachable | a level >= 0 (normalised). reachable: a lone tower episode is
  # flown on the circle its trigger certified, as a floor (gamma-reachable.md)
  gamma: reachable
  # w_episode: paper | abreast. abreast: w follows the aircraft's progress while it avoids (w-episode-abreast.md)
  w_episode: abreast
  # guard: off | towers | aircraft | towers+aircraft. towers: no turn gives up the last full turn clear of the towers
  # in reach, and the towers are judged at the true r_c (tower-guard.md, lag-margin.md); aircraft: each pair of
  # commanded aircraft keeps a limit-circle certificate on the outside of the circle (separation-guard.md)
  guard: towers+aircraft
coordination: {graph: ring, offsets: even}
obstacles:
  # On the circle at 45 deg (between the first two starts): f(pi/4) = (176.78, 176.78).
  - {name: tower, center_m: [176.78, 176.78], radius_m: 40}
# Starts on the circle at w = w*_i (0, pi/2, pi, 3pi/2) with the clockwise tangent course (course_deg: CCW from east);
# the tower is 2 x 250 m x sin 22.5 deg = 191 m = 2.5 rho from the nearest start (aircraft 1 meets it first).
vehicles:
  - {sysid: 1, type: aerosonde, start: {pos_m: [0, 250], course_deg: 0}}
  - {sysid: 2, type: aerosonde, start: {pos_m: [250, 0], course_deg: -90}}
  - {sysid: 3, type: aerosonde, start: {pos_m: [0, -250], course_deg: 180}}
  - {sysid: 4, type: aerosonde, start: {pos_m: [-250, 0], course_deg: 90}}
# control.command: heading (course setpoints theta + tau u) | bank (heading-setpoint.md)
control: {rate_hz: 10, command: heading, altitude_m: 100, settle_time_s: 60, duration_s: 300}
wind: {speed_mps: 3, from_deg: 270, turbulence: light}
