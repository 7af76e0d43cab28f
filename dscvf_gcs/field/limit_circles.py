"""Limit circles and their clearances (DSCVF.md section 2, paper eqs. 9-12).

c± = ξ ± ρ·n with n = (−sin θ, cos θ): + is the left circle (full left turn), − the right one.
δ± = | ‖o − c±‖ − ρ | − r_Q (R4): the closest a full turn comes to the repulsive disc's edge (negative: it hits).
Units are whatever the caller uses (the field passes normalised ones).
"""
from __future__ import annotations

import numpy as np


def limit_circles(pos: np.ndarray, course: np.ndarray, radius: np.ndarray):
    """Centres (c_plus, c_minus), each (..., 2), of the left and right turning circles of radius ρ."""
    pos = np.asarray(pos, dtype=float)
    course = np.asarray(course, dtype=float)
    radius = np.asarray(radius, dtype=float)
    normal = np.stack([-np.sin(course), np.cos(course)], axis=-1)
    offset = radius[..., None] * normal
    return pos + offset, pos - offset


def limit_circle_clearance(pos, course, radius, center, repulsive_radius):
    """(δ+, δ−) of the limit circles against discs (center, repulsive_radius); all inputs broadcast."""
    c_plus, c_minus = limit_circles(pos, course, radius)
    center = np.asarray(center, dtype=float)
    radius = np.asarray(radius, dtype=float)
    d_plus = np.hypot(center[..., 0] - c_plus[..., 0], center[..., 1] - c_plus[..., 1])
    d_minus = np.hypot(center[..., 0] - c_minus[..., 0], center[..., 1] - c_minus[..., 1])
    return np.abs(d_plus - radius) - repulsive_radius, np.abs(d_minus - radius) - repulsive_radius
