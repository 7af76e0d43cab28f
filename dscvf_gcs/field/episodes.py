"""Sparse latched avoidance episodes (DSCVF.md R5, R6, R8).

An episode is one (robot, disc) pair with its latched level γ and side s. The table is three flat arrays sorted by an
integer key, so merging with this step's candidate pairs is one np.searchsorted (no loop over pairs).
Key = robot_priority·2^42 + kind·2^41 + target, kind 0 = static obstacle (target = its index), kind 1 = sensed disc
(target = its priority). Robots are keyed by priority (their identity), so the table survives reordering.

Start (not active): inside Q_j, or the trigger and approaching (∇φ_j·(cos θ, sin θ) < 0). The trigger is
δ+ ≤ δ_step and δ− ≤ δ_step for adaptive γ (δ_step = v·dt/ℓ, the distance flown before the next sample, so a
sampled trigger is never late), or φ_j ≤ γ for a fixed γ (the robot enters the fixed reactive region R_j).
End (active, outside Q_j): φ_j above the exit level (1 + m)²(γ_j + r_Q²) − r_Q² (reactive.exit_level), or
receding (∇φ_j·(cos θ, sin θ) > 0 and ∇φ_j·X_P,12 ≥ 0).
For a moving (sensed) disc, also end when X_P points away and the robot is outside its level (φ_j > γ_j): without
it, a robot whose reactive term pulls it back toward the level of a disc moving away at its own speed chases that
disc for ever (course "approaching", so the R6 receding test never fires); measured in a head-on, mixed radii.
The approaching gate on start and the receding test on end give the hysteresis (no start/stop chattering with the
default latched γ; the literal readings re-trigger near Q's edge, which is what they are kept for comparison).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ROBOT_SHIFT = 42
KIND_SHIFT = 41
MAX_ID = 1 << 20          # priorities (robot and sensed ids) must be in [0, MAX_ID)
MAX_TARGET = 1 << 40


def encode(robot_priority, kind, target) -> np.ndarray:
    return (np.asarray(robot_priority, dtype=np.int64) << ROBOT_SHIFT) \
        + (np.asarray(kind, dtype=np.int64) << KIND_SHIFT) + np.asarray(target, dtype=np.int64)


def decode(code: np.ndarray):
    code = np.asarray(code, dtype=np.int64)
    return code >> ROBOT_SHIFT, (code >> KIND_SHIFT) & 1, code & ((1 << KIND_SHIFT) - 1)


@dataclass
class EpisodeTable:
    code: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))   # sorted, unique
    gamma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    side: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return len(self.code)

    def lookup(self, codes: np.ndarray):
        """(found, γ, s) for each code; γ, s are nan / 0 where not found."""
        if len(self.code) == 0:
            return np.zeros(len(codes), bool), np.full(len(codes), np.nan), np.zeros(len(codes))
        at = np.minimum(np.searchsorted(self.code, codes), len(self.code) - 1)
        found = self.code[at] == codes
        return found, np.where(found, self.gamma[at], np.nan), np.where(found, self.side[at], 0.0)

    def select_robots(self, robot_priority: np.ndarray) -> "EpisodeTable":
        """The episodes of the given robots only."""
        keep = np.isin(decode(self.code)[0], np.asarray(robot_priority, dtype=np.int64))
        return EpisodeTable(self.code[keep].copy(), self.gamma[keep].copy(), self.side[keep].copy())


def update(was_active, gamma_prev, side_prev, phi, inside_q, trigger, approaching, receding, field_away,
           new_gamma, new_side, continuing_gamma, exit_phi, moving):
    """Episode transitions for every candidate pair. Returns (active, γ, s, started, ended)."""
    level_exit = phi > exit_phi
    ended = was_active & ~inside_q & (level_exit | (field_away & (receding | (moving & (phi > gamma_prev)))))
    started = ~was_active & (inside_q | (trigger & approaching))
    kept = was_active & ~ended
    active = kept | started
    gamma = np.where(started, new_gamma, np.where(kept, continuing_gamma, np.nan))
    side = np.where(started, new_side, np.where(kept, side_prev, 0.0))
    return active, gamma, side, started, ended
