"""The live flight as the web server sees it: the control loop's snapshot hook on one side, frames, the timeline and
the run's events on the other.

Threading (ARCHITECTURE.md "Web map, replay and forwarding"): `LiveSource.hook` runs on the control loop's thread
after a step; at most `update_hz` times a wall second it copies a `Capture` (small arrays) and swaps it in by
reference — no lock is held while the loop computes. Everything else (geodetic conversion, f(w), JSON) happens on
the web server's thread when a frame is asked for.
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path

from dscvf_gcs.web.snapshot import Capture, MissionView, Timeline, capture_step, compact, frame

UPDATE_HZ = 10.0             # captures a wall second at most (the page is pushed at PUSH_HZ, web/server.py)
TIMELINE_WALL_S = 0.2        # one timeline entry every this many wall seconds
EVENTS_KEPT = 2000           # the newest events the page can list


class EventTail:
    """The events of a run folder's events.jsonl, read incrementally (the recorder flushes every line)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._offset = 0
        self._partial = b""
        self.events: list[dict] = []
        self._lock = threading.Lock()

    def poll(self) -> list[dict]:
        with self._lock:
            try:
                with open(self.path, "rb") as fh:
                    fh.seek(self._offset)
                    data = fh.read()
            except OSError:
                return self.events
            self._offset += len(data)
            lines = (self._partial + data).split(b"\n")
            self._partial = lines.pop()
            for line in lines:
                try:
                    self.events.append(json.loads(line))
                except ValueError:
                    continue
            if len(self.events) > EVENTS_KEPT:
                del self.events[:-EVENTS_KEPT]
            return self.events


class LiveSource:
    """Frames of the flight under way. `hook(station, pic, dec)` is GroundStation.snapshot_sink."""

    live = True

    def __init__(self, view: MissionView, run_dir: Path | None = None, update_hz: float = UPDATE_HZ,
                 clock=time.monotonic):
        self.view = view
        self.update_period_s = 1.0 / float(update_hz)
        self._clock = clock
        self._capture: Capture | None = None      # swapped by reference (atomic in CPython)
        self._next_capture_s = -float("inf")
        self.captures = 0
        self._frame_cache: tuple[int, dict] | None = None
        self._version = 0
        self._timeline = Timeline()
        self._timeline_due_s = -float("inf")
        self._timeline_lock = threading.Lock()
        self.events = EventTail(Path(run_dir) / "events.jsonl") if run_dir is not None else None
        self.run_dir = str(run_dir) if run_dir is not None else None

    # -- the control loop's side ----------------------------------------------------------------------------------
    def hook(self, station, pic, dec) -> None:
        if self.due():
            self.offer(capture_step(station, pic, dec, self._clock()))

    def due(self) -> bool:
        """True at most update_hz times a wall second (then the caller offers a capture)."""
        now = self._clock()
        if now < self._next_capture_s - 1e-6:
            return False
        behind = now - self._next_capture_s >= self.update_period_s
        self._next_capture_s = (now if behind else self._next_capture_s) + self.update_period_s
        return True

    def offer(self, cap: Capture) -> None:
        """The newest capture, swapped in by reference."""
        self._capture = cap
        self._version += 1
        self.captures += 1

    # -- the web thread's side ------------------------------------------------------------------------------------
    def mission(self) -> dict:
        return self.view.json

    def info(self) -> dict:
        return {"live": True, "complete": False, "run_dir": self.run_dir, "message": ""}

    def latest(self) -> dict | None:
        """The newest frame (None before the first step), built once per capture."""
        cap, version = self._capture, self._version
        if cap is None:
            return None
        cached = self._frame_cache
        if cached is not None and cached[0] == version:
            return cached[1]
        fr = frame(self.view, cap)
        self._frame_cache = (version, fr)
        now = self._clock()
        with self._timeline_lock:
            if now >= self._timeline_due_s:
                self._timeline_due_s = now + TIMELINE_WALL_S
                self._timeline.add(compact(fr))
        return fr

    def timeline(self) -> list[dict]:
        self.latest()
        with self._timeline_lock:
            return self._timeline.entries()

    def recent_events(self) -> list[dict]:
        return list(self.events.poll()) if self.events is not None else []
