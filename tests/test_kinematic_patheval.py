"""sim.kinematic.PathEval: the per-run path evaluator gives exactly each path's own f / f′ (bit for bit)."""
import numpy as np

from dscvf_gcs.field.paths import Circle, Line
from sim.kinematic import PathEval


def _paths():
    rng = np.random.default_rng(3)
    lines = [Line(rng.normal(0, 50, 2), rng.normal(0, 50, 2)) for _ in range(5)]
    return lines + [Circle(radius_m=30.0, center_m=[1.0, -2.0]), Circle(radius_m=5.0, center_m=[0.0, 0.0])]


def test_mixed_lines_and_circles_match_each_path_exactly():
    paths = _paths()
    index = np.array([0, 5, 1, 1, 6, 2, 3, 4, 5, 0])
    w = np.random.default_rng(4).normal(0, 4, index.size)
    ev = PathEval(paths, index)
    f, df = ev.f(w), ev.df(w)
    for i, p in enumerate(index):
        assert np.array_equal(f[i], paths[p].f(w[i:i + 1])[0])
        assert np.array_equal(df[i], paths[p].df(w[i:i + 1])[0])


def test_all_lines_take_the_vectorised_branch_and_match():
    paths = _paths()[:5]
    index = np.array([4, 3, 2, 1, 0, 0])
    w = np.linspace(-3.0, 9.0, index.size)
    ev = PathEval(paths, index)
    assert ev.all_lines
    f, df = ev.f(w), ev.df(w)
    for i, p in enumerate(index):
        assert np.array_equal(f[i], paths[p].f(w[i:i + 1])[0])
        assert np.array_equal(df[i], paths[p].df(w[i:i + 1])[0])
    df[0] += 1.0                                    # df is a copy: the evaluator's own slopes are untouched
    assert np.array_equal(ev.df(w)[0], paths[4].df(w[:1])[0])
