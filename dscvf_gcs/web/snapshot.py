"""What the web map shows, as JSON: the mission (drawn once) and one frame of the fleet (ARCHITECTURE.md "Web map,
replay and forwarding").

`mission_view(setup)` is the static picture: paths as ENU polylines, towers with their safety and repulsive discs,
the aircraft (sysid, colour, turn radius, w*_i) and the graph's edges. `Capture` is what the control loop copies at
most at the update rate (small arrays, no references into the loop's state); `frame(view, capture)` turns one into
the `/api/fleet` JSON on the web thread (geodetic positions, virtual points f(w), edge errors), and `compact(frame)`
into one column-wise entry of the time slider's timeline.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dscvf_gcs.mission.frame import LocalFrame
from dscvf_gcs.palette import sysid_colour

PATH_SAMPLES = 720                 # points of a closed path's polyline (0.5° of a circle)
NEAR_LIMIT_FRACTION = 0.9          # |u| ≥ this·ū: the aircraft turns near its limit, its turning circle is drawn
COORDINATION_LIMIT = math.radians(5.0)   # edge colour scale: the coordination error the fleet is held to (README)


def _finite(x, digits: int = 2):
    f = float(x)
    return round(f, digits) if math.isfinite(f) else None


@dataclass
class MissionView:
    """The mission as the page draws it, and what a frame needs to compute (paths, w*_i, edges, origin)."""
    json: dict
    paths: list
    path_index: np.ndarray
    w_star: np.ndarray
    edges: np.ndarray            # (E, 2) aircraft indices
    frame: LocalFrame
    sysids: list[int]


def mission_view(setup) -> MissionView:
    """The static picture of a ControlSetup (station/setup.py)."""
    from dscvf_gcs.field.cooperative import laplacian_edges

    r_c = max((a.safety_radius_m for a in setup.aircraft), default=0.0)
    paths = []
    for k, path in enumerate(setup.paths):
        try:
            pts = path.f(path.sample_w(PATH_SAMPLES))
        except ValueError:            # an open path without a range: not drawn
            continue
        paths.append({"index": k, "closed": path.period_w is not None,
                      "east_m": [round(float(x), 1) for x in pts[:, 0]],
                      "north_m": [round(float(y), 1) for y in pts[:, 1]]})
    centres = np.asarray(setup.obstacle_center_m, dtype=float).reshape(-1, 2)
    radii = np.asarray(setup.obstacle_radius_m, dtype=float).reshape(-1)
    towers = [{"name": (setup.obstacle_names[j] if j < len(setup.obstacle_names) else f"tower {j + 1}"),
               "east_m": float(centres[j, 0]), "north_m": float(centres[j, 1]), "radius_m": float(radii[j]),
               # the aircraft's centre stays out of r + r_c (metrics.py clearance); R3: r_Q = k_s·r + r_c
               "safety_radius_m": float(radii[j] + r_c),
               "repulsive_radius_m": float(setup.options.k_s * radii[j] + r_c)} for j in range(len(radii))]
    vehicles = {v["sysid"]: v for v in setup.resolved.get("resolved", {}).get("vehicles", [])}
    aircraft = [{"sysid": a.sysid, "type": a.type, "colour": sysid_colour(a.sysid), "path_index": a.path_index,
                 "safety_radius_m": a.safety_radius_m, "w_star": a.w_star,
                 "turn_radius_m": vehicles.get(a.sysid, {}).get("turn_radius_m")} for a in setup.aircraft]
    edges = laplacian_edges(setup.laplacian) if setup.laplacian is not None else np.zeros((0, 2), dtype=int)
    sysids = [a.sysid for a in setup.aircraft]
    lat, lon, alt = setup.origin
    data = {"name": setup.name, "origin": {"lat_deg": lat, "lon_deg": lon, "alt_amsl_m": alt},
            "paths": paths, "towers": towers, "aircraft": aircraft,
            "edges": [[sysids[int(i)], sysids[int(j)]] for i, j in edges],
            "coordination_limit": COORDINATION_LIMIT, "near_limit_fraction": NEAR_LIMIT_FRACTION,
            "rate_hz": setup.rate_hz, "duration_s": setup.duration_s}
    return MissionView(json=data, paths=list(setup.paths), path_index=np.array([a.path_index for a in setup.aircraft]),
                       w_star=np.array([a.w_star for a in setup.aircraft], dtype=float), edges=np.asarray(edges),
                       frame=LocalFrame(lat, lon, alt), sysids=sysids)


@dataclass
class Capture:
    """One step of the loop as the web thread needs it: copies, (N,) arrays in mission order."""
    t_s: float
    pos_m: np.ndarray            # (N, 2) ENU, NaN where unknown
    course_rad: np.ndarray       # ENU course (CCW from east)
    speed_mps: np.ndarray        # ground speed
    w: np.ndarray
    path_error_m: np.ndarray
    coordination_error: np.ndarray
    avoiding: np.ndarray         # bool: an episode or a guard correction (field/dscvf.py Commands.avoiding)
    gamma: np.ndarray            # latched γ, NaN without an episode
    turn_rate_cmd_rps: np.ndarray
    turn_limit_rps: np.ndarray
    controlled: np.ndarray
    states: list[str]
    modes: list[str]
    link_age_s: np.ndarray
    rows: list[dict]             # the status table's rows (status.py), as the loop made them
    wall_s: float = 0.0
    w_star: np.ndarray | None = None   # the slots as shared out at engagement (station/slots.py); None: the mission's


def capture_step(station, pic, dec, wall_s: float) -> Capture:
    """Copy what the page shows out of one step (called on the loop's thread; a few tens of µs)."""
    n = station.n
    nan = np.full(n, np.nan)
    c = dec.commands if dec is not None else None
    pos = np.where(pic.known[:, None], pic.pos_dr, np.nan)
    return Capture(
        t_s=float(station.t_ctrl_s), pos_m=np.array(pos, dtype=float), course_rad=np.array(pic.course_dr, dtype=float),
        speed_mps=np.array(pic.speed, dtype=float),
        w=np.array(dec.w if dec is not None else station.memory.w, dtype=float),
        path_error_m=np.array(c.path_error_m, dtype=float) if c is not None else nan,
        coordination_error=np.array(c.coordination_error, dtype=float) if c is not None else nan,
        avoiding=np.array(c.avoiding, dtype=bool) if c is not None else np.zeros(n, dtype=bool),
        gamma=np.array(c.gamma, dtype=float) if c is not None else nan,
        turn_rate_cmd_rps=np.array(c.turn_rate_cmd_rps, dtype=float) if c is not None else nan,
        turn_limit_rps=np.array(dec.u_bar, dtype=float) if dec is not None else nan,
        controlled=np.array(pic.controlled, dtype=bool), states=[st.value for st in pic.states],
        modes=[(tr.mode or "-") if tr is not None else "-" for tr in pic.tracks],
        link_age_s=np.where(pic.known, pic.age_s, np.nan), rows=list(station.rows), wall_s=wall_s,
        w_star=np.array(station.w_star, dtype=float) if getattr(station, "w_star", None) is not None else None)


def virtual_points(view: MissionView, w: np.ndarray) -> np.ndarray:
    """f_i(w_i) for every aircraft (NaN where w is not finite)."""
    out = np.full((len(w), 2), np.nan)
    for k, path in enumerate(view.paths):
        rows = np.flatnonzero((view.path_index == k) & np.isfinite(w))
        if rows.size:
            out[rows] = np.asarray(path.f(w[rows]), dtype=float).reshape(-1, 2)
    return out


def edge_errors(view: MissionView, w: np.ndarray, active: np.ndarray, w_star=None) -> list[dict]:
    """Each graph edge's coordination error w_i − w_j − Δ_ij with Δ_ij = w*_i − w*_j (DSCVF.md section 1); null
    unless both ends are commanded. w_star: the slots flown (default the mission's)."""
    out = []
    w_star = view.w_star if w_star is None else w_star
    for i, j in view.edges:
        err = (w[i] - w_star[i]) - (w[j] - w_star[j])
        ok = bool(active[i] and active[j]) and math.isfinite(err)
        out.append({"a": view.sysids[i], "b": view.sysids[j], "error": _finite(err, 4) if ok else None})
    return out


def frame(view: MissionView, cap: Capture) -> dict:
    """The `/api/fleet` JSON of one capture."""
    pos = cap.pos_m
    known = np.isfinite(pos).all(axis=1)
    lat, lon, _ = view.frame.to_geodetic(np.where(known, pos[:, 0], 0.0), np.where(known, pos[:, 1], 0.0))
    vp = virtual_points(view, cap.w)
    with np.errstate(invalid="ignore", divide="ignore"):
        use = np.abs(cap.turn_rate_cmd_rps) / cap.turn_limit_rps
        radius = cap.speed_mps / cap.turn_limit_rps          # ρ = V_g/ū (R1)
    episode = cap.avoiding & np.isfinite(cap.gamma)
    aircraft = []
    for i, sysid in enumerate(view.sysids):
        k = bool(known[i])
        aircraft.append({
            "sysid": sysid, "colour": sysid_colour(sysid),
            "lat": _finite(lat[i], 7) if k else None, "lon": _finite(lon[i], 7) if k else None,
            "east_m": _finite(pos[i, 0], 1) if k else None, "north_m": _finite(pos[i, 1], 1) if k else None,
            "course_deg": _finite((90.0 - math.degrees(cap.course_rad[i])) % 360.0, 1) if k else None,
            "ground_speed_mps": _finite(cap.speed_mps[i], 1) if k else None,
            "mode": cap.modes[i], "state": cap.states[i], "controlled": bool(cap.controlled[i]),
            "link_age_s": _finite(cap.link_age_s[i], 3),
            "w": _finite(cap.w[i], 4), "vp_east_m": _finite(vp[i, 0], 1), "vp_north_m": _finite(vp[i, 1], 1),
            "path_error_m": _finite(cap.path_error_m[i], 2) if cap.controlled[i] else None,
            "coordination_error": _finite(cap.coordination_error[i], 4) if cap.controlled[i] else None,
            "avoiding": bool(cap.avoiding[i] and cap.controlled[i]),
            "episode": bool(episode[i] and cap.controlled[i]),
            "guard": bool(cap.avoiding[i] and not episode[i] and cap.controlled[i]),
            "gamma": _finite(cap.gamma[i], 4),
            "turn_use": _finite(use[i], 3) if cap.controlled[i] else None,
            "turn_sign": int(np.sign(cap.turn_rate_cmd_rps[i])) if np.isfinite(cap.turn_rate_cmd_rps[i]) else 0,
            "turn_radius_m": _finite(radius[i], 1),
        })
    return {"t_s": round(cap.t_s, 3), "mission": view.json["name"], "aircraft": aircraft,
            "edges": edge_errors(view, cap.w, cap.controlled, cap.w_star), "rows": [_row(r) for r in cap.rows]}


def _row(row: dict) -> dict:
    return {k: (_finite(v, 4) if isinstance(v, float) else v) for k, v in row.items()}


TIMELINE_KEYS = ("east_m", "north_m", "course_deg", "vp_east_m", "vp_north_m", "path_error_m",
                 "coordination_error", "turn_use", "turn_radius_m", "turn_sign", "link_age_s")
TIMELINE_FLAGS = ("controlled", "avoiding", "episode", "guard")


def compact(fr: dict) -> dict:
    """One timeline entry of a frame: column-wise (one list per key, aircraft in mission order), modes and states
    kept, the table's rows left out (the page rebuilds them)."""
    ac = fr["aircraft"]
    entry = {"t_s": fr["t_s"]}
    for key in TIMELINE_KEYS:
        entry[key] = [a.get(key) for a in ac]
    for key in TIMELINE_FLAGS:
        entry[key] = [1 if a.get(key) else 0 for a in ac]
    entry["mode"] = [a.get("mode") for a in ac]
    entry["state"] = [a.get("state") for a in ac]
    entry["edge_error"] = [e["error"] for e in fr["edges"]]
    return entry


class Timeline:
    """The time slider's entries, thinned by half whenever `cap` is reached (a long flight keeps its whole span at
    a coarser step). Appended by one thread, read by others: readers get a copied list."""

    def __init__(self, cap: int = 3000):
        self.cap = int(cap)
        self.step = 1
        self._entries: list[dict] = []
        self._seen = 0

    def add(self, entry: dict) -> None:
        self._seen += 1
        if (self._seen - 1) % self.step:
            return
        self._entries.append(entry)
        if len(self._entries) >= self.cap:
            self._entries = self._entries[::2]
            self.step *= 2

    def entries(self) -> list[dict]:
        return list(self._entries)
