"""Benchmark scenario suite S0–S7 (BENCHMARKS.md) as data tables, at the paper's scale and at UAV scale.

A scenario is a `ScenarioSpec` row: a family (S0..S7), a scale (`paper` | `uav`), the family's parameters (plain
JSON data), how many seeds a full run uses and whether it is part of `--quick`. `build(spec, seed)` turns a row into a
`sim.kinematic.Scenario` plus what the benchmark needs to judge it (`Built`: goals for open paths, S7 perturbations).

Geometry is given in units of the scale's length unit L (the loiter radius: 5 m at paper scale as in Fig. 4, 250 m at
UAV scale) or of the turning radius ρ = v/ū where BENCHMARKS.md says so (S1 offsets D/ρ, S5 radii in [ρ, 3ρ]).
The field's length scale ℓ is L/5 at both scales (R2), so the paper's gains behave the same; what differs between the
scales is ρ/L and r_c/L (UAV aircraft turn wider and are bigger relative to their loiter).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np
from scipy.spatial import cKDTree

from dscvf_gcs.field import Coordination, FieldOptions, Obstacles, RobotStates, edges_graph, even_offsets, ring_graph
from dscvf_gcs.field.paths import Circle, Line
from dscvf_gcs.field.physics import turn_rate_limit_rps
from sim import kinematic

MISSIONS_DIR = FsPath(__file__).resolve().parents[2] / "missions"

# ---------------------------------------------------------------- scales (BENCHMARKS.md "UAV-scale variants")
SCALES = {
    # The paper's units: v = 1 m/s, ū = 2 rad/s (ρ = 0.5 m), 5 m loiter, 1 m obstacles (Fig. 4 has r_Q = 1);
    # r_c = 0.2 m = 0.4ρ (between Fig. 4's tiny robots and Fig. 5's r_c = 0.6ρ), so S1's offsets D/ρ matter.
    "paper": {"length_unit_m": 5.0, "speed_mps": 1.0, "turn_limit_rps": 2.0, "safety_radius_m": 0.2,
              "tower_radius_m": 1.0, "k_theta": 10.0, "dt_s": 0.02, "latency_s": 0.06, "lag_tau_s": 0.1},
    # Real units: 20 m/s, 35° roll limit (ū = g·tan φ / V, ρ = 58 m), 250 m loiter, 40 m towers, 10 m safety radius.
    "uav": {"length_unit_m": 250.0, "speed_mps": 20.0, "roll_limit_deg": 35.0, "safety_radius_m": 10.0,
            "tower_radius_m": 40.0, "k_theta": 2.0, "dt_s": 0.1, "latency_s": 0.3, "lag_tau_s": 0.5},
}


def scale_values(scale: str) -> dict:
    """The scale's table row with ū, ρ and ℓ derived (k_θ·dt = 0.2 at both scales, DSCVF.md section 6)."""
    if scale not in SCALES:
        raise ValueError(f"scale: unknown scale {scale!r}. Fix: use one of {sorted(SCALES)}")
    s = dict(SCALES[scale])
    if "turn_limit_rps" not in s:
        s["turn_limit_rps"] = float(turn_rate_limit_rps(s["roll_limit_deg"], s["speed_mps"]))
    s["rho_m"] = s["speed_mps"] / s["turn_limit_rps"]
    s["length_scale_m"] = s["length_unit_m"] / 5.0
    return s


# ---------------------------------------------------------------- the table
@dataclass(frozen=True)
class ScenarioSpec:
    family: str                 # S0..S7
    scale: str                  # paper | uav
    params: dict = field(default_factory=dict)   # the family's parameters (plain JSON data)
    seeds: int = 1              # seeds in a full run (randomised rows: layouts, noise, start jitter)
    quick: bool = False         # part of `python -m sim.bench --quick`

    @property
    def name(self) -> str:
        keys = "-".join(f"{k}{_short(v)}" for k, v in sorted(self.params.items()))
        return f"{self.family}-{self.scale}" + (f"-{keys}" if keys else "")

    def to_dict(self) -> dict:
        return {"family": self.family, "scale": self.scale, "params": dict(self.params), "seeds": self.seeds,
                "quick": self.quick}

    @classmethod
    def from_dict(cls, d: dict) -> "ScenarioSpec":
        unknown = sorted(set(d) - {"family", "scale", "params", "seeds", "quick"})
        if unknown:
            raise ValueError(f"scenario.{unknown[0]}: unknown key. Fix: use family, scale, params, seeds, quick")
        spec = cls(family=d["family"], scale=d["scale"], params=dict(d.get("params", {})),
                   seeds=int(d.get("seeds", 1)), quick=bool(d.get("quick", False)))
        spec.validate()
        return spec

    def validate(self) -> None:
        if self.family not in BUILDERS:
            raise ValueError(f"scenario.family: unknown {self.family!r}. Fix: use one of {sorted(BUILDERS)}")
        scale_values(self.scale)
        if self.seeds < 1:
            raise ValueError(f"scenario.seeds must be >= 1, got {self.seeds}")


def _short(v):
    if isinstance(v, bool):
        return "T" if v else "F"
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def _rows(family, params_list, seeds=1, quick=lambda p, s: False, scales=("paper", "uav")):
    return [ScenarioSpec(family, s, p, seeds, bool(quick(p, s))) for s in scales for p in params_list]


SUITE: list[ScenarioSpec] = (
    # S0 reproduction: the paper's Fig. 4 and Fig. 5 missions (paper scale) and their UAV counterparts.
    _rows("S0", [{"mission": "fig4"}, {"mission": "fig5"}], quick=lambda p, s: p["mission"] == "fig4" and s == "paper")
    # S1 head-on: collinear opposing lines, lateral offset D/ρ; mixed ρ (the second aircraft turns at ū/2).
    + _rows("S1", [{"offset_rho": d, "mixed_rho": m} for m in (False, True) for d in (0.0, 0.25, 0.5, 1.0)],
            quick=lambda p, s: p["offset_rho"] == 0.0 and not p["mixed_rho"])
    # S2 crossing at 30°–150°, both timed to reach the crossing together.
    + _rows("S2", [{"angle_deg": a} for a in (30, 60, 90, 120, 150)],
            quick=lambda p, s: p["angle_deg"] == 90 and s == "paper")
    # S3 overtaking on one path, speed ratio 1.2 (the faster aircraft starts 4ρ behind).
    + _rows("S3", [{"speed_ratio": 1.2}], quick=lambda p, s: s == "paper")
    # S4 antipodal swap on a circle; start angles jittered by the seed.
    + _rows("S4", [{"n": n} for n in (4, 8, 16, 32)], seeds=3,
            quick=lambda p, s: (p["n"], s) in ((4, "paper"), (16, "uav")))
    + _rows("S4", [{"n": n} for n in (64, 128, 256)], seeds=1)
    # S5 random obstacle field around a 4-aircraft loiter: radii in [ρ, 3ρ], 5–30 % coverage of the annulus.
    + _rows("S5", [{"coverage": c} for c in (0.05, 0.15, 0.30)], seeds=5,
            quick=lambda p, s: p["coverage"] == 0.15)
    # S6 scaling: N aircraft on a closed path with 20 on-path towers.
    + _rows("S6", [{"n": n} for n in (10, 100, 1000)], quick=lambda p, s: p["n"] == 10 and s == "uav")
    # S7 robustness: the loiter with an on-path tower plus what a real autopilot adds.
    + _rows("S7", [{"perturb": k} for k in ("none", "noise", "loss", "latency", "lag", "all")], seeds=2,
            quick=lambda p, s: p["perturb"] in ("none", "all") and s == "uav")
)


def suite(quick: bool = False, families=None, scales=None) -> list[ScenarioSpec]:
    rows = [s for s in SUITE if (s.quick or not quick)]
    if families:
        rows = [s for s in rows if s.family in families]
    if scales:
        rows = [s for s in rows if s.scale in scales]
    return rows


def dump_suite(specs, path) -> None:
    FsPath(path).write_text(json.dumps([s.to_dict() for s in specs], indent=1))


def load_suite(path) -> list[ScenarioSpec]:
    data = json.loads(FsPath(path).read_text())
    if not isinstance(data, list):
        raise ValueError(f"{path}: a scenario table is a JSON list of rows. Fix: write [ {{family, scale, ...}} ]")
    return [ScenarioSpec.from_dict(d) for d in data]


# ---------------------------------------------------------------- built scenarios
@dataclass
class Built:
    scenario: kinematic.Scenario
    spec: ScenarioSpec
    seed: int
    goal_progress_m: np.ndarray | None = None   # open paths: distance along the own line each robot must make
    perturb: dict = field(default_factory=dict)  # S7: course_noise_rad, loss_prob, latency_s, lag_tau_s
    back_on_path_m: float = 0.0                 # final true path error that counts as "back on the path"
    notes: dict = field(default_factory=dict)   # e.g. S5: assumption2_broken


QUICK_S0_DURATION_S = {"paper": 25.0, "uav": 150.0}   # --quick: S0 up to and through the first obstacle pass


def build(spec: ScenarioSpec, seed: int = 0, quick: bool = False) -> Built:
    spec.validate()
    sc = scale_values(spec.scale)
    built = BUILDERS[spec.family](spec, sc, int(seed))
    if quick and spec.family == "S0":
        built.scenario.duration_s = min(built.scenario.duration_s, QUICK_S0_DURATION_S[spec.scale])
    built.back_on_path_m = built.back_on_path_m or 2.0 * sc["rho_m"]
    return built


def _options(sc, **extra) -> FieldOptions:
    return FieldOptions(length_scale_m=sc["length_scale_m"], k_theta=sc["k_theta"], **extra)


def _fleet(pos, course, sc, speed=None, turn=None, path_index=None) -> RobotStates:
    n = len(pos)
    return RobotStates(pos_m=np.asarray(pos, float), course_rad=np.asarray(course, float),
                       speed_mps=np.full(n, sc["speed_mps"]) if speed is None else np.asarray(speed, float),
                       turn_limit_rps=np.full(n, sc["turn_limit_rps"]) if turn is None else np.asarray(turn, float),
                       safety_radius_m=np.full(n, sc["safety_radius_m"]), priority=np.arange(n),
                       path_index=np.arange(n) if path_index is None else np.asarray(path_index))


def _no_coordination(n) -> Coordination:
    return Coordination(laplacian=edges_graph(n, []), w_star=np.zeros(n))


def _lines(starts, ends, sc, speed=None, turn=None):
    """Robots at the start of their own straight lines, on course (w = 0 at the start)."""
    starts, ends = np.asarray(starts, float), np.asarray(ends, float)
    paths = [Line(s, e) for s, e in zip(starts, ends)]
    d = ends - starts
    return paths, _fleet(starts, np.arctan2(d[:, 1], d[:, 0]), sc, speed, turn)


def _s0(spec, sc, seed):
    mission = {"fig4": "paper_circle.yaml", "fig5": "paper_lissajous.yaml"}[spec.params["mission"]]
    if spec.scale == "uav":
        # UAV counterparts of the two figures; k_θ = 2 at the 10 Hz control rate (k_θ·dt = 0.2). The missions fly
        # options beyond DSCVF.md (`trigger: relative` for aircraft the GCS does not command); here the method sets
        # those options: the paper's unless the method is one of the others.
        mission = {"fig4": "loiter.yaml", "fig5": "lissajous.yaml"}[spec.params["mission"]]
        scen = kinematic.scenario_from_mission(MISSIONS_DIR / mission, dt_s=sc["dt_s"], duration_s=300.0)
        paper = FieldOptions()
        scen.options = dataclasses.replace(scen.options, k_theta=sc["k_theta"], trigger=paper.trigger,
                                           gamma=paper.gamma, gamma_margin_m=paper.gamma_margin_m,
                                           w_episode=paper.w_episode, guard=paper.guard)
    else:
        scen = kinematic.scenario_from_mission(MISSIONS_DIR / mission)
    scen.name = spec.name
    rho = float(np.max(scen.robots.speed_mps / scen.robots.turn_limit_rps))
    return Built(scen, spec, seed, back_on_path_m=2.0 * rho)


def _duration(distance_m, sc):
    return float(distance_m / sc["speed_mps"])


def _s1(spec, sc, seed):
    rho = sc["rho_m"]
    turn = np.array([sc["turn_limit_rps"], sc["turn_limit_rps"] / (2.0 if spec.params["mixed_rho"] else 1.0)])
    half_m = 10.0 * rho * (2.0 if spec.params["mixed_rho"] else 1.0)
    d = spec.params["offset_rho"] * rho
    paths, robots = _lines([[-half_m, 0.0], [half_m, d]], [[half_m, 0.0], [-half_m, d]], sc, turn=turn)
    scen = kinematic.Scenario(spec.name, paths, robots, Obstacles.none(), _no_coordination(2), _options(sc),
                              np.zeros(2), _duration(4.0 * half_m, sc), 0.0, sc["dt_s"])
    return Built(scen, spec, seed, goal_progress_m=np.full(2, 2.0 * half_m))


def _s2(spec, sc, seed):
    half_m = 10.0 * sc["rho_m"]
    a = np.radians(spec.params["angle_deg"])
    u = np.array([[1.0, 0.0], [np.cos(a), np.sin(a)]])
    paths, robots = _lines(-half_m * u, half_m * u, sc)
    scen = kinematic.Scenario(spec.name, paths, robots, Obstacles.none(), _no_coordination(2), _options(sc),
                              np.zeros(2), _duration(4.0 * half_m, sc), 0.0, sc["dt_s"])
    return Built(scen, spec, seed, goal_progress_m=np.full(2, 2.0 * half_m))


def _s3(spec, sc, seed):
    rho, v = sc["rho_m"], sc["speed_mps"]
    ratio = float(spec.params["speed_ratio"])
    gap_m = 4.0 * rho
    duration_s = 3.0 * gap_m / ((ratio - 1.0) * v)       # catch up, pass and open the gap again
    line = Line([0.0, 0.0], [100.0 * rho, 0.0])
    # robot 0 is the slow leader (the paper rule: the faster follower, index 1, yields)
    robots = _fleet([[gap_m, 0.0], [0.0, 0.0]], [0.0, 0.0], sc, speed=[v, ratio * v], path_index=[0, 0])
    w0 = np.array([gap_m, 0.0]) / np.linalg.norm(line.df(np.array(0.0)))
    scen = kinematic.Scenario(spec.name, [line], robots, Obstacles.none(), _no_coordination(2), _options(sc),
                              w0, duration_s, 0.0, sc["dt_s"])
    goal = 0.5 * robots.speed_mps * duration_s
    return Built(scen, spec, seed, goal_progress_m=goal)


def _s4(spec, sc, seed):
    n = int(spec.params["n"])
    rho = sc["rho_m"]
    radius_m = max(sc["length_unit_m"], n * 3.0 * rho / (2.0 * np.pi))
    rng = np.random.default_rng(seed)
    angle = 2.0 * np.pi * np.arange(n) / n + rng.uniform(-0.1, 0.1, n) * (2.0 * np.pi / n)
    starts = radius_m * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    paths, robots = _lines(starts, -starts, sc)
    scen = kinematic.Scenario(spec.name, paths, robots, Obstacles.none(), _no_coordination(n), _options(sc),
                              np.zeros(n), _duration(3.0 * radius_m, sc), 0.0, sc["dt_s"])
    return Built(scen, spec, seed, goal_progress_m=np.full(n, 2.0 * radius_m))


def _loiter(sc, n=4):
    """n aircraft evenly spaced on the L-radius clockwise circle, on course, ring graph (Fig. 4 layout)."""
    path = Circle(sc["length_unit_m"])
    w_star = even_offsets(n, path.period_w)
    tangent = path.df(w_star)
    robots = _fleet(path.f(w_star), np.arctan2(tangent[:, 1], tangent[:, 0]), sc, path_index=np.zeros(n, int))
    return path, robots, Coordination(laplacian=ring_graph(n), w_star=w_star), w_star


def _assumption2_broken(centers, radii, r_c) -> bool:
    """Paper Assumption 2 broken: two obstacles closer than r_i + r_j + 2·r_c (centre distance)."""
    if len(radii) < 2:
        return False
    d = np.linalg.norm(centers[:, None] - centers[None], axis=2)
    need = radii[:, None] + radii[None] + 2.0 * r_c
    iu = np.triu_indices(len(radii), k=1)
    return bool(np.any(d[iu] < need[iu]))


def _s5(spec, sc, seed):
    rho, big_l = sc["rho_m"], sc["length_unit_m"]
    path, robots, coordination, w_star = _loiter(sc)
    rng = np.random.default_rng(seed)
    inner, outer = 0.5 * big_l, 1.5 * big_l
    area = np.pi * (outer ** 2 - inner ** 2)
    centers, radii, covered = [], [], 0.0
    starts = cKDTree(robots.pos_m)
    for _ in range(10000):                     # random discs until the coverage is reached (overlaps allowed)
        if covered >= spec.params["coverage"] * area:
            break
        r = rng.uniform(rho, 3.0 * rho)
        rad, ang = np.sqrt(rng.uniform(inner ** 2, outer ** 2)), rng.uniform(0, 2 * np.pi)
        c = rad * np.array([np.cos(ang), np.sin(ang)])
        if starts.query(c)[0] < r + sc["safety_radius_m"] + 2.0 * rho:     # no start inside or next to Q
            continue
        centers.append(c)
        radii.append(r)
        covered += np.pi * r * r
    centers, radii = np.array(centers).reshape(-1, 2), np.array(radii)
    scen = kinematic.Scenario(spec.name, [path], robots, Obstacles(centers, radii), coordination, _options(sc),
                              w_star.copy(), _duration(2 * 2 * np.pi * big_l, sc), 0.0, sc["dt_s"])
    return Built(scen, spec, seed, notes={"obstacles": int(len(radii)), "assumption2_broken":
                                          _assumption2_broken(centers, radii, sc["safety_radius_m"])})


def _s6(spec, sc, seed):
    n, big_l = int(spec.params["n"]), sc["length_unit_m"]
    rng = np.random.default_rng(seed)
    spacing_m = 1.0 * big_l                      # > 2·(r_Q + ρ) at both scales: room for the towers
    path = Circle(max(n * spacing_m / (2.0 * np.pi), 1.6 * big_l))
    w_star = even_offsets(n, path.period_w)
    tangent = path.df(w_star)
    robots = _fleet(path.f(w_star), np.arctan2(tangent[:, 1], tangent[:, 0]), sc, path_index=np.zeros(n, int))
    tree = cKDTree(robots.pos_m)
    centers = []
    keep_out_m = sc["tower_radius_m"] + sc["safety_radius_m"] + sc["rho_m"]   # r_Q + ρ: a limit circle is clear
    for _ in range(100000):                      # 20 towers on the path (±0.12 L), none near a start
        c = path.f(rng.uniform(0, path.period_w)) * (1.0 + rng.uniform(-0.12, 0.12) * big_l / path.radius_m)
        if tree.query(c)[0] >= keep_out_m:
            centers.append(c)
        if len(centers) == 20:
            break
    if len(centers) < 20:
        raise ValueError(f"{spec.name}: no room for 20 towers {keep_out_m:.0f} m from every start. "
                         "Fix: fewer aircraft or a wider spacing")
    obstacles = Obstacles(np.array(centers), np.full(20, sc["tower_radius_m"]))
    # ℓ from the path size (R2: extent/5, as sim.bench.field): with ℓ = L/5 on a 100× bigger circle the normalised
    # f′ is huge and a few metres of error make ẇ run away for every method
    options = dataclasses.replace(_options(sc), length_scale_m=path.extent_m() / 5.0)
    scen = kinematic.Scenario(spec.name, [path], robots, obstacles, Coordination(ring_graph(n), w_star),
                              options, w_star.copy(), _duration(5.0 * big_l, sc), 0.0, sc["dt_s"])
    return Built(scen, spec, seed)


PERTURBATIONS = ("none", "noise", "loss", "latency", "lag", "all")


def _s7(spec, sc, seed):
    kind = spec.params["perturb"]
    if kind not in PERTURBATIONS:
        raise ValueError(f"S7 perturb: unknown {kind!r}. Fix: use one of {PERTURBATIONS}")
    path, robots, coordination, w_star = _loiter(sc)
    tower = path.f(np.array([np.pi / 4]))            # on the circle between the first two starts (loiter.yaml)
    obstacles = Obstacles(tower, np.array([sc["tower_radius_m"]]))
    perturb = {}
    if kind in ("noise", "all"):
        perturb["course_noise_rad"] = float(np.radians(3.0))
    if kind in ("loss", "all"):
        perturb["loss_prob"] = 0.3
    if kind in ("latency", "all"):
        perturb["latency_s"] = sc["latency_s"]
    if kind in ("lag", "all"):
        perturb["lag_tau_s"] = sc["lag_tau_s"]
    scen = kinematic.Scenario(spec.name, [path], robots, obstacles, coordination, _options(sc), w_star.copy(),
                              _duration(2 * 2 * np.pi * sc["length_unit_m"], sc), 0.0, sc["dt_s"])
    return Built(scen, spec, seed, perturb=perturb)


BUILDERS = {"S0": _s0, "S1": _s1, "S2": _s2, "S3": _s3, "S4": _s4, "S5": _s5, "S6": _s6, "S7": _s7}
