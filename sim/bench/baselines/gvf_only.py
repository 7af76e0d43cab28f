"""Cooperative GVF with no avoidance (BENCHMARKS.md baselines): X_P only (DSCVF.md section 1), the paper heading law
clipped at ū (section 5). Best case for path and coordination errors, worst case for safety."""
from __future__ import annotations

from .common import BaselineMemory, clip_turn, commands, cooperative, course_demand


def gvf_only_step(paths, robots, memory, obstacles, sensed, coordination, options, dt_s):
    mem = BaselineMemory.adopt(memory)
    coop = cooperative(paths, robots, mem.w, coordination, options)
    demand = course_demand(coop.course_cmd_rad, robots.course_rad, options.k_theta)
    u, saturated = clip_turn(demand, robots.turn_limit_rps)
    cmd = commands(coop.course_cmd_rad, u, saturated, coop, coop.wdot)
    return cmd, BaselineMemory(mem.w + coop.wdot * dt_s, demand, mem.state)
