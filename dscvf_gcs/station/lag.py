"""The heading loop's lag of each aircraft, identified from its flight (docs/design/decisions/heading-lag-fit.md).

The station's course setpoint θ_sp = θ + τ·u assumes the autopilot's heading loop is first order, θ̇ = (θ_sp − θ)/τ
(decisions/heading-setpoint.md). Over the steps the station commands, the fit regresses the measured course rate
θ̇ on the setpoint error e = θ_sp − θ of d steps earlier, through the origin: 1/τ = Σ e·θ̇ / Σ e²,
for every delay d up to LAG_DELAY_MAX_S, keeping the d of least residual; rate and error are means over
LAG_WINDOW_S. Only steps where the aircraft rolled
less than UNSATURATED_ROLL_FRACTION of its limit count: beyond it the autopilot's bank limit cuts the loop's
response and the fit would read the limit as lag."""
from __future__ import annotations

import math

import numpy as np

LAG_DELAY_MAX_S = 1.5              # delays tried: 0 .. this, in control periods
LAG_WINDOW_S = 0.5                 # the course rate is taken over this (the course's noise, differentiated)
UNSATURATED_ROLL_FRACTION = 0.8    # steps rolled beyond this fraction of the limit are left out (saturated loop)
LAG_MIN_SAMPLES = 100              # fewer usable steps: no figure
LAG_MIN_ERROR_RAD = math.radians(2.0)   # the error's RMS must be at least this (the loop must have been excited)


def _wrap(a):
    return (np.asarray(a, dtype=float) + math.pi) % (2 * math.pi) - math.pi


class HeadingLagFit:
    """Per-aircraft series of (t, θ, θ_sp, usable) kept over the flight; fit() gives τ and the delay."""

    def __init__(self, n: int, rate_hz: float):
        self.n = n
        self.rate_hz = float(rate_hz)
        self.t: list[list[float]] = [[] for _ in range(n)]
        self.course: list[list[float]] = [[] for _ in range(n)]
        self.setpoint: list[list[float]] = [[] for _ in range(n)]
        self.usable: list[list[bool]] = [[] for _ in range(n)]

    def add(self, t_s: float, course_rad, setpoint_rad, commanded, roll_rad, roll_limit_deg) -> None:
        """One control step: the course (ENU), the course setpoint sent, which aircraft were commanded."""
        unsat = np.abs(np.asarray(roll_rad, dtype=float)) < UNSATURATED_ROLL_FRACTION * np.radians(
            np.asarray(roll_limit_deg, dtype=float))
        for i in np.flatnonzero(np.asarray(commanded, dtype=bool)):
            self.t[i].append(float(t_s))
            self.course[i].append(float(course_rad[i]))
            self.setpoint[i].append(float(setpoint_rad[i]))
            self.usable[i].append(bool(unsat[i]))

    def fit(self, i: int) -> dict | None:
        """{"tau_s", "delay_s", "samples", "r2"} of aircraft i, or None with too few usable steps."""
        t = np.asarray(self.t[i])
        if len(t) < LAG_MIN_SAMPLES:
            return None
        theta = np.asarray(self.course[i])
        err = _wrap(np.asarray(self.setpoint[i]) - theta)
        usable = np.asarray(self.usable[i])
        dt = np.diff(t)
        period = 1.0 / self.rate_hz
        regular = np.concatenate([(dt > 0.5 * period) & (dt < 1.5 * period), [False]])   # step k to k+1
        m = max(int(round(LAG_WINDOW_S * self.rate_hz)), 1)
        d_max = int(round(LAG_DELAY_MAX_S * self.rate_hz))
        # runs of regular steps: a window [k − d, k + m] must lie inside one
        run_id = np.cumsum(np.concatenate([[0], ~regular[:-1]]))
        k = np.arange(d_max, len(t) - m)
        same_run = run_id[k - d_max] == run_id[k + m]
        cum_e = np.concatenate([[0.0], np.cumsum(err)])
        cum_ok = np.concatenate([[0], np.cumsum(usable)])
        y = _wrap(theta[k + m] - theta[k]) / (t[k + m] - t[k])       # the course rate over the window
        best = None
        for d in range(d_max + 1):
            x = (cum_e[k + m - d] - cum_e[k - d]) / m                   # the mean error d steps earlier
            ok = same_run & (cum_ok[k + m - d] - cum_ok[k - d] == m) & np.isfinite(y)
            e, r = x[ok], y[ok]
            if len(e) < LAG_MIN_SAMPLES or np.sqrt(np.mean(e * e)) < LAG_MIN_ERROR_RAD:
                continue
            gain = float(np.sum(e * r) / np.sum(e * e))
            if gain <= 0:
                continue
            resid = float(np.sum((r - gain * e) ** 2))
            total = float(np.sum((r - r.mean()) ** 2))
            if best is None or resid < best[0]:
                best = (resid, gain, d, len(e), 1.0 - resid / total if total > 0 else math.nan)
        if best is None:
            return None
        _, gain, d, samples, r2 = best
        return {"tau_s": round(1.0 / gain, 3), "delay_s": round(d / self.rate_hz, 3), "samples": int(samples),
                "r2": round(r2, 3)}


TAU_RANGE_S = (0.5, 10.0)          # an identified τ outside this is not a heading loop's: refused


def taus_from_run(run_dir, sysids) -> dict[int, float]:
    """`--lag-from RUN`: the τ identified per sysid in RUN/summary.json (aircraft[].heading_lag.tau_s). ValueError
    with a one-line message naming the fix when the file cannot be read or a τ is absent or out of range."""
    import json
    from pathlib import Path

    path = Path(run_dir) / "summary.json"
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"--lag-from {run_dir}: cannot read {path.name} ({exc}). Fix: give the run folder of a "
                         "finished flight with the heading command") from None
    found = {}
    for entry in summary.get("aircraft", []):
        lag = entry.get("heading_lag") or {}
        if isinstance(lag, dict) and isinstance(lag.get("tau_s"), (int, float)):
            found[int(entry.get("sysid", -1))] = float(lag["tau_s"])
    missing = [s for s in sysids if s not in found]
    if missing:
        raise ValueError(f"--lag-from {run_dir}: no identified heading_lag.tau_s for sysid "
                         f"{', '.join(map(str, missing))}. Fix: fly those aircraft with the heading command for "
                         "at least a minute first, or leave --lag-from out")
    bad = {s: found[s] for s in sysids if not TAU_RANGE_S[0] <= found[s] <= TAU_RANGE_S[1]}
    if bad:
        raise ValueError(f"--lag-from {run_dir}: heading_lag.tau_s {bad} outside {TAU_RANGE_S[0]:g}-"
                         f"{TAU_RANGE_S[1]:g} s. Fix: leave --lag-from out (τ = the station's default)")
    return {s: found[s] for s in sysids}
