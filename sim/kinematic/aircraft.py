"""A fixed-wing fleet at the level of the ground station's commands: airspeed V, heading ψ and bank φ per aircraft.

The autopilot is the rig's in structure (sim/rig/autopilot.py, docs/design/SITL_JSBSIM.md "Autopilot structure"),
its lags measured on the rig (`python -m sim.bench.step_response`, docs/design/decisions/kinematic-gcs-model.md):
- course setpoint (GUIDED_CHANGE_HEADING, course over ground): turn rate wrap(θ_sp − χ)/COURSE_TAU_S, bank demand
  atan(V·rate/g) within min(atan(a/g), φ_max); or the bank command itself (`control.command: bank`) within φ_max;
- the bank demand slews at ROLL_SLEW_DPS, and the bank follows it first order with ROLL_TAU_S (the roll-in lag);
- the airspeed follows its setpoint (within the profile's range) first order with AIRSPEED_TAU_S, its rate bounded
  by AIRSPEED_ACCEL_MPS2;
- a coordinated turn: ψ̇ = −g·tan φ / V (positive φ rolls right, MAVLink's sign; ψ, χ counter-clockwise from east);
- the ground velocity V·(cos ψ, sin ψ) + W in a constant wind W.
Vectorised over the fleet; deterministic (no turbulence). Airspeeds are true airspeeds (the rig's EAS/TAS
difference, ~1 % at the missions' altitudes, is left out).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dscvf_gcs.field.heading import wrap_angle
from dscvf_gcs.field.physics import G_MPS2
from dscvf_gcs.station.laws import HEADING_LOOP_TAU_S

# the rig's autopilot (sim/rig/autopilot.py; not imported: `dscvf-gcs validate --simulate` never loads the rig, and
# tests/test_kinematic_gcs.py checks these against it)
STEP_S = 1.0 / 40.0              # its navigation rate: the bank demand is recomputed at this step
ROLL_SLEW_DPS = 90.0             # its bank-demand slew
ROLL_SLEW_RPS = float(np.radians(ROLL_SLEW_DPS))
COURSE_TAU_S = HEADING_LOOP_TAU_S   # its GUIDED course loop, first order: the station's assumption, 2.5 s
ROLL_TAU_S = 0.215               # bank after the slewed demand, first order: fitted to the rig's bank steps
                                 # (63 % of a 30° step in 0.42 s: 0.33 s of slew plus this lag)
AIRSPEED_TAU_S = 0.95            # the rig's airspeed loop (throttle/pitch): first order ...
AIRSPEED_ACCEL_MPS2 = 2.2        # ... with its rate bounded (fitted to ±4 m/s steps about cruise)


@dataclass
class FixedWingFleet:
    """State of N aircraft, (N,) arrays (positions (N, 2), ENU metres)."""
    pos_m: np.ndarray
    heading_rad: np.ndarray          # ψ, CCW from east
    bank_rad: np.ndarray             # φ, positive rolls right
    airspeed_mps: np.ndarray
    roll_limit_rad: np.ndarray       # the autopilot's φ_max
    airspeed_min_mps: np.ndarray
    airspeed_max_mps: np.ndarray
    wind_enu_mps: np.ndarray         # (2,) constant air-mass velocity
    bank_demand_rad: np.ndarray = None   # the slewed demand
    roll_tau_s: float = ROLL_TAU_S
    roll_slew_rps: float = ROLL_SLEW_RPS
    course_tau_s: float = COURSE_TAU_S
    airspeed_tau_s: float = AIRSPEED_TAU_S
    airspeed_accel_mps2: float = AIRSPEED_ACCEL_MPS2

    def __post_init__(self):
        n = len(self.heading_rad)
        as_n = lambda x: np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy()  # noqa: E731
        self.pos_m = np.array(self.pos_m, dtype=float).reshape(n, 2)
        self.heading_rad, self.bank_rad, self.airspeed_mps = (as_n(x) for x in (self.heading_rad, self.bank_rad,
                                                                                 self.airspeed_mps))
        self.roll_limit_rad, self.airspeed_min_mps, self.airspeed_max_mps = (
            as_n(x) for x in (self.roll_limit_rad, self.airspeed_min_mps, self.airspeed_max_mps))
        self.wind_enu_mps = np.asarray(self.wind_enu_mps, dtype=float).reshape(2)
        self.bank_demand_rad = self.bank_rad.copy() if self.bank_demand_rad is None else as_n(self.bank_demand_rad)
        if not (self.roll_tau_s > 0 and self.airspeed_tau_s > 0 and self.course_tau_s > 0):
            raise ValueError("roll_tau_s, airspeed_tau_s and course_tau_s must be > 0 seconds")

    @property
    def n(self) -> int:
        return len(self.heading_rad)

    def ground_velocity_mps(self) -> np.ndarray:
        """(N, 2): V·(cos ψ, sin ψ) + W."""
        return self.airspeed_mps[:, None] * np.stack([np.cos(self.heading_rad), np.sin(self.heading_rad)],
                                                     axis=-1) + self.wind_enu_mps

    def course_rad(self) -> np.ndarray:
        v = self.ground_velocity_mps()
        return np.arctan2(v[:, 1], v[:, 0])

    def ground_speed_mps(self) -> np.ndarray:
        v = self.ground_velocity_mps()
        return np.hypot(v[:, 0], v[:, 1])

    def heading_rate_rps(self) -> np.ndarray:
        """ψ̇ of the coordinated turn at the current bank."""
        return -G_MPS2 * np.tan(self.bank_rad) / np.maximum(self.airspeed_mps, 1.0)

    def bank_demand_for_course(self, course_sp_rad, bank_limit_rad) -> np.ndarray:
        """The rig's GUIDED course hold: course error over ground → turn rate (1/COURSE_TAU_S) → bank."""
        rate = wrap_angle(np.asarray(course_sp_rad, dtype=float) - self.course_rad()) / self.course_tau_s
        bank = -np.arctan(self.airspeed_mps * rate / G_MPS2)          # a left (CCW) turn is a negative bank
        limit = np.minimum(np.asarray(bank_limit_rad, dtype=float), self.roll_limit_rad)
        return np.clip(bank, -limit, limit)

    def step(self, dt_s: float, bank_cmd_rad, airspeed_sp_mps) -> None:
        """Advance dt_s (at most STEP_S is sensible) with the bank demand and airspeed setpoint held."""
        demand = np.clip(np.asarray(bank_cmd_rad, dtype=float), -self.roll_limit_rad, self.roll_limit_rad)
        slew = self.roll_slew_rps * dt_s
        self.bank_demand_rad = self.bank_demand_rad + np.clip(demand - self.bank_demand_rad, -slew, slew)
        v_sp = np.clip(np.asarray(airspeed_sp_mps, dtype=float), self.airspeed_min_mps, self.airspeed_max_mps)
        accel = np.clip((v_sp - self.airspeed_mps) / self.airspeed_tau_s, -self.airspeed_accel_mps2,
                        self.airspeed_accel_mps2)
        # midpoint rule for the heading and position (the bank and airspeed change little in one step)
        bank_new = self.bank_rad + (self.bank_demand_rad - self.bank_rad) * (1.0 - np.exp(-dt_s / self.roll_tau_s))
        v_new = self.airspeed_mps + accel * dt_s
        bank_mid, v_mid = 0.5 * (self.bank_rad + bank_new), 0.5 * (self.airspeed_mps + v_new)
        psi_dot = -G_MPS2 * np.tan(bank_mid) / np.maximum(v_mid, 1.0)
        psi_mid = self.heading_rad + 0.5 * psi_dot * dt_s
        vel = v_mid[:, None] * np.stack([np.cos(psi_mid), np.sin(psi_mid)], axis=-1) + self.wind_enu_mps
        self.pos_m = self.pos_m + vel * dt_s
        self.heading_rad = wrap_angle(self.heading_rad + psi_dot * dt_s)
        self.bank_rad, self.airspeed_mps = bank_new, v_new
