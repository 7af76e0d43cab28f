"""A real aircraft's profile (aircraft/plane.yaml): no JSBSim model, limits from the connected autopilot, no start
needed with --connect; refused by the rigs with one line."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from dscvf_gcs.mission import load_plan
from dscvf_gcs.station.engage import autopilot_limits
from dscvf_gcs.station.setup import AircraftSetup, rig_refusal

ROOT = Path(__file__).resolve().parents[1]
LOITER = ROOT / "missions" / "loiter.yaml"


def _plane_mission(tmp_path, keep_start: bool) -> Path:
    """missions/loiter.yaml flown by `type: plane` aircraft, with or without their starts."""
    text = LOITER.read_text()
    if keep_start:
        text = text.replace("type: aerosonde", "type: plane")
    else:
        text = re.sub(r"type: aerosonde, start: \{[^}]*\}\}", "type: plane}", text)
    path = tmp_path / ("plane_start.yaml" if keep_start else "plane.yaml")
    path.write_text(text)
    return path


def _run(*args):
    return subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_validate_takes_a_plane_without_starts_and_says_what_it_did_not_check(tmp_path):
    done = _run("dscvf_gcs.cli", "validate", str(_plane_mission(tmp_path, keep_start=False)))
    assert done.returncode == 0, done.stderr
    assert "note: vehicles[0].type: plane: limits_from_autopilot" in done.stdout
    assert "bank 35 deg, airspeed 15..30 m/s" in done.stdout         # the profile's stated defaults
    assert "start: none given" in done.stdout and "start checks" in done.stdout


def test_a_plane_without_starts_is_placed_on_its_path_at_its_offset(tmp_path):
    plan = load_plan(str(_plane_mission(tmp_path, keep_start=False)))
    radius = 250.0
    assert plan.start_pos_m == pytest.approx(radius * plan.start_pos_m / abs(plan.start_pos_m).max(axis=1)[:, None])
    assert plan.w0 == pytest.approx(plan.w_star, abs=1e-3)
    assert rig_refusal(plan).startswith("vehicles[0].start: missing")


def test_the_rigs_refuse_a_plane_with_one_line(tmp_path):
    with_start = _plane_mission(tmp_path, keep_start=True)
    plan = load_plan(str(with_start))
    assert "no jsbsim_model" in rig_refusal(plan)
    assert rig_refusal(plan, firmware="arduplane") is None          # ArduPlane SITL flies any fixed-wing
    done = _run("sim.rig.fleet", "--mission", str(with_start))
    assert done.returncode == 2 and "jsbsim_model: none" in done.stderr and "Traceback" not in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    done = _run("dscvf_gcs.cli", "--mission", str(_plane_mission(tmp_path, keep_start=False)), "--out",
                str(tmp_path / "run"), "-q")
    assert done.returncode == 2 and "vehicles[0].start: missing" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "run").exists()                          # refused before anything starts


def _setup() -> AircraftSetup:
    return AircraftSetup(sysid=1, type="plane", path_index=0, safety_radius_m=15.0, roll_limit_deg=35.0,
                         airspeed_mps=22.0, min_airspeed_mps=15.0, max_airspeed_mps=30.0, altitude_m=100.0,
                         w_star=0.0, limits_from_autopilot=True)


def test_the_autopilots_limits_replace_the_defaults_only_when_all_were_read_and_ordered():
    a = _setup()
    params = {"ROLL_LIMIT_DEG": 45.0, "AIRSPEED_MIN": 12.0, "AIRSPEED_CRUISE": 20.0, "AIRSPEED_MAX": 25.0}
    assert autopilot_limits(a, params, "ardupilot") == "autopilot"
    assert (a.roll_limit_deg, a.min_airspeed_mps, a.airspeed_mps, a.max_airspeed_mps) == (45.0, 12.0, 20.0, 25.0)
    a = _setup()
    source = autopilot_limits(a, {k: v for k, v in params.items() if k != "AIRSPEED_MAX"}, "ardupilot")
    assert source.startswith("profile defaults") and "AIRSPEED_MAX" in source and a.roll_limit_deg == 35.0
    a = _setup()
    assert autopilot_limits(a, {**params, "AIRSPEED_CRUISE": 30.0}, "ardupilot").startswith("profile defaults")
    assert a.airspeed_mps == 22.0
    a = _setup()
    px4 = {"FW_R_LIM": 50.0, "FW_AIRSPD_MIN": 10.0, "FW_AIRSPD_TRIM": 15.0, "FW_AIRSPD_MAX": 20.0}
    assert autopilot_limits(a, px4, "px4") == "autopilot" and a.roll_limit_deg == 50.0


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_connected_plane_flies_on_the_autopilots_limits(tmp_path):
    """The rig flies the Aerosonde mission with ROLL_LIMIT_DEG 36 and AIRSPEED_CRUISE 23; the GCS flies the same
    fleet as `type: plane` without starts, over --connect: it takes the autopilot's bank limit and cruise."""
    from tests.gcs_process import finish, load_summary, read_events, start_gcs, wait_events
    from tests.rig import single_port_rig
    from tests.test_gcs_sitl import free_port
    port = free_port()
    out = tmp_path / "run"
    with single_port_rig(LOITER, port, 5.0, extra=("--param", "ROLL_LIMIT_DEG=36", "--param",
                                                   "AIRSPEED_CRUISE=23")):
        proc = start_gcs(out, "--connect", f"udpin:127.0.0.1:{port}", "--duration", "40",
                         mission=_plane_mission(tmp_path, keep_start=False))
        wait_events(out, proc, lambda ev: any(e["event"] == "engage" for e in ev), timeout_wall_s=120)
        rc, _, err = finish(proc)
    assert rc == 0, err[-3000:]
    limits = [e for e in read_events(out) if e["event"] == "limits"]
    assert len(limits) == 4
    for e in limits:
        assert e["limits_source"] == "autopilot" and e["roll_limit_deg"] == 36.0 and e["airspeed_mps"] == 23.0
    summary = load_summary(out)
    assert summary["fleet"]["curvature_violations"] == 0
    for a in summary["aircraft"]:
        assert a["roll_limit_deg"] == 36.0 and a["final_mode"] == "LOITER", json.dumps(a)
