"""`python -m sim.kinematic`: output folder, summary.json keys, overrides and clear errors."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "paper_circle.yaml"

AIRCRAFT_KEYS = {"sysid", "turn_radius_m", "turn_rate_limit_dps", "max_turn_rate_cmd_dps", "path_error_m",
                 "coordination_error", "min_separation_m", "min_obstacle_clearance_m", "avoidance_active_frac",
                 "true_path_error_m", "saturation_frac", "detour_ratio", "degenerate_steps"}
FLEET_KEYS = {"min_separation_m", "min_obstacle_clearance_m", "separation_violations", "obstacle_violations",
              "curvature_violations", "repulsive_disc_entries", "episodes", "degenerate_steps",
              "coordination_error_edges", "coordination_error_all_pairs", "compute_us_per_robot_step"}


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "sim.kinematic", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.slow
def test_cli_writes_summary_trajectories_and_plots(tmp_path):
    out = tmp_path / "run"
    proc = _run("--mission", MISSION, "--duration", "1.0", "--out", out)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert {"mission", "sim_time_s", "wall_time_s", "aircraft", "fleet"} <= set(summary)
    assert summary["mission"] == "paper_circle"
    assert summary["sim_time_s"] == pytest.approx(1.0)
    assert len(summary["aircraft"]) == 4
    for a in summary["aircraft"]:
        assert AIRCRAFT_KEYS <= set(a)
        assert {"rms", "p95", "max"} <= set(a["path_error_m"])
        assert {"rms", "max", "rms_m", "max_m"} <= set(a["coordination_error"])
    # ρ = v/ū for the paper robots (ū = 1, 2, 3, 4 rad/s, v = 1 m/s)
    assert [a["turn_radius_m"] for a in summary["aircraft"]] == pytest.approx([1.0, 0.5, 1 / 3, 0.25])
    assert FLEET_KEYS <= set(summary["fleet"])
    traj = np.load(out / "trajectories.npz")
    assert traj["pos_m"].shape[1:] == (4, 2)
    assert traj["t_s"][-1] == pytest.approx(1.0)
    # the robots start on the path and fly it at v = 1 m/s
    assert np.linalg.norm(traj["pos_m"][-1] - traj["pos_m"][0], axis=1) == pytest.approx(np.ones(4), abs=0.02)
    # gamma.png only with a latched γ (plots.py has_gamma), as summary.json says
    gamma = summary["plots"]["gamma_png"]
    assert gamma == "written" or gamma.startswith("not written: ")
    assert (out / "plots" / "gamma.png").exists() == (gamma == "written")
    for name in ("trajectories", "path_error", "coordination") + (("gamma",) if gamma == "written" else ()):
        assert (out / "plots" / f"{name}.png").stat().st_size > 5000


@pytest.mark.slow
def test_cli_overrides_reach_the_field_and_no_plots(tmp_path):
    out = tmp_path / "run"
    proc = _run("--mission", MISSION, "--duration", "0.5", "--gamma", "2", "--reactive", "literal",
                "--avoidance", "symmetric", "--dt", "0.001", "--out", out, "--no-plots")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["options"]["gamma"] == 2.0
    assert summary["options"]["reactive"] == "literal"
    assert summary["options"]["avoidance"] == "symmetric"
    assert summary["dt_s"] == pytest.approx(0.001)
    assert not (out / "plots").exists()


@pytest.mark.parametrize("args, words", [
    (["--gamma", "fast"], ["gamma", "adaptive"]),
    (["--dt", "-1"], ["dt", "positive"]),
])
def test_cli_bad_input_names_the_field_and_the_fix(tmp_path, args, words):
    proc = _run("--mission", MISSION, "--duration", "0.1", "--out", tmp_path / "x", "--no-plots", *args)
    assert proc.returncode == 2
    for word in words:
        assert word in proc.stderr


def test_cli_missing_mission_file_is_a_clear_error(tmp_path):
    proc = _run("--mission", tmp_path / "nope.yaml", "--out", tmp_path / "x")
    assert proc.returncode == 2
    assert "nope.yaml" in proc.stderr
