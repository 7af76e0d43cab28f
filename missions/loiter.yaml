# The default demo: four Aerosondes share a 250 m loiter circle, evenly spaced, with a 40 m no-fly tower standing
# ON the circle; light wind. rho = (22 + 3)^2 / (g tan 40 deg) = 76 m for the profile's cruise and roll limit.
name: loiter
description: four Aerosondes, cooperative loiter on a 250 m circle around an on-path tower, light wind
origin: {lat_deg: -35.3632621, lon_deg: 149.1652374, alt_amsl_m: 584}
path: {type: circle, radius_m: 250, center_m: [0, 0], clockwise: true}
field:
  length_scale_m: auto     # extent / 5 = 50 m: the circle is 5 normalised units, as in the paper's Fig. 4
  # Gains for an aircraft, not the paper's unicycle (measured in the SITL, issue 4): the autopilot realises a turn
  # rate ~0.8 s late (roll-in), so the heading law's crossover must stay near 1 rad/s (phase margin ~45 deg):
  # k_theta = 1 with the feed-forward law (section 5), which supplies the path's own turn rate. The path gains set
  # the convergence time R / (k1 v) = 250 m / (2 x 22 m/s) = 5.7 s, ~3x the heading loop's, fast enough that light
  # turbulence (MIL-F-8785C at 100 m: gusts of ~1 m/s over ~12 s) moves the aircraft by much less than 10 m.
  law: feedforward
  k_theta: 1.0
  k1: 2.0
  k2: 2.0
  # Other aircraft are judged by their motion (beyond DSCVF.md; docs/RESULTS.md, "Passing an aircraft that does not
  # avoid"): one the GCS does not command (still waiting in LOITER, taken over, in RTL) moves, while the paper's
  # trigger sees a static disc. The GCS gives it its velocity and the turn of its roll, so a loiterer is predicted on
  # its arc. `python -m sim.bench_loiterers`, the rig's loiter tracks replayed against one commanded aircraft, 140
  # encounters: 9 closer than 2 r_c = 20 m with the paper's trigger (down to 0.1 m), none with this one (49.3 m).
  # It does not change how towers are judged; on S0-S7 it was never worse.
  trigger: relative
  # The tower stands on the path (beyond DSCVF.md too; docs/RESULTS.md, "A tower on the path"). With the paper's
  # latched level (the one through the aircraft at the trigger, ~125 m from the tower's centre, which it cannot
  # hold: closest approach sqrt(d^2 + rho^2) - rho = 70 m) every aircraft dived into Q, was thrown out past the level
  # and came back 190-210 m off its circle, its w stalled (R10) and its neighbours held back by the consensus.
  # gamma: reachable flies a lone tower episode on Q itself, as a floor whose push is sized to the turn radius
  # (without the guard, the GCS's lag margin inside r_c covers the dive below it); w_episode: abreast keeps f(w)
  # beside the aircraft.
  # Without the guard below, SITL acceptance, 300 s: path-error p95 111-113 m (198-212 m with the paper's field),
  # free p95 19.3-20.1 m (28.9-31.0 m), coordination max 0.37-0.38 rad (0.48-0.55 rad).
  gamma: reachable
  w_episode: abreast
  # With a second disc at once (an aircraft loitering just before the tower) the fields add up (R10) and the other
  # one's can turn the aircraft into the tower (13 m inside its safety radius, kinematic replay). guard: towers lets
  # no turn command give up the last full turn that clears every tower in reach (a control-barrier filter on the
  # turn rate; docs/RESULTS.md, "Two discs at once: the tower guard"). It turns a lone aircraft away before the
  # tower's trigger fires. With it the GCS judges the tower against the true r_c, without its lag margin (the
  # barrier closes on the disc no faster than e^(-u t): service.static_safety_radius_m; docs/RESULTS.md, "The lag
  # margin and the tower guard"). SITL acceptance, 300 s, 6 runs: path-error p95 60-61 m (90 m with the margin,
  # 111-113 m without the guard), free p95 7.7-8.6 m (11.0-11.8 m), coordination max 0.22-0.30 rad (0.34 rad),
  # tower clearance 9.4-9.9 m (39 m), 0 violations. Those runs had JSBSim's turbulence, ~twice the standard's light;
  # with the standard's (sim/wind.py), 3 runs: p95 59-61 m, free p95 5.6-6.0 m, coordination max 0.10-0.11 rad,
  # tower clearance 8.3 m, 0 violations (docs/RESULTS.md, "The rig's turbulence"). With the ninth session's spacing
  # law and the control loop on time (5x, or 10x on a quiet machine): p95 61 m (no controller can fly below 34.6 m
  # past this tower: `dscvf-gcs validate`), free p95 4.0-4.2 m, coordination max 0.073-0.079 rad (docs/RESULTS.md,
  # "What a tower pass costs"); with the speed law's progress feed-forward (eleventh session) at 10x, 9 runs:
  # coordination max 0.050-0.061 rad, free p95 4.1-4.5 m, p95 66-68 m ("The passer wins the spacing back").
  guard: towers
coordination: {graph: ring, offsets: even}
obstacles:
  # On the circle at 45 deg (between the first two starts): f(pi/4) = (176.78, 176.78).
  - {name: tower, center_m: [176.78, 176.78], radius_m: 40}
# Starts on the circle at w = w*_i (0, pi/2, pi, 3pi/2) with the clockwise tangent course (course_deg is CCW from
# east); w0 defaults to the nearest path point. With four evenly spaced starts the tower in the middle of a gap is
# as far from every start as it can be: 2 x 250 m x sin 22.5 deg = 191 m = 2.5 rho (aircraft 1 meets it first).
vehicles:
  - {sysid: 1, type: aerosonde, start: {pos_m: [0, 250], course_deg: 0}}
  - {sysid: 2, type: aerosonde, start: {pos_m: [250, 0], course_deg: -90}}
  - {sysid: 3, type: aerosonde, start: {pos_m: [0, -250], course_deg: 180}}
  - {sysid: 4, type: aerosonde, start: {pos_m: [-250, 0], course_deg: 90}}
control: {rate_hz: 10, command: heading, altitude_m: 100, settle_time_s: 60, duration_s: 300}
wind: {speed_mps: 3, from_deg: 270, turbulence: light}
