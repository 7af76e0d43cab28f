"""The SITL fleet (dscvf-sitl) as an external process for tests that put something between it and the GCS (a
dropping relay, a serial bridge): started on one UDP port, waited for, and always stopped (no orphans)."""
import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def single_port_rig(mission, udp_port: int, speedup: float = 10.0, ready_timeout_s: float = 90.0):
    """`python -m sim.fleet --single-port udp_port` on loopback; yields the process once it printed its ready
    line; SIGINT (then SIGKILL) to its process group on the way out."""
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
    rig = subprocess.Popen([sys.executable, "-m", "sim.fleet", "--mission", str(mission), "--speedup", str(speedup),
                            "--single-port", str(udp_port), "--gcs-host", "127.0.0.1", "--base-port", "0"],
                           cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           start_new_session=True)
    try:
        line, deadline = "", time.monotonic() + ready_timeout_s
        while " aircraft ready; " not in line:
            assert time.monotonic() < deadline and rig.poll() is None, "rig did not become ready"
            line = rig.stdout.readline()
        yield rig
    finally:
        os.killpg(rig.pid, signal.SIGINT)
        try:
            rig.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(rig.pid, signal.SIGKILL)
            rig.wait()
