"""Real PX4 SITL firmware with its SIH simulator as the rig (`--firmware px4`, sim/rig/px4.py). The flight test needs
the user's own build: it runs when PX4_BIN names the px4 of a PX4 SITL build tree and is skipped otherwise
(docs/design/ARDUPILOT_SITL.md, "PX4", says how it was built here). The launcher's checks run always."""
import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import yaml

from gcs_process import MISSION, load_summary, read_events
from sim.rig import px4

ROOT = Path(__file__).resolve().parents[1]
BINARY = os.environ.get("PX4_BIN", "")
SPEEDUP = 2


def test_each_instance_gets_its_sysid_start_and_the_rigs_failsafe():
    spec = SimpleNamespace(sysid=7, start_heading_deg=90.0, start_alt_agl_m=120.0)
    env = px4.instance_env(spec, -35.1, 149.2, 584.0, 5.0, {None: {"FW_R_LIM": 40.0}, 7: {"NAV_DLL_ACT": 1}})
    assert env["PX4_PARAM_MAV_SYS_ID"] == "7" and env["PX4_SIM_MODEL"] == "sihsim_airplane"
    assert float(env["PX4_PARAM_SIH_LOC_LAT0"]) == -35.1 and float(env["PX4_PARAM_SIH_LOC_H0"]) == 584.0
    assert math.isclose(float(env["PX4_PARAM_SIH_LOC_YAW0"]), math.pi / 2, rel_tol=1e-6)
    assert float(env["PX4_PARAM_MIS_TAKEOFF_ALT"]) == 120.0 and env["PX4_SIM_SPEED_FACTOR"] == "5"
    assert env["PX4_PARAM_FW_R_LIM"] == "40" and env["PX4_PARAM_NAV_DLL_ACT"] == "1"   # --param over the rig's 2


def test_a_binary_outside_a_build_tree_is_refused_with_the_fix(tmp_path):
    exe = tmp_path / "px4"
    exe.write_text("#!/bin/sh\n")
    exe.chmod(0o755)
    fleet = SimpleNamespace(origin=(0.0, 0.0, 0.0), aircraft=[])
    with pytest.raises(px4.FirmwareError, match="build/px4_sitl_default/bin/px4"):
        px4.run(fleet, str(exe), 1.0, None, {})
    with pytest.raises(px4.FirmwareError, match="not an executable"):
        px4.run(fleet, str(tmp_path / "missing"), 1.0, None, {})


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.skipif(not (BINARY and os.access(BINARY, os.X_OK)), reason="PX4_BIN is not set to a PX4 SITL px4")
def test_one_command_flies_a_mission_on_real_px4_in_guided_course(tmp_path):
    """Three generic fixed-wings on the loiter circle, no tower: engaged in Guided Course, every command accepted,
    no violation, all handed back to AUTO.LOITER."""
    mission = yaml.safe_load(MISSION.read_text())
    mission.update(name="px4_circle", obstacles=[], wind={"speed_mps": 0.0, "from_deg": 270})
    mission["vehicles"] = [dict(v, type="plane") for v in mission["vehicles"][:3]]
    path = tmp_path / "px4_circle.yaml"
    path.write_text(yaml.safe_dump(mission))
    out = tmp_path / "run"
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
    done = subprocess.run([sys.executable, "-m", "dscvf_gcs.cli", "--mission", str(path), "--firmware", "px4",
                           "--binary", BINARY, "--speedup", str(SPEEDUP), "--duration", "90", "-q", "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    sysids = [v["sysid"] for v in mission["vehicles"]]
    summary, events = load_summary(out, sysids), read_events(out)
    assert {e["sysid"] for e in events if e["event"] == "engage"} == set(sysids)
    guided = {e["sysid"] for e in events if e["event"] == "mode_set" and e["mode"] == "AUTO.GUIDED_COURSE" and e["ok"]}
    assert guided == set(sysids)
    fleet = summary["fleet"]
    assert fleet["separation_violations"] == 0 and fleet["obstacle_violations"] == 0, fleet
    assert fleet["curvature_violations"] == 0, fleet
    for a in summary["aircraft"]:
        assert a["final_mode"] == "AUTO.LOITER" and a["commands_rejected"] == 0, a
        assert a["commands_sent"] > 100, a
