"""The real `dscvf-gcs` process for the tests that fly it (on its embedded SITL fleet unless --connect is given):
its command line, start, its events while it runs, its end, and the run folder it leaves (summary.json checked for
the keys every flight writes)."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dscvf_gcs.station.timing import LATE_STEP_PERIODS, STARVED_FRACTION

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "loiter.yaml"
SYSIDS = [1, 2, 3, 4]
SPEEDUP = 5                 # the flights judged on behaviour, at a speed-up a 2-core machine holds (late-steps.md)
AIRCRAFT_KEYS = {"sysid", "type", "turn_radius_m", "roll_limit_deg", "max_roll_deg_observed",
                 "max_turn_rate_cmd_dps", "turn_rate_limit_dps", "path_error_m", "coordination_error",
                 "min_separation_m", "min_obstacle_clearance_m", "avoidance_active_frac", "commands_sent",
                 "commands_rejected", "final_mode", "path_error_free_m", "coordination_error_free",
                 "free_recover_time_s", "roll_over_limit_steps", "roll_over_limit_max_deg"}
FLEET_KEYS = {"min_separation_m", "min_obstacle_clearance_m", "separation_violations", "obstacle_violations",
              "curvature_violations", "failsafe_events", "path_error_p95_m", "path_error_free_p95_m",
              "coordination_error_max", "coordination_error_free_max", "roll_max_deg", "roll_over_limit_steps"}
TOP_KEYS = {"mission", "sim_time_s", "wall_time_s", "speedup", "control_rate_hz", "aircraft", "fleet"}


def gcs_command(out_dir, *extra, mission=MISSION, speedup=SPEEDUP):
    return [sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(mission), "--speedup", str(speedup),
            "--out", str(out_dir), "-q", *extra]


def start_gcs(out_dir, *extra, mission=MISSION, speedup=SPEEDUP, preexec_fn=None):
    """preexec_fn: run in the child before the GCS starts (e.g. a file size limit: test_run_folder.py)."""
    env = dict(os.environ, MPLBACKEND="Agg", JSBSIM_DEBUG="0")
    return subprocess.Popen(gcs_command(out_dir, *extra, mission=mission, speedup=speedup), cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=preexec_fn)


def read_events(out_dir):
    path = Path(out_dir) / "events.jsonl"
    if not path.exists():
        return []
    events = []
    for line in path.read_text().splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:     # a line being written
            pass
    return events


def wait_events(out_dir, proc, predicate, timeout_wall_s=60.0):
    deadline = time.monotonic() + timeout_wall_s
    while time.monotonic() < deadline:
        events = read_events(out_dir)
        if predicate(events):
            return events
        if proc.poll() is not None:
            raise AssertionError(f"dscvf-gcs exited early ({proc.returncode}): {proc.stderr.read()[-3000:]}")
        time.sleep(0.05)
    raise AssertionError(f"timed out; last events: {[e['event'] for e in read_events(out_dir)][-20:]}")


def all_engaged(events):
    return {e["sysid"] for e in events if e["event"] == "engage"} == set(SYSIDS)


def finish(proc, timeout_wall_s=120.0):
    try:
        out, err = proc.communicate(timeout=timeout_wall_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        raise AssertionError(f"dscvf-gcs did not finish: {err[-3000:]}") from None
    return proc.returncode, out, err


def load_summary(out_dir, sysids=SYSIDS):
    summary = json.loads((Path(out_dir) / "summary.json").read_text())
    assert TOP_KEYS <= set(summary)
    rate = summary["control_rate_hz"]
    assert {"target", "achieved", "steps", "expected_steps", "missed_steps", "late_steps", "late_step_s",
            "longest_step_s", "starved"} <= set(rate)
    if rate["steps"]:                # the loop's timing: the longest step is at least a period, late ones are counted
        assert 0 <= rate["late_steps"] <= rate["steps"] and rate["longest_step_s"] >= 0.5 / rate["target"]
        assert rate["late_step_s"] == pytest.approx(LATE_STEP_PERIODS / rate["target"])
        # every period of the vehicle time flown had a step, or was missed
        assert rate["missed_steps"] == max(0, rate["expected_steps"] - rate["steps"])
        assert rate["starved"] == (rate["missed_steps"] > STARVED_FRACTION * rate["expected_steps"]
                                   or rate["late_steps"] > STARVED_FRACTION * rate["steps"])
    assert FLEET_KEYS <= set(summary["fleet"])
    assert [a["sysid"] for a in summary["aircraft"]] == list(sysids)
    for a in summary["aircraft"]:
        assert AIRCRAFT_KEYS <= set(a), AIRCRAFT_KEYS - set(a)
        assert {"rms", "p95", "max"} <= set(a["path_error_m"]) and {"rms", "p95", "max"} <= set(a["path_error_free_m"])
        assert {"rms", "max"} <= set(a["coordination_error"]) and {"rms", "max"} <= set(a["coordination_error_free"])
        # T_recover is one full turn at the turn limit: 2π·ρ/V_ground,max (metrics.py, station/setup.py recover_time_s)
        assert a["free_recover_time_s"] == pytest.approx(360.0 / a["turn_rate_limit_dps"], rel=1e-6)
    return summary


def assert_run_folder(out_dir):
    out = Path(out_dir)
    for name in ("mission.resolved.yaml", "fleet.tlog", "events.jsonl", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    # gamma.png only when an episode latched a γ; summary.json says which (recorder.py gamma_plot_note)
    gamma = json.loads((out / "summary.json").read_text())["plots"]["gamma_png"]
    expected = ["errors.png"] + (["gamma.png"] if gamma == "written" else []) + ["roll.png", "trajectories.png"]
    assert gamma == "written" or gamma.startswith("not written: "), gamma
    assert sorted(p.name for p in (out / "plots").glob("*.png")) == expected


def sitl_pid_gone(events):
    pid = next(e["pid"] for e in events if e["event"] == "sitl_started")
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False
