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


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_a_certified_pair_turning_to_its_side_at_full_rate_never_comes_within_both_radii(side):
    """Right (−1, the rules of the air) or left (+1, the outside of a clockwise loop): u = σ·ū holds the centres."""
    from dscvf_gcs.field.separation import side_centres
    rng = np.random.default_rng(3 if side < 0 else 5)
    checked = 0
    for pos, course in random_pairs(rng, 400):
        c = side_centres(pos, course, np.full(2, RHO_M), side)
        if np.hypot(*(c[0] - c[1])) - 2 * RHO_M - 2 * RC_M < 0.0:
            continue
        checked += 1
        p, th = pos.copy(), course.copy()
        closest = np.inf
        for _ in range(int(2 * np.pi / U_BAR / DT_S) + 2):            # one full turn: the circles repeat
            p, th = arc_step(p, th, np.full(2, V_MPS), np.full(2, side * U_BAR), DT_S)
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
    close = fleet([[0.0, 0.0], [0.0, -50.0]], [0.0, 0.6])                 # 50 m apart, converging 34°: h < 0
    assert certificate_m(close[0], close[1]) < 0
    assert np.all(np.isinf(separation_bound(*close, np.ones(2, bool), DT_S, 0.0, np.inf, in_file=True)[1]))
    u = np.array([0.2, 0.2])
    assert np.array_equal(guard_separation(u, *close, np.ones(2, bool), DT_S, 0.0, np.inf)[0], u)
    head_on = fleet([[-60.0, 0.0], [60.0, 0.0]], [0.0, np.pi])
    assert np.array_equal(guard_separation(u, *head_on, np.array([True, False]), DT_S, 0.0, np.inf)[0], u)
    assert np.array_equal(guard_separation(u, *head_on, np.ones(2, bool), DT_S, 0.0, 100.0)[0], u)   # out of range
    lowered, changed = guard_separation(u, *head_on, np.ones(2, bool), DT_S, 0.0, np.inf)
    assert np.all(changed) and np.all(lowered < u)


@pytest.mark.slow
@pytest.mark.parametrize("angle_deg", [30, 60])
@pytest.mark.parametrize("in_file", [False, True])
def test_shallow_crossings_keep_separation_with_the_guard_and_the_certificate_holds(angle_deg, in_file):
    """S2 at UAV scale: 30° and 60° crossings lose separation with the missions' options alone (-16.0 m, -7.1 m);
    with `guard: towers+aircraft` the pair keeps 2 r_c and its h (certified at the start) never goes negative: the
    circles' h, or with `separation_in_file` (one side, one ū) ‖Δc‖ − ‖Δr‖ (DSCVF.md 8.7)."""
    from sim import kinematic
    from sim.bench import scenarios

    spec = scenarios.ScenarioSpec("S2", "uav", {"angle_deg": angle_deg}, 1, False)
    sc = scenarios.build(spec, 0).scenario
    sc.options = dataclasses.replace(sc.options, trigger="relative", gamma="reachable", w_episode="abreast",
                                     guard="towers+aircraft", separation_in_file=in_file)
    result = kinematic.run(sc)
    assert kinematic.summarize(result)["fleet"]["separation_violations"] == 0
    rb = sc.robots
    rho = rb.speed_mps / rb.turn_limit_rps
    margin = 2 * rb.speed_mps[0] * sc.dt_s
    for pos, course in zip(result.pos_m, result.course_rad):
        c = right_centres(pos, course, rho)
        r = pos - c
        spread = np.hypot(*(r[0] - r[1])) if in_file else rho.sum()
        h = np.hypot(*(c[0] - c[1])) - spread - rb.safety_radius_m.sum() - margin
        assert h >= -2 * rb.speed_mps[0] * sc.dt_s        # sampled: within one step's motion of the centres


def test_a_left_backup_floor_always_allows_the_full_left_turn():
    from dscvf_gcs.field.separation import separation_floor
    rng = np.random.default_rng(6)
    for pos, course in random_pairs(rng, 400):
        floor, h_min = separation_floor(*fleet(pos, course), np.ones(2, bool), DT_S, 0.0, np.inf, 1.0)
        if np.isfinite(h_min[0]):
            assert np.all(floor <= U_BAR + 1e-12)


def test_backup_sides_are_the_outside_of_each_closed_path():
    from dscvf_gcs.field.paths import make_path
    from dscvf_gcs.field.separation import backup_sides
    cw = make_path({"type": "circle", "radius_m": 250, "center_m": [0, 0], "clockwise": True})
    ccw = make_path({"type": "circle", "radius_m": 250, "center_m": [0, 0], "clockwise": False})
    line = make_path({"type": "line", "start_m": [0, 0], "end_m": [1000, 0]})
    eight = make_path({"type": "lissajous", "amplitude_m": [500, 300], "frequency": [1, 2], "phase_rad": [0, 0],
                       "center_m": [0, 0]})
    turning = [p.turning_sign() for p in (cw, ccw, line, eight)]
    assert turning == [-1, 1, 0, 0]
    assert backup_sides(turning).tolist() == [1.0, -1.0, -1.0, -1.0]


def test_a_loiter_formation_is_certified_in_file_on_the_inside_and_left_alone_on_the_outside():
    """Four aircraft a quarter lap apart on a clockwise 250 m circle, ρ = 76 m, r_c = 10 m, a 1.6 s lag margin:
    the inside (right) circles' centres are 246 m apart, too close for the circle certificate, but in file (one
    side, one ū) h = ‖Δc‖ − ‖Δr‖ − 2r_c − m = 246 − 76√2 − 20 − 80 ≈ 39 m certifies each neighbour pair; the
    outside ones are 461 m apart, so the guard leaves the formation alone while it holds."""
    from dscvf_gcs.field.separation import separation_floor
    radius, rho, v = 250.0, 76.0, 25.0
    w = np.arange(4) * np.pi / 2
    pos = np.stack([radius * np.sin(w), radius * np.cos(w)], axis=-1)
    course = -w                                              # the clockwise tangent, CCW from east
    args = (pos, course, np.full(4, v), np.full(4, v / rho), np.full(4, 10.0), np.ones(4, bool), 0.1, 1.5, np.inf)
    from dscvf_gcs.field.separation import side_centres
    margin_m = 2 * v * (0.1 + 1.5)
    for side, expected in ((-1.0, 246.0), (1.0, 461.0)):
        c = side_centres(pos, course, np.full(4, rho), side)
        assert np.hypot(*(c[0] - c[1])) == pytest.approx(expected, abs=1.0)
    h_inside = 246.0 - 2 * rho - 2 * 10.0 - margin_m
    assert h_inside < 0                                      # the inside circles cannot certify the formation
    floor_in, h_in = separation_floor(*args, -1.0, in_file=True)
    assert h_in == pytest.approx(np.full(4, 246.0 - rho * np.sqrt(2) - 2 * 10.0 - margin_m), abs=1.0)   # in file
    floor_out, h_out = separation_floor(*args, 1.0, in_file=True)
    assert np.all(floor_out == -np.inf)                      # outside: 209 m of h, beyond the reach where it binds


def _pursuit_flight(speed, turn_limit, guarded, seconds=150.0, lag_s=0.0, delay_s=0.0, in_file=True):
    """Leader ahead weaving left and right at full rate; the trailer, 100 m behind in file on one course,
    pure-pursues it. Both apply the separation guard when `guarded` (margin lag_s); each turn command takes effect
    delay_s late. Returns the closest centre distance (m)."""
    pos = np.array([[0.0, 0.0], [-100.0, 0.0]])
    course = np.zeros(2)
    rc = np.full(2, RC_M)
    closest = np.inf
    queue = [np.zeros(2)] * int(round(delay_s / DT_S))
    for step in range(int(seconds / DT_S)):
        weave = turn_limit[0] * (1.0 if (step * DT_S) % 40.0 < 20.0 else -1.0)
        bearing = np.arctan2(*(pos[0] - pos[1])[::-1])
        chase = np.clip(4.0 * np.angle(np.exp(1j * (bearing - course[1]))), -turn_limit[1], turn_limit[1])
        u = np.array([weave, chase])
        if guarded:
            u, _ = guard_separation(u, pos, course, speed, turn_limit, rc, np.ones(2, bool), DT_S, lag_s, np.inf,
                                    in_file=in_file)
        queue.append(u)
        pos, course = arc_step(pos, course, speed, queue.pop(0), DT_S)
        closest = min(closest, float(np.hypot(*(pos[0] - pos[1]))))
    return closest


def test_a_pair_in_file_the_circles_cannot_certify_is_certified_and_keeps_apart():
    """In file 100 m apart, the right circles overlap (‖Δc‖ = 100 m < 2ρ + 2r_c): the circle certificate has
    nothing to hold. Same side and same ū: the two circles turn as one rigid body, ‖Δc‖ − ‖Δr‖ = 100 m certifies
    the pair, and a faster trailer pure-pursuing a weaving leader keeps both radii apart (DSCVF.md 8.7)."""
    from dscvf_gcs.field.separation import separation_floor
    pos, course = np.array([[0.0, 0.0], [-100.0, 0.0]]), np.zeros(2)
    assert certificate_m(pos, course) < 0.0                                   # the circles: not certified
    speed, turn_limit = np.array([V_MPS, 1.3 * V_MPS]), np.full(2, U_BAR)     # the trailer 30 % faster
    _, h_min = separation_floor(pos, course, speed, turn_limit, np.full(2, RC_M), np.ones(2, bool), DT_S, 0.0,
                                np.inf, np.full(2, -1.0), in_file=True)
    assert np.all(np.isfinite(h_min)) and h_min[0] > 0.0                      # certified in file
    assert _pursuit_flight(speed, turn_limit, guarded=False) < 2 * RC_M       # the pursuit alone runs it down
    assert _pursuit_flight(speed, turn_limit, guarded=True) >= 2 * RC_M


def test_in_file_needs_one_turn_rate_and_the_lag_within_its_margin():
    """The limits. With ū unequal (two airframes) the circles drift apart in phase, so only the circle certificate
    applies, which this pair does not pass: the guard has nothing to hold. With one ū but a command lag of 3 s
    against a margin of 0 s the trailer's turn comes too late and the pursuit closes within both radii."""
    from dscvf_gcs.field.separation import separation_floor
    pos, course = np.array([[0.0, 0.0], [-100.0, 0.0]]), np.zeros(2)
    speed = np.array([V_MPS, 1.3 * V_MPS])
    floor, h_min = separation_floor(pos, course, speed, np.array([U_BAR, 0.8 * U_BAR]), np.full(2, RC_M),
                                    np.ones(2, bool), DT_S, 0.0, np.inf, np.full(2, -1.0), in_file=True)
    assert np.all(np.isinf(h_min)) and np.all(np.isneginf(floor))
    same = np.full(2, U_BAR)
    assert _pursuit_flight(speed, same, guarded=True, delay_s=3.0) < 2 * RC_M
    assert _pursuit_flight(speed, same, guarded=True) >= 2 * RC_M            # the same pair without the delay


def test_in_file_a_pair_flying_its_backup_keeps_its_distance():
    """Both turning to the side at ū (the backup): p_i − p_j = Δc + R(σūt)·Δr, so the distance stays within
    ‖Δc‖ ± ‖Δr‖ for ever; checked over random pairs on one course band."""
    rng = np.random.default_rng(11)
    for _ in range(100):
        pos = rng.uniform(-150.0, 150.0, (2, 2))
        course = rng.uniform(-0.4, 0.4, 2)
        speed = rng.uniform(15.0, 25.0, 2)
        rho = speed / U_BAR
        from dscvf_gcs.field.separation import side_centres
        c = side_centres(pos, course, rho, -1.0)
        low = np.hypot(*(c[0] - c[1])) - np.hypot(*((pos - c)[0] - (pos - c)[1]))
        p, th = pos.copy(), course.copy()
        for _ in range(int(2 * np.pi / U_BAR / DT_S) + 2):
            p, th = arc_step(p, th, speed, np.full(2, -U_BAR), DT_S)
            assert np.hypot(*(p[0] - p[1])) >= low - 1e-6
