"""Load and schema-validate a mission file (YAML) or mapping; errors name the file, the field and the fix.

Reading is bounded (reader.py); list sizes are capped before the schema sees them (limits.py), so no file costs
more than validate's bound of 2 s and 300 MB.
"""
from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

from . import limits as L
from .errors import MissionError, Problem, from_validation_error
from .reader import load_yaml_file
from .schema import PATH_TAGS, Mission, all_field_names

# (where, cap, why): list lengths refused before validation.
LIST_CAPS = (
    (("vehicles",), L.MAX_VEHICLES, f"one MAVLink network addresses {L.MAX_VEHICLES} aircraft (sysids 1..255 less "
     f"the GCS's own {L.GCS_SYSID})"),
    (("obstacles",), L.MAX_OBSTACLES, "validate's path checks are capped at this many towers"),
    (("coordination", "graph", "edges"), L.MAX_EDGES, f"the complete graph on {L.MAX_VEHICLES} vehicles has that many"),
    (("coordination", "offsets"), L.MAX_VEHICLES, "one w* per vehicle"),
    (("path", "waypoints_m"), L.MAX_WAYPOINTS, "validate's path checks are capped at this many waypoints"),
)


def _list_caps(data: dict) -> list[Problem]:
    out = []
    for keys, cap, why in LIST_CAPS:
        value = data
        for k in keys:
            value = value.get(k) if isinstance(value, dict) else None
        if isinstance(value, list) and len(value) > cap:
            out.append(Problem("error", ".".join(keys), f"has {len(value)} entries, more than {cap}: {why}. Fix: "
                               f"give at most {cap}"))
    return out


def mission_from_dict(data: dict, source: str = "<mission>") -> Mission:
    """Validate a mapping against the schema; raises MissionError listing every problem."""
    if not isinstance(data, dict):
        raise MissionError(source, [Problem("error", "(top level)",
                                            f"a mission must be a YAML mapping, got {type(data).__name__}. "
                                            "Fix: start the file with keys such as name:, path:, vehicles:")])
    capped = _list_caps(data)
    if capped:
        raise MissionError(source, capped)
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionError(source, from_validation_error(exc, all_field_names(), PATH_TAGS)) from None
    mission._source = source
    return mission


def load_mission(path: str | Path) -> Mission:
    """Read a mission YAML file. The file name in messages is the path as given (e.g. missions/loiter.yaml)."""
    return mission_from_dict(load_yaml_file(path), str(path))
