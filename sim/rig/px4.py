"""`dscvf-sitl --firmware px4 --binary PATH`: the fleet as real PX4 SITL instances with PX4's own simulator SIH
(the `sihsim_airplane` airframe: no Gazebo) instead of the JSBSim rig (docs/design/ARDUPILOT_SITL.md, "PX4"). The
user brings the build; the project never ships or builds PX4.

Instance i (the i-th aircraft, mission order) runs `px4 -d -i i ETC` in its own working directory, ETC being the
build's `etc` next to its `bin` (build/px4_sitl_default/etc). Its parameters come through PX4's environment
overrides (`PX4_PARAM_<NAME>`, init.d-posix/rcS): MAV_SYS_ID the aircraft's sysid, SIH_LOC_LAT0/LON0/H0 its start
(lat/lon from the mission's origin, the origin's altitude) and SIH_LOC_YAW0 its start course, MIS_TAKEOFF_ALT its
start altitude, NAV_DLL_ACT 2 (Return on a lost GCS link: the JSBSim rig's failsafe default), then `--param`
overrides. PX4_SIM_SPEED_FACTOR is the speed-up (lockstep).

PX4 SITL sends its GCS link from UDP 18570 + i to 127.0.0.1:14550 and answers whoever talks to it, so the whole fleet
reaches a GCS on one UDP port: the ready line's `GCS: udpin:127.0.0.1:14550` (`tcp: none`). The take-up listens on
that port too, talks to each instance at its own address, and lets it go before the ready line, so the instances
keep sending to 14550 where the GCS then listens.

Take-up, once every instance answers: AUTO.TAKEOFF and arm (re-tried until PX4's preflight checks pass), then
AUTO.LOITER once five position reports in a row are above 80 % of the altitude. SIGINT / SIGTERM stop every instance.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dscvf_gcs.protocol import ready_line
from sim.rig.arduplane import stop_instances
from sim.rig.autopilot import EquirectangularFrame

PROG = "dscvf-sitl"
PX4_GCS_PORT = 14550                  # PX4 SITL's GCS link sends here (init.d-posix/px4-rc.mavlink)
PX4_GCS_LOCAL_BASE = 18570            # ... from 18570 + instance
PX4_SIH_AIRFRAME = "sihsim_airplane"
RIG_PARAMS = {"NAV_DLL_ACT": 2,       # Return on a lost GCS link, as the JSBSim rig's failsafe (AUTOPILOT_MAVLINK.md)
              # the airframe's 6 N of thrust (its SIH_T_MAX): SIH reads a fixed wing's from SIH_F_T_MAX, whose 2 N
              # default cannot reach flying speed on the runway
              "SIH_F_T_MAX": 6.0}
TAKEUP_WALL_S = 300.0
MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM = 176, 400
CUSTOM_MODE_ENABLED = 1
AUTO, AUTO_TAKEOFF, AUTO_LOITER = 4, 2, 3   # PX4 custom main mode AUTO and its sub modes
ALTITUDE_REACHED = 0.8
# up once this many GLOBAL_POSITION_INT in a row are between 0.8 and 1.5 of the altitude: PX4 can report one
# spurious relative altitude around its take-off (an aircraft once went to AUTO.LOITER 5 m above the runway)
ALTITUDE_MAX, ALTITUDE_SAMPLES = 1.5, 5


class FirmwareError(Exception):
    """A binary or an instance that cannot be used: the message names it and the fix."""


def etc_dir(binary: Path) -> Path:
    """The build's ROMFS (build/<target>/etc next to build/<target>/bin/px4)."""
    return binary.resolve().parent.parent / "etc"


def instance_env(spec, lat: float, lon: float, alt_amsl_m: float, speedup: float, params: dict) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}
    own = {"MAV_SYS_ID": spec.sysid, "SIH_LOC_LAT0": lat, "SIH_LOC_LON0": lon, "SIH_LOC_H0": alt_amsl_m,
           "SIH_LOC_YAW0": math.radians(spec.start_heading_deg), "MIS_TAKEOFF_ALT": spec.start_alt_agl_m,
           **RIG_PARAMS, **params.get(None, {}), **params.get(spec.sysid, {})}
    env.update({f"PX4_PARAM_{k}": f"{v:.9g}" if isinstance(v, float) else str(v) for k, v in own.items()})
    env["PX4_SIM_MODEL"] = PX4_SIH_AIRFRAME
    env["PX4_SIM_SPEED_FACTOR"] = f"{speedup:g}"
    return env


def instance_command(binary: Path, i: int) -> list[str]:
    return [str(binary), "-d", "-i", str(i), str(etc_dir(binary))]


class TakeUp:
    """One UDP socket on the GCS port for every instance; each command goes to the address its sysid came from."""

    def __init__(self, instances: dict[int, int]):
        """instances: sysid -> PX4 instance number (its GCS link's own port is PX4_GCS_LOCAL_BASE + instance)."""
        from pymavlink import mavutil
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{PX4_GCS_PORT}", source_system=250,
                                               dialect="common")
        self.sysids = list(instances)
        # fixed by the instance number, never learned from the socket (pymavlink's last_address can belong to a
        # later datagram than the message parsed)
        self.address = {s: ("127.0.0.1", PX4_GCS_LOCAL_BASE + i) for s, i in instances.items()}
        self.heard: set[int] = set()

    def command(self, sysid: int, command: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.conn.last_address = self.address[sysid]
        self.conn.mav.command_long_send(sysid, 1, command, 0, *p)

    def heartbeat(self, sysid: int) -> None:
        self.conn.last_address = self.address[sysid]
        self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)    # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID

    def run(self, altitudes_m: dict[int, float], procs, speedup: float, timeout_s: float = TAKEUP_WALL_S) -> None:
        """Every instance airborne in AUTO.LOITER (module docstring), or FirmwareError naming the ones left."""
        deadline = time.monotonic() + timeout_s
        state = {s: "booting" for s in self.sysids}
        next_try = {s: 0.0 for s in self.sysids}
        next_beat = {s: 0.0 for s in self.sysids}
        above = {s: 0 for s in self.sysids}
        while time.monotonic() < deadline and any(v != "up" for v in state.values()):
            dead = [p for p in procs if p.poll() is not None]
            if dead:
                raise FirmwareError(f"a PX4 instance exited during the take-up (code {dead[0].returncode}); see "
                                    "its px4.log in the working directory")
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            while msg is not None:
                sysid = msg.get_srcSystem()
                if sysid in state and msg.get_srcComponent() == 1:
                    self.heard.add(sysid)
                    kind = msg.get_type()
                    if kind == "HEARTBEAT" and state[sysid] == "booting":
                        state[sysid] = "arming"
                    elif kind == "HEARTBEAT" and state[sysid] == "arming" and msg.base_mode & 128:
                        state[sysid] = "climbing"
                    elif kind == "GLOBAL_POSITION_INT" and state[sysid] == "climbing":
                        alt_m = msg.relative_alt * 1e-3
                        inside = ALTITUDE_REACHED * altitudes_m[sysid] < alt_m < ALTITUDE_MAX * altitudes_m[sysid]
                        above[sysid] = above[sysid] + 1 if inside else 0
                        if above[sysid] >= ALTITUDE_SAMPLES:
                            self.command(sysid, MAV_CMD_DO_SET_MODE, CUSTOM_MODE_ENABLED, AUTO, AUTO_LOITER)
                            state[sysid] = "up"
                msg = self.conn.recv_match(blocking=False)
            now = time.monotonic()
            for sysid in self.sysids:
                if sysid in self.heard and now >= next_beat[sysid]:
                    next_beat[sysid] = now + 1.0 / max(speedup, 1.0)    # PX4 wants a GCS through the take-up
                    self.heartbeat(sysid)
                if state[sysid] == "arming" and now >= next_try[sysid]:
                    next_try[sysid] = now + 1.0
                    self.command(sysid, MAV_CMD_DO_SET_MODE, CUSTOM_MODE_ENABLED, AUTO, AUTO_TAKEOFF)
                    self.command(sysid, MAV_CMD_COMPONENT_ARM_DISARM, 1)
        left = [f"sysid {s} ({v})" for s, v in state.items() if v != "up"]
        if left:
            raise FirmwareError(f"not airborne in AUTO.LOITER within {timeout_s:.0f} s: {', '.join(left)}; see each "
                                "instance's px4.log (preflight checks, EKF)")

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None


def run(fleet, binary: str, speedup: float, workdir: str | None, params: dict) -> int:
    """Start, take up and serve the fleet until SIGINT / SIGTERM; the exit status."""
    exe = Path(binary)
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        raise FirmwareError(f"--binary {binary}: not an executable file; fix: the px4 of a PX4 SITL build, e.g. "
                            "PX4-Autopilot/build/px4_sitl_default/bin/px4 (docs/design/ARDUPILOT_SITL.md, PX4)")
    if not (etc_dir(exe) / "init.d-posix" / "airframes").is_dir():
        raise FirmwareError(f"--binary {binary}: no etc/init.d-posix/airframes next to its bin directory; fix: the "
                            "px4 inside a PX4 SITL build tree (build/px4_sitl_default/bin/px4)")
    if not any(etc_dir(exe).glob(f"init.d-posix/airframes/*_{PX4_SIH_AIRFRAME}")):
        raise FirmwareError(f"--binary {binary}: this build has no {PX4_SIH_AIRFRAME} airframe; fix: a PX4 build "
                            "with the SIH simulator (v1.15 or later)")
    if speedup <= 0:
        raise FirmwareError("--speedup max: PX4 SITL needs a number (e.g. 5)")
    root = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="dscvf-px4-"))
    frame = EquirectangularFrame(*fleet.origin)
    procs = []
    stopping = []

    def on_signal(signum, frame_):
        stopping.append(signum)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    takeup = TakeUp({s.sysid: s.instance for s in fleet.aircraft})
    try:
        for spec in fleet.aircraft:
            d = root / f"instance{spec.instance}"
            d.mkdir(parents=True, exist_ok=True)
            lat, lon = frame.to_latlon(spec.start_north_m, spec.start_east_m)
            env = instance_env(spec, lat, lon, fleet.origin[2], speedup, params)
            procs.append(subprocess.Popen(instance_command(exe, spec.instance), cwd=d, env=env,
                                          stdout=open(d / "px4.log", "w"), stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL))
        takeup.run({s.sysid: s.start_alt_agl_m for s in fleet.aircraft}, procs, speedup)
        takeup.close()
        print(ready_line([s.sysid for s in fleet.aircraft], f"udpin:127.0.0.1:{PX4_GCS_PORT}", None, speedup),
              flush=True)
        while not stopping:
            if all(p.poll() is not None for p in procs):
                print(f"{PROG}: error: every PX4 instance exited", file=sys.stderr)
                return 2
            time.sleep(0.2)
        return 0
    finally:
        takeup.close()
        stop_instances(procs)
