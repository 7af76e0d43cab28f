"""The SITL fleet (dscvf-sitl) as an external process for tests that put something between it and the GCS (a
dropping relay, a serial bridge, per-aircraft TCP relays): started on one UDP port or one TCP port per aircraft,
waited for, and always stopped (no orphans)."""
import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def _rig(args: list[str], ready_timeout_s: float):
    """`python -m sim.rig.fleet ARGS` in its own process group; yields (process, ready line); SIGINT (then SIGKILL) to
    its group on the way out."""
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
    rig = subprocess.Popen([sys.executable, "-m", "sim.rig.fleet", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        line, deadline = "", time.monotonic() + ready_timeout_s
        while " aircraft ready; " not in line:
            assert time.monotonic() < deadline and rig.poll() is None, "rig did not become ready"
            line = rig.stdout.readline()
        yield rig, line
    finally:
        os.killpg(rig.pid, signal.SIGINT)
        try:
            rig.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(rig.pid, signal.SIGKILL)
            rig.wait()


@contextlib.contextmanager
def single_port_rig(mission, udp_port: int, speedup: float = 10.0, ready_timeout_s: float = 90.0):
    """The mission's fleet behind one UDP port on loopback (`--single-port udp_port`); yields the process."""
    with _rig(["--mission", str(mission), "--speedup", str(speedup), "--single-port", str(udp_port), "--gcs-host",
               "127.0.0.1", "--base-port", "0"], ready_timeout_s) as (rig, _):
        yield rig


@contextlib.contextmanager
def tcp_rig(mission, speedup: float = 10.0, ready_timeout_s: float = 90.0, extra: tuple[str, ...] = ()):
    """The mission's fleet, one TCP endpoint per aircraft on free ports; yields the host:port list, sysid order.
    extra: more dscvf-sitl arguments (e.g. "--param", "2:FS_GCS_ENABL=0")."""
    from dscvf_gcs.protocol import parse_ready_line
    with _rig(["--mission", str(mission), "--speedup", str(speedup), "--base-port", "0", *extra],
              ready_timeout_s) as (_, line):
        yield parse_ready_line(line)["tcp"]


@contextlib.contextmanager
def count_rig(count: int, *args: str, speedup: float = 5.0, ready_timeout_s: float = 90.0):
    """`--count N` aircraft on free TCP ports (plus ARGS); yields (process, parsed ready line). The rig's stderr is
    in process.stdout, readable after the block."""
    from dscvf_gcs.protocol import parse_ready_line
    with _rig(["--count", str(count), "--speedup", str(speedup), "--base-port", "0", *args],
              ready_timeout_s) as (rig, line):
        yield rig, parse_ready_line(line)


def worker_pids(rig) -> list[int]:
    """The rig's worker processes (Linux /proc)."""
    children = Path(f"/proc/{rig.pid}/task/{rig.pid}/children").read_text().split()
    return [int(pid) for pid in children]
