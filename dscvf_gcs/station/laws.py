"""Pure setpoint laws of the ground station: heading and bank from the field's turn rate, the speed law, dead-reckoning,
the engage gate's geometry and the safety margins. No sockets, no clocks, no state: testable alone (DSCVF.md
sections 2 and 5, R1, R12; the options beyond the paper: docs/design/DSCVF.md section 8)."""
from __future__ import annotations

import math

import numpy as np

from dscvf_gcs.field.heading import wrap_angle as wrap_pi
from dscvf_gcs.field.limit_circles import limit_circle_clearance
from dscvf_gcs.field.physics import G_MPS2, turn_rate_limit_rps
from dscvf_gcs.mission.frame import course_rad_to_heading_deg

BANK_MIN_RATE_HZ = 5.0           # SET_ATTITUDE_TARGET times out after 3 s: stream at >= 5 Hz
HEADING_LOOP_TAU_S = 2.5         # the autopilot's heading loop is ~first order, τ 2-3 s (AUTOPILOT_MAVLINK.md)
GUARD_LAG_S = 0.8                # the tower guard's r_c grows by V_ground,max·this: the roll-in of its full turn
TRACKING_LAG_S = 1.5             # roll-in and link latency: the field sees each safety radius grown by
                                 # V_ground,max·lag (docs/design/decisions/lag-margin.md)
SPEED_RESEND_MPS = 0.1           # airspeed setpoints: re-sent on a change larger than this ...
SPEED_MIN_PERIOD_S = 0.5         # ... at most twice per vehicle second
SPEED_MARGIN_MPS = 0.5           # stay this far inside AIRSPEED_MIN..MAX (docs/design/decisions/speed-law-spacing.md)
SPEED_LEAD_S = 3.0               # the airspeed loop (throttle/TECS) lags by seconds: schedule for the course then
GROUND_SPEED_KP = 2.5            # ground-speed PI on the low-passed measured V_g, on top of the wind triangle:
GROUND_SPEED_KI_PS = 0.5         # gusts change V_g for tens of seconds, which the constant-speed field (section 5)
GROUND_SPEED_FILTER_S = 1.0      # can only absorb with path errors
GROUND_SPEED_INT_MAX_MPS = 4.0
SPACING_TIME_S = 3.0             # the spacing term: Δs metres behind the neighbours flies Δs/SPACING_TIME_S faster,
SPACING_SPEED_MAX_MPS = 5.0      # at most this much (docs/design/decisions/speed-law-spacing.md)
WDOT_GROUND_SPEED_FACTOR = 1.0   # f(w) moves along the path no faster than this times the fastest aircraft's ground
                                 # speed (docs/design/decisions/w-zero-stop.md)
PROGRESS_RATIO_MAX = 1.2         # progress feed-forward: at most this times the ground speed that moves f(w) at the
PROGRESS_COS_MIN = math.cos(math.radians(45.0))   # target speed (docs/design/decisions/speed-progress-feedforward.md)
ENGAGE_LEAD_S = 1.5              # engage gate: the GUIDED transaction and the first setpoint take this long
BANK_CAP_MARGIN_DEG = 4.0        # the course setpoint's bank cap (param3) stays this far inside the roll limit, but
                                 # never below the bank the field's ū needs (autopilot_bank_cap_deg)
JOIN_RAMP_S = 3.0                # a joining aircraft's consensus edges grow to full weight over this
JOIN_COURSE_MAX_DEG = 60.0       # engage gate: taken over only while flying within this of its path's direction


def compass_course_deg(course_rad):
    """θ (CCW from east) → MAVLink course in [0, 360): hdg = (90° − θ) mod 360° (DSCVF.md "Frames")."""
    hdg = np.asarray(course_rad_to_heading_deg(np.asarray(course_rad, dtype=float)), dtype=float)
    return np.where(hdg >= 360.0, 0.0, hdg)   # float mod can round to exactly 360 for tiny negative inputs


def turn_limit_rps(roll_limit_deg, airspeed_mps, wind_speed_mps):
    """ū at V_air + |W| (R1: the ground-speed bound in wind), vectorised."""
    v_ground_max = np.asarray(airspeed_mps, dtype=float) + np.abs(np.asarray(wind_speed_mps, dtype=float))
    return turn_rate_limit_rps(roll_limit_deg, v_ground_max)


def autopilot_bank_cap_deg(roll_limit_deg, airspeed_mps, wind_speed_mps):
    """The bank the autopilot's heading loop may command (GUIDED_CHANGE_HEADING's lateral acceleration g·tan of it):
    BANK_CAP_MARGIN_DEG inside the roll limit - ArduPlane's roll controller flies up to ~5° past its saturated
    nav_roll - but at least the bank that turns the field's ū (R1, at V_air + wind) at V_air: the field never asks
    for more, so the cap only takes away the heading loop's saturation (docs/design/decisions/bank-cap.md)."""
    u_bar = turn_limit_rps(roll_limit_deg, airspeed_mps, wind_speed_mps)
    needed_deg = np.degrees(np.arctan(u_bar * np.asarray(airspeed_mps, dtype=float) / G_MPS2))
    return np.minimum(roll_limit_deg, np.maximum(np.asarray(roll_limit_deg, dtype=float) - BANK_CAP_MARGIN_DEG,
                                                 needed_deg))


def static_safety_radius_m(safety_radius_m, field_radius_m, options):
    """r_c against the towers (RobotStates.static_safety_radius_m): with the tower guard (`guard: towers` or
    `towers+aircraft`) the true r_c, else the lag-margin radius r_c + V_ground,max·TRACKING_LAG_S. The guard's
    barrier closes on a tower's Q no faster than e^(−ū·t), so the lag costs a share of the clearance left, but an
    aircraft riding the barrier at h ≈ 0 loses the roll-in of each full turn: the guard grows each tower by
    v·GUARD_LAG_S itself (FieldOptions.tower_lag_s, separation_options; DSCVF's trigger alone fires with a full turn
    grazing Q: it needs the whole margin; docs/design/decisions/lag-margin.md, guard-hold.md). The discs of other
    aircraft keep the margin: they are not guarded. An aircraft steered blind gets it back as its hypothesis ages
    (step()). The separation guard takes this radius too: its pair margin carries the lag (separation_options)."""
    guarded = options.guard in ("towers", "towers+aircraft")
    return np.asarray(safety_radius_m if guarded else field_radius_m, dtype=float)


def separation_options(options):
    """With the separation guard the station's lag (TRACKING_LAG_S) is in the pair certificate's margin
    m = (v_i + v_j)·(dt + lag), at least (field/separation.py): the lag-margin radius would count it twice. With the
    tower guard each tower grows by v·GUARD_LAG_S, at least (FieldOptions.tower_lag_s)."""
    from dataclasses import replace
    if options.guard in ("aircraft", "towers+aircraft") and options.separation_lag_s < TRACKING_LAG_S:
        options = replace(options, separation_lag_s=TRACKING_LAG_S)
    if options.guard in ("towers", "towers+aircraft") and options.tower_lag_s < GUARD_LAG_S:
        options = replace(options, tower_lag_s=GUARD_LAG_S)
    return options


def engage_clearance_m(pos_m, course_rad, ground_speed_mps, rho_m, center_m, repulsive_m) -> np.ndarray:
    """Engage gate (K aircraft, M towers): the better full turn's clearance to each tower's repulsive disc
    (limit-circle δ±, R4) less ENGAGE_LEAD_S of flight, (K, M); > 0 everywhere: it may be taken over here.
    repulsive_m broadcasts to (K, M)."""
    d_plus, d_minus = limit_circle_clearance(np.asarray(pos_m, dtype=float)[:, None, :],
                                             np.asarray(course_rad, dtype=float)[:, None],
                                             np.asarray(rho_m, dtype=float)[:, None],
                                             np.asarray(center_m, dtype=float)[None], repulsive_m)
    return np.maximum(d_plus, d_minus) - (np.asarray(ground_speed_mps, dtype=float) * ENGAGE_LEAD_S)[:, None]


def course_to_heading_rate_rps(course_rate_rps, ground_speed_mps, airspeed_mps, turn_limit):
    """Heading rate ψ̇ that turns the ground course at χ̇ in wind: χ̇ = ψ̇·V_air·cos(ψ − χ)/V_g ≈ ψ̇·V_air/V_g, so
    ψ̇ = χ̇·V_g/V_air (the crab term cos(ψ − χ) ≥ cos 8° at 3 m/s is left out), clipped to ±ū (R1)."""
    ratio = np.clip(np.asarray(ground_speed_mps, dtype=float) / np.maximum(np.asarray(airspeed_mps, dtype=float), 1.0),
                    0.5, 2.0)
    limit = np.asarray(turn_limit, dtype=float)
    return np.clip(np.asarray(course_rate_rps, dtype=float) * ratio, -limit, limit)


def bank_for_turn_rate_rad(turn_rate_rps, airspeed_mps):
    """Coordinated-turn bank φ = atan(u·V_air/g) (DSCVF.md section 5), MAVLink sign: positive rolls right.

    A positive u turns counter-clockwise (left in ENU), which needs a negative (left) roll."""
    return -np.arctan(np.asarray(turn_rate_rps, dtype=float) * np.asarray(airspeed_mps, dtype=float) / G_MPS2)


def turn_rate_from_roll_rps(roll_rad, airspeed_mps):
    """Course rate of a coordinated turn θ̇ = −g·tan φ / V_air (right bank turns clockwise)."""
    v = np.maximum(np.asarray(airspeed_mps, dtype=float), 1.0)
    return -G_MPS2 * np.tan(np.asarray(roll_rad, dtype=float)) / v


def dead_reckon(pos_m, course_rad, speed_mps, turn_rate_rps, dt_s):
    """Advance (N, 2) positions along arcs of constant speed and turn rate by dt_s (scalar or (N,)).

    Exact arc integration (straight where |u·dt| is tiny). Returns (pos_m, course_rad)."""
    pos = np.asarray(pos_m, dtype=float)
    theta = np.asarray(course_rad, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    u = np.asarray(turn_rate_rps, dtype=float)
    dt = np.broadcast_to(np.asarray(dt_s, dtype=float), theta.shape)
    dtheta = u * dt
    small = np.abs(dtheta) < 1e-6
    safe_u = np.where(small, 1.0, u)
    theta1 = theta + dtheta
    dx = np.where(small, v * dt * np.cos(theta + 0.5 * dtheta), v / safe_u * (np.sin(theta1) - np.sin(theta)))
    dy = np.where(small, v * dt * np.sin(theta + 0.5 * dtheta), -v / safe_u * (np.cos(theta1) - np.cos(theta)))
    return pos + np.stack([dx, dy], axis=-1), theta1


def heading_setpoint_rad(course_rad, turn_rate_cmd_rps, loop_tau_s: float = HEADING_LOOP_TAU_S):
    """Course setpoint that makes a first-order heading loop (θ̇ = (θ_sp − θ)/τ) fly the field's turn rate u:
    θ_sp = θ + τ·u. Sending θ_d itself would make the autopilot's loop the heading law (gain 1/τ, ~0.4 /s),
    which on a 250 m circle settles ~50 m outside the path; with θ + τ·u the law is the field's (section 5) and
    the bank limit still caps |u| (docs/design/decisions/heading-setpoint.md)."""
    return wrap_pi(np.asarray(course_rad, dtype=float) + loop_tau_s * np.asarray(turn_rate_cmd_rps, dtype=float))


def airspeed_for_ground_speed_mps(ground_speed_mps, course_rad, wind_enu_mps):
    """Airspeed that gives the ground speed V_g along course θ in wind W: |V_g·(cos θ, sin θ) − W|.

    DSCVF assumes a constant speed v (section 5); at a constant airspeed the ground speed of an aircraft on a
    closed path swings by ±|W| each lap, which the coordination can only absorb with path deviations."""
    theta = np.asarray(course_rad, dtype=float)
    w = np.asarray(wind_enu_mps, dtype=float)
    air = np.stack([ground_speed_mps * np.cos(theta), ground_speed_mps * np.sin(theta)], axis=-1) - w
    return np.hypot(air[..., 0], air[..., 1])


def ground_speed_band_mps(airspeed_lo_mps, airspeed_hi_mps, wind_enu_mps, course_rad):
    """The ground speeds an aircraft holds on every one of `course_rad` (its path's courses) in wind W with an
    airspeed in [lo, hi]: [max over courses of V_g(lo), min over courses of V_g(hi)], V_g(V_a) = W·t +
    √(V_a² − (W×t)²). Empty (lo > hi) when no one ground speed is flyable on all of them."""
    t = np.stack([np.cos(course_rad), np.sin(course_rad)], axis=-1)
    w = np.asarray(wind_enu_mps, dtype=float)
    along = t @ w
    cross_sq = np.maximum(float(w @ w) - along ** 2, 0.0)
    low = along + np.sqrt(np.maximum(airspeed_lo_mps ** 2 - cross_sq, 0.0))
    high = along + np.sqrt(np.maximum(airspeed_hi_mps ** 2 - cross_sq, 0.0))
    return float(np.max(low)), float(np.min(high))


def planned_ground_speed_mps(planned_mps: float, band_mps: tuple[float, float]) -> float:
    """The ground speed the field and the spacing term centre on: the planned airspeed where the whole path can
    fly it in this wind, else the nearest speed that it can; the middle of the band when no one speed is flyable
    everywhere (the ground speed must then swing each lap, and the spacing with it: decisions/wind-spacing.md)."""
    lo, hi = band_mps
    if lo > hi:
        return 0.5 * (lo + hi)
    return float(np.clip(planned_mps, lo, hi))


def spacing_ground_speed_mps(planned_mps, consensus, degree, metres_per_w):
    """Planned ground speed plus the spacing term: c_i/deg_i is the mean w-lag on the graph edges, in metres
    along the path through |f′(w)|."""
    lag_m = np.asarray(consensus, dtype=float) / np.maximum(degree, 1.0) * metres_per_w
    return np.asarray(planned_mps, dtype=float) + np.clip(lag_m / SPACING_TIME_S, -SPACING_SPEED_MAX_MPS,
                                                          SPACING_SPEED_MAX_MPS)


def wdot_bound(paths, ground_speed_max_mps: float, samples: int = 2000) -> float:
    """The |ẇ| clamp of R11 (FieldOptions.wdot_max, w units per second) from the geometry: f(w) moves at most
    WDOT_GROUND_SPEED_FACTOR·V_ground,max metres a second where the paths are slowest in w (min |f′|). Near the
    field's reversal ‖X_P12‖ → 0 and R11's ẇ = (v/ℓ)·X_P3/‖X_P12‖ grows without bound: a join whose consensus
    term k_c·c_i ≪ −1 sent the others' w back 0.3-0.4 rad in a step and their bank command through ±φ_max every
    step (ArduPlane SITL, docs/design/ARDUPILOT_SITL.md)."""
    slowest_m = min(float(np.min(np.hypot(*path.df(path.sample_w(samples)).T))) for path in paths)
    return WDOT_GROUND_SPEED_FACTOR * float(ground_speed_max_mps) / max(slowest_m, 1e-9)
