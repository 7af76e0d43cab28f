"""The ground-station control loop (issue 4 item 2): telemetry → DSCVF → setpoints, in vehicle time.

Each iteration, at the mission's control rate in VEHICLE time (time_boot_ms):
1. snapshot every mission aircraft from the link; estimate each vehicle clock's rate against the wall clock;
2. compensate telemetry latency by dead-reckoning along the measured course and turn rate to the vehicle's "now";
3. supervise (engage / take-over / stale, supervisor.py);
4. evaluate `dscvf_step` once for the whole fleet, w integrated with the measured vehicle dt (R11); aircraft not
   commanded keep their w frozen and leave the coordination graph; they are sensed as non-cooperative discs
   (stale ones with radius r_c + v_max·age);
5. send setpoints: heading (compass course θ + τ·ψ̇; the commander re-sends it on a change > 1° at most 5 Hz and
   at least 1 Hz, on the vehicle's clock) or bank (φ = atan(ψ̇·V_air/g) every step, ≥ 5 Hz), where ψ̇ = u·V_g/V_air
   is the heading rate that turns the ground course at the field's u in wind (R1);
6. hold the ground speed the field assumes constant (section 5): airspeed from the wind triangle plus a PI on the
   measured ground speed (gusts), plus a bounded spacing term from the consensus c_i (the aircraft's own lag),
   scaled outside episodes by the ground flown per metre of progress along the path (off it or at an angle);
7. feed metrics, history and the live status; keep the link's GCS heartbeat at 2 per vehicle second.
"""
from __future__ import annotations

import logging
import math
import statistics
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from dscvf_gcs.metrics import FleetMetrics, StepSample
from dscvf_gcs.link.frame import geodetic_to_enu_m
from dscvf_gcs.mission.frame import course_rad_to_heading_deg, heading_deg_to_course_rad, wind_velocity_mps
from dscvf_gcs.field.limit_circles import limit_circle_clearance
from dscvf_gcs.silent import Failsafe, SilentTrack
from dscvf_gcs.supervisor import (GUIDED, State, SupervisionLimits, Supervisor, Watchdog, is_stale,
                                  telemetry_age_s)

log = logging.getLogger("dscvf_gcs.service")

G_MPS2 = 9.80665
BANK_MIN_RATE_HZ = 5.0            # SET_ATTITUDE_TARGET times out after 3 s: stream at >= 5 Hz
GCS_HEARTBEAT_VEHICLE_S = 0.5    # GCS heartbeat period in VEHICLE seconds on a sped-up clock (the GCS failsafe
                                 # counts FS_LONG_TIMEOUT in vehicle seconds); never slower than 1 Hz wall
HEADING_LOOP_TAU_S = 2.5         # the autopilot's heading loop is ~first order, τ 2-3 s (AUTOPILOT_MAVLINK.md)
TRACKING_LAG_S = 1.5             # the aircraft realises u with roll dynamics and link latency (~0.5-1 s): the
                                 # field sees each safety radius grown by V_ground,max·lag (metrics use true r_c;
                                 # towers with `guard: towers` the true r_c too: static_safety_radius_m)
SPEED_RESEND_MPS = 0.1           # ground-speed scheduling: re-send the airspeed on a change larger than this ...
SPEED_MIN_PERIOD_S = 0.5         # ... at most twice per vehicle second
SPEED_MARGIN_MPS = 0.5           # stay this far inside AIRSPEED_MIN..MAX. Slower than AIRSPEED_MIN's own margin over
                                 # the stall is the autopilot's (ArduPlane's TECS with STALL_PREVENTION and the rig's
                                 # raise the floor by the load factor in turns); each m/s off it is authority to slow
                                 # downwind (docs/RESULTS.md, "What a tower pass costs": with 1.0, 0.102-0.104 rad)
SPEED_LEAD_S = 3.0               # the airspeed loop (throttle/TECS) lags by seconds: schedule for the course then
GROUND_SPEED_KP = 2.5            # ground-speed hold on top of the wind-triangle schedule: gusts (turbulence, an
GROUND_SPEED_KI_PS = 0.5         # imperfect wind estimate, EAS vs TAS) change V_g for tens of seconds, which the
GROUND_SPEED_FILTER_S = 1.0      # constant-speed field (section 5) can only absorb with path errors; PI on the
GROUND_SPEED_INT_MAX_MPS = 4.0   # low-passed measured V_g. Measured (no tower, light turbulence): path-error p95
                                 # 28-49 m with the triangle alone, 5-15 m with Kp 2.5 / Ki 0.5 (9-19 m: 0.8 / 0.15)
SPACING_TIME_S = 3.0             # speed coordination: an aircraft Δs metres behind its neighbours (c_i/deg_i·|f'|)
SPACING_SPEED_MAX_MPS = 5.0      # flies Δs/SPACING_TIME_S faster, at most this much: V_g stays near the design
                                 # V_air + |W| of R1. Measured on the loiter mission with `guard: towers` and the
                                 # towers' lag margin (SITL, 300 s): coordination max 0.38 rad with ±3 m/s, 0.34
                                 # with ±5, 0.32 with ±7, tower clearance 39 m in all (without the guard, ±5 had cut
                                 # it from 14 m to 8 m); without the margin (static_safety_radius_m), ±5: 0.22-0.30.
                                 # SITL, loiter mission without the tower, 300 s: 10 s gave path-error p95 9.4 m and
                                 # coordination max 0.14 rad; 5 s 7.4-7.6 m and 0.118 rad; 3 s 8.3 m and 0.138 rad
                                 # (those with JSBSim's turbulence and a loaded loop). With the standard's light
                                 # turbulence and a loop on time (5x), the tower on the circle, SPEED_MARGIN_MPS 0.5:
                                 # 3 s 0.073-0.074 rad and free p95 4.0-4.2 m (3 runs), 5 s 0.088-0.090 and 4.7-4.8
PROGRESS_RATIO_MAX = 1.2         # progress feed-forward (_ground_per_progress): off its path, outside the curve or
PROGRESS_COS_MIN = math.cos(math.radians(45.0))   # at an angle, f(w) advances slower than V_g; fly the ratio
                                 # faster, at most 1.2x (a 50 m offset outside a 250 m circle), never in an episode
                                 # nor before the aircraft first joined its path. The aircraft behind a tower pass
                                 # sits on its airspeed floor, so only the passer can win the spacing back: loiter
                                 # mission, SITL at 10x, 300 s: coordination max 0.073-0.081 rad without it (10
                                 # runs), 0.051-0.068 with it (5); in the episode too (1.4x) 0.045-0.052 but the
                                 # passes grew from ~70 m to ~90 m off (a faster turn is a wider one) and the free
                                 # p95 from 4 m to 7-8 m (docs/RESULTS.md, "The passer wins the spacing back")
FAILSAFE_PARAMS = ["FS_GCS_ENABL", "FS_LONG_TIMEOUT", "FS_LONG_ACTN", "RTL_RADIUS", "WP_LOITER_RAD"]
ENGAGE_LEAD_S = 1.5              # engage gate: the GUIDED transaction and the first setpoint (_engage_holds; the
                                 # roll reversal is in TRACKING_LAG_S, inside r_c)
JOIN_COURSE_MAX_DEG = 60.0       # engage gate: taken over only while flying within this of its path's direction
MAX_DT_PERIODS = 5.0              # a longer gap is integrated as this many control periods (R11: hold w on gaps)
W_SUBSTEP_PERIODS = 2.0           # ... and a step longer than this in sub-steps: explicit w overshoots beyond ~4.5
                                  # periods at the loiter mission's gains (dscvf.py _integrate_w)
LATE_STEP_PERIODS = 3.0           # summary.json counts the steps that came this many periods after the last one:
                                  # a late loop flies worse (loiter mission, SITL at 10x on 2 cores, 300 s: 22-41 such
                                  # steps of ~2900 gave coordination max 0.10-0.17 rad, 59-119 gave 0.13-0.55 rad and
                                  # two runs 6.5 m inside the tower's r_c - then mostly late positions, stamped when
                                  # the receiver got to them; since arrival stamps, 0-1: docs/RESULTS.md)
LATE_STEPS_WARN_FRACTION = 0.02   # the CLI warns above this fraction of the steps
RESUME_WINDOW_M = 150.0          # on resume after blind steering, w is looked for this far along the path either
                                 # side of the w it was steered on (a crossing path's other branch is not it)
TICK_WINDOW_PERIODS = 0.5        # a step may move this many periods toward fresh telemetry (run(), _tick_due)
RELEASE_WAIT_WALL_S = 20.0       # the hand-back waits at most this long (2 LOITER attempts + a DO_REPOSITION)
EVENT_REPEAT_WALL_S = 5.0        # a repeated per-aircraft problem (bad telemetry, a failed setpoint) is recorded
                                 # at most this often


# ------------------------------------------------------------------------------------------------ pure helpers
def wrap_pi(angle_rad):
    """Wrap to (−π, π] (R12)."""
    a = np.mod(np.asarray(angle_rad, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(a <= -np.pi, a + 2.0 * np.pi, a)


def compass_course_deg(course_rad):
    """θ (CCW from east) → MAVLink course in [0, 360): hdg = (90° − θ) mod 360° (DSCVF.md "Frames")."""
    hdg = np.asarray(course_rad_to_heading_deg(np.asarray(course_rad, dtype=float)), dtype=float)
    return np.where(hdg >= 360.0, 0.0, hdg)   # float mod can round to exactly 360 for tiny negative inputs


def turn_limit_rps(roll_limit_deg, airspeed_mps, wind_speed_mps):
    """ū = g·tan φ_max / (V_air + |W|) (R1: the ground-speed bound in wind), vectorised."""
    v_ground_max = np.asarray(airspeed_mps, dtype=float) + np.abs(np.asarray(wind_speed_mps, dtype=float))
    return G_MPS2 * np.tan(np.radians(roll_limit_deg)) / np.maximum(v_ground_max, 1e-3)


def heartbeat_period_s(clock_rate: float) -> float:
    """Wall period of the GCS heartbeat for a vehicle clock running clock_rate times the wall clock: 1 s at real
    time; GCS_HEARTBEAT_VEHICLE_S vehicle seconds (2 per vehicle second) on a sped-up SITL."""
    rate = max(float(clock_rate), 1e-3)
    return 1.0 if rate <= 1.2 else min(1.0, GCS_HEARTBEAT_VEHICLE_S / rate)


def recover_time_s(setup) -> np.ndarray:
    """T_recover of the free metrics (metrics.py): one full turn at the turn limit, 2π/ū = 2π·ρ/V_ground,max
    (R1, at the planned airspeed and the mission wind): after a detour the aircraft needs up to a reversal and
    a turn back onto the path before its tracking is judged again (19 s for the Aerosonde in 3 m/s wind)."""
    u_bar = turn_limit_rps([a.roll_limit_deg for a in setup.aircraft], [a.airspeed_mps for a in setup.aircraft],
                           setup.wind_speed_mps)
    return 2.0 * np.pi / u_bar


def static_safety_radius_m(safety_radius_m, field_radius_m, options):
    """r_c against the towers (RobotStates.static_safety_radius_m): with `guard: towers` the true r_c, else the
    lag-margin radius r_c + V_ground,max·TRACKING_LAG_S. The guard's barrier closes on a tower's Q no faster than
    e^(−ū·t), so the roll-in lag costs a share of the clearance left, not a fixed V·lag (DSCVF's trigger alone fires
    with a full turn grazing Q: it needs the margin). SITL, loiter mission: the detour 60 m off the circle instead of
    90 m, clearance 9-10 m beyond r_c (docs/RESULTS.md, "The lag margin and the tower guard"). The discs of other
    aircraft keep the margin: they are not guarded. An aircraft steered blind gets it back as its hypothesis ages
    (step())."""
    return np.asarray(safety_radius_m if options.guard == "towers" else field_radius_m, dtype=float)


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
    the bank limit still caps |u| (measured in the SITL, no wind: path-error p95 2.7 m against 50 m)."""
    return wrap_pi(np.asarray(course_rad, dtype=float) + loop_tau_s * np.asarray(turn_rate_cmd_rps, dtype=float))


def airspeed_for_ground_speed_mps(ground_speed_mps, course_rad, wind_enu_mps):
    """Airspeed that gives the ground speed V_g along course θ in wind W: |V_g·(cos θ, sin θ) − W|.

    DSCVF assumes a constant speed v (section 5); at a constant airspeed the ground speed of an aircraft on a
    closed path swings by ±|W| each lap, which the coordination can only absorb with path deviations."""
    theta = np.asarray(course_rad, dtype=float)
    w = np.asarray(wind_enu_mps, dtype=float)
    air = np.stack([ground_speed_mps * np.cos(theta), ground_speed_mps * np.sin(theta)], axis=-1) - w
    return np.hypot(air[..., 0], air[..., 1])


def nearest_w(path, pos_m, count: int = 3600, w_range: tuple[float, float] | None = None) -> float:
    """Parameter of the path point nearest to pos_m (sampled, then refined once locally)."""
    ws = path.sample_w(count, w_range)
    pts = path.f(ws)
    k = int(np.argmin(np.sum((pts - np.asarray(pos_m)) ** 2, axis=1)))
    step = (ws[1] - ws[0]) if len(ws) > 1 else 1.0
    fine = np.linspace(ws[k] - step, ws[k] + step, 201)
    if path.period_w is None:
        fine = np.clip(fine, ws[0], ws[-1])
    pts = path.f(fine)
    return float(fine[int(np.argmin(np.sum((pts - np.asarray(pos_m)) ** 2, axis=1)))])


def lap_aligned(w_near: float, target_w: float, period_w: float | None) -> float:
    """w_near shifted by whole periods to lie closest to target_w (w is never wrapped: pick the lap, section 1)."""
    if period_w is None:
        return w_near
    return w_near + period_w * round((target_w - w_near) / period_w)


def sub_laplacian(laplacian, keep: np.ndarray):
    """Laplacian of the graph restricted to the `keep` nodes (others isolated: a removed aircraft neither pulls
    nor is pulled, section 1)."""
    lap = sp.csr_matrix(laplacian, dtype=float)
    adj = sp.diags(lap.diagonal()) - lap
    mask = sp.diags(np.asarray(keep, dtype=float))
    adj = mask @ adj @ mask
    adj.eliminate_zeros()
    degree = np.asarray(adj.sum(axis=1)).ravel()
    return (sp.diags(degree) - adj).tocsr()


def laplacian_edges(laplacian) -> np.ndarray:
    """(E, 2) node pairs i < j of the graph."""
    coo = sp.coo_matrix(laplacian)
    sel = (coo.row < coo.col) & (coo.data != 0)
    return np.stack([coo.row[sel], coo.col[sel]], axis=1)


class ClockRate:
    """Rate of a vehicle clock against the wall clock (≈ the SITL speed-up), from recent position samples."""

    def __init__(self, initial: float = 1.0, window_wall_s: float = 3.0):
        self.rate = float(initial)
        self._samples: deque = deque()
        self._window = window_wall_s

    def add(self, wall_s: float, time_boot_ms: int | None) -> float:
        if time_boot_ms is None:
            return self.rate
        if self._samples and (self._samples[-1][1] == time_boot_ms or time_boot_ms < self._samples[-1][1]):
            if time_boot_ms < self._samples[-1][1]:
                self._samples.clear()     # reboot
            else:
                return self.rate
        self._samples.append((wall_s, time_boot_ms))
        while len(self._samples) > 2 and wall_s - self._samples[0][0] > self._window:
            self._samples.popleft()
        w0, t0 = self._samples[0]
        if wall_s - w0 > 0.5:
            self.rate = max(1e-3, (time_boot_ms - t0) * 1e-3 / (wall_s - w0))
        return self.rate


# ------------------------------------------------------------------------------------------------ the setup
@dataclass
class AircraftSetup:
    """What the loop needs of one aircraft (from the resolved plan)."""
    sysid: int
    type: str
    path_index: int
    safety_radius_m: float
    roll_limit_deg: float            # the profile's / mission's; the autopilot's ROLL_LIMIT_DEG may be stricter
    airspeed_mps: float              # flown (commanded) airspeed
    min_airspeed_mps: float
    max_airspeed_mps: float
    altitude_m: float                # above the origin
    w_star: float


@dataclass
class ControlSetup:
    name: str
    origin: tuple[float, float, float]            # lat_deg, lon_deg, alt_amsl_m
    paths: list                                   # dscvf_gcs.field.paths.Path
    aircraft: list[AircraftSetup]
    obstacle_center_m: np.ndarray                 # (M, 2)
    obstacle_radius_m: np.ndarray                 # (M,)
    obstacle_names: list[str]
    laplacian: object                             # scipy sparse (N, N)
    options: object                               # dscvf_gcs.field.FieldOptions
    rate_hz: float = 10.0
    command: str = "heading"                      # heading | bank
    settle_time_s: float = 60.0
    duration_s: float = 300.0
    wind_speed_mps: float = 0.0
    wind_from_deg: float = 0.0
    resolved: dict = field(default_factory=dict)  # written to mission.resolved.yaml

    @property
    def sysids(self) -> list[int]:
        return [a.sysid for a in self.aircraft]


def setup_from_plan(plan) -> ControlSetup:
    """The loop's view of a resolved mission (dscvf_gcs.mission.resolve_mission's Plan)."""
    mission = plan.mission
    robots = [plan.labels[i] for i, t in enumerate(plan.vehicle_types) if t == "robot"]
    if robots:
        raise ValueError(f"{robots[0]}: the ground station flies aircraft only. Fix: give it type: <profile> "
                         "(e.g. aerosonde) instead of speed_mps / turn_rate_limit_rps")
    if plan.frame is None:
        raise ValueError("origin: the ground station needs the mission origin. Fix: add origin: {lat_deg, lon_deg, "
                         "alt_amsl_m}")
    aircraft = []
    for i, sysid in enumerate(plan.sysids):
        prof = plan.profiles[plan.vehicle_types[i]]
        aircraft.append(AircraftSetup(
            sysid=int(sysid), type=plan.vehicle_types[i], path_index=int(plan.path_index[i]),
            safety_radius_m=float(plan.safety_radius_m[i]), roll_limit_deg=float(plan.roll_limit_deg[i]),
            airspeed_mps=float(plan.speed_mps[i]), min_airspeed_mps=float(prof.min_airspeed_mps),
            max_airspeed_mps=float(prof.max_airspeed_mps), altitude_m=float(plan.altitude_m[i]),
            w_star=float(plan.w_star[i])))
    frame = plan.frame
    control = mission.control
    resolved = {
        "mission": mission.model_dump(mode="json"),
        "resolved": {
            "length_scale_m": float(plan.options.length_scale_m),
            "field_options": {k: (v if not isinstance(v, float) or math.isfinite(v) else str(v))
                              for k, v in plan.options.__dict__.items()},
            "edges_sysids": [[int(plan.sysids[a]), int(plan.sysids[b])] for a, b in plan.edges],
            "vehicles": [{"sysid": int(plan.sysids[i]), "type": plan.vehicle_types[i],
                          "airspeed_mps": float(plan.speed_mps[i]),
                          "ground_speed_max_mps": float(plan.ground_speed_max_mps[i]),
                          "turn_limit_rps": float(plan.turn_limit_rps[i]),
                          "turn_radius_m": float(plan.turn_radius_m[i]),
                          "roll_limit_deg": float(plan.roll_limit_deg[i]),
                          "safety_radius_m": float(plan.safety_radius_m[i]),
                          "w_star": float(plan.w_star[i]), "path_index": int(plan.path_index[i])}
                         for i in range(plan.n)],
        },
    }
    return ControlSetup(
        name=mission.name, origin=(frame.lat_deg, frame.lon_deg, frame.alt_amsl_m), paths=list(plan.paths),
        aircraft=aircraft, obstacle_center_m=np.asarray(plan.obstacle_center_m, dtype=float).reshape(-1, 2),
        obstacle_radius_m=np.asarray(plan.obstacle_radius_m, dtype=float), obstacle_names=list(plan.obstacle_names),
        laplacian=plan.laplacian, options=plan.options, rate_hz=float(control.rate_hz), command=control.command,
        settle_time_s=float(control.settle_time_s), duration_s=float(control.duration_s),
        wind_speed_mps=float(mission.wind.speed_mps), wind_from_deg=float(mission.wind.from_deg), resolved=resolved)


# ------------------------------------------------------------------------------------------------ the loop
@dataclass
class AircraftLive:
    """Mutable per-aircraft bookkeeping of the loop (not shared with other threads except via the status copy)."""
    roll_limit_deg: float
    lateral_accel_mps2: float
    clock: ClockRate
    t_now_s: float | None = None           # vehicle time of the last step
    w_ready: bool = False
    joined: bool = False                   # has been within r_c of f(w): the progress feed-forward's gate
    last_bank_t_s: float = -math.inf
    last_speed_mps: float | None = None
    last_speed_t_s: float = -math.inf
    speed_in_flight: bool = False
    ground_speed_filt_mps: float | None = None   # low-passed measured ground speed
    ground_speed_int_mps: float = 0.0            # integral of the ground-speed error (anti-windup clamped)
    ground_speed_t_s: float | None = None
    failsafe_params: dict = field(default_factory=dict)   # FS_* / RTL_RADIUS read at start (silent.py)
    silent: object | None = None                 # silent.SilentTrack while its telemetry is lost
    silent_sample: int | None = None             # the time_boot_ms it was built from
    silent_checked: bool = False                 # its first fresh position after the loss was checked
    w_blind: float | None = None                 # w it is steered blind on while silent (its w itself is frozen)


class GroundStation:
    """Runs the control loop until stopped (Ctrl-C, --duration, fatal error, watchdog), then releases."""

    def __init__(self, setup: ControlSetup, link, on_event, duration_s: float | None, clock_rate_hint: float = 1.0,
                 limits: SupervisionLimits | None = None, watchdog_wall_s: float = 3.0,
                 engage_timeout_wall_s: float = 60.0, history=None, status=None):
        from dscvf_gcs import field as fld

        self.fld = fld
        self.setup = setup
        self.link = link
        self._on_event = on_event
        self._event_last_wall_s: dict[tuple, float] = {}
        self.duration_s = duration_s
        self.history = history
        self.status = status
        self.engage_timeout_wall_s = engage_timeout_wall_s
        n = len(setup.aircraft)
        self.n = n
        self.sysids = setup.sysids
        self.supervisor = Supervisor({a.sysid: a.min_airspeed_mps for a in setup.aircraft},
                                     limits or SupervisionLimits(), self._supervisor_event)
        self.live = [AircraftLive(roll_limit_deg=a.roll_limit_deg,
                                  lateral_accel_mps2=G_MPS2 * math.tan(math.radians(a.roll_limit_deg)),
                                  clock=ClockRate(clock_rate_hint)) for a in setup.aircraft]
        self.clock_rate_hint = clock_rate_hint
        self.w_star = np.array([a.w_star for a in setup.aircraft], dtype=float)
        self.memory = fld.FieldMemory.initial(self.w_star.copy())
        self.metrics = FleetMetrics(
            safety_radius_m=np.array([a.safety_radius_m for a in setup.aircraft]),
            obstacle_center_m=setup.obstacle_center_m, obstacle_radius_m=setup.obstacle_radius_m,
            edges=laplacian_edges(setup.laplacian), w_star=self.w_star, settle_time_s=setup.settle_time_s,
            recover_time_s=recover_time_s(setup))
        self.obstacles = fld.Obstacles(center_m=np.asarray(setup.obstacle_center_m, dtype=float).reshape(-1, 2),
                                       radius_m=np.asarray(setup.obstacle_radius_m, dtype=float))
        self._lap_keep: np.ndarray | None = None
        self._lap_sub = None
        self.t_ctrl_s = 0.0                     # vehicle time under control
        self.late_steps = 0                     # steps more than LATE_STEP_PERIODS after the previous one
        self.longest_step_s = 0.0               # the longest measured step (vehicle s, before MAX_DT_PERIODS)
        self.iterations = 0
        self._used_position_wall_s: dict[int, float] = {}   # arrival stamps of the samples the last step commanded
        self.stop_reason: str | None = None
        self.fatal: str | None = None
        self.stop_event = threading.Event()
        self._released = threading.Event()
        self._release_lock = threading.Lock()
        self._workers = ThreadPoolExecutor(max_workers=max(2, min(8, n)), thread_name_prefix="gcs-txn")
        self.watchdog = Watchdog(watchdog_wall_s, self._on_stall)
        self.step_failure_wall_s = float(watchdog_wall_s)   # a control step failing this long is fatal
        self._step_failing_since: float | None = None
        self._release_threads: list[threading.Thread] = []
        self.wall_start_s = time.monotonic()
        self.wall_first_engage_s: float | None = None
        self.rows: list[dict] = []              # live status rows (read by the status display)
        self.last_commands = None
        self.field_radius_m = np.array([a.safety_radius_m + (a.airspeed_mps + setup.wind_speed_mps) * TRACKING_LAG_S
                                        for a in setup.aircraft], dtype=float)
        self.safety_radius_m = np.array([a.safety_radius_m for a in setup.aircraft], dtype=float)   # r_c
        self.path_index = np.array([a.path_index for a in setup.aircraft], dtype=int)
        self.static_radius_m = static_safety_radius_m(self.safety_radius_m, self.field_radius_m, setup.options)
        self.static_radius_step_m = self.static_radius_m.copy()     # as given to the field at the last step
        # a step longer than W_SUBSTEP_PERIODS integrates w in sub-steps of that (dscvf.py step 10)
        self.field_options = replace(setup.options, w_substep_s=min(setup.options.w_substep_s,
                                                                    W_SUBSTEP_PERIODS / setup.rate_hz))

    # -- events --------------------------------------------------------------------------------------------------
    def event(self, kind: str, **fields) -> None:
        """Record an event; a failing sink (disk full, a closed file) is logged, never raised: recording must not
        stop the control loop or the hand-back."""
        try:
            self._on_event(kind, **fields)
        except Exception as exc:
            log.error("event %s not recorded: %s: %s", kind, type(exc).__name__, exc)

    def event_limited(self, kind: str, **fields) -> None:
        """`event` for a problem that may repeat every step: at most once per EVENT_REPEAT_WALL_S per kind and
        sysid."""
        now = time.monotonic()
        key = (kind, fields.get("sysid"))
        if now - self._event_last_wall_s.get(key, -math.inf) >= EVENT_REPEAT_WALL_S:
            self._event_last_wall_s[key] = now
            self.event(kind, **fields)

    def _supervisor_event(self, kind: str, **fields) -> None:
        fields.setdefault("vehicle_time_s", round(self.t_ctrl_s, 3))
        self.event(kind, **fields)

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        self.stop_event.set()

    def _on_stall(self, silent_wall_s: float) -> None:
        self.fatal = f"control loop stalled for {silent_wall_s:.1f} s wall"
        self.supervisor.failsafe_events += 1
        self.event("watchdog", silent_wall_s=round(silent_wall_s, 2))
        self.request_stop("watchdog")
        self.release_all("watchdog")

    # -- vehicle preparation -------------------------------------------------------------------------------------
    def prepare(self, wait_wall_s: float = 60.0) -> set[int]:
        """Wait for the mission's vehicles, request streams, read the turning-radius parameters."""
        seen = self.link.wait_for_vehicles(set(self.sysids), wait_wall_s)
        missing = sorted(set(self.sysids) - set(seen))
        if missing:
            self.event("vehicles_missing", sysids=missing, waited_wall_s=wait_wall_s)
        rate = float(self.setup.rate_hz)
        streams = {"GLOBAL_POSITION_INT": rate, "ATTITUDE": rate, "VFR_HUD": 4.0, "SYS_STATUS": 1.0,
                   "WIND": 1.0}
        usable = set()
        for sysid in self.sysids:
            if sysid not in seen:
                continue
            try:
                self.link.commander(sysid).request_streams(streams)
                usable.add(sysid)
            except Exception as exc:    # e.g. an unsupported autopilot: that aircraft is left alone, not the fleet
                self.event("vehicle_refused", sysid=sysid, reason=f"{type(exc).__name__}: {exc}")
        futures = {s: self._workers.submit(self._read_limits, i, s) for i, s in enumerate(self.sysids)
                   if s in usable}
        for f in futures.values():
            f.result()
        return set(seen)

    def _read_limits(self, i: int, sysid: int) -> None:
        names = ["ROLL_LIMIT_DEG", "AIRSPEED_CRUISE", "AIRSPEED_MIN", "AIRSPEED_MAX"]
        cmd = self.link.commander(sysid)
        if getattr(cmd, "dialect", "") == "ardupilot":
            names += FAILSAFE_PARAMS          # what it does on its own if it stops hearing us (silent.py)
        try:
            params = cmd.read_params(names, timeout_s=5.0)
        except Exception as exc:  # a vehicle that does not answer keeps the profile's limits
            params = {}
            log.warning("sysid %s: parameter read failed: %s", sysid, exc)
        self.live[i].failsafe_params = {k: float(params[k]) for k in FAILSAFE_PARAMS if k in params}
        profile_deg = self.setup.aircraft[i].roll_limit_deg
        ap_deg = params.get("ROLL_LIMIT_DEG")
        roll_deg = min(profile_deg, float(ap_deg)) if ap_deg and ap_deg > 0 else profile_deg
        self.live[i].roll_limit_deg = roll_deg
        self.live[i].lateral_accel_mps2 = G_MPS2 * math.tan(math.radians(roll_deg))
        self.event("limits", sysid=sysid, roll_limit_deg=roll_deg, profile_roll_limit_deg=profile_deg,
                   autopilot_params={k: float(v) for k, v in params.items()})

    # -- main loop -----------------------------------------------------------------------------------------------
    def run(self) -> None:
        self.watchdog.start()
        next_tick = time.monotonic()
        try:
            while not self.stop_event.is_set():
                now = time.monotonic()
                if not self._tick_due(now, next_tick):
                    continue
                now = time.monotonic()
                if not self._guarded_step(now):      # the loop is alive: not a stall
                    self.watchdog.kick()
                    next_tick = now + 1.0 / (self.setup.rate_hz * self._fleet_clock_rate())
                    continue
                self.pace_heartbeats()
                self.iterations += 1
                self.watchdog.kick()
                period_wall = 1.0 / (self.setup.rate_hz * self._fleet_clock_rate())
                next_tick += period_wall
                if next_tick < now:
                    next_tick = now + period_wall
                self._check_end(now)
        except Exception as exc:
            self.fatal = f"{type(exc).__name__}: {exc}"
            log.exception("control loop failed")
            self.event("fatal", error=self.fatal)
            self.request_stop("fatal")
        finally:
            self.watchdog.stop()
            self.release_all(self.stop_reason or "end")
            self._workers.shutdown(wait=True, cancel_futures=False)

    def _tick_due(self, now: float, next_tick: float) -> bool:
        """True to step now. Positions stream at the control rate but at their own phase, so a fixed tick reads
        them up to a period old (sim.bench_gcs: 40-90 ms at 1x). In the window next_tick ± TICK_WINDOW_PERIODS
        periods (one period long: one position of each aircraft falls in it) the step is taken as soon as every
        aircraft the last step commanded has a position received inside the window and newer than the one it
        used; at the window's end without (telemetry loss: the stale checks apply). Waits at most 50 ms a call."""
        window = TICK_WINDOW_PERIODS / (self.setup.rate_hz * self._fleet_clock_rate())
        wait_fresh = getattr(self.link, "wait_for_positions", None)
        opens = next_tick - window if wait_fresh is not None else next_tick
        if now < opens:
            self.stop_event.wait(min(opens - now, 0.05))
            return False
        if wait_fresh is None or now >= next_tick + window:
            return True
        opened_wall_s = time.time() - (now - opens)       # positions carry their arrival on the time.time() clock
        newer_than = {s: max(t, opened_wall_s) for s, t in self._used_position_wall_s.items()}
        return wait_fresh(newer_than, min(next_tick + window - now, 0.05))

    def _guarded_step(self, now: float) -> bool:
        """One step; an exception (one bad input the per-aircraft checks missed) skips the step - the autopilots
        hold their last setpoints - and is fatal only when steps keep failing for step_failure_wall_s."""
        try:
            self.step(now)
        except Exception as exc:
            first = self._step_failing_since is None
            if first:
                self._step_failing_since = now
                log.exception("control step failed")
            failing_s = now - self._step_failing_since
            if failing_s > self.step_failure_wall_s:
                raise RuntimeError(f"control step failing for {failing_s:.1f} s wall; last error: "
                                   f"{type(exc).__name__}: {exc}") from exc
            self.event_limited("step_failed", error=f"{type(exc).__name__}: {exc}")
            return False
        if self._step_failing_since is not None:
            self.event("step_recovered", failed_wall_s=round(now - self._step_failing_since, 3))
            self._step_failing_since = None
        return True

    def _check_end(self, now: float) -> None:
        if self.duration_s is not None and self.t_ctrl_s >= self.duration_s:
            self.request_stop("duration")
        if not self.supervisor.any_engaged_ever() and now - self.wall_start_s > self.engage_timeout_wall_s:
            why = "; ".join(f"{s}: {a.reason or a.state.value}" for s, a in self.supervisor.aircraft.items())
            self.fatal = (f"no aircraft engaged within {self.engage_timeout_wall_s:.0f} s wall ({why}). Fix: fly "
                          "them armed and airborne in LOITER, CIRCLE or AUTO before starting the GCS")
            self.event("fatal", error=self.fatal)
            self.request_stop("fatal")
        handback = [a for a in self.supervisor.aircraft.values()
                    if a.state in (State.WAITING, State.ENGAGING, State.ENGAGED, State.STALE)]
        if self.supervisor.any_engaged_ever() and not handback:
            self.request_stop("no aircraft left to control")

    def _fleet_clock_rate(self) -> float:
        rates = [lv.clock.rate for lv in self.live]
        return float(statistics.median(rates)) if rates else self.clock_rate_hint   # (np.median: 0.3 ms a call)

    def _snapshot(self, sysid: int):
        try:
            return self.link.vehicle(sysid)
        except KeyError:
            return None

    def pace_heartbeats(self) -> None:
        """GCS heartbeat period of the link: GCS_HEARTBEAT_VEHICLE_S of vehicle time at the measured clock rate
        (≈ the SITL speed-up), 1 s wall for a real-time fleet (AUTOPILOT_MAVLINK.md)."""
        period = heartbeat_period_s(self._fleet_clock_rate())
        if hasattr(self.link, "heartbeat_period_s") and abs(period - self.link.heartbeat_period_s) > 0.01 * period:
            self.link.heartbeat_period_s = period

    def step(self, wall_now: float) -> None:
        """One control iteration (public for tests)."""
        setup, n = self.setup, self.n
        wall_epoch = time.time()      # tracks carry arrival stamps on the time.time() clock (link/connection.py)
        tracks = [self._snapshot(s) for s in self.sysids]
        pos = np.full((n, 2), np.nan)
        course = np.zeros(n)
        speed = np.zeros(n)
        airspeed = np.array([a.airspeed_mps for a in setup.aircraft], dtype=float)
        roll = np.zeros(n)
        age_s = np.zeros(n)
        t_now = np.full(n, np.nan)
        known = np.zeros(n, dtype=bool)
        for i, tr in enumerate(tracks):
            if tr is None or tr.time_boot_ms is None or not tr.has_position:
                continue
            try:
                m = self._measure(i, tr, wall_epoch)
            except Exception as exc:    # one aircraft's absurd sample: it is left out of this step, the rest fly
                self.event_limited("telemetry_rejected", sysid=self.sysids[i], reason=f"{type(exc).__name__}: {exc}")
                continue
            age_s[i], t_now[i], pos[i], course[i], speed[i], roll[i] = m[:6]
            airspeed[i] = m[6] if m[6] is not None else airspeed[i]
            known[i] = True

        # Supervision (may submit GUIDED transactions).
        holds = self._engage_holds(known, pos, course, speed, airspeed, tracks, states_before=[
            self.supervisor.state(s) for s in self.sysids])
        for i, sysid in enumerate(self.sysids):
            rate = self.live[i].clock.rate
            if self.supervisor.update(sysid, tracks[i], wall_epoch, rate, hold=holds[i]):
                self._workers.submit(self._engage, i, sysid)
        for sysid in self.supervisor.take_pending_releases():      # stale too long: LOITER, sent blind
            self._workers.submit(self._release_one, sysid)
        states = [self.supervisor.state(s) for s in self.sysids]
        engaged = np.array([st is State.ENGAGED for st in states]) & known
        # stale: by the supervisor, or by the age of the data for aircraft it does not command (taken over, not
        # engaged, released): every old sample is a disc r_c + v_max·age at its last position, never extrapolated
        old_data = np.array([tracks[i] is not None and known[i]
                             and is_stale(tracks[i], wall_epoch, self.live[i].clock.rate, self.supervisor.limits)
                             for i in range(n)], dtype=bool)
        stale = (np.array([st is State.STALE for st in states]) | old_data) & known

        # Latency compensation: dead-reckon each sample to the vehicle's current time.
        turn_rate = turn_rate_from_roll_rps(roll, airspeed)
        pos_dr, course_dr = dead_reckon(np.where(known[:, None], pos, 0.0), course, speed, turn_rate,
                                        np.where(stale, 0.0, age_s))
        course_dr = wrap_pi(course_dr)

        # Measured vehicle dt (R11).
        dts = []
        for i in np.flatnonzero(engaged):
            lv = self.live[i]
            if lv.t_now_s is not None and lv.w_ready:
                dts.append(t_now[i] - lv.t_now_s)
        for i in np.flatnonzero(known & ~stale):
            self.live[i].t_now_s = t_now[i]
        dt_raw_s = float(statistics.median(dts)) if dts else 0.0
        if dt_raw_s > LATE_STEP_PERIODS / setup.rate_hz:
            self.late_steps += 1
        self.longest_step_s = max(self.longest_step_s, dt_raw_s)
        dt_s = float(np.clip(dt_raw_s, 0.0, MAX_DT_PERIODS / setup.rate_hz))

        self._init_w(np.flatnonzero(engaged), pos_dr)
        controlled = engaged & np.array([lv.w_ready for lv in self.live])
        self._used_position_wall_s = {self.sysids[i]: float(getattr(tracks[i], "last_position_wall_s", 0.0))
                                      for i in np.flatnonzero(controlled)}
        if not np.any(controlled):
            self._update_rows(tracks, states, pos_dr, None, age_s, known)
            return

        wind = np.array([self._wind_speed(tr) for tr in tracks])
        roll_limit = np.array([lv.roll_limit_deg for lv in self.live])
        v_cmd = np.maximum(airspeed, np.array([a.airspeed_mps for a in setup.aircraft]))
        u_bar = turn_limit_rps(roll_limit, v_cmd, wind)
        silent_extra_m = self._silent_discs(tracks, states, known & ~old_data, pos, course, speed, u_bar, wind,
                                            age_s, pos_dr)
        sensed = self._sensed(pos_dr, known, controlled, stale, age_s, silent_extra_m, course_dr, speed,
                              np.clip(turn_rate, -u_bar, u_bar))
        # blind steering (silent.py): a silent aircraft is steered on its steered hypothesis, on a w of its own
        # (its w stays frozen, R11), with its own r_c: the hypothesis' uncertainty is in the others' disc only
        blind, robot_pos, robot_course, robot_speed, w_field = self._blind_rows(
            states, stale, age_s, np.where(known[:, None], pos_dr, self._virtual_points()), course_dr,
            np.maximum(speed, 1.0))
        # a blind aircraft's position is a hypothesis: against the towers its r_c grows with the hypothesis'
        # radius (silent.py), up to the lag-margin radius (gradually: the guard turns it away as h shrinks)
        static_radius = self.static_radius_m.copy()
        for i in np.flatnonzero(blind):
            static_radius[i] = min(self.field_radius_m[i],
                                   static_radius[i] + self.live[i].silent.steered_radius(float(age_s[i])))
        self.static_radius_step_m = static_radius
        robots = self.fld.RobotStates(
            pos_m=robot_pos, course_rad=robot_course, speed_mps=robot_speed, turn_limit_rps=u_bar,
            safety_radius_m=self.field_radius_m, static_safety_radius_m=static_radius,
            priority=np.arange(n), path_index=self.path_index)
        coordination = self.fld.Coordination(laplacian=self._laplacian_for(controlled), w_star=self.w_star)
        w_before = np.array(self.memory.w, dtype=float)
        self.memory.w = w_field
        commands, memory = self.fld.dscvf_step(setup.paths, robots, self.memory, self.obstacles, sensed,
                                               coordination, self.field_options, dt_s)
        w_after = np.array(memory.w, dtype=float)
        for i in np.flatnonzero(blind & np.isfinite(w_after)):
            self.live[i].w_blind = float(w_after[i])
        frozen = ~controlled | ~np.isfinite(w_after)       # frozen: not commanded, stale, taken over (R11)
        w_after[frozen] = w_before[frozen]
        memory.w = w_after
        self.memory = memory
        self.last_commands = commands
        self.t_ctrl_s += dt_s

        # wind (R1): the autopilot's bank turns the HEADING at g·tanφ/V_air; the course turns V_air/V_g of that
        heading_rate = course_to_heading_rate_rps(commands.turn_rate_cmd_rps, speed, airspeed, u_bar)
        bank_cmd = np.clip(bank_for_turn_rate_rad(heading_rate, airspeed), -np.radians(roll_limit),
                           np.radians(roll_limit))
        metres_per_w = np.empty(n)
        for k, path in enumerate(setup.paths):                  # |f'(w)|, one call per path
            rows = self.path_index == k
            d1 = path.df(w_after[rows])
            metres_per_w[rows] = np.hypot(d1[:, 0], d1[:, 1])
        path_error_m = np.asarray(commands.path_error_m, dtype=float)
        for i in np.flatnonzero(controlled & (path_error_m <= self.safety_radius_m)):
            self.live[i].joined = True
        joined = np.array([lv.joined for lv in self.live])
        progress = self._ground_per_progress(w_after, pos_dr, course_dr,
                                             controlled & joined & ~np.asarray(commands.avoiding, dtype=bool))
        speed_target = self._ground_speed_targets(commands.coordination_error, metres_per_w) * progress
        finite = np.isfinite(heading_rate) & np.isfinite(bank_cmd) & np.isfinite(course_dr)
        for i in np.flatnonzero(controlled):
            sysid = self.sysids[i]
            if not self.supervisor.commanded(sysid):     # taken over or released since this step's snapshot
                continue
            if not finite[i]:
                self.event_limited("setpoint_rejected", sysid=sysid, reason="non-finite field output")
                continue
            try:
                self._send(i, heading_rate[i], bank_cmd[i], course_dr[i], tracks[i].time_boot_ms * 1e-3)
                self._schedule_speed(i, tracks[i], course_dr[i] + SPEED_LEAD_S * turn_rate[i], speed[i],
                                     speed_target[i])
            except Exception as exc:                     # one aircraft's setpoint never stops the others'
                self.event_limited("setpoint_failed", sysid=sysid, error=f"{type(exc).__name__}: {exc}")
        for i in np.flatnonzero(blind & finite):
            self._send_blind(i, heading_rate[i], robot_course[i], tracks[i], age_s[i])

        sample = StepSample(
            t_s=self.t_ctrl_s, pos_m=np.where(known[:, None], pos_dr, 0.0), measured=known & ~stale,
            controlled=controlled, w=w_after, path_error_m=np.asarray(commands.path_error_m, dtype=float),
            avoiding=np.asarray(commands.avoiding, dtype=bool), roll_rad=roll,
            turn_rate_cmd_rps=np.asarray(commands.turn_rate_cmd_rps, dtype=float), turn_limit_rps=u_bar,
            bank_cmd_rad=np.abs(bank_cmd), bank_limit_rad=np.radians(roll_limit), metres_per_w=metres_per_w)
        self.metrics.record(sample)
        if self.history is not None:
            self.history.append(self.t_ctrl_s, np.where(known[:, None], pos_dr, np.nan), controlled,
                                commands.path_error_m, commands.coordination_error, commands.gamma,
                                np.degrees(roll), np.degrees(bank_cmd), w_after)
        self._update_rows(tracks, states, pos_dr, commands, age_s, known)

    def _engage_holds(self, known, pos, course, speed, airspeed, tracks, states_before) -> list[str]:
        """Engage gate: an aircraft is taken over only while one of its limit circles (section 2) still clears
        every tower's repulsive disc by ENGAGE_LEAD_S of flight - the GUIDED switch and the first setpoint take
        that long - so the field's trigger fires with its whole margin. An aircraft the autopilot
        loiters toward a tower is engaged on the far side of its loiter instead (measured in the SITL: engaged
        138 m from the loiter mission's tower while banking toward it, it cut 3 m into the tower's disc)."""
        holds = [""] * self.n
        waiting = [i for i in range(self.n) if known[i] and states_before[i] is State.WAITING]
        # join with the traffic: an aircraft flying against its path's direction turns up to 180° after the
        # take-over, sweeping both limit circles - at a tower's trigger range the latched γ then sends it round the
        # wrong side (SITL join scan: two aircraft 7.1 m apart against 20 m, one of them into the tower's disc).
        # A loitering aircraft's course sweeps every direction once a loiter turn (~20 s for an Aerosonde), so the
        # wait is bounded.
        for i in waiting:
            path = self.setup.paths[self.setup.aircraft[i].path_index]
            tangent = path.df(np.array(nearest_w(path, pos[i], count=720)))
            off_rad = abs(float(wrap_pi(course[i] - math.atan2(tangent[1], tangent[0]))))
            if off_rad > math.radians(JOIN_COURSE_MAX_DEG):
                holds[i] = (f"flying more than {JOIN_COURSE_MAX_DEG:.0f} deg off its path's direction: waiting "
                            f"until its turn brings it within")       # one event per wait, not one per step
        m = len(self.setup.obstacle_radius_m)
        if not waiting or m == 0:
            return holds
        idx = np.array(waiting)
        roll_limit = np.array([self.live[i].roll_limit_deg for i in idx])
        wind = np.array([self._wind_speed(tracks[i]) for i in idx])
        v_ground = np.maximum(np.asarray(speed)[idx], np.asarray(airspeed)[idx] + wind)
        rho = v_ground / turn_limit_rps(roll_limit, np.asarray(airspeed)[idx], wind)
        r_q = (self.setup.options.k_s * np.asarray(self.setup.obstacle_radius_m, dtype=float)[None, :]
               + self.static_radius_m[idx][:, None])                                 # (K, M), R3
        clear = engage_clearance_m(pos[idx], np.asarray(course)[idx], v_ground, rho,
                                   self.setup.obstacle_center_m, r_q) > 0.0
        for k, i in enumerate(idx):
            bad = np.flatnonzero(~clear[k])
            if len(bad) and not holds[i]:
                j = int(bad[0])
                holds[i] = (f"too close to {self.setup.obstacle_names[j]} to take over: waiting until a full turn "
                            f"clears it by {v_ground[k] * ENGAGE_LEAD_S:.0f} m")
        return holds

    def _measure(self, i: int, tr, wall_epoch: float) -> tuple:
        """(age_s, vehicle time now, ENU (e, n), course, ground speed, roll, airspeed or None) of one aircraft;
        ValueError when a value the field needs is not finite (it would make dscvf_step refuse the whole fleet)."""
        rate = self.live[i].clock.add(tr.last_position_wall_s, tr.time_boot_ms)
        age_s, _ = telemetry_age_s(tr, wall_epoch, rate)
        e, nth, _ = tr.enu_m(self.setup.origin)
        course = tr.course_rad_enu if math.isfinite(tr.course_rad_enu) else 0.0
        speed = math.hypot(tr.vn_mps, tr.ve_mps) if math.isfinite(tr.vn_mps) else 0.0
        airspeed = float(tr.airspeed_mps) if math.isfinite(tr.airspeed_mps) and tr.airspeed_mps > 1.0 else None
        roll = tr.roll_rad if math.isfinite(tr.roll_rad) else 0.0
        values = dict(age_s=age_s, time_boot_ms=tr.time_boot_ms, east_m=e, north_m=nth, course_rad=course,
                      ground_speed_mps=speed, roll_rad=roll)
        bad = [k for k, v in values.items() if not math.isfinite(float(v))]
        if bad:
            raise ValueError(f"non-finite {', '.join(bad)} in the telemetry of sysid {tr.sysid}")
        return (float(age_s), tr.time_boot_ms * 1e-3 + float(age_s), (float(e), float(nth)), float(course),
                float(speed), float(roll), airspeed)

    def _virtual_points(self) -> np.ndarray:
        """f_i(w_i): a stand-in position for an aircraft not heard yet (it is not commanded)."""
        w = np.asarray(self.memory.w, dtype=float)
        return np.array([self.setup.paths[a.path_index].f(np.array(w[i])) for i, a in enumerate(self.setup.aircraft)])

    def _wind_speed(self, track) -> float:
        if track is not None and track.wind is not None:
            return max(float(track.wind[1]), self.setup.wind_speed_mps)
        return self.setup.wind_speed_mps

    def _init_w(self, engaged_idx: np.ndarray, pos_m: np.ndarray) -> None:
        """w of a newly engaged aircraft: nearest point of its path, on the lap that best matches the aircraft
        already flying (or its own w*_i), so coordination does not chase whole laps (section 1)."""
        new = [i for i in engaged_idx if not self.live[i].w_ready]
        if not new:
            return
        w = np.array(self.memory.w, dtype=float)
        ready = [j for j in range(self.n) if self.live[j].w_ready]
        for i in new:
            a = self.setup.aircraft[i]
            path = self.setup.paths[a.path_index]
            w_near = nearest_w(path, pos_m[i])
            if ready:
                target = float(np.mean([w[j] - self.w_star[j] for j in ready])) + self.w_star[i]
            else:
                target = self.w_star[i]
            w[i] = lap_aligned(w_near, target, path.period_w)
            self.live[i].w_ready = True
            ready.append(i)
            self.event("w_initialised", sysid=a.sysid, w=float(w[i]), w_star=float(self.w_star[i]))
        self.memory.w = w

    def _laplacian_for(self, controlled: np.ndarray):
        if self._lap_keep is None or not np.array_equal(self._lap_keep, controlled):
            self._lap_keep = controlled.copy()
            self._lap_sub = sub_laplacian(self.setup.laplacian, controlled)
        return self._lap_sub

    def _silent_discs(self, tracks, states, heard, pos, course, speed, u_bar, wind, age_s, pos_dr) -> np.ndarray:
        """Silent aircraft the GCS was steering (State.STALE): dead-reckoned on the course setpoint they hold,
        with a disc growing at a physical rate and covering their own GCS failsafe (silent.py). Moves their row of
        pos_dr to the disc's centre; returns the extra radius (NaN for every other aircraft). heard: a fresh
        position this step. The first fresh position after a loss is checked against the loss's own track (it may
        come before the heartbeat that ends the loss: the track is then re-built on each new sample)."""
        extra = np.full(self.n, np.nan)
        for i, st in enumerate(states):
            lv = self.live[i]
            if lv.silent is not None and heard[i] and not lv.silent_checked:
                self._check_silent(i, lv, tracks[i], pos[i])          # heard again (maybe in RTL: its failsafe)
                lv.silent_checked = True
            if st is not State.STALE:
                if lv.silent is not None and st is State.ENGAGED:
                    self._resume_w(i, lv, pos_dr[i])
                if lv.silent_checked or st is State.ENGAGED:
                    lv.silent, lv.silent_checked = None, False
                # else kept until its first fresh position is checked: a heartbeat in RTL (a take-over) can come
                # before any position (SITL, link cut both ways)
                continue
            if tracks[i] is None or not np.all(np.isfinite(pos[i])):
                continue
            if lv.silent is None or lv.silent_sample != tracks[i].time_boot_ms:
                lv.silent = self._silent_track(i, tracks[i], pos[i], course[i], speed[i], u_bar[i], wind[i])
                lv.silent_sample = tracks[i].time_boot_ms
            centre, extra[i] = lv.silent.disc(age_s[i])
            pos_dr[i] = centre
        return extra

    def _check_silent(self, i, lv, track, pos_m) -> None:
        """On resume: was the aircraft inside the disc the others avoided? (the model's own evidence) And, when it
        was steered blind, how far was it from the steered hypothesis and was it inside that one's radius?"""
        silent_s = (track.time_boot_ms - lv.silent_sample) * 1e-3
        centre, extra_m = lv.silent.disc(silent_s)
        error_m = float(np.hypot(*(np.asarray(pos_m, float) - centre)))
        blind = {}
        if lv.silent.blind_setpoints:
            steered, _, _ = lv.silent.steered(silent_s)
            steered_error_m = float(np.hypot(*(np.asarray(pos_m, float) - steered)))
            steered_radius_m = lv.silent.steered_radius(silent_s)
            blind = dict(blind_setpoints=lv.silent.blind_setpoints, steered_error_m=round(steered_error_m, 1),
                         steered_radius_m=round(steered_radius_m, 1),
                         steered_inside=bool(steered_error_m <= steered_radius_m))
        self.event("silent_model_check", sysid=self.sysids[i], silent_s=round(silent_s, 2),
                   error_m=round(error_m, 1), radius_m=round(float(extra_m), 1), inside=bool(error_m <= extra_m),
                   mode=track.mode, **blind)

    def _resume_w(self, i, lv, pos_m) -> None:
        """Telemetry is back after blind steering: its w is where it is on its path, on the lap of the w it was
        steered on - not the frozen one, ~V·t_silent behind it, which the consensus would read as a spacing error
        that is not there and slow its neighbours for."""
        if lv.w_blind is None:
            return
        path = self.setup.paths[self.setup.aircraft[i].path_index]
        w = np.array(self.memory.w, dtype=float)
        frozen = float(w[i])
        half_w = RESUME_WINDOW_M / max(float(np.hypot(*path.df(np.array(lv.w_blind)))), 1e-9)
        w[i] = nearest_w(path, pos_m, count=601, w_range=(lv.w_blind - half_w, lv.w_blind + half_w))   # this branch
        self.memory.w = w
        lv.w_blind = None
        self.event("w_resumed", sysid=self.sysids[i], w=round(float(w[i]), 4), w_frozen=round(frozen, 4))

    def _blind_rows(self, states, stale, age_s, pos_m, course_rad, speed_mps):
        """The field's inputs with the silent aircraft steered blind (State.STALE, steered by heading, silent.py)
        on their steered hypothesis: (blind (N,) bool, positions, courses, ground speeds, w). Their safety radius
        stays r_c: growing it with the hypothesis' uncertainty moves the level set of a γ latched before the loss
        (SITL: an aircraft in a tower episode 107 m from the tower was put inside its own grown disc by a 3 s
        loss and cut 12 m into the tower on resume); the steered state was 4.6-8.2 m off after 13 s (test_gcs_sitl)."""
        pos_m, course_rad, speed_mps = np.array(pos_m, float), np.array(course_rad, float), np.array(speed_mps, float)
        w = np.array(self.memory.w, dtype=float)
        blind = np.zeros(self.n, dtype=bool)
        for i, st in enumerate(states):
            lv = self.live[i]
            if (st is not State.STALE or not stale[i] or lv.silent is None or not lv.silent.steerable
                    or not lv.w_ready or self.setup.command != "heading"):
                lv.w_blind = None
                continue
            blind[i] = True
            pos_m[i], course_rad[i], speed_mps[i] = lv.silent.steered(age_s[i])
            speed_mps[i] = max(speed_mps[i], 1.0)
            if lv.w_blind is None:      # where its steered state is on its path (it flew on while w was frozen)
                path = self.setup.paths[self.setup.aircraft[i].path_index]
                lv.w_blind = float(lap_aligned(nearest_w(path, pos_m[i]), float(w[i]), path.period_w))
            w[i] = lv.w_blind
        return blind, pos_m, course_rad, speed_mps, w

    def _send_blind(self, i, heading_rate_rps, course_rad, track, age_s) -> None:
        """One blind course setpoint (silent.py): sent when due like any other; the steered hypothesis then flies
        the course the autopilot holds if it heard it."""
        lv, sysid = self.live[i], self.sysids[i]
        try:
            cmd = self.link.commander(sysid)
            hdg = float(compass_course_deg(heading_setpoint_rad(course_rad, heading_rate_rps)))
            first = lv.silent.blind_setpoints == 0
            cmd.send_course(hdg, lv.lateral_accel_mps2, vehicle_time_s=track.time_boot_ms * 1e-3 + float(age_s))
            held = cmd.held_course_deg
            if held is not None:
                lv.silent.steer(float(age_s), float(heading_deg_to_course_rad(held)))
            if first and lv.silent.blind_setpoints:
                self.event("blind_steering", sysid=sysid, silent_s=round(float(age_s), 2), course_deg=round(held, 1))
        except Exception as exc:                         # one aircraft's setpoint never stops the others'
            self.event_limited("setpoint_failed", sysid=sysid, error=f"{type(exc).__name__}: {exc}")

    def _silent_track(self, i, track, pos_m, course_rad, speed_mps, u_bar_rps, wind_mps) -> SilentTrack:
        held = self.link.commander(self.sysids[i]).held_course_deg
        a = self.setup.aircraft[i]
        v_max = a.max_airspeed_mps + wind_mps
        home = None
        if track.home is not None:
            e, nth, _ = geodetic_to_enu_m(self.setup.origin, *track.home)
            home = (float(e), float(nth))
        if held is None:      # steered by bank or carrot: what it flies after their timeouts is not modelled
            fs = Failsafe(after_s=0.0, rtl=False)
        else:
            fs = Failsafe.from_ardupilot(self.live[i].failsafe_params, home, track.mode)
        sp = None if held is None else float(heading_deg_to_course_rad(held))
        airspeed = track.airspeed_mps if math.isfinite(track.airspeed_mps) and track.airspeed_mps > 1.0 else speed_mps
        track_ = SilentTrack(pos_m, course_rad, airspeed, u_bar_rps, sp, self.live[i].last_speed_mps,
                             self._wind_vector(track), fs, v_max, HEADING_LOOP_TAU_S)
        self.event("silent_model", sysid=a.sysid, course_setpoint_deg=held,
                   airspeed_setpoint_mps=self.live[i].last_speed_mps, failsafe_after_s=fs.after_s,
                   failsafe_rtl=fs.rtl, home_known=home is not None, growth_mps=round(track_.growth_mps, 2))
        return track_

    def _sensed(self, pos_m, known, controlled, stale, age_s, silent_extra_m, course_rad, speed_mps, turn_rate_rps):
        """Every aircraft with a known position: cooperative when commanded; others are non-cooperative discs
        everybody avoids: silent ones the GCS steered with their dead-reckoned disc (silent.py), the rest (not
        engaged, taken over, old data) with r_c + v_max·age at their last position. Ground velocities (for the
        field's `trigger: relative`): the dead-reckoned course at the measured ground speed; zero when stale.
        Turn rates (the same trigger predicts a turning disc on its arc): the coordinated turn of the measured
        roll, clipped to the aircraft's ū, for the aircraft the GCS does not command (a loiter, an RTL, a pilot's
        turn); zero for the commanded ones (they avoid, and their next turn is the field's) and when stale."""
        idx = np.flatnonzero(known)
        # the other aircraft's own safety radius: the lag margin is the avoider's (its r_c in RobotStates), counted
        # once - with both it was r_Q = 95 m between Aerosondes, and at a crowded join the episodes flung them
        # across the circle into each other (SITL: 3 of 9 joins violated separation; 0 of 9 with it counted once)
        # ... but an aircraft that does not avoid (taken over, not engaged, silent) moves on during the avoider's
        # lag as well: its own lag margin is added (SITL: an aircraft in RTL, loitering round its home on the
        # circle, came within 6 m of a commanded one seen as a plain 10 m disc)
        r_c = np.where(controlled, self.safety_radius_m, self.field_radius_m)
        v_max = np.array([a.max_airspeed_mps for a in self.setup.aircraft], dtype=float) + self.setup.wind_speed_mps
        blind = np.where(stale, v_max * age_s, 0.0)
        radius = r_c + np.where(np.isfinite(silent_extra_m), silent_extra_m, blind)   # NaN: not a silent track
        heading = np.stack([np.cos(course_rad), np.sin(course_rad)], axis=-1)
        vel = np.where((known & ~stale)[:, None], np.asarray(speed_mps, dtype=float)[:, None] * heading, 0.0)
        turn = np.where(known & ~stale & ~controlled, np.asarray(turn_rate_rps, dtype=float), 0.0)
        return self.fld.Sensed(pos_m=pos_m[idx], radius_m=radius[idx], priority=idx.astype(int),
                               cooperative=controlled[idx], vel_mps=vel[idx], turn_rate_rps=turn[idx])

    # -- setpoints -----------------------------------------------------------------------------------------------
    def _send(self, i: int, heading_rate_rps: float, bank_rad: float, course_now_rad: float,
              sample_vehicle_s: float) -> None:
        """Bank every step, or the course θ + τ·u; sample_vehicle_s (the time_boot_ms of this step's sample) is
        the course's stamp on the vehicle clock for the commander's rate limits, both dialects (ARCHITECTURE.md
        Time). The sample's own stamp, not time_boot_ms + age: that estimate jitters with the receive latency
        times the speed-up (measured in the SITL: 15 % fewer commands sent, 104 against 122 in 20 vehicle s)."""
        lv = self.live[i]
        sysid = self.sysids[i]
        cmd = self.link.commander(sysid)
        t = lv.t_now_s if lv.t_now_s is not None else self.t_ctrl_s
        if self.setup.command == "bank":
            cmd.send_bank(float(bank_rad))      # every step: the control rate is >= BANK_MIN_RATE_HZ
            lv.last_bank_t_s = t
            return
        hdg = float(compass_course_deg(heading_setpoint_rad(course_now_rad, heading_rate_rps)))
        cmd.send_course(hdg, lv.lateral_accel_mps2, vehicle_time_s=sample_vehicle_s)   # sent when due

    def _ground_speed_targets(self, consensus, metres_per_w) -> np.ndarray:
        """Planned ground speed plus the spacing term: c_i/deg_i is the mean w-lag on the graph edges."""
        degree = np.maximum(np.asarray(self._lap_sub.diagonal()).ravel(), 1.0)
        lag_m = np.asarray(consensus, dtype=float) / degree * metres_per_w
        planned = np.array([a.airspeed_mps for a in self.setup.aircraft], dtype=float)
        return planned + np.clip(lag_m / SPACING_TIME_S, -SPACING_SPEED_MAX_MPS, SPACING_SPEED_MAX_MPS)

    def _ground_per_progress(self, w, pos_m, course_rad, active) -> np.ndarray:
        """Progress feed-forward of the speed law: the ground speed that moves f(w) along the path at the target
        speed (Path.ground_per_progress), within 1/PROGRESS_RATIO_MAX..PROGRESS_RATIO_MAX, where `active`; 1
        elsewhere (only commanded aircraft are sent speeds): in an avoidance episode (the spacing term alone
        answers the detour; a faster turn is a wider one), before the aircraft first joined its path (a join from
        its loiter loses no progress: w starts at its nearest point) and without a w."""
        ratio = np.ones(self.n)
        for k, path in enumerate(self.setup.paths):
            rows = np.flatnonzero((self.path_index == k) & np.isfinite(w) & active)
            if len(rows):
                ratio[rows] = path.ground_per_progress(w[rows], pos_m[rows], course_rad[rows], PROGRESS_COS_MIN)
        return np.clip(ratio, 1.0 / PROGRESS_RATIO_MAX, PROGRESS_RATIO_MAX)

    def _schedule_speed(self, i: int, track, course_rad: float, ground_speed_mps: float,
                        target_mps: float) -> None:
        """Ground-speed hold: airspeed setpoints that keep the ground speed at target_mps (the planned airspeed
        plus the spacing term) — the wind triangle for the coming course, plus a PI on the measured ground speed
        for what the triangle misses (gusts, the wind estimate, EAS vs TAS)."""
        lv, a = self.live[i], self.setup.aircraft[i]
        if lv.t_now_s is None:
            return
        lo, hi = a.min_airspeed_mps + SPEED_MARGIN_MPS, a.max_airspeed_mps - SPEED_MARGIN_MPS
        wind = self._wind_vector(track)
        v_sched = float(airspeed_for_ground_speed_mps(target_mps, course_rad, wind))
        dt = 0.0 if lv.ground_speed_t_s is None else float(np.clip(lv.t_now_s - lv.ground_speed_t_s, 0.0, 1.0))
        lv.ground_speed_t_s = lv.t_now_s
        if lv.ground_speed_filt_mps is None:
            lv.ground_speed_filt_mps = float(ground_speed_mps)
        lv.ground_speed_filt_mps += dt / (GROUND_SPEED_FILTER_S + dt) * (ground_speed_mps - lv.ground_speed_filt_mps)
        error = target_mps - lv.ground_speed_filt_mps
        v_raw = v_sched + GROUND_SPEED_KP * error + lv.ground_speed_int_mps
        if lo < v_raw < hi or error * (v_raw - 0.5 * (lo + hi)) < 0:      # anti-windup: not pushing a limit
            lv.ground_speed_int_mps = float(np.clip(lv.ground_speed_int_mps + GROUND_SPEED_KI_PS * error * dt,
                                                    -GROUND_SPEED_INT_MAX_MPS, GROUND_SPEED_INT_MAX_MPS))
        if lv.speed_in_flight:
            return
        v_cmd = float(np.clip(v_raw, lo, hi))
        if lv.last_speed_mps is not None and (abs(v_cmd - lv.last_speed_mps) <= SPEED_RESEND_MPS
                                              or lv.t_now_s - lv.last_speed_t_s < SPEED_MIN_PERIOD_S):
            return
        lv.last_speed_mps, lv.last_speed_t_s, lv.speed_in_flight = v_cmd, lv.t_now_s, True
        self._workers.submit(self._set_speed, i, v_cmd)

    def _set_speed(self, i: int, v_cmd: float) -> None:
        try:
            result = self.link.commander(self.sysids[i]).set_airspeed(v_cmd)
            if not bool(result):
                self.event("airspeed_rejected", sysid=self.sysids[i], airspeed_mps=round(v_cmd, 2),
                           result=_describe(result))
        except Exception as exc:
            log.warning("sysid %s: airspeed setpoint failed: %s", self.sysids[i], exc)
        finally:
            self.live[i].speed_in_flight = False

    def _wind_vector(self, track) -> np.ndarray:
        """ENU air-mass velocity: the autopilot's WIND estimate, else the mission's wind."""
        if track is not None and track.wind is not None and all(math.isfinite(float(x)) for x in track.wind):
            from_deg, speed = track.wind
            return wind_velocity_mps(float(speed), float(from_deg))
        return wind_velocity_mps(self.setup.wind_speed_mps, self.setup.wind_from_deg)

    # -- transactions (worker threads) ---------------------------------------------------------------------------
    def _engage(self, i: int, sysid: int) -> None:
        a = self.setup.aircraft[i]
        if self._released.is_set():     # queued before the release began: never engage after it
            self.supervisor.engage_result(sysid, False, "not sent: the release has begun", time.monotonic())
            return
        guided_mode = heartbeat_wall_s = None
        try:
            cmd = self.link.commander(sysid)
            guided_mode = getattr(cmd, "guided_mode", GUIDED)   # the dialect's name: OFFBOARD on PX4
            result = cmd.set_mode(GUIDED, timeout_s=5.0)
            ok, detail = bool(result), _describe(result)
            if ok:                  # the heartbeat that confirmed it (or a later one): older snapshots are stale
                heartbeat_wall_s = getattr(self._snapshot(sysid), "last_heartbeat_wall_s", None)
        except Exception as exc:
            ok, detail = False, f"{type(exc).__name__}: {exc}"
        if ok and self._released.is_set():
            # the release raced this transaction (its LOITER may have landed first): hand it back again
            self.event("engage_after_release", sysid=sysid)
            self._release_one(sysid)
            return
        if ok:      # GUIDED is confirmed: the aircraft is ours to command (and to hand back) whatever follows
            try:
                alt_rel = a.altitude_m + self._home_offset_m(self._snapshot(sysid))
                r_alt = cmd.set_altitude(alt_rel)
                r_spd = cmd.set_airspeed(a.airspeed_mps)
                self.event("setpoints", sysid=sysid, alt_rel_m=round(alt_rel, 2), altitude=_describe(r_alt),
                           airspeed_mps=a.airspeed_mps, airspeed=_describe(r_spd))
            except Exception as exc:
                self.event("setpoints_failed", sysid=sysid, error=f"{type(exc).__name__}: {exc}")
        self.supervisor.engage_result(sysid, ok, detail, time.monotonic(), guided_mode=guided_mode,
                                      heartbeat_wall_s=heartbeat_wall_s)
        if ok and self.wall_first_engage_s is None:
            self.wall_first_engage_s = time.monotonic()

    def _home_offset_m(self, track) -> float:
        """Mission altitudes are above the origin; the autopilot's relative altitude is above its home."""
        if track is not None and track.home is not None and math.isfinite(track.home[2]):
            return float(self.setup.origin[2] - track.home[2])
        return 0.0

    def release_all(self, reason: str) -> None:
        """Hand every aircraft the GCS is responsible for back to LOITER, confirmed; once, from any thread.

        The hand-back runs in its own threads and is waited for (RELEASE_WAIT_WALL_S at most) even through a
        KeyboardInterrupt (a second Ctrl-C): closing the link under it would cancel the LOITER requests."""
        with self._release_lock:
            if self._released.is_set():
                return
            self._released.set()
            sysids = self.supervisor.begin_release(self._guided_but_not_engaged())
            threads = [threading.Thread(target=self._release_one, args=(s,), name=f"gcs-release-{s}", daemon=True)
                       for s in sysids]
            for th in threads:
                th.start()
            self._release_threads = threads
            self.event("release_all", reason=reason, sysids=sysids)
        self.wait_released(RELEASE_WAIT_WALL_S)

    def _guided_but_not_engaged(self) -> list[int]:
        """Aircraft whose engagement was tried but not confirmed (ACK or heartbeat late) and that show the guided
        mode now: our request went through after all, so they are ours to hand back."""
        out = []
        for sysid, a in self.supervisor.aircraft.items():
            if a.state not in (State.WAITING, State.FAILED) or a.engage_attempts == 0:
                continue
            track = self._snapshot(sysid)
            if track is not None and track.mode in (GUIDED, "OFFBOARD"):
                out.append(sysid)
        return out

    def wait_released(self, timeout_wall_s: float = RELEASE_WAIT_WALL_S) -> bool:
        """Wait for the hand-back threads; a KeyboardInterrupt meanwhile is recorded and does not stop the wait.
        True when every release transaction finished."""
        deadline = time.monotonic() + timeout_wall_s
        for th in list(self._release_threads):
            while th.is_alive() and time.monotonic() < deadline:
                try:
                    th.join(timeout=min(0.2, max(0.0, deadline - time.monotonic())))
                except KeyboardInterrupt:
                    self.event("interrupt_ignored", phase="release")
        return not any(th.is_alive() for th in self._release_threads)

    def _release_one(self, sysid: int) -> None:
        ok, detail = False, "not attempted"
        for _attempt in range(2):
            try:
                result = self.link.commander(sysid).release(timeout_s=5.0)   # LOITER, else DO_REPOSITION
                ok, detail = bool(result), _describe(result)
            except Exception as exc:
                ok, detail = False, f"{type(exc).__name__}: {exc}"
            if ok:
                break
        track = self._snapshot(sysid)
        self.supervisor.release_result(sysid, ok, detail, track.mode if track is not None else None)

    # -- reporting -----------------------------------------------------------------------------------------------
    def _update_rows(self, tracks, states, pos_m, commands, age_s, known) -> None:
        rows = []
        labels = _nearest_labels(pos_m, known, self.safety_radius_m, self.setup, self.sysids)
        for i, sysid in enumerate(self.sysids):
            tr = tracks[i]
            near = labels[i]
            rows.append(dict(
                sysid=sysid, state=states[i].value, mode=(tr.mode if tr else "-"),
                airspeed_mps=(tr.airspeed_mps if tr else math.nan),
                roll_deg=(math.degrees(tr.roll_rad) if tr and math.isfinite(tr.roll_rad) else math.nan),
                path_error_m=(float(commands.path_error_m[i]) if commands is not None else math.nan),
                coordination_error=(float(commands.coordination_error[i]) if commands is not None else math.nan),
                nearest=near, link_age_s=(float(age_s[i]) if known[i] else math.nan)))
        self.rows = rows

    def aircraft_summaries(self) -> list[dict]:
        out = []
        for i, a in enumerate(self.setup.aircraft):
            lv = self.live[i]
            sup = self.supervisor.aircraft[a.sysid]
            track = self._snapshot(a.sysid)
            try:
                cmd = self.link.commander(a.sysid)
                sent, rejected = int(cmd.commands_sent), int(cmd.commands_rejected)
            except Exception:
                sent, rejected = 0, 0
            v_ground_max = a.airspeed_mps + self.setup.wind_speed_mps
            u_bar = float(turn_limit_rps(lv.roll_limit_deg, a.airspeed_mps, self.setup.wind_speed_mps))
            entry = {"sysid": a.sysid, "type": a.type, "turn_radius_m": v_ground_max / u_bar,
                     "roll_limit_deg": lv.roll_limit_deg}
            m = self.metrics.aircraft_summary(i)
            # ū at the commanded airspeed (R1); in flight ū is re-evaluated with the measured airspeed and is
            # never larger than this; the smallest one used is turn_rate_limit_min_dps
            m["turn_rate_limit_min_dps"] = m["turn_rate_limit_dps"]
            m["turn_rate_limit_dps"] = math.degrees(u_bar)
            entry.update(m)
            entry.update({"commands_sent": sent, "commands_rejected": rejected,
                          "final_mode": sup.final_mode or (track.mode if track is not None else None),
                          "state": sup.state.value, "release_result": sup.release_result})
            out.append(entry)
        return out


def _nearest_labels(pos_m, known, r_c, setup: ControlSetup, sysids) -> list[str]:
    """The status table's 'nearest' column: the closest other aircraft or obstacle of each aircraft, as a
    clearance (distance minus both safety radii / the obstacle's radius), in one vectorised pass (N + M columns)."""
    n = len(sysids)
    pos = np.where(np.asarray(known)[:, None], np.asarray(pos_m, dtype=float), np.nan)
    centres = np.asarray(setup.obstacle_center_m, dtype=float).reshape(-1, 2)
    radii = np.asarray(setup.obstacle_radius_m, dtype=float).reshape(-1)
    d_air = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1)) - r_c[:, None] - r_c[None, :]
    d_air[np.arange(n), np.arange(n)] = np.nan
    d_obs = np.hypot(*(pos[:, None, :] - centres[None, :, :]).transpose(2, 0, 1)) - radii[None, :] - r_c[:, None]
    d = np.concatenate([d_air, d_obs], axis=1)
    names = [f"#{s}" for s in sysids] + [setup.obstacle_names[k] if k < len(setup.obstacle_names) else
                                         f"obstacle {k}" for k in range(len(radii))]
    labels = []
    for i in range(n):
        row = np.where(np.isfinite(d[i]), d[i], np.inf)
        k = int(np.argmin(row)) if known[i] and len(row) else -1
        labels.append("-" if k < 0 or not np.isfinite(row[k]) else f"{names[k]} {row[k]:.0f} m")
    return labels


def _describe(result) -> str:
    if result is None:
        return "none"
    name = getattr(result, "result_name", None)
    detail = getattr(result, "detail", "")
    ok = bool(result)
    return f"{'ok' if ok else 'not ok'} {name or ''} {detail}".strip()


# ------------------------------------------------------------------------------------------------ one flight
@dataclass
class FlightOptions:
    mission_path: str
    connect: list[str]                    # empty: embedded SITL
    duration_s: float | None              # vehicle seconds under control; None: until Ctrl-C
    speedup: float = 1.0                  # embedded SITL speed-up (also the first guess of the vehicle clock rate)
    plots: bool = True
    status: bool = True
    wait_vehicles_wall_s: float = 60.0
    engage_timeout_wall_s: float = 90.0
    watchdog_wall_s: float = 3.0
    sitl_args: list[str] = field(default_factory=list)
    signing_key_path: str | None = None   # MAVLink 2 signing key file (link/signing.py); the embedded SITL gets it too


def run_mission(setup: ControlSetup, recorder, opts: FlightOptions, stop_event: threading.Event,
                teardown_event: threading.Event | None = None) -> int:
    """Fly one mission into the run folder; always releases, writes the summary, stops the embedded SITL.

    teardown_event (optional) is set from the start of the flight loop on: from then on a caller's signal handler
    must not raise KeyboardInterrupt (cli.py) - the hand-back, the run folder and the SITL stop are bounded and
    must not be cut short. Returns the exit code: 0 for a normal end (duration, Ctrl-C), 1 for a fatal error."""
    from dscvf_gcs.embedded_sitl import EmbeddedSitl
    from dscvf_gcs.link import FleetLink
    from dscvf_gcs.recorder import History
    from dscvf_gcs.status import LiveStatus

    wall0 = time.monotonic()
    teardown = teardown_event if teardown_event is not None else threading.Event()
    sitl = link = station = None
    exit_code = 0
    fatal = None

    def link_event(ev: dict) -> None:
        ev = dict(ev)
        kind = ev.pop("event", "link")
        recorder.event(kind, **ev)

    try:
        key = None
        if opts.signing_key_path is not None:
            from dscvf_gcs.link.signing import SigningKeyError, load_key
            try:
                key = load_key(opts.signing_key_path)
            except SigningKeyError as exc:
                raise SetupError(f"--signing-key: {exc}") from None
        urls = list(opts.connect)
        if not urls:
            sitl_args = list(opts.sitl_args) + (["--signing-key", str(opts.signing_key_path)] if key else [])
            sitl = EmbeddedSitl(opts.mission_path, speedup=opts.speedup, extra_args=sitl_args,
                                log_path=recorder.run_dir / "sitl.log")
            urls = sitl.start()
            recorder.event("sitl_started", urls=urls, ready_line=sitl.ready_line, pid=sitl.proc.pid)
        try:
            link = FleetLink(urls, str(recorder.tlog_path), allowed_sysids=set(setup.sysids), on_event=link_event,
                             # --speedup is the first guess of the clock rate with --connect too: at 1 s wall
                             # before the rate is measured, a sped-up SITL's GCS failsafe (5 vehicle s) fired during
                             # the parameter reads and sent the fleet to RTL (SITL serial-link flight)
                             heartbeat_period_s=heartbeat_period_s(opts.speedup),
                             course_rate_clock="vehicle", signing_key=key)
            link.start()
            recorder.event("link_signing", signed=key is not None)
        except ValueError as exc:          # a bad --connect (URL, device, baud): the message names it and the fix
            raise SetupError(str(exc)) from None
        station = GroundStation(setup, link, recorder.event, opts.duration_s,
                                clock_rate_hint=opts.speedup,
                                watchdog_wall_s=opts.watchdog_wall_s,
                                engage_timeout_wall_s=opts.engage_timeout_wall_s, history=History(setup.sysids))
        if stop_event.is_set():
            raise KeyboardInterrupt
        seen = _wait_vehicles(link, setup.sysids, opts.wait_vehicles_wall_s, stop_event)
        if not seen:
            raise RuntimeError(f"no vehicle of the mission (sysids {setup.sysids}) was heard within "
                               f"{opts.wait_vehicles_wall_s:.0f} s on {urls}. Fix: check --connect and the "
                               "vehicles' SYSID_THISMAV")
        station.prepare(wait_wall_s=1.0)
        watcher = threading.Thread(target=_forward_stop, args=(stop_event, station), daemon=True)
        watcher.start()
        station.wall_start_s = time.monotonic()
        teardown.set()            # aircraft may be engaged from here on: no KeyboardInterrupt any more
        with LiveStatus(station, opts.duration_s, enabled=opts.status, title=setup.name):
            station.run()
        if station.fatal:
            exit_code = 1
    except KeyboardInterrupt:
        recorder.event("interrupted", phase="flight" if teardown.is_set() else "startup")
    except SetupError as exc:             # the user's to fix: the message, no traceback
        log.error("%s", exc)
        fatal = f"SetupError: {exc}"
        recorder.event("fatal", error=fatal)
        exit_code = 2
    except Exception as exc:
        log.exception("flight failed")
        fatal = f"{type(exc).__name__}: {exc}"
        recorder.event("fatal", error=fatal)
        exit_code = 1
    finally:
        teardown.set()
        try:
            if station is not None:
                station.release_all("fatal" if fatal else "exit")   # once: a no-op after the loop's own release
                station.wait_released()
            _write_run_folder(setup, station, opts, recorder, time.monotonic() - wall0, fatal)
        finally:
            try:
                if link is not None:
                    link.close()
            finally:
                if sitl is not None:
                    code = sitl.stop()
                    recorder.event("sitl_stopped", exit_code=code)
    return exit_code


class SetupError(Exception):
    """A problem with what the user asked for (e.g. a --connect URL), found before any aircraft is engaged."""


def _write_run_folder(setup: ControlSetup, station, opts: FlightOptions, recorder, wall_time_s: float,
                      fatal: str | None) -> None:
    """summary.json (always: a short one when the flight never started or the full one cannot be built), then
    history.npz and the plots; each part on its own, so one failure never loses the others."""
    from dscvf_gcs.recorder import write_plots

    summary = None
    if station is not None:
        try:
            summary = build_summary(setup, station, opts, wall_time_s)
            if fatal and not summary.get("fatal"):
                summary["fatal"], summary["stop_reason"] = fatal, summary.get("stop_reason") or "fatal"
        except Exception as exc:
            log.exception("summary failed")
            recorder.event("summary_failed", error=f"{type(exc).__name__}: {exc}")
            fatal = fatal or f"summary failed: {type(exc).__name__}: {exc}"
    if summary is None:
        summary = {"mission": setup.name, "sim_time_s": station.t_ctrl_s if station is not None else 0.0,
                   "wall_time_s": wall_time_s, "speedup": opts.speedup,
                   "control_rate_hz": {"target": setup.rate_hz, "achieved": 0.0}, "aircraft": [], "fleet": {},
                   "stop_reason": ((station.stop_reason if station is not None else None)
                                   or ("fatal" if fatal else "interrupted")),
                   "fatal": fatal or (station.fatal if station is not None else None), "command": setup.command,
                   "connect": list(opts.connect) or "embedded"}
    recorder.write_summary(summary)
    if station is None or station.history is None:
        return
    try:
        if station.history.t_s:
            station.history.save(recorder.run_dir / "history.npz")
        if opts.plots:
            write_plots(recorder.plots_dir, station.history, _path_points(setup), setup.obstacle_center_m,
                        setup.obstacle_radius_m,
                        setup.options.k_s * setup.obstacle_radius_m + max(a.safety_radius_m for a in setup.aircraft))
    except Exception as exc:   # history and plots are a convenience: the summary is already written
        recorder.event("plots_failed", error=f"{type(exc).__name__}: {exc}")


def _wait_vehicles(link, sysids, timeout_wall_s: float, stop_event: threading.Event) -> set[int]:
    """wait_for_vehicles in short slices so Ctrl-C is honoured while waiting."""
    deadline = time.monotonic() + timeout_wall_s
    seen: set[int] = set()
    while time.monotonic() < deadline and not stop_event.is_set():
        seen = link.wait_for_vehicles(set(sysids), min(0.5, max(0.0, deadline - time.monotonic())))
        if seen == set(sysids):
            break
    if stop_event.is_set():
        raise KeyboardInterrupt
    return seen


def _forward_stop(stop_event: threading.Event, station: GroundStation) -> None:
    while not station.stop_event.is_set():
        if stop_event.wait(0.1):
            station.request_stop("sigint")
            return


def _path_points(setup: ControlSetup) -> list[np.ndarray]:
    pts = []
    for path in setup.paths:
        try:
            pts.append(path.f(path.sample_w(1000)))
        except ValueError:            # open path without a range: skip its drawing
            continue
    return pts


def build_summary(setup: ControlSetup, station: GroundStation, opts: FlightOptions, wall_time_s: float) -> dict:
    """summary.json (ARCHITECTURE.md: every listed key, SI units)."""
    sim_time_s = station.t_ctrl_s
    achieved = station.metrics.steps / sim_time_s if sim_time_s > 0 else 0.0
    fleet = station.metrics.fleet_summary()
    fleet["failsafe_events"] = int(station.supervisor.failsafe_events)
    return {
        "mission": setup.name,
        "sim_time_s": sim_time_s,
        "wall_time_s": wall_time_s,
        "speedup": opts.speedup if not opts.connect else station._fleet_clock_rate(),
        "speedup_measured": station._fleet_clock_rate(),
        "control_rate_hz": {"target": setup.rate_hz, "achieved": achieved, "steps": station.metrics.steps,
                            "late_steps": station.late_steps, "late_step_s": LATE_STEP_PERIODS / setup.rate_hz,
                            "longest_step_s": station.longest_step_s},
        "aircraft": station.aircraft_summaries(),
        "fleet": fleet,
        "stop_reason": station.stop_reason,
        "fatal": station.fatal,
        "command": setup.command,
        "connect": list(opts.connect) or "embedded",
    }
