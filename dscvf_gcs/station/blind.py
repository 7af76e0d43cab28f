"""Silent aircraft (silent.py): the others keep out of a disc that covers the last course an aircraft was sent and its
own failsafe, and an aircraft the GCS was steering by heading is steered blind on its dead-reckoned hypothesis; on
resume its w is found again on its path (R11: its own w stays frozen meanwhile).

A mixin of GroundStation (loop.py): it uses the station's setup, link, live, memory, sysids, event and
_wind_vector."""
from __future__ import annotations

import math

import numpy as np

from dscvf_gcs.field.paths import lap_aligned, nearest_w
from dscvf_gcs.link.frame import geodetic_to_enu_m
from dscvf_gcs.mission.frame import heading_deg_to_course_rad
from dscvf_gcs.silent import Failsafe, SilentTrack
from dscvf_gcs.station.laws import HEADING_LOOP_TAU_S, compass_course_deg, heading_setpoint_rad
from dscvf_gcs.supervisor import State

RESUME_WINDOW_M = 150.0          # on resume after blind steering, w is looked for this far along the path either
                                 # side of the w it was steered on (a crossing path's other branch is not it)


class BlindSteeringMixin:
    """The discs of silent aircraft, blind steering, and the resume."""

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
        stays r_c: growing it with the hypothesis' uncertainty moves the level set of a γ latched before the loss,
        which can put an aircraft in a tower episode inside its own grown disc (test_gcs_sitl checks the steered
        state)."""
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
