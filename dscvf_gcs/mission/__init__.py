"""Missions: schema (YAML, pydantic), aircraft profiles, geometry checks, geodetic frame, resolution to arrays.

    plan = resolve_mission(load_mission("missions/loiter.yaml"))   # raises MissionError naming field + fix
    print(plan.plan_text())
"""
from __future__ import annotations

import sys

from dscvf_gcs.field.paths import nearest_w

from .errors import MissionError, Problem
from .frame import LocalFrame, course_rad_to_heading_deg, heading_deg_to_course_rad, wind_velocity_mps
from .load import load_mission, mission_from_dict
from .profiles import AircraftProfile, load_profile_file, turn_radius_m, turn_rate_limit_rps
from .report import resolved_dict
from .resolve import Plan, resolve_mission, start_w
from .schema import Mission


def load_plan(path) -> Plan:
    """load_mission + resolve_mission."""
    return resolve_mission(load_mission(path))


def validate_main(path) -> int:
    """`dscvf-gcs validate FILE`: print the resolved plan (0) or every error, one line each (1). Anything else that
    goes wrong is one line too, exit 3: a bug of validate, never a traceback (tests/test_mission_corpus.py)."""
    try:
        plan = load_plan(path)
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
