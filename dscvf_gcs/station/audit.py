"""The preflight audit of each aircraft before it is engaged (AUTOPILOT_MAVLINK.md "The preflight audit").

Pure: parameter values (as read with PARAM_REQUEST_READ) and the mission's figures in, one `Check` per column out;
no link, no clock. What refuses and what warns:

- failsafe checks (refusals that `--no-failsafe-ok` overrides): the GCS failsafe off or not in GUIDED
  (FS_GCS_ENABL 0 or 3; PX4 NAV_DLL_ACT 0), a long action that continues (FS_LONG_ACTN 0), a GCS sysid that is not
  ours (its failsafe then watches another GCS), a failsafe parameter that was not read (unaudited);
- refusals nothing overrides: a GCS sysid that is not ours with enforcement (the autopilot ignores this GCS), the
  mission airspeed outside AIRSPEED_MIN..MAX (the engagement's speed setpoint FAILS), a roll limit whose turning
  radius exceeds the path's tightest radius (the mission would not validate with it), an altitude target above home
  at or below the airborne floor;
- warnings: a glide or parachute long action, FS_LONG_TIMEOUT beyond the station's own stale hand-back, a roll
  limit below the profile's (the station flies the stricter one), a speed-law range not inside AIRSPEED_MIN..MAX, a
  parameter of the envelope not read (the profile's values are used).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from dscvf_gcs.station.laws import turn_limit_rps

OK, WARN, REFUSE, UNKNOWN, NA = "ok", "warn", "refuse", "unknown", "n/a"
COLUMNS = ("gcs_failsafe", "long_action", "long_timeout", "gcs_sysid", "fence", "roll_limit", "airspeed",
           "altitude")
GCS_SYSID = 255                     # the station's own (link/mav.py GCS_SYSID)

ARDUPILOT_PARAMS = ("FS_GCS_ENABL", "FS_LONG_ACTN", "FS_LONG_TIMEOUT", "MAV_GCS_SYSID", "SYSID_MYGCS",
                    "SYSID_ENFORCE", "MAV_OPTIONS", "FENCE_ENABLE", "FENCE_ACTION", "ROLL_LIMIT_DEG",
                    "AIRSPEED_MIN", "AIRSPEED_MAX")
PX4_PARAMS = ("NAV_DLL_ACT", "COM_DL_LOSS_T", "GF_ACTION", "FW_R_LIM", "FW_AIRSPD_MIN", "FW_AIRSPD_MAX")
PX4_INT_PARAMS = ("NAV_DLL_ACT", "COM_DL_LOSS_T", "GF_ACTION")   # INT32, sent bytewise in PARAM_VALUE's float

# --set-failsafe: the values it sets (FS_GCS_ENABL 1 = heartbeat failsafe in every mode; FS_LONG_ACTN 1 = RTL;
# PX4 NAV_DLL_ACT 2 = Return mode)
SET_FAILSAFE = {"ardupilot": {"FS_GCS_ENABL": 1.0, "FS_LONG_ACTN": 1.0}, "px4": {"NAV_DLL_ACT": 2.0}}
GCS_FAILSAFE_ON = (1, 2)            # ArduPlane FS_GCS_ENABL: 1 heartbeat, 2 heartbeat or RSSI (3: only in AUTO)
LONG_ACTIONS = {0: "continue", 1: "RTL", 2: "glide", 3: "parachute"}
PX4_DLL_ACTIONS = {0: "disabled", 1: "hold", 2: "return", 3: "land", 5: "terminate", 6: "disarm"}
FENCE_ACTIONS = {0: "report only", 1: "RTL", 2: "hold", 3: "guided", 4: "guided, throttle pass-through",
                 5: "AUTOLAND or RTL", 6: "AUTO"}


@dataclass
class AuditInputs:
    """The mission's figures one aircraft is judged against (station/setup.py AircraftSetup and the plan)."""
    roll_limit_deg: float            # the profile's / mission's bank limit
    airspeed_mps: float              # the commanded airspeed at engagement
    speed_law_min_mps: float         # the speed law's airspeed bounds (station/speed.py)
    speed_law_max_mps: float
    wind_speed_mps: float
    path_radius_min_m: float         # the path's tightest radius 1/κ_max (inf: straight)
    alt_target_above_home_m: float   # the altitude the engagement commands, above the aircraft's home
    home_known: bool
    alt_floor_m: float               # the airborne floor (supervisor.py SupervisionLimits.min_alt_rel_m)
    stale_release_s: float           # the station's own blind hand-back of a silent aircraft (SupervisionLimits)
    max_airspeed_mps: float          # the profile's, for the distance flown before the failsafe
    alt_rel_now_m: float = math.nan  # where it flies now, above home (reported; the supervisor waits for > floor)


@dataclass
class Check:
    """One cell of the audit table: what was judged, its value, the verdict and (unless ok) why and the fix."""
    param: str
    value: object
    verdict: str
    message: str = ""
    failsafe: bool = False           # a failsafe refusal: --no-failsafe-ok engages anyway

    def as_dict(self) -> dict:
        return {"param": self.param, "value": self.value, "verdict": self.verdict, "message": self.message,
                "failsafe": self.failsafe}


@dataclass
class AircraftAudit:
    sysid: int
    dialect: str
    checks: dict[str, Check]
    params: dict = field(default_factory=dict)           # the values read (decoded)
    failsafe_set: dict = field(default_factory=dict)     # --set-failsafe: name -> {old, new, read_back, ok}
    overridden: bool = False                             # engaged with failsafe refusals (--no-failsafe-ok)

    def refusals(self) -> list[Check]:
        return [c for c in self.checks.values() if c.verdict == REFUSE]

    def warnings(self) -> list[Check]:
        return [c for c in self.checks.values() if c.verdict in (WARN, UNKNOWN)]

    def blocking(self, no_failsafe_ok: bool) -> list[Check]:
        """The refusals that keep it from being engaged."""
        return [c for c in self.refusals() if not (no_failsafe_ok and c.failsafe)]

    def verdict(self, no_failsafe_ok: bool) -> str:
        if self.blocking(no_failsafe_ok):
            return "refused"
        return "engage_override" if self.refusals() else "engage"

    def as_dict(self, no_failsafe_ok: bool) -> dict:
        return {"sysid": self.sysid, "dialect": self.dialect, "verdict": self.verdict(no_failsafe_ok),
                "checks": {k: c.as_dict() for k, c in self.checks.items()}, "params": dict(self.params),
                "failsafe_set": dict(self.failsafe_set)}


def params_to_read(dialect: str) -> tuple[str, ...]:
    return PX4_PARAMS if dialect == "px4" else ARDUPILOT_PARAMS


def px4_int(value: float) -> int:
    """A PX4 INT32 parameter from PARAM_VALUE's float (PX4 sends the int's bytes in the float: bytewise encoding)."""
    return struct.unpack("<i", struct.pack("<f", float(value)))[0]


def px4_int_wire(value: int) -> float:
    """The float that carries a PX4 INT32 value bytewise (PARAM_SET)."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def decode_params(dialect: str, raw: dict) -> dict:
    """The values read, as numbers: PX4's INT32 parameters decoded from their bytewise floats."""
    out = {}
    for name, value in raw.items():
        value = float(value)
        out[name] = float(px4_int(value)) if dialect == "px4" and name in PX4_INT_PARAMS else value
    return out


def _int(params: dict, name: str) -> int | None:
    value = params.get(name)
    return int(round(value)) if value is not None and math.isfinite(value) else None


def _unread(name: str) -> Check:
    return Check(name, None, REFUSE, f"{name} not read within the parameter timeout: the aircraft is unaudited. "
                 "Fix: check its link (a GCS sysid the autopilot enforces drops our requests), or engage anyway "
                 "with --no-failsafe-ok", failsafe=True)


# -- the checks ------------------------------------------------------------------------------------------------------
def check_gcs_failsafe_ardupilot(params: dict) -> Check:
    v = _int(params, "FS_GCS_ENABL")
    if v is None:
        return _unread("FS_GCS_ENABL")
    if v in GCS_FAILSAFE_ON:
        return Check("FS_GCS_ENABL", v, OK)
    why = ("the GCS failsafe is off" if v == 0 else "the GCS failsafe acts only in AUTO, not in GUIDED" if v == 3
           else "not a GCS failsafe this station knows")
    return Check("FS_GCS_ENABL", v, REFUSE, f"FS_GCS_ENABL {v}: {why}, so if this GCS dies the aircraft flies its "
                 "last course on (a heading setpoint never expires). Fix: set FS_GCS_ENABL 1 on the autopilot, or "
                 "run with --set-failsafe", failsafe=True)


def check_long_action_ardupilot(params: dict) -> Check:
    v = _int(params, "FS_LONG_ACTN")
    if v is None:
        return _unread("FS_LONG_ACTN")
    name = LONG_ACTIONS.get(v, "unknown")
    if v == 1:
        return Check("FS_LONG_ACTN", v, OK, "RTL")
    if v == 0:
        return Check("FS_LONG_ACTN", v, REFUSE, "FS_LONG_ACTN 0 (continue): when the GCS failsafe fires in GUIDED "
                     "the aircraft keeps flying its last course. Fix: set FS_LONG_ACTN 1 (RTL), or run with "
                     "--set-failsafe", failsafe=True)
    return Check("FS_LONG_ACTN", v, WARN, f"FS_LONG_ACTN {v} ({name}): not RTL; the aircraft does not fly on, but "
                 "ends its flight where the failsafe fires. Fix (for RTL): FS_LONG_ACTN 1, or --set-failsafe")


def check_long_timeout(name: str, params: dict, inputs: AuditInputs) -> Check:
    v = params.get(name)
    if v is None or not math.isfinite(v):
        return Check(name, None, UNKNOWN, f"{name} not read: how long the aircraft flies its last course before "
                     "its failsafe is unknown")
    run_m = inputs.max_airspeed_mps * max(v, 0.0)
    if v > inputs.stale_release_s or v <= 0:
        return Check(name, v, WARN, f"{name} {v:g} s: the aircraft flies its last course up to {run_m:.0f} m "
                     f"before its failsafe (the station itself hands a silent aircraft back after "
                     f"{inputs.stale_release_s:g} s). Fix: {name} 5 (s)")
    return Check(name, v, OK, f"up to {run_m:.0f} m on its last course before the failsafe")


def check_gcs_sysid_ardupilot(params: dict, gcs_sysid: int = GCS_SYSID) -> Check:
    name = "MAV_GCS_SYSID" if "MAV_GCS_SYSID" in params else "SYSID_MYGCS"
    v = _int(params, name)
    enforce_params = [p for p in ("MAV_OPTIONS", "SYSID_ENFORCE") if p in params]
    enforced = bool((_int(params, "MAV_OPTIONS") or 0) & 1) or _int(params, "SYSID_ENFORCE") == 1
    enforce_text = ("enforced (" + " / ".join(enforce_params) + ")" if enforced else "not enforced")
    if v is None:
        return Check(name, None, UNKNOWN, "MAV_GCS_SYSID / SYSID_MYGCS not read: which GCS the failsafe watches is "
                     "unknown")
    if v == gcs_sysid:
        return Check(name, v, OK, f"this GCS; {enforce_text}")
    if enforced:
        return Check(name, v, REFUSE, f"{name} {v} {enforce_text}: the autopilot ignores this GCS (sysid "
                     f"{gcs_sysid}). Fix: set {name} {gcs_sysid} on the autopilot")
    return Check(name, v, REFUSE, f"{name} {v}: its GCS failsafe counts only the heartbeats of GCS {v}, not this "
                 f"one's ({gcs_sysid}); if this GCS dies while {v} keeps sending, the aircraft flies on. Fix: set "
                 f"{name} {gcs_sysid} on the autopilot", failsafe=True)


def check_fence(params: dict, dialect: str) -> Check:
    if dialect == "px4":
        v = _int(params, "GF_ACTION")
        if v is None:
            return Check("GF_ACTION", None, UNKNOWN, "GF_ACTION not read: the fence state is unknown")
        return Check("GF_ACTION", v, OK, "no fence action" if v == 0 else
                     f"a breach (GF_ACTION {v}) changes the mode: the station then stops commanding it (take-over)")
    v = _int(params, "FENCE_ENABLE")
    if v is None:
        return Check("FENCE_ENABLE", None, UNKNOWN, "FENCE_ENABLE not read: the fence state is unknown")
    if v == 0:
        return Check("FENCE_ENABLE", 0, OK, "no fence")
    action = _int(params, "FENCE_ACTION")
    what = FENCE_ACTIONS.get(action, "unknown") if action is not None else "not read"
    return Check("FENCE_ENABLE", v, OK, f"fence on, FENCE_ACTION {action} ({what}): a breach changes the mode and "
                 "the station then stops commanding it (take-over)")


def check_roll_limit(name: str, params: dict, inputs: AuditInputs) -> Check:
    v = params.get(name)
    if v is None or not math.isfinite(v) or v <= 0:
        return Check(name, v, UNKNOWN, f"{name} not read: the profile's {inputs.roll_limit_deg:g} deg is flown")
    if v >= inputs.roll_limit_deg:
        return Check(name, v, OK)
    # ρ at the ground-speed bound (R1), as the plan's turning radius; the station flies the stricter limit
    rho_profile = _turn_radius_m(inputs.roll_limit_deg, inputs)
    rho_ap = _turn_radius_m(v, inputs)
    if rho_ap > inputs.path_radius_min_m:
        return Check(name, v, REFUSE, f"{name} {v:g} deg: its turning radius {rho_ap:.0f} m exceeds the path's "
                     f"tightest radius {inputs.path_radius_min_m:.0f} m (the field would ask for turns the autopilot "
                     f"will not fly). Fix: {name} {inputs.roll_limit_deg:g} (the profile's) or a wider path")
    return Check(name, v, WARN, f"{name} {v:g} deg below the profile's {inputs.roll_limit_deg:g} deg: the station "
                 f"flies {v:g} deg, turning radius {rho_ap:.0f} m instead of {rho_profile:.0f} m. Fix: {name} "
                 f"{inputs.roll_limit_deg:g}")


def _turn_radius_m(roll_limit_deg: float, inputs: AuditInputs) -> float:
    v_ground = inputs.airspeed_mps + abs(inputs.wind_speed_mps)
    return float(v_ground / turn_limit_rps(roll_limit_deg, inputs.airspeed_mps, inputs.wind_speed_mps))


def check_airspeed(lo_name: str, hi_name: str, params: dict, inputs: AuditInputs) -> Check:
    lo, hi = params.get(lo_name), params.get(hi_name)
    label = f"{lo_name}..{hi_name}"
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return Check(label, None, UNKNOWN, f"{label} not read: airspeed setpoints outside them would be refused")
    value = [lo, hi]
    v = inputs.airspeed_mps
    if not lo <= v <= hi:
        return Check(label, value, REFUSE, f"{label} {lo:g}..{hi:g} m/s does not contain the mission airspeed "
                     f"{v:g} m/s: the engagement's speed setpoint would FAIL. Fix: {lo_name} <= {v:g} <= {hi_name} "
                     "on the autopilot, or the mission's airspeed")
    if inputs.speed_law_min_mps < lo or inputs.speed_law_max_mps > hi:
        return Check(label, value, WARN, f"{label} {lo:g}..{hi:g} m/s does not contain the speed law's "
                     f"{inputs.speed_law_min_mps:g}..{inputs.speed_law_max_mps:g} m/s: setpoints beyond them FAIL and "
                     f"the spacing has less authority. Fix: {lo_name} <= {inputs.speed_law_min_mps:g}, {hi_name} >= "
                     f"{inputs.speed_law_max_mps:g}")
    return Check(label, value, OK)


def check_altitude(inputs: AuditInputs) -> Check:
    v = round(float(inputs.alt_target_above_home_m), 1)
    where = "above home" if inputs.home_known else "above the origin (home not known yet)"
    if not v > inputs.alt_floor_m:
        return Check("altitude above home", v, REFUSE, f"the mission altitude is {v:g} m {where}, at or below the "
                     f"{inputs.alt_floor_m:g} m floor. Fix: raise control.altitude_m (or the vehicle's altitude_m)")
    now = (f"; now {inputs.alt_rel_now_m:.0f} m above home" if math.isfinite(inputs.alt_rel_now_m) else "")
    return Check("altitude above home", v, OK,
                 ("" if inputs.home_known else "home not known yet: the target is above the origin") + now)


def audit_aircraft(sysid: int, dialect: str, raw_params: dict, inputs: AuditInputs,
                   gcs_sysid: int = GCS_SYSID) -> AircraftAudit:
    """One aircraft's audit row from the parameters read (raw PARAM_VALUE floats)."""
    params = decode_params(dialect, raw_params)
    if dialect == "px4":
        v = _int(params, "NAV_DLL_ACT")
        if v is None:
            fs = _unread("NAV_DLL_ACT")
        elif v == 0:
            fs = Check("NAV_DLL_ACT", 0, REFUSE, "NAV_DLL_ACT 0: the data-link loss failsafe is off, so if this GCS "
                       "dies the aircraft flies its last course on. Fix: set NAV_DLL_ACT 2 (Return), or run with "
                       "--set-failsafe", failsafe=True)
        elif v in (1, 2, 3):
            fs = Check("NAV_DLL_ACT", v, OK, PX4_DLL_ACTIONS[v])
        else:
            fs = Check("NAV_DLL_ACT", v, WARN, f"NAV_DLL_ACT {v} ({PX4_DLL_ACTIONS.get(v, 'unknown')}): ends the "
                       "flight where the failsafe fires. Fix (for Return): NAV_DLL_ACT 2, or --set-failsafe")
        checks = {"gcs_failsafe": fs,
                  "long_action": Check("NAV_DLL_ACT", fs.value, NA, "PX4: the action is NAV_DLL_ACT"),
                  "long_timeout": check_long_timeout("COM_DL_LOSS_T", params, inputs),
                  "gcs_sysid": Check("-", None, NA, "PX4 counts the heartbeats of any GCS"),
                  "fence": check_fence(params, dialect),
                  "roll_limit": check_roll_limit("FW_R_LIM", params, inputs),
                  "airspeed": check_airspeed("FW_AIRSPD_MIN", "FW_AIRSPD_MAX", params, inputs)}
    else:
        checks = {"gcs_failsafe": check_gcs_failsafe_ardupilot(params),
                  "long_action": check_long_action_ardupilot(params),
                  "long_timeout": check_long_timeout("FS_LONG_TIMEOUT", params, inputs),
                  "gcs_sysid": check_gcs_sysid_ardupilot(params, gcs_sysid),
                  "fence": check_fence(params, dialect),
                  "roll_limit": check_roll_limit("ROLL_LIMIT_DEG", params, inputs),
                  "airspeed": check_airspeed("AIRSPEED_MIN", "AIRSPEED_MAX", params, inputs)}
    checks["altitude"] = check_altitude(inputs)
    return AircraftAudit(sysid=sysid, dialect=dialect, checks=checks, params=params)


def failsafe_targets(audit: AircraftAudit) -> dict[str, float]:
    """What --set-failsafe sets on this aircraft: the failsafe parameters not already at an accepted value (the
    GCS failsafe on in every mode, the long action RTL; a glide or parachute long action becomes RTL too)."""
    targets = SET_FAILSAFE.get(audit.dialect if audit.dialect == "px4" else "ardupilot", {})
    out = {}
    for name, value in targets.items():
        current = audit.params.get(name)
        if name == "FS_GCS_ENABL" and current is not None and int(round(current)) in GCS_FAILSAFE_ON:
            continue
        if name == "NAV_DLL_ACT" and current is not None and int(round(current)) in (1, 2, 3):
            continue
        if current is None or abs(current - value) > 0.5:
            out[name] = value
    return out


def unheard_audit(sysid: int) -> AircraftAudit:
    """The row of an aircraft not heard (or whose parameters could not be asked for): unaudited."""
    checks = {c: Check("-", None, UNKNOWN, "not heard") for c in COLUMNS}
    checks["gcs_failsafe"] = Check("-", None, REFUSE, "not heard before the audit: unaudited. Fix: check its link, "
                                   "or engage anyway with --no-failsafe-ok", failsafe=True)
    return AircraftAudit(sysid=sysid, dialect="", checks=checks)


# -- the table -------------------------------------------------------------------------------------------------------
def _num(x) -> str:
    return "-" if x is None else f"{x:g}" if isinstance(x, float) else str(x)


def _cell(c: Check, changed: dict | None = None) -> str:
    if changed is not None:             # --set-failsafe changed it: old -> value read back
        value = f"{_num(changed['old'])}->{_num(changed['read_back'])}"
    elif c.value is None:
        value = "-"
    elif isinstance(c.value, list):
        value = "..".join(f"{x:g}" for x in c.value)
    elif isinstance(c.value, float):
        value = f"{c.value:g}"
    else:
        value = str(c.value)
    return f"{value} {c.verdict}" if c.verdict != OK else value


def format_table(audits: list[AircraftAudit], no_failsafe_ok: bool) -> str:
    """The human table: one row per aircraft, one column per check (value, and the verdict unless ok), then one line
    per refusal or warning with its message."""
    header = ["sysid", *COLUMNS, "verdict"]
    rows = [[str(a.sysid), *(_cell(a.checks[c], a.failsafe_set.get(a.checks[c].param)) for c in COLUMNS),
             a.verdict(no_failsafe_ok)] for a in audits]
    widths = [max(len(r[k]) for r in [header, *rows]) for k in range(len(header))]
    lines = ["preflight audit:"] + ["  " + "  ".join(r[k].ljust(widths[k]) for k in range(len(header)))
                                    for r in [header, *rows]]
    lines += notes(audits, no_failsafe_ok)
    return "\n".join(lines)


def notes(audits: list[AircraftAudit], no_failsafe_ok: bool) -> list[str]:
    """One line per refusal, override and warning: 'sysid N: ...' (the brief form of the table)."""
    lines = []
    for a in audits:
        for c in a.refusals():
            tag = "ENGAGED ANYWAY (--no-failsafe-ok)" if no_failsafe_ok and c.failsafe else "REFUSED"
            lines.append(f"  sysid {a.sysid}: {tag}: {c.message}")
        for c in a.warnings():
            if c.message and c.message != "not heard":
                lines.append(f"  sysid {a.sysid}: warning: {c.message}")
        for name, s in sorted(a.failsafe_set.items()):
            lines.append(f"  sysid {a.sysid}: --set-failsafe: {name} {_num(s['old'])} -> {_num(s['new'])} "
                         f"({'read back' if s['ok'] else 'NOT read back: ' + _num(s['read_back'])}); restore with "
                         f"{name} {_num(s['old'])}")
    return lines


def brief(audits: list[AircraftAudit], no_failsafe_ok: bool) -> str:
    """The embedded rig's short form: one line with every verdict, then the notes."""
    verdicts = ", ".join(f"{a.sysid} {a.verdict(no_failsafe_ok)}" for a in audits)
    return "\n".join([f"preflight audit: {verdicts} (audit.json)"] + notes(audits, no_failsafe_ok))
