"""The run folder (ARCHITECTURE.md "Run folder"): mission.resolved.yaml, fleet.tlog (written by the link),
events.jsonl (flushed per event, rate-limited per kind and aircraft), summary.json and history.npz (replaced
atomically, partial ones during the flight), plots/*.png.

A write that fails (disk full, file too large, I/O error) never reaches the caller: that file stops being written,
the failure is kept in memory (`recording_status`, summary.json `recording_failed`) and one warning goes to stderr.
"""
from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import yaml

# the longest default run folder name part taken from the mission name, in UTF-8 bytes (file names are limited to
# 255 bytes; the stamp and a numeric suffix are added)
MISSION_NAME_MAX_BYTES = 120

# events of one (kind, sysid): a burst of EVENT_BURST back to back, then EVENT_REFILL_PER_S a second sustained (a
# token bucket); the ones over are counted and reported in an `events_suppressed` event at most every
# SUPPRESSED_REPORT_WALL_S, and in summary.json. A 5,000 packet/s position flood writes at most 20 + 1/s
# `position_jump` lines instead of one per packet.
EVENT_BURST = 20
EVENT_REFILL_PER_S = 1.0
SUPPRESSED_REPORT_WALL_S = 5.0
# never limited: the flight's life cycle, one of each per run or per aircraft
UNLIMITED_EVENTS = frozenset({"start", "exit", "fatal", "signal", "interrupted", "engage", "engage_failed",
                              "release_all", "release", "watchdog", "sitl_started", "sitl_stopped", "link_started",
                              "recording_failed", "events_suppressed", "summary_failed"})


class RunFolderError(Exception):
    """The run folder cannot be used (exists and is not empty, read-only, name too long): one line naming the folder
    and the fix."""


def utc_stamp(now: datetime | None = None) -> str:
    """UTC stamp for folder names, e.g. 20261214T175012Z."""
    now = now or datetime.now(timezone.utc)
    return now.strftime("%Y%m%dT%H%M%SZ")


def default_run_dir(mission_name: str, root: str | os.PathLike = "runs", now: datetime | None = None) -> Path:
    """runs/<mission>-<UTC stamp>/, the mission part cut to MISSION_NAME_MAX_BYTES, with a numeric suffix if that
    folder already exists."""
    safe = "".join(ch if (ch.isalnum() or ch in "-_.") else "_" for ch in str(mission_name)) or "mission"
    safe = safe.encode("utf-8")[:MISSION_NAME_MAX_BYTES].decode("utf-8", errors="ignore")
    base = Path(root) / f"{safe}-{utc_stamp(now)}"
    candidate, k = base, 1
    while candidate.exists():
        candidate = Path(f"{base}-{k}")
        k += 1
    return candidate


def check_new_run_dir(run_dir: str | os.PathLike) -> Path:
    """A run folder must be new or empty: a second flight never mixes into the files of a first (the tlog would
    carry both). RunFolderError names the folder and the fix."""
    path = Path(run_dir)
    if path.exists() and not path.is_dir():
        raise RunFolderError(f"--out {path}: exists and is not a folder. Fix: give a new folder name")
    if path.is_dir() and any(path.iterdir()):
        raise RunFolderError(f"--out {path}: the folder exists and is not empty (a run folder holds one flight). "
                             "Fix: give a new folder name, or delete that folder")
    return path


def json_safe(value):
    """numpy scalars/arrays → Python; NaN/inf → None (JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return [json_safe(v) for v in value.tolist()]
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, set):
        return sorted(json_safe(v) for v in value)
    return value


def write_atomic(path: str | os.PathLike, write) -> Path:
    """Replace `path` as a whole: write(fh) into a temporary file beside it, fsync, rename over (a reader, or a kill
    at any moment, sees the old file or the new one, never half of one). OSError is the caller's."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    try:                         # the rename itself durable too (a power cut); not every file system allows it
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass
    return path


class EventLimiter:
    """A token bucket per key: `burst` at once, `refill_per_s` sustained; what it refuses is counted."""

    def __init__(self, burst: int = EVENT_BURST, refill_per_s: float = EVENT_REFILL_PER_S, clock=time.monotonic):
        if burst < 1 or not refill_per_s > 0:
            raise ValueError(f"burst must be >= 1 and refill_per_s > 0 (got {burst}, {refill_per_s})")
        self.burst, self.refill_per_s, self._clock = int(burst), float(refill_per_s), clock
        self._tokens: dict = {}          # key -> (tokens, clock at the last update)
        self.pending: dict = {}          # key -> refused since the last report
        self.total: dict = {}            # key -> refused in all

    def allow(self, key) -> bool:
        now = self._clock()
        tokens, then = self._tokens.get(key, (float(self.burst), now))
        tokens = min(float(self.burst), tokens + (now - then) * self.refill_per_s)
        if tokens >= 1.0:
            self._tokens[key] = (tokens - 1.0, now)
            return True
        self._tokens[key] = (tokens, now)
        self.pending[key] = self.pending.get(key, 0) + 1
        self.total[key] = self.total.get(key, 0) + 1
        return False

    def take_pending(self) -> dict:
        pending, self.pending = self.pending, {}
        return pending


def suppressed_by_kind(counts: dict) -> dict:
    """{(kind, sysid): n} -> {kind: {sysid or "-": n}} (JSON keys)."""
    out: dict = {}
    for (kind, sysid), n in sorted(counts.items(), key=lambda kv: (kv[0][0], str(kv[0][1]))):
        out.setdefault(kind, {})["-" if sysid is None else str(sysid)] = int(n)
    return out


class RunRecorder:
    """Owns the run folder. `event` is thread-safe and flushes every line (a crash keeps what happened); no method
    raises on a failing write (`record_failure`)."""

    def __init__(self, run_dir: str | os.PathLike, limiter: EventLimiter | None = None, warn=None):
        self.run_dir = Path(run_dir)
        self.plots_dir = self.run_dir / "plots"
        self._lock = threading.RLock()    # re-entrant: a signal handler (cli.py) may record an event while the
                                          # main thread it interrupted is inside event()
        self._files_lock = threading.Lock()   # summary.json and history.npz: one writer at a time, never holding
                                              # _lock (an fsync on a slow disk must not block event())
        self.event_counts: dict[str, int] = {}
        self.limiter = limiter or EventLimiter()
        self._last_report_wall_s = time.monotonic()
        self.failures: list[dict] = []    # recording_failed: {file, reason, wall_time_utc}
        self._failed_files: set[str] = set()
        self._warn = warn if warn is not None else _warn_stderr
        self._warned = False
        self._final_summary = False
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self._events = open(self.run_dir / "events.jsonl", "a", encoding="utf-8")
        except OSError as exc:
            raise RunFolderError(f"--out {self.run_dir}: cannot write there ({exc.strerror or exc}). Fix: give a "
                                 "folder you can write to, on a disk with free space") from None

    @property
    def tlog_path(self) -> Path:
        return self.run_dir / "fleet.tlog"

    @property
    def summary_path(self) -> Path:
        return self.run_dir / "summary.json"

    @property
    def history_path(self) -> Path:
        return self.run_dir / "history.npz"

    # -- failures ------------------------------------------------------------------------------------------------
    def record_failure(self, file: str, reason) -> None:
        """A file of the run folder could not be written: kept (summary.json `recording_failed`), an event if
        events.jsonl still works, one warning on stderr for the whole run. Once per file."""
        reason = f"{type(reason).__name__}: {reason}" if isinstance(reason, BaseException) else str(reason)
        with self._lock:
            if file in self._failed_files:
                return
            self._failed_files.add(file)
            entry = {"file": file, "reason": reason,
                     "wall_time_utc": datetime.now(timezone.utc).isoformat(timespec="milliseconds")}
            self.failures.append(entry)
            warn = not self._warned
            self._warned = True
        if warn:
            self._warn(f"dscvf-gcs: WARNING: recording degraded, {file} can no longer be written ({reason}); the "
                       "flight and the hand-back go on, summary.json lists what was lost (recording_failed)")
        self.event("recording_failed", file=file, reason=reason)

    def file_failed(self, file: str) -> bool:
        return file in self._failed_files

    # -- writing -------------------------------------------------------------------------------------------------
    def write_resolved_mission(self, resolved: dict) -> Path:
        """mission.resolved.yaml; at the start of a run, so an OSError here is the caller's (a folder that cannot
        be written is one clear error before any aircraft is engaged)."""
        path = self.run_dir / "mission.resolved.yaml"
        with open(path, "w", encoding="utf-8") as fh:
            yaml.safe_dump(json_safe(resolved), fh, sort_keys=False)
        return path

    def event(self, kind: str, **fields) -> dict:
        """Append {"event": kind, "wall_time_utc": ..., **fields} to events.jsonl and flush; rate-limited per
        (kind, sysid) unless in UNLIMITED_EVENTS (what is held back is counted: `events_suppressed`)."""
        record = {"event": str(kind), "wall_time_utc": datetime.now(timezone.utc).isoformat(timespec="milliseconds")}
        record.update(json_safe(fields))
        with self._lock:
            self.event_counts[kind] = self.event_counts.get(kind, 0) + 1
            if kind in UNLIMITED_EVENTS or self.limiter.allow((str(kind), _sysid_key(fields.get("sysid")))):
                self._write_line(record)
            if time.monotonic() - self._last_report_wall_s >= SUPPRESSED_REPORT_WALL_S:
                self.report_suppressed()
        return record

    def _write_line(self, record: dict) -> None:
        if self._events.closed:
            return
        try:
            self._events.write(json.dumps(record, sort_keys=False) + "\n")
            self._events.flush()
        except (OSError, ValueError) as exc:
            try:
                self._events.close()
            except (OSError, ValueError):
                pass
            self.record_failure("events.jsonl", exc)

    def report_suppressed(self) -> None:
        """The events held back since the last report, as one `events_suppressed` event (none: nothing written)."""
        with self._lock:
            self._last_report_wall_s = time.monotonic()
            pending = self.limiter.take_pending()
            if pending:
                self.event("events_suppressed", counts=suppressed_by_kind(pending),
                           limit={"burst": self.limiter.burst, "per_s": self.limiter.refill_per_s})

    def recording_status(self) -> dict:
        """summary.json's `recording_failed` and `events_suppressed` (every event held back, by kind and sysid)."""
        with self._lock:
            return {"recording_failed": [dict(f) for f in self.failures],
                    "events_suppressed": suppressed_by_kind(self.limiter.total)}

    def write_summary(self, summary: dict, final: bool = True) -> Path | None:
        """summary.json, replaced atomically. A partial one (final=False) never replaces the final one. None when
        it could not be written (recorded as a failure; a later write is tried again)."""
        data = json.dumps(json_safe(summary), indent=2).encode("utf-8")
        with self._files_lock:
            if self._final_summary and not final:
                return None
            try:
                write_atomic(self.summary_path, lambda fh: fh.write(data))
            except OSError as exc:
                self.record_failure("summary.json", exc)
                return None
            self._final_summary = self._final_summary or final
        return self.summary_path

    def write_history(self, history: History) -> Path | None:
        """history.npz, replaced atomically; None when it could not be written (recorded)."""
        arrays = history.snapshot()
        with self._files_lock:
            try:
                return write_atomic(self.history_path, lambda fh: np.savez_compressed(fh, **arrays))
            except OSError as exc:
                self.record_failure("history.npz", exc)
                return None

    def close(self) -> None:
        with self._lock:
            self.report_suppressed()
            if not self._events.closed:
                try:
                    self._events.close()
                except (OSError, ValueError) as exc:
                    self.record_failure("events.jsonl", exc)


def _sysid_key(sysid):
    try:
        return int(sysid)
    except (TypeError, ValueError):
        return None if sysid is None else str(sysid)


def _warn_stderr(text: str) -> None:
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        pass


@dataclass
class History:
    """Per-step time series kept for the plots (vehicle time; arrays over the mission fleet)."""

    sysids: list[int]
    t_s: list = field(default_factory=list)
    pos_m: list = field(default_factory=list)
    controlled: list = field(default_factory=list)
    path_error_m: list = field(default_factory=list)
    coordination_error: list = field(default_factory=list)
    gamma: list = field(default_factory=list)
    roll_deg: list = field(default_factory=list)
    bank_cmd_deg: list = field(default_factory=list)
    w: list = field(default_factory=list)
    # the bank command's terms (nan where not given): the course θ, the field's θ_d and u, and ẇ
    course_deg: list = field(default_factory=list)
    course_cmd_deg: list = field(default_factory=list)
    turn_rate_cmd_dps: list = field(default_factory=list)
    wdot: list = field(default_factory=list)

    def append(self, t_s, pos_m, controlled, path_error_m, coordination_error, gamma, roll_deg, bank_cmd_deg,
               w=None, course_deg=None, course_cmd_deg=None, turn_rate_cmd_dps=None, wdot=None):
        self.t_s.append(float(t_s))
        self.pos_m.append(np.array(pos_m, dtype=float))
        self.controlled.append(np.array(controlled, dtype=bool))
        self.path_error_m.append(np.array(path_error_m, dtype=float))
        self.coordination_error.append(np.array(coordination_error, dtype=float))
        self.gamma.append(np.array(gamma, dtype=float))
        self.roll_deg.append(np.array(roll_deg, dtype=float))
        self.bank_cmd_deg.append(np.array(bank_cmd_deg, dtype=float))
        for name, value in (("w", w), ("course_deg", course_deg), ("course_cmd_deg", course_cmd_deg),
                            ("turn_rate_cmd_dps", turn_rate_cmd_dps), ("wdot", wdot)):
            getattr(self, name).append(np.full(len(self.sysids), np.nan) if value is None
                                       else np.array(value, dtype=float))

    SERIES = ("t_s", "pos_m", "controlled", "path_error_m", "coordination_error", "gamma", "roll_deg",
              "bank_cmd_deg", "w", "course_deg", "course_cmd_deg", "turn_rate_cmd_dps", "wdot")

    def arrays(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name))

    def snapshot(self) -> dict:
        """Every series cut to the steps all of them have (another thread may be appending one step), as arrays,
        with `sysids`."""
        series = {n: list(getattr(self, n)) for n in self.SERIES}
        steps = min(len(v) for v in series.values())
        return {"sysids": np.asarray(self.sysids), **{n: np.asarray(v[:steps]) for n, v in series.items()}}

    def save(self, path: str | os.PathLike) -> Path:
        """history.npz: the per-step series (vehicle time) for later analysis."""
        np.savez_compressed(path, **self.snapshot())
        return Path(path)


def gamma_plot_note(history: History) -> str | None:
    """Why gamma.png is not written (None: it has content): no commanded step of the flight had an avoidance
    episode with a latched γ (DSCVF.md R5; the tower guard alone latches none)."""
    if not history.t_s:
        return "not written: no step was recorded"
    gam = np.where(history.arrays("controlled"), history.arrays("gamma"), np.nan)
    if np.isfinite(gam).any():
        return None
    return (f"not written: none of the {len(history.t_s)} recorded steps had an avoidance episode with a latched "
            "γ (the tower guard's corrections latch none)")


def write_plots(plots_dir: str | os.PathLike, history: History, path_points_m: list[np.ndarray],
                obstacle_center_m: np.ndarray, obstacle_radius_m: np.ndarray,
                repulsive_radius_m: np.ndarray | None = None) -> list[Path]:
    """trajectories.png (ENU with paths, obstacles and repulsive boundaries), errors.png (path and coordination),
    gamma.png (only when some episode latched a γ: gamma_plot_note), roll.png; each sysid in its own colour in
    every plot (palette.py). Returns the files written; nothing is written without samples."""
    if not history.t_s:
        return []
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from dscvf_gcs.palette import sysid_colour

    out = Path(plots_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = history.arrays("t_s")
    t = t - t[0]
    pos = history.arrays("pos_m")
    ctrl = history.arrays("controlled")
    labels = [f"sysid {s}" for s in history.sysids]
    colours = [sysid_colour(s) for s in history.sysids]
    written = []

    fig, ax = plt.subplots(figsize=(7, 7))
    for pts in path_points_m:
        ax.plot(pts[:, 0], pts[:, 1], "k--", lw=0.8, alpha=0.6)
    for j, (c, r) in enumerate(zip(np.asarray(obstacle_center_m).reshape(-1, 2), np.asarray(obstacle_radius_m))):
        ax.add_patch(plt.Circle(c, r, color="tab:red", alpha=0.35))
        if repulsive_radius_m is not None:
            ax.add_patch(plt.Circle(c, float(repulsive_radius_m[j]), fill=False, ls=":", color="tab:red"))
    for i, label in enumerate(labels):
        ax.plot(pos[:, i, 0], pos[:, i, 1], lw=1.0, label=label, color=colours[i])
        ax.plot(pos[-1, i, 0], pos[-1, i, 1], "o", ms=4, color=colours[i])
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title("trajectories (ENU)")
    ax.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / "trajectories.png"))

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    pe = np.where(ctrl, history.arrays("path_error_m"), np.nan)
    ce = np.where(ctrl, history.arrays("coordination_error"), np.nan)
    for i, label in enumerate(labels):
        a1.plot(t, pe[:, i], lw=0.8, label=label, color=colours[i])
        a2.plot(t, ce[:, i], lw=0.8, label=label, color=colours[i])
    a1.set_ylabel("path error [m]")
    a2.set_ylabel("coordination error c_i [w]")
    a2.set_xlabel("vehicle time [s]")
    a1.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / "errors.png"))

    if gamma_plot_note(history) is None:
        fig, ax = plt.subplots(figsize=(8, 3.5))
        gam = np.where(ctrl, history.arrays("gamma"), np.nan)
        for i, label in enumerate(labels):
            if np.isfinite(gam[:, i]).any():
                ax.plot(t, gam[:, i], ".", ms=3, label=label, color=colours[i])
        ax.set_ylabel("latched γ (normalised)")
        ax.set_xlabel("vehicle time [s]")
        ax.set_xlim(t[0], max(t[-1], t[0] + 1e-3))
        ax.legend(loc="best", fontsize=8)
        written.append(_save(fig, out / "gamma.png"))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    roll = history.arrays("roll_deg")
    bank = np.where(ctrl, history.arrays("bank_cmd_deg"), np.nan)
    for i, label in enumerate(labels):
        ax.plot(t, roll[:, i], lw=0.8, label=f"{label} roll", color=colours[i])
        ax.plot(t, bank[:, i], lw=0.6, ls="--", color=colours[i])
    ax.set_ylabel("roll / bank for u [deg]")
    ax.set_xlabel("vehicle time [s]")
    ax.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / "roll.png"))
    return written


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


