"""Real ArduPlane SITL firmware as the rig (`--firmware arduplane`, sim/rig/arduplane.py). These tests need the
user's own build: they run when ARDUPLANE_BIN names an arduplane SITL executable and are skipped otherwise
(docs/design/ARDUPILOT_SITL.md says how it was built here)."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gcs_process import MISSION, SYSIDS, load_summary, read_events

ROOT = Path(__file__).resolve().parents[1]
BINARY = os.environ.get("ARDUPLANE_BIN", "")
pytestmark = [pytest.mark.sitl, pytest.mark.slow,
              pytest.mark.skipif(not (BINARY and os.access(BINARY, os.X_OK)),
                                 reason="ARDUPLANE_BIN is not set to an ArduPlane SITL executable")]
SPEEDUP = 5


def run(args, timeout_s):
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
    return subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout_s)


def test_one_command_flies_the_mission_on_real_arduplane(tmp_path):
    out = tmp_path / "run"
    done = run(["-m", "dscvf_gcs.cli", "--mission", str(MISSION), "--firmware", "arduplane", "--binary", BINARY,
                "--speedup", str(SPEEDUP), "--duration", "60", "-q", "--out", str(out)], timeout_s=600)
    assert done.returncode == 0, done.stderr[-3000:]
    summary, events = load_summary(out), read_events(out)
    assert {e["sysid"] for e in events if e["event"] == "engage"} == set(SYSIDS)
    fleet = summary["fleet"]
    assert fleet["separation_violations"] == 0 and fleet["obstacle_violations"] == 0, fleet
    assert fleet["curvature_violations"] == 0, fleet
    for a in summary["aircraft"]:
        assert a["final_mode"] == "LOITER" and a["commands_rejected"] == 0, a
        assert a["commands_sent"] > 100, a


def test_the_audit_refuses_arduplanes_own_failsafe_defaults(tmp_path):
    """FS_GCS_ENABL 0 and FS_LONG_ACTN 0 (ArduPlane's shipped defaults) on both instances: nothing is engaged, exit
    2, the message names the parameter and the fix."""
    mission = yaml.safe_load(MISSION.read_text())
    mission["vehicles"] = mission["vehicles"][:2]
    mission["name"] = "two"
    path = tmp_path / "two.yaml"
    path.write_text(yaml.safe_dump(mission))
    rig = subprocess.Popen([sys.executable, "-m", "sim.rig.fleet", "--firmware", "arduplane", "--binary", BINARY,
                            "--mission", str(path), "--speedup", str(SPEEDUP), "--workdir", str(tmp_path / "ap"),
                            "--param", "FS_GCS_ENABL=0", "--param", "FS_LONG_ACTN=0"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        line = ""
        while " aircraft ready; " not in line:
            line = rig.stdout.readline()
            assert line or rig.poll() is None, "the ArduPlane rig exited before its ready line"
        tcp = line.split("tcp: ")[1].split(";")[0].split(",")
        done = run(["-m", "dscvf_gcs.cli", "--mission", str(path), *[a for hp in tcp for a in ("--connect",
                    f"tcp:{hp}")], "--speedup", str(SPEEDUP), "--duration", "30", "-q", "--out",
                    str(tmp_path / "run")], timeout_s=300)
    finally:
        os.killpg(rig.pid, 2)
        rig.wait(timeout=30)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert "FS_GCS_ENABL 0" in done.stderr and "--set-failsafe" in done.stderr
    assert not [e for e in read_events(tmp_path / "run") if e["event"] == "engage"]
