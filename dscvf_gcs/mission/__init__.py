"""Missions: schema (YAML, pydantic), aircraft profiles, geometry checks, geodetic frame, resolution to arrays.

    plan = resolve_mission(load_mission("missions/loiter.yaml"))   # raises MissionError naming field + fix
    print(plan.plan_text())

The names below are imported on first use (PEP 562), so `dscvf-gcs validate` refuses a hostile file after reading it
with YAML alone, before numpy, scipy and pydantic are loaded (~1 s of CPU; ARCHITECTURE.md "Mission files: what
validate refuses").
"""
from __future__ import annotations

import importlib
import sys

_EXPORTS = {
    "nearest_w": "dscvf_gcs.field.paths",
    "MissionError": ".errors", "Problem": ".errors",
    "LocalFrame": ".frame", "course_rad_to_heading_deg": ".frame", "heading_deg_to_course_rad": ".frame",
    "wind_velocity_mps": ".frame",
    "load_mission": ".load", "mission_from_dict": ".load",
    "AircraftProfile": ".profiles", "load_profile_file": ".profiles", "turn_radius_m": ".profiles",
    "turn_rate_limit_rps": ".profiles",
    "resolved_dict": ".report",
    "Plan": ".resolve", "resolve_mission": ".resolve", "start_w": ".resolve",
    "Mission": ".schema",
}


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    globals()[name] = value
    return value


def load_plan(path):
    """load_mission + resolve_mission."""
    from .load import load_mission
    from .resolve import resolve_mission
    return resolve_mission(load_mission(path))


def validate_main(path) -> int:
    """`dscvf-gcs validate FILE`: print the resolved plan (0) or every error, one line each (1). Anything else that
    goes wrong is one line too, exit 3: a bug of validate, never a traceback (tests/test_mission_corpus.py)."""
    from .errors import MissionError
    from .reader import load_yaml_file
    try:
        data = load_yaml_file(path)                  # bounded, YAML only (reader.py)
        from .load import mission_from_dict
        from .resolve import resolve_mission
        plan = resolve_mission(mission_from_dict(data, str(path)))
    except MissionError as exc:
        print(str(exc), file=sys.stderr)
        count = len(exc.errors)
        print(f"{path}: invalid ({count} error{'s' if count != 1 else ''})", file=sys.stderr)
        return 1
    except Exception as exc:    # noqa: BLE001 - the last guard of the CLI: one line, not a traceback
        detail = (str(exc).splitlines() or [""])[0][:200]
        print(f"{path}: (file): internal error of validate ({type(exc).__name__}: {detail}). Fix: report it with "
              "the file", file=sys.stderr)
        return 3
    print(plan.plan_text())
    print(f"{path}: OK")
    return 0


__all__ = ["AircraftProfile", "LocalFrame", "Mission", "MissionError", "Plan", "Problem", "course_rad_to_heading_deg",
           "heading_deg_to_course_rad", "load_mission", "load_plan", "load_profile_file", "mission_from_dict",
           "nearest_w", "start_w", "resolve_mission", "resolved_dict", "turn_radius_m", "turn_rate_limit_rps",
           "validate_main", "wind_velocity_mps"]
