"""Human-readable plan (`dscvf-gcs validate FILE`) and a plain resolved mapping (for mission.resolved.yaml)."""
from __future__ import annotations

import math

import numpy as np

from .checks import path_blocks

PATH_ERROR_PERCENTILE = 95.0   # summary.json's path_error_m p95


def _num(x: float) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.4g}"


def _gains_lines(plan) -> list[str]:
    """The derived defaults (aircraft missions) and the loops of the gains flown (mission/gains.py)."""
    d = plan.derivation
    if d is None:
        return []
    given = sorted(set(plan.mission.field.model_dump(exclude_none=True)) & {"law", "k_theta", "k1", "k2", "k_c"})
    lines = ["gains: " + ("derived (none given)" if not given else
                          f"given {', '.join(given)}; derived for the rest") + ":"]
    lines += [f"  {note}" for note in d.notes]
    p = d.prediction
    if p is not None:
        path_pm = "no crossover" if math.isnan(p.path_margin_deg) else f"{p.path_margin_deg:.0f} deg"
        lines.append(f"  predicted with the gains flown: heading-loop phase margin {p.heading_margin_deg:.0f} deg, "
                     f"path loop {path_pm}, convergence within {p.convergence_m:.4g} m, field turn "
                     f"{p.field_turn_share:.2f} of the limit, w update rate x period {p.w_rate_period:.2f}")
    return lines


def plan_text(plan) -> str:
    m = plan.mission
    o = plan.options
    lines = [f"mission {m.name} ({plan.source}): {plan.n} vehicles, {len(plan.paths)} path(s), "
             f"{len(plan.obstacle_radius_m)} obstacle(s)"]
    if plan.frame is not None:
        lines.append(f"origin: lat {plan.frame.lat_deg:.7f} deg, lon {plan.frame.lon_deg:.7f} deg, "
                     f"alt {plan.frame.alt_amsl_m:g} m AMSL")
    for k, path in enumerate(plan.paths):
        kappa = path.max_curvature_1pm()
        tight = "inf" if kappa <= 0 else f"{1.0 / kappa:.4g}"
        period = "open" if path.period_w is None else f"period {path.period_w:.4g}"
        lines.append(f"path {k}: {type(path).__name__}, extent {path.extent_m():.4g} m, tightest radius {tight} m, "
                     f"{period}")
    gamma = o.gamma if isinstance(o.gamma, str) else f"fixed {o.gamma:g}"
    lines.append(f"field: length scale {o.length_scale_m:.4g} m, k1 {o.k1:g}, k2 {o.k2:g}, k_c {o.k_c:g}, "
                 f"k_r {o.k_r:g}, k_s {o.k_s:g}, k_theta {o.k_theta:g}, gamma {gamma}, reactive {o.reactive}, "
                 f"bump {o.bump}, law {o.law}, avoidance {o.avoidance}, sensing {o.sensing_range_m:g} m, "
                 f"trigger {o.trigger}, gamma margin {o.gamma_margin_m:g} m, w_episode {o.w_episode}, guard {o.guard}")
    lines += _gains_lines(plan)
    w = m.wind
    lines.append(f"wind: {w.speed_mps:g} m/s from {w.from_deg:g} deg, turbulence {w.turbulence}; "
                 f"control: {m.control.command} at {m.control.rate_hz:g} Hz, {m.control.duration_s:g} s "
                 f"(settle {m.control.settle_time_s:g} s)")
    lines.append("vehicles:")
    lines.append("  idx sysid type         speed  Vg,max  roll_lim  turn_lim  turn_radius  r_c     path  w*      w0"
                 "      start (x, y, course)")
    for i in range(plan.n):
        lines.append(
            f"  {i:<3} {plan.sysids[i]:<5} {plan.vehicle_types[i]:<12} {_num(plan.speed_mps[i]):<6} "
            f"{_num(plan.ground_speed_max_mps[i]):<7} {_num(plan.roll_limit_deg[i]):<9} "
            f"{np.degrees(plan.turn_limit_rps[i]):<6.4g}d/s {_num(plan.turn_radius_m[i]):<9}m  "
            f"{_num(plan.safety_radius_m[i]):<7} {plan.path_index[i]:<5} {plan.w_star[i]:<7.4g} {plan.w0[i]:<7.4g} "
            f"({plan.start_pos_m[i, 0]:.4g}, {plan.start_pos_m[i, 1]:.4g}, "
            f"{np.degrees(plan.start_course_rad[i]):.4g} deg)")
    sysid = plan.sysids
    graph = m.coordination.graph if isinstance(m.coordination.graph, str) else "edges"
    if graph == "none":
        lines.append("coordination: none (independent vehicles: each flies its own path field, no consensus; "
                     "w* only picks the lap of w0)")
    else:
        lines.append(f"coordination: {graph} graph, edges (sysid pairs) "
                     + (", ".join(f"{sysid[a]}-{sysid[b]}" for a, b in plan.edges) or "none"))
        deltas = [f"{sysid[a]}-{sysid[b]}: {plan.w_star[a] - plan.w_star[b]:.4g}" for a, b in plan.edges]
        lines.append("  offsets Δ_ij = w*_i − w*_j: " + (", ".join(deltas) or "none"))
    if len(plan.obstacle_radius_m):
        blocks = path_blocks(plan.paths, plan.path_index, plan.speed_mps, plan.turn_limit_rps, plan.safety_radius_m,
                             plan.obstacle_center_m, plan.obstacle_radius_m, o.k_s)
        lines.append("obstacles:")
        for j, name in enumerate(plan.obstacle_names):
            c = plan.obstacle_center_m[j]
            lines.append(f"  {name}: centre ({c[0]:.4g}, {c[1]:.4g}) m, radius {plan.obstacle_radius_m[j]:.4g} m, "
                         f"repulsive radius k_s*r + r_c = {o.k_s * plan.obstacle_radius_m[j]:.4g} m + r_c")
            for b in blocks:
                if b.obstacle == j:
                    floor = b.percentile_floor_m(PATH_ERROR_PERCENTILE)
                    tail = 100 - PATH_ERROR_PERCENTILE
                    cost = (f"it stays > {floor:.3g} m off for {tail:g} % of a lap: at constant speed no controller "
                            f"flies a lap with path-error p{PATH_ERROR_PERCENTILE:g} below {floor:.3g} m" if floor > 0
                            else f"the pass can take under {tail:g} % of a lap")
                    lines.append(f"    stands on path {b.path} at ({b.point_m[0]:.4g}, {b.point_m[1]:.4g}) m: a "
                                 f"pass is >= {b.deviation_m:.3g} m off the path abeam it ({b.side} side); at the "
                                 f"planned speed and turn-rate limit (radius {b.turn_radius_m:.3g} m relative to the "
                                 f"path) {cost}")
    for p in plan.warnings:
        lines.append(p.text(plan.source))
    return "\n".join(lines)


def _plain(v):
    return v if isinstance(v, str) else float(v)


def resolved_dict(plan) -> dict:
    """The mission with defaults filled in, plus the derived numbers, as plain YAML-safe types."""
    data = plan.mission.model_dump(mode="json", exclude_none=True)
    # The field section with every default filled in (it re-validates: all keys are schema keys).
    data["field"] = {k: _plain(getattr(plan.options, k)) for k in type(plan.mission.field).model_fields}
    data["resolved"] = {
        "field_options": {k: _plain(v) for k, v in vars(plan.options).items()},
        "vehicles": [{"sysid": int(plan.sysids[i]), "type": plan.vehicle_types[i],
                      "speed_mps": float(plan.speed_mps[i]),
                      "ground_speed_max_mps": float(plan.ground_speed_max_mps[i]),
                      "turn_limit_rps": float(plan.turn_limit_rps[i]), "turn_radius_m": float(plan.turn_radius_m[i]),
                      "roll_limit_deg": None if math.isnan(plan.roll_limit_deg[i]) else float(plan.roll_limit_deg[i]),
                      "safety_radius_m": float(plan.safety_radius_m[i]), "w_star": float(plan.w_star[i]),
                      "w0": float(plan.w0[i])} for i in range(plan.n)],
        "edges_sysid": [[int(plan.sysids[a]), int(plan.sysids[b])] for a, b in plan.edges],
        "warnings": [p.text(plan.source) for p in plan.warnings],
    }
    return data
