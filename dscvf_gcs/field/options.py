"""Field options (DSCVF.md sections 1-5). Defaults are the paper's Fig. 4 values.

Every gain, radius and level here is in normalised units (positions divided by ``length_scale_m``, R2), except
``length_scale_m``, ``sensing_range_m`` and ``gamma_margin_m`` (metres), ``wdot_max`` (w units per second),
``w_substep_s`` (seconds) and ``trigger_horizon_turns`` (turns). Options beyond DSCVF.md, all off by default (the
paper's behaviour, bit for bit): ``trigger="relative"`` (sensed discs are judged by their relative motion,
encounter.py), ``gamma_margin_m`` (a radial margin outside Q for the adaptive γ and its trigger, reactive.py; metres,
because what it absorbs — the autopilot's lag and tracking error — is a distance that does not scale with the path
size ℓ), ``gamma="reachable"`` (a tower's level latched at the circle the trigger certified, Q + margin, as a floor;
reactive.py), ``w_episode="abreast"`` (during an episode w follows the robot's progress along its path instead of
stalling; dscvf.py step 8), ``guard="towers"`` (the turn command keeps a full turn clear of every tower within reach;
guard.py) and a finite ``w_substep_s`` (a long step integrates w in sub-steps; dscvf.py step 10).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

GAMMA_MODES = ("adaptive", "adaptive-unlatched", "reachable")
REACTIVE_MODES = ("default", "literal")
BUMP_MODES = ("constant", "smooth")
LAW_MODES = ("paper", "feedforward")
AVOIDANCE_MODES = ("paper", "symmetric", "off")
TRIGGER_MODES = ("static", "relative")
W_EPISODE_MODES = ("paper", "abreast")
GUARD_MODES = ("off", "towers", "aircraft", "towers+aircraft")


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"FieldOptions.{name}={value!r} is unknown; use one of {', '.join(choices)}")


def _check_positive(name: str, value, allow_zero: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) or (
        name in ("sensing_range_m", "w_substep_s") and value == math.inf)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"FieldOptions.{name} must be a finite number {bound}, got {value!r}")


@dataclass(frozen=True)
class FieldOptions:
    length_scale_m: float = 1.0          # ℓ (R2)
    k1: float = 1.0                      # path gains (eqs. 4-8)
    k2: float = 1.0
    k_c: float = 10.0                    # coordination gain
    k_r: float = 1.0                     # reactive gain (eq. 13)
    k_s: float = 1.0                     # r_Q = k_s*r_j + r_c (R3); robots: r_Q = k_s*(r_ci + r_cj)
    k_theta: float = 100.0               # heading gain (section 5)
    gamma: str | float = "adaptive"      # "adaptive" (latched, R5) | "adaptive-unlatched" | "reachable" | fixed level
    reactive: str = "default"            # "default" (φ-γ, R7) | "literal" (printed eq. 13)
    bump: str = "constant"               # "constant" (a, b; R9) | "smooth" (Yao TAC 2022)
    bump_a: float = 0.1
    bump_b: float = 0.9
    bump_smooth_l: float = 0.1
    law: str = "paper"                   # "paper" | "feedforward"
    avoidance: str = "paper"             # "paper" | "symmetric" | "off" (section 4)
    sensing_range_m: float = float("inf")
    wdot_max: float = 10.0               # |ẇ| clamp (R11), w units per second
    exit_margin: float = 0.2             # R6: episode ends beyond (1 + exit_margin)·√(γ_j + r_Q²) from o_j
    degenerate_eps: float = 1e-6         # ‖𝔛_12‖ below this is a degenerate direction
    trigger: str = "static"              # "static" (R4, the paper's) | "relative" (moving discs, encounter.py)
    trigger_horizon_turns: float = 0.5   # `relative`: look-ahead as a fraction of a full turn (T = 2π·this/ū)
    gamma_margin_m: float = 0.0          # adaptive γ: keep the latched level ≥ the circle r_Q + margin (reactive.py)
    w_episode: str = "paper"             # ẇ during an episode: "paper" (R10: the reactive field's w-component is 0)
                                         # | "abreast" (w follows the robot's progress along its path, step 8)
    guard: str = "off"                   # "off" | "towers" (u keeps a full turn clear of the towers in reach, guard.py)
                                         # | "aircraft" (pairs of commanded robots keep a certificate, separation.py)
                                         # | "towers+aircraft" (both)
    separation_lag_s: float = 0.0        # `aircraft` guard: sensing latency + roll-in lag in its margin (separation.py)
    separation_in_file: bool = False     # `aircraft` guard: pairs of one side and one ū by ‖Δc‖ − ‖Δr‖ (DSCVF.md 8.7)
    tower_lag_s: float = 0.0             # `towers` guard: each tower's repulsive radius grows by v·this (DSCVF.md 8.4)
    w_substep_s: float = float("inf")    # step 10: a longer dt integrates w in sub-steps of at most this (seconds)

    def __post_init__(self):
        for name in ("length_scale_m", "k_theta", "wdot_max", "degenerate_eps", "bump_smooth_l", "sensing_range_m",
                     "w_substep_s"):
            _check_positive(name, getattr(self, name))
        for name in ("k1", "k2", "k_c", "k_r", "k_s", "bump_a", "bump_b", "exit_margin",
                     "gamma_margin_m", "separation_lag_s", "tower_lag_s"):
            _check_positive(name, getattr(self, name), allow_zero=True)
        if isinstance(self.gamma, str):
            if self.gamma not in GAMMA_MODES:
                raise ValueError(f"FieldOptions.gamma={self.gamma!r} is unknown; use 'adaptive', "
                                 "'adaptive-unlatched', 'reachable' or a number >= 0 (a fixed level)")
        elif isinstance(self.gamma, bool) or not isinstance(self.gamma, (int, float)) or not (
                math.isfinite(self.gamma) and self.gamma >= 0):
            raise ValueError(f"FieldOptions.gamma={self.gamma!r}: use 'adaptive', 'adaptive-unlatched', "
                             "'reachable' or a finite number >= 0 (a fixed level in normalised units)")
        _check_choice("reactive", self.reactive, REACTIVE_MODES)
        _check_choice("bump", self.bump, BUMP_MODES)
        _check_choice("law", self.law, LAW_MODES)
        _check_choice("avoidance", self.avoidance, AVOIDANCE_MODES)
        _check_choice("trigger", self.trigger, TRIGGER_MODES)
        _check_choice("w_episode", self.w_episode, W_EPISODE_MODES)
        _check_choice("guard", self.guard, GUARD_MODES)
        _check_positive("trigger_horizon_turns", self.trigger_horizon_turns)
        if self.trigger_horizon_turns > 1.0:
            raise ValueError(f"FieldOptions.trigger_horizon_turns={self.trigger_horizon_turns!r} is beyond one full "
                             "turn (the turn would come back through its start); use a value in (0, 1]")
        if self.gamma_margin_m > 0 and not isinstance(self.gamma, str):
            raise ValueError(f"FieldOptions.gamma_margin_m={self.gamma_margin_m!r} applies to the adaptive γ only; "
                             f"with a fixed gamma={self.gamma!r} the level is already set: use gamma_margin_m=0 or an "
                             "adaptive gamma")

    @property
    def gamma_fixed(self) -> float | None:
        """The fixed level γ, or None for the adaptive modes."""
        return None if isinstance(self.gamma, str) else float(self.gamma)
