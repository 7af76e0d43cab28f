"""Composite field (DSCVF.md R10) and the degenerate-direction fallback.

𝔛_i = (Π_j ⊔_Qj)·X̂_P + Σ_j ⊓_Rj·[X̂_Rj, 0] over robot i's active episodes (inactive pairs have ⊔ = 1, ⊓ = 0).
Per-robot products and sums over flat pair arrays use np.bincount (no loop over pairs).
Degenerate: ‖𝔛_12‖ < ε → hold the current course and turn at full rate toward the side whose limit circle has the
larger clearance δ (left on a tie or with no active disc).
"""
from __future__ import annotations

import numpy as np


def unit_rows(x: np.ndarray, eps: float = 1e-300) -> np.ndarray:
    norm = np.sqrt(np.sum(x * x, axis=1))
    return x / np.maximum(norm, eps)[:, None]


def composite(xp_hat: np.ndarray, robot: np.ndarray, cup: np.ndarray, cap: np.ndarray, xr_hat: np.ndarray):
    """𝔛 (N, 3) from the unit cooperative field and the active pairs' bumps and unit reactive fields."""
    n = len(xp_hat)
    zeros = np.bincount(robot, weights=(cup <= 0.0).astype(float), minlength=n)
    log_sum = np.bincount(robot, weights=np.log(np.where(cup > 0.0, cup, 1.0)), minlength=n)
    cup_prod = np.where(zeros > 0, 0.0, np.exp(log_sum))
    x = cup_prod[:, None] * xp_hat
    x[:, 0] += np.bincount(robot, weights=cap * xr_hat[:, 0], minlength=n)
    x[:, 1] += np.bincount(robot, weights=cap * xr_hat[:, 1], minlength=n)
    return x


def degenerate_turn_sign(n: int, robot: np.ndarray, delta_plus: np.ndarray, delta_minus: np.ndarray):
    """+1 (turn left) where the left limit circle has the larger worst-case clearance, else −1."""
    worst_plus = np.full(n, np.inf)
    worst_minus = np.full(n, np.inf)
    np.minimum.at(worst_plus, robot, delta_plus)
    np.minimum.at(worst_minus, robot, delta_minus)
    return np.where(worst_plus >= worst_minus, 1.0, -1.0)
