"""The kinematic fleet simulator (simulator.py) with its run statistics (metrics.py) and plots (plots.py).

    python -m sim.kinematic --mission missions/paper_circle.yaml --out runs/x [--gamma 2] [--no-plots]

The simulator's API is re-exported here (`from sim.kinematic import arc_step, run, summarize, Scenario`). Nothing here
loads the mission package (scenario_from_mission imports it when called) or matplotlib (plots.py, when plotting).
"""
from sim.kinematic.simulator import (
    ALL_PAIRS_MAX_N,
    MAX_RECORDED_VALUES,
    QUIET_S,
    PathEval,
    RunResult,
    Scenario,
    apply_overrides,
    arc_step,
    build_parser,
    default_dt_s,
    json_safe,
    main,
    parse_gamma,
    run,
    scenario_from_mission,
    scenario_from_plan,
    summarize,
    write_outputs,
)

__all__ = ["ALL_PAIRS_MAX_N", "MAX_RECORDED_VALUES", "QUIET_S", "PathEval", "RunResult", "Scenario", "apply_overrides",
           "arc_step", "build_parser", "default_dt_s", "json_safe", "main", "parse_gamma", "run",
           "scenario_from_mission", "scenario_from_plan", "summarize", "write_outputs"]
