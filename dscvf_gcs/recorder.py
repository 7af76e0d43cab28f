"""The run folder (ARCHITECTURE.md "Interfaces"): mission.resolved.yaml, fleet.tlog (written by the link),
events.jsonl (flushed per event), summary.json and plots/*.png.
"""
from __future__ import annotations

import json
import math
import os
import threading
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import yaml


def utc_stamp(now: datetime | None = None) -> str:
    """UTC stamp for folder names, e.g. 20261214T175012Z."""
    now = now or datetime.now(timezone.utc)
    return now.strftime("%Y%m%dT%H%M%SZ")


def default_run_dir(mission_name: str, root: str | os.PathLike = "runs", now: datetime | None = None) -> Path:
    """runs/<mission>-<UTC stamp>/, with a numeric suffix if that folder already exists."""
    safe = "".join(ch if (ch.isalnum() or ch in "-_.") else "_" for ch in str(mission_name)) or "mission"
    base = Path(root) / f"{safe}-{utc_stamp(now)}"
    candidate, k = base, 1
    while candidate.exists():
        candidate = Path(f"{base}-{k}")
        k += 1
    return candidate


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


class RunRecorder:
    """Owns the run folder. `event` is thread-safe and flushes every line (a crash keeps what happened)."""

    def __init__(self, run_dir: str | os.PathLike):
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.plots_dir = self.run_dir / "plots"
        self._lock = threading.RLock()    # re-entrant: a signal handler (cli.py) may record an event while the
                                          # main thread it interrupted is inside event()
        self._events = open(self.run_dir / "events.jsonl", "a", encoding="utf-8")
        self.event_counts: dict[str, int] = {}

    @property
    def tlog_path(self) -> Path:
        return self.run_dir / "fleet.tlog"

    @property
    def summary_path(self) -> Path:
        return self.run_dir / "summary.json"

    def write_resolved_mission(self, resolved: dict) -> Path:
        path = self.run_dir / "mission.resolved.yaml"
        with open(path, "w", encoding="utf-8") as fh:
            yaml.safe_dump(json_safe(resolved), fh, sort_keys=False)
        return path

    def event(self, kind: str, **fields) -> dict:
        """Append {"event": kind, "wall_time_utc": ..., **fields} to events.jsonl and flush."""
        record = {"event": str(kind), "wall_time_utc": datetime.now(timezone.utc).isoformat(timespec="milliseconds")}
        record.update(json_safe(fields))
        line = json.dumps(record, sort_keys=False)
        with self._lock:
            self.event_counts[kind] = self.event_counts.get(kind, 0) + 1
            if not self._events.closed:
                self._events.write(line + "\n")
                self._events.flush()
        return record

    def write_summary(self, summary: dict) -> Path:
        tmp = self.summary_path.with_suffix(".json.tmp")
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(json_safe(summary), fh, indent=2)
        os.replace(tmp, self.summary_path)
        return self.summary_path

    def close(self) -> None:
        with self._lock:
            if not self._events.closed:
                self._events.close()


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

    def append(self, t_s, pos_m, controlled, path_error_m, coordination_error, gamma, roll_deg, bank_cmd_deg,
               w=None):
        self.t_s.append(float(t_s))
        self.pos_m.append(np.array(pos_m, dtype=float))
        self.controlled.append(np.array(controlled, dtype=bool))
        self.path_error_m.append(np.array(path_error_m, dtype=float))
        self.coordination_error.append(np.array(coordination_error, dtype=float))
        self.gamma.append(np.array(gamma, dtype=float))
        self.roll_deg.append(np.array(roll_deg, dtype=float))
        self.bank_cmd_deg.append(np.array(bank_cmd_deg, dtype=float))
        self.w.append(np.full(len(self.sysids), np.nan) if w is None else np.array(w, dtype=float))

    def arrays(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name))

    def save(self, path: str | os.PathLike) -> Path:
        """history.npz: the per-step series (vehicle time) for later analysis."""
        names = ("t_s", "pos_m", "controlled", "path_error_m", "coordination_error", "gamma", "roll_deg",
                 "bank_cmd_deg", "w")
        np.savez_compressed(path, sysids=np.asarray(self.sysids), **{n: self.arrays(n) for n in names})
        return Path(path)


def write_plots(plots_dir: str | os.PathLike, history: History, path_points_m: list[np.ndarray],
                obstacle_center_m: np.ndarray, obstacle_radius_m: np.ndarray,
                repulsive_radius_m: np.ndarray | None = None) -> list[Path]:
    """trajectories.png (ENU with paths, obstacles and repulsive boundaries), errors.png (path and coordination),
    gamma.png, roll.png. Returns the files written; nothing is written without samples."""
    if not history.t_s:
        return []
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out = Path(plots_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = history.arrays("t_s")
    t = t - t[0]
    pos = history.arrays("pos_m")
    ctrl = history.arrays("controlled")
    labels = [f"sysid {s}" for s in history.sysids]
    written = []

    fig, ax = plt.subplots(figsize=(7, 7))
    for pts in path_points_m:
        ax.plot(pts[:, 0], pts[:, 1], "k--", lw=0.8, alpha=0.6)
    for j, (c, r) in enumerate(zip(np.asarray(obstacle_center_m).reshape(-1, 2), np.asarray(obstacle_radius_m))):
        ax.add_patch(plt.Circle(c, r, color="tab:red", alpha=0.35))
        if repulsive_radius_m is not None:
            ax.add_patch(plt.Circle(c, float(repulsive_radius_m[j]), fill=False, ls=":", color="tab:red"))
    for i, label in enumerate(labels):
        ax.plot(pos[:, i, 0], pos[:, i, 1], lw=1.0, label=label)
        ax.plot(pos[-1, i, 0], pos[-1, i, 1], "o", ms=4)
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
        a1.plot(t, pe[:, i], lw=0.8, label=label)
        a2.plot(t, ce[:, i], lw=0.8, label=label)
    a1.set_ylabel("path error [m]")
    a2.set_ylabel("coordination error c_i [w]")
    a2.set_xlabel("vehicle time [s]")
    a1.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / "errors.png"))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    gam = history.arrays("gamma")
    for i, label in enumerate(labels):
        ax.plot(t, gam[:, i], ".", ms=2, label=label)
    ax.set_ylabel("latched γ (normalised)")
    ax.set_xlabel("vehicle time [s]")
    ax.legend(loc="best", fontsize=8)
    written.append(_save(fig, out / "gamma.png"))

    fig, ax = plt.subplots(figsize=(8, 3.5))
    roll = history.arrays("roll_deg")
    bank = np.where(ctrl, history.arrays("bank_cmd_deg"), np.nan)
    for i, label in enumerate(labels):
        line, = ax.plot(t, roll[:, i], lw=0.8, label=f"{label} roll")
        ax.plot(t, bank[:, i], lw=0.6, ls="--", color=line.get_color())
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


