"""The preflight audit (station/audit.py; AUTOPILOT_MAVLINK.md "The preflight audit"): the verdict logic on its own,
the rig's --param option, and the GCS against the real rig over TCP: an aircraft started with ArduPlane's
FS_GCS_ENABL 0 is not engaged (the others are); --set-failsafe sets it to 1 (read back here by our own pymavlink
connection) and engages it, the old value recorded; --no-failsafe-ok engages it with the warning in summary.json."""
import json
import math
from pathlib import Path

import pytest

from dscvf_gcs.field.physics import G_MPS2
from dscvf_gcs.station import audit
from dscvf_gcs.station.audit import AuditInputs
from gcs_process import MISSION, SYSIDS, finish, read_events, start_gcs, wait_events
from rig import tcp_rig
from sim.rig.autopilot import default_params
from sim.rig.fleet import SitlError, load_profile, parse_param

AEROSONDE = load_profile("aerosonde")


def inputs(**kw) -> AuditInputs:
    """missions/loiter.yaml's figures for an Aerosonde: 22 m/s in 3 m/s wind on a 250 m circle, 100 m up."""
    base = dict(roll_limit_deg=40.0, airspeed_mps=22.0, speed_law_min_mps=17.5, speed_law_max_mps=29.5,
                wind_speed_mps=3.0, path_radius_min_m=250.0, alt_target_above_home_m=100.0, home_known=True,
                alt_floor_m=20.0, stale_release_s=30.0, max_airspeed_mps=30.0)
    base.update(kw)
    return AuditInputs(**base)


def rig_params(**changes) -> dict:
    return {**default_params(AEROSONDE, 2), **{k: float(v) for k, v in changes.items()}}


def run(params: dict, dialect: str = "ardupilot", **kw) -> audit.AircraftAudit:
    return audit.audit_aircraft(2, dialect, params, inputs(**kw))


# ------------------------------------------------------------------------------------------------ the verdict logic
def test_the_rig_defaults_have_every_audited_name_and_pass():
    table = default_params(AEROSONDE, 2)
    assert set(audit.ARDUPILOT_PARAMS) <= set(table)
    # ArduPlane-like: the GCS sysid 255 not enforced, no fence; FS_GCS_ENABL 1 (ArduPlane ships 0: see below)
    assert table["MAV_GCS_SYSID"] == table["SYSID_MYGCS"] == 255 and table["SYSID_ENFORCE"] == table["MAV_OPTIONS"] == 0
    assert table["FENCE_ENABLE"] == 0 and table["FS_GCS_ENABL"] == 1 and table["FS_LONG_ACTN"] == 1
    row = run(table)
    assert row.verdict(False) == "engage", [c.message for c in row.refusals() + row.warnings()]
    assert not row.refusals() and not row.warnings()


@pytest.mark.parametrize("value, verdict", [(0, "refuse"), (1, "ok"), (2, "ok"), (3, "refuse")])
def test_gcs_failsafe_off_or_only_in_auto_refuses(value, verdict):
    row = run(rig_params(FS_GCS_ENABL=value))
    check = row.checks["gcs_failsafe"]
    assert check.verdict == verdict and check.value == value
    if verdict == "refuse":
        assert check.failsafe and f"FS_GCS_ENABL {value}" in check.message and "--set-failsafe" in check.message
        assert row.verdict(no_failsafe_ok=False) == "refused"
        assert row.verdict(no_failsafe_ok=True) == "engage_override"


@pytest.mark.parametrize("value, verdict", [(0, "refuse"), (1, "ok"), (2, "warn"), (3, "warn")])
def test_a_long_action_that_continues_refuses(value, verdict):
    check = run(rig_params(FS_LONG_ACTN=value)).checks["long_action"]
    assert check.verdict == verdict
    if value == 0:
        assert check.failsafe and "FS_LONG_ACTN 0" in check.message and "RTL" in check.message


def test_a_gcs_sysid_not_ours_refuses_and_with_enforcement_nothing_overrides_it():
    loose = run(rig_params(MAV_GCS_SYSID=250))
    check = loose.checks["gcs_sysid"]
    assert check.verdict == "refuse" and check.failsafe and "MAV_GCS_SYSID 250" in check.message
    assert loose.verdict(no_failsafe_ok=True) == "engage_override"
    for enforced in (rig_params(MAV_GCS_SYSID=250, MAV_OPTIONS=1),          # ArduPlane 4.7: MAV_OPTIONS bit 0
                     {k: v for k, v in rig_params(SYSID_MYGCS=250, SYSID_ENFORCE=1).items()
                      if k not in ("MAV_GCS_SYSID", "MAV_OPTIONS")}):      # before 4.7
        row = run(enforced)
        check = row.checks["gcs_sysid"]
        assert check.verdict == "refuse" and not check.failsafe and "ignores this GCS" in check.message
        assert row.verdict(no_failsafe_ok=True) == "refused"
    assert run(rig_params(MAV_OPTIONS=1)).checks["gcs_sysid"].verdict == "ok"     # ours, enforced: fine


def test_parameters_not_read_leave_the_aircraft_unaudited():
    row = run({})
    assert row.checks["gcs_failsafe"].verdict == row.checks["long_action"].verdict == "refuse"
    assert "unaudited" in row.checks["gcs_failsafe"].message
    assert row.verdict(False) == "refused" and row.verdict(True) == "engage_override"
    assert audit.unheard_audit(2).verdict(False) == "refused"


def test_a_roll_limit_below_the_profile_warns_with_the_radius_flown_and_refuses_past_the_path():
    check = run(rig_params(ROLL_LIMIT_DEG=30)).checks["roll_limit"]
    rho_m = 25.0 ** 2 / (G_MPS2 * math.tan(math.radians(30)))     # (22 + 3 m/s)² / (g tan 30°) = 110 m
    assert check.verdict == "warn" and f"{rho_m:.0f} m" in check.message
    tight = run(rig_params(ROLL_LIMIT_DEG=30), path_radius_min_m=rho_m - 1).checks["roll_limit"]
    assert tight.verdict == "refuse" and not tight.failsafe and "tightest radius" in tight.message
    assert run(rig_params(ROLL_LIMIT_DEG=45)).checks["roll_limit"].verdict == "ok"


def test_airspeed_limits_must_contain_the_mission_airspeed_and_should_contain_the_speed_law():
    assert run(rig_params(AIRSPEED_MAX=21)).checks["airspeed"].verdict == "refuse"
    assert run(rig_params(AIRSPEED_MIN=23)).checks["airspeed"].verdict == "refuse"
    narrow = run(rig_params(AIRSPEED_MAX=25)).checks["airspeed"]
    assert narrow.verdict == "warn" and "29.5" in narrow.message


def test_an_altitude_target_at_the_floor_refuses_and_a_long_timeout_warns():
    assert run(rig_params(), alt_target_above_home_m=20.0).checks["altitude"].verdict == "refuse"
    assert run(rig_params(), alt_target_above_home_m=20.5).checks["altitude"].verdict == "ok"
    slow = run(rig_params(FS_LONG_TIMEOUT=60)).checks["long_timeout"]
    assert slow.verdict == "warn" and "1800 m" in slow.message       # 30 m/s for 60 s on its last course


def test_set_failsafe_targets_only_what_fails():
    assert audit.failsafe_targets(run(rig_params(FS_GCS_ENABL=0, FS_LONG_ACTN=0))) == {"FS_GCS_ENABL": 1.0,
                                                                                        "FS_LONG_ACTN": 1.0}
    assert audit.failsafe_targets(run(rig_params(FS_GCS_ENABL=2))) == {}
    assert audit.failsafe_targets(run(rig_params(FS_LONG_ACTN=2))) == {"FS_LONG_ACTN": 1.0}     # glide -> RTL
    assert audit.failsafe_targets(run(rig_params(FS_GCS_ENABL=3, FS_LONG_ACTN=2))) == {"FS_GCS_ENABL": 1.0,
                                                                                        "FS_LONG_ACTN": 1.0}


def test_px4_failsafe_parameters_are_decoded_bytewise():
    assert audit.px4_int(audit.px4_int_wire(2)) == 2
    raw = {"NAV_DLL_ACT": audit.px4_int_wire(0), "COM_DL_LOSS_T": audit.px4_int_wire(10), "GF_ACTION":
           audit.px4_int_wire(1), "FW_R_LIM": 50.0, "FW_AIRSPD_MIN": 10.0, "FW_AIRSPD_MAX": 30.0}
    row = audit.audit_aircraft(2, "px4", raw, inputs())
    assert row.checks["gcs_failsafe"].verdict == "refuse" and "NAV_DLL_ACT 0" in row.checks["gcs_failsafe"].message
    assert row.checks["long_timeout"].value == 10.0 and row.checks["long_timeout"].verdict == "ok"
    assert audit.failsafe_targets(row) == {"NAV_DLL_ACT": 2.0}
    raw["NAV_DLL_ACT"] = audit.px4_int_wire(2)
    assert audit.audit_aircraft(2, "px4", raw, inputs()).verdict(False) == "engage"


def test_the_table_has_a_row_per_aircraft_and_a_column_per_check():
    rows = [audit.audit_aircraft(s, "ardupilot", rig_params(FS_GCS_ENABL=0 if s == 2 else 1), inputs())
            for s in SYSIDS]
    lines = audit.format_table(rows, no_failsafe_ok=False).splitlines()
    assert lines[1].split() == ["sysid", *audit.COLUMNS, "verdict"]
    table = [line.split() for line in lines[2:2 + len(SYSIDS)]]
    assert [r[0] for r in table] == [str(s) for s in SYSIDS]
    assert table[1][1:3] == ["0", "refuse"] and table[1][-1] == "refused" and table[0][-1] == "engage"
    assert any(line.startswith("  sysid 2: REFUSED: FS_GCS_ENABL 0") for line in lines)


def test_rig_param_option():
    assert parse_param("2:FS_GCS_ENABL=0") == (2, "FS_GCS_ENABL", 0.0)
    assert parse_param("fs_long_actn=1") == (None, "FS_LONG_ACTN", 1.0)
    for bad in ("FS_GCS_ENABL", "x:FS_GCS_ENABL=0", "FS_GCS_ENABL=zero", "FS_GCS_ENABL=nan"):
        with pytest.raises(SitlError, match="--param"):
            parse_param(bad)


# ------------------------------------------------------------------------------------- the GCS against the rig
SPEEDUP = 5


def rig_param(address: str, sysid: int, name: str, timeout_s: float = 10.0) -> float:
    """NAME as the rig's aircraft SYSID reports it to our own pymavlink connection (sysid 254: not a GCS the
    failsafe counts)."""
    from dscvf_gcs.link import mav  # noqa: F401  (MAVLink 2 before pymavlink)
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(f"tcp:{address}", source_system=254, source_component=190)
    try:
        for _ in range(int(timeout_s / 0.5)):
            conn.mav.param_request_read_send(sysid, 1, name.encode(), -1)
            msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            while msg is not None:
                if msg.get_srcSystem() == sysid and msg.param_id.rstrip("\x00") == name:
                    return float(msg.param_value)
                msg = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
        raise AssertionError(f"no PARAM_VALUE {name} from sysid {sysid} at {address}")
    finally:
        conn.close()


def fly(tmp_path: Path, addresses: list[str], engaged: set[int], *flags: str) -> tuple[list, dict, dict, str]:
    """dscvf-gcs --connect every aircraft until `engaged` (and only those) are engaged, then Ctrl-C: (events,
    summary.json, audit.json, stderr)."""
    out = tmp_path / "run"
    connect = [a for address in addresses for a in ("--connect", f"tcp:{address}")]
    proc = start_gcs(out, *connect, "--duration", "600", *flags, speedup=SPEEDUP)
    try:
        wait_events(out, proc, lambda ev: {e["sysid"] for e in ev if e["event"] == "engage"} >= engaged,
                    timeout_wall_s=120.0)
    finally:
        if proc.poll() is None:
            proc.send_signal(2)
    code, _, err = finish(proc)
    assert code == 0, err[-3000:]
    events = read_events(out)
    summary = json.loads((out / "summary.json").read_text())
    audit_file = json.loads((out / "audit.json").read_text())
    assert [r["sysid"] for r in audit_file["aircraft"]] == SYSIDS        # a row per aircraft
    assert all(set(r["checks"]) == set(audit.COLUMNS) for r in audit_file["aircraft"])
    return events, summary, audit_file, err


def engaged_sysids(events) -> set[int]:
    return {e["sysid"] for e in events if e["event"] == "engage"}


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_an_aircraft_with_fs_gcs_enabl_0_is_not_engaged_the_others_are(tmp_path):
    with tcp_rig(MISSION, SPEEDUP, extra=("--param", "2:FS_GCS_ENABL=0")) as addresses:
        events, summary, audit_file, err = fly(tmp_path, addresses, {1, 3, 4})
        assert rig_param(addresses[1], 2, "FS_GCS_ENABL") == 0.0           # left as it was
    assert engaged_sysids(events) == {1, 3, 4}
    refused = [e for e in events if e["event"] == "engage_refused"]
    assert [e["sysid"] for e in refused] == [2] and "FS_GCS_ENABL 0" in refused[0]["reason"]
    assert "FS_GCS_ENABL 0" in err                                         # the console names it (-q: the error)
    row = audit_file["aircraft"][1]
    assert row["verdict"] == "refused" and row["checks"]["gcs_failsafe"]["value"] == 0
    assert summary["audit"]["refused"] == [2] and summary["aircraft"][1]["audit"] == "refused"
    assert summary["aircraft"][1]["state"] == "failed"


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_set_failsafe_sets_it_reads_it_back_and_records_the_old_value(tmp_path):
    with tcp_rig(MISSION, SPEEDUP, extra=("--param", "2:FS_GCS_ENABL=0")) as addresses:
        events, summary, audit_file, _ = fly(tmp_path, addresses, set(SYSIDS), "--set-failsafe")
        assert rig_param(addresses[1], 2, "FS_GCS_ENABL") == 1.0           # set on the autopilot itself
    assert engaged_sysids(events) == set(SYSIDS)
    sets = [e for e in events if e["event"] == "failsafe_set"]
    assert [(e["sysid"], e["param"], e["old"], e["read_back"], e["ok"]) for e in sets] == [
        (2, "FS_GCS_ENABL", 0.0, 1.0, True)]                               # only what failed, only where
    assert audit_file["aircraft"][1]["failsafe_set"]["FS_GCS_ENABL"]["old"] == 0.0
    assert audit_file["aircraft"][1]["verdict"] == "engage"
    assert summary["audit"]["failsafe_set"] == {"2": {"FS_GCS_ENABL": {"old": 0.0, "new": 1.0, "read_back": 1.0,
                                                                       "ok": True}}}


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_no_failsafe_ok_engages_it_with_the_warning_in_the_summary(tmp_path):
    with tcp_rig(MISSION, SPEEDUP, extra=("--param", "2:FS_GCS_ENABL=0")) as addresses:
        events, summary, audit_file, err = fly(tmp_path, addresses, set(SYSIDS), "--no-failsafe-ok")
        assert rig_param(addresses[1], 2, "FS_GCS_ENABL") == 0.0           # not touched
    assert engaged_sysids(events) == set(SYSIDS)
    assert [e["sysid"] for e in events if e["event"] == "failsafe_override"] == [2]
    assert summary["audit"]["no_failsafe_ok"] is True and summary["audit"]["overridden"] == [2]
    assert any(w.startswith("sysid 2: engaged despite: FS_GCS_ENABL 0") for w in summary["audit"]["warnings"])
    assert summary["aircraft"][1]["audit"] == audit_file["aircraft"][1]["verdict"] == "engage_override"


# ------------------------------------------------------------------------------ the station's hooks (stand-in link)
def test_an_aircraft_heard_after_the_preparation_is_audited_before_its_first_engagement(station):
    from dscvf_gcs.supervisor import State
    st, link, events = station
    assert set(st.audits) == set(SYSIDS) and all(a.verdict(False) == "engage" for a in st.audits.values())
    cmd = link.commanders[4]
    cmd.params = {**cmd.params, "FS_GCS_ENABL": 0.0}       # as ArduPlane ships
    del st.audits[4]                                       # not heard when the station prepared
    st.supervisor.aircraft[4].state = State.ENGAGING       # the supervisor asked for its engagement
    st._engage(3, 4)
    assert "GUIDED" not in cmd.modes                       # never switched
    assert st.supervisor.state(4) is State.FAILED and "FS_GCS_ENABL 0" in st.supervisor.aircraft[4].reason
    assert [f["sysid"] for k, f in events if k == "engage_refused"] == [4]
    assert st.audit_report()["aircraft"][3]["verdict"] == "refused"


@pytest.mark.sitl
@pytest.mark.slow
@pytest.mark.timeout(300)
def test_no_aircraft_passing_the_audit_is_a_clear_exit_2(tmp_path):
    out = tmp_path / "run"
    with tcp_rig(MISSION, SPEEDUP, extra=("--param", "FS_GCS_ENABL=0")) as addresses:
        connect = [a for address in addresses for a in ("--connect", f"tcp:{address}")]
        code, _, err = finish(start_gcs(out, *connect, speedup=SPEEDUP))
    assert code == 2 and "no aircraft passed the preflight audit" in err and "Traceback" not in err
    events = read_events(out)
    assert not [e for e in events if e["event"] in ("engage", "engage_requested")]
    assert sorted(e["sysid"] for e in events if e["event"] == "engage_refused") == SYSIDS
    summary = json.loads((out / "summary.json").read_text())
    assert summary["audit"]["refused"] == SYSIDS and summary["stop_reason"] == "fatal"
