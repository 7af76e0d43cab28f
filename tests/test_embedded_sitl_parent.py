"""The GCS's embedded rig does not outlive its GCS: a dscvf-gcs killed with SIGKILL (no hand-back, no clean stop)
leaves no simulated fleet flying (`dscvf-sitl --exit-with-parent`, embedded_sitl.py)."""
from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gcs_process import all_engaged, start_gcs, wait_events  # noqa: E402

pytestmark = pytest.mark.sitl

PARENT_CHECK_S = 0.5 + 0.5      # the rig's relay loop looks once a select timeout (0.5 s), then stops its workers


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:                          # a zombie (exited, not yet reaped by its parent) counts as gone
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_a_killed_gcs_takes_its_embedded_rig_with_it(tmp_path):
    out = tmp_path / "run"
    proc = start_gcs(out, "--duration", "300")
    try:
        events = wait_events(out, proc, lambda ev: all_engaged(ev), 90.0)
        rig_pid = next(e["pid"] for e in events if e["event"] == "sitl_started")
        assert _alive(rig_pid)
        os.kill(proc.pid, signal.SIGKILL)        # only the GCS: its rig runs in a session of its own
        proc.wait(10.0)
        deadline = time.monotonic() + 10.0 * PARENT_CHECK_S + 10.0      # the workers' own stop takes seconds
        while _alive(rig_pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(rig_pid), "the embedded rig outlived its GCS"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
