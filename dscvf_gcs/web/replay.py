"""`dscvf-gcs replay RUN_FOLDER [--web [HOST:]PORT]`: a run folder on the same page as a live flight, its time
slider over the whole recording.

A run folder (recorder.py) holds mission.resolved.yaml (the mission, replayed with the profiles of this checkout),
history.npz (per step: positions, commanded, path and coordination errors, γ, roll, w), events.jsonl and
summary.json. The history has no course, mode or link age: the course is the track's own direction, the mode and
the supervisor's state come from the events (mode_changed, engage, release, take-over) in order, the link age is
not known. A folder that is not a run folder is one line naming what is missing; an incomplete one (`"complete":
false`, a GCS that was killed) is replayed as far as its last checkpoint, with a line saying so.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from dscvf_gcs.web.snapshot import Capture, compact, frame, mission_view

TIMELINE_MAX = 3000          # entries sent to the page (a longer history is thinned evenly)


class RunFolderInvalid(Exception):
    """Not a run folder, or one that cannot be replayed: one line naming the file and the fix."""


def _load_setup(run_dir: Path):
    from dscvf_gcs.mission import MissionError
    from dscvf_gcs.mission.load import mission_from_dict
    from dscvf_gcs.mission.resolve import resolve_mission
    from dscvf_gcs.station.setup import setup_from_plan

    path = run_dir / "mission.resolved.yaml"
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError, UnicodeDecodeError) as exc:
        raise RunFolderInvalid(f"{path}: cannot be read ({exc}). Fix: give a run folder dscvf-gcs wrote") from None
    if not isinstance(data, dict):
        raise RunFolderInvalid(f"{path}: not a mission. Fix: give a run folder dscvf-gcs wrote")
    data = {k: v for k, v in data.items() if k not in ("resolved",)}
    try:
        plan = resolve_mission(mission_from_dict(data, str(path)))
        return setup_from_plan(plan)
    except MissionError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "invalid"
        raise RunFolderInvalid(f"{path}: the recorded mission does not resolve here ({first}). Fix: replay it "
                               "from the checkout that flew it (its aircraft profiles)") from None
    except ValueError as exc:
        raise RunFolderInvalid(f"{path}: {exc}") from None


def check_run_folder(run_dir) -> tuple[Path, dict | None, str]:
    """(folder, summary or None, a note: '' or why the replay is partial); RunFolderInvalid when it is not one."""
    path = Path(run_dir)
    if not path.is_dir():
        raise RunFolderInvalid(f"replay {path}: not a folder. Fix: give a run folder (runs/<mission>-<stamp>/)")
    missing = [n for n in ("mission.resolved.yaml", "history.npz") if not (path / n).is_file()]
    if "mission.resolved.yaml" in missing:
        raise RunFolderInvalid(f"replay {path}: not a run folder (no mission.resolved.yaml). Fix: give a folder "
                               "dscvf-gcs wrote (runs/<mission>-<stamp>/, or its --out)")
    if missing:
        raise RunFolderInvalid(f"replay {path}: no history.npz: the flight stopped before its first checkpoint (2 s "
                               "wall into it), nothing to replay. Fix: replay another run folder")
    summary = None
    note = ""
    try:
        summary = json.loads((path / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        note = "summary.json is missing or unreadable: replaying history.npz alone"
    if isinstance(summary, dict) and summary.get("complete") is False:
        note = (f"incomplete run (summary.json \"complete\": false, written {summary.get('written_wall_s', '?')} s "
                "wall into the flight): the GCS stopped without its final write; replaying what was checkpointed")
    return path, summary if isinstance(summary, dict) else None, note


def _events(path: Path) -> list[dict]:
    out = []
    try:
        lines = (path / "events.jsonl").read_text(encoding="utf-8", errors="replace").splitlines()
    except OSError:
        return out
    for line in lines:
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def _wall_s(ev: dict) -> float | None:
    stamp = ev.get("wall_time_utc")
    if not stamp:
        return None
    from datetime import datetime
    try:
        return datetime.fromisoformat(stamp).timestamp()
    except ValueError:
        return None


_STATE_EVENTS = {"engage": "engaged", "release": "released", "takeover": "taken_over", "telemetry_lost": "stale",
                 "telemetry_resumed": "engaged", "engage_failed": "failed"}    # supervisor.py's events


class ReplaySource:
    """The frames of a recorded flight (the page's time slider moves through `timeline()`)."""

    live = False

    def __init__(self, run_dir):
        self.run_dir, self.summary, self.note = check_run_folder(run_dir)
        setup = _load_setup(self.run_dir)
        self.view = mission_view(setup)
        try:
            with np.load(self.run_dir / "history.npz") as h:
                hist = {k: np.asarray(h[k]) for k in h.files}
        except (OSError, ValueError, EOFError) as exc:
            raise RunFolderInvalid(f"replay {self.run_dir}: history.npz cannot be read ({exc}). Fix: replay another "
                                   "run folder") from None
        sysids = [int(s) for s in hist.get("sysids", [])]
        if sysids != self.view.sysids or "t_s" not in hist or not len(hist["t_s"]):
            raise RunFolderInvalid(f"replay {self.run_dir}: history.npz does not match mission.resolved.yaml "
                                   f"(sysids {sysids} against {self.view.sysids}) or holds no step. Fix: replay "
                                   "an unmodified run folder")
        self.hist = hist
        self.events = _events(self.run_dir)
        self._entries = self._build()

    def _modes_states(self, t_s: np.ndarray) -> tuple[list[list[str]], list[list[str]]]:
        """Mode and state of each aircraft at each step, from the events in order (vehicle time where an event
        has it, else its wall time mapped onto the flight's span)."""
        n = len(self.view.sysids)
        index = {s: i for i, s in enumerate(self.view.sysids)}
        stamped = [(ev, _wall_s(ev)) for ev in self.events]
        walls = [w for _, w in stamped if w is not None]
        wall0 = min(walls) if walls else 0.0
        engaged_wall = next((w for ev, w in stamped if ev.get("event") == "engage" and w is not None), wall0)
        rate = float((self.summary or {}).get("speedup_measured") or (self.summary or {}).get("speedup") or 1.0)
        changes = []               # (vehicle time, aircraft, "mode" | "state", value)
        for ev, w in stamped:
            i = index.get(ev.get("sysid"))
            if i is None:
                continue
            vt = ev.get("vehicle_time_s")
            if vt is None:
                vt = (w - engaged_wall) * rate + float(t_s[0]) if w is not None else None
            if vt is None:
                continue
            kind = ev.get("event")
            if kind == "mode_changed" and ev.get("new"):
                changes.append((float(vt), i, "mode", str(ev["new"])))
            elif kind in _STATE_EVENTS:
                changes.append((float(vt), i, "state", _STATE_EVENTS[kind]))
        changes.sort(key=lambda c: c[0])
        mode, state = ["-"] * n, ["waiting"] * n
        modes, states = [], []
        k = 0
        for t in t_s:
            while k < len(changes) and changes[k][0] <= t:
                _, i, what, value = changes[k]
                (mode if what == "mode" else state)[i] = value
                k += 1
            modes.append(list(mode))
            states.append(list(state))
        return modes, states

    def _build(self) -> list[dict]:
        h = self.hist
        t_s = np.asarray(h["t_s"], dtype=float)
        pos = np.asarray(h["pos_m"], dtype=float)
        n = pos.shape[1]
        steps = len(t_s)
        pick = np.unique(np.linspace(0, steps - 1, min(steps, TIMELINE_MAX)).round().astype(int))
        # the track's own direction and speed (the history keeps no course): over ±1 step
        nxt = np.minimum(np.arange(steps) + 1, steps - 1)
        prv = np.maximum(np.arange(steps) - 1, 0)
        d = pos[nxt] - pos[prv]
        dt = np.maximum(t_s[nxt] - t_s[prv], 1e-9)[:, None]
        course = np.arctan2(d[..., 1], d[..., 0])
        speed = np.hypot(d[..., 0], d[..., 1]) / dt
        modes, states = self._modes_states(t_s)
        gamma = np.asarray(h.get("gamma", np.full((steps, n), np.nan)), dtype=float)
        w = np.asarray(h.get("w", np.full((steps, n), np.nan)), dtype=float)
        ctrl = np.asarray(h["controlled"], dtype=bool)
        pe = np.asarray(h["path_error_m"], dtype=float)
        ce = np.asarray(h["coordination_error"], dtype=float)
        entries = []
        self._last_frame = None
        for k in pick:
            cap = Capture(t_s=float(t_s[k]), pos_m=pos[k], course_rad=course[k], speed_mps=speed[k], w=w[k],
                          path_error_m=pe[k], coordination_error=ce[k],
                          avoiding=np.isfinite(gamma[k]), gamma=gamma[k], turn_rate_cmd_rps=np.full(n, np.nan),
                          turn_limit_rps=np.full(n, np.nan), controlled=ctrl[k], states=states[k], modes=modes[k],
                          link_age_s=np.full(n, np.nan), rows=[])
            fr = frame(self.view, cap)
            entries.append(compact(fr))
            self._last_frame = fr
        return entries

    # -- the server's interface -----------------------------------------------------------------------------------
    def mission(self) -> dict:
        return self.view.json

    def info(self) -> dict:
        s = self.summary or {}
        return {"live": False, "complete": bool(s.get("complete", False)), "run_dir": str(self.run_dir),
                "message": self.note, "stop_reason": s.get("stop_reason"), "fleet": s.get("fleet")}

    def latest(self) -> dict | None:
        return self._last_frame

    def timeline(self) -> list[dict]:
        return self._entries

    def recent_events(self) -> list[dict]:
        return self.events[-2000:]


def replay_main(argv: list[str]) -> int:
    """The `replay` sub-command: serve the folder until Ctrl-C. Exit 2 with one line for a folder that is not a
    run folder or a bad --web."""
    from dscvf_gcs.web.server import WebAddressError, WebServer, exposure_warning, parse_address

    p = argparse.ArgumentParser(prog="dscvf-gcs replay", description="serve a run folder on the web map, with a "
                                "time slider over the recorded flight")
    p.add_argument("run_dir", metavar="RUN_FOLDER")
    p.add_argument("--web", default="8080", metavar="[HOST:]PORT", help="where to serve (default 127.0.0.1:8080)")
    p.add_argument("--web-tiles", default=None, metavar="URL",
                   help="map tiles under the mission's frame, e.g. https://tiles.example/{z}/{x}/{y}.png "
                        "(default: none, the local frame alone)")
    args = p.parse_args(argv)
    try:
        host, port = parse_address(args.web)
        source = ReplaySource(args.run_dir)
    except (WebAddressError, RunFolderInvalid) as exc:
        print(f"dscvf-gcs: {exc}", file=sys.stderr)
        return 2
    if source.note:
        print(f"dscvf-gcs: {source.run_dir}: {source.note}", file=sys.stderr)
    warning = exposure_warning(host, port)
    if warning:
        print(warning, file=sys.stderr)
    server = WebServer(source, host, port, tiles_url=args.web_tiles)
    try:
        server.start()
    except OSError as exc:
        print(f"dscvf-gcs: {exc}", file=sys.stderr)
        return 2
    steps = len(source.hist["t_s"])
    span = float(source.hist["t_s"][-1] - source.hist["t_s"][0]) if steps else 0.0
    print(f"dscvf-gcs: replaying {source.run_dir} ({steps} steps, {span:.0f} vehicle s) on {server.url} - Ctrl-C "
          "to stop", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0



