"""The speed law's airspeed setpoints (DSCVF.md section 5 assumes a constant speed;
docs/design/decisions/speed-law-spacing.md): the ground-speed target (decide.py: the planned speed plus the spacing
term, times the progress feed-forward outside episodes) held by airspeed setpoints from the wind triangle plus a PI
on the measured ground speed (decide.ground_speed_hold), sent when they changed enough.

A mixin of GroundStation (loop.py): it uses the station's setup, link, live, sysids, _workers and event."""
from __future__ import annotations

import logging
import math

import numpy as np

from dscvf_gcs.mission.frame import wind_velocity_mps
from dscvf_gcs.station.decide import ground_speed_hold
from dscvf_gcs.station.engage import describe
from dscvf_gcs.station.laws import SPEED_MARGIN_MPS, SPEED_MIN_PERIOD_S, SPEED_RESEND_MPS

log = logging.getLogger("dscvf_gcs.station")


class SpeedHoldMixin:
    """Ground-speed targets and the airspeed setpoints that hold them."""

    def _schedule_speed(self, i: int, track, course_rad: float, ground_speed_mps: float,
                        target_mps: float) -> None:
        """Ground-speed hold: airspeed setpoints that keep the ground speed at target_mps (the planned airspeed
        plus the spacing term) — the wind triangle for the coming course, plus a PI on the measured ground speed
        for what the triangle misses (gusts, the wind estimate, EAS vs TAS)."""
        lv = self.live[i]
        if lv.t_now_s is None:
            return
        lo, hi = lv.airspeed_min_mps + SPEED_MARGIN_MPS, lv.airspeed_max_mps - SPEED_MARGIN_MPS
        v_raw = ground_speed_hold(lv.speed_hold, lv.t_now_s, target_mps, course_rad, ground_speed_mps,
                                  self._wind_vector(track), lo, hi)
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
                           result=describe(result))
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
