"""Stand-ins shared by the unit tests (plain classes and helpers; the fixtures that use them are in conftest.py).

- FakeTrack, FakeCommander, FakeLink: the link a GroundStation (dscvf_gcs.station.loop) sees, with the aircraft of
  missions/loiter.yaml flying their circle at w*; engage_all steps a station until every aircraft is engaged.
- FakePlane: a small scripted ArduPlane-like vehicle (allowed for the unit tests of one module). It speaks MAVLink
  through pymavlink's own mavutil connection over real loopback UDP, answers commands with scripted COMMAND_ACK
  results, flies a unicycle whose course follows GUIDED_CHANGE_HEADING, and can be told to drop ACKs.
- wait_for: poll a predicate until it holds or a timeout passes.
"""
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dscvf_gcs.link import mav  # sets MAVLINK20 before pymavlink is imported
from dscvf_gcs.supervisor import State
from pymavlink import mavutil

LOITER_MISSION = Path(__file__).resolve().parents[1] / "missions" / "loiter.yaml"


# ------------------------------------------------------------------------------------------------ the station's link
@dataclass
class FakeTrack:
    sysid: int
    east_m: float
    north_m: float
    course_rad_enu: float
    mode: str = "LOITER"
    custom_mode: int = 12
    armed: bool = True
    alt_rel_m: float = 100.0
    airspeed_mps: float = 22.0
    vn_mps: float = 0.0
    ve_mps: float = 0.0
    roll_rad: float = 0.0
    time_boot_ms: int = 10_000
    last_position_wall_s: float = field(default_factory=time.time)
    duplicate: bool = False
    duplicate_reason: str = ""
    wind: tuple | None = None
    home: tuple | None = None
    has_position: bool = True

    def enu_m(self, _frame):
        return self.east_m, self.north_m, 100.0


class FakeCommander:
    def __init__(self, link, sysid):
        self.airspeeds = []
        self.link, self.sysid = link, sysid
        self.courses, self.banks, self.modes, self.vehicle_times_s = [], [], [], []
        self.commands_sent = self.commands_rejected = 0

    def request_streams(self, rates_hz):
        pass

    dialect = "ardupilot"
    # the rig's defaults (sim/rig/autopilot.py default_params): they pass the preflight audit (station/audit.py)
    params = {"ROLL_LIMIT_DEG": 35.0,            # stricter than the profile's 40°
              "FS_GCS_ENABL": 1.0, "FS_LONG_ACTN": 1.0, "FS_LONG_TIMEOUT": 5.0, "MAV_GCS_SYSID": 255.0,
              "MAV_OPTIONS": 0.0, "FENCE_ENABLE": 0.0, "AIRSPEED_MIN": 17.0, "AIRSPEED_MAX": 30.0}

    def read_params(self, names, timeout_s):
        return {n: v for n, v in self.params.items() if n in names}

    def set_mode(self, mode, timeout_s=5.0):
        self.modes.append(mode)
        self.link.tracks[self.sysid].mode = mode
        return True

    def release(self, timeout_s=5.0):
        return self.set_mode("LOITER", timeout_s)

    def set_altitude(self, alt_rel_m, timeout_s=3.0):
        return True

    def set_airspeed(self, airspeed_mps, timeout_s=3.0):
        self.airspeeds.append(airspeed_mps)
        return True

    def send_course(self, course_deg, accel_mps2, vehicle_time_s=None):
        self.commands_sent += 1
        self.courses.append((course_deg, accel_mps2))
        self.vehicle_times_s.append(vehicle_time_s)

    def send_bank(self, roll_rad):
        self.commands_sent += 1
        self.banks.append(roll_rad)

    @property
    def held_course_deg(self):
        return self.courses[-1][0] if self.courses else None


class FakeLink:
    """Aircraft flying the loiter circle at their w*, ageing clocks by `advance`."""

    def __init__(self, setup):
        self.tracks = {}
        for a in setup.aircraft:
            w = a.w_star
            pos = setup.paths[0].f(np.array(w))
            tangent = setup.paths[0].df(np.array(w))
            course = math.atan2(tangent[1], tangent[0])
            self.tracks[a.sysid] = FakeTrack(a.sysid, float(pos[0]), float(pos[1]), course,
                                             vn_mps=22.0 * math.sin(course), ve_mps=22.0 * math.cos(course))
        self.commanders = {s: FakeCommander(self, s) for s in self.tracks}
        self.block = threading.Event()

    def vehicle(self, sysid):
        while self.block.is_set() and threading.current_thread().name == "loop":   # the loop hangs in here
            time.sleep(0.01)
        return self.tracks[sysid]

    def commander(self, sysid):
        return self.commanders[sysid]

    def wait_for_vehicles(self, sysids, timeout_s):
        return set(sysids) & set(self.tracks)

    def broadcast(self, msg):
        pass

    def advance(self, dt_s):
        for t in self.tracks.values():
            t.time_boot_ms += int(round(dt_s * 1000))
            t.last_position_wall_s = time.time()


def engage_all(st, link):
    st.step(time.monotonic())                    # engage requests go to the worker threads
    deadline = time.monotonic() + 5.0
    while not all(st.supervisor.state(s) is State.ENGAGED for s in st.sysids):
        assert time.monotonic() < deadline
        time.sleep(0.01)


# ------------------------------------------------------------------------------------------------ a MAVLink vehicle
ORIGIN = (-35.3632621, 149.1652374, 584.0)
GUIDED, LOITER, FBWA = 15, 12, 5
PARAMS = {"ROLL_LIMIT_DEG": 45.0, "AIRSPEED_CRUISE": 20.0, "AIRSPEED_MIN": 14.0, "AIRSPEED_MAX": 28.0,
          "WP_LOITER_RAD": 80.0,
          # a failsafe that passes the preflight audit (station/audit.py): on, RTL, 5 s, this GCS's sysid
          "FS_GCS_ENABL": 1.0, "FS_LONG_ACTN": 1.0, "FS_LONG_TIMEOUT": 5.0, "MAV_GCS_SYSID": 255.0}


def _px4_int(value: int) -> float:
    """A PX4 INT32 parameter as PARAM_VALUE carries it (its bytes in the float)."""
    import struct
    return struct.unpack("<f", struct.pack("<i", value))[0]


# a PX4 peer's names (its INT32 ones bytewise): the data-link failsafe on (Return) after 10 s
PX4_PARAMS = {"FW_R_LIM": 45.0, "FW_AIRSPD_MIN": 14.0, "FW_AIRSPD_MAX": 28.0, "NAV_DLL_ACT": _px4_int(2),
              "COM_DL_LOSS_T": _px4_int(10), "GF_ACTION": _px4_int(1)}


class FakePlane:
    """Scripted ArduPlane-like peer: pymavlink udpout to the GCS's udpin port."""

    def __init__(self, gcs_port: int, sysid: int = 1, autopilot: int = 3, results: dict | None = None,
                 drop_acks: dict | None = None, lat_deg: float = ORIGIN[0], lon_deg: float = ORIGIN[1],
                 course_deg: float = 0.0, boot_ms: int = 100_000, mode: int = FBWA, custom_mode: int | None = None,
                 clock_rate: float = 1.0):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=sysid,
                                               source_component=1, dialect="ardupilotmega")
        self.sysid, self.autopilot = sysid, autopilot
        self.results = dict(results or {})         # command id -> MAV_RESULT to answer (default 0)
        self.denied_modes: set[int] = set()        # DO_SET_MODE to these custom modes: DENIED
        self.drop_acks = dict(drop_acks or {})     # command id -> how many ACKs to swallow first
        self.custom_mode = mode if custom_mode is None else custom_mode
        self.lat_deg, self.lon_deg, self.alt_amsl_m = lat_deg, lon_deg, ORIGIN[2] + 100.0
        self.course_deg, self.course_target_deg, self.speed_mps = course_deg, course_deg, 20.0
        self.roll_rad = 0.0
        self.boot_s, self.clock_rate = boot_ms * 1e-3, clock_rate    # clock_rate: a sped-up SITL's vehicle clock
        self.received: list = []                   # every message from the GCS
        self.intervals: dict[int, float] = {}
        self.heartbeats_on = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self):
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()

    @property
    def boot_ms(self) -> int:
        return int(self.boot_s * 1000)

    @boot_ms.setter
    def boot_ms(self, value: int):
        self.boot_s = value * 1e-3

    def of_type(self, mtype: str) -> list:
        return [m for m in list(self.received) if m.get_type() == mtype]

    def commands(self, command: int) -> list:
        return [m for m in list(self.received)
                if m.get_type() in ("COMMAND_LONG", "COMMAND_INT") and m.command == command]

    def _run(self):
        next_hb = next_pos = 0.0
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            self._fly(now - last)
            last = now
            if now >= next_hb:
                next_hb = now + 0.5
                if self.heartbeats_on:
                    self.conn.mav.heartbeat_send(1, self.autopilot, 1 | 128, self.custom_mode, 4)
            if now >= next_pos:
                next_pos = now + 0.05
                self.send_position()
            while True:
                msg = self.conn.recv_match(blocking=False)
                if msg is None:
                    break
                if msg.get_type() != "BAD_DATA":
                    self.received.append(msg)
                    self._answer(msg)
            time.sleep(0.005)

    def _fly(self, dt_s: float):
        self.boot_s += dt_s * self.clock_rate
        err = (self.course_target_deg - self.course_deg + 180.0) % 360.0 - 180.0
        self.course_deg = (self.course_deg + max(-15 * dt_s, min(15 * dt_s, err))) % 360.0
        d_m = self.speed_mps * dt_s
        self.lat_deg += math.degrees(d_m * math.cos(math.radians(self.course_deg)) / 6371000.0)
        self.lon_deg += math.degrees(d_m * math.sin(math.radians(self.course_deg)) / 6371000.0 /
                                     math.cos(math.radians(self.lat_deg)))

    def send_position(self, **override):
        vn = self.speed_mps * math.cos(math.radians(self.course_deg))
        ve = self.speed_mps * math.sin(math.radians(self.course_deg))
        fields = dict(time_boot_ms=self.boot_ms, lat=round(self.lat_deg * 1e7), lon=round(self.lon_deg * 1e7),
                      alt=round(self.alt_amsl_m * 1000), relative_alt=100_000, vx=round(vn * 100),
                      vy=round(ve * 100), vz=0, hdg=round(self.course_deg * 100) % 36000)
        fields.update(override)
        self.conn.mav.global_position_int_send(**fields)
        self.conn.mav.attitude_send(self.boot_ms, self.roll_rad, 0.02, math.radians(self.course_deg), 0, 0, 0)
        self.conn.mav.vfr_hud_send(21.0, self.speed_mps, int(self.course_deg), 50, self.alt_amsl_m, 0.0)

    def _ack(self, command: int):
        if self.drop_acks.get(command, 0) > 0:
            self.drop_acks[command] -= 1
            return None
        result = self.results.get(command, 0)
        self.conn.mav.command_ack_send(command, result, 0, 0, 255, 190)
        return result

    def _requested_mode(self, msg) -> int:
        """DO_SET_MODE's custom mode: param2 (ArduPilot); PX4's main << 16 | sub << 24 from param2 and param3."""
        if self.autopilot == mav.MAV_AUTOPILOT_PX4:
            return (int(msg.param2) << 16) | (int(msg.param3) << 24)
        return int(msg.param2)

    def _answer(self, msg):
        mtype = msg.get_type()
        if mtype == "PARAM_REQUEST_READ" and msg.target_system == self.sysid:
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            table = PX4_PARAMS if self.autopilot == mav.MAV_AUTOPILOT_PX4 else PARAMS
            if name in table:
                self.conn.mav.param_value_send(name.encode(), table[name], 9, len(table), 0)
        elif mtype in ("COMMAND_LONG", "COMMAND_INT") and msg.target_system == self.sysid:
            if msg.command == mav.MAV_CMD_DO_SET_MODE and self._requested_mode(msg) in self.denied_modes:
                self.conn.mav.command_ack_send(msg.command, mav.MAV_RESULT_DENIED, 0, 0, 255, 190)
                return
            result = self._ack(msg.command)
            if result != 0 and result is not None:
                return
            if msg.command == mav.MAV_CMD_DO_SET_MODE:
                self.custom_mode = self._requested_mode(msg)
            elif msg.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.intervals[int(msg.param1)] = msg.param2
            elif msg.command == mav.MAV_CMD_GUIDED_CHANGE_HEADING:
                self.course_target_deg = msg.param2
        elif mtype == "SET_ATTITUDE_TARGET" and msg.target_system == self.sysid:
            self.roll_rad = 2 * math.atan2(msg.q[1], msg.q[0])


def wait_for(predicate, timeout_s: float = 5.0, poll_s: float = 0.02) -> bool:
    """True as soon as predicate() holds, polled every poll_s; after timeout_s, predicate() once more."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


# A generic fixed-wing profile for mission tests (tests/conftest.py profile_dir): ρ = 20² / (g tan 45°) = 40.8 m.
TEST_PLANE_PROFILE = {"name": "testplane", "jsbsim_model": "none", "cruise_airspeed_mps": 20.0,
                      "min_airspeed_mps": 14.0, "max_airspeed_mps": 28.0, "roll_limit_deg": 45.0,
                      "safety_radius_m": 10.0}


def without_keys(x, keys):
    """x (nested dicts and lists) without the entries named in keys: run figures compared without their timing."""
    if isinstance(x, dict):
        return {k: without_keys(v, keys) for k, v in x.items() if k not in keys}
    if isinstance(x, list):
        return [without_keys(v, keys) for v in x]
    return x
