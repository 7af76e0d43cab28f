"""Limit circles, clearances δ±, the reactive field, side choice, bumps and angle wrapping (DSCVF.md sections 2-3)."""
from __future__ import annotations

import numpy as np
import pytest

from dscvf_gcs.field import limit_circle_clearance, limit_circles, wrap_angle
from dscvf_gcs.field.heading import paper_law
from dscvf_gcs.field.reactive import bumps_constant, bumps_smooth, choose_side, level, reactive_field


def test_limit_circle_centres_on_the_left_and_right_normals():
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(50, 2)) * 100
    course = rng.uniform(-4, 4, 50)
    rho = rng.uniform(0.1, 80, 50)
    c_plus, c_minus = limit_circles(pos, course, rho)
    heading = np.stack([np.cos(course), np.sin(course)], 1)
    for centre, sign in ((c_plus, 1.0), (c_minus, -1.0)):
        rel = centre - pos
        assert np.allclose(np.hypot(rel[:, 0], rel[:, 1]), rho)
        assert np.allclose(np.sum(rel * heading, axis=1), 0.0, atol=1e-9)
        cross = heading[:, 0] * rel[:, 1] - heading[:, 1] * rel[:, 0]       # > 0: on the left
        assert np.all(sign * cross > 0)


def test_limit_circle_is_the_full_rate_turn():
    """Turning left at ū for any time stays at distance ρ from c+ (the circle a full turn flies)."""
    pos, course, v, u_bar = np.array([2.0, -1.0]), 0.7, 3.0, 1.5
    c_plus, _ = limit_circles(pos, np.array(course), np.array(v / u_bar))
    t = np.linspace(0, 5, 40)
    x = pos[0] + v / u_bar * (np.sin(course + u_bar * t) - np.sin(course))
    y = pos[1] - v / u_bar * (np.cos(course + u_bar * t) - np.cos(course))
    assert np.allclose(np.hypot(x - c_plus[0], y - c_plus[1]), v / u_bar)


@pytest.mark.parametrize("center, r_q, expected", [
    ((3.0, 1.0), 0.5, (2.0 - 0.5, np.sqrt(13.0) - 1.0 - 0.5)),     # ahead-left
    ((0.0, 1.0), 0.5, (1.0 - 0.5, 2.0 - 1.0 - 0.5)),               # at the left centre: a left turn keeps 1 away
    ((1.0, 1.0), 0.2, (-0.2, np.sqrt(5.0) - 1.0 - 0.2)),           # on the left circle: a left turn hits it
    ((-1.0, -1.0), 0.3, (np.sqrt(5.0) - 1.0 - 0.3, -0.3)),         # on the right circle, behind
])
def test_clearance_against_hand_computed_cases(center, r_q, expected):
    """Robot at the origin heading east, ρ = 1: c+ = (0, 1), c− = (0, −1)."""
    d_plus, d_minus = limit_circle_clearance(np.zeros(2), np.array(0.0), np.array(1.0), np.array(center),
                                             np.array(r_q))
    assert np.allclose([d_plus, d_minus], expected, atol=1e-12)


def test_clearance_broadcasts_robots_against_obstacles():
    pos = np.array([[0.0, 0.0], [10.0, 0.0]])
    course = np.array([0.0, np.pi])
    rho = np.array([1.0, 2.0])
    centers = np.array([[3.0, 1.0], [5.0, 0.0], [0.0, 1.0]])
    d_plus, d_minus = limit_circle_clearance(pos[:, None, :], course[:, None], rho[:, None], centers[None], 0.5)
    assert d_plus.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            one = limit_circle_clearance(pos[i], np.array(course[i]), np.array(rho[i]), centers[j], 0.5)
            assert np.allclose((d_plus[i, j], d_minus[i, j]), one)


def test_reactive_field_circulates_on_the_level_and_corrects_off_it():
    center = np.zeros((1, 2))
    r_q, gamma = np.array([1.0]), np.array([3.0])
    on_level = np.array([[2.0, 0.0]])                      # φ = 4 − 1 = 3 = γ
    phi, grad = level(on_level, center, r_q)
    assert np.allclose(phi, 3.0)
    ccw = reactive_field(phi, grad, gamma, np.array([1.0]), 1.0, "default")
    cw = reactive_field(phi, grad, gamma, np.array([-1.0]), 1.0, "default")
    assert np.allclose(ccw, [[0.0, 4.0]]) and np.allclose(cw, [[0.0, -4.0]])   # s = +1: counter-clockwise
    literal = reactive_field(phi, grad, gamma, np.array([1.0]), 1.0, "literal")
    assert literal[0, 0] < 0                               # printed eq. 13 pulls onto the contour φ = 0
    for x, outward in ((1.5, True), (2.5, False)):         # inside the level set: pushed out, outside: pulled in
        phi, grad = level(np.array([[x, 0.0]]), center, r_q)
        field = reactive_field(phi, grad, gamma, np.array([1.0]), 1.0, "default")
        assert (field[0, 0] > 0) == outward


def test_side_rule_and_ties():
    inf = np.inf
    # δ+ > δ−: the left circle is clearer: s = −1 (circulate clockwise, turn left)
    assert choose_side(np.array([0.5]), np.array([0.1]), inf, inf)[0] == -1.0
    assert choose_side(np.array([0.1]), np.array([0.5]), inf, inf)[0] == 1.0
    tie = np.array([0.2])
    assert choose_side(tie, tie, np.array([3.0]), np.array([1.0]))[0] == -1.0   # left circle clearer elsewhere
    assert choose_side(tie, tie, np.array([1.0]), np.array([3.0]))[0] == 1.0
    assert choose_side(tie, tie, np.array([inf]), np.array([inf]))[0] == -1.0    # then left


def test_constant_bumps():
    cup, cap = bumps_constant(np.array([-0.5, 0.0, 0.3, 7.0]), 0.1, 0.9)
    assert np.allclose(cup, [0.0, 0.0, 0.1, 0.1]) and np.allclose(cap, 0.9)


def test_smooth_bumps_are_a_continuous_partition():
    gamma, margin = 2.0, 0.2
    phi = np.linspace(-1.0, 4.0, 5001)
    r_q = 1.0
    top = (1 + margin) ** 2 * (gamma + r_q ** 2) - r_q ** 2        # the exit level (reactive.exit_level)
    cup, cap = bumps_smooth(phi, np.full_like(phi, gamma), np.full_like(phi, r_q), margin, 0.1)
    assert np.allclose(cup + cap, 1.0)
    assert np.all(cap[phi <= 0] == 1.0) and np.all(cap[phi >= top] == 0.0) and top > gamma
    assert np.all(np.diff(cap) <= 1e-15)                    # zero-out: falls monotonically across the band
    assert np.max(np.abs(np.diff(cap))) < 0.01               # no jump at this resolution (1e-3 in φ)
    assert 0.0 < cap[np.searchsorted(phi, gamma)] < 1.0      # on the latched level the reactive term is on


def test_wrap_angle_range():
    a = np.array([np.pi, -np.pi, 3 * np.pi, 0.1, -0.1 - 4 * np.pi, 7.0])
    wrapped = wrap_angle(a)
    assert np.all(wrapped > -np.pi) and np.all(wrapped <= np.pi)
    assert np.allclose(np.cos(wrapped), np.cos(a)) and np.allclose(np.sin(wrapped), np.sin(a))
    assert wrapped[0] == np.pi and wrapped[1] == np.pi


def test_paper_law_saturates_at_the_turn_limit():
    u, sat = paper_law(np.array([0.0, 0.5, -3.0]), np.array([0.0, 0.0, 3.0]), 100.0, np.array([1.0, 2.0, 0.5]))
    assert np.allclose(u, [0.0, 2.0, 0.5 * np.sign(wrap_angle(np.array(-6.0)))])
    assert list(sat) == [False, True, True]


def test_degenerate_turn_goes_to_the_side_with_more_clearance():
    from dscvf_gcs.field.compose import degenerate_turn_sign
    robot = np.array([0, 0, 1, 2])
    d_plus = np.array([0.5, -0.2, 0.1, 0.3])
    d_minus = np.array([0.1, 0.4, 0.6, 0.3])
    # robot 0: worst δ+ = −0.2 < worst δ− = 0.1 → right; robot 1: δ− larger → right; robot 2 tie → left;
    # robot 3 has no active disc → left
    assert list(degenerate_turn_sign(4, robot, d_plus, d_minus)) == [-1.0, -1.0, 1.0, 1.0]
