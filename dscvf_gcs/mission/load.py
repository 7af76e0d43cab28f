"""Load and schema-validate a mission file (YAML) or mapping; errors name the file, the field and the fix."""
from __future__ import annotations

from pathlib import Path

import yaml
from pydantic import ValidationError

from .errors import MissionError, Problem, from_validation_error
from .schema import PATH_TAGS, Mission, all_field_names


def mission_from_dict(data: dict, source: str = "<mission>") -> Mission:
    """Validate a mapping against the schema; raises MissionError listing every problem."""
    if not isinstance(data, dict):
        raise MissionError(source, [Problem("error", "(top level)",
                                            f"a mission must be a YAML mapping, got {type(data).__name__}. "
                                            "Fix: start the file with keys such as name:, path:, vehicles:")])
    try:
        mission = Mission.model_validate(data)
    except ValidationError as exc:
        raise MissionError(source, from_validation_error(exc, all_field_names(), PATH_TAGS)) from None
    mission._source = source
    return mission


def load_mission(path: str | Path) -> Mission:
    """Read a mission YAML file. The file name in messages is the path as given (e.g. missions/loiter.yaml)."""
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise MissionError(source, [Problem("error", "(file)", f"cannot read: {exc.strerror}. "
                                            "Fix: check the path")]) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "(file)"
        raise MissionError(source, [Problem("error", where, f"not valid YAML ({getattr(exc, 'problem', exc)}). "
                                            "Fix: check indentation and brackets")]) from None
    return mission_from_dict(data, source)
