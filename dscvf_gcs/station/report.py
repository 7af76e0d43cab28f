"""What a flight reports: summary.json (ARCHITECTURE.md "summary.json": every key, SI units), the per-aircraft
summaries, and the live table's 'nearest' column."""
from __future__ import annotations

import math

import numpy as np

from dscvf_gcs.station.laws import turn_limit_rps
from dscvf_gcs.supervisor import State


def nearest_labels(pos_m, known, r_c, setup, sysids) -> list[str]:
    """The status table's 'nearest' column: the closest other aircraft or obstacle of each aircraft, as a
    clearance (distance minus both safety radii / the obstacle's radius), in one vectorised pass (N + M columns)."""
    n = len(sysids)
    pos = np.where(np.asarray(known)[:, None], np.asarray(pos_m, dtype=float), np.nan)
    centres = np.asarray(setup.obstacle_center_m, dtype=float).reshape(-1, 2)
    radii = np.asarray(setup.obstacle_radius_m, dtype=float).reshape(-1)
    d_air = np.hypot(*(pos[:, None, :] - pos[None, :, :]).transpose(2, 0, 1)) - r_c[:, None] - r_c[None, :]
    d_air[np.arange(n), np.arange(n)] = np.nan
    d_obs = np.hypot(*(pos[:, None, :] - centres[None, :, :]).transpose(2, 0, 1)) - radii[None, :] - r_c[:, None]
    d = np.concatenate([d_air, d_obs], axis=1)
    names = [f"#{s}" for s in sysids] + [setup.obstacle_names[k] if k < len(setup.obstacle_names) else
                                         f"obstacle {k}" for k in range(len(radii))]
    labels = []
    for i in range(n):
        row = np.where(np.isfinite(d[i]), d[i], np.inf)
        k = int(np.argmin(row)) if known[i] and len(row) else -1
        labels.append("-" if k < 0 or not np.isfinite(row[k]) else f"{names[k]} {row[k]:.0f} m")
    return labels


def aircraft_summaries(station) -> list[dict]:
    """summary.json's aircraft entries."""
    out = []
    for i, a in enumerate(station.setup.aircraft):
        lv = station.live[i]
        sup = station.supervisor.aircraft[a.sysid]
        track = station._snapshot(a.sysid)
        try:
            cmd = station.link.commander(a.sysid)
            sent, rejected = int(cmd.commands_sent), int(cmd.commands_rejected)
        except Exception:
            sent, rejected = 0, 0
        v_ground_max = a.airspeed_mps + station.setup.wind_speed_mps
        u_bar = float(turn_limit_rps(lv.roll_limit_deg, a.airspeed_mps, station.setup.wind_speed_mps))
        entry = {"sysid": a.sysid, "type": a.type, "turn_radius_m": v_ground_max / u_bar,
                 "roll_limit_deg": lv.roll_limit_deg}
        m = station.metrics.aircraft_summary(i)
        # ū at the commanded airspeed (R1); in flight ū is re-evaluated with the measured airspeed and is
        # never larger than this; the smallest one used is turn_rate_limit_min_dps
        m["turn_rate_limit_min_dps"] = m["turn_rate_limit_dps"]
        m["turn_rate_limit_dps"] = math.degrees(u_bar)
        entry.update(m)
        # the heading loop's first-order lag identified from this flight (lag.py), and the τ the setpoints used
        entry["heading_lag"] = station.lag_fit.fit(i) if getattr(station, "lag_fit", None) is not None else None
        entry["heading_tau_used_s"] = float(station.decider.heading_tau_s[i])
        last_mode = track.mode if track is not None and track.mode else None   # as last heard: the pilot may
        entry.update({"commands_sent": sent, "commands_rejected": rejected,   # have moved on after a take-over
                      "final_mode": last_mode or sup.final_mode,
                      "takeover_mode": sup.final_mode if sup.state is State.TAKEN_OVER else None,
                      "state": sup.state.value, "release_result": sup.release_result})
        out.append(entry)
    return out


def build_summary(setup, station, opts, wall_time_s: float) -> dict:
    """summary.json (ARCHITECTURE.md: every listed key, SI units)."""
    sim_time_s = station.t_ctrl_s
    fleet = station.metrics.fleet_summary()
    fleet["failsafe_events"] = int(station.supervisor.failsafe_events)
    return {
        "mission": setup.name,
        "sim_time_s": sim_time_s,
        "wall_time_s": wall_time_s,
        "speedup": opts.speedup if not opts.connect else station._fleet_clock_rate(),
        "speedup_measured": station._fleet_clock_rate(),
        "control_rate_hz": station.timing.summary(),
        "aircraft": aircraft_summaries(station),
        "fleet": fleet,
        "link": station.link.stats() if hasattr(station.link, "stats") else {},
        "stop_reason": station.stop_reason,
        "fatal": station.fatal,
        "command": setup.command,
        "connect": list(opts.connect) or "embedded",
    }
