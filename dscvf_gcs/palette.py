"""One colour per sysid, the same in every plot (recorder.py, sim/kinematic/plots.py) and on the web map.

The colour is a function of the sysid alone, never of the order an aircraft is drawn in: sysid 3 is the same colour
in trajectories.png, errors.png, roll.png, gamma.png and on the page, whichever aircraft the fleet holds.
"""
from __future__ import annotations

# 20 colours that stay apart on white and on the map's dark background: the tab10 hues, then their darker and
# lighter companions (matplotlib's tab20 reordered so neighbouring sysids differ most)
_COLOURS = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
    "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5", "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5",
)


def sysid_colour(sysid: int) -> str:
    """'#rrggbb' of one sysid (MAVLink sysids start at 1; ids beyond 20 repeat the palette)."""
    return _COLOURS[(int(sysid) - 1) % len(_COLOURS)]


def sysid_colours(sysids) -> dict[int, str]:
    return {int(s): sysid_colour(s) for s in sysids}
