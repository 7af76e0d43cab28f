"""Run statistics of the kinematic simulator (sim.kinematic.metrics): true path distance, pair errors, graph edges."""
import numpy as np
import pytest

from dscvf_gcs.field import complete_graph, ring_graph
from dscvf_gcs.field.paths import Circle, Line, Lissajous
from sim.kinematic.metrics import laplacian_edges, pair_errors, stats_rms_p95_max, true_path_distance_m


def test_true_path_distance_on_a_circle_is_exact():
    rng = np.random.default_rng(5)
    path = Circle(5.0, center_m=(1.0, -2.0))
    pts = rng.uniform(-9, 9, size=(300, 2))
    exact = np.abs(np.linalg.norm(pts - [1.0, -2.0], axis=1) - 5.0)
    got = true_path_distance_m(path, pts, np.zeros(300), samples=500)
    assert np.allclose(got, exact, atol=1e-9)        # Newton refines far below the 500-sample spacing (6 cm)


def test_true_path_distance_on_an_open_line():
    path = Line((0.0, 0.0), (10.0, 0.0))
    pts = np.array([[3.0, 2.0], [-4.0, -1.5], [25.0, 0.25]])   # beyond both ends: the line continues
    got = true_path_distance_m(path, pts, w_hint=np.array([0.0, 2 * np.pi * 2.5]))
    assert got == pytest.approx([2.0, 1.5, 0.25], abs=1e-9)


def test_true_path_distance_on_lissajous_is_below_dense_sampling():
    path = Lissajous()
    rng = np.random.default_rng(9)
    pts = rng.uniform(0.2, 1.8, size=(100, 2))
    got = true_path_distance_m(path, pts, np.zeros(100), samples=1000)
    dense = path.f(np.linspace(0, path.period_w, 200001))
    ref = np.min(np.linalg.norm(pts[:, None, :] - dense[None, ::10, :], axis=2), axis=1)
    assert np.all(got <= ref + 1e-9)
    # the 20001-sample reference (9.17 m figure: spacing 4.6e-4 m) overestimates by at most half a spacing
    assert np.all(ref - got <= 0.5 * 4.6e-4)


def test_laplacian_edges_and_pair_errors():
    i, j = laplacian_edges(ring_graph(5))
    assert sorted(zip(i.tolist(), j.tolist())) == [(0, 1), (0, 4), (1, 2), (2, 3), (3, 4)]
    i, j = laplacian_edges(complete_graph(4))
    assert len(i) == 6 and np.all(i < j)
    w_star = np.array([0.0, 1.0, 2.0])
    w = np.array([[0.0, 1.0, 2.0], [0.5, 1.0, 2.0]])
    e = pair_errors(w, w_star, np.array([0, 1]), np.array([1, 2]))
    assert e.tolist() == [[0.0, 0.0], [0.5, 0.0]]


def test_stats_ignore_nan_and_use_magnitudes():
    s = stats_rms_p95_max([3.0, -4.0, np.nan])
    assert s["rms"] == pytest.approx(np.sqrt(12.5))
    assert s["max"] == 4.0
    empty = stats_rms_p95_max([])
    assert np.isnan(empty["rms"]) and np.isnan(empty["max"])
