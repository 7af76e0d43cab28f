"""Random missions written the way users write them: every path type, 2-16 aircraft of both airframes, towers on and
off the path, every graph and offsets form, wind 0-12 m/s, sizes from a 250 m loiter to 5 km. Most leave the field
gains out (the defaults are what a campaign proves); some copy missions/loiter.yaml's.

One mission is a function of (campaign seed, index) only, so a seed reproduces every file byte for byte.
"""
from __future__ import annotations

import math
from pathlib import Path as FsPath

import numpy as np
import yaml

from dscvf_gcs.field.paths import make_path

ORIGIN = {"lat_deg": -35.3632621, "lon_deg": 149.1652374, "alt_amsl_m": 584}
AIRFRAMES = ("aerosonde", "aerosonde_xl")
# aircraft/<type>.yaml: where the generator keeps starts apart and clear of towers (validate checks the real profile)
SAFETY_RADIUS_M = {"aerosonde": 10.0, "aerosonde_xl": 15.0}
AIRSPEED_MPS = {"aerosonde": 22.0, "aerosonde_xl": 27.0}
ROLL_LIMIT_DEG = {"aerosonde": 40.0, "aerosonde_xl": 35.0}
START_CLEAR_TURNS = 2.2       # a tower disc stays this many turning radii from every start (Assumption 3, both circles)
PATH_TYPES = ("circle", "ellipse", "lissajous", "line", "spline")
GRAPHS = ("ring", "line", "complete", "edges", "none")
SIZE_MIN_M, SIZE_MAX_M = 250.0, 5000.0
WIND_MAX_MPS = 12.0
FLEET_MIN, FLEET_MAX = 2, 16
LOITER_GAINS = {"law": "feedforward", "k_theta": 1.0, "k1": 2.0, "k2": 2.0, "trigger": "relative",
                "gamma": "reachable", "w_episode": "abreast", "guard": "towers"}    # missions/loiter.yaml's field
LOITER_GAINS_FRACTION = 0.2
LISSAJOUS_FIGURES = (((3, 2), (0.0, 0.0)), ((1, 2), (0.0, 0.0)), ((2, 1), (0.0, 0.0)), ((1, 1), (0.0, 1.5708)),
                     ((3, 4), (0.0, 0.0)), ((2, 3), (0.5, 0.0)))


def mission_rng(seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), int(index)])


def mission_name(index: int, path_type: str) -> str:
    return f"m{index:04d}-{path_type}"


def generate(seed: int, index: int) -> dict:
    """The mission mapping of campaign `seed`, number `index` (a dict ready for YAML)."""
    rng = mission_rng(seed, index)
    path_type = PATH_TYPES[int(rng.integers(len(PATH_TYPES)))]
    size_m = _r(math.exp(rng.uniform(math.log(SIZE_MIN_M), math.log(SIZE_MAX_M))), 0)
    path = _path(rng, path_type, size_m)
    n = int(rng.integers(FLEET_MIN, FLEET_MAX + 1))
    types = _airframes(rng, n)
    graph, graph_name = _graph(rng, n)
    closed = path_type != "line"
    geometry = make_path(path)
    offsets, w_star = _offsets(rng, geometry, n, closed)
    wind_mps = _r(rng.uniform(0.0, WIND_MAX_MPS), 1)
    mission = {"name": mission_name(index, path_type),
               "description": f"campaign seed {seed} mission {index}: {n} aircraft on a {size_m:g} m {path_type}, "
                              f"{graph_name} graph",
               "origin": dict(ORIGIN), "path": path}
    if rng.random() < LOITER_GAINS_FRACTION:
        mission["field"] = dict(LOITER_GAINS)
    mission["coordination"] = {"graph": graph, "offsets": offsets}
    vehicles = _vehicles(rng, geometry, types, w_star, size_m)
    towers = _towers(rng, geometry, size_m, closed, vehicles, _turn_radius_m(types, wind_mps))
    if towers:
        mission["obstacles"] = towers
    mission["vehicles"] = vehicles
    mission["control"] = {"rate_hz": 10, "command": "heading", "altitude_m": int(rng.choice([80, 100, 120, 150])),
                          "settle_time_s": 60, "duration_s": 300}
    mission["wind"] = {"speed_mps": wind_mps, "from_deg": int(rng.integers(0, 360)),
                       "turbulence": str(rng.choice(["none", "light"]))}
    return mission


def write_missions(seed: int, count: int, folder) -> list[FsPath]:
    """DIR/missions/<name>.yaml for every index; returns the files in index order."""
    folder = FsPath(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for index in range(count):
        mission = generate(seed, index)
        file = folder / f"{mission['name']}.yaml"
        file.write_text(yaml.safe_dump(mission, sort_keys=False, default_flow_style=None, width=120))
        files.append(file)
    return files


# ---------------------------------------------------------------- parts
def _r(x: float, digits: int) -> float:
    """Rounded as a user writes numbers (whole metres, one decimal of wind)."""
    value = round(float(x), digits)
    return int(value) if digits == 0 else value


def _point(rng, scale_m: float) -> list[float]:
    return [_r(rng.uniform(-scale_m, scale_m), 0), _r(rng.uniform(-scale_m, scale_m), 0)]


def _path(rng, path_type: str, size_m: float) -> dict:
    center = _point(rng, 0.2 * size_m)
    if path_type == "circle":
        return {"type": "circle", "radius_m": size_m, "center_m": center, "clockwise": bool(rng.random() < 0.5)}
    if path_type == "ellipse":
        return {"type": "ellipse", "semi_axis_x_m": size_m, "semi_axis_y_m": _r(size_m * rng.uniform(0.4, 1.0), 0),
                "center_m": center, "rotation_deg": int(rng.integers(0, 180)), "clockwise": bool(rng.random() < 0.5)}
    if path_type == "lissajous":
        frequency, phase = LISSAJOUS_FIGURES[int(rng.integers(len(LISSAJOUS_FIGURES)))]
        return {"type": "lissajous", "amplitude_m": [size_m, _r(size_m * rng.uniform(0.5, 1.0), 0)],
                "frequency": list(frequency), "phase_rad": list(phase), "center_m": center}
    if path_type == "line":
        heading = rng.uniform(0.0, 2.0 * math.pi)
        half = np.array([math.cos(heading), math.sin(heading)]) * size_m
        return {"type": "line", "start_m": [_r(center[0] - half[0], 0), _r(center[1] - half[1], 0)],
                "end_m": [_r(center[0] + half[0], 0), _r(center[1] + half[1], 0)]}
    count = int(rng.integers(4, 9))          # spline: a loop of 4-8 waypoints in flying order
    angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, count))
    angles = angles[0] + np.linspace(0.0, 2.0 * math.pi, count, endpoint=False) + rng.uniform(-0.3, 0.3, count) * \
        (2.0 * math.pi / count)
    radii = size_m * rng.uniform(0.6, 1.0, count)
    sign = -1.0 if rng.random() < 0.5 else 1.0
    return {"type": "spline", "waypoints_m": [[_r(center[0] + r * math.cos(sign * a), 0),
                                               _r(center[1] + r * math.sin(sign * a), 0)]
                                              for r, a in zip(radii, angles)]}


def _airframes(rng, n: int) -> list[str]:
    kind = rng.random()
    if kind < 0.5:
        return ["aerosonde"] * n
    if kind < 0.7:
        return ["aerosonde_xl"] * n
    return [AIRFRAMES[int(k)] for k in rng.integers(0, 2, n)]


def _graph(rng, n: int):
    name = GRAPHS[int(rng.integers(len(GRAPHS)))]
    if name != "edges":
        return name, name
    order = rng.permutation(n) + 1                  # a random spanning tree plus a few chords, by sysid
    edges = set()
    for k in range(1, n):
        j = order[int(rng.integers(k))]
        edges.add((int(min(order[k], j)), int(max(order[k], j))))
    for _ in range(int(rng.integers(0, n))):
        a, b = (int(x) for x in rng.choice(order, 2, replace=False))
        edges.add((min(a, b), max(a, b)))
    return {"edges": [list(e) for e in sorted(edges)]}, "edges"


def _lap_m(geometry) -> float:
    w = geometry.sample_w(4096)
    pts = geometry.f(w)
    return float(np.sum(np.hypot(*np.diff(np.vstack([pts, pts[:1]]), axis=0).T)))


def _offsets(rng, geometry, n: int, closed: bool):
    """The offsets key and the w* a user means by it (to put the starts on the path)."""
    kind = rng.random()
    if closed:
        period = geometry.period_w
        if kind < 0.6:
            return "even", np.arange(n) * period / n
        if kind < 0.8:
            w = np.round(np.arange(n) * period / n + rng.uniform(-0.15, 0.15, n) * period / n, 2)
            return [float(x) for x in w], w
        lap = _lap_m(geometry)
        spacing = _r(lap / n * rng.uniform(0.3, 1.05), 0)      # a few do not fit in one lap: refused
        return {"spacing_m": max(spacing, 1)}, _arc_w(geometry, np.arange(n) * max(spacing, 1), period)
    if kind < 0.1:
        return "even", np.arange(n) * 0.5                     # the user's mistake: even on a line (refused)
    speed = float(np.hypot(*geometry.df(np.zeros(1))[0]))
    spacing = int(rng.choice([60, 100, 150, 200, 300]))
    w = np.arange(n) * spacing / speed
    if kind < 0.3:
        w = np.round(w, 2)
        return [float(x) for x in w], w
    return {"spacing_m": spacing}, w


def _arc_w(geometry, arc_m: np.ndarray, period: float) -> np.ndarray:
    w = np.linspace(0.0, period, 8192)
    speed = np.hypot(*geometry.df(w).T)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(w))])
    return np.interp(np.minimum(arc_m, s[-1]), s, w)


def _turn_radius_m(types: list[str], wind_mps: float) -> float:
    """The fleet's largest ρ = (V + W)² / (g tan φ) (R1) at the profiles' cruise and roll limit."""
    return max((AIRSPEED_MPS[t] + wind_mps) ** 2 / (9.80665 * math.tan(math.radians(ROLL_LIMIT_DEG[t])))
               for t in types)


TOWER_TRIES = 12


def _towers(rng, geometry, size_m: float, closed: bool, vehicles: list[dict], rho_m: float) -> list[dict]:
    """0-3 towers on the path or beside it, where a user would not start an aircraft: each disc keeps
    START_CLEAR_TURNS turning radii clear of every start (a tower that finds no such place is left out)."""
    count = int(rng.choice([0, 0, 1, 1, 2, 3]))
    starts = np.array([v["start"]["pos_m"] for v in vehicles], dtype=float)
    w_range = geometry.sample_w(2)
    out = []
    for k in range(count):
        for _ in range(TOWER_TRIES):
            radius = _r(rng.uniform(0.04, 0.15) * size_m, 0)
            w = rng.uniform(0.0, geometry.period_w) if closed else rng.uniform(w_range[0], w_range[-1])
            center = geometry.f(np.array([w]))[0]
            if rng.random() >= 0.5:                        # beside the path, 2-6 radii off it
                angle = rng.uniform(0.0, 2.0 * math.pi)
                center = center + rng.uniform(2.0, 6.0) * radius * np.array([math.cos(angle), math.sin(angle)])
            clear = np.min(np.hypot(*(starts - center).T)) - radius - START_CLEAR_TURNS * rho_m - 15.0
            if clear > 0:
                out.append({"name": f"tower{k + 1}", "center_m": [_r(center[0], 0), _r(center[1], 0)],
                            "radius_m": radius})
                break
    return out


def _vehicles(rng, geometry, types: list[str], w_star: np.ndarray, size_m: float) -> list[dict]:
    """Starts on the path at w*_i with the tangent course (most missions), else a loose row off the path."""
    n = len(types)
    on_path = rng.random() < 0.7
    out = []
    if on_path:
        pts = geometry.f(np.asarray(w_star, dtype=float))
        d1 = geometry.df(np.asarray(w_star, dtype=float))
        course = np.degrees(np.arctan2(d1[:, 1], d1[:, 0]))
    else:
        gap = 2.5 * max(SAFETY_RADIUS_M[t] for t in types) + 20.0
        heading = rng.uniform(0.0, 2.0 * math.pi)
        base = np.array(_point(rng, 0.5 * size_m), dtype=float)
        along = np.array([math.cos(heading + math.pi / 2), math.sin(heading + math.pi / 2)])
        pts = base + np.arange(n)[:, None] * gap * along[None, :]
        course = np.full(n, math.degrees(heading))
    for i, t in enumerate(types):
        out.append({"sysid": i + 1, "type": t,
                    "start": {"pos_m": [_r(pts[i, 0], 1), _r(pts[i, 1], 1)], "course_deg": _r(course[i], 1)}})
    return out
