"""A corpus of mutated missions for `dscvf-gcs validate`, and the time and memory each costs.

    python -m sim.bench.mission_corpus [--seed 19] [--per-mission 260] [--out runs/bench_mission_corpus.json]

`corpus(seed, per_mission)` turns every shipped mission (missions/*.yaml) into `per_mission` mutated files
(deterministic): keys deleted, duplicated (in the text) or retyped, extreme numbers, deep nesting, YAML aliases
(billion laughs), bytes that are not UTF-8, oversized files and lists, and physically unsafe settings (an altitude
below the floor, a path that stops or retraces itself, a tower over the path or a start, overlapping towers, rates
out of range). Each case says whether its class must be refused (`must_refuse`) or may go either way.

The benchmark validates every case in-process (the function the CLI calls) and reports accepted/refused per class
and the slowest file; then it runs the most expensive case of each class, and the special files (/dev/zero, a FIFO,
a folder), through the real CLI in a fresh process each and reports its wall time and peak memory (ru_maxrss, from
wait4). A benchmark, not a test: tests/test_mission_corpus.py asserts the outcomes, never the times.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
MISSIONS_DIR = ROOT / "missions"


@dataclass
class Case:
    name: str              # e.g. "loiter/extreme_number/17"
    kind: str              # the mutation class
    text: bytes            # the file's bytes
    must_refuse: bool      # the class is known to be unsafe or malformed


DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _dump(data, flow: bool = False) -> bytes:
    return yaml.dump(data, Dumper=DUMPER, sort_keys=False, default_flow_style=flow, allow_unicode=True,
                     width=10 ** 9 if flow else 80).encode("utf-8")


def _paths(data, here=()):
    """Every (path, value) in a nested dict/list, containers included."""
    yield here, data
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _paths(v, here + (k,))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _paths(v, here + (i,))


def _get(data, path):
    for k in path:
        data = data[k]
    return data


def _set(data, path, value):
    _get(data, path[:-1])[path[-1]] = value


def _is_aircraft_mission(data) -> bool:
    return any("type" in v for v in data.get("vehicles", []))


# ---------------------------------------------------------------- mutation classes: (name, must_refuse, make)
def _delete_key(rng, data):
    keys = [p for p, _ in _paths(data) if p and isinstance(p[-1], str)]
    path = rng.choice(keys)
    del _get(data, path[:-1])[path[-1]]
    return _dump(data), False


def _duplicate_key(rng, data):
    """A key written twice at one level (YAML keeps the last, silently)."""
    lines = _dump(data).decode().splitlines()
    candidates = [i for i, line in enumerate(lines) if ":" in line and not line.lstrip().startswith("#")
                  and line.split(":")[0].strip().lstrip("- ").isidentifier()]
    i = rng.choice(candidates)
    line = lines[i]
    indent = len(line) - len(line.lstrip())
    body = line.lstrip()
    if body.startswith("- "):
        indent, body = indent + 2, body[2:]
    key, _, value = body.partition(":")
    at = i + 1
    if value.strip() == "":      # a key whose value is the block below: the duplicate, a scalar, goes after it
        value = " 1"
        while at < len(lines):
            deeper = len(lines[at]) - len(lines[at].lstrip())
            if deeper < indent or (deeper == indent and not lines[at].lstrip().startswith("- ")):
                break
            at += 1
    lines.insert(at, " " * indent + key + ":" + value)
    return ("\n".join(lines) + "\n").encode(), True


WRONG_TYPES = ["abc", [1, 2, 3], {"x": 1}, None, True, "", [], "1e3 m"]


def _retype(rng, data):
    leaves = [p for p, v in _paths(data) if p and not isinstance(v, (dict, list))]
    _set(data, rng.choice(leaves), copy.deepcopy(rng.choice(WRONG_TYPES)))
    return _dump(data), False


EXTREMES = [1e300, -1e300, math.nan, math.inf, -math.inf, 1e7, -1e7, 10 ** 400, 1e-300, -0.0, 0, -1, 2 ** 63]


def _extreme_number(rng, data):
    leaves = [p for p, v in _paths(data) if p and isinstance(v, (int, float)) and not isinstance(v, bool)]
    path = rng.choice(leaves)
    value = rng.choice(EXTREMES)
    _set(data, path, value)
    allowed_inf = value == math.inf and path[-1] == "sensing_range_m"
    absurd = isinstance(value, float) and not math.isfinite(value) or abs(value) > 1e6
    return _dump(data), absurd and not allowed_inf


def _deep_nesting(rng, data):
    depth = rng.choice([40, 500, 5000, 20000, 30000])
    where = rng.choice(["path", "name", "vehicles", "field"])
    kind = rng.choice(["flow", "block"])
    if kind == "flow":
        nest = "[" * depth + "]" * depth
        text = _dump(data).decode() + f"extra_{where}: {nest}\n"
    else:
        text = _dump(data).decode() + "".join(" " * i + f"k{i}:\n" for i in range(min(depth, 2000))) + \
            " " * min(depth, 2000) + "x: 1\n"
    return text.encode(), True


def _alias(rng, data):
    kind = rng.choice(["laughs", "laughs", "benign", "merge"])
    text = _dump(data).decode()
    if kind == "laughs":
        levels = rng.choice([5, 9, 12])
        lines = ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
        lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, levels)]
        target = rng.choice(["description", "name"])
        data[target] = "placeholder"
        text = "\n".join(lines) + "\n" + _dump(data).decode().replace(f"{target}: placeholder",
                                                                      f"{target}: *a{levels - 1}")
    elif kind == "benign":
        text = text.replace("vehicles:", "vehicles_defaults: &v {}\nvehicles:", 1) + "unused: *v\n"
    else:
        text = "base: &b {k_c: 1}\n" + text.replace("field:\n", "field:\n  <<: *b\n", 1)
    return text.encode(), True


def _bad_bytes(rng, data):
    text = _dump(data)
    kind = rng.choice(["ff", "latin1", "nul", "utf16", "half"])
    at = rng.randrange(len(text))
    if kind == "ff":
        text = text[:at] + b"\xff\xfe" + text[at:]
    elif kind == "latin1":
        text = text.replace(b"description: ", b"description: caf\xe9 ", 1) if b"description" in text else \
            b"# caf\xe9\n" + text
    elif kind == "nul":
        text = text[:at] + b"\x00" + text[at:]
    elif kind == "utf16":
        text = text.decode().encode("utf-16")
    else:
        text = text[:at] + "é".encode()[:1] + text[at:]
    return text, True


def _flow(value) -> str:
    return _dump(value, flow=True).decode().strip()


def _huge_list(rng, data):
    """A list beyond its cap (or a file beyond the size cap); the list's text is repeated, not dumped item by item."""
    kind = rng.choice(["vehicles", "obstacles", "edges", "waypoints", "padding", "offsets"])
    if kind == "padding":
        return _dump(data) + b"#" + b"x" * rng.choice([70_000, 300_000]) + b"\n", True
    if kind == "vehicles":
        count = rng.choice([255, 300, 2000])
        item = _flow(dict(data["vehicles"][0], sysid=999999))
        items = [item.replace("999999", str(1 + k % 254)) for k in range(count)]
        parent, key = data, "vehicles"
    elif kind == "obstacles":
        count = rng.choice([101, 500, 1500])
        items = [f"{{center_m: [{10000 + 3 * k}, 10000], radius_m: 1}}" for k in range(count)]
        parent, key = data, "obstacles"
    elif kind == "edges":
        items = ["[1, 2]"] * rng.choice([40000, 8000])
        data["coordination"] = {"graph": {"edges": []}}
        parent, key = data["coordination"]["graph"], "edges"
    elif kind == "waypoints":
        count = rng.choice([201, 1000])
        items = [f"[{500 * math.cos(2 * math.pi * k / count):.3f}, {500 * math.sin(2 * math.pi * k / count):.3f}]"
                 for k in range(count)]
        data["path"] = {"type": "spline", "waypoints_m": []}
        parent, key = data["path"], "waypoints_m"
    else:
        items = [f"{0.1 * k:.1f}" for k in range(rng.choice([255, 5000]))]
        data["coordination"] = {"offsets": []}
        parent, key = data["coordination"], "offsets"
    parent[key] = "HUGE_LIST_PLACEHOLDER"
    return _dump(data, flow=True).replace(b"HUGE_LIST_PLACEHOLDER", ("[" + ", ".join(items) + "]").encode()), True


def _unsafe_altitude(rng, data):
    if not _is_aircraft_mission(data):
        return None
    value = rng.choice([5, 0, -10, 20, 49.9, 6000])
    where = rng.choice(["control", "vehicle", "start"])
    if where == "control":
        data.setdefault("control", {})["altitude_m"] = value
    elif where == "vehicle":
        rng.choice(data["vehicles"])["altitude_m"] = value
    else:
        rng.choice(data["vehicles"])["start"]["alt_m"] = value
    return _dump(data), True


def _degenerate_path(rng, data):
    size = 1300.0 if _is_aircraft_mission(data) else 1.0
    kind = rng.choice(["segment", "segment_pi", "open_curve", "doubled_spline", "near_segment"])
    if kind in ("segment", "segment_pi", "near_segment"):
        a = rng.choice([1, 2, 3])
        phase = {"segment": 0.0, "segment_pi": math.pi, "near_segment": 1e-4}[kind]
        data["path"] = {"type": "lissajous", "amplitude_m": [size, size], "frequency": [a, a],
                        "phase_rad": [0.0, phase], "center_m": [0, 0]}
    elif kind == "open_curve":
        data["path"] = {"type": "lissajous", "amplitude_m": [size, size], "frequency": [1, 3],
                        "phase_rad": [0.0, 0.0], "center_m": [0, 0]}
    else:
        square = [[0, 0], [size, 0], [size, size], [0, size]]
        data["path"] = {"type": "spline", "waypoints_m": square + copy.deepcopy(square)}
    return _dump(data), True


def _tower_over(rng, data):
    """A tower over the whole path, over most of it, or centred on a start."""
    starts = [v["start"]["pos_m"] for v in data["vehicles"]]
    kind = rng.choice(["start", "start", "whole"])
    x = [p[0] for p in starts]
    y = [p[1] for p in starts]
    span = max(max(x) - min(x), max(y) - min(y))
    if kind == "start":
        at = rng.choice(starts)
        data.setdefault("obstacles", []).append({"center_m": list(at), "radius_m": span * rng.choice([0.01, 0.1]),
                                                 "name": "over_start"})
    else:
        center = [(max(x) + min(x)) / 2, (max(y) + min(y)) / 2]
        data["obstacles"] = [{"center_m": center, "radius_m": span * 1.5, "name": "over_path"}]
    return _dump(data), True


def _overlapping_towers(rng, data):
    guard = data.get("field", {}).get("guard")
    obstacles = data.get("obstacles", [])
    if not obstacles:
        return None
    o = copy.deepcopy(rng.choice(obstacles))
    o["center_m"] = [o["center_m"][0] + 0.5 * o["radius_m"], o["center_m"][1]]
    o["name"] = "overlapping"
    data["obstacles"] = obstacles + [o]
    # refused unless the tower guard flies them: set, or an aircraft mission's default (resolve.py)
    guarded = guard in ("towers", "towers+aircraft") or (guard is None and _is_aircraft_mission(data))
    return _dump(data), not guarded


def _unsafe_rates(rng, data):
    kind = rng.choice(["rate_low", "rate_high", "roll", "duration", "wind", "speed"])
    if kind == "rate_low":
        data.setdefault("control", {})["rate_hz"] = rng.choice([0.1, 0, -5])
    elif kind == "rate_high":
        data.setdefault("control", {})["rate_hz"] = rng.choice([5000, 1e5]) if not _is_aircraft_mission(data) else \
            rng.choice([100, 400, 5000])
    elif kind == "roll":
        if not _is_aircraft_mission(data):
            return None
        rng.choice(data["vehicles"])["roll_limit_deg"] = rng.choice([0.5, 1, 4.9, 90, 120])
    elif kind == "duration":
        data.setdefault("control", {})["duration_s"] = rng.choice([1e5, 1e6, 0])
    elif kind == "wind":
        data.setdefault("wind", {})["speed_mps"] = rng.choice([60, 500])
    else:
        if _is_aircraft_mission(data):
            rng.choice(data["vehicles"])["airspeed_mps"] = rng.choice([0.1, 300])
        else:
            rng.choice(data["vehicles"])["speed_mps"] = rng.choice([1e3, 1e5])
    return _dump(data), True


CLASSES = [("delete_key", _delete_key, 3), ("duplicate_key", _duplicate_key, 2), ("retype", _retype, 3),
           ("extreme_number", _extreme_number, 3), ("deep_nesting", _deep_nesting, 1), ("alias", _alias, 1),
           ("bad_bytes", _bad_bytes, 1), ("huge_list", _huge_list, 1), ("unsafe_altitude", _unsafe_altitude, 1),
           ("degenerate_path", _degenerate_path, 1), ("tower_over", _tower_over, 1),
           ("overlapping_towers", _overlapping_towers, 1), ("unsafe_rates", _unsafe_rates, 1)]


def corpus(seed: int = 19, per_mission: int = 260, missions_dir: Path = MISSIONS_DIR) -> list[Case]:
    """Deterministic mutated missions: `per_mission` per shipped mission, classes drawn by weight."""
    rng = random.Random(seed)
    names = [c[0] for c in CLASSES]
    weights = [c[2] for c in CLASSES]
    makers = {c[0]: c[1] for c in CLASSES}
    out = []
    for path in sorted(missions_dir.glob("*.yaml")):
        base = yaml.safe_load(path.read_text(encoding="utf-8"))
        k = 0
        while k < per_mission:
            kind = rng.choices(names, weights)[0]
            made = makers[kind](rng, copy.deepcopy(base))
            if made is None:
                continue
            text, must_refuse = made
            out.append(Case(f"{path.stem}/{kind}/{k}", kind, text, must_refuse))
            k += 1
    return out


def largest_valid_mission() -> bytes:
    """Every cap at its limit, still valid: 254 Aerosondes on a 15 km circle (370 m apart), 15 of them on their own
    concentric circles (16 paths), 100 towers in a row beyond the circles, the tower guard on."""
    radius_m, vehicles = 15_000.0, []
    for i in range(254):
        w = 2 * math.pi * i / 254
        r = 12_000.0 - 300 * i if i < 15 else radius_m
        v = {"sysid": i + 1, "type": "aerosonde",
             "start": {"pos_m": [round(r * math.sin(w), 2), round(r * math.cos(w), 2)],
                       "course_deg": round(-math.degrees(w), 3)}}
        if i < 15:
            v["path"] = {"type": "circle", "radius_m": r, "center_m": [0, 0], "clockwise": True}
        vehicles.append(v)
    mission = {"name": "largest", "origin": {"lat_deg": -35.36, "lon_deg": 149.16, "alt_amsl_m": 584},
               "path": {"type": "circle", "radius_m": radius_m, "center_m": [0, 0], "clockwise": True},
               "field": {"guard": "towers"},
               "obstacles": [{"center_m": [-19_000 + 380 * k, 19_000], "radius_m": 20, "name": f"t{k}"}
                             for k in range(100)],
               "vehicles": vehicles}
    return yaml.dump(mission, Dumper=DUMPER, default_flow_style=None, width=200, sort_keys=False).encode()


def special_files(folder: Path) -> list[tuple[str, Path]]:
    """Paths that are not mission files: /dev/zero, a FIFO (nobody writes it), a folder, a missing file."""
    fifo = folder / "fifo.yaml"
    if not fifo.exists():
        os.mkfifo(fifo)
    return [("dev_zero", Path("/dev/zero")), ("fifo", fifo), ("folder", folder), ("missing", folder / "nope.yaml")]


def validate_in_process(path) -> tuple[int, str]:
    """dscvf_gcs.mission.validate_main (what `dscvf-gcs validate` calls): (exit code, stderr)."""
    from dscvf_gcs.mission import validate_main
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        code = validate_main(path)
    return code, err.getvalue()


def validate_subprocess(path) -> tuple[int, str, float, float, float]:
    """The real CLI in a fresh process: (exit code, stderr, wall s, CPU s, peak RSS MB of that process alone).
    Measured by /usr/bin/time: a child forked from this (large) process would report this process's peak as its own.
    Wall time includes the interpreter's start and imports, and whatever else the machine runs; CPU time does not
    count the waits for a shared core."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with tempfile.NamedTemporaryFile("r", suffix=".time") as stats:
        start = time.perf_counter()
        proc = subprocess.run(["/usr/bin/time", "-o", stats.name, "-f", "%e %U %S %M", sys.executable, "-m",
                               "dscvf_gcs.cli", "validate", str(path)], cwd=ROOT, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=120)
        wall_s = time.perf_counter() - start
        fields = stats.read().split()[-4:]
    user_s, sys_s, rss_kb = float(fields[1]), float(fields[2]), float(fields[3])
    return proc.returncode, proc.stderr.decode("utf-8", "replace"), wall_s, user_s + sys_s, rss_kb / 1024.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.mission_corpus", description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=19)
    p.add_argument("--per-mission", type=int, default=260)
    p.add_argument("--out", default="runs/bench_mission_corpus.json")
    args = p.parse_args(argv)
    cases = corpus(args.seed, args.per_mission)
    table: dict[str, dict] = {}
    slowest: dict[str, tuple[float, Case]] = {}
    validate_in_process(MISSIONS_DIR / "loiter.yaml")     # imports paid here, not by the first case
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for case in cases:
            f = folder / "m.yaml"
            f.write_bytes(case.text)
            start = time.perf_counter()
            code, _ = validate_in_process(f)
            took_s = time.perf_counter() - start
            row = table.setdefault(case.kind, {"files": 0, "accepted": 0, "refused": 0, "other": 0,
                                               "worst_in_process_s": 0.0, "max_bytes": 0})
            row["files"] += 1
            row[{0: "accepted", 1: "refused"}.get(code, "other")] += 1
            row["worst_in_process_s"] = max(row["worst_in_process_s"], round(took_s, 4))
            row["max_bytes"] = max(row["max_bytes"], len(case.text))
            if took_s > slowest.get(case.kind, (-1.0, None))[0]:
                slowest[case.kind] = (took_s, case)
        fresh = {}
        for kind, (_, case) in sorted(slowest.items()):
            f = folder / f"{kind}.yaml"
            f.write_bytes(case.text)
            code, _, wall_s, cpu_s, rss_mb = validate_subprocess(f)
            fresh[kind] = {"case": case.name, "bytes": len(case.text), "exit": code, "wall_s": round(wall_s, 3),
                           "cpu_s": round(cpu_s, 3), "peak_rss_mb": round(rss_mb, 1)}
        largest = folder / "largest.yaml"
        largest.write_bytes(largest_valid_mission())
        start = time.perf_counter()
        code, _ = validate_in_process(largest)
        table["largest_valid"] = {"files": 1, "accepted": int(code == 0), "refused": int(code == 1),
                                  "other": int(code not in (0, 1)),
                                  "worst_in_process_s": round(time.perf_counter() - start, 4),
                                  "max_bytes": largest.stat().st_size}
        for name, path in [("largest_valid", largest)] + special_files(folder):
            code, _, wall_s, cpu_s, rss_mb = validate_subprocess(path)
            size = path.stat().st_size if path.is_file() else 0
            fresh[name] = {"case": str(path), "bytes": size, "exit": code, "wall_s": round(wall_s, 3),
                           "cpu_s": round(cpu_s, 3), "peak_rss_mb": round(rss_mb, 1)}
    print(f"{len(cases)} mutated missions (seed {args.seed}); in-process validate_main:")
    print(f"  {'class':20s} {'files':>5s} {'accepted':>8s} {'refused':>7s} {'other':>5s} {'worst s':>8s}")
    for kind, row in table.items():
        print(f"  {kind:20s} {row['files']:5d} {row['accepted']:8d} {row['refused']:7d} {row['other']:5d} "
              f"{row['worst_in_process_s']:8.3f}")
    print("the slowest file of each class and the special files, each in a fresh CLI process:")
    for name, row in fresh.items():
        print(f"  {name:20s} {row['bytes']:7d} B  exit {row['exit']}  wall {row['wall_s']:.2f} s  CPU "
              f"{row['cpu_s']:.2f} s  peak RSS {row['peak_rss_mb']:.0f} MB")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"seed": args.seed, "files": len(cases), "classes": table,
                                          "fresh_process": fresh}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
