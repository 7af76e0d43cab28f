"""Slots by physical order at engagement (docs/design/decisions/slot-order.md): the offsets w*_i of the aircraft of a
closed path that are not flying yet are shared out among them by where they are along the path when they are taken
over, so a joining aircraft takes the free slot nearest its own place in the formation rather than the one its
sysid was given (DSCVF.md section 1: the consensus c = −L(w − w*) only asks w_i − w*_i to agree; which aircraft
holds which offset of the path's set is free)."""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

KEEP_BONUS = 1e-6      # rad²: of two shares equally good (to this) the one that moves fewer slots


def wrap_w(dw, period_w: float):
    """dw wrapped into [−period/2, period/2)."""
    return (np.asarray(dw, dtype=float) + 0.5 * period_w) % period_w - 0.5 * period_w


def assign_slots(w_near, slots, period_w: float, ref_w: float | None, current=None) -> tuple[np.ndarray, float]:
    """The slot (index into `slots`) of each candidate, least squares of the distance along the path from each
    candidate's nearest point w_near[k] to ref_w + its slot, and the reference used.

    ref_w is the formation's reference w_j − w*_j of the aircraft already flying; None when none flies yet: the
    first candidate then fixes it, w_near[0] − its slot, and every slot is tried for it. len(w_near) ≤ len(slots).
    current: the slot each candidate holds (−1: none); of equally good shares the one keeping most is taken."""
    w_near = np.asarray(w_near, dtype=float)
    slots = np.asarray(slots, dtype=float)
    refs = [float(ref_w)] if ref_w is not None else [float(w_near[0] - s) for s in slots]
    best = None
    for r in refs:
        d = wrap_w(w_near[:, None] - r - slots[None, :], period_w)
        cost = d * d
        if ref_w is None:          # the first candidate holds the slot its reference was taken from
            s0 = int(np.argmin(np.abs(wrap_w(w_near[0] - r - slots, period_w))))
            cost[0, :] = np.inf
            cost[0, s0] = 0.0
        rows, cols = linear_sum_assignment(cost)
        x = d[rows, cols]
        # with no aircraft flying the consensus acts on the spread of w_i − w*_i about its mean, not on the
        # distance to the first one's slot
        total = float(np.sum((x - x.mean()) ** 2)) if ref_w is None else float(np.sum(x * x))
        if current is not None:
            total += KEEP_BONUS * float(np.sum(cols != np.asarray(current)[rows]))
        if best is None or total < best[0] - 1e-9:
            order = np.empty(len(w_near), dtype=int)
            order[rows] = cols
            best = (total, order, r)
    return best[1], best[2]
