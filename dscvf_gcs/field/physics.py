"""Fixed-wing turn physics shared by every room (DSCVF.md "Frames", R1): g, the turn-rate limit ū and the turning
radius ρ of a coordinated turn at the bank limit. Vectorised; no I/O."""
from __future__ import annotations

import numpy as np

G_MPS2 = 9.80665


def turn_rate_limit_rps(roll_limit_deg, ground_speed_max_mps):
    """ū = g·tan φ_max / V_ground,max (R1)."""
    v = np.maximum(np.asarray(ground_speed_max_mps, dtype=float), 1e-3)
    return G_MPS2 * np.tan(np.radians(roll_limit_deg)) / v


def turn_radius_m(roll_limit_deg, ground_speed_max_mps):
    """ρ = V_ground,max² / (g·tan φ_max) (R1)."""
    return np.asarray(ground_speed_max_mps, dtype=float) ** 2 / (G_MPS2 * np.tan(np.radians(roll_limit_deg)))
