"""A staggered engagement on the JSBSim rig, as ArduPlane's take-up gives it: the aircraft loiter round their starts
with courses turned away from their path, and the engage gate takes each over only as it turns within 60° of it,
seconds apart, each far from its slot. The w step stops at ẇ's zero and |ẇ| is bounded by what the fastest aircraft
can follow (docs/design/decisions/w-zero-stop.md): the w of the aircraft already flying never jumps back and their
bank command does not swing from side to side."""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from tests.gcs_process import MISSION, finish, load_summary, start_gcs

pytestmark = [pytest.mark.sitl, pytest.mark.slow, pytest.mark.timeout(300)]

SPEEDUP = 5
# start courses turned from the path's tangent (deg, CCW): the rig's clockwise loiter (16 deg/s) brings each within
# the gate's 60 deg after about 1, 6, 11 and 15 s
COURSE_OFFSETS_DEG = {1: 70, 2: 150, 3: 230, 4: 290}
FLIP_DEG = 20.0                 # a bank command changing sign by more than this in one step is a flip
RADIUS_M, SAFETY_RADIUS_M = 250.0, 10.0
W_BACK_TOLERANCE = SAFETY_RADIUS_M / RADIUS_M    # w never steps back more than r_c along the path (|f'| = R)


def _staggered_mission(tmp_path, swap=False):
    """missions/loiter.yaml without its tower (no avoidance episode switches the bank), calm, courses turned.
    swap: sysids 1 and 2 start at each other's place (ArduPlane's take-up leaves each loiter wherever its climb
    ended, in no order along the path), with the tower guard alone: the separation guard's certificate of a pair
    begins at its join and steps the neighbour's bank once by itself (docs/design/ARDUPILOT_SITL.md, "Staggered
    joins"), which is not what this scenario is about."""
    text = MISSION.read_text()
    text = re.sub(r"obstacles:\n(  #.*\n)*  - \{name: tower[^\n]*\n", "obstacles: []\n", text)
    text = text.replace("turbulence: light", "turbulence: none").replace("name: loiter", "name: staggered")

    found = re.findall(r"sysid: (\d), type: aerosonde, start: \{pos_m: \[([^\]]*)\], course_deg: ([-\d.]+)\}", text)
    starts = {sysid: pos for sysid, pos, _ in found}
    courses = {sysid: course for sysid, _, course in found}
    place = {"1": "2", "2": "1"} if swap else {}
    if swap:
        text = re.sub(r"\n  guard: towers\+aircraft\n", "\n  guard: towers\n", text)
        assert "guard: towers\n" in text

    def turned(m):
        sysid = int(m.group(1))
        at = place.get(m.group(1), m.group(1))        # the start (position and path tangent) it takes
        new = (float(courses[at]) + COURSE_OFFSETS_DEG[sysid] + 180.0) % 360.0 - 180.0
        return f"sysid: {sysid}, type: aerosonde, start: {{pos_m: [{starts[at]}], course_deg: {new:g}}}"
    text = re.sub(r"sysid: (\d), type: aerosonde, start: \{pos_m: \[([^\]]*)\], course_deg: ([-\d.]+)\}", turned, text)
    assert "tower" not in text.split("vehicles:")[1] and text.count("course_deg:") >= 4
    path = tmp_path / ("swapped.yaml" if swap else "staggered.yaml")
    path.write_text(text)
    return path


def _fly_and_check(tmp_path, mission):
    out = tmp_path / "run"
    proc = start_gcs(out, "--duration", "45", "--no-plots", mission=mission, speedup=SPEEDUP)
    rc, _, err = finish(proc, timeout_wall_s=240)
    assert rc == 0, err[-3000:]
    summary = load_summary(out)
    h = np.load(out / "history.npz")
    t, controlled, bank, w = h["t_s"], h["controlled"], h["bank_cmd_deg"], h["w"]
    engaged_at = [float(t[np.flatnonzero(controlled[:, i])[0]]) for i in range(len(h["sysids"]))]
    assert max(engaged_at) - min(engaged_at) >= 5.0, engaged_at        # the scenario: joins seconds apart
    period_s = 1.0 / summary["control_rate_hz"]["target"]
    for i, sysid in enumerate(h["sysids"]):
        idx = np.flatnonzero(controlled[:, i])
        dt = np.diff(t[idx])
        regular = (dt > 0.5 * period_s) & (dt < 1.5 * period_s)     # a starved loop's catch-up steps excluded
        b = bank[idx, i]
        flips = regular & (np.sign(b[1:]) != np.sign(b[:-1])) & (np.abs(np.diff(b)) > FLIP_DEG)
        assert not np.any(flips), (sysid, t[idx][1:][flips], b[1:][flips])
        w_steps = np.diff(w[idx, i])
        assert w_steps.min() >= -W_BACK_TOLERANCE, (sysid, w_steps.min(), t[idx][1:][np.argmin(w_steps)])
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert len([e for e in events if e["event"] == "w_initialised"]) == 4
    assert summary["fleet"]["curvature_violations"] == 0 and summary["fleet"]["separation_violations"] == 0
    return events


def test_a_staggered_join_keeps_w_monotone_and_the_bank_steady(tmp_path):
    _fly_and_check(tmp_path, _staggered_mission(tmp_path))


def test_a_join_out_of_order_takes_the_slot_of_its_place(tmp_path):
    """Sysids 1 and 2 loiter at each other's slot: the slots are shared out by order along the path (slots.py), so
    no join starts far from its slot and no bank command swings from side to side."""
    events = _fly_and_check(tmp_path, _staggered_mission(tmp_path, swap=True))
    shares = [e for e in events if e["event"] == "slots_assigned"]
    assert shares, "the slots were not shared out by order along the path"
    final = shares[-1]["w_star"]
    # 1 and 2 hold each other's mission slot, up to a rotation of the whole set: 2 follows 1 by a quarter turn
    assert math.isclose((final["1"] - final["2"]) % (2 * math.pi), 0.5 * math.pi, abs_tol=1e-9), final
