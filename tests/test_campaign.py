"""Random-mission campaigns (sim.campaign): missions users would write, validated and flown in the kinematic model."""
from __future__ import annotations

import json

import pytest
import yaml

from dscvf_gcs.mission import load_plan, validate_main
from fakes import without_keys
from sim.campaign import __main__ as campaign_cli
from sim.campaign import flight, runner
from sim.campaign.generate import PATH_TYPES, generate, write_missions

TIMING_KEYS = {"wall_s", "task_wall_s", "started_utc"}


def without_timing(x):
    return without_keys(x, TIMING_KEYS)


def run_campaign(out, count=6, seed=4, duration=30, workers=1, extra=()):
    argv = ["--count", str(count), "--seed", str(seed), "--duration", str(duration), "--workers", str(workers),
            "--out", str(out), *extra]
    assert campaign_cli.main(argv) == 0
    return json.loads((out / "campaign.json").read_text())


def test_a_small_campaign_writes_counts_that_add_up(tmp_path):
    out = tmp_path / "c"
    c = run_campaign(out)
    assert c["count"] == 6 == len(c["missions"]) == c["accepted"] + c["refused"]
    assert c["flown"] + c["errors"] == c["accepted"]
    flown = [m for m in c["missions"] if m.get("violations")]
    assert len(flown) == c["flown"]
    for kind in ("separation", "obstacle", "curvature"):
        totals = c[f"{kind}_violations"]
        assert totals["total"] == sum(m["violations"][kind] for m in flown)
        assert totals["missions"] == sum(m["violations"][kind] > 0 for m in flown)
    for m in c["missions"]:
        assert {"file", "seed", "path_type", "size_m", "n", "wind_mps", "graph", "refused"} <= set(m)
        assert m["path_type"] in PATH_TYPES and 2 <= m["n"] <= 16
        assert (out / "missions" / m["file"]).exists()
    for m in flown:
        assert {"min_separation_m", "min_obstacle_clearance_m", "path_error_free_p95_m",
                "coordination_error_max_m"} <= set(m)
    report = (out / "report.md").read_text()
    assert "## Worst missions" in report and (out / "plots" / "path_error_free_p95.png").exists()
    assert len(c["worst"]) == min(5, c["flown"])
    assert all((out / "plots" / p).exists() for w in c["worst"] for p in w["plots"])


def test_every_written_mission_is_a_file_validate_reads(tmp_path, capsys):
    files = write_missions(2, 8, tmp_path / "missions")
    for file in files:
        assert validate_main(str(file)) in (0, 1)          # OK or refused with its errors, never a crash
    assert "internal error" not in capsys.readouterr().err


def test_the_same_seed_gives_the_same_missions_and_results(tmp_path):
    a = run_campaign(tmp_path / "a", count=4, seed=7, extra=["--no-report"])
    b = run_campaign(tmp_path / "b", count=4, seed=7, extra=["--no-report"])
    for m in a["missions"]:
        assert (tmp_path / "a" / "missions" / m["file"]).read_bytes() == \
            (tmp_path / "b" / "missions" / m["file"]).read_bytes()
    assert without_timing(a) == without_timing(b)
    assert generate(8, 0) != generate(7, 0)


def test_a_refused_mission_is_recorded_with_its_reason(tmp_path):
    data = generate(4, 0)
    data["path"] = {"type": "line", "start_m": [0, 0], "end_m": [3000, 0]}
    data["coordination"] = {"graph": "ring", "offsets": "even"}
    file = tmp_path / "missions" / "bad.yaml"
    file.parent.mkdir()
    file.write_text(yaml.safe_dump(data))
    row = runner.mission_task(0, str(file), 4, 30.0)
    assert row["refused"].startswith("coordination.offsets: even offsets need a closed path")
    assert "flight" not in row


def test_a_flight_that_raises_is_recorded_in_its_row(tmp_path, monkeypatch):
    (file,) = [f for f in write_missions(4, 6, tmp_path / "missions") if _accepted(f)][:1]

    def broken(plan, duration_s, seed, plot_dir=None):
        raise RuntimeError("model diverged")
    monkeypatch.setattr(flight, "fly", broken)
    row = runner.mission_task(0, str(file), 4, 30.0)
    assert row["refused"] is None and row["flight"] is None and row["error"] == "RuntimeError: model diverged"


def _accepted(file) -> bool:
    try:
        load_plan(file)
        return True
    except ValueError:
        return False


def test_two_workers_give_the_same_rows_as_one(tmp_path):
    files = write_missions(8, 4, tmp_path / "missions")     # three of the four are accepted and flown
    jobs = [(k, str(f), 5, 20.0) for k, f in enumerate(files)]
    one = sorted(runner.run_local(jobs, 1), key=lambda r: r["index"])
    two = sorted(runner.run_local(jobs, 2), key=lambda r: r["index"])
    assert without_timing(one) == without_timing(two)
    assert any(r.get("flight") for r in one)


@pytest.mark.slow
def test_the_ray_engine_gives_the_same_rows_as_the_local_pool(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    files = write_missions(5, 3, tmp_path / "missions")
    jobs = [(k, str(f), 5, 20.0) for k, f in enumerate(files)]
    try:
        local = sorted(runner.run_local(jobs, 1), key=lambda r: r["index"])
        remote = sorted(runner.run_ray(jobs, 2), key=lambda r: r["index"])
    finally:
        ray.shutdown()
    assert without_timing(local) == without_timing(remote)


def test_the_ray_engine_without_ray_names_the_extra(monkeypatch):
    import builtins
    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(SystemExit) as info:
        next(runner.run_ray([], 1))
    assert "pip install -e '.[ray]'" in str(info.value)


@pytest.mark.sitl
def test_a_campaign_mission_flies_on_the_rig(tmp_path):
    """The rig leg (--sitl): the first small accepted mission of a seed, flown by the real station with its embedded
    JSBSim SITL; its row holds summary.json's fleet figures."""
    from sim.campaign import sitl
    files = write_missions(4, 40, tmp_path / "missions")
    small = next(f for f in files if _accepted(f) and load_plan(f).n <= 3)
    figures = sitl.fly_sitl(small, tmp_path / "rig", 90.0)     # past the missions' 60 s settle time
    assert "error" not in figures and figures["exit"] == 0 and figures["model"] == "jsbsim-sitl"
    assert figures["min_separation_m"] is not None and figures["path_error_p95_m"] is not None
    assert (tmp_path / "rig" / "summary.json").exists()
