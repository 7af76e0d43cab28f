"""Exact-arc integration and continuous minimum distances of the kinematic simulator (sim.kinematic and its
metrics)."""
import numpy as np
import pytest

from sim.kinematic import arc_step
from sim.kinematic.metrics import (
    ContinuousMonitor,
    arc_deviation_bound_m,
    arc_pair_distance_lower_bound_m,
    arc_point_distance_m,
    wrap_pi,
)


def _rk4_unicycle(pos, course, v, u, dt, substeps=4000):
    """Fine classical RK4 of ẋ = v cos θ, ẏ = v sin θ, θ̇ = u (u held)."""
    state = np.array([pos[0], pos[1], course], dtype=float)

    def rhs(s):
        return np.array([v * np.cos(s[2]), v * np.sin(s[2]), u])

    h = dt / substeps
    for _ in range(substeps):
        k1 = rhs(state)
        k2 = rhs(state + 0.5 * h * k1)
        k3 = rhs(state + 0.5 * h * k2)
        k4 = rhs(state + h * k3)
        state = state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return state[:2], state[2]


def _arc_points(p0, course, v, u, dt, count):
    """Dense samples of the exact arc at times t ∈ [0, dt] (analytic, independent of arc_step's formula)."""
    t = np.linspace(0.0, dt, count)
    if abs(u) < 1e-12:
        return p0 + v * t[:, None] * np.array([np.cos(course), np.sin(course)])
    x = p0[0] + v / u * (np.sin(course + u * t) - np.sin(course))
    y = p0[1] - v / u * (np.cos(course + u * t) - np.cos(course))
    return np.stack([x, y], axis=1)


@pytest.mark.parametrize("u", [0.0, 1e-9, 1e-4, -0.3, 1.0, -4.0, 12.0])
def test_arc_step_matches_fine_integration(u):
    pos = np.array([1.5, -2.0])
    course = 0.7
    v, dt = 3.0, 0.8
    new_pos, new_course = arc_step(pos[None], np.array([course]), np.array([v]), np.array([u]), dt)
    ref_pos, ref_course = _rk4_unicycle(pos, course, v, u, dt)
    assert np.allclose(new_pos[0], ref_pos, atol=1e-9, rtol=0)
    assert new_course[0] == pytest.approx(ref_course, abs=1e-12)


def test_arc_step_is_vectorised_and_continuous_at_zero_turn():
    rng = np.random.default_rng(1)
    n = 50
    pos = rng.normal(size=(n, 2))
    course = rng.uniform(-np.pi, np.pi, n)
    v = rng.uniform(0.5, 20, n)
    u = rng.uniform(-2, 2, n)
    new_pos, new_course = arc_step(pos, course, v, u, 0.05)
    for i in range(0, n, 7):
        ref, _ = _rk4_unicycle(pos[i], course[i], v[i], u[i], 0.05, substeps=200)
        assert np.allclose(new_pos[i], ref, atol=1e-9)
    # distance flown along the arc is v·dt; the chord is never longer
    assert np.all(np.linalg.norm(new_pos - pos, axis=1) <= v * 0.05 + 1e-12)
    a, _ = arc_step(pos, course, v, np.zeros(n), 0.05)
    b, _ = arc_step(pos, course, v, np.full(n, 1e-13), 0.05)
    assert np.allclose(a, b, atol=1e-12)


def test_arc_point_distance_against_dense_sampling():
    rng = np.random.default_rng(7)
    k = 400
    p0 = rng.uniform(-3, 3, size=(k, 2))
    course = rng.uniform(-np.pi, np.pi, k)
    v = rng.uniform(0.5, 5, k)
    u = rng.choice([0.0, 1e-6, 0.5, -1.5, 4.0, -9.0], size=k)
    dt = 1.2
    p1, _ = arc_step(p0, course, v, u, dt)
    point = rng.uniform(-6, 6, size=(k, 2))
    exact = arc_point_distance_m(p0, p1, course, v, u, dt, point)
    count = 20001
    for i in range(k):
        pts = _arc_points(p0[i], course[i], v[i], u[i], dt, count)
        sampled = np.min(np.linalg.norm(pts - point[i], axis=1))
        spacing = v[i] * dt / (count - 1)
        assert exact[i] <= sampled + 1e-9                      # never above the truth
        assert sampled - exact[i] <= 0.5 * spacing + 1e-9     # and as tight as the sampling can tell


def test_pair_lower_bound_against_dense_sampling():
    rng = np.random.default_rng(11)
    k = 300
    dt = 0.9
    pi0 = rng.uniform(-2, 2, size=(k, 2))
    pj0 = rng.uniform(-2, 2, size=(k, 2))
    ci, cj = rng.uniform(-np.pi, np.pi, (2, k))
    vi, vj = rng.uniform(0.5, 4, (2, k))
    ui, uj = rng.uniform(-3, 3, (2, k))
    pi1, _ = arc_step(pi0, ci, vi, ui, dt)
    pj1, _ = arc_step(pj0, cj, vj, uj, dt)
    dev_i = arc_deviation_bound_m(vi, ui, dt)
    dev_j = arc_deviation_bound_m(vj, uj, dt)
    bound = arc_pair_distance_lower_bound_m(pi0, pi1, dev_i, pj0, pj1, dev_j)
    for m in range(k):
        a = _arc_points(pi0[m], ci[m], vi[m], ui[m], dt, 4001)
        b = _arc_points(pj0[m], cj[m], vj[m], uj[m], dt, 4001)
        sampled = np.min(np.linalg.norm(a - b, axis=1))
        assert bound[m] <= sampled + 1e-9
        # tightness: the chords are within dev_i + dev_j of the arcs at every t, so the bound is below the truth by
        # at most twice that (+ the sampling resolution)
        resolution = (vi[m] + vj[m]) * dt / 4000
        assert sampled - bound[m] <= 2.0 * (dev_i[m] + dev_j[m]) + resolution + 1e-9


def test_monitor_catches_obstacle_pass_between_samples():
    # 10 m steps past an obstacle of radius 1 whose centre is 0.5 m off the track: both samples are ~5 m away.
    dt, v = 1.0, 10.0
    mon = ContinuousMonitor([0.0], [[5.0, 0.5]], [1.0], k_s=1.0, dt_s=dt)
    p0 = np.array([[0.0, 0.0]])
    p1, _ = arc_step(p0, np.zeros(1), np.array([v]), np.zeros(1), dt)
    mon.add_step(p0, p1, np.zeros(1), np.array([v]), np.zeros(1))
    mon.flush()
    sample_only = min(np.linalg.norm(p0[0] - [5, 0.5]), np.linalg.norm(p1[0] - [5, 0.5])) - 1.0
    assert sample_only > 3.0
    assert mon.min_obstacle_clearance_m[0] == pytest.approx(0.5 - 1.0, abs=1e-9)
    assert mon.obstacle_violations == 1
    assert mon.repulsive_entries == 1


def test_monitor_catches_obstacle_inside_a_turn():
    # A half turn of radius 2 around the origin: the arc's middle passes (0, 2); obstacle at (0, 2.6), r = 0.5.
    v, u = 2.0, 1.0
    dt = np.pi / u
    p0 = np.array([[2.0, 0.0]])
    course = np.array([np.pi / 2])
    p1, _ = arc_step(p0, course, np.array([v]), np.array([u]), dt)
    assert np.allclose(p1, [[-2.0, 0.0]], atol=1e-12)
    mon = ContinuousMonitor([0.05], [[0.0, 2.6]], [0.5], k_s=1.0, dt_s=dt)
    mon.add_step(p0, p1, course, np.array([v]), np.array([u]))
    mon.flush()
    assert mon.min_obstacle_clearance_m[0] == pytest.approx(0.6 - 0.5 - 0.05, abs=1e-9)
    assert mon.obstacle_violations == 0
    assert mon.repulsive_entries == 0


def test_monitor_catches_robot_crossing_between_samples():
    dt = 1.0
    p0 = np.array([[-5.0, 0.0], [0.0, -5.0]])
    course = np.array([0.0, np.pi / 2])
    v = np.array([10.0, 10.0])
    u = np.zeros(2)
    p1, _ = arc_step(p0, course, v, u, dt)
    r_c = np.array([0.5, 0.5])
    mon = ContinuousMonitor(r_c, np.zeros((0, 2)), np.zeros(0), k_s=1.0, dt_s=dt)
    mon.add_step(p0, p1, course, v, u)
    mon.flush()
    sample_only = min(np.linalg.norm(p0[0] - p0[1]), np.linalg.norm(p1[0] - p1[1])) - 1.0
    assert sample_only > 5.0
    assert mon.min_separation_m == pytest.approx([-1.0, -1.0], abs=1e-9)
    assert mon.separation_violations == 1


def test_monitor_counts_entries_not_steps():
    # A robot parked on a tight circle inside an obstacle's disc for many steps is one entry, not many.
    dt, v, u = 0.01, 1.0, 1.0
    mon = ContinuousMonitor([0.1], [[0.0, 0.0]], [3.0], k_s=1.0, dt_s=dt, chunk_steps=16)
    pos = np.array([[1.0, 0.0]])
    course = np.array([np.pi / 2])
    for _ in range(100):
        new_pos, new_course = arc_step(pos, course, np.array([v]), np.array([u]), dt)
        mon.add_step(pos, new_pos, course, np.array([v]), np.array([u]))
        pos, course = new_pos, new_course
    mon.flush()
    assert mon.obstacle_violations == 1
    assert mon.min_obstacle_clearance_m[0] == pytest.approx(-3.0 + 1.0 - 0.1, abs=1e-9)


def test_monitor_large_fleet_uses_candidate_pairs_and_agrees_with_dense():
    rng = np.random.default_rng(3)
    n = 120
    dt = 0.1
    pos = rng.uniform(0, 60, size=(n, 2))
    course = rng.uniform(-np.pi, np.pi, n)
    v = np.full(n, 5.0)
    r_c = np.full(n, 0.5)
    big = ContinuousMonitor(r_c, np.zeros((0, 2)), np.zeros(0), k_s=1.0, dt_s=dt, pair_watch_m=3.0)
    steps = []
    for _ in range(20):
        u = rng.uniform(-1, 1, n)
        new_pos, new_course = arc_step(pos, course, v, u, dt)
        big.add_step(pos, new_pos, course, v, u)
        steps.append((pos, new_pos, u))
        pos, course = new_pos, new_course
    big.flush()
    # dense reference over all pairs
    i, j = np.triu_indices(n, 1)
    ref = np.full(n, np.inf)
    for p0, p1, u in steps:
        dev = arc_deviation_bound_m(v, u, dt)
        d = arc_pair_distance_lower_bound_m(p0[i], p1[i], dev[i], p0[j], p1[j], dev[j]) - 1.0
        np.minimum.at(ref, i, d)
        np.minimum.at(ref, j, d)
    near = ref < 3.0 - 1.0                   # pairs inside the watch radius must be found exactly
    assert near.any()
    assert np.allclose(big.min_separation_m[near], ref[near], atol=1e-12)


def test_wrap_pi_range():
    x = np.linspace(-20, 20, 1001)
    y = wrap_pi(x)
    assert np.all(y > -np.pi) and np.all(y <= np.pi)
    assert np.allclose(np.sin(y), np.sin(x)) and np.allclose(np.cos(y), np.cos(x))
