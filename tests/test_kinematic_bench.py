"""`python -m sim.bench.field`: the fleet it times and the JSON it writes (numbers are reported, never asserted)."""
import json

import numpy as np

from sim.bench import field as bench_field


def test_bench_fleet_has_obstacles_on_the_path_and_no_start_inside_them():
    paths, robots, memory, obstacles, sensed, coordination, options = bench_field.make_fleet(100, "paper")
    radius_m = paths[0].radius_m
    assert obstacles.center_m.shape == (bench_field.N_OBSTACLES, 2)
    assert np.all(np.abs(np.linalg.norm(obstacles.center_m, axis=1) - radius_m) <= 30.0 + 1e-9)
    d = np.linalg.norm(robots.pos_m[:, None, :] - obstacles.center_m[None, :, :], axis=2)
    assert d.min() >= 80.0
    assert options.avoidance == "paper"
    assert np.array_equal(sensed.priority, robots.priority)     # every robot is a sensed disc


def test_bench_writes_a_row_per_size(tmp_path):
    out = tmp_path / "bench.json"
    assert bench_field.main(["--sizes", "5", "30", "--steps", "5", "--warmup", "20", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert [r["n"] for r in data["rows"]] == [5, 30]
    for r in data["rows"]:
        assert r["steps"] == 5
        assert {"median_us_per_robot_step", "p99_us_per_robot_step", "median_ms_per_fleet_step"} <= set(r)
        assert r["avoidance"] == "paper"
    assert max(r["avoiding_frac"] for r in data["rows"]) > 0     # avoidance is really exercised
