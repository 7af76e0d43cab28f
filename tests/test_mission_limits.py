"""What `dscvf-gcs validate` refuses (ARCHITECTURE.md "Mission files: what validate refuses"): bounded reading of the
file, the size caps, and the physical envelope. Each refusal is one line naming the field (or line) and the fix."""
from __future__ import annotations

import copy
import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from dscvf_gcs.field.paths import make_path
from dscvf_gcs.mission import MissionError, load_mission, load_plan, mission_from_dict, resolve_mission
from dscvf_gcs.mission import limits as L
from dscvf_gcs.mission.reader import MAX_DEPTH, MAX_FILE_BYTES

MISSIONS_DIR = Path(__file__).resolve().parents[1] / "missions"


def loiter() -> dict:
    return yaml.safe_load((MISSIONS_DIR / "loiter.yaml").read_text())


def refusals(data_or_path) -> list[str]:
    """The error lines of a refused mission (dict: schema + resolve; path: the whole load)."""
    with pytest.raises(MissionError) as info:
        if isinstance(data_or_path, dict):
            resolve_mission(mission_from_dict(data_or_path, str(MISSIONS_DIR / "x.yaml")))
        else:
            load_plan(data_or_path)
    lines = [p.text(info.value.source) for p in info.value.errors]
    assert lines and all("\n" not in line and "Fix:" in line for line in lines), lines
    return lines


def accepted(data: dict):
    return resolve_mission(mission_from_dict(data, str(MISSIONS_DIR / "x.yaml")))


def write(tmp_path, content: bytes | str, name="m.yaml") -> Path:
    f = tmp_path / name
    f.write_bytes(content.encode() if isinstance(content, str) else content)
    return f


# ---------------------------------------------------------------- reading the file
def test_duplicate_keys_are_refused_naming_the_key_and_both_lines(tmp_path):
    text = (MISSIONS_DIR / "loiter.yaml").read_text()
    f = write(tmp_path, text.replace("name: loiter\n", "name: loiter\nname: other\n"))
    (line,) = refusals(f)
    first = text.splitlines().index("name: loiter") + 1
    assert f"line {first + 1}: duplicate key 'name' (first at line {first}, again at line {first + 1}" in line


def test_a_duplicate_key_deep_inside_a_flow_mapping_is_refused(tmp_path):
    f = write(tmp_path, "name: t\npath: {type: circle, radius_m: 250, radius_m: 5}\nvehicles: []\n")
    (line,) = refusals(f)
    assert "line 2: duplicate key 'radius_m' (first at line 2, again at line 2" in line


def test_aliases_are_refused_before_they_expand(tmp_path):
    laughs = "a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
        f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]\n" for i in range(1, 12)) + "name: *a11\n"
    (line,) = refusals(write(tmp_path, laughs))
    assert ": line 2: YAML alias *a0" in line


def test_merge_keys_are_refused(tmp_path):
    (line,) = refusals(write(tmp_path, "name: t\nfield: {<<: {k_c: 1}}\n"))
    assert "merge key <<" in line


def test_deep_nesting_is_refused_at_the_depth_limit(tmp_path):
    ok = "name: t\nx: " + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1) + "\n"
    assert not any("nested" in m for m in refusals(write(tmp_path, ok)))     # refused by the schema, not depth
    (line,) = refusals(write(tmp_path, "name: t\nx: " + "[" * 30000 + "]" * 30000 + "\n"))
    assert f"nested deeper than {MAX_DEPTH} levels" in line


@pytest.mark.parametrize("blob, offset", [(b"\xff\xfe", 23), (b"caf\xe9", 26)])
def test_bytes_that_are_not_utf8_are_refused_with_their_line(tmp_path, blob, offset):
    f = write(tmp_path, b"name: t\ndescription: x\n" + blob + b"\n")       # the bad byte is on line 3
    (line,) = refusals(f)
    assert f": line 3: byte {offset} (0x{blob[offset - 23]:02x}) is not UTF-8 text" in line


def test_a_file_over_the_size_cap_is_refused(tmp_path):
    text = (MISSIONS_DIR / "loiter.yaml").read_text()
    assert load_mission(write(tmp_path, text + "#" * (MAX_FILE_BYTES - len(text) - 2) + "\n"))
    (line,) = refusals(write(tmp_path, text + "#" * MAX_FILE_BYTES + "\n"))
    assert f"larger than {MAX_FILE_BYTES // 1024} KiB" in line


def test_special_files_are_refused_without_reading_them(tmp_path):
    assert "(file): not a regular file" in refusals(Path("/dev/zero"))[0]
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)                              # nobody writes it: an open() without O_NONBLOCK would block
    assert "(file): not a regular file" in refusals(fifo)[0]
    assert "(file): not a regular file" in refusals(tmp_path)[0]
    assert "(file): cannot read" in refusals(tmp_path / "missing.yaml")[0]


@pytest.mark.parametrize("value, field", [
    (".nan", "control.altitude_m"), (".inf", "control.duration_s"), ("-.inf", "path.center_m[0]"),
    ("1.0e+300", "path.radius_m"), ("-1.0e+300", "obstacles[0].center_m[1]"), ("1" + "0" * 400, "wind.speed_mps"),
])
def test_numbers_that_are_not_finite_or_absurd_are_refused_naming_the_field(tmp_path, value, field):
    data = loiter()
    key = {"control.altitude_m": ("control", "altitude_m"), "control.duration_s": ("control", "duration_s"),
           "path.radius_m": ("path", "radius_m"), "wind.speed_mps": ("wind", "speed_mps")}.get(field)
    if key:
        data[key[0]][key[1]] = "PLACEHOLDER"
    elif field.startswith("path.center_m"):
        data["path"]["center_m"] = ["PLACEHOLDER", 0]
    else:
        data["obstacles"][0]["center_m"] = [0, "PLACEHOLDER"]
    f = write(tmp_path, yaml.safe_dump(data).replace("PLACEHOLDER", value))
    (line,) = refusals(f)
    assert f": {field}: " in line


def test_sensing_range_may_be_unlimited():
    data = loiter()
    data["field"]["sensing_range_m"] = math.inf
    assert accepted(data).options.sensing_range_m == math.inf


# ---------------------------------------------------------------- sizes
def test_more_vehicles_than_one_mavlink_network_are_refused():
    data = loiter()
    data["vehicles"] = [dict(copy.deepcopy(data["vehicles"][0]), sysid=k % 254 + 1) for k in range(L.MAX_VEHICLES + 1)]
    (line,) = refusals(data)
    assert ": vehicles: has 255 entries, more than 254: one MAVLink network" in line


@pytest.mark.parametrize("key, make, count", [
    ("obstacles", lambda k: {"center_m": [5000 + 30 * k, 5000], "radius_m": 1}, L.MAX_OBSTACLES + 1),
    ("coordination.graph.edges", lambda k: [1, 2], L.MAX_EDGES + 1),
])
def test_lists_beyond_their_cap_are_refused(key, make, count):
    data = loiter()
    items = [make(k) for k in range(count)]
    if key == "obstacles":
        data["obstacles"] = items
    else:
        data["coordination"] = {"graph": {"edges": items}}
    (line,) = refusals(data)
    assert f": {key}: has {count} entries, more than " in line


def test_profile_names_cannot_leave_the_aircraft_folder():
    data = loiter()
    data["vehicles"][0]["type"] = "../missions/loiter"
    (line,) = refusals(data)
    assert ": vehicles[0].type: must be an aircraft profile name" in line


def test_mission_names_with_path_separators_are_refused():
    data = loiter()
    data["name"] = "../../etc"
    (line,) = refusals(data)
    assert ": name: must be at most 64 printable characters" in line


# ---------------------------------------------------------------- the physical envelope
@pytest.mark.parametrize("where", ["control", "vehicle", "start"])
def test_aircraft_below_the_altitude_floor_are_refused(where):
    def with_altitude(alt_m):
        data = loiter()
        if where == "control":
            data["control"]["altitude_m"] = alt_m
        elif where == "vehicle":
            data["vehicles"][2]["altitude_m"] = alt_m
        else:
            data["vehicles"][2]["start"]["alt_m"] = alt_m
        return data
    assert accepted(with_altitude(L.ALTITUDE_FLOOR_M)).n == 4
    (line,) = refusals(with_altitude(5))
    field = {"control": "control.altitude_m", "vehicle": "vehicles[2].altitude_m", "start": "vehicles[2].start.alt_m"}
    assert f": {field[where]}: 5 m is below the aircraft altitude floor of 50 m" in line
    assert "above the 5000 m ceiling" in refusals(with_altitude(6000))[0]


def test_paper_robots_have_no_altitude_floor():
    data = yaml.safe_load((MISSIONS_DIR / "paper_circle.yaml").read_text())
    data["control"]["altitude_m"] = 0
    assert accepted(data).n == 4


@pytest.mark.parametrize("change, field", [
    (lambda d: d["control"].update(rate_hz=100), "control.rate_hz"),          # aircraft: <= 50 Hz
    (lambda d: d["control"].update(rate_hz=0.5), "control.rate_hz"),
    (lambda d: d["vehicles"][1].update(roll_limit_deg=2), "vehicles[1].roll_limit_deg"),
    (lambda d: d["vehicles"][1].update(safety_radius_m=1), "vehicles[1].safety_radius_m"),
    (lambda d: d["control"].update(duration_s=2e5), "control.duration_s"),
    (lambda d: d["wind"].update(speed_mps=60), "wind.speed_mps"),
    (lambda d: d["path"].update(radius_m=25_000), "path.radius_m"),
    (lambda d: d["vehicles"][0]["start"].update(pos_m=[30_000, 0]), "vehicles[0].start.pos_m[0]"),
])
def test_rates_radii_and_limits_outside_their_physical_range_are_refused(change, field):
    data = loiter()
    change(data)
    assert any(f": {field}: " in line for line in refusals(data))


def test_robot_speeds_and_turn_rates_are_bounded():
    data = yaml.safe_load((MISSIONS_DIR / "paper_circle.yaml").read_text())
    data["vehicles"][0]["speed_mps"] = 1000
    data["vehicles"][1]["turn_rate_limit_rps"] = 50
    lines = refusals(data)
    assert any(": vehicles[0].speed_mps: must be > 0 and <= 100" in m for m in lines), lines
    assert any(": vehicles[1].turn_rate_limit_rps: must be > 0 and <= 20" in m for m in lines), lines


def lissajous_mission(frequency, phase_rad) -> dict:
    data = yaml.safe_load((MISSIONS_DIR / "lissajous.yaml").read_text())
    data["path"].update(frequency=frequency, phase_rad=phase_rad)
    return data


@pytest.mark.parametrize("frequency, phase_rad", [([1, 1], [0, 0]), ([1, 1], [0, math.pi]), ([2, 2], [0.3, 0.3]),
                                                  ([1, 3], [0, 0]), ([1, 1], [0, 1e-4])])
def test_a_path_that_stops_is_refused(frequency, phase_rad):
    """Lissajous [a, a] with phases equal (mod π) is a segment flown back and forth, [1, 3] with zero phases an open
    curve: |f′(w)| = 0 at their ends. Before, validate printed "tightest radius inf" and accepted the segment."""
    lines = refusals(lissajous_mission(frequency, phase_rad))
    assert any(m.split(": ", 2)[1] == "path" and "the path stops at w = " in m and "phase_rad" in m
               for m in lines), lines


def test_a_figure_eight_that_crosses_itself_still_passes():
    data = lissajous_mission([1, 2], [0, 0])          # crosses itself at the centre, at an angle
    data["path"]["amplitude_m"] = [1500, 1500]
    data["obstacles"] = []
    data["coordination"] = {"graph": "ring", "offsets": [0.0, 1.5, 3.1, 4.6]}
    for v in data["vehicles"]:
        v.pop("w0")
    path = make_path(data["path"])
    for v, w in zip(data["vehicles"], [0.0, 1.5, 3.1, 4.6]):
        p, d = path.f(np.array([w]))[0], path.df(np.array([w]))[0]
        v["start"] = {"pos_m": [float(p[0]), float(p[1])], "course_deg": math.degrees(math.atan2(d[1], d[0]))}
    plan = accepted(data)
    assert plan.paths[0].period_w == pytest.approx(2 * math.pi)


def test_a_path_that_retraces_itself_is_refused():
    data = loiter()
    square = [[-300, -300], [300, -300], [300, 300], [-300, 300]]
    data["path"] = {"type": "spline", "waypoints_m": square + square}     # twice round the square in one lap
    lines = refusals(data)
    assert any(": path: the path retraces itself" in m for m in lines), lines


def test_a_tower_covering_most_of_the_path_is_refused():
    data = loiter()
    data["obstacles"] = [{"name": "big", "center_m": [100, 0], "radius_m": 300}]    # 66 % of the circle inside
    lines = refusals(data)
    assert any(": obstacles[0]: the repulsive disc of obstacle big (k_s r + r_c) covers 65" in m for m in lines), lines


def test_a_tower_over_a_start_is_refused():
    data = loiter()
    data["obstacles"] = [{"name": "on_start", "center_m": [250, 0], "radius_m": 5}]
    lines = refusals(data)
    assert any(": vehicles[1].start: " in m and "starts inside the repulsive disc of obstacle on_start" in m
               for m in lines), lines


def test_overlapping_towers_need_the_tower_guard():
    data = loiter()
    data["obstacles"].append({"name": "twin", "center_m": [196.78, 176.78], "radius_m": 40})
    assert accepted(data).options.guard == "towers+aircraft"     # the shipped loiter flies them with the guard
    data["field"]["guard"] = "off"
    (line,) = refusals(data)
    assert ": obstacles[1]: obstacles tower and twin overlap" in line


def test_a_tower_over_the_whole_path_is_refused_even_with_every_start_outside_it():
    """The tester's case: the starts clear of the disc (Assumption 3 holds), the circle wholly inside it."""
    data = loiter()
    data["obstacles"] = [{"name": "dome", "center_m": [0, 0], "radius_m": 300}]
    for v, (x, y, course) in zip(data["vehicles"], [(0, 900, 0), (900, 0, -90), (0, -900, 180), (-900, 0, 90)]):
        v["start"] = {"pos_m": [x, y], "course_deg": course}
    lines = refusals(data)
    assert lines == [f"{MISSIONS_DIR / 'x.yaml'}: obstacles[0]: the repulsive disc of obstacle dome (k_s r + r_c) "
                     "covers all of the length of path: the vehicles would fly round the tower, not the path, and no "
                     "pass of it rejoins the path. Fix: move or shrink the obstacle, or move the path away from it"]
