"""The speed law (DSCVF.md section 5 assumes a constant speed; docs/design/decisions/speed-law-spacing.md): a ground-
speed target of the planned speed plus the spacing term, times the progress feed-forward outside episodes, held
by airspeed setpoints from the wind triangle plus a PI on the measured ground speed.

A mixin of GroundStation (loop.py): it uses the station's setup, link, live, n, path_index, _lap_sub, _workers and
event."""
from __future__ import annotations

import logging
import math

import numpy as np

from dscvf_gcs.mission.frame import wind_velocity_mps
from dscvf_gcs.station.engage import describe
from dscvf_gcs.station.phase import PhaseMap
from dscvf_gcs.station.laws import (
    GROUND_SPEED_FILTER_S,
    GROUND_SPEED_INT_MAX_MPS,
    GROUND_SPEED_KI_PS,
    GROUND_SPEED_KP,
    PROGRESS_COS_MIN,
    PROGRESS_RATIO_MAX,
    SPEED_MARGIN_MPS,
    SPEED_MIN_PERIOD_S,
    SPEED_RESEND_MPS,
    airspeed_for_ground_speed_mps,
    ground_speed_band_mps,
    planned_ground_speed_mps,
    spacing_ground_speed_mps,
)

log = logging.getLogger("dscvf_gcs.station")

PATH_COURSE_SAMPLES = 256     # tangent courses per path for the flyable ground-speed band
PHASE_WIND_TOL_MPS = 0.5      # the phase maps are rebuilt when the fleet's wind estimate moves by more


class SpeedHoldMixin:
    """Ground-speed targets and the airspeed setpoints that hold them."""

    def _ground_speed_targets(self, consensus, metres_per_w, w, tracks) -> np.ndarray:
        """The planned ground speed — the nearest one the path's courses can fly in the wind, or on a closed path
        where none can, the phase map's profile g(w) (phase.py) — plus the spacing term
        (laws.spacing_ground_speed_mps), whose lag is in metres per unit of the consensus' phase."""
        planned = np.empty(self.n)
        metres_per_c = np.asarray(metres_per_w, dtype=float).copy()
        maps = self._phase_maps(tracks)
        for k in range(len(self.setup.paths)):
            rows = np.flatnonzero(self.path_index == k)
            phase = maps[k]
            if phase is None:        # open path: its own courses' band, per aircraft
                for i in rows:
                    planned[i] = self._planned_ground_speed_mps(i, tracks[i])
                continue
            w_k = np.where(np.isfinite(w[rows]), w[rows], 0.0)
            planned[rows] = phase.ground_speed_mps(w_k)
            metres_per_c[rows] = metres_per_c[rows] / phase.ds_dw(w_k)
        return spacing_ground_speed_mps(planned, consensus, np.asarray(self._lap_sub.diagonal()).ravel(),
                                        metres_per_c)

    def _planned_ground_speed_mps(self, i: int, track) -> float:
        lv = self.live[i]
        lo, hi = lv.airspeed_min_mps + SPEED_MARGIN_MPS, lv.airspeed_max_mps - SPEED_MARGIN_MPS
        courses = self._path_courses_rad[self.path_index[i]]
        return planned_ground_speed_mps(self.setup.aircraft[i].airspeed_mps,
                                        ground_speed_band_mps(lo, hi, self._wind_vector(track), courses))

    def _phase_maps(self, tracks) -> list:
        """One PhaseMap per closed path (None for open ones), for the fleet's mean wind and the airspeed band every
        aircraft on that path can fly; rebuilt when the wind moves by more than PHASE_WIND_TOL_MPS."""
        wind = np.mean([self._wind_vector(tr) for tr in tracks], axis=0) if len(tracks) else np.zeros(2)
        cached = getattr(self, "_phase_cache", None)
        if cached is not None and np.linalg.norm(cached[0] - wind) <= PHASE_WIND_TOL_MPS:
            return cached[1]
        maps = []
        for k, path in enumerate(self.setup.paths):
            rows = np.flatnonzero(self.path_index == k)
            if path.period_w is None or len(rows) == 0:
                maps.append(None)
                continue
            lo = max(self.live[i].airspeed_min_mps for i in rows) + SPEED_MARGIN_MPS
            hi = min(self.live[i].airspeed_max_mps for i in rows) - SPEED_MARGIN_MPS
            planned = float(np.median([self.setup.aircraft[i].airspeed_mps for i in rows]))
            maps.append(PhaseMap(path, wind, lo, hi, planned))
        self._phase_cache = (wind, maps)
        return maps

    def _phase_of(self, w, tracks):
        """s(w) of every aircraft on its path's phase map (phase.py), or None when every map is the identity."""
        maps = self._phase_maps(tracks)
        if all(m is None or m.identity for m in maps):
            return None
        s = np.array(w, dtype=float)
        for k, phase in enumerate(maps):
            rows = np.flatnonzero((self.path_index == k) & np.isfinite(s))
            if phase is not None and len(rows):
                s[rows] = phase.s(s[rows])
        return s

    def _phase_consensus(self, w, laplacian, tracks):
        """c = −L(s(w) − w*) on the phase of each closed path (phase.py); None where every map is the identity
        (the field then takes the paper's c = −L(w − w*))."""
        s = self._phase_of(w, tracks)
        if s is None:
            return None
        s = np.where(np.isfinite(s), s, self.w_star)
        return -(laplacian @ (s - self.w_star))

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
        lv = self.live[i]
        if lv.t_now_s is None:
            return
        lo, hi = lv.airspeed_min_mps + SPEED_MARGIN_MPS, lv.airspeed_max_mps - SPEED_MARGIN_MPS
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
