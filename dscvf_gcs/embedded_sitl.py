"""The embedded SITL fleet: `dscvf-sitl` as a child process in its own process group on loopback.

The GCS never imports the rig (ARCHITECTURE.md "Boundaries"): it starts the console script exactly as a user
would, waits for its ready line (dscvf_gcs.protocol), reads the connection URL from it, and always stops the whole
process group.
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from dscvf_gcs.protocol import parse_ready_line  # the rig's ready line: format and parser shared with the rig


def loopback_url(url: str) -> str:
    """udpin:0.0.0.0:P → udpin:127.0.0.1:P (the GCS listens on loopback only)."""
    return url.replace("0.0.0.0", "127.0.0.1")


def free_udp_port() -> int:
    """A free loopback UDP port (bind to port 0), for the rig's --base-port."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sitl_command() -> list[str]:
    """The `dscvf-sitl` console script, or the module form when the script is not on PATH."""
    exe = shutil.which("dscvf-sitl")
    return [exe] if exe else [sys.executable, "-m", "sim.rig.fleet"]


ARDUPLANE_READY_WALL_S = 420.0   # ArduPlane instances boot, arm (~20 vehicle s) and climb before the ready line


class EmbeddedSitl:
    """Context manager: `with EmbeddedSitl(mission, speedup=10) as sitl: urls = sitl.urls`."""

    def __init__(self, mission_path: str | os.PathLike, speedup: float = 1.0, gcs_port: int | None = None,
                 extra_args: list[str] | None = None, ready_timeout_s: float = 90.0,
                 log_path: str | os.PathLike | None = None, tcp_only: bool = False):
        if not speedup > 0:
            raise ValueError(f"--speedup must be > 0, got {speedup}. Fix: pass e.g. --speedup 10")
        self.mission_path = str(mission_path)
        self.speedup = float(speedup)
        self.gcs_port = gcs_port
        self.extra_args = list(extra_args or [])
        self.ready_timeout_s = float(ready_timeout_s)
        self.log_path = Path(log_path) if log_path else None
        self.tcp_only = bool(tcp_only)       # one TCP endpoint per aircraft (free ports), no shared UDP port
        self.proc: subprocess.Popen | None = None
        self.urls: list[str] = []
        self.ready_line: str | None = None
        self.ready: dict | None = None
        self.tcp_urls: list[str] = []        # one per aircraft in sysid order (for a second client, e.g. a pilot)
        self.output_tail: list[str] = []
        self._ready = threading.Event()
        self._reader: threading.Thread | None = None
        self._log = None
        self.log_failed: str | None = None      # why sitl.log stopped being written (disk full), or None

    # -- lifecycle -----------------------------------------------------------------------------------------------
    def start(self) -> list[str]:
        port = self.gcs_port or free_udp_port()
        if self.tcp_only:                       # per-aircraft links (dscvf-gcs --shards: each shard its own)
            cmd = sitl_command() + ["--mission", self.mission_path, "--speedup", f"{self.speedup:g}",
                                    "--base-port", "0", "--exit-with-parent"] + self.extra_args
        elif "arduplane" in self.extra_args or "px4" in self.extra_args:   # real firmware: own ports, long take-up
            cmd = sitl_command() + ["--mission", self.mission_path, "--speedup", f"{self.speedup:g}"] + self.extra_args
            self.ready_timeout_s = max(self.ready_timeout_s, ARDUPLANE_READY_WALL_S)
        else:
            # the whole fleet on one UDP socket towards the GCS; TCP endpoints on free ports for other clients
            cmd = sitl_command() + ["--mission", self.mission_path, "--speedup", f"{self.speedup:g}",
                                    "--single-port", str(port), "--gcs-host", "127.0.0.1", "--tcp",
                                    "--base-port", "0", "--exit-with-parent"] + self.extra_args
        env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
        if self.log_path:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_path, "a", encoding="utf-8")
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     text=True, bufsize=1, env=env, start_new_session=True)
        self._reader = threading.Thread(target=self._read_output, name="sitl-output", daemon=True)
        self._reader.start()
        deadline = time.monotonic() + self.ready_timeout_s
        while not self._ready.wait(0.1):
            if self.proc.poll() is not None:
                self._reader.join(timeout=1.0)
                tail = "\n".join(self.output_tail[-20:])
                self.stop()
                raise RuntimeError(f"embedded SITL exited with code {self.proc.returncode} before its ready line "
                                   f"(command: {' '.join(cmd)}). Last output:\n{tail}")
            if time.monotonic() > deadline:
                tail = "\n".join(self.output_tail[-20:])
                self.stop()
                raise RuntimeError(f"embedded SITL printed no ready line within {self.ready_timeout_s:.0f} s. "
                                   f"Last output:\n{tail}")
        if not self.urls:
            self.stop()
            raise RuntimeError(f"embedded SITL ready line has no connection URL: {self.ready_line!r}")
        return self.urls

    def _read_output(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.output_tail.append(line)
            del self.output_tail[:-200]
            if self._log:
                try:
                    self._log.write(line + "\n")
                    self._log.flush()
                except ValueError:  # log closed during shutdown
                    pass
                except OSError as exc:  # disk full: stop logging, keep draining the pipe (a full pipe stalls the rig)
                    self.log_failed = f"{type(exc).__name__}: {exc}"
                    try:
                        self._log.close()
                    except OSError:
                        pass
                    self._log = None
            ready = None if self._ready.is_set() else parse_ready_line(line)
            if ready is not None:
                self.ready_line, self.ready = line, ready
                self.urls = [loopback_url(ready["gcs"])] if ready["gcs"] else [f"tcp:{hp}" for hp in ready["tcp"]]
                self.tcp_urls = [f"tcp:{hp}" for hp in ready["tcp"]]
                self._ready.set()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL to the rig's process group; always reaps it. Returns its exit code."""
        proc = self.proc
        if proc is None:
            return None
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if proc.poll() is not None:
                break
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        try:  # children left in the group after the leader exited
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        proc.wait()
        if self._reader:
            self._reader.join(timeout=2.0)
        if self._log:
            self._log.close()
            self._log = None
        return proc.returncode

    def __enter__(self) -> "EmbeddedSitl":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
