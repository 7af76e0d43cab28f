"""Per-vehicle command interface shared by the ArduPlane and PX4 dialects (AUTOPILOT_MAVLINK.md).

Every packet names its target_system / target_component explicitly. A sysid marked duplicate is never
steered; it is only handed back (HANDBACK_MODES: with two aircraft behind one sysid both may take it). Course
setpoints are re-sent on a change > ~1 deg or at 1 Hz (at most 5 Hz); their ACKs are tracked asynchronously:
rejections are counted and reported, UNSUPPORTED moves the vehicle down the fallback chain heading -> bank ->
DO_REPOSITION carrot (steering only: the hand-back never uses a reposition, release()).

The course rate limits run on `rate_clock`: "vehicle" (default) measures them on the vehicle's own clock
(time_boot_ms, or the caller's vehicle_time_s), so a sped-up SITL gets the command rate a real aircraft would
(ARCHITECTURE.md, Time); "wall" measures them on the GCS's monotonic clock. Either falls back to the wall clock
while the vehicle clock is unknown.
"""

import math
import time

from dscvf_gcs.field.heading import wrap_angle
from dscvf_gcs.link import mav
from dscvf_gcs.link.acks import AckResult
from dscvf_gcs.link.frame import offset_geodetic

mavlink = mav.mavlink

COURSE_RESEND_DEG = 1.0      # re-send a course that changed by more than this ...
COURSE_MIN_PERIOD_S = 0.2    # ... but at most at 5 Hz
COURSE_KEEPALIVE_S = 1.0     # and at least at 1 Hz
CARROT_PERIOD_S = 1.0        # DO_REPOSITION carrot refresh
CARROT_TURN_RADII = 3.0      # carrot distance ahead, in turning radii
CARROT_MIN_M = 100.0
HEADING_TAU_S = 2.5          # the autopilot's heading loop time constant (AUTOPILOT_MAVLINK.md), used by the
                             # bank fallback to turn a course error into a turn rate
BANK_CHECK_MIN_DEG = 10.0    # bank fallback judged ineffective if a >= 10 deg command ...
BANK_CHECK_S = 3.0           # ... gets < 30 % of it for 3 s
DEFAULT_SPEED_MPS = 20.0
REBOOT_BACK_S = 1.0          # the vehicle clock going back by more than this is a reboot (registry.py)
TIMEOUT_EVENT_PERIOD_S = 10.0   # lost ACKs of streamed setpoints: counted always, reported at most this often
FALLBACK_CHAIN = ("heading", "bank", "reposition")
HANDBACK_MODES = ("LOITER", "RTL")   # the hand-back: modes that fly on without this GCS (never GUIDED again)
RATE_CLOCKS = ("vehicle", "wall")
PARAM_TYPE_REAL32 = 9            # MAV_PARAM_TYPE_REAL32


class CommandRefused(RuntimeError):
    """Raised when a vehicle must not be commanded at all (not allowed, unknown autopilot)."""


def wrap_deg(angle_deg: float) -> float:
    return angle_deg % 360.0


def _finite(name: str, value: float, fix: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number (got {value!r}); {fix}")
    return value


class Commander:
    """Base: streams, parameters, mode, ACK plumbing, refusals. Dialects override the encodings."""

    dialect = "base"
    guided_mode = "GUIDED"
    supports_bank = True

    def __init__(self, link, sysid: int, rate_clock: str = "vehicle"):
        if rate_clock not in RATE_CLOCKS:
            raise ValueError(f"rate_clock {rate_clock!r} is not one of {RATE_CLOCKS}; use 'vehicle' (time_boot_ms) "
                             "or 'wall' (the GCS clock)")
        self._link = link
        self.sysid = sysid
        self.rate_clock = rate_clock
        self.commands_sent = 0
        self.commands_accepted = 0
        self.commands_rejected = 0
        self.commands_suppressed = 0
        self.acks_lost = 0
        self.steer_stage = FALLBACK_CHAIN[0]
        self._rates_hz: dict[str, float] = {}
        self._course_last = None          # (course_deg, accel, (vehicle s, wall s)) of the last send
        self._carrot_last = None
        self._bank_bad_since = None
        self._suppressed_reason = ""
        self._t0 = time.monotonic()
        self._timeout_event_s = -math.inf

    # -- helpers -----------------------------------------------------------------------------------------
    @property
    def track(self):
        return self._link.vehicle(self.sysid)

    @property
    def compid(self) -> int:
        return self.track.compid

    def _emit(self, event: str, **fields) -> None:
        self._link.emit(dict(event=event, sysid=self.sysid, **fields))

    def refusal(self) -> str:
        """Why this vehicle may not be commanded now ('' if it may)."""
        track = self.track
        if track.duplicate:
            return f"duplicate sysid ({track.duplicate_reason})"
        return ""

    def _refused(self, what: str) -> bool:
        reason = self.refusal()
        if reason:
            if reason != self._suppressed_reason:
                self._emit("command_refused", command=what, reason=reason)
            self._suppressed_reason = reason
            self.commands_suppressed += 1
            return True
        self._suppressed_reason = ""
        return False

    def _send(self, msg) -> bool:
        self.commands_sent += 1
        return self._link.send(self.sysid, msg)

    def command_long(self, command: int, params, confirmation: int = 0):
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        return mavlink.MAVLink_command_long_message(self.sysid, self.compid, command, confirmation, *p)

    def command_int(self, command: int, params4, x: int = 0, y: int = 0, z: float = 0.0,
                    frame: int = mav.MAV_FRAME_GLOBAL):
        p = [float(v) for v in params4] + [0.0] * (4 - len(params4))
        return mavlink.MAVLink_command_int_message(self.sysid, self.compid, frame, command, 0, 0, *p,
                                                   int(x), int(y), float(z))

    def _blocking(self, command: int, build, timeout_s: float, what: str, handback: bool = False) -> AckResult:
        """Submit with retries every ~1 s until timeout_s; wait for the ACK. handback: a hand-back request, sent
        even to a sysid marked duplicate."""
        if not handback and self._refused(what):
            return AckResult(command, None, 0, detail=f"refused: {self.refusal() or 'duplicate sysid'}")
        attempts = max(1, int(timeout_s / self._link.tracker_retry_s))

        def counted(confirmation):
            self.commands_sent += 1
            return build(confirmation)

        req = self._link.tracker.submit(self.sysid, command, counted, max_attempts=attempts)
        result = self._link.tracker.wait(req, timeout_s)
        self._count_result(result, what)
        return result

    def _count_result(self, result: AckResult, what: str, streamed: bool = False) -> None:
        if result.ok:
            self.commands_accepted += 1
        elif result.result is None:
            if result.detail in ("superseded", "cancelled"):
                return
            self.acks_lost += 1
            now = time.monotonic()
            if not streamed or now - self._timeout_event_s >= TIMEOUT_EVENT_PERIOD_S:
                self._timeout_event_s = now if streamed else self._timeout_event_s
                self._emit("command_timeout", command=what, attempts=result.attempts, detail=result.detail,
                           acks_lost=self.acks_lost)
        else:
            self._emit("command_rejected", command=what, result=result.result, result_name=result.result_name)
            self.commands_rejected += 1

    # -- streams and parameters --------------------------------------------------------------------------
    def request_streams(self, rates_hz: dict[str, float]) -> None:
        """SET_MESSAGE_INTERVAL for each message name (rate <= 0 turns it off); re-sent after a reconnect."""
        for name, rate in rates_hz.items():
            mav.message_id(name)
            _finite(f"rates_hz[{name!r}]", rate, "give a rate in Hz (0 or less turns the message off)")
        self._rates_hz.update({str(k).upper(): float(v) for k, v in rates_hz.items()})
        self.resend_streams()

    def resend_streams(self) -> None:
        if not self._rates_hz or self.refusal():
            return
        for name, rate in self._rates_hz.items():
            msg_id, interval_us = mav.message_id(name), (1e6 / rate if rate > 0 else -1)

            def build(confirmation, msg_id=msg_id, interval_us=interval_us):
                self.commands_sent += 1
                return self.command_long(mav.MAV_CMD_SET_MESSAGE_INTERVAL, [msg_id, interval_us], confirmation)

            self._link.tracker.submit(self.sysid, mav.MAV_CMD_SET_MESSAGE_INTERVAL, build, max_attempts=3,
                                      on_done=lambda r, n=name: self._count_result(r, f"SET_MESSAGE_INTERVAL {n}"))

    def read_params(self, names, timeout_s: float = 5.0) -> dict[str, float]:
        """PARAM_REQUEST_READ each name (re-asked every 0.5 s); returns the values received within timeout_s."""
        names = [str(n) for n in names]
        for name in names:
            if not 0 < len(name) <= 16:
                raise ValueError(f"parameter name {name!r} must have 1..16 characters")
        if self._refused("PARAM_REQUEST_READ"):
            return {}
        registry = self._link.registry
        with registry.changed:
            live = registry.track_locked(self.sysid)
            for name in names:
                live.params.pop(name, None)
        deadline = time.monotonic() + timeout_s
        while True:
            with registry.changed:
                missing = [n for n in names if n not in registry.track_locked(self.sysid).params]
            if not missing or time.monotonic() >= deadline:
                break
            for name in missing:
                self._send(mavlink.MAVLink_param_request_read_message(self.sysid, self.compid,
                                                                        name.encode(), -1))
            registry.wait_until(lambda: all(n in registry.track_locked(self.sysid).params for n in missing),  # noqa: B023
                                min(0.5, max(0.0, deadline - time.monotonic())))
        params = self.track.params
        got = {n: params[n] for n in names if n in params}
        if len(got) < len(names):
            self._emit("params_missing", names=[n for n in names if n not in got])
        return got

    def set_param(self, name: str, wire_value: float, timeout_s: float = 5.0,
                  param_type: int = PARAM_TYPE_REAL32) -> float | None:
        """PARAM_SET (re-sent every 0.5 s until a PARAM_VALUE answers), then the value read back with a fresh
        PARAM_REQUEST_READ; returns the value read back (as PARAM_VALUE carries it), None when none came within
        timeout_s. The caller compares it with what it set: a set not read back did not happen."""
        name = str(name)
        if not 0 < len(name) <= 16:
            raise ValueError(f"parameter name {name!r} must have 1..16 characters")
        value = _finite(f"PARAM_SET {name}", wire_value, "pass the parameter's value as a finite number")
        if self._refused("PARAM_SET"):
            return None
        registry = self._link.registry
        with registry.changed:
            live = registry.track_locked(self.sysid)
            live.params = {k: v for k, v in live.params.items() if k != name}     # copy-on-write (registry.py)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._send(mavlink.MAVLink_param_set_message(self.sysid, self.compid, name.encode(), value, param_type))
            if registry.wait_until(lambda: name in registry.track_locked(self.sysid).params,
                                   min(0.5, max(0.0, deadline - time.monotonic()))):
                break
        read = self.read_params([name], timeout_s=max(0.5, deadline - time.monotonic()))
        self._emit("param_set", name=name, value=value, read_back=read.get(name))
        return read.get(name)

    # -- modes -------------------------------------------------------------------------------------------
    def mode_request(self, mode: str) -> tuple[list[float], int]:
        """DO_SET_MODE params and the HEARTBEAT custom_mode that confirms it (dialect)."""
        raise NotImplementedError

    def set_mode(self, mode: str, timeout_s: float = 5.0) -> AckResult:
        """DO_SET_MODE, confirmed by COMMAND_ACK and by the vehicle's HEARTBEAT (within timeout_s)."""
        params, custom_mode = self.mode_request(mode)
        t_end = time.monotonic() + timeout_s
        result = self._blocking(mav.MAV_CMD_DO_SET_MODE,
                                lambda c: self.command_long(mav.MAV_CMD_DO_SET_MODE, params, c),
                                timeout_s, f"DO_SET_MODE {mode}", handback=mode in HANDBACK_MODES)
        if result.detail.startswith("refused"):
            return result
        registry = self._link.registry
        shows = lambda: registry.track_locked(self.sysid).custom_mode == custom_mode  # noqa: E731
        if result.ok or result.result is None:
            # a HEARTBEAT arrives at 1 Hz: allow at least 1.5 s for it even when the ACK took the whole timeout
            result.confirmed = registry.wait_until(shows, max(t_end - time.monotonic(), 1.5))
        result.ok = result.confirmed and result.result in (None, mav.MAV_RESULT_ACCEPTED)
        if result.ok and result.result is None:
            result.detail = "COMMAND_ACK lost; HEARTBEAT confirms the mode"
        elif result.result == mav.MAV_RESULT_ACCEPTED and not result.confirmed:
            result.detail = f"ACCEPTED but HEARTBEAT still shows {self.track.mode}"
        if result.ok:
            self._course_last = self._carrot_last = None
        self._emit("mode_set", mode=mode, ok=result.ok, result=result.result, detail=result.detail)
        return result

    def release(self, timeout_s: float = 5.0) -> AckResult:
        """Hand the aircraft back: LOITER, else RTL (HANDBACK_MODES) - never a command that needs GUIDED (a
        DO_REPOSITION would put it back in GUIDED, flying a setpoint nobody refreshes)."""
        result = self.set_mode(HANDBACK_MODES[0], timeout_s)
        if result.ok:
            return result
        fallback = self.set_mode(HANDBACK_MODES[1], timeout_s)
        if not fallback.ok:
            fallback.detail = f"LOITER: {result.detail or result.result_name}; RTL: {fallback.detail}"
        return fallback

    # -- steering ----------------------------------------------------------------------------------------
    @property
    def held_course_deg(self) -> float | None:
        """The course setpoint the autopilot holds now (deg clockwise from north): the last GUIDED_CHANGE_HEADING
        sent, which never times out; None when steering by bank or carrot, or before the first one."""
        if self.steer_stage != "heading" or self._course_last is None:
            return None
        return float(self._course_last[0])

    def _mode_allows_steering(self) -> bool:
        return self.track.mode == self.guided_mode

    def send_course(self, course_deg_cw_from_north: float, lateral_accel_mps2: float,
                    vehicle_time_s: float | None = None) -> None:
        """Course setpoint (deg clockwise from north) with the lateral acceleration limit g*tan(phi_max).

        Call it as often as you like: it is sent when due (change > 1 deg at most 5 Hz, else 1 Hz keep-alive,
        on `rate_clock`). vehicle_time_s: the caller's estimate of the vehicle's clock now (e.g. time_boot_ms
        plus the telemetry age); default: the latest time_boot_ms."""
        course = wrap_deg(_finite("course_deg_cw_from_north", course_deg_cw_from_north,
                                  "pass the desired course in degrees clockwise from north"))
        accel = _finite("lateral_accel_mps2", lateral_accel_mps2, "pass g*tan(roll limit) in m/s^2")
        if accel <= 0:
            raise ValueError(f"lateral_accel_mps2 must be > 0 (got {accel}); pass g*tan(roll limit) in m/s^2")
        if self._refused("course"):
            return
        if not self._mode_allows_steering():
            self.commands_suppressed += 1
            return
        stamp = self._stamp(self.track, vehicle_time_s)
        if self.steer_stage == "heading":
            self._course_heading(course, accel, stamp)
        elif self.steer_stage == "bank":
            self._course_bank(course, accel)
        elif self.steer_stage == "reposition":
            self._course_carrot(course, accel, stamp)
        else:
            self.commands_suppressed += 1

    def _stamp(self, track, vehicle_time_s: float | None = None) -> tuple[float | None, float]:
        """(vehicle clock s or None, wall monotonic s) of now: the caller's vehicle time, else time_boot_ms."""
        if vehicle_time_s is not None and math.isfinite(vehicle_time_s):
            vehicle_s = float(vehicle_time_s)
        else:
            vehicle_s = track.time_boot_ms * 1e-3 if track.time_boot_ms is not None else None
        return vehicle_s, time.monotonic()

    def _course_due(self, last, course: float, accel: float, min_period_s: float, keepalive_s: float,
                    stamp: tuple[float | None, float]) -> bool:
        if last is None:
            return True
        last_course, last_accel, (last_vehicle_s, last_wall_s) = last
        vehicle_s, wall_s = stamp
        age_s = wall_s - last_wall_s
        if self.rate_clock == "vehicle" and vehicle_s is not None and last_vehicle_s is not None:
            age_s = vehicle_s - last_vehicle_s
            if age_s < -REBOOT_BACK_S:     # reboot: the vehicle clock started again
                return True
            age_s = max(age_s, 0.0)        # a caller's estimate of "now" (time_boot_ms + latency) may step back
                                           # a little: that is no reason to send at once
        change_deg = abs((course - last_course + 180.0) % 360.0 - 180.0)
        changed = change_deg > COURSE_RESEND_DEG or abs(accel - last_accel) > 0.05 * last_accel
        wall_age_s = wall_s - last_wall_s   # the keep-alive also holds in wall time (a frozen vehicle clock)
        return age_s >= keepalive_s or wall_age_s >= keepalive_s or (changed and age_s >= min_period_s - 1e-6)

    def _course_heading(self, course: float, accel: float, stamp) -> None:
        if not self._course_due(self._course_last, course, accel, COURSE_MIN_PERIOD_S, COURSE_KEEPALIVE_S, stamp):
            return
        self._course_last = (course, accel, stamp)
        msg = self.heading_message(course, accel)

        def build(confirmation):
            self.commands_sent += 1
            return msg

        self._link.tracker.submit(self.sysid, mav.MAV_CMD_GUIDED_CHANGE_HEADING, build, max_attempts=2,
                                  on_done=self._on_heading_ack, supersede=True)

    def heading_message(self, course_deg: float, accel_mps2: float):
        """GUIDED_CHANGE_HEADING: param1 0 = course over ground, param2 deg in [0, 360), param3 m/s^2."""
        return self.command_int(mav.MAV_CMD_GUIDED_CHANGE_HEADING, [0, course_deg, accel_mps2, 0])

    def _on_heading_ack(self, result: AckResult) -> None:
        self._count_result(result, "GUIDED_CHANGE_HEADING", streamed=True)
        if result.result == mav.MAV_RESULT_UNSUPPORTED:
            self._fall_back("GUIDED_CHANGE_HEADING is UNSUPPORTED")

    def _fall_back(self, reason: str) -> None:
        stages = [s for s in FALLBACK_CHAIN if s != "bank" or self.supports_bank]
        old = self.steer_stage
        idx = stages.index(old) + 1 if old in stages else len(stages)
        new = stages[idx] if idx < len(stages) else "none"
        self._emit("command_fallback", old=old, new=new, reason=reason)
        self._course_last = self._carrot_last = self._bank_bad_since = None
        self.steer_stage = new

    def _course_bank(self, course: float, accel: float) -> None:
        """Bank fallback: course error -> turn rate (first-order heading loop) -> bank, clamped (Beard ch. 6)."""
        track = self.track
        speed = track.groundspeed_mps if math.isfinite(track.groundspeed_mps) else DEFAULT_SPEED_MPS
        course_now_cw = math.pi / 2 - track.course_rad_enu if math.isfinite(track.course_rad_enu) else None
        if course_now_cw is None:
            roll = 0.0
        else:
            error_rad = float(wrap_angle(math.radians(course) - course_now_cw))
            roll = math.atan(speed * (error_rad / HEADING_TAU_S) / mav.GRAVITY_MPS2)
        roll_max = math.atan(accel / mav.GRAVITY_MPS2)
        roll = max(-roll_max, min(roll_max, roll))
        self.send_bank(roll)
        self._check_bank_effective(roll, track)

    def _check_bank_effective(self, roll_cmd: float, track) -> None:
        now = time.monotonic()
        measured = track.roll_rad
        bad = (abs(roll_cmd) >= math.radians(BANK_CHECK_MIN_DEG) and math.isfinite(measured)
               and measured * math.copysign(1.0, roll_cmd) < 0.3 * abs(roll_cmd))
        if not bad:
            self._bank_bad_since = None
        elif self._bank_bad_since is None:
            self._bank_bad_since = now
        elif now - self._bank_bad_since >= BANK_CHECK_S:
            self._fall_back(f"bank setpoints not followed for {BANK_CHECK_S:.0f} s")

    def _course_carrot(self, course: float, accel: float, stamp) -> None:
        if not self._course_due(self._carrot_last, course, accel, CARROT_PERIOD_S, CARROT_PERIOD_S, stamp):
            return
        track = self.track
        if not track.has_position:
            return
        self._carrot_last = (course, accel, stamp)
        speed = max(track.groundspeed_mps if math.isfinite(track.groundspeed_mps) else 0.0, DEFAULT_SPEED_MPS)
        radius_m = speed ** 2 / accel
        dist_m = max(CARROT_TURN_RADII * radius_m, CARROT_MIN_M)
        lat, lon = offset_geodetic(track.lat_deg, track.lon_deg, track.alt_amsl_m,
                                   dist_m * math.sin(math.radians(course)), dist_m * math.cos(math.radians(course)))
        msg = self.reposition_message(lat, lon, radius_m, track.alt_rel_m)

        def build(confirmation):
            self.commands_sent += 1
            return msg

        self._link.tracker.submit(self.sysid, mav.MAV_CMD_DO_REPOSITION, build, max_attempts=2,
                                  on_done=self._on_carrot_ack, supersede=True)

    def _on_carrot_ack(self, result: AckResult) -> None:
        self._count_result(result, "DO_REPOSITION", streamed=True)
        if result.result == mav.MAV_RESULT_UNSUPPORTED:
            self._fall_back("DO_REPOSITION is UNSUPPORTED")

    def reposition_message(self, lat_deg: float, lon_deg: float, radius_m: float, alt_rel_m: float):
        """DO_REPOSITION (COMMAND_INT): param2 bit 0 = switch to GUIDED, param3 loiter radius, x/y degE7."""
        alt = alt_rel_m if math.isfinite(alt_rel_m) else 0.0
        return self.command_int(mav.MAV_CMD_DO_REPOSITION, [-1, 1, radius_m, 0], round(lat_deg * 1e7),
                                round(lon_deg * 1e7), alt, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)

    def send_bank(self, roll_rad: float) -> None:
        """SET_ATTITUDE_TARGET roll only (type_mask 0xC6; pitch and throttle stay with the autopilot)."""
        roll = _finite("roll_rad", roll_rad, "pass the bank angle in radians (positive = right wing down)")
        if abs(roll) >= math.pi / 2:
            raise ValueError(f"roll_rad {roll:.3f} must be within ±pi/2; clamp to the aircraft's roll limit")
        if self._refused("bank") or not self._mode_allows_steering():
            return
        q = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]
        time_ms = int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF
        self._send(mavlink.MAVLink_set_attitude_target_message(time_ms, self.sysid, self.compid, 0xC6, q,
                                                               0.0, 0.0, 0.0, 0.0))

    def reposition(self, lat_deg: float, lon_deg: float, radius_m: float, timeout_s: float = 5.0) -> AckResult:
        lat = _finite("lat_deg", lat_deg, "pass a latitude in degrees")
        lon = _finite("lon_deg", lon_deg, "pass a longitude in degrees")
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError(f"lat_deg/lon_deg ({lat}, {lon}) outside ±90/±180")
        msg = self.reposition_message(lat, lon, float(radius_m), self.track.alt_rel_m)
        return self._blocking(mav.MAV_CMD_DO_REPOSITION, lambda c: msg, timeout_s, "DO_REPOSITION")

    def set_airspeed(self, airspeed_mps: float, timeout_s: float = 3.0) -> AckResult:
        raise NotImplementedError

    def set_altitude(self, alt_rel_m: float, timeout_s: float = 3.0) -> AckResult:
        raise NotImplementedError
