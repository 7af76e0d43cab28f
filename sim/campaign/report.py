"""campaign.json's per-mission rows, the worst missions, and DIR/report.md with its histograms (DIR/plots/*.png)."""
from __future__ import annotations

import math
import re
from collections import Counter
from pathlib import Path as FsPath

import numpy as np

SIZE_BUCKETS_M = ((0.0, 500.0), (500.0, 1500.0), (1500.0, math.inf))    # path extent (half the larger bbox side)
PERCENTILES = (50, 90, 95, 99, 100)
VIOLATIONS = ("separation_violations", "obstacle_violations", "curvature_violations")


def mission_row(r: dict) -> dict:
    """One mission's figures: what it is, then its refusal, its flight's error or its flight's figures."""
    keys = ("index", "file", "seed", "path_type", "size_m", "n", "airframes", "wind_mps", "graph", "offsets",
            "towers", "starts", "field_gains", "refused", "error")
    row = {k: r.get(k) for k in keys}
    f = r.get("flight")
    if f:
        for k in ("min_separation_m", "min_obstacle_clearance_m", "path_error_p95_m", "path_error_free_p95_m",
                  "path_error_free_max_m", "coordination_error_max", "coordination_error_max_m",
                  "avoidance_active_frac", "episodes", "wall_s"):
            row[k] = f.get(k)
        row["violations"] = {k.removesuffix("_violations"): f[k] for k in VIOLATIONS}
    if "sitl" in r:
        row["sitl"] = r["sitl"]
    for k in ("attempts", "lost"):          # sim.engine: a task run again after its process died, or lost
        if r.get(k):
            row[k] = r[k]
    return row


def _violations(r: dict) -> int:
    f = r.get("flight") or {}
    return int(sum(f.get(k, 0) for k in VIOLATIONS))


def _relative_error(r: dict) -> float:
    f = r.get("flight") or {}
    p95 = f.get("path_error_free_p95_m")
    return -1.0 if p95 is None else p95 / max(r.get("size_m") or 1.0, 1.0)


def worst(rows: list[dict], count: int) -> list[dict]:
    """Flown missions ranked by violations, then by the free path-error p95 relative to the path's size."""
    flown = [r for r in rows if r.get("flight")]
    ranked = sorted(flown, key=lambda r: (-_violations(r), -_relative_error(r), r["index"]))[:count]
    return [{"file": r["file"], "index": r["index"], "violations": _violations(r),
             "path_error_free_p95_m": r["flight"]["path_error_free_p95_m"], "size_m": r.get("size_m"),
             "what": what_happened(r)} for r in ranked]


def what_happened(r: dict) -> str:
    f = r["flight"]
    parts = [f"{r['n']} x {'/'.join(r['airframes'])} on a {r['size_m']:.0f} m {r['path_type']}, {r['graph']} graph, "
             f"{r['offsets']} offsets, {r['towers']} towers, wind {r['wind_mps']:g} m/s"
             + (", loiter gains" if r.get("field_gains") else ", default gains")]
    for k in VIOLATIONS:
        if f[k]:
            parts.append(f"{f[k]} {k.replace('_', ' ')}")
    if f.get("min_separation_m") is not None:
        parts.append(f"min separation {f['min_separation_m']:.1f} m")
    if f.get("min_obstacle_clearance_m") is not None:
        parts.append(f"min tower clearance {f['min_obstacle_clearance_m']:.1f} m")
    if f.get("path_error_free_p95_m") is not None:
        parts.append(f"free path error p95 {f['path_error_free_p95_m']:.1f} m")
    if f.get("coordination_error_max_m") is not None:
        parts.append(f"coordination max {f['coordination_error_max_m']:.1f} m")
    return "; ".join(parts)


def plot_worst(out: FsPath, worst_rows: list[dict], duration_s: float, seed: int) -> None:
    """Fly the worst missions again (the flights are deterministic) with their trajectory plots."""
    from dscvf_gcs.mission import load_plan
    from sim.campaign.flight import fly
    for w in worst_rows:
        try:
            w["plots"] = fly(load_plan(out / "missions" / w["file"]), duration_s, seed, plot_dir=out / "plots")["plots"]
        except Exception as exc:
            w["plots"], w["plot_error"] = [], f"{type(exc).__name__}: {exc}".splitlines()[0]


def _values(rows, key):
    return np.array([r["flight"][key] for r in rows if r.get("flight") and r["flight"].get(key) is not None], float)


def _pct_row(name: str, x: np.ndarray) -> str:
    if x.size == 0:
        return f"| {name} | 0 |" + " – |" * len(PERCENTILES)
    return f"| {name} | {x.size} |" + "".join(f" {np.percentile(x, p):.3g} |" for p in PERCENTILES)


def _size_name(lo: float, hi: float) -> str:
    return f"< {hi:g} m" if lo == 0 else (f">= {lo:g} m" if math.isinf(hi) else f"{lo:g}–{hi:g} m")


def write_report(out: FsPath, campaign: dict, rows: list[dict]) -> None:
    flown = [r for r in rows if r.get("flight")]
    plots = out / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    lines = [f"# Campaign: seed {campaign['seed']}, {campaign['count']} missions", "",
             f"Model `{campaign['model']}`, {campaign['duration_s']:g} s of flight each (statistics after the settle "
             f"time, at most half-way). Engine `{campaign['engine']}`.", "",
             "| missions | accepted | refused | flown | flight errors |", "|---|---|---|---|---|",
             f"| {campaign['count']} | {campaign['accepted']} | {campaign['refused']} | {campaign['flown']} | "
             f"{campaign['errors']} |", "",
             "| violations | total | missions with any |", "|---|---|---|"]
    for k in VIOLATIONS:
        lines.append(f"| {k.removesuffix('_violations')} | {campaign[k]['total']} | {campaign[k]['missions']} |")
    head = "| figure | missions |" + "".join(f" p{p} |" for p in PERCENTILES)
    rule = "|---|---|" + "---|" * len(PERCENTILES)
    lines += ["", "## Distributions over the flown missions", "", head, rule]
    for name, key in (("free path error p95 (m)", "path_error_free_p95_m"),
                      ("path error p95 (m)", "path_error_p95_m"),
                      ("coordination max (m along the path)", "coordination_error_max_m"),
                      ("coordination max (w)", "coordination_error_max"),
                      ("min separation (m)", "min_separation_m"),
                      ("min tower clearance (m)", "min_obstacle_clearance_m")):
        lines.append(_pct_row(name, _values(flown, key)))
    lines += ["", "### Free path error p95 (m) by path type and size", "", head, rule]
    for t in sorted({r["path_type"] for r in flown}):
        for lo, hi in SIZE_BUCKETS_M:
            sel = [r for r in flown if r["path_type"] == t and lo <= (r.get("size_m") or 0) < hi]
            lines.append(_pct_row(f"{t} {_size_name(lo, hi)}", _values(sel, "path_error_free_p95_m")))
    lines += ["", "### Coordination max (m along the path) by path type and size", "", head, rule]
    for t in sorted({r["path_type"] for r in flown}):
        for lo, hi in SIZE_BUCKETS_M:
            sel = [r for r in flown if r["path_type"] == t and lo <= (r.get("size_m") or 0) < hi]
            lines.append(_pct_row(f"{t} {_size_name(lo, hi)}", _values(sel, "coordination_error_max_m")))
    lines += ["", "### Missions with violations, by kind of mission", "",
              "| kind | flown | with violations |", "|---|---|---|"]
    for label, key in (("path type", "path_type"), ("graph", "graph"), ("offsets", "offsets"), ("starts", "starts")):
        for value in sorted({str(r.get(key)) for r in flown if key in r}):
            sel = [r for r in flown if str(r.get(key)) == value]
            lines.append(f"| {label} {value} | {len(sel)} | {sum(_violations(r) > 0 for r in sel)} |")
    for label, pick in (("gains default", lambda r: not r.get("field_gains")),
                        ("gains loiter", lambda r: bool(r.get("field_gains"))),
                        ("one airframe", lambda r: len(r.get("airframes", [])) == 1),
                        ("mixed airframes", lambda r: len(r.get("airframes", [])) > 1)):
        sel = [r for r in flown if pick(r)]
        lines.append(f"| {label} | {len(sel)} | {sum(_violations(r) > 0 for r in sel)} |")
    for lo, hi in ((0, 1), (1, 2), (2, 4)):
        sel = [r for r in flown if lo <= r["towers"] < hi]
        lines.append(f"| towers {lo if hi - lo == 1 else f'{lo}-{hi - 1}'} | {len(sel)} | "
                     f"{sum(_violations(r) > 0 for r in sel)} |")
    lines += ["", "![free path error p95](plots/path_error_free_p95.png)",
              "![coordination max](plots/coordination_max.png)", "", "## Worst missions", ""]
    for w in campaign.get("worst", []):
        lines.append(f"- `missions/{w['file']}`: {w['what']}")
        lines += [f"  ![{w['file']}](plots/{p})" for p in w.get("plots", [])]
    refused = Counter(re.sub(r"\[\d+\]", "[i]", r["refused"].split(":")[0]) for r in rows if r.get("refused"))
    lines += ["", "## Refusals by field", "", "| field | missions |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in refused.most_common()]
    errors = [r for r in rows if r.get("error")]
    if errors:
        lines += ["", "## Flight errors", ""] + [f"- `missions/{r['file']}`: {r['error']}" for r in errors]
    if campaign.get("sitl"):
        lines += ["", "## JSBSim rig flights", ""] + [f"- `missions/{s['file']}`: {s}" for s in campaign["sitl"]]
    _histograms(plots, flown)
    (out / "report.md").write_text("\n".join(lines) + "\n")


def _histograms(plots: FsPath, flown: list[dict]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    for name, key, xlabel in (("path_error_free_p95", "path_error_free_p95_m", "free path error p95 (m)"),
                              ("coordination_max", "coordination_error_max_m", "coordination max (m along the path)")):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for t in sorted({r["path_type"] for r in flown}):
            x = _values([r for r in flown if r["path_type"] == t], key)
            x = x[x > 0]
            if x.size:
                ax.hist(x, bins=np.logspace(math.log10(max(x.min(), 1e-3)), math.log10(x.max() * 1.01 + 1e-9), 30),
                        histtype="step", label=t)
        ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("missions")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(plots / f"{name}.png", dpi=100)
        plt.close(fig)
