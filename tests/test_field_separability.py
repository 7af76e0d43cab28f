"""Separability: the fleet-vectorised step equals, robot by robot, a step with only that robot (N = 1) given its own
state, c_i from its graph neighbours' w alone, the sensed discs within range, the obstacles and its own episode
memory. This is the distributed claim of the algorithm (each robot could run the field on board)."""
from __future__ import annotations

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
    consensus_term,
    dscvf_step,
    edges_graph,
    even_offsets,
)
from dscvf_gcs.field.paths import Circle

N = 7
EDGES = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (6, 0), (0, 3)]
PATHS = [Circle(5.0), Circle(4.0, (1.0, 0.5), clockwise=False)]
OBSTACLES = Obstacles(np.array([[5.0, 0.0], [0.0, -5.0], [-3.5, 3.5]]), np.array([0.8, 0.5, 0.6]))


def single(i, robots, mem, sensed, w_star, options, dt):
    """The N = 1 call for robot i, built from what robot i alone would know."""
    neighbours = sorted({b for a, b in EDGES if a == i} | {a for a, b in EDGES if b == i})
    local = [i] + neighbours
    star = edges_graph(len(local), [(0, k) for k in range(1, len(local))])
    c_i = consensus_term(mem.w[local], Coordination(star, w_star[local]))[:1]
    coordination = Coordination(sp.csr_matrix((1, 1)), w_star[[i]], consensus=c_i)
    gap = np.hypot(*(sensed.pos_m - robots.pos_m[i]).T)
    near = gap <= options.sensing_range_m
    sensed_i = Sensed(sensed.pos_m[near], sensed.radius_m[near], sensed.priority[near], sensed.cooperative[near],
                      sensed.vel_mps[near])
    one = RobotStates(robots.pos_m[[i]], robots.course_rad[[i]], robots.speed_mps[[i]], robots.turn_limit_rps[[i]],
                      robots.safety_radius_m[[i]], robots.priority[[i]], robots.path_index[[i]])
    return dscvf_step(PATHS, one, mem.select([i], robots.priority[[i]]), OBSTACLES, sensed_i, coordination,
                      options, dt)


FIELDS = ("course_cmd_rad", "turn_rate_cmd_rps", "wdot", "gamma", "path_error_m", "coordination_error")
FLAGS = ("saturated", "avoiding", "degenerate")


@pytest.mark.parametrize("options", [
    FieldOptions(k_s=1.5, k_theta=20.0, sensing_range_m=4.0),
    FieldOptions(k_s=2.0, k_theta=20.0, avoidance="symmetric", sensing_range_m=3.0, gamma="adaptive-unlatched"),
    FieldOptions(k_theta=5.0, law="feedforward", bump="smooth", gamma=1.0, length_scale_m=5.0),
    FieldOptions(k_s=1.5, k_theta=20.0, sensing_range_m=4.0, trigger="relative", gamma_margin_m=0.1),
    FieldOptions(k_s=2.0, k_theta=20.0, avoidance="symmetric", trigger="relative", trigger_horizon_turns=1.0,
                 gamma="adaptive-unlatched", gamma_margin_m=0.2, law="feedforward"),
], ids=["paper", "symmetric-unlatched", "feedforward-smooth-fixed", "relative-margin", "relative-symmetric-ff"])
def test_vectorised_step_equals_per_robot_steps(options):
    rng = np.random.default_rng(11)
    w_star = even_offsets(N, 2 * np.pi)
    w = w_star + rng.normal(0, 0.3, N)
    path_index = np.array([0, 0, 1, 0, 1, 0, 0])
    pos = np.array([PATHS[p].f(w[i]) for i, p in enumerate(path_index)]) + rng.normal(0, 0.4, (N, 2))
    course = rng.uniform(-np.pi, np.pi, N)
    for a, b in ((3, 4), (0, 1)):                               # two close head-on pairs: robot-robot episodes
        pos[b] = pos[a] + [1.2, 0.3]
        course[a], course[b] = np.arctan2(0.3, 1.2), np.arctan2(-0.3, -1.2)
    robots = RobotStates(pos, course, np.full(N, 1.0), rng.uniform(1.0, 3.0, N), np.full(N, 0.2),
                         rng.permutation(40)[:N], path_index)
    coordination = Coordination(edges_graph(N, EDGES), w_star)
    mem = FieldMemory.initial(w)
    dt = 0.02
    compared_with_episodes = 0
    robot_pairs_seen = 0
    for step in range(150):
        sensed = Sensed.from_robots(robots)
        cmd, new_mem = dscvf_step(PATHS, robots, mem, OBSTACLES, sensed, coordination, options, dt)
        if step % 10 == 0:
            compared_with_episodes += int(cmd.avoiding.any())
            robot_pairs_seen += int(np.any(mem.episodes.code & (1 << 41)))     # kind bit: a sensed-disc episode
            for i in range(N):
                cmd_i, mem_i = single(i, robots, mem, sensed, w_star, options, dt)
                for name in FIELDS:
                    np.testing.assert_allclose(getattr(cmd_i, name), getattr(cmd, name)[[i]], rtol=0, atol=1e-12,
                                               err_msg=f"{name} of robot {i} at step {step}")
                for name in FLAGS:
                    assert getattr(cmd_i, name)[0] == getattr(cmd, name)[i], (name, i, step)
                np.testing.assert_allclose(mem_i.w, new_mem.w[[i]], rtol=0, atol=1e-12)
                own = new_mem.episodes.select_robots(robots.priority[[i]])
                assert np.array_equal(mem_i.episodes.code, own.code)
                np.testing.assert_allclose(mem_i.episodes.gamma, own.gamma, rtol=0, atol=1e-12)
                assert np.array_equal(mem_i.episodes.side, own.side)
        mem = new_mem
        robots.course_rad = robots.course_rad + cmd.turn_rate_cmd_rps * dt
        robots.pos_m = robots.pos_m + dt * np.stack([np.cos(robots.course_rad), np.sin(robots.course_rad)], 1)
    assert compared_with_episodes >= 3          # the comparison covered steps with live avoidance episodes
    assert robot_pairs_seen >= 1                # including robot-robot ones


def test_fleet_order_does_not_matter():
    """Episodes are keyed by priority, so permuting the robots permutes the commands and nothing else."""
    options = FieldOptions(k_s=1.5, k_theta=20.0)
    rng = np.random.default_rng(5)
    w_star = even_offsets(N, 2 * np.pi)
    pos = np.array(PATHS[0].f(w_star)) * 1.05
    pos[1] = pos[0] + [0.3, 0.8]
    robots = RobotStates(pos, rng.uniform(-np.pi, np.pi, N), np.ones(N), np.full(N, 2.0), np.full(N, 0.3),
                         np.arange(N) * 3, np.zeros(N, int))
    mem = FieldMemory.initial(w_star)
    cmd, mem = dscvf_step(PATHS, robots, mem, OBSTACLES, Sensed.from_robots(robots),
                          Coordination(edges_graph(N, EDGES), w_star), options, 0.02)
    perm = rng.permutation(N)
    inv = np.argsort(perm)
    edges_p = [(inv[a], inv[b]) for a, b in EDGES]
    robots_p = RobotStates(robots.pos_m[perm], robots.course_rad[perm], robots.speed_mps[perm],
                           robots.turn_limit_rps[perm], robots.safety_radius_m[perm], robots.priority[perm],
                           robots.path_index[perm])
    cmd2, mem2 = dscvf_step(PATHS, robots, mem, OBSTACLES, Sensed.from_robots(robots),
                            Coordination(edges_graph(N, EDGES), w_star), options, 0.02)
    cmd2p, mem2p = dscvf_step(PATHS, robots_p, FieldMemory(mem.w[perm], mem.episodes), OBSTACLES,
                              Sensed.from_robots(robots_p), Coordination(edges_graph(N, edges_p), w_star[perm]),
                              options, 0.02)
    assert cmd.avoiding.any()
    np.testing.assert_allclose(cmd2p.turn_rate_cmd_rps, cmd2.turn_rate_cmd_rps[perm], atol=1e-12)
    np.testing.assert_allclose(mem2p.w, mem2.w[perm], atol=1e-12)
    assert np.array_equal(mem2p.episodes.code, mem2.episodes.code)
