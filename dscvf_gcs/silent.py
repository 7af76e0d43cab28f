"""Where a silent aircraft can be: the disc the others avoid while its telemetry is lost.

An aircraft the GCS was steering keeps flying its last course setpoint: ArduPlane's GUIDED_CHANGE_HEADING and PX4's
Guided Course have no timeout (AUTOPILOT_MAVLINK.md). So the silent aircraft is dead-reckoned, not frozen:
- course: the autopilot's first-order heading loop toward the last setpoint it was sent,
  θ̇ = clip((θ_sp − θ)/τ, ±ū), then straight on; ground speed held at its last value;
- uncertainty: the disc radius grows at a physical rate, GROWTH = speed tolerance + V·sin(course tolerance)
  + a fraction of the wind (the estimate's error and gusts), not at the aircraft's top speed;
- its own GCS failsafe: if the uplink is lost too, the autopilot acts on its own FS_LONG_TIMEOUT after the last GCS
  heartbeat it heard. From then on it may be on RTL (the rig's and a cautious operator's FS_LONG_ACTN): it turns
  toward home at its turn limit, flies there and loiters. The GCS cannot tell which, so the disc covers both
  hypotheses (the smallest disc holding the straight-on disc and the RTL disc). When the failsafe action or home is
  unknown the disc grows at the top speed from the failsafe instant on — the old, blind bound.
Blind steering: the GCS keeps steering a silent aircraft on its dead-reckoned state (the uplink may still work:
a lost downlink, one-way radio fade). Whether its setpoints arrive it cannot know, so the disc covers both: the
held-course hypothesis above (uplink lost: it never heard them, then its failsafe) and the steered one (it flies
every blind setpoint; it hears our heartbeats, so no failsafe). The steered state is advanced step by step on the
setpoints sent (`steer`, `steered`); each course change adds the same roll-in and loop-time error as the first.
Whatever the hypotheses, the disc is never larger than the blind bound v_max·age around the last position (the
smaller of the two is returned: in the first seconds the model's transition errors exceed it).
An aircraft the GCS does not steer (taken over, never engaged) can do anything: it stays a disc r_c + v_max·age
at its last position (station/blind.py).

Pure math (numpy); the service builds one SilentTrack when an aircraft goes silent and asks it for a disc each step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STEP_S = 0.1                      # prediction grid
HORIZON_S = 120.0                 # beyond: the last predicted state holds, the radius keeps growing
SPEED_TOL_MPS = 2.0               # airspeed hold error
COURSE_TOL_RAD = math.radians(5.0)  # heading-hold error and the first-order model's error in the turn
WIND_FRAC = 0.5                   # the wind estimate's error and gusts, as a fraction of the wind speed
ROLL_IN_S = 0.7                   # the bank builds up in ~1 s: the turn starts later than a first-order model says
TAU_TOL = 0.5                     # the autopilot's loop time constants are known to ±50 % (a real TECS is slower)
SPEED_TAU_S = 2.5                 # airspeed loop, first order (the rig: 63 % of an 18 -> 29 m/s step in 2.3 s)


@dataclass(frozen=True)
class Failsafe:
    """What the autopilot does on its own when GCS heartbeats stop (read from its parameters)."""
    after_s: float | None          # FS_LONG_TIMEOUT after the last heartbeat it heard; None: no GCS failsafe
    rtl: bool                      # the action is RTL (known); False with after_s set: an unknown action
    home_m: tuple[float, float] | None = None   # home in ENU; None: unknown
    loiter_radius_m: float = 0.0   # RTL loiter radius around home

    @classmethod
    def from_ardupilot(cls, params: dict, home_m, mode: str = "GUIDED") -> "Failsafe":
        """ArduPlane's FS_GCS_ENABL / FS_LONG_TIMEOUT / FS_LONG_ACTN (AUTOPILOT_MAVLINK.md); missing values are
        assumed the worst plausible: enabled, 5 s, RTL unless the action is known to continue."""
        enable = params.get("FS_GCS_ENABL")
        if enable is not None and int(enable) == 0:
            return cls(after_s=None, rtl=False)
        if enable is not None and int(enable) == 3 and mode != "AUTO":
            return cls(after_s=None, rtl=False)
        timeout = params.get("FS_LONG_TIMEOUT")
        after_s = float(timeout) if timeout is not None and timeout > 0 else 5.0
        action = params.get("FS_LONG_ACTN")
        if action is not None and int(action) == 0 and mode in ("AUTO", "GUIDED", "LOITER", "TAKEOFF", "RTL"):
            return cls(after_s=None, rtl=False)        # "continue": it stays on its course setpoint
        if action is not None and int(action) == 2:    # glide: wings level, straight on (slowing, descending)
            return cls(after_s=None, rtl=False)
        radius = params.get("RTL_RADIUS") or params.get("WP_LOITER_RAD") or 0.0
        return cls(after_s=after_s, rtl=True, home_m=home_m, loiter_radius_m=abs(float(radius)))


def growth_mps(airspeed_mps: float, wind_mps: float) -> float:
    """Rate at which the straight-on disc grows (see the module docstring)."""
    return SPEED_TOL_MPS + airspeed_mps * math.sin(COURSE_TOL_RAD) + WIND_FRAC * abs(wind_mps)


def ground_speed_mps(airspeed_mps: float, course_rad: float, wind_enu_mps) -> float:
    """Ground speed along course θ at airspeed V_a in wind W (the wind triangle; the aircraft crabs)."""
    t = (math.cos(course_rad), math.sin(course_rad))
    along = wind_enu_mps[0] * t[0] + wind_enu_mps[1] * t[1]
    cross = wind_enu_mps[0] * t[1] - wind_enu_mps[1] * t[0]
    return along + math.sqrt(max(airspeed_mps ** 2 - cross ** 2, 1.0))


def _advance(p, theta, v_air, err, rate, h, airspeed_cmd_mps, wind_enu_mps):
    """One step of h s: turn at `rate` but not past the course error `err`, airspeed first order toward its
    setpoint, ground speed from the wind at the mid-step course. Returns (position, course, airspeed)."""
    step = rate * h
    if abs(step) > abs(err):              # do not turn past the setpoint within one step
        step = err
    mid = theta + 0.5 * step
    v_air += (airspeed_cmd_mps - v_air) * (1.0 - math.exp(-h / SPEED_TAU_S))
    p = p + ground_speed_mps(v_air, mid, wind_enu_mps) * h * np.array([math.cos(mid), math.sin(mid)])
    return p, theta + step, v_air


def _fly(pos_m, course_rad, airspeed_mps, airspeed_cmd_mps, wind_enu_mps, turn_limit_rps, target, duration_s,
         tau_s, first_turn: float = 0.0):
    """Grid of positions: course first order toward `target` (a course in rad), or at the turn limit toward a point
    (RTL to (e, n), where it then loiters; first_turn ±1 forces the side of the first turn, for a point behind it);
    airspeed first order toward its setpoint; ground speed from the wind."""
    turning = first_turn != 0.0
    n = int(math.ceil(max(duration_s, 0.0) / STEP_S)) + 1
    out = np.empty((n, 2))
    p = np.array(pos_m, dtype=float)
    theta, v_air = float(course_rad), float(airspeed_mps)
    out[0] = p
    for k in range(1, n):
        if isinstance(target, tuple):
            d = np.array(target) - p
            if math.hypot(*d) <= v_air * STEP_S:
                out[k:] = target
                break
            err = (math.atan2(d[1], d[0]) - theta + math.pi) % (2 * math.pi) - math.pi
            if turning and abs(err) > 0.2:
                err = math.copysign(2 * math.pi - abs(err), first_turn) if err * first_turn < 0 else err
            else:
                turning = False
            rate = math.copysign(turn_limit_rps, err)
        else:
            err = (target - theta + math.pi) % (2 * math.pi) - math.pi
            rate = float(np.clip(err / tau_s, -turn_limit_rps, turn_limit_rps))
        p, theta, v_air = _advance(p, theta, v_air, err, rate, STEP_S, airspeed_cmd_mps, wind_enu_mps)
        out[k] = p
    return out


def _at(grid, t_s):
    k = min(max(t_s, 0.0) / STEP_S, len(grid) - 1)
    k0 = int(math.floor(k))
    k1 = min(k0 + 1, len(grid) - 1)
    a = k - k0
    return (1 - a) * grid[k0] + a * grid[k1]


def covering_disc(c1, r1, c2, r2):
    """Smallest disc holding discs (c1, r1) and (c2, r2)."""
    c1, c2 = np.asarray(c1, float), np.asarray(c2, float)
    d = float(np.hypot(*(c2 - c1)))
    if d + r2 <= r1:
        return c1, r1
    if d + r1 <= r2:
        return c2, r2
    r = 0.5 * (d + r1 + r2)
    return c1 + (c2 - c1) * ((r - r1) / d), r


class SilentTrack:
    """The predicted disc of one silent aircraft, from its last sample (ENU, course from east, counter-clockwise).

    course_setpoint_rad / airspeed_cmd_mps: the last setpoints the autopilot was sent (None: it holds its course /
    airspeed); wind_enu_mps: the air-mass velocity (2,); v_max_mps: its top ground speed (the blind bound).
    The failsafe counts from the last sample: the uplink was alive then (its ACKs and heartbeats came back)."""

    def __init__(self, pos_m, course_rad, airspeed_mps, turn_limit_rps, course_setpoint_rad, airspeed_cmd_mps,
                 wind_enu_mps, failsafe: Failsafe, v_max_mps: float, tau_s: float, horizon_s: float = HORIZON_S):
        wind = np.asarray(wind_enu_mps, dtype=float).reshape(2)
        v_air = max(float(airspeed_mps), 1.0)
        v_cmd = v_air if airspeed_cmd_mps is None else max(float(airspeed_cmd_mps), 1.0)
        self.wind_mps = float(np.hypot(*wind))
        self.growth_mps = growth_mps(max(v_air, v_cmd), self.wind_mps)
        self.tau_s = float(tau_s)
        turn_deg = 0.0 if course_setpoint_rad is None else abs(
            (float(course_setpoint_rad) - float(course_rad) + math.pi) % (2 * math.pi) - math.pi)
        # the transition's model error (roll-in, loop time constants known to ±TAU_TOL), reached within τ
        self.transition_m = (ROLL_IN_S * max(v_air, v_cmd) * min(turn_deg, 1.0)
                             + TAU_TOL * (SPEED_TAU_S * abs(v_cmd - v_air)
                                          + tau_s * max(v_air, v_cmd) * min(turn_deg, 1.0)))
        self.rtl_transition_m = (ROLL_IN_S + TAU_TOL * tau_s) * v_cmd
        self.failsafe = failsafe
        self.v_max_mps = float(v_max_mps)
        self.steerable = course_setpoint_rad is not None     # it holds a course setpoint: it can be steered blind
        target = float(course_setpoint_rad) if course_setpoint_rad is not None else float(course_rad)
        # the steered hypothesis (blind steering): (age s, position, course, airspeed) and what it flies toward
        self._wind = wind
        self._turn_limit_rps = float(turn_limit_rps)
        self._v_cmd = v_cmd
        self._steer_sp = target
        self._steer = (0.0, np.array(pos_m, dtype=float), float(course_rad), v_air)
        self._steer_turn_rad = 0.0          # course changes of the blind setpoints, summed
        self.blind_setpoints = 0
        self.straight = _fly(pos_m, course_rad, v_air, v_cmd, wind, turn_limit_rps, target, horizon_s, tau_s)
        self.rtl = []
        fs = failsafe.after_s
        if fs is not None and failsafe.rtl and failsafe.home_m is not None and fs < horizon_s:
            k = min(int(round(fs / STEP_S)), len(self.straight) - 1)
            d = self.straight[k] - self.straight[max(k - 1, 0)]
            theta0 = math.atan2(d[1], d[0]) if np.hypot(*d) > 0 else float(course_rad)
            # RTL flies at its cruise airspeed (the setpoint we sent is the best guess of it); which way it turns
            # for a home behind it is the autopilot's choice: both sides are predicted
            self.rtl = [_fly(self.straight[k], theta0, v_cmd, v_cmd, wind, turn_limit_rps,
                             tuple(map(float, failsafe.home_m)), horizon_s - fs, tau_s, first_turn=side)
                        for side in (1.0, -1.0)]

    def steered(self, age_s: float) -> tuple[np.ndarray, float, float]:
        """(position (2,), course rad, ground speed m/s) of the steered hypothesis after age_s silent seconds: the
        state the GCS steers blind on. Advances the hypothesis (ages only go forward)."""
        t0, p, theta, v_air = self._steer
        dt = float(age_s) - t0
        if dt > 1e-9:
            # _fly's law (course first order toward the setpoint within ±ū), on STEP_S steps and a remainder
            left = dt
            while left > 1e-9:
                h = min(STEP_S, left)
                err = (self._steer_sp - theta + math.pi) % (2 * math.pi) - math.pi
                rate = float(np.clip(err / self.tau_s, -self._turn_limit_rps, self._turn_limit_rps))
                p, theta, v_air = _advance(p, theta, v_air, err, rate, h, self._v_cmd, self._wind)
                left -= h
            self._steer = (t0 + dt, p, theta, v_air)
        _, p, theta, v_air = self._steer
        return p.copy(), theta, ground_speed_mps(v_air, theta, self._wind)

    def steer(self, age_s: float, course_setpoint_rad: float) -> None:
        """A blind setpoint was sent at age_s: the steered hypothesis flies toward it from now."""
        self.steered(age_s)
        change = abs((float(course_setpoint_rad) - self._steer_sp + math.pi) % (2 * math.pi) - math.pi)
        if change < 1e-9:
            return
        self._steer_turn_rad += change
        self._steer_sp = float(course_setpoint_rad)
        self.blind_setpoints += 1

    def steered_radius(self, age_s: float) -> float:
        """Uncertainty of the steered hypothesis (extra to r_c): the straight-on growth and transition, plus the
        roll-in and loop-time error of every blind course change (capped at a U-turn's worth: 2 rad)."""
        v = max(self._steer[3], self._v_cmd)
        return self._radius(age_s) + (ROLL_IN_S + TAU_TOL * self.tau_s) * v * min(self._steer_turn_rad, 2.0)

    def _radius(self, age_s: float) -> float:
        return self.growth_mps * age_s + self.transition_m * min(1.0, age_s / self.tau_s)

    def disc(self, age_s: float) -> tuple[np.ndarray, float]:
        """(centre (2,), extra radius m) after age_s silent seconds; the caller adds the aircraft's r_c. With blind
        setpoints sent, the smallest disc holding the held-course disc and the steered one."""
        c, r = self._held_disc(age_s)
        if self.blind_setpoints:
            centre, _, _ = self.steered(age_s)
            c, r = covering_disc(c, r, centre, self.steered_radius(age_s))
        # never worse than the blind bound: it cannot be farther than v_max·age from where it was last heard
        reach = self.v_max_mps * max(float(age_s), 0.0)
        if reach < r:
            return self.straight[0].copy(), reach
        return np.asarray(c, float), float(r)

    def _held_disc(self, age_s: float) -> tuple[np.ndarray, float]:
        """The held-course hypothesis: straight on its last setpoint, then its own failsafe."""
        age = max(float(age_s), 0.0)
        centre = _at(self.straight, age)
        radius = self._radius(age)
        fs = self.failsafe.after_s
        if fs is None or age <= fs:
            return centre, radius
        if not self.rtl:                       # failsafe with an unknown action or home: the blind bound from then
            return centre, radius + self.v_max_mps * (age - fs)
        c, r = centre, radius
        for grid in self.rtl:
            rtl_centre = _at(grid, age - fs)
            # the turn for home: the same roll-in and loop-time tolerance as the straight-on transition
            rtl_radius = (self._radius(fs) + (self.growth_mps + self.wind_mps) * (age - fs)
                          + self.rtl_transition_m * min(1.0, (age - fs) / self.tau_s))
            if np.allclose(rtl_centre, self.failsafe.home_m):
                rtl_radius += self.failsafe.loiter_radius_m
            c, r = covering_disc(c, r, rtl_centre, rtl_radius)
        return np.asarray(c, float), float(r)
