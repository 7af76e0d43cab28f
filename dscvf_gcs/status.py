"""Live fleet status: a rich table per aircraft and, with a duration, a progress bar.

The display only reads `GroundStation.rows` (a list replaced atomically each step) and the vehicle time under
control; it refreshes at a few Hz from its own thread, so it never slows the control loop.
"""
from __future__ import annotations

import math
import sys
import threading

from rich.console import Console, Group
from rich.live import Live
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

COLUMNS = ("sysid", "state", "mode", "airspeed", "roll", "path err", "coord err", "nearest", "link age")


def _num(value, fmt: str, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:{fmt}}{unit}"


def status_table(rows: list[dict], title: str = "fleet") -> Table:
    table = Table(title=title, expand=False)
    for name in COLUMNS:
        table.add_column(name, justify="right" if name not in ("state", "mode", "nearest") else "left")
    for r in rows:
        table.add_row(str(r["sysid"]), r["state"], r["mode"] or "-", _num(r["airspeed_mps"], ".1f", " m/s"),
                      _num(r["roll_deg"], "+.0f", "°"), _num(r["path_error_m"], ".1f", " m"),
                      _num(r["coordination_error"], "+.3f"), r["nearest"], _num(r["link_age_s"], ".2f", " s"))
    return table


class LiveStatus:
    """`with LiveStatus(station_getter, duration_s, enabled): ...` — a no-op when disabled (-q, or no terminal)."""

    def __init__(self, source, duration_s: float | None, enabled: bool, title: str = "dscvf-gcs",
                 refresh_hz: float = 4.0, console: Console | None = None):
        self.source = source               # object with .rows and .t_ctrl_s
        self.duration_s = duration_s
        self.enabled = enabled
        self.title = title
        self.refresh_hz = refresh_hz
        self.console = console or Console(file=sys.stderr)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._progress: Progress | None = None
        self._task = None

    def _renderable(self):
        rows = list(getattr(self.source, "rows", []) or [])
        table = status_table(rows, self.title)
        if self._progress is None:
            return table
        t = float(getattr(self.source, "t_ctrl_s", 0.0))
        self._progress.update(self._task, completed=min(t, self.duration_s or t))
        return Group(table, self._progress)

    def _run(self) -> None:
        with Live(self._renderable(), console=self.console, refresh_per_second=self.refresh_hz,
                  transient=False) as live:
            while not self._stop.wait(1.0 / self.refresh_hz):
                live.update(self._renderable())
            live.update(self._renderable())

    def __enter__(self) -> "LiveStatus":
        if not self.enabled:
            return self
        if self.duration_s:
            self._progress = Progress(TextColumn("vehicle time"), BarColumn(),
                                      TextColumn("{task.completed:.0f}/{task.total:.0f} s"), TimeRemainingColumn(),
                                      console=self.console)
            self._task = self._progress.add_task("flight", total=self.duration_s)
        self._thread = threading.Thread(target=self._run, name="gcs-status", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


PROGRESS_PERIOD_S = 10.0       # vehicle seconds between two progress lines


def progress_line(t_s: float, rows: list[dict], duration_s: float | None = None) -> str:
    """One line of a flight's progress: vehicle time, aircraft engaged, the worst path and coordination errors
    among the engaged ones (status table rows)."""
    engaged = [r for r in rows if r.get("state") == "engaged"]

    def worst(key):
        vals = [abs(float(r[key])) for r in engaged if r.get(key) is not None and math.isfinite(float(r[key]))]
        return max(vals) if vals else None

    pe, ce = worst("path_error_m"), worst("coordination_error")
    of = f"/{duration_s:.0f}" if duration_s else ""
    return (f"dscvf-gcs: t {t_s:.0f}{of} s, engaged {len(engaged)}/{len(rows)}, worst path error "
            f"{_num(pe, '.1f', ' m')}, worst coordination error {_num(ce, '.3f')}")


class ProgressLine:
    """`with ProgressLine(station, duration_s, enabled): ...` — without a terminal (a log file, CI, a service), one
    progress_line every PROGRESS_PERIOD_S of vehicle time on stderr, from its own thread (it only reads `rows` and
    `t_ctrl_s`, as LiveStatus does)."""

    def __init__(self, source, duration_s: float | None, enabled: bool, period_s: float = PROGRESS_PERIOD_S,
                 stream=None, poll_wall_s: float = 0.25):
        self.source, self.duration_s, self.enabled = source, duration_s, enabled
        self.period_s, self.poll_wall_s = float(period_s), float(poll_wall_s)
        self.stream = stream
        self.lines = 0
        self._next_t = self.period_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _write(self, text: str) -> None:
        try:
            print(text, file=self.stream or sys.stderr, flush=True)
            self.lines += 1
        except (OSError, ValueError):
            pass

    def poll(self) -> bool:
        """One look at the source: a line when its vehicle time passed the next multiple of period_s."""
        t = float(getattr(self.source, "t_ctrl_s", 0.0))
        if t < self._next_t:
            return False
        self._write(progress_line(t, list(getattr(self.source, "rows", []) or []), self.duration_s))
        self._next_t = (math.floor(t / self.period_s) + 1) * self.period_s
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.poll_wall_s):
            self.poll()

    def __enter__(self) -> "ProgressLine":
        if self.enabled:
            self._thread = threading.Thread(target=self._run, name="gcs-progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
