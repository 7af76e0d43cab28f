"""The DSCVF field library: pure, vectorised math (numpy/scipy only; no I/O, no clocks). See DSCVF.md.

Names are imported from their modules on first use (`from dscvf_gcs.field import dscvf_step`): a caller that needs
one module (e.g. field.physics for g) does not load the whole field."""
from __future__ import annotations

import importlib

from .limit_circles import limit_circle_clearance, limit_circles  # the function's name is its module's: bound now

_EXPORTS = {
    "complete_graph": "cooperative", "consensus_term": "cooperative", "edges_graph": "cooperative",
    "even_offsets": "cooperative", "laplacian_edges": "cooperative", "line_graph": "cooperative",
    "path_field": "cooperative", "ring_graph": "cooperative", "sub_laplacian": "cooperative",
    "Commands": "dscvf", "Coordination": "dscvf", "FieldMemory": "dscvf", "Obstacles": "dscvf",
    "RobotStates": "dscvf", "Sensed": "dscvf", "dscvf_step": "dscvf", "with_robot_velocities": "dscvf",
    "EpisodeTable": "episodes", "wrap_angle": "heading", "FieldOptions": "options",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["limit_circle_clearance", "limit_circles", *sorted(_EXPORTS)]
