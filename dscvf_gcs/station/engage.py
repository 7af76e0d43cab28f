"""Engagement and hand-back (AUTOPILOT_MAVLINK.md "Failsafes and the hand-back"): the vehicles' preparation, the
engage gate, the GUIDED transaction, and the confirmed LOITER hand-back of every aircraft the GCS is responsible for.

A mixin of GroundStation (loop.py): it uses the station's setup, link, supervisor, live, event, _workers,
_snapshot, _wind_speed and static_radius_m."""
from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from dscvf_gcs.field.paths import nearest_w
from dscvf_gcs.station.laws import (
    ENGAGE_LEAD_S,
    G_MPS2,
    JOIN_COURSE_MAX_DEG,
    engage_clearance_m,
    turn_limit_rps,
    wrap_pi,
)
from dscvf_gcs.supervisor import GUIDED, State

log = logging.getLogger("dscvf_gcs.station")

FAILSAFE_PARAMS = ["FS_GCS_ENABL", "FS_LONG_TIMEOUT", "FS_LONG_ACTN", "RTL_RADIUS", "WP_LOITER_RAD"]
RELEASE_WAIT_WALL_S = 20.0       # the hand-back waits at most this long (2 LOITER attempts + a DO_REPOSITION)


class EngagementMixin:
    """Preparation, engagement and hand-back of the mission's aircraft."""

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

    def _engage_holds(self, known, pos, course, speed, airspeed, tracks, states_before) -> list[str]:
        """Engage gate: an aircraft is taken over only while one of its limit circles (section 2) still clears
        every tower's repulsive disc by ENGAGE_LEAD_S of flight - the GUIDED switch and the first setpoint take
        that long - so the field's trigger fires with its whole margin. An aircraft the autopilot loiters toward a
        tower is engaged on the far side of its loiter instead (docs/design/decisions/engage-gate.md)."""
        holds = [""] * self.n
        waiting = [i for i in range(self.n) if known[i] and states_before[i] is State.WAITING]
        # join with the traffic: an aircraft flying against its path's direction turns up to 180° after the
        # take-over, sweeping both limit circles - at a tower's trigger range the latched γ then sends it round the
        # wrong side (decisions/engage-gate.md).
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
            ok, detail = bool(result), describe(result)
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
                self.event("setpoints", sysid=sysid, alt_rel_m=round(alt_rel, 2), altitude=describe(r_alt),
                           airspeed_mps=a.airspeed_mps, airspeed=describe(r_spd))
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
                ok, detail = bool(result), describe(result)
            except Exception as exc:
                ok, detail = False, f"{type(exc).__name__}: {exc}"
            if ok:
                break
        track = self._snapshot(sysid)
        self.supervisor.release_result(sysid, ok, detail, track.mode if track is not None else None)


def describe(result) -> str:
    if result is None:
        return "none"
    name = getattr(result, "result_name", None)
    detail = getattr(result, "detail", "")
    ok = bool(result)
    return f"{'ok' if ok else 'not ok'} {name or ''} {detail}".strip()
