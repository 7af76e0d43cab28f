"""Validate and fly a folder of campaign missions: one sim.engine task per mission (local process pool or Ray).

A task never raises: a refusal records the first error line, a flight that raises records its error, both in the
mission's row. Rows come back as they finish and are ordered by mission index.
"""
from __future__ import annotations

import time
import traceback
from pathlib import Path as FsPath


def mission_task(index: int, file: str, seed: int, duration_s: float) -> dict:
    """The row of one mission: its description, then either `refused` or the flight's figures (or `error`)."""
    from dscvf_gcs.mission import load_plan
    from dscvf_gcs.mission.errors import MissionError
    from dscvf_gcs.mission.load import load_mission
    from sim.campaign.flight import fly

    row = {"index": index, "file": FsPath(file).name, "seed": seed}
    try:
        row.update(describe(load_mission(file)))
        plan = load_plan(file)
    except MissionError as exc:
        row["refused"] = first_error_line(exc)
        return row
    except Exception as exc:                       # a refusal the loader did not word: still a row, not a crash
        row["refused"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
        return row
    row["refused"] = None
    t0 = time.perf_counter()
    try:
        row["flight"] = fly(plan, duration_s, seed)
    except Exception as exc:
        row["flight"] = None
        row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
        row["traceback"] = traceback.format_exc().splitlines()[-3:]
    row["task_wall_s"] = time.perf_counter() - t0
    return row


def first_error_line(exc) -> str:
    errors = getattr(exc, "errors", None) or []
    if errors:
        return f"{errors[0].where}: {errors[0].message}"
    return str(exc).splitlines()[0]


def describe(mission) -> dict:
    """What the row says about a mission before it flies: path type and size, fleet, wind, graph, offsets."""
    from dscvf_gcs.field.paths import make_path
    from dscvf_gcs.mission.schema import EdgesGraph, SpacingOffsets
    path = mission.path
    try:
        geometry = make_path(path.model_dump())
    except ValueError:
        geometry = None
    size_m = None if geometry is None else float(geometry.extent_m())
    starts = None if geometry is None else ("on-path" if _starts_on_path(geometry, mission) else "off-path")
    graph = mission.coordination.graph
    offsets = mission.coordination.offsets
    types = sorted({v.type or "robot" for v in mission.vehicles})
    return {"path_type": path.type, "size_m": size_m, "n": len(mission.vehicles), "airframes": types,
            "wind_mps": float(mission.wind.speed_mps), "graph": "edges" if isinstance(graph, EdgesGraph) else graph,
            "offsets": "spacing" if isinstance(offsets, SpacingOffsets) else ("even" if offsets == "even" else "list"),
            "towers": len(mission.obstacles), "starts": starts,
            "field_gains": sorted(mission.field.model_dump(exclude_none=True, exclude={"length_scale_m"}))}


ON_PATH_M = 1.0      # a start this close to the mission's path counts as on it


def _starts_on_path(geometry, mission) -> bool:
    import numpy as np
    if geometry.period_w is None:
        lo, hi = geometry.sample_w(2)
        span = hi - lo
        w = np.linspace(lo - span, hi + 2.0 * span, 16384)
    else:
        w = geometry.sample_w(16384)
    pts = geometry.f(w)
    starts = np.array([v.start.pos_m for v in mission.vehicles], dtype=float)
    gaps = np.min(np.hypot(pts[None, :, 0] - starts[:, None, 0], pts[None, :, 1] - starts[:, None, 1]), axis=1)
    return bool(np.all(gaps < ON_PATH_M + float(np.max(np.hypot(*np.diff(pts, axis=0).T)))))


def run_engine(jobs: list[tuple], engine: str = "local", workers: int = 1):
    """Yield rows as they finish, one sim.engine task per mission; `jobs` are mission_task argument tuples. A task
    whose process died is run again (sim.engine.RETRIES); after that its row says `lost` with the error."""
    from sim import engine as campaign_engine
    by_index = {job[0]: job for job in jobs}
    for index, outcome in campaign_engine.run(mission_task, by_index, engine, workers):
        yield outcome_row(by_index[index], outcome)


def outcome_row(job: tuple, outcome) -> dict:
    """The mission's row from a sim.engine outcome: the task's own row, or an error row when it raised or was lost."""
    from sim.engine import Done, Lost
    if isinstance(outcome, Done):
        row = outcome.value
    else:
        row = {"index": job[0], "file": FsPath(job[1]).name, "refused": None, "flight": None,
               "error": outcome.error, "lost": isinstance(outcome, Lost)}
    if outcome.attempts > 1:
        row["attempts"] = outcome.attempts
    return row


def run_local(jobs: list[tuple], workers: int):
    """run_engine on the local process pool (workers=1: in this process)."""
    return run_engine(jobs, "local", workers)


def run_ray(jobs: list[tuple], workers: int | None):
    """run_engine as Ray tasks."""
    return run_engine(jobs, "ray", workers or 1)
