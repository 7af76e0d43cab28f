"""The separation guard between commanded robots (field/separation.py, `guard: aircraft`): the right-turn limit-circle
certificate, its bound, and what it does in the kinematic simulator (docs/design/decisions/separation-guard.md)."""
import dataclasses

import numpy as np
import pytest

from dscvf_gcs.field.guard import arc_step
from dscvf_gcs.field.separation import guard_separation, right_centres, separation_bound

RHO_M, V_MPS, RC_M, DT_S = 58.0, 20.0, 10.0, 0.1
U_BAR = V_MPS / RHO_M


def fleet(pos, course):
    n = len(pos)
    return (np.asarray(pos, float), np.asarray(course, float), np.full(n, V_MPS), np.full(n, U_BAR),
            np.full(n, RC_M))


def certificate_m(pos, course, margin_m=0.0):
    c = right_centres(np.asarray(pos, float), np.asarray(course, float), np.full(len(pos), RHO_M))
    return float(np.hypot(*(c[0] - c[1])) - 2 * RHO_M - 2 * RC_M - margin_m)


def random_pairs(rng, count):
    for _ in range(count):
        pos = rng.uniform(-400.0, 400.0, (2, 2))
        course = rng.uniform(-np.pi, np.pi, 2)
        yield pos, course


def test_a_certified_pair_turning_right_at_full_rate_never_comes_within_both_radii():
    rng = np.random.default_rng(3)
    checked = 0
    for pos, course in random_pairs(rng, 400):
        if certificate_m(pos, course) < 0.0:
            continue
        checked += 1
        p, th = pos.copy(), course.copy()
        closest = np.inf
        for _ in range(int(2 * np.pi / U_BAR / DT_S) + 2):            # one full turn: the circles repeat
            p, th = arc_step(p, th, np.full(2, V_MPS), np.full(2, -U_BAR), DT_S)
            closest = min(closest, float(np.hypot(*(p[0] - p[1]))))
        assert closest >= 2 * RC_M - 1e-6
    assert checked > 100


def test_the_bound_always_allows_the_full_right_turn_and_binds_only_when_the_centres_close():
    rng = np.random.default_rng(4)
    for pos, course in random_pairs(rng, 400):
        bound, h_min = separation_bound(*fleet(pos, course), np.ones(2, bool), DT_S, 0.0, np.inf)
        if np.isfinite(h_min[0]):                                         # a certified pair
            assert np.all(bound >= -U_BAR - 1e-12)                        # full right always satisfies it
    # far apart and diverging: nothing to do; head-on 120 m apart: both are held back from turning left
    apart = separation_bound(*fleet([[0.0, 0.0], [0.0, -400.0]], [0.3, -0.3]), np.ones(2, bool), DT_S, 0.0, np.inf)
    assert np.all(apart[0] > U_BAR)
    head_on = separation_bound(*fleet([[-60.0, 0.0], [60.0, 0.0]], [0.0, np.pi]), np.ones(2, bool), DT_S, 0.0,
                               np.inf)
    assert np.all(head_on[0] < U_BAR) and np.all(np.isfinite(head_on[1]))   # it binds: less left turn allowed


def test_uncertified_and_uncooperative_pairs_are_left_to_the_field():
    close = fleet([[0.0, 0.0], [0.0, -50.0]], [0.0, 0.0])                 # parallel 50 m apart: h < 0
    assert certificate_m(close[0], close[1]) < 0
    u = np.array([0.2, 0.2])
    assert np.array_equal(guard_separation(u, *close, np.ones(2, bool), DT_S, 0.0, np.inf)[0], u)
    head_on = fleet([[-60.0, 0.0], [60.0, 0.0]], [0.0, np.pi])
    assert np.array_equal(guard_separation(u, *head_on, np.array([True, False]), DT_S, 0.0, np.inf)[0], u)
    assert np.array_equal(guard_separation(u, *head_on, np.ones(2, bool), DT_S, 0.0, 100.0)[0], u)   # out of range
    lowered, changed = guard_separation(u, *head_on, np.ones(2, bool), DT_S, 0.0, np.inf)
    assert np.all(changed) and np.all(lowered < u)


@pytest.mark.slow
@pytest.mark.parametrize("angle_deg", [30, 60])
def test_shallow_crossings_keep_separation_with_the_guard_and_the_certificate_holds(angle_deg):
    """S2 at UAV scale: 30° and 60° crossings lose separation with the missions' options alone (-16.0 m, -7.1 m);
    with `guard: towers+aircraft` the pair keeps 2 r_c and its h (certified at the start) never goes negative."""
    from sim import kinematic
    from sim.bench import scenarios

    spec = scenarios.ScenarioSpec("S2", "uav", {"angle_deg": angle_deg}, 1, False)
    sc = scenarios.build(spec, 0).scenario
    sc.options = dataclasses.replace(sc.options, trigger="relative", gamma="reachable", w_episode="abreast",
                                     guard="towers+aircraft")
    result = kinematic.run(sc)
    assert kinematic.summarize(result)["fleet"]["separation_violations"] == 0
    rb = sc.robots
    rho = rb.speed_mps / rb.turn_limit_rps
    margin = 2 * rb.speed_mps[0] * sc.dt_s
    for pos, course in zip(result.pos_m, result.course_rad):
        c = right_centres(pos, course, rho)
        h = np.hypot(*(c[0] - c[1])) - rho.sum() - rb.safety_radius_m.sum() - margin
        assert h >= -2 * rb.speed_mps[0] * sc.dt_s        # sampled: within one step's motion of the centres
