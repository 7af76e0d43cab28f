"""Random-mission campaign: write N missions the way users write them, validate each, fly the accepted ones.

    python -m sim.campaign --count 1000 --seed 1 --out runs/campaign [--workers K] [--engine local|ray]
                           [--sitl M] [--duration S]

Writes DIR/missions/*.yaml (each one `dscvf-gcs validate` reads), DIR/campaign.json (totals and one row per mission)
and DIR/report.md with its figures (DIR/plots/). One sim.engine task per flight, model and rig flights alike (a local
process pool or Ray tasks; a task whose process died is run again). campaign.json is rewritten with the finished rows
as they come, `complete: false` until the end and after an interrupt. The same seed writes byte-identical missions
and the same campaign.json apart from its timing fields (`*wall_s`, `started_utc`) and `attempts`.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path as FsPath

from sim.campaign import report, runner, sitl
from sim.campaign.generate import write_missions

DEFAULT_DURATION_S = 120.0
WORST_PLOTTED = 5
PROGRESS_EVERY = 50
WRITE_EVERY_S = 2.0      # campaign.json is rewritten with the finished rows at most this often (and at the end)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim.campaign", description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, required=True, help="missions to write and fly")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (same seed: same missions and results)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="parallel flights (default: CPU count)")
    p.add_argument("--engine", choices=("local", "ray"), default="local", help="local process pool or Ray tasks")
    p.add_argument("--sitl", type=int, default=0, metavar="M", help="also fly M accepted missions on the JSBSim rig")
    p.add_argument("--duration", type=float, default=DEFAULT_DURATION_S, metavar="S", help="flight seconds each")
    p.add_argument("--no-report", action="store_true", help="campaign.json only (no report.md, no plots)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.count < 1 or args.duration <= 0 or args.workers < 1 or args.sitl < 0:
        print("error: --count and --workers must be >= 1, --duration > 0 and --sitl >= 0. Fix: e.g. --count 100 "
              "--duration 120", file=sys.stderr)
        return 2
    out = FsPath(args.out)
    t0 = time.time()
    files = write_missions(args.seed, args.count, out / "missions")
    jobs = [(k, str(f.resolve()), args.seed, args.duration) for k, f in enumerate(files)]   # Ray: any cwd
    rows: list[dict] = []
    written = time.time()
    try:
        for row in runner.run_engine(jobs, args.engine, args.workers):
            rows.append(row)
            if len(rows) % PROGRESS_EVERY == 0 or len(rows) == len(jobs):
                print(f"campaign: {len(rows)}/{len(jobs)} missions, {time.time() - t0:.0f} s", file=sys.stderr)
            if time.time() - written >= WRITE_EVERY_S or len(rows) == len(jobs):
                write_json(out, campaign_dict(args, rows, t0, complete=False))
                written = time.time()
        rows.sort(key=lambda r: r["index"])
        if args.sitl:
            fly_sitl_leg(args, out, rows)
    except KeyboardInterrupt:                       # keep what has finished: campaign.json with complete: false
        write_json(out, campaign_dict(args, rows, t0, complete=False))
        print(f"campaign: interrupted; {out / 'campaign.json'} holds the {len(rows)} finished missions "
              "(the same --seed flies the same missions again)", file=sys.stderr)
        return 130
    campaign = campaign_dict(args, rows, t0, complete=True)
    if not args.no_report:
        campaign["worst"] = report.worst(rows, WORST_PLOTTED)
        report.plot_worst(out, campaign["worst"], args.duration, args.seed)
        report.write_report(out, campaign, rows)
    write_json(out, campaign)
    print(f"wrote {out / 'campaign.json'}: {campaign['accepted']} accepted, {campaign['refused']} refused, "
          f"{campaign['errors']} flight errors; missions with separation / obstacle / curvature violations "
          f"{campaign['separation_violations']['missions']} / {campaign['obstacle_violations']['missions']} / "
          f"{campaign['curvature_violations']['missions']}", file=sys.stderr)
    return 0


def fly_sitl_leg(args, out: FsPath, rows: list[dict]) -> None:
    """The rig flights, one sim.engine task each (spread over the workers like the model flights)."""
    from sim import engine
    chosen = {row["index"]: row for row in sitl.choose(rows, args.sitl, args.seed)}
    out = out.resolve()                         # a Ray worker runs in a folder of its own
    jobs = {index: (str(out / "missions" / row["file"]), str(out / "sitl" / FsPath(row["file"]).stem),
                    args.duration) for index, row in chosen.items()}
    for index, outcome in engine.run(sitl.fly_sitl, jobs, args.engine, args.workers):
        print(f"campaign: rig flight of {chosen[index]['file']} finished", file=sys.stderr)
        chosen[index]["sitl"] = outcome.value if isinstance(outcome, engine.Done) else {"error": outcome.error}


def campaign_dict(args, rows: list[dict], t0: float, complete: bool) -> dict:
    rows = sorted(rows, key=lambda r: r["index"])
    flown = [r for r in rows if r.get("flight")]

    def total(key):
        values = [r["flight"][key] for r in flown]
        return {"total": int(sum(values)), "missions": int(sum(v > 0 for v in values))}

    return {
        "count": args.count, "seed": args.seed, "duration_s": args.duration, "engine": args.engine,
        "model": flown[0]["flight"]["model"] if flown else None, "complete": complete,
        "done": len(rows),
        "accepted": sum(r.get("refused") is None for r in rows),
        "refused": sum(r.get("refused") is not None for r in rows),
        "flown": len(flown),
        "errors": sum(bool(r.get("error")) for r in rows),
        "lost": sum(bool(r.get("lost")) for r in rows),
        "separation_violations": total("separation_violations"),
        "obstacle_violations": total("obstacle_violations"),
        "curvature_violations": total("curvature_violations"),
        "sitl": [{"file": r["file"], **r["sitl"]} for r in rows if "sitl" in r],
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
        "wall_s": time.time() - t0,
        "missions": [report.mission_row(r) for r in rows],
    }


def write_json(out: FsPath, campaign: dict) -> None:
    from sim.kinematic import json_safe
    tmp = out / "campaign.json.tmp"
    tmp.write_text(json.dumps(json_safe(campaign), indent=1, allow_nan=False))
    tmp.replace(out / "campaign.json")


if __name__ == "__main__":
    sys.exit(main())
