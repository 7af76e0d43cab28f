"""Reproduction of the paper's Fig. 4 and Fig. 5 (DSCVF.md section 6) with the kinematic simulator.

    python -m sim.bench.reproduce --out DIR [--duration S] [--only fig4|fig5]

Fig. 4 (missions/paper_circle.yaml): (a) adaptive γ, (b) γ ≡ 1, (c) γ ≡ 2 trajectories with the boundaries Q and R;
(d) γ_i(t); (e) √(φ1² + φ2²); (f) w_i − w_j − Δ_ij on all pairs — one PNG. Fig. 5 (missions/paper_lissajous.yaml,
two obstacles, inter-robot avoidance on): the same six panels. Every variant, including the literal readings
(`reactive: literal`, `gamma: adaptive-unlatched`), goes into one metrics table (printed, metrics.json, metrics.md).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path as FsPath

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sim import kinematic  # noqa: E402
from sim.kinematic import plots  # noqa: E402

MISSIONS_DIR = FsPath(__file__).resolve().parents[2] / "missions"

# name -> CLI-style overrides of the mission's field options
VARIANTS = {
    "adaptive": {"gamma": "adaptive"},
    "gamma=1": {"gamma": "1"},
    "gamma=2": {"gamma": "2"},
    "literal-eq13": {"gamma": "adaptive", "reactive": "literal"},
    "adaptive-unlatched": {"gamma": "adaptive-unlatched"},
}
FIGURES = {"fig4": "paper_circle.yaml", "fig5": "paper_lissajous.yaml"}
# Fig. 5 has inter-robot avoidance on: also the symmetric rule (DSCVF.md section 4: benchmark both).
EXTRA_VARIANTS = {"fig5": {"symmetric-avoidance": {"gamma": "adaptive", "avoidance": "symmetric"}}}


def variants_for(fig_name: str) -> dict:
    return {**VARIANTS, **EXTRA_VARIANTS.get(fig_name, {})}

COLUMNS = [  # (header, function of a summary)
    ("variant", lambda s: s["variant"]),
    ("Q entries", lambda s: s["fleet"]["repulsive_disc_entries"]),
    ("min margin to Q (m)", lambda s: s["fleet"]["min_repulsive_margin_m"]),
    ("min obst. clearance (m)", lambda s: s["fleet"]["min_obstacle_clearance_m"]),
    ("min separation (m)", lambda s: s["fleet"]["min_separation_m"]),
    ("detour ratio", lambda s: s["fleet"]["detour_ratio"]),
    ("max |u|/ū", lambda s: max(a["max_turn_rate_cmd_dps"] / a["turn_rate_limit_dps"] for a in s["aircraft"])),
    ("curv. viol.", lambda s: s["fleet"]["curvature_violations"]),
    ("sat. frac", lambda s: s["fleet"]["saturation_frac"]),
    ("avoid frac", lambda s: s["fleet"]["avoidance_active_frac"]),
    ("episodes", lambda s: s["fleet"]["episodes"]),
    ("degenerate", lambda s: s["fleet"]["degenerate_steps"]),
    ("path err rms (m)", lambda s: s["fleet"]["path_error_m"]["rms"]),
    ("true path err max (m)", lambda s: s["fleet"]["true_path_error_m"]["max"]),
    ("coord rms (w)", lambda s: s["fleet"]["coordination_error_all_pairs"]["rms"]),
    ("coord quiet max (w)", lambda s: s["fleet"]["coordination_error_quiet_all_pairs"]["max"]),
    ("coord final max (w)", lambda s: s["fleet"]["coordination_error_final_all_pairs_max"]),
]


def run_variants(mission_file, variants, duration_s=None, dt_s=None, out_dir=None, progress=False,
                 variant_plots=True):
    """Run each variant of one mission; returns {name: (RunResult, summary)}."""
    results = {}
    for name, overrides in variants.items():
        sc = kinematic.scenario_from_mission(mission_file, dt_s=dt_s, duration_s=duration_s, **overrides)
        if progress:
            print(f"{FsPath(mission_file).stem} / {name}: {sc.duration_s:g} s at dt {sc.dt_s:g} s",
                  file=sys.stderr)
        result = kinematic.run(sc)
        if out_dir is not None:
            summary = kinematic.write_outputs(result, FsPath(out_dir) / name, plots=variant_plots)
        else:
            summary = kinematic.summarize(result)
        summary["variant"] = name
        results[name] = (result, summary)
    return results


def figure(results, title, out_png):
    """Six panels: trajectories of adaptive / γ≡1 / γ≡2, then γ_i(t), path error, coordination (adaptive run)."""
    fig, axes = plt.subplots(2, 3, figsize=(16, 10))
    panels = [("adaptive", "(a) adaptive γ"), ("gamma=1", "(b) γ ≡ 1"), ("gamma=2", "(c) γ ≡ 2")]
    for ax, (name, label) in zip(axes[0], panels):
        if name in results:
            plots.draw_trajectories(ax, results[name][0], title=label)
        else:
            ax.set_axis_off()
    main = results.get("adaptive", next(iter(results.values())))[0]
    plots.draw_gamma(axes[1, 0], main, title="(d) γ_i(t), adaptive")
    plots.draw_path_error(axes[1, 1], main, title="(e) √(φ1² + φ2²), adaptive")
    plots.draw_coordination(axes[1, 2], main, title="(f) w_i − w_j − Δ_ij, all pairs, adaptive")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def _fmt(x):
    if x is None or (isinstance(x, float) and x != x):
        return "—"
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def table_markdown(rows_by_figure) -> str:
    lines = []
    for fig_name, summaries in rows_by_figure.items():
        lines.append(f"### {fig_name}\n")
        lines.append("| " + " | ".join(h for h, _ in COLUMNS) + " |")
        lines.append("|" + "---|" * len(COLUMNS))
        for s in summaries:
            lines.append("| " + " | ".join(_fmt(f(s)) for _, f in COLUMNS) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m sim.bench.reproduce", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output folder for fig4.png, fig5.png, metrics.json/.md")
    p.add_argument("--duration", type=float, help="override the missions' durations (s)")
    p.add_argument("--dt", type=float, help="override the step (s); default min(0.2/k_theta, 0.02)")
    p.add_argument("--only", choices=sorted(FIGURES), help="render one figure only")
    p.add_argument("--no-variant-plots", action="store_true", help="skip each variant's own plots/*.png")
    p.add_argument("--missions-dir", default=str(MISSIONS_DIR), help="where paper_*.yaml live")
    args = p.parse_args(argv)
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows_by_figure = {}
    for fig_name, mission in FIGURES.items():
        if args.only and fig_name != args.only:
            continue
        mission_file = FsPath(args.missions_dir) / mission
        results = run_variants(mission_file, variants_for(fig_name), duration_s=args.duration, dt_s=args.dt,
                               out_dir=out / fig_name, progress=True,
                               variant_plots=not args.no_variant_plots)
        figure(results, f"{fig_name}: {mission}", out / f"{fig_name}.png")
        rows_by_figure[fig_name] = [s for _, s in results.values()]
    md = table_markdown(rows_by_figure)
    print(md)
    (out / "metrics.md").write_text(md)
    table = {fig: [{h: f(s) for h, f in COLUMNS} for s in rows] for fig, rows in rows_by_figure.items()}
    (out / "metrics.json").write_text(json.dumps(kinematic.json_safe(table), indent=2, allow_nan=False))
    print(f"wrote {out}/fig4.png, fig5.png, metrics.md, metrics.json", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
