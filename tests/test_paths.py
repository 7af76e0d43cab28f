"""Path catalogue: analytic f′, f″ against central finite differences, known curvatures, registry errors."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dscvf_gcs.field.paths import PATH_TYPES, Circle, Ellipse, Line, Lissajous, Spline, make_path

H = 1e-4  # finite-difference step in w

SPLINE_WAYPOINTS_M = [[0, 0], [120, -20], [220, 60], [180, 180], [40, 150], [-30, 70]]

FAMILIES = {
    "circle_cw": Circle(250.0, center_m=(10.0, -5.0), clockwise=True),
    "circle_ccw": Circle(5.0, clockwise=False),
    "ellipse_cw": Ellipse(300.0, 150.0, center_m=(20.0, 30.0), rotation_deg=30.0, clockwise=True),
    "ellipse_ccw": Ellipse(2.0, 5.0, rotation_deg=-100.0, clockwise=False),
    "lissajous_fig5": Lissajous((0.6, 0.6), (3, 2), (0.0, 0.0), (1.0, 1.0)),
    "lissajous_phased": Lissajous((400.0, 250.0), (1, 2), (0.3, -1.1), (-50.0, 20.0)),
    "line": Line((0.0, 0.0), (300.0, -100.0)),
    "spline": Spline(SPLINE_WAYPOINTS_M),
}

W = np.linspace(-7.0, 13.0, 997)  # beyond one period on both sides: w is never wrapped


def third_derivative_bound(path, w):
    """max |f‴| over the samples (from a finite difference of f″), for the truncation-error bound."""
    return float(np.max(np.abs((path.d2f(w + H) - path.d2f(w - H)) / (2 * H))))


@pytest.mark.parametrize("name", FAMILIES)
def test_first_derivative_matches_central_difference(name):
    path = FAMILIES[name]
    fd = (path.f(W + H) - path.f(W - H)) / (2 * H)
    # Central-difference truncation ≤ h²/6·max|f‴|, plus round-off ~ eps·|f|/h.
    scale = np.max(np.abs(path.f(W))) + 1.0
    tol = H ** 2 / 6 * third_derivative_bound(path, W) + 1e3 * np.finfo(float).eps * scale / H
    assert np.max(np.abs(path.df(W) - fd)) <= tol


@pytest.mark.parametrize("name", FAMILIES)
def test_second_derivative_matches_central_difference(name):
    path = FAMILIES[name]
    fd = (path.df(W + H) - path.df(W - H)) / (2 * H)
    scale = np.max(np.abs(path.df(W))) + 1.0
    # Smooth families: truncation h²/6·max|f⁗|. The cubic spline's f‴ is piecewise constant (jumps at knots), so a
    # difference straddling a knot is off by up to h·max|f‴| — use that bound for every family (it is larger).
    tol = H * third_derivative_bound(path, W) + 1e3 * np.finfo(float).eps * scale / H
    assert np.max(np.abs(path.d2f(W) - fd)) <= tol


@pytest.mark.parametrize("name", FAMILIES)
def test_vectorised_shapes(name):
    path = FAMILIES[name]
    w = np.linspace(0.0, 3.0, 12).reshape(3, 4)
    for fn in (path.f, path.df, path.d2f):
        out = fn(w)
        assert out.shape == (3, 4, 2)
        np.testing.assert_allclose(out[1, 2], fn(np.array([w[1, 2]]))[0], rtol=0, atol=1e-12)
    assert path.f(0.5).shape == (2,)


@pytest.mark.parametrize("name", [n for n, p in FAMILIES.items() if p.period_w is not None])
def test_closed_paths_are_periodic(name):
    path = FAMILIES[name]
    for fn in (path.f, path.df, path.d2f):
        np.testing.assert_allclose(fn(W + path.period_w), fn(W), atol=1e-9 * (1 + np.max(np.abs(fn(W)))))


def test_circle_curvature_is_one_over_radius():
    for radius_m in (0.5, 5.0, 250.0):
        k = Circle(radius_m).curvature_1pm(W)
        np.testing.assert_allclose(k, 1.0 / radius_m, rtol=1e-12)


@pytest.mark.parametrize("clockwise", [True, False])
@pytest.mark.parametrize("rotation_deg", [0.0, 37.0])
def test_ellipse_vertex_curvatures(clockwise, rotation_deg):
    a_m, b_m = 300.0, 120.0
    e = Ellipse(a_m, b_m, center_m=(7.0, -3.0), rotation_deg=rotation_deg, clockwise=clockwise)
    k = e.curvature_1pm(W)
    assert np.max(k) == pytest.approx(a_m / b_m ** 2, rel=1e-4)  # ends of the a-axis
    assert np.min(k) == pytest.approx(b_m / a_m ** 2, rel=1e-4)  # ends of the b-axis
    assert e.max_curvature_1pm() == pytest.approx(a_m / b_m ** 2, rel=1e-4)
    # The tightest point is where the curve crosses the rotated x-axis at distance a from the centre.
    tight = e.f(W[np.argmax(k)]) - e.center_m
    assert np.linalg.norm(tight) == pytest.approx(a_m, rel=1e-4)


def test_ellipse_with_equal_axes_is_the_circle():
    for cw in (True, False):
        np.testing.assert_allclose(Ellipse(5.0, 5.0, clockwise=cw).f(W), Circle(5.0, clockwise=cw).f(W), atol=1e-12)


def test_circle_direction_of_travel():
    # Clockwise: the cross product f′ × (f − c) > 0 means the centre is on the right of travel.
    for cw, sign in ((True, -1.0), (False, 1.0)):
        c = Circle(5.0, clockwise=cw)
        rel, d1 = c.f(W), c.df(W)
        cross = rel[:, 0] * d1[:, 1] - rel[:, 1] * d1[:, 0]
        assert np.all(np.sign(cross) == sign)


def test_lissajous_fig5_formula_and_period():
    p = Lissajous((0.6, 0.6), (3, 2), (0.0, 0.0), (1.0, 1.0))
    expected = np.stack([0.6 * np.sin(3 * W) + 1, 0.6 * np.sin(2 * W) + 1], axis=-1)
    np.testing.assert_allclose(p.f(W), expected, atol=1e-14)
    assert p.period_w == pytest.approx(2 * np.pi)
    assert Lissajous(frequency=(4, 2)).period_w == pytest.approx(np.pi)
    assert p.extent_m() == pytest.approx(0.6, rel=1e-3)


def test_lissajous_rejects_non_integer_frequency():
    with pytest.raises(ValueError, match="frequency"):
        Lissajous(frequency=(1.5, 1))


def test_line_is_straight_and_open():
    line = Line((10.0, 20.0), (110.0, 20.0))
    assert line.period_w is None
    np.testing.assert_allclose(line.f(np.array([0.0, 2 * np.pi])), [[10.0, 20.0], [110.0, 20.0]], atol=1e-12)
    np.testing.assert_allclose(line.f(np.array([-np.pi])), [[-40.0, 20.0]], atol=1e-12)  # continues beyond
    assert np.all(line.curvature_1pm(W) == 0.0)
    assert line.max_curvature_1pm() == 0.0
    assert line.extent_m() == pytest.approx(50.0)


def test_spline_interpolates_waypoints_and_is_c2_at_the_seam():
    s = Spline(SPLINE_WAYPOINTS_M)
    np.testing.assert_allclose(s.f(s.knots_w[:-1]), SPLINE_WAYPOINTS_M, atol=1e-9)
    eps = 1e-9
    for fn in (s.f, s.df, s.d2f):
        left, right = fn(np.array([2 * np.pi - eps])), fn(np.array([eps]))
        np.testing.assert_allclose(left, right, atol=1e-5 * (1 + np.max(np.abs(fn(W)))))
    # Knot spacing follows chord length: one lap is 2π.
    assert s.knots_w[0] == 0.0 and s.knots_w[-1] == pytest.approx(2 * np.pi)


def test_spline_accepts_repeated_closing_point_and_rejects_duplicates():
    closed = SPLINE_WAYPOINTS_M + [SPLINE_WAYPOINTS_M[0]]
    np.testing.assert_allclose(Spline(closed).f(W), Spline(SPLINE_WAYPOINTS_M).f(W), atol=1e-9)
    with pytest.raises(ValueError, match="waypoints_m"):
        Spline([[0, 0], [1, 1]])
    with pytest.raises(ValueError, match="waypoints_m"):
        Spline([[0, 0], [1, 1], [1, 1], [0, 2]])


def test_spline_through_circle_points_approximates_circle_curvature():
    radius_m = 200.0
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    s = Spline(np.stack([radius_m * np.cos(ang), radius_m * np.sin(ang)], axis=-1))
    # 24 knots: a periodic cubic interpolant of a circle matches its curvature to well within 1 %.
    np.testing.assert_allclose(s.curvature_1pm(W), 1.0 / radius_m, rtol=1e-2)


def test_make_path_builds_every_family():
    specs = {
        "circle": {"type": "circle", "radius_m": 250, "center_m": [0, 0], "clockwise": True},
        "ellipse": {"type": "ellipse", "semi_axis_x_m": 300, "semi_axis_y_m": 200},
        "lissajous": {"type": "lissajous", "amplitude_m": [0.6, 0.6], "frequency": [3, 2], "center_m": [1, 1]},
        "line": {"type": "line", "start_m": [0, 0], "end_m": [100, 0]},
        "spline": {"type": "spline", "waypoints_m": SPLINE_WAYPOINTS_M},
    }
    assert set(specs) == set(PATH_TYPES)
    for kind, spec in specs.items():
        assert isinstance(make_path(spec), PATH_TYPES[kind])
    np.testing.assert_allclose(make_path(specs["circle"]).f(W), Circle(250).f(W))


@pytest.mark.parametrize("spec, field", [
    ({"type": "hexagon"}, "path.type"),
    ({"radius_m": 5}, "type"),
    ({"type": "circle", "radius": 5}, "path.radius"),
    ({"type": "circle", "radius_m": -5}, "radius_m"),
    ({"type": "ellipse", "semi_axis_x_m": 5}, "semi_axis_y_m"),
])
def test_make_path_errors_name_the_field(spec, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make_path(spec)


def _star_waypoints(radii_m, phase_rad):
    ang = phase_rad + np.linspace(0.0, 2 * np.pi, len(radii_m), endpoint=False)
    return np.stack([radii_m * np.cos(ang), radii_m * np.sin(ang)], axis=-1)


@settings(max_examples=40, deadline=None)
@given(radii=st.lists(st.floats(50.0, 500.0), min_size=3, max_size=12), phase=st.floats(-np.pi, np.pi))
def test_spline_property_interpolates_closes_and_derivatives_agree(radii, phase):
    pts = _star_waypoints(np.asarray(radii), phase)
    s = Spline(pts)
    np.testing.assert_allclose(s.f(s.knots_w[:-1]), pts, atol=1e-8 * 500)
    np.testing.assert_allclose(s.f(W + 2 * np.pi), s.f(W), atol=1e-8 * 500)
    fd1 = (s.f(W + H) - s.f(W - H)) / (2 * H)
    tol1 = H ** 2 / 6 * third_derivative_bound(s, W) + 1e3 * np.finfo(float).eps * 1e3 / H
    assert np.max(np.abs(s.df(W) - fd1)) <= tol1


@settings(max_examples=40, deadline=None)
@given(amp=st.tuples(st.floats(0.1, 2000.0), st.floats(0.1, 2000.0)),
       freq=st.tuples(st.integers(1, 5), st.integers(1, 5)),
       phase=st.tuples(st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi)))
def test_lissajous_property_derivatives_and_period(amp, freq, phase):
    p = Lissajous(amp, freq, phase, (3.0, -4.0))
    np.testing.assert_allclose(p.f(W + p.period_w), p.f(W), atol=1e-9 * max(amp))
    fd2 = (p.df(W + H) - p.df(W - H)) / (2 * H)
    # Smooth family: truncation ≤ h²/6·max|f⁗| = h²/6·max(A·k⁴).
    tol = H ** 2 / 6 * max(a * k ** 4 for a, k in zip(amp, freq)) + 1e3 * np.finfo(float).eps * 25 * max(amp) / H
    assert np.max(np.abs(p.d2f(W) - fd2)) <= tol


def _foot_w(path, point, w_guess):
    """The orthogonal projection's parameter near w_guess: Newton on (ξ − f(w))·f′(w) = 0."""
    w = float(w_guess)
    for _ in range(50):
        e = point - path.f(np.array(w))
        d1, d2 = path.df(np.array(w)), path.d2f(np.array(w))
        step = float(e @ d1) / (float(d1 @ d1) - float(e @ d2))
        w += step
        if abs(step) < 1e-13:
            break
    return w


@pytest.mark.parametrize("name", FAMILIES)
def test_ground_per_progress_is_the_projections_own_rate(name):
    # Frenet kinematics of the foot point: ground flown per metre that the projection advances along the path,
    # against a finite difference of the projection itself, off the path on both sides and at an angle
    path = FAMILIES[name]
    for w0 in np.linspace(0.3, 5.9, 7):
        d1 = path.df(np.array(w0))
        speed = float(np.hypot(*d1))
        t = d1 / speed
        n = np.array([-t[1], t[0]])
        radius = 1.0 / max(float(path.curvature_1pm(np.array(w0))), 1e-9)
        for offset in (-0.3, 0.0, 0.3):
            for chi_deg in (0.0, 25.0, -40.0):
                point = path.f(np.array(w0)) + offset * min(radius, speed) * n
                course = math.atan2(t[1], t[0]) + math.radians(chi_deg)
                ratio = float(path.ground_per_progress(np.array([w0]), point[None, :], np.array([course]), 0.1)[0])
                dt = 1e-5 * min(radius, speed)
                ahead = point + dt * np.array([math.cos(course), math.sin(course)])
                w1 = _foot_w(path, ahead, w0)
                progress = speed * (w1 - w0)                 # arc length to first order
                assert ratio == pytest.approx(dt / progress, rel=1e-3), (w0, offset, chi_deg)


def test_ground_per_progress_on_the_loiter_circle_and_its_floors():
    path = Circle(250.0, clockwise=True)
    w = np.full(6, 0.7)
    f, d1 = path.f(w), path.df(w)
    t = d1 / np.hypot(d1[:, :1], d1[:, 1:])
    n = np.stack([-t[:, 1], t[:, 0]], axis=-1)           # left of the clockwise track: outward
    along = np.arctan2(t[:, 1], t[:, 0])
    offset_m = np.array([50.0, -25.0, 0.0, 0.0, 0.0, -300.0])
    chi = np.radians([0.0, 0.0, 30.0, 60.0, 180.0, 0.0])
    got = path.ground_per_progress(w, f + offset_m[:, None] * n, along + chi, math.cos(math.radians(45.0)))
    expected = [1.0 + 50.0 / 250.0,                        # outside: the longer track
                1.0 - 25.0 / 250.0,                        # inside: the shorter one
                1.0 / math.cos(math.radians(30.0)),        # across the path
                math.sqrt(2.0), math.sqrt(2.0),            # beyond 45°, and against it: the floor on cos χ
                0.0]                                       # past the centre of curvature
    assert got == pytest.approx(expected)
