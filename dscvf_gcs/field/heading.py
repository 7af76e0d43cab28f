"""Heading laws (DSCVF.md section 5, R12). |u| ≤ ū by construction (saturation).

- θ_d = atan2(𝔛_2, 𝔛_1); the error is wrapped to (−π, π].
- `paper`: u = Sat(k_θ·wrap(θ_d − θ)).
- `feedforward` (Yao TRO 2021): u = Sat(θ̇_d + k_θ·sin(θ_d − θ)); θ̇_d is supplied by the caller (finite
  differences of θ_d along the measured motion, zeroed at a bump switch).
"""
from __future__ import annotations

import numpy as np


def wrap_angle(angle_rad: np.ndarray) -> np.ndarray:
    """Wrap to (−π, π]."""
    wrapped = np.mod(np.asarray(angle_rad, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def saturate(u_raw: np.ndarray, turn_limit_rps: np.ndarray):
    """(u, saturated) with u clipped to [−ū, ū]."""
    u = np.clip(u_raw, -turn_limit_rps, turn_limit_rps)
    return u, np.abs(u_raw) > turn_limit_rps


def paper_law(course_cmd_rad, course_rad, k_theta: float, turn_limit_rps):
    return saturate(k_theta * wrap_angle(course_cmd_rad - course_rad), turn_limit_rps)


def feedforward_law(course_cmd_rad, course_rate_cmd_rps, course_rad, k_theta: float, turn_limit_rps):
    return saturate(course_rate_cmd_rps + k_theta * np.sin(course_cmd_rad - course_rad), turn_limit_rps)
