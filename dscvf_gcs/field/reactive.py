"""Reactive field around one disc, its level γ, side s and bumps (DSCVF.md sections 2-3, paper eqs. 9-15).

All quantities are per (robot, disc) pair, vectorised over flat pair arrays, normalised units.
- φ_j(ξ) = ‖ξ − o_j‖² − r_Q², ∇φ_j = 2(ξ − o_j).
- X_Rj = s_j·E∇φ_j − k_r·(φ_j − γ_j)·∇φ_j (R7, `default`); `literal` uses φ_j in the second term (printed eq. 13).
- γ (R5): `adaptive` latches φ_j(ξ_i) at the episode start; `adaptive-unlatched` re-evaluates it every step;
  a number is a fixed level. γ is never below 0, so R_j always contains Q_j (a start inside Q pushes out).
- γ margin (option `gamma_margin_m`, here m = gamma_margin_m/ℓ, adaptive γ only; DSCVF.md section 8.2): the trigger (R4)
  fires when a full turn just grazes Q, so the latched level through the robot is flown at ~zero clearance (Fig. 4:
  +0.12 mm) and any lag of a real autopilot cuts into Q. With m > 0 the trigger is evaluated against the disc r_Q + m
  (it fires earlier, when the full turn grazes the bigger circle) and the latched level is floored at that circle,
  γ_j ≥ (r_Q + m)² − r_Q² (start_gamma): the robot is held at least m outside Q, not on it. m = 0 is the paper's.
- `reachable` (DSCVF.md section 8.3; static obstacles only, sensed discs keep `adaptive`): while a tower episode is
  its robot's only one, it is flown at that circle, γ = (r_Q + m)² − r_Q², whatever the level through the robot,
  and that level is a floor: the radial term only pushes out below it, k·min(φ − γ, 0). The trigger certifies that
  a full turn grazes r_Q + m, not the level through the robot: flying at a disc, a turn-limited robot comes no
  closer than √(d² + ρ²) − ρ once it turns at distance d, so it cannot hold the level it triggered on, dives to Q,
  and the term k_r(φ − γ)∇φ, large there, throws it out past the level. Its level exit (R6) is taken only while
  receding (dscvf.py), or it would end at the trigger, already beyond its own level. The floor is soft (the push
  grows with the depth below it), so m must cover the robot's tracking error. Its push is sized to the robot's turn
  (floor_gain): k_r·|φ − γ| ≈ 2·k_r·r·Δr reaches 1 (45° out from the circulation) at Δr = 1/(2·k_r·r) below the
  floor of radius r; the gain is capped so that this is at least ρ/2, k = min(k_r, 1/(r·ρ)) (uncapped, the push
  overshoots past the floor and out of the episode).
- While the robot has another episode too, the tower is flown at the paper's latched level (stored for every
  episode, R5) with the two-sided term: a floor pushes only below Q, and the other disc's field can drive the robot
  through it. The choice is made every step from the robot's active episodes. missions/loiter.yaml flies it
  (docs/design/decisions/gamma-reachable.md).
- Side (R8): s = 2σ(δ+ − δ−) − 1; near-ties go to the side whose limit circle has the larger clearance to the
  robot's other candidate discs, then left (s = −1, circulate clockwise, turn left).
- Bumps (R9, multi-disc reading): ⊔_j = 0 inside Q_j, `a` while episode j is active, 1 when it is not;
  ⊓_j = b while active, else 0. For one disc this is exactly DSCVF.md's composite.
  `smooth`: the zero-in/zero-out pair of Yao et al. TAC 2022 built from the smooth bumps
  f1 = exp(l/(φ − c)) (φ < c) and f2 = exp(−l/φ) (φ > 0): ⊓ = f1/(f1 + f2), ⊔ = 1 − ⊓ over the band
  0 < φ < c with c the episode's exit level, so an episode that ends on the level test switches off continuously.
- Exit level (R6 margin): the episode ends beyond ‖ξ − o‖ = (1 + exit_margin)·√(γ_j + r_Q²), i.e. at
  φ = (1 + m)²(γ_j + r_Q²) − r_Q². A relative margin on the distance keeps the hysteresis scale-free (an absolute
  margin in φ units is tiny for a big disc, and a robot overshooting its level by a fraction of ρ then ends the
  episode, turns back onto its path and re-triggers: a loop).
"""
from __future__ import annotations

import numpy as np

TIE_TOL = 1e-9   # δ+ and δ− closer than this (normalised) count as a tie (R8)


def level(pos_n: np.ndarray, center_n: np.ndarray, repulsive_n: np.ndarray):
    """φ_j(ξ) (P,) and ∇φ_j (P, 2)."""
    rel = pos_n - center_n
    phi = rel[:, 0] ** 2 + rel[:, 1] ** 2 - repulsive_n ** 2
    return phi, 2.0 * rel


def reactive_field(phi, grad, gamma, side, k_r: float, mode: str, floor_only=False) -> np.ndarray:
    """X_Rj (eq. 13 with R7), shape (P, 2). floor_only (bool or (P,), `gamma: reachable`): the level is a floor,
    the radial term only pushes out below it, min(φ − γ, 0)."""
    level_err = phi - gamma if mode == "default" else phi
    if np.any(floor_only):
        level_err = np.where(floor_only, np.minimum(level_err, 0.0), level_err)
    x = np.empty_like(grad)
    x[:, 0] = -side * grad[:, 1] - k_r * level_err * grad[:, 0]
    x[:, 1] = side * grad[:, 0] - k_r * level_err * grad[:, 1]
    return x


def floor_gain(k_r: float, gamma, repulsive_n, rho_n):
    """`reachable`: the radial gain of a floor of radius r = √(γ + r_Q²), min(k_r, 1/(r·ρ)) (normalised units)."""
    r = np.sqrt(np.maximum(gamma + repulsive_n ** 2, 1e-300))
    return np.minimum(k_r, 1.0 / np.maximum(r * rho_n, 1e-300))


def margin_level(repulsive_n, margin: float):
    """φ_j on the circle r_Q + margin: the adaptive γ's floor (0 for margin 0, i.e. Q itself)."""
    return (repulsive_n + margin) ** 2 - repulsive_n ** 2


def start_gamma(phi: np.ndarray, gamma_option, floor=0.0) -> np.ndarray:
    """γ_j at the episode start (R5); the adaptive modes (and `reachable`, which latches the same level and flies a
    lone tower episode on its floor instead) never latch below `floor` (margin_level)."""
    if isinstance(gamma_option, str):
        return np.maximum(phi, floor)
    return np.full_like(phi, float(gamma_option))


def choose_side(delta_plus, delta_minus, other_plus, other_minus) -> np.ndarray:
    """s_j (R8) with the tie rule; other_± = the limit circle's clearance to the robot's other discs."""
    side = np.where(delta_plus - delta_minus > TIE_TOL, -1.0, 1.0)
    tie = np.abs(delta_plus - delta_minus) <= TIE_TOL
    tie_side = np.where(other_minus > other_plus + TIE_TOL, 1.0, -1.0)
    return np.where(tie, tie_side, side)


def bumps_constant(phi, a: float, b: float):
    """(⊔_j, ⊓_j) for active pairs, constant option (R9)."""
    cup = np.where(phi <= 0.0, 0.0, a)
    return cup, np.full_like(phi, b)


def exit_level(gamma, repulsive_n, margin: float):
    """φ at which an episode ends on the level test (R6)."""
    return (1.0 + margin) ** 2 * (gamma + repulsive_n ** 2) - repulsive_n ** 2


def bumps_smooth(phi, gamma, repulsive_n, margin: float, l: float):  # noqa: E741  (the paper's l)
    """(⊔_j, ⊓_j) for active pairs, smooth option (Yao TAC 2022 zero-in / zero-out)."""
    top = np.maximum(exit_level(gamma, repulsive_n, margin), 1e-9)
    below = phi < top
    f1 = np.exp(np.where(below, l / np.minimum(phi - top, -1e-300), -np.inf))
    f2 = np.exp(np.where(phi > 0.0, -l / np.maximum(phi, 1e-300), -np.inf))
    cap = f1 / np.maximum(f1 + f2, 1e-300)
    cap = np.where(phi <= 0.0, 1.0, cap)
    return 1.0 - cap, cap
