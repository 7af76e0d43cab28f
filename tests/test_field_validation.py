"""Bad arguments raise ValueError naming the argument (project rule: name the field and the fix)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from dscvf_gcs.field import (
    Coordination,
    FieldMemory,
    FieldOptions,
    Obstacles,
    RobotStates,
    Sensed,
    dscvf_step,
    edges_graph,
    ring_graph,
)
from dscvf_gcs.field.paths import Circle


def good():
    n = 3
    robots = RobotStates(np.array([[5.0, 0.0], [0.0, 5.0], [-5.0, 0.0]]), np.zeros(n), np.ones(n), np.ones(n),
                         np.full(n, 0.1), np.arange(n), np.zeros(n, int))
    return dict(paths=[Circle(5.0)], robots=robots, w_mem=FieldMemory.initial(np.zeros(n)),
                obstacles=Obstacles(np.array([[1.0, 1.0]]), np.array([0.5])), sensed=Sensed.from_robots(robots),
                coordination=Coordination(ring_graph(n), np.zeros(n)), options=FieldOptions(), dt_s=0.01)


def test_the_good_arguments_work():
    cmd, _ = dscvf_step(**good())
    assert cmd.turn_rate_cmd_rps.shape == (3,)


def with_robot(**change):
    args = good()
    args["robots"] = dataclasses.replace(args["robots"], **change)
    return args


@pytest.mark.parametrize("args, name", [
    (with_robot(course_rad=np.zeros(2)), "robots.course_rad"),
    (with_robot(speed_mps=np.ones((3, 1))), "robots.speed_mps"),
    (with_robot(pos_m=np.zeros((3, 3))), "robots.pos_m"),
    (with_robot(turn_limit_rps=np.array([1.0, 0.0, 1.0])), "robots.turn_limit_rps"),
    (with_robot(turn_limit_rps=np.array([1.0, -2.0, 1.0])), "robots.turn_limit_rps"),
    (with_robot(speed_mps=np.array([1.0, -1.0, 1.0])), "robots.speed_mps"),
    (with_robot(pos_m=np.array([[np.nan, 0.0], [0.0, 5.0], [-5.0, 0.0]])), "robots.pos_m"),
    (with_robot(priority=np.array([0, 1, 1])), "robots.priority"),
    (with_robot(priority=np.array([0.0, 1.0, 2.0])), "robots.priority"),
    (with_robot(path_index=np.array([0, 1, 0])), "robots.path_index"),
    (with_robot(safety_radius_m=np.array([0.1, -0.1, 0.1])), "robots.safety_radius_m"),
    (with_robot(static_safety_radius_m=np.array([0.1, -0.1, 0.1])), "robots.static_safety_radius_m"),
    (with_robot(static_safety_radius_m=np.full(2, 0.1)), "robots.static_safety_radius_m"),
])
def test_bad_robot_states_name_the_field(args, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        dscvf_step(**args)


def test_bad_other_arguments_name_the_argument():
    cases = []
    a = good(); a["w_mem"] = FieldMemory.initial(np.zeros(4)); cases.append((a, "w_mem.w"))
    a = good(); a["obstacles"] = Obstacles(np.zeros((2, 2)), np.ones(3)); cases.append((a, "obstacles.radius_m"))
    a = good(); a["obstacles"] = Obstacles(np.zeros((1, 2)), -np.ones(1)); cases.append((a, "obstacles.radius_m"))
    a = good(); a["sensed"] = Sensed(np.zeros((2, 2)), np.ones(2), np.array([0, 1]), np.ones(3, bool))
    cases.append((a, "sensed.cooperative"))
    a = good(); a["sensed"] = Sensed(np.zeros((2, 2)), np.ones(2), np.array([4, 4]), np.ones(2, bool))
    cases.append((a, "sensed.priority"))
    a = good(); a["coordination"] = Coordination(ring_graph(4), np.zeros(3))
    cases.append((a, "coordination.laplacian"))
    a = good(); a["coordination"] = Coordination(ring_graph(3), np.zeros(2)); cases.append((a, "coordination.w_star"))
    a = good(); a["coordination"] = Coordination(sp.csr_matrix((3, 3)), np.zeros(3), consensus=np.zeros(2))
    cases.append((a, "coordination.consensus"))
    a = good(); a["dt_s"] = -0.1; cases.append((a, "dt_s"))
    a = good(); a["paths"] = []; cases.append((a, "paths"))
    for args, name in cases:
        with pytest.raises(ValueError, match=name.replace(".", r"\.")):
            dscvf_step(**args)


@pytest.mark.parametrize("change, name", [
    (dict(law="pid"), "law"), (dict(avoidance="both"), "avoidance"), (dict(bump="square"), "bump"),
    (dict(reactive="printed"), "reactive"), (dict(gamma="latched"), "gamma"), (dict(gamma=-1.0), "gamma"),
    (dict(length_scale_m=0.0), "length_scale_m"), (dict(k_theta=-1.0), "k_theta"), (dict(k_c=float("nan")), "k_c"),
    (dict(sensing_range_m=-5.0), "sensing_range_m"), (dict(wdot_max=0.0), "wdot_max"),
])
def test_bad_options_name_the_option(change, name):
    with pytest.raises(ValueError, match=rf"FieldOptions\.{name}"):
        FieldOptions(**change)


def test_graph_builders_reject_bad_edges():
    with pytest.raises(ValueError, match="edges"):
        edges_graph(3, [(0, 3)])
    with pytest.raises(ValueError, match="self-loops"):
        edges_graph(3, [(1, 1)])
