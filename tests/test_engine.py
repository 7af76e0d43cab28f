"""The campaign engine (sim.engine) under the campaign and the benchmark: a task whose process is killed is run
again and the campaign completes with the same figures; a task that raises is not run again; results stream to the
JSON as they finish; the same seed reproduces. The local pool always, Ray when it is installed."""
from __future__ import annotations

import json
import os
import signal
from pathlib import Path as FsPath

import pytest

from fakes import without_keys
from sim import engine
from sim.bench import suite
from sim.campaign import runner
from sim.campaign.generate import write_missions

TIMING_KEYS = {"wall_s", "task_wall_s", "started_utc", "wall_time_s", "attempts", "compute_us_per_robot_step"}
BENCH_ARGS = ["--quick", "--scenarios", "S1-paper-mixed_rhoF-offset_rho0", "S4-paper-n4", "--methods", "dscvf",
              "gvf-only", "--max-duration", "3", "--no-plots"]


def without_timing(x):
    return without_keys(x, TIMING_KEYS)


# ---------------------------------------------------------------- tasks the tests run in the workers
def square_or_die(marker_dir: str, x: int, deaths: int) -> int:
    """x², after this task's process was SIGKILLed `deaths` times (one marker file a death, claimed by exclusive
    creation: two workers running tasks with the same x at once cannot both take the same death)."""
    for n in range(deaths):
        try:
            fd = os.open(FsPath(marker_dir) / f"{x}-{n}", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            continue
        os.close(fd)
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x


def raise_for_odd(marker_dir: str, x: int) -> int:
    (FsPath(marker_dir) / f"ran-{x}-{os.urandom(4).hex()}").touch()
    if x % 2:
        raise ValueError(f"odd {x}")
    return x


def mission_killed_once(marker_dir: str, index: int, file: str, seed: int, duration_s: float) -> dict:
    square_or_die(marker_dir, index, 1 if index == 1 else 0)
    return runner.mission_task(index, file, seed, duration_s)


REAL_FLIGHT_TASK = suite.flight_task


def bench_killed_once(marker_dir: str, *args) -> dict:
    square_or_die(marker_dir, 0, 1)
    return REAL_FLIGHT_TASK(*args)


# ---------------------------------------------------------------- the local pool
def test_a_killed_task_is_run_again_and_the_others_finish(tmp_path):
    jobs = {x: (str(tmp_path), x, 1 if x == 2 else 0) for x in range(5)}
    retried = []
    out = dict(engine.run(square_or_die, jobs, "local", 2, on_retry=lambda key, n: retried.append((key, n))))
    assert {k: o.value for k, o in out.items()} == {x: x * x for x in range(5)}
    assert out[2].attempts == 2 and all(out[x].attempts == 1 for x in (0, 1, 3, 4))
    assert retried == [(2, 1)]


def test_a_task_killed_past_the_retries_is_lost_not_a_figure(tmp_path):
    jobs = {0: (str(tmp_path), 0, engine.RETRIES + 1), 1: (str(tmp_path), 3, 0)}
    out = dict(engine.run(square_or_die, jobs, "local", 2))
    assert isinstance(out[0], engine.Lost) and out[0].attempts == engine.RETRIES + 1
    assert "worker died" in out[0].error
    assert out[1] == engine.Done(9)


def test_a_task_that_raises_is_reported_once_and_never_run_again(tmp_path):
    out = dict(engine.run(raise_for_odd, {x: (str(tmp_path), x) for x in range(4)}, "local", 2))
    assert isinstance(out[1], engine.Raised) and out[1].error == "ValueError: odd 1" and out[1].attempts == 1
    assert isinstance(out[3], engine.Raised) and out[0] == engine.Done(0) and out[2] == engine.Done(2)
    assert len(list(tmp_path.glob("ran-*"))) == 4                 # each task ran exactly once


def test_one_worker_runs_in_this_process_and_keeps_the_two_kinds_apart(tmp_path):
    out = dict(engine.run(raise_for_odd, {x: (str(tmp_path), x) for x in range(2)}, "local", 1))
    assert out[0] == engine.Done(0) and isinstance(out[1], engine.Raised)


def test_an_unknown_engine_is_refused():
    with pytest.raises(ValueError, match="engine 'spark' is unknown"):
        next(engine.run(square_or_die, {}, "spark", 1))


def test_a_campaign_task_killed_mid_campaign_still_gives_the_same_figures(tmp_path):
    files = write_missions(8, 4, tmp_path / "missions")     # three of the four are accepted and flown
    jobs = [(k, str(f), 5, 20.0) for k, f in enumerate(files)]
    clean = sorted(runner.run_local(jobs, 1), key=lambda r: r["index"])
    marks = tmp_path / "marks"
    marks.mkdir()
    by_index = {j[0]: (str(marks), *j) for j in jobs}
    killed = sorted((runner.outcome_row(jobs[k], o) for k, o in engine.run(mission_killed_once, by_index, "local", 2)),
                    key=lambda r: r["index"])
    assert killed[1]["attempts"] == 2 and "lost" not in killed[1] and killed[1].get("error") is None
    assert without_timing(killed) == without_timing(clean)
    assert sum(bool(r.get("flight")) for r in clean) == 3


def test_a_bench_flight_killed_is_run_again_with_the_same_run_row(tmp_path, monkeypatch):
    monkeypatch.setattr(suite, "flight_task", _bench_hook(tmp_path, suite.flight_task))
    rc = suite.main([*BENCH_ARGS, "--workers", "2", "--out", str(tmp_path / "killed")])
    monkeypatch.undo()
    assert rc == 0
    assert suite.main([*BENCH_ARGS, "--out", str(tmp_path / "clean")]) == 0
    killed, clean = (json.loads((tmp_path / d / "bench.json").read_text()) for d in ("killed", "clean"))
    assert killed["complete"] and killed["errors"] == 0
    assert sum(r.get("attempts", 1) == 2 for r in killed["runs"]) == 1
    assert without_timing(killed["runs"]) == without_timing(clean["runs"])
    assert without_timing(killed["aggregate"]) == without_timing(clean["aggregate"])


def _bench_hook(marks_dir, flight_task):
    """flight_task whose first call SIGKILLs its process (a module-level function: the pool pickles it by name)."""
    global _BENCH_MARKS
    _BENCH_MARKS = str(marks_dir)
    return _bench_first_killed


_BENCH_MARKS = ""


def _bench_first_killed(*args):
    return bench_killed_once(_BENCH_MARKS, *args)


def test_bench_streams_finished_runs_and_two_workers_match_one(tmp_path):
    seen = []
    specs = [s for s in suite.scenarios.suite(quick=True) if s.name in BENCH_ARGS]
    res = suite.run_suite(specs, ["dscvf", "gvf-only"], quick=True, max_duration_s=3, plots=False, progress=False,
                          workers=2, on_run=lambda runs: seen.append(len(runs)))
    one = suite.run_suite(specs, ["dscvf", "gvf-only"], quick=True, max_duration_s=3, plots=False, progress=False)
    assert seen == [1, 2, 3, 4]
    assert [(r["scenario"], r["method"]) for r in res["runs"]] == [(r["scenario"], r["method"]) for r in one["runs"]]
    assert without_timing(res["runs"]) == without_timing(one["runs"])


def test_an_interrupted_campaign_keeps_its_finished_missions(tmp_path, monkeypatch):
    from sim.campaign import __main__ as campaign_cli
    real = runner.run_engine

    def interrupted(jobs, engine_name, workers):
        for k, row in enumerate(real(jobs, engine_name, workers)):
            if k == 2:
                raise KeyboardInterrupt
            yield row
    monkeypatch.setattr(runner, "run_engine", interrupted)
    monkeypatch.setattr(campaign_cli, "WRITE_EVERY_S", 1e9)
    argv = ["--count", "4", "--seed", "8", "--duration", "20", "--workers", "1", "--no-report"]
    assert campaign_cli.main([*argv, "--out", str(tmp_path / "cut")]) == 130
    cut = json.loads((tmp_path / "cut" / "campaign.json").read_text())
    assert cut["complete"] is False and cut["done"] == 2 and [m["index"] for m in cut["missions"]] == [0, 1]
    monkeypatch.undo()
    assert campaign_cli.main([*argv, "--out", str(tmp_path / "full")]) == 0
    full = json.loads((tmp_path / "full" / "campaign.json").read_text())
    assert full["complete"] and full["done"] == 4
    assert without_timing(cut["missions"]) == without_timing(full["missions"][:2])


# ---------------------------------------------------------------- Ray (an optional extra)
@pytest.mark.slow
def test_ray_runs_a_killed_task_again_and_does_not_retry_a_raise(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is an optional extra: pip install -e '.[ray]'")
    from ray import cloudpickle
    cloudpickle.register_pickle_by_value(__import__(__name__))     # Ray's workers do not import tests/
    try:
        out = dict(engine.run(square_or_die, {x: (str(tmp_path), x, 1 if x == 1 else 0) for x in range(3)}, "ray", 2))
        raised = dict(engine.run(raise_for_odd, {x: (str(tmp_path), x) for x in range(2)}, "ray", 2))
    finally:
        ray.shutdown()
        cloudpickle.unregister_pickle_by_value(__import__(__name__))
    assert {k: o.value for k, o in out.items()} == {0: 0, 1: 1, 2: 4}
    assert len(list(tmp_path.glob("1-*"))) == 1                   # task 1 died once and was run again
    assert isinstance(raised[1], engine.Raised) and raised[1].error == "ValueError: odd 1"
    assert len(list(tmp_path.glob("ran-1-*"))) == 1               # the raise was not retried
