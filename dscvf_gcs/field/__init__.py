"""The DSCVF field library: pure, vectorised math (numpy/scipy only; no I/O, no clocks). See DSCVF.md."""
from .cooperative import (complete_graph, consensus_term, edges_graph, even_offsets, laplacian_edges, line_graph,
                          path_field, ring_graph, sub_laplacian)
from .dscvf import (Commands, Coordination, FieldMemory, Obstacles, RobotStates, Sensed, dscvf_step,
                    with_robot_velocities)
from .episodes import EpisodeTable
from .heading import wrap_angle
from .limit_circles import limit_circle_clearance, limit_circles
from .options import FieldOptions

__all__ = [
    "laplacian_edges", "sub_laplacian",
    "FieldOptions", "RobotStates", "Obstacles", "Sensed", "Coordination", "FieldMemory", "Commands",
    "EpisodeTable", "dscvf_step", "with_robot_velocities", "ring_graph", "complete_graph", "line_graph",
    "edges_graph", "even_offsets",
    "consensus_term", "path_field", "limit_circles", "limit_circle_clearance", "wrap_angle",
]
