"""Mission problems and their wording: "<file>: <field path>: <what is wrong> (got X). Fix: <what to do>"."""
from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:       # pydantic is loaded by the schema, not by reading a file (reader.py)
    from pydantic import ValidationError

# What to do, by the last key of the field path (the generic fallback names the key).
FIX_HINTS = {
    "lat_deg": "give the origin latitude in degrees, -90..90",
    "lon_deg": "give the origin longitude in degrees, -180..180",
    "radius_m": "give a radius in metres > 0",
    "center_m": "give [x, y] in metres (ENU about the origin)",
    "pos_m": "give [x, y] in metres (ENU about the origin)",
    "start_m": "give [x, y] in metres",
    "end_m": "give [x, y] in metres",
    "waypoints_m": "give at least 3 [x, y] points in metres, in flying order",
    "frequency": "give two positive integers [a, b] (the paper's Fig. 5 uses [3, 2])",
    "amplitude_m": "give two amplitudes in metres > 0, [A_x, A_y]",
    "sysid": "use a MAVLink system id 1..254, unique per vehicle",
    "roll_limit_deg": "give the bank limit in degrees, e.g. 35",
    "course_deg": "give the start course in degrees, counter-clockwise from east (not a compass heading)",
    "length_scale_m": "use 'auto' (path extent / 5) or a length in metres",
    "gamma": "use adaptive, adaptive-unlatched, reachable or a number (fixed level, normalised units)",
    "graph": "use ring, complete, line, none (independent vehicles) or {edges: [[sysid, sysid], ...]}",
    "offsets": "use even, {spacing_m: metres along the path} or a list with one w* per vehicle, in vehicle order",
    "spacing_m": "give the arc length between consecutive vehicles in metres > 0",
    "edges": "list pairs of vehicle sysids, e.g. [[1, 2], [2, 3]], or use graph: none for vehicles that fly "
             "without coordination",
    "type": "for path: circle, ellipse, lissajous, line or spline; for a vehicle: an aircraft profile name",
    "from_deg": "give the compass direction the wind comes from, 0..360",
    "rate_hz": "give the control rate in Hz > 0, e.g. 10",
    "start": "give start: {pos_m: [x, y], course_deg: θ} (course CCW from east)",
    "vehicles": "list at least one vehicle: {sysid: 1, type: aerosonde, start: {...}}",
    "obstacles": "list discs as {center_m: [x, y], radius_m: r, name: ...}",
}


@dataclass(frozen=True)
class Problem:
    level: str      # "error" | "warning" | "note" (what validate did not check, or where a value comes from)
    where: str      # field path, e.g. "vehicles[2].roll_limit_deg"
    message: str    # what is wrong and the fix

    def text(self, source: str) -> str:
        tag = {"error": "", "note": "note: "}.get(self.level, "warning: ")
        return f"{source}: {tag}{self.where}: {self.message}"


class MissionError(ValueError):
    """A mission that cannot be flown; `problems` holds every error (and the warnings found with them)."""

    def __init__(self, source: str, problems: list[Problem]):
        self.source = source
        self.problems = problems
        super().__init__("\n".join(p.text(source) for p in problems))

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.level == "error"]


def loc_text(loc: tuple, path_tags: tuple[str, ...] = ()) -> str:
    """('vehicles', 2, 'start', 'pos_m') -> 'vehicles[2].start.pos_m'; drops union tags such as 'circle'."""
    out = ""
    for i, part in enumerate(loc):
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in path_tags and i > 0 and loc[i - 1] == "path":
            continue
        elif not str(part).isidentifier() or str(part)[:1].isupper():
            continue   # union branch names, e.g. "literal['even']", "by-name" or a model class name
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def from_validation_error(exc: ValidationError, known_keys: set[str], path_tags: tuple[str, ...]) -> list[Problem]:
    problems: list[Problem] = []
    seen: set[tuple[str, str]] = set()
    for err in exc.errors():
        where = loc_text(tuple(err["loc"]), path_tags)
        kind = err["type"]
        key = next((p for p in reversed(err["loc"]) if isinstance(p, str)), "")
        got = err.get("input")
        if kind == "extra_forbidden":
            close = difflib.get_close_matches(key, sorted(known_keys), n=1, cutoff=0.6)
            hint = f"did you mean '{close[0]}'?" if close else "remove it or check the spelling"
            if key == "heading_deg":
                hint = "use course_deg (degrees counter-clockwise from east, DSCVF.md frames)"
            msg = f"unknown key. Fix: {hint}"
        elif kind == "missing":
            msg = f"is required. Fix: {FIX_HINTS.get(key, f'add {key}')}"
        elif kind == "union_tag_invalid":
            where = f"{where}.type"
            msg = f"unknown type {_short(err['ctx']['tag'])}. Fix: use one of {', '.join(path_tags)}"
        elif kind == "union_tag_not_found":
            where = f"{where}.type"
            msg = f"is required. Fix: add type: one of {', '.join(path_tags)}"
        else:
            msg = _value_message(err["msg"], key or where, got)
        if (where, msg) in seen:   # union branches can repeat one complaint
            continue
        seen.add((where, msg))
        problems.append(Problem("error", where, msg))
    return problems


def _short(value, limit: int = 60) -> str:
    """repr of a value, cut to one short line (a 10,000-item list is named by its length)."""
    if isinstance(value, (list, tuple)) and len(value) > 8:
        return f"a list of {len(value)} items"
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _value_message(raw: str, key: str, got) -> str:
    """A failed value: our validators' text (which may carry its own fix) or pydantic's, plus the value and a fix."""
    text = raw.removeprefix("Value error, ")
    text = text[:1].lower() + text[1:]
    if "(got" not in text and not isinstance(got, dict):
        text += f" (got {_short(got)})"
    if "Fix:" in text:
        return text
    if key in FIX_HINTS:
        fix = FIX_HINTS[key]
    elif text.startswith("must be "):
        fix = f"make {key} {text.removeprefix('must be ').split(' (got')[0]}"
    elif text.startswith("input should be "):
        fix = f"use {text.removeprefix('input should be ').split(' (got')[0].split(', unable')[0]}"
    else:
        fix = f"correct {key}"
    return f"{text}. Fix: {fix}"
