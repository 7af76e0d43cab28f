"""Path catalogue (plug-in point: one module per family, each giving f, f′, f″ vectorised over w).

`make_path(spec)` builds a path from a mission's `path:` mapping, keyed by `type`; a new family registers its class
in PATH_TYPES and takes its spec keys (other than `type`) as constructor keywords.
"""
from __future__ import annotations

import inspect

from .base import Path
from .circle import Circle
from .ellipse import Ellipse
from .line import Line
from .lissajous import Lissajous
from .nearest import lap_aligned, nearest_w
from .spline import Spline

PATH_TYPES: dict[str, type[Path]] = {
    "circle": Circle,
    "ellipse": Ellipse,
    "lissajous": Lissajous,
    "line": Line,
    "spline": Spline,
}


def make_path(spec: dict) -> Path:
    """Build a path from {"type": name, **constructor keywords}; bad input raises ValueError naming the key."""
    if not isinstance(spec, dict) or "type" not in spec:
        raise ValueError(f"path: needs a 'type' key, one of {sorted(PATH_TYPES)} (got {spec!r})")
    kind = spec["type"]
    if kind not in PATH_TYPES:
        raise ValueError(f"path.type: unknown path type {kind!r}. Fix: use one of {sorted(PATH_TYPES)}")
    cls = PATH_TYPES[kind]
    params = {k: v for k, v in spec.items() if k != "type"}
    accepted = [p for p in inspect.signature(cls.__init__).parameters if p != "self"]
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ValueError(f"path.{unknown[0]}: not a {kind} parameter. Fix: use only {accepted}")
    try:
        return cls(**params)
    except TypeError as exc:
        raise ValueError(f"path ({kind}): {exc}. Fix: give the parameters {accepted}") from exc


__all__ = ["Path", "Circle", "Ellipse", "Lissajous", "Line", "Spline", "PATH_TYPES", "make_path", "nearest_w",
           "lap_aligned"]
