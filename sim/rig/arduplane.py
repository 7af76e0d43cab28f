"""`dscvf-sitl --firmware arduplane --binary PATH`: the fleet as real ArduPlane SITL instances instead of the JSBSim
rig (docs/design/ARDUPILOT_SITL.md). The user brings the build; the project never ships or builds ArduPilot.

Instance i (the i-th aircraft, mission order) runs in its own working directory with `-I i --sysid N`, its home at
the aircraft's start (lat/lon from the mission's origin; the altitude is the origin's), SERIAL0 on tcp 5760 + 10·i
for the GCS and SERIAL1 on 5762 + 10·i (a pilot's GCS; the take-up uses it and lets it go). Parameters: the
`--defaults` file (default: ArduPilot's Tools/autotest/models/plane.parm found from the binary's build tree), then
the rig's own - the GCS failsafe on with an RTL long action, as the JSBSim rig - then `--param` overrides.

Take-up, once every instance answers: TKOFF_ALT to the start altitude, TAKEOFF and arm (re-tried until arming is
allowed: ArduPlane refuses for ~20 vehicle s after boot), then LOITER once above 80 % of the altitude. Then the ready
line of the JSBSim rig (dscvf_gcs.protocol), with `GCS: none` and the SERIAL0 ports, so `dscvf-gcs --connect` and
the tests treat both alike. SIGINT / SIGTERM stop every instance (they also exit when this process dies).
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
from sim.rig.autopilot import EquirectangularFrame
from sim.rig.mavlink_endpoint import MODE_NUMBERS

PROG = "dscvf-sitl"
ARDUPILOT_BASE_PORT = 5760            # ArduPilot SITL: SERIAL0 of instance i on 5760 + 10·i, SERIAL1 on 5762 + 10·i
RIG_PARAMS = {"FS_GCS_ENABL": 1, "FS_LONG_ACTN": 1}   # the JSBSim rig's failsafe defaults (AUTOPILOT_MAVLINK.md)
TAKEUP_WALL_S = 300.0                 # boot, arming and climb of every instance at most this long (wall)
MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM = 176, 400
ALTITUDE_REACHED = 0.8                # LOITER once above this fraction of the start altitude


class FirmwareError(Exception):
    """A binary, a defaults file or an instance that cannot be used: the message names it and the fix."""


def default_defaults(binary: Path) -> Path | None:
    """plane.parm of the build tree the binary came from (build/sitl/bin/arduplane), if there."""
    for parent in binary.resolve().parents:
        candidate = parent / "Tools" / "autotest" / "models" / "plane.parm"
        if candidate.is_file():
            return candidate
    return None


def instance_command(binary: Path, i: int, sysid: int, home: str, speedup: float, defaults: list[Path]) -> list[str]:
    return [str(binary), "--model", "plane", "--speedup", f"{speedup:g}", "-I", str(i), "--sysid", str(sysid),
            "--home", home, "--serial0", "tcp:0", "--serial1", "tcp:2",
            "--defaults", ",".join(str(p) for p in defaults)]


def homes(fleet) -> list[str]:
    """--home LAT,LON,ALT,HEADING of each aircraft: its start, at the origin's altitude."""
    frame = EquirectangularFrame(*fleet.origin)
    out = []
    for spec in fleet.aircraft:
        lat, lon = frame.to_latlon(spec.start_north_m, spec.start_east_m)
        out.append(f"{lat:.7f},{lon:.7f},{fleet.origin[2]:.1f},{spec.start_heading_deg % 360.0:.0f}")
    return out


def _connect(port: int, timeout_s: float):
    from pymavlink import mavutil
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=250, dialect="ardupilotmega",
                                              autoreconnect=False)
            if conn.wait_heartbeat(timeout=max(1.0, deadline - time.monotonic())) is not None:
                return conn
            conn.close()
        except OSError:
            pass
        if time.monotonic() > deadline:
            raise FirmwareError(f"ArduPlane on tcp 127.0.0.1:{port} did not answer within {timeout_s:.0f} s; "
                                "see its ap.log in the working directory")
        time.sleep(0.5)


def _command(conn, command: int, *params: float) -> None:
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    conn.mav.command_long_send(conn.target_system, 1, command, 0, *p)


def take_up(conns, altitudes_m, timeout_s: float = TAKEUP_WALL_S) -> None:
    """TAKEOFF, arm, LOITER at altitude (module docstring); raises FirmwareError naming the aircraft left behind."""
    for conn, alt in zip(conns, altitudes_m):
        conn.mav.param_set_send(conn.target_system, 1, b"TKOFF_ALT", float(alt), 9)
    deadline = time.monotonic() + timeout_s
    state = ["arming"] * len(conns)
    next_try = [0.0] * len(conns)
    while time.monotonic() < deadline and any(s != "up" for s in state):
        for i, conn in enumerate(conns):
            msg = conn.recv_match(blocking=False)
            while msg is not None:
                if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == conn.target_system:
                    if state[i] == "arming" and msg.base_mode & 128:
                        state[i] = "climbing"
                elif msg.get_type() == "GLOBAL_POSITION_INT" and state[i] == "climbing":
                    if msg.relative_alt * 1e-3 > ALTITUDE_REACHED * altitudes_m[i]:
                        _command(conn, MAV_CMD_DO_SET_MODE, 1, MODE_NUMBERS["LOITER"])
                        state[i] = "up"
                msg = conn.recv_match(blocking=False)
            if state[i] == "arming" and time.monotonic() >= next_try[i]:
                next_try[i] = time.monotonic() + 1.0
                _command(conn, MAV_CMD_DO_SET_MODE, 1, MODE_NUMBERS["TAKEOFF"])
                _command(conn, MAV_CMD_COMPONENT_ARM_DISARM, 1)
        time.sleep(0.02)
    left = [f"sysid {c.target_system} ({s})" for c, s in zip(conns, state) if s != "up"]
    if left:
        raise FirmwareError(f"not airborne in LOITER within {timeout_s:.0f} s: {', '.join(left)}; see each "
                            "instance's ap.log (arming checks, EKF)")


def run(fleet, binary: str, speedup: float, defaults: str | None, workdir: str | None, params: dict) -> int:
    """Start, take up and serve the fleet until SIGINT / SIGTERM; the exit status."""
    exe = Path(binary)
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        raise FirmwareError(f"--binary {binary}: not an executable file; fix: the path of an ArduPlane SITL build, "
                            "e.g. ardupilot/build/sitl/bin/arduplane (docs/design/ARDUPILOT_SITL.md)")
    parm = Path(defaults) if defaults else default_defaults(exe)
    if parm is None or not parm.is_file():
        raise FirmwareError(f"--defaults: {'no plane.parm next to the build' if defaults is None else defaults} ; "
                            "fix: give ArduPilot's Tools/autotest/models/plane.parm")
    if speedup <= 0:
        raise FirmwareError("--speedup max: ArduPlane SITL needs a number (e.g. 5)")
    root = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="dscvf-arduplane-"))
    procs, conns = [], []
    stopping = []

    def on_signal(signum, frame):
        stopping.append(signum)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        for spec, home in zip(fleet.aircraft, homes(fleet)):
            d = root / f"instance{spec.instance}"
            d.mkdir(parents=True, exist_ok=True)
            own = {**RIG_PARAMS, **params.get(None, {}), **params.get(spec.sysid, {})}
            (d / "rig.parm").write_text("".join(f"{k} {v:g}\n" for k, v in own.items()))
            cmd = instance_command(exe, spec.instance, spec.sysid, home, speedup, [parm, d / "rig.parm"])
            procs.append(subprocess.Popen(cmd, cwd=d, stdout=open(d / "ap.log", "w"), stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL))
        for spec in fleet.aircraft:
            conns.append(_connect(ARDUPILOT_BASE_PORT + 2 + 10 * spec.instance, 60.0))
        take_up(conns, [spec.start_alt_agl_m for spec in fleet.aircraft])
        for conn in conns:
            conn.close()
        tcp = [f"127.0.0.1:{ARDUPILOT_BASE_PORT + 10 * s.instance}" for s in fleet.aircraft]
        print(ready_line([s.sysid for s in fleet.aircraft], None, tcp, speedup), flush=True)
        while not stopping:
            dead = [s.sysid for s, p in zip(fleet.aircraft, procs) if p.poll() is not None]
            if len(dead) == len(procs):
                print(f"{PROG}: error: every ArduPlane instance exited", file=sys.stderr)
                return 2
            time.sleep(0.2)
        return 0
    finally:
        stop_instances(procs)


def stop_instances(procs, wait_s: float = 5.0) -> None:
    """SIGTERM every firmware instance still running, then SIGKILL the ones not gone within wait_s each."""
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            proc.kill()


def start_altitude_ok(fleet) -> None:
    for spec in fleet.aircraft:
        if not (math.isfinite(spec.start_alt_agl_m) and spec.start_alt_agl_m >= 30.0):
            raise FirmwareError(f"sysid {spec.sysid}: start altitude {spec.start_alt_agl_m:g} m: ArduPlane takes off "
                                "to it; fix: at least 30 m")
