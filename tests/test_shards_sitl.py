"""One mission flown by several ground-station shards (`dscvf-gcs --shards N`, station/shard.py) on the real JSBSim
rig, the shards exchanging their aircraft's state over real Zenoh on loopback (peer mode, explicit endpoints).

The coordination bound is the one-process acceptance's (5° of spacing, tests/test_gcs_sitl.py): a cross-shard
neighbour's w reaches a shard within the exchange's latency (p99 well under 20 ms wall on loopback: 0.1 vehicle s at
5×), advanced by its w-rate over it, so the error it adds is at most ω·0.1 s ≈ 0.008 rad on the 250 m circle at
20 m/s — a tenth of the bound; a shard flight must meet the same acceptance as one process."""
import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

from dscvf_gcs.protocol import parse_ready_line
from gcs_process import read_events as events
from rig import FleetWatch

pytest.importorskip("zenoh")
pytestmark = [pytest.mark.sitl, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "loiter.yaml"       # four aircraft, ring graph 1-2-3-4-1, a tower on the circle
SPEEDUP = 5
SLOWER_SPEEDUPS = (2.5, 1.25)                     # a flight whose loop starved (a busy host) is flown again at these
COORDINATION_MAX_W = math.radians(5.0)            # the acceptance's bound (w is the circle's angle)
FS_LONG_TIMEOUT_S = 5.0                           # the rig's GCS failsafe: RTL this long after the last heartbeat


def start_shards(out: Path, shards: int, duration_s: float, speedup: float = SPEEDUP) -> subprocess.Popen:
    env = dict(os.environ, MPLBACKEND="Agg", JSBSIM_DEBUG="0", PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(MISSION), "--shards",
                             str(shards), "--speedup", f"{speedup:g}", "--duration", f"{duration_s:g}", "--out",
                             str(out), "--no-plots", "-q"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def finish(proc: subprocess.Popen, timeout_wall_s: float = 300.0):
    try:
        out, err = proc.communicate(timeout=timeout_wall_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=90)
        raise AssertionError(f"dscvf-gcs --shards did not finish: {err[-3000:]}") from None
    return proc.returncode, out, err


def fly_shards_on_time(out_dir: Path, shards: int, duration_s: float) -> tuple[dict, Path]:
    """A whole shard flight judged only once every shard's loop kept up (the merged control_rate_hz.starved false,
    as tests/test_gcs_sitl.py's fly_on_time judges one process): a starved flight (a busy host: the rig and N
    stations share its cores) is flown again at the next of SLOWER_SPEEDUPS. The summary and its run folder."""
    tried = []
    for attempt, x in enumerate((SPEEDUP, *SLOWER_SPEEDUPS)):
        out = out_dir if attempt == 0 else out_dir.with_name(f"{out_dir.name}-{x:g}x")
        code, _, err = finish(start_shards(out, shards, duration_s, x), timeout_wall_s=90.0 + duration_s / x * 3.0)
        assert code == 0, err[-3000:]
        summary = json.loads((out / "summary.json").read_text())
        rate = summary["control_rate_hz"]
        if not rate["starved"]:
            return summary, out
        tried.append(f"{x:g}x: {rate['missed_steps']} of {rate['expected_steps']} periods missed, "
                     f"{rate['late_steps']} late")
        warnings.warn(f"a shard's control loop was starved at {x:g}x ({rate}); flying again slower", stacklevel=2)
    pytest.fail(f"a shard's control loop was starved at every speed-up tried: {'; '.join(tried)}")


def wait_for(predicate, proc, timeout_wall_s: float, what: str):
    deadline = time.monotonic() + timeout_wall_s
    while time.monotonic() < deadline:
        got = predicate()
        if got:
            return got
        assert proc.poll() is None, f"dscvf-gcs --shards exited early ({proc.returncode}) waiting for {what}"
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def assert_flew_together(summary: dict, shards: int) -> None:
    assert summary["shards"] == shards and summary["exit_codes"] == [0] * shards, summary["exit_codes"]
    assert [a["sysid"] for a in summary["aircraft"]] == [1, 2, 3, 4]
    fleet = summary["fleet"]
    assert fleet["separation_violations"] == 0 and fleet["obstacle_violations"] == 0, fleet
    assert fleet["curvature_violations"] == 0, fleet
    for a in summary["aircraft"]:
        assert a["final_mode"] == "LOITER", a            # each shard handed its own back
        assert a["controlled_steps"] > 0, a
        assert a["coordination_samples"]["settled"] > 0, a
    assert fleet["coordination_error_max"] <= COORDINATION_MAX_W, [a["coordination_error"] for a in summary["aircraft"]]
    for s in summary["shard"]:
        lat = s["exchange_latency_wall_s"]
        assert lat is not None and lat["samples"] > 100, s       # the neighbours' states came, step after step
        assert s["bus"]["rejected"] == 0 and s["remote_silent_events"] == 0, s


@pytest.mark.parametrize("shards, owners", [(2, {1: [1, 2], 2: [3, 4]}), (3, {1: [1, 2], 2: [3], 3: [4]})])
def test_shards_fly_one_mission_with_the_ring_across_their_boundary(tmp_path, shards, owners):
    """Two and three shards: each commands only its own aircraft (its tlog holds setpoints to those alone), follows
    the others over the bus, and the fleet meets the one-process acceptance: no violations, coordination within 5°,
    everyone handed back in LOITER."""
    summary, out = fly_shards_on_time(tmp_path / "run", shards, 120.0)
    assert_flew_together(summary, shards)
    layout = json.loads((out / "shards.json").read_text())
    assert {int(k): v for k, v in layout["own_sysids"].items()} == owners
    for k, own in owners.items():
        folder = out / f"shard-{k}"
        evs = events(folder)
        assert {e["sysid"] for e in evs if e["event"] == "engage"} == set(own)     # never a remote aircraft
        # the fleet engaged together: no shard took an aircraft over before every other one was ready or engaged
        kinds = [e["event"] for e in evs]
        assert "fleet_ready" in kinds and kinds.index("fleet_ready") < kinds.index("engage"), kinds
        assert {e["sysid"] for e in evs if e["event"] == "remote_heard"} == {1, 2, 3, 4} - set(own)
        shard = json.loads((folder / "summary.json").read_text())["shard"]
        assert shard["own_sysids"] == own and shard["index"] == k
        for a in json.loads((folder / "summary.json").read_text())["aircraft"]:
            if a["sysid"] not in own:
                assert a["commands_sent"] == 0, a        # a remote row is never commanded


def test_a_killed_shard_leaves_its_aircraft_to_their_failsafe_and_the_others_see_them_silent(tmp_path):
    """Shard 2 (aircraft 3, 4) is SIGKILLed mid-flight. Its aircraft keep the course they were last sent, then their
    own GCS failsafe takes them to RTL (the rig's FS_LONG_TIMEOUT after the last heartbeat); shard 1 sees shard 2's
    liveliness token vanish, models 3 and 4 as silent (silent.py's disc from their last published state and
    failsafe) and flies on to its end without a violation, handing its own aircraft back in LOITER."""
    out = tmp_path / "run"
    proc = start_shards(out, 2, 150.0)
    watch = None
    try:
        wait_for(lambda: {e["sysid"] for e in events(out / "shard-2") if e["event"] == "engage"} == {3, 4}, proc,
                 120.0, "shard 2 engaging 3 and 4")
        ready = wait_for(lambda: next((parse_ready_line(line) for line in (out / "sitl.log").read_text().splitlines()
                                       if parse_ready_line(line)), None), proc, 10.0, "the rig's ready line")
        tcp = dict(zip(ready["sysids"], ready["tcp"]))
        watch = FleetWatch([tcp[3], tcp[4]], [3, 4]).start()
        time.sleep(20.0 / SPEEDUP)                           # 20 vehicle s of flight under shard 2
        assert watch.mode(3) == "GUIDED" and watch.mode(4) == "GUIDED"
        pid = json.loads((out / "shards.json").read_text())["pids"][1]
        os.killpg(pid, signal.SIGKILL)
        t_kill = watch.now_s()
        silent = wait_for(lambda: [e for e in events(out / "shard-1") if e["event"] == "remote_silent"]
                          if len([e for e in events(out / "shard-1") if e["event"] == "remote_silent"]) == 2
                          else None, proc, 30.0, "shard 1 marking 3 and 4 silent")
        assert {e["sysid"] for e in silent} == {3, 4}
        for e in silent:        # the published failsafe: RTL after FS_LONG_TIMEOUT, home known, the course held
            assert e["failsafe_rtl"] and e["failsafe_after_s"] == pytest.approx(FS_LONG_TIMEOUT_S)
            assert e["home_known"] and e["course_setpoint_known"]
        assert any(e["event"] == "shard_lost" and e["shard"] == 2 for e in events(out / "shard-1"))
        wait_for(lambda: watch.mode(3) == "RTL" and watch.mode(4) == "RTL", proc, 60.0, "3 and 4 in RTL")
        for sysid in (3, 4):    # GUIDED held until the failsafe, then RTL: no one else commanded them
            modes = [m for _, m, _ in watch.modes[sysid]]
            assert modes[-2:] == ["GUIDED", "RTL"], modes
            t_rtl = watch.modes[sysid][-1][0]
            assert t_rtl - t_kill[sysid] >= FS_LONG_TIMEOUT_S - 1.0, (t_rtl, t_kill)   # not before its timeout
    finally:
        if watch is not None:
            watch.close()
    code, _, err = finish(proc)
    assert code != 0                                       # a shard died: the launcher says so
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_codes"][0] == 0 and summary["exit_codes"][1] == -signal.SIGKILL
    first = json.loads((out / "shard-1" / "summary.json").read_text())
    assert first["complete"] and first["stop_reason"] == "duration"
    assert first["fleet"]["separation_violations"] == 0 and first["fleet"]["obstacle_violations"] == 0
    assert [a["final_mode"] for a in first["aircraft"] if a["sysid"] in (1, 2)] == ["LOITER", "LOITER"]
    assert first["shard"]["remote_silent_events"] == 2
    assert not json.loads((out / "shard-2" / "summary.json").read_text())["complete"]   # its last checkpoint
