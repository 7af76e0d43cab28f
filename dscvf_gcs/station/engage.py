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
from dscvf_gcs.station import audit
from dscvf_gcs.station.laws import (
    ENGAGE_LEAD_S,
    G_MPS2,
    JOIN_COURSE_MAX_DEG,
    SPEED_MARGIN_MPS,
    autopilot_bank_cap_deg,
    engage_clearance_m,
    turn_limit_rps,
    wrap_pi,
)
from dscvf_gcs.station.setup import recover_time_s
from dscvf_gcs.supervisor import GUIDED, GUIDED_MODES, State

log = logging.getLogger("dscvf_gcs.station")

FAILSAFE_PARAMS = ["FS_GCS_ENABL", "FS_LONG_TIMEOUT", "FS_LONG_ACTN", "RTL_RADIUS", "WP_LOITER_RAD"]
RELEASE_WAIT_WALL_S = 20.0       # the hand-back waits at most this long (2 LOITER attempts + a DO_REPOSITION)
PARAM_READ_WALL_S = 5.0          # parameters not read within this are missing: the aircraft is unaudited
PX4_PARAM_TYPE_INT32 = 6         # MAV_PARAM_TYPE_INT32 (PX4's failsafe parameters)


AUTOPILOT_LIMIT_PARAMS = {"ardupilot": ("ROLL_LIMIT_DEG", "AIRSPEED_MIN", "AIRSPEED_CRUISE", "AIRSPEED_MAX"),
                          "px4": ("FW_R_LIM", "FW_AIRSPD_MIN", "FW_AIRSPD_TRIM", "FW_AIRSPD_MAX")}


def autopilot_limits(a, params: dict, dialect: str) -> str:
    """A profile with limits_from_autopilot (aircraft/plane.yaml): the autopilot's bank limit and airspeeds replace
    the profile's defaults in `a` (AircraftSetup) when all four were read and are ordered; returns the source,
    "autopilot" or "profile defaults (...)". The audit, the turning radius (R1) and the speed law then use them;
    WP_LOITER_RAD is read and recorded with them (the "limits" event)."""
    names = AUTOPILOT_LIMIT_PARAMS.get(dialect, AUTOPILOT_LIMIT_PARAMS["ardupilot"])
    values = [params.get(n) for n in names]
    if any(v is None or not math.isfinite(float(v)) for v in values):
        return f"profile defaults ({', '.join(n for n, v in zip(names, values) if v is None)} not read)"
    roll, lo, cruise, hi = (float(v) for v in values)
    if not (0 < roll < 90 and 0 < lo <= cruise <= hi):
        return f"profile defaults ({'/'.join(names)} = {roll:g}/{lo:g}/{cruise:g}/{hi:g} are not ordered)"
    a.roll_limit_deg, a.min_airspeed_mps, a.airspeed_mps, a.max_airspeed_mps = roll, lo, cruise, hi
    return "autopilot"


class EngagementMixin:
    """Preparation, engagement and hand-back of the mission's aircraft."""

    # the preflight audit's options (set by station/flight.py before prepare) and results
    set_failsafe = False         # --set-failsafe: set FS_GCS_ENABL 1 and an RTL long action where they fail
    no_failsafe_ok = False       # --no-failsafe-ok: engage despite failsafe refusals, with a warning
    audit_sink = None            # called with the station whenever the audit table changes (audit.json)

    @property
    def audits(self) -> dict:
        if "_audits" not in self.__dict__:
            self._audits = {}
        return self._audits

    # -- vehicle preparation -------------------------------------------------------------------------------------
    def prepare(self, wait_wall_s: float = 60.0) -> set[int]:
        """Wait for the mission's vehicles, request streams, read the turning-radius parameters."""
        own = set(self.own_sysids)            # a shard's own aircraft (the others are on other links)
        seen = self.link.wait_for_vehicles(own, wait_wall_s)
        missing = sorted(own - set(seen))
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
                cmd = self.link.commander(sysid)
                # WIND is ArduPilot's (PX4 has none: its interval request FAILS; the mission's wind stands in)
                cmd.request_streams(streams if cmd.dialect == "ardupilot" else
                                    {k: v for k, v in streams.items() if k != "WIND"})
                usable.add(sysid)
            except Exception as exc:    # e.g. an unsupported autopilot: that aircraft is left alone, not the fleet
                self.event("vehicle_refused", sysid=sysid, reason=f"{type(exc).__name__}: {exc}")
        futures = {s: self._workers.submit(self._read_limits, i, s) for i, s in enumerate(self.sysids)
                   if s in usable}
        for f in futures.values():
            f.result()
        self._audit_written()
        return set(seen)

    def _read_limits(self, i: int, sysid: int) -> None:
        names = ["ROLL_LIMIT_DEG", "AIRSPEED_CRUISE", "AIRSPEED_MIN", "AIRSPEED_MAX", "WP_LOITER_RAD"]
        cmd = self.link.commander(sysid)
        dialect = getattr(cmd, "dialect", "")
        if dialect == "ardupilot":
            names += FAILSAFE_PARAMS          # what it does on its own if it stops hearing us (silent.py)
        names += [n for n in AUTOPILOT_LIMIT_PARAMS.get(dialect, ()) if n not in names]
        names += [n for n in audit.params_to_read(dialect) if n not in names]    # one read: one timeout at most
        try:
            params = cmd.read_params(names, timeout_s=PARAM_READ_WALL_S)
        except Exception as exc:  # a vehicle that does not answer keeps the profile's limits (and is unaudited)
            params = {}
            log.warning("sysid %s: parameter read failed: %s", sysid, exc)
        a = self.setup.aircraft[i]
        source = autopilot_limits(a, params, dialect) if a.limits_from_autopilot else "profile"
        self._audit_one(i, sysid, cmd, dialect, params)
        params = {**params, **self.audits[sysid].params}     # decoded, and what --set-failsafe read back
        self.live[i].failsafe_params = {k: float(params[k]) for k in FAILSAFE_PARAMS if k in params}
        profile_deg = a.roll_limit_deg
        ap_deg = params.get("FW_R_LIM" if dialect == "px4" else "ROLL_LIMIT_DEG")
        roll_deg = min(profile_deg, float(ap_deg)) if ap_deg and ap_deg > 0 else profile_deg
        self.live[i].roll_limit_deg = roll_deg
        # the speed law stays inside the autopilot's airspeed range too: a setpoint outside it FAILS
        lo_name, hi_name = ("FW_AIRSPD_MIN", "FW_AIRSPD_MAX") if dialect == "px4" else ("AIRSPEED_MIN", "AIRSPEED_MAX")
        ap_lo, ap_hi = params.get(lo_name), params.get(hi_name)
        lo = max(a.min_airspeed_mps, float(ap_lo)) if ap_lo and 0 < ap_lo < a.max_airspeed_mps else a.min_airspeed_mps
        hi = min(a.max_airspeed_mps, float(ap_hi)) if ap_hi and ap_hi > lo else a.max_airspeed_mps
        self.live[i].airspeed_min_mps, self.live[i].airspeed_max_mps = lo, hi
        # the heading loop's bank cap: inside the roll limit by the autopilot's overshoot, never below the field's ū
        cap_deg = float(autopilot_bank_cap_deg(roll_deg, hi, self.setup.wind_speed_mps))
        self.live[i].lateral_accel_mps2 = G_MPS2 * math.tan(math.radians(cap_deg))
        if source == "autopilot":           # T_recover is one full turn at the autopilot's limits (setup.py)
            self.metrics.recover_time_s[i] = recover_time_s(self.setup)[i]
            self.supervisor.aircraft[sysid].min_airspeed_mps = a.min_airspeed_mps   # the engage gate's too
        self.event("limits", sysid=sysid, roll_limit_deg=roll_deg, profile_roll_limit_deg=profile_deg,
                   heading_bank_cap_deg=round(cap_deg, 2),
                   airspeed_range_mps=[self.live[i].airspeed_min_mps, self.live[i].airspeed_max_mps],
                   airspeed_mps=a.airspeed_mps, limits_source=source,
                   autopilot_params={k: float(v) for k, v in params.items()})

    # -- the preflight audit (station/audit.py; AUTOPILOT_MAVLINK.md "The preflight audit") --------------------
    def _audit_inputs(self, i: int, sysid: int) -> audit.AuditInputs:
        a = self.setup.aircraft[i]
        track = self._snapshot(sysid)
        kappa = float(self.setup.paths[a.path_index].max_curvature_1pm())
        limits = self.supervisor.limits
        return audit.AuditInputs(
            roll_limit_deg=a.roll_limit_deg, airspeed_mps=a.airspeed_mps,
            speed_law_min_mps=a.min_airspeed_mps + SPEED_MARGIN_MPS,
            speed_law_max_mps=a.max_airspeed_mps - SPEED_MARGIN_MPS, wind_speed_mps=self.setup.wind_speed_mps,
            path_radius_min_m=math.inf if kappa <= 0 else 1.0 / kappa,
            alt_target_above_home_m=a.altitude_m + self._home_offset_m(track),
            home_known=track is not None and track.home is not None, alt_floor_m=limits.min_alt_rel_m,
            stale_release_s=limits.release_stale_after_s, max_airspeed_mps=a.max_airspeed_mps,
            alt_rel_now_m=float(getattr(track, "alt_rel_m", math.nan)) if track is not None else math.nan)

    def _audit_one(self, i: int, sysid: int, cmd, dialect: str, raw: dict) -> audit.AircraftAudit:
        """Audit one aircraft from the parameters read; with set_failsafe set the failsafe parameters that are not
        on with RTL and audit again on the values read back; refuse it in the supervisor when a refusal blocks."""
        inputs = self._audit_inputs(i, sysid)
        row = audit.audit_aircraft(sysid, dialect, raw, inputs)
        targets = audit.failsafe_targets(row) if self.set_failsafe else {}
        if targets:
            changed = {}
            for name, value in targets.items():
                old = row.params.get(name)
                wire = audit.px4_int_wire(value) if dialect == "px4" else value
                try:
                    back = cmd.set_param(name, wire, timeout_s=PARAM_READ_WALL_S,
                                         **({"param_type": PX4_PARAM_TYPE_INT32} if dialect == "px4" else {}))
                except Exception as exc:     # a link that cannot carry it: not set, and so a refusal
                    log.warning("sysid %s: PARAM_SET %s failed: %s", sysid, name, exc)
                    back = None
                got = None if back is None else audit.decode_params(dialect, {name: back})[name]
                ok = got is not None and abs(got - value) < 0.5
                changed[name] = {"old": old, "new": value, "read_back": got, "ok": ok}
                if got is not None:
                    raw = {**raw, name: back}
                self.event("failsafe_set", sysid=sysid, param=name, old=old, new=value, read_back=got, ok=ok)
            row = audit.audit_aircraft(sysid, dialect, raw, inputs)
            row.failsafe_set = changed
        blocking = row.blocking(self.no_failsafe_ok)
        row.overridden = bool(row.refusals()) and not blocking
        self.audits[sysid] = row
        self.event("audit", sysid=sysid, verdict=row.verdict(self.no_failsafe_ok),
                   checks={k: [c.value, c.verdict] for k, c in row.checks.items()},
                   messages=[c.message for c in row.refusals() + row.warnings() if c.message])
        if blocking:
            text = "; ".join(c.message for c in blocking)
            log.error("sysid %s not engaged (preflight audit): %s", sysid, text)
            self.supervisor.refuse(sysid, text)
        elif row.overridden:
            text = "; ".join(c.message for c in row.refusals())
            log.warning("sysid %s: engaged despite the preflight audit (--no-failsafe-ok): %s", sysid, text)
            self.event("failsafe_override", sysid=sysid, messages=[c.message for c in row.refusals()])
        return row

    def _audit_written(self) -> None:
        if self.audit_sink is not None:
            try:
                self.audit_sink(self)
            except Exception as exc:     # the audit's record must not stop the flight: the events have it too
                log.error("audit not recorded: %s: %s", type(exc).__name__, exc)

    def audit_report(self) -> dict:
        """audit.json: the options, the columns and one row per aircraft audited (mission order)."""
        return {"gcs_sysid": audit.GCS_SYSID, "set_failsafe": bool(self.set_failsafe),
                "no_failsafe_ok": bool(self.no_failsafe_ok), "columns": list(audit.COLUMNS),
                "aircraft": [self.audits[s].as_dict(self.no_failsafe_ok) for s in self.sysids if s in self.audits],
                "not_audited": [s for s in self.sysids if s not in self.audits]}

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
        if sysid not in self.audits:      # heard after the preparation: audited before its first engagement
            try:
                self._read_limits(i, sysid)
            except Exception as exc:
                self.audits[sysid] = audit.unheard_audit(sysid)
                self.supervisor.refuse(sysid, f"audit failed: {type(exc).__name__}: {exc}")
            self._audit_written()
            if self.audits[sysid].blocking(self.no_failsafe_ok):
                return
        guided_mode = heartbeat_wall_s = None
        try:
            cmd = self.link.commander(sysid)
            result = cmd.set_mode(GUIDED, timeout_s=5.0)
            guided_mode = getattr(cmd, "guided_mode", GUIDED)   # the dialect's name for it (PX4: the one it took)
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
            if track is not None and track.mode in GUIDED_MODES:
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
