"""`python -m sim.bench`: the scenario table (data, round trip, what each row builds), the instrumented controller
(clip counting, S7 perturbations) and the JSON the command writes (numbers are reported, never asserted)."""
import dataclasses
import json

import numpy as np
import pytest

from dscvf_gcs.field import Sensed
from sim.bench import scenarios, suite
from sim.bench.baselines.gvf_only import gvf_only_step


def test_scenario_table_round_trips_through_json(tmp_path):
    path = tmp_path / "suite.json"
    scenarios.dump_suite(scenarios.SUITE, path)
    loaded = scenarios.load_suite(path)
    assert loaded == scenarios.SUITE
    assert [s.name for s in loaded] == [s.name for s in scenarios.SUITE]


def test_scenario_table_covers_every_family_at_both_scales_and_names_are_unique():
    names = [s.name for s in scenarios.SUITE]
    assert len(set(names)) == len(names)
    for fam in ("S0", "S1", "S2", "S3", "S4", "S5", "S6", "S7"):
        assert {s.scale for s in scenarios.SUITE if s.family == fam} == {"paper", "uav"}
    quick = scenarios.suite(quick=True)
    assert {"S0", "S1", "S4"} <= {s.family for s in quick}
    assert all(s in scenarios.SUITE for s in quick)


def test_bad_scenario_rows_are_rejected_with_the_field_named():
    with pytest.raises(ValueError, match="scenario.family"):
        scenarios.ScenarioSpec.from_dict({"family": "S9", "scale": "paper"})
    with pytest.raises(ValueError, match="scale"):
        scenarios.ScenarioSpec.from_dict({"family": "S1", "scale": "huge"})
    with pytest.raises(ValueError, match="scenario.colour"):
        scenarios.ScenarioSpec.from_dict({"family": "S1", "scale": "paper", "colour": 1})


def test_uav_scale_turn_limit_comes_from_the_roll_limit():
    s = scenarios.scale_values("uav")
    assert s["turn_limit_rps"] == pytest.approx(9.80665 * np.tan(np.radians(35.0)) / 20.0)
    assert s["rho_m"] == pytest.approx(20.0 ** 2 / (9.80665 * np.tan(np.radians(35.0))))
    for scale in scenarios.SCALES:
        v = scenarios.scale_values(scale)
        assert v["k_theta"] * v["dt_s"] == pytest.approx(0.2)        # DSCVF.md section 6


@pytest.mark.parametrize("spec", [s for s in scenarios.SUITE if not (s.family == "S6" and s.params["n"] > 100)],
                         ids=lambda s: s.name)
def test_every_row_builds_with_no_start_inside_a_repulsive_disc(spec):
    b = scenarios.build(spec, seed=1)
    sc = b.scenario
    n = len(sc.w0)
    assert sc.robots.pos_m.shape == (n, 2) and len(sc.paths) >= 1
    r_c = sc.robots.safety_radius_m
    if sc.obstacles.radius_m.size:
        d = np.linalg.norm(sc.robots.pos_m[:, None] - sc.obstacles.center_m[None], axis=2)
        r_q = sc.options.k_s * sc.obstacles.radius_m[None] + r_c[:, None]
        assert np.all(d > r_q)
    if n > 1:
        d = np.linalg.norm(sc.robots.pos_m[:, None] - sc.robots.pos_m[None], axis=2) + np.eye(n) * 1e9
        assert np.all(d > r_c[:, None] + r_c[None])
    if b.goal_progress_m is not None:
        assert np.all(b.goal_progress_m > 0)
        assert np.all(b.goal_progress_m <= sc.robots.speed_mps * sc.duration_s)   # reachable flying straight


def test_s1_offsets_are_in_turning_radii_and_mixed_rho_doubles_one_radius():
    spec = scenarios.ScenarioSpec("S1", "uav", {"offset_rho": 0.5, "mixed_rho": True})
    sc = scenarios.build(spec).scenario
    rho = sc.robots.speed_mps / sc.robots.turn_limit_rps
    assert rho[1] == pytest.approx(2 * rho[0])
    assert sc.robots.pos_m[1, 1] - sc.robots.pos_m[0, 1] == pytest.approx(0.5 * rho[0])


def test_s5_coverage_is_reached_and_seeds_change_the_layout():
    spec = scenarios.ScenarioSpec("S5", "paper", {"coverage": 0.15})
    a, b = scenarios.build(spec, 0), scenarios.build(spec, 1)
    big_l = scenarios.SCALES["paper"]["length_unit_m"]
    area = np.pi * ((1.5 * big_l) ** 2 - (0.5 * big_l) ** 2)
    covered = np.sum(np.pi * a.scenario.obstacles.radius_m ** 2)
    rho = scenarios.scale_values("paper")["rho_m"]
    assert 0.15 * area <= covered <= 0.15 * area + np.pi * (3 * rho) ** 2
    assert np.all((a.scenario.obstacles.radius_m >= rho) & (a.scenario.obstacles.radius_m <= 3 * rho))
    assert not np.array_equal(a.scenario.obstacles.center_m, b.scenario.obstacles.center_m)
    assert "assumption2_broken" in a.notes


# ---------------------------------------------------------------- the instrumented controller
def _small_fleet():
    b = scenarios.build(scenarios.ScenarioSpec("S7", "uav", {"perturb": "none"}))
    sc = b.scenario
    robots = dataclasses.replace(sc.robots, pos_m=sc.robots.pos_m.copy(), course_rad=sc.robots.course_rad.copy())
    from dscvf_gcs.field import FieldMemory
    return sc, robots, FieldMemory.initial(sc.w0), Sensed.from_robots(robots)


def test_instrumented_clips_and_counts_a_controller_that_asks_too_much():
    sc, robots, memory, sensed = _small_fleet()

    def greedy(*args):
        cmd, mem = gvf_only_step(*args)
        return dataclasses.replace(cmd, turn_rate_cmd_rps=10.0 * args[1].turn_limit_rps), mem

    wrapped = suite.Instrumented(greedy)
    cmd, _ = wrapped(sc.paths, robots, memory, sc.obstacles, sensed, sc.coordination, sc.options, sc.dt_s)
    assert np.allclose(cmd.turn_rate_cmd_rps, robots.turn_limit_rps)
    assert wrapped.stats["overlimit"] == len(sc.w0)


def test_instrumented_latency_shows_the_controller_an_old_state():
    sc, robots, memory, sensed = _small_fleet()
    seen = []

    def spy(paths, r, *rest):
        seen.append(r.pos_m.copy())
        return gvf_only_step(paths, r, *rest)

    wrapped = suite.Instrumented(spy, {"latency_s": 2 * sc.dt_s})
    truth = []
    for _ in range(5):
        robots.pos_m = robots.pos_m + 1.0
        truth.append(robots.pos_m.copy())
        wrapped(sc.paths, robots, memory, sc.obstacles, sensed, sc.coordination, sc.options, sc.dt_s)
    assert np.allclose(seen[4], truth[2]) and np.allclose(seen[0], truth[0])


def test_instrumented_loss_skips_the_controller_and_holds_w():
    sc, robots, memory, sensed = _small_fleet()
    calls = []

    def spy(*args):
        calls.append(1)
        return gvf_only_step(*args)

    wrapped = suite.Instrumented(spy, {"loss_prob": 1.0})
    _, mem1 = wrapped(sc.paths, robots, memory, sc.obstacles, sensed, sc.coordination, sc.options, sc.dt_s)
    _, mem2 = wrapped(sc.paths, robots, mem1, sc.obstacles, sensed, sc.coordination, sc.options, sc.dt_s)
    assert len(calls) == 1 and mem2 is mem1 and wrapped.stats["lost_steps"] == 1


def test_instrumented_lag_is_first_order():
    sc, robots, memory, sensed = _small_fleet()

    def full_left(*args):
        cmd, mem = gvf_only_step(*args)
        return dataclasses.replace(cmd, turn_rate_cmd_rps=args[1].turn_limit_rps.copy()), mem

    tau = 0.5
    wrapped = suite.Instrumented(full_left, {"lag_tau_s": tau})
    wrapped.u_applied = np.zeros(len(sc.w0))
    cmd, _ = wrapped(sc.paths, robots, memory, sc.obstacles, sensed, sc.coordination, sc.options, sc.dt_s)
    assert np.allclose(cmd.turn_rate_cmd_rps, robots.turn_limit_rps * (1 - np.exp(-sc.dt_s / tau)))


# ---------------------------------------------------------------- the command
def test_quick_on_a_tiny_subset_writes_the_json(tmp_path):
    out = tmp_path / "bench"
    rc = suite.main(["--quick", "--scenarios", "S1-paper-mixed_rhoF-offset_rho0", "S7-uav-perturball",
                     "--methods", "dscvf", "gvf-only", "cbf", "--max-duration", "4", "--out", str(out)])
    assert rc == 0
    doc = json.loads((out / "bench.json").read_text())
    assert doc["methods"] == ["dscvf", "gvf-only", "cbf"]
    assert [s["name"] for s in doc["scenarios"]] == ["S1-paper-mixed_rhoF-offset_rho0", "S7-uav-perturball"]
    assert len(doc["runs"]) == 6 and len(doc["aggregate"]) == 6
    keys = {"success_rate", "violations", "min_separation_m", "min_clearance_m", "true_path_error_rms_m",
            "coordination_rms_w", "detour_ratio", "saturation_frac", "clipped_demand_frac", "deadlocked",
            "compute_us_per_robot_step"}
    for a in doc["aggregate"]:
        assert keys <= set(a)
        assert a["curvature_violations"] == 0 and a["controller_overlimit"] == 0
    s7 = [r for r in doc["runs"] if r["scenario"] == "S7-uav-perturball"]
    assert all(r["lost_steps"] > 0 for r in s7)           # the perturbation was really applied
    assert "Success rate" in (out / "tables.md").read_text()
    assert (out / "plots" / "S1-paper-mixed_rhoF-offset_rho0.png").exists()


def test_cost_mode_writes_rows_and_an_exponent(tmp_path):
    rc = suite.main(["--cost", "--sizes", "5", "20", "--steps", "3", "--warmup", "2",
                     "--methods", "gvf-only", "orca", "--out", str(tmp_path)])
    assert rc == 0
    doc = json.loads((tmp_path / "cost.json").read_text())
    assert set(doc["methods"]) == {"gvf-only", "orca"}
    for m in doc["methods"].values():
        assert [r["n"] for r in m["rows"]] == [5, 20]
        assert all(r["median_us_per_aircraft_step"] > 0 for r in m["rows"])
        assert m["growth_exponent"] is not None


def test_unknown_method_is_a_clear_error(capsys):
    assert suite.main(["--methods", "magic", "--out", "unused"]) == 2
    err = capsys.readouterr().err
    assert "--methods" in err and "magic" in err


def test_merge_joins_parallel_runs_into_one_report(tmp_path):
    for k, name in enumerate(["S1-paper-mixed_rhoF-offset_rho0", "S4-paper-n4"]):
        assert suite.main(["--quick", "--scenarios", name, "--methods", "gvf-only", "--max-duration", "2",
                           "--no-plots", "--out", str(tmp_path / f"part{k}")]) == 0
    assert suite.main(["merge", str(tmp_path / "all"), str(tmp_path / "part0"), str(tmp_path / "part1")]) == 0
    doc = json.loads((tmp_path / "all" / "bench.json").read_text())
    assert [s["name"] for s in doc["scenarios"]] == ["S1-paper-mixed_rhoF-offset_rho0", "S4-paper-n4"]
    assert len(doc["runs"]) == 2
    md = (tmp_path / "all" / "tables.md").read_text()
    assert "S1-paper-mixed_rhoF-offset_rho0" in md and "S4-paper-n4" in md


def test_closed_path_progress_counts_laps_and_a_circling_aircraft_makes_none():
    from dscvf_gcs.field.paths import Circle
    path = Circle(5.0)
    w = np.linspace(0.0, 3.0 * np.pi, 400)                     # 1.5 laps along increasing w
    assert suite.closed_path_progress_m(path, path.f(w)) == pytest.approx(1.5 * 2 * np.pi * 5.0, rel=2e-3)
    a = np.linspace(0.0, 6 * np.pi, 400)                       # three small loops next to the path
    loops = np.array([5.0, 0.0]) + 0.5 * np.stack([np.cos(a), np.sin(a)], axis=1)
    assert abs(suite.closed_path_progress_m(path, loops)) < 1.0


def test_merge_lets_a_later_run_replace_a_method(tmp_path):
    name = "S4-paper-n4"
    for k, methods in enumerate([["gvf-only", "cbf"], ["cbf"]]):
        assert suite.main(["--quick", "--scenarios", name, "--methods", *methods, "--max-duration", str(1 + k),
                           "--no-plots", "--out", str(tmp_path / f"p{k}")]) == 0
    assert suite.main(["merge", str(tmp_path / "m"), str(tmp_path / "p0"), str(tmp_path / "p1")]) == 0
    doc = json.loads((tmp_path / "m" / "bench.json").read_text())
    assert doc["methods"] == ["gvf-only", "cbf"]
    assert sorted(r["method"] for r in doc["runs"]) == ["cbf", "gvf-only"]
    new = json.loads((tmp_path / "p1" / "bench.json").read_text())["runs"][0]
    assert [r for r in doc["runs"] if r["method"] == "cbf"][0] == new


def test_closed_path_progress_follows_a_self_crossing_path_without_jumping_branches():
    from dscvf_gcs.field.paths import Lissajous
    path = Lissajous(amplitude_m=[0.6, 0.6], frequency=[3, 2], phase_rad=[0, 0], center_m=[1, 1])
    grid = path.f(path.sample_w(4000))
    perimeter = np.linalg.norm(np.diff(np.vstack([grid, grid[:1]]), axis=0), axis=1).sum()
    w = np.linspace(0.3, 0.3 + 2.5 * 2 * np.pi, 3000)           # 2.5 laps through every self-crossing
    both = np.stack([path.f(w), path.f(w + 1.0)], axis=1)      # (T, N, 2): two aircraft at once
    assert suite.closed_path_progress_m(path, both) == pytest.approx([2.5 * perimeter] * 2, rel=2e-3)


def test_merge_usage_errors_write_nothing(tmp_path, capsys):
    """`merge --help` prints the usage (it once wrote a run folder named --help); a folder without bench.json is
    refused with its name, exit 2, and no output folder is made."""
    assert suite.main(["merge", "--help"]) == 0
    assert "usage: python -m sim.bench merge OUT" in capsys.readouterr().out
    assert suite.main(["merge", str(tmp_path / "out"), str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "no bench.json" in err and "nothing" in err
    assert not (tmp_path / "out").exists()
    assert suite.main(["merge", str(tmp_path / "out")]) == 2
