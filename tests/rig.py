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
SAMPLE_WINDOW_WALL_S = 5.0     # FleetWatch: the arrival samples kept per aircraft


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
def single_port_rig(mission, udp_port: int, speedup: float = 10.0, ready_timeout_s: float = 90.0,
                    extra: tuple[str, ...] = ()):
    """The mission's fleet behind one UDP port on loopback (`--single-port udp_port`, plus `extra` dscvf-sitl
    arguments); yields the process."""
    with _rig(["--mission", str(mission), "--speedup", str(speedup), "--single-port", str(udp_port), "--gcs-host",
               "127.0.0.1", "--base-port", "0", *extra], ready_timeout_s) as (rig, _):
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


class FleetWatch:
    """A separate pymavlink client on each aircraft's TCP endpoint (the rig sends every packet to every client),
    sending nothing: each aircraft's latest vehicle time (time_boot_ms of any message) and the changes of its
    HEARTBEAT's mode and system_status as (vehicle s, mode name, system_status; the rig's is CRITICAL while a
    failsafe is active); `vehicle_time_at(wall_s)` the vehicle time at a wall instant, not later than it was (from
    the arrival stamps of the last seconds: a watcher thread that ran late does not make it earlier). Start with
    `start()`, always `close()`."""

    def __init__(self, addresses: list[str], sysids: list[int]):
        import threading

        from pymavlink import mavutil
        self.sysids = list(sysids)
        self._conns = [mavutil.mavlink_connection(f"tcp:{a}", dialect="ardupilotmega", source_system=251,
                                                  autoreconnect=False) for a in addresses]
        self.vehicle_s = {s: None for s in self.sysids}
        self.samples = {s: [] for s in self.sysids}       # [(arrival wall s, vehicle s)], the last few seconds
        self.modes = {s: [] for s in self.sysids}          # [(vehicle s, mode, system_status)] on every change
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._threads = [threading.Thread(target=self._run, args=(c, s), daemon=True)
                         for c, s in zip(self._conns, self.sysids)]

    def start(self) -> "FleetWatch":
        for t in self._threads:
            t.start()
        return self

    def _run(self, conn, sysid: int) -> None:
        from sim.rig.mavlink_endpoint import MODE_NAMES
        while not self._stop.is_set():
            msg = conn.recv_match(blocking=True, timeout=0.1)
            if msg is None or msg.get_srcSystem() != sysid:
                continue
            with self._lock:
                if getattr(msg, "time_boot_ms", None) is not None:
                    self.vehicle_s[sysid] = msg.time_boot_ms * 1e-3
                    wall_s = time.time()
                    self.samples[sysid].append((wall_s, self.vehicle_s[sysid]))
                    while self.samples[sysid][0][0] < wall_s - SAMPLE_WINDOW_WALL_S:
                        self.samples[sysid].pop(0)
                if msg.get_type() == "HEARTBEAT" and self.vehicle_s[sysid] is not None:
                    now = (MODE_NAMES.get(msg.custom_mode, str(msg.custom_mode)), int(msg.system_status))
                    if not self.modes[sysid] or self.modes[sysid][-1][1:] != now:
                        self.modes[sysid].append((self.vehicle_s[sysid], *now))

    def mode(self, sysid: int) -> str | None:
        with self._lock:
            return self.modes[sysid][-1][1] if self.modes[sysid] else None

    def now_s(self) -> dict:
        with self._lock:
            return dict(self.vehicle_s)

    def vehicle_time_at(self, wall_s: float) -> dict:
        """Per sysid: the largest of (vehicle s + rate·(wall_s − arrival)) over the samples of the last second, the
        rate measured over SAMPLE_WINDOW_WALL_S. Every sample was sent before it arrived, so each is a lower bound
        of the vehicle time at wall_s; the freshest-arriving one is the tightest."""
        out = {}
        with self._lock:
            for sysid, samples in self.samples.items():
                (w0, v0), (w1, v1) = samples[0], samples[-1]
                rate = (v1 - v0) / (w1 - w0)
                out[sysid] = max(v + rate * (wall_s - w) for w, v in samples if w >= w1 - 1.0)
        return out

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        for c in self._conns:
            c.close()
