"""Tower guard on the turn command (option `guard: towers`; not in DSCVF.md).

The trigger (R4) certifies one disc at a time: when it fires, a full turn on the chosen side grazes Q, and that disc's
reactive field alone circulates round it. With a second disc at once (an aircraft loitering just before a tower, or
two towers whose discs overlap: the paper's Assumption 2 broken) the composite R10 adds the fields, and the other
one's can turn the robot into the tower: an aircraft loitering just before the loiter mission's tower, or the
clustered towers of S5 and S6 (docs/design/decisions/tower-guard.md).

Certificate over the towers within the robot's reach (candidate_pairs: every tower whose repulsive disc a limit
circle can touch soon), with the geometry of R4 (limit_circles.py): h = max over sides ± of min_j δ±_j, the clearance
to every such Q that the better full turn keeps. A held full turn's circle does not move, so h can always be kept.
Among candidate turn rates (the field's u and a grid over [−ū, ū]) the guard keeps those whose exact one-step arc
gives h(x⁺) ≥ min(h, (1 − α)·h), α = 1 − exp(−ū·dt) (discrete-time CBF: while positive, h decays toward 0 no faster
than the turn's own rate; once negative it may not fall), and takes the one closest to the field's u (so u is
unchanged wherever it passes), else the one with the largest h(x⁺). The robot then starts turning away as soon as
a tower's escape would shrink faster than that, before the trigger fires. Sensed discs are not guarded: they move
between steps, so the certificate says nothing about them.
"""
from __future__ import annotations

import numpy as np

from .limit_circles import limit_circle_clearance

GRID = 13            # turn-rate candidates across [−ū, ū], besides the field's own u


def arc_step(pos, course, speed, turn_rate, dt_s):
    """(pos, course) after dt with the turn rate held (exact arc); broadcasts over a trailing candidate axis."""
    half = 0.5 * np.asarray(turn_rate) * dt_s
    chord = np.asarray(speed) * dt_s * np.sinc(half / np.pi)
    mid = np.asarray(course) + half
    return (np.asarray(pos) + np.stack([chord * np.cos(mid), chord * np.sin(mid)], axis=-1),
            np.asarray(course) + 2.0 * half)


def certificate(pos, course, rho, robot, center, repulsive, n):
    """h (n, ...) for pairs (robot index, disc); +inf for a robot without pairs. pos (P, ..., 2), course (P, ...)."""
    out = []
    for delta in limit_circle_clearance(pos, course, rho, center, repulsive):
        worst = np.full((n,) + delta.shape[1:], np.inf)
        np.minimum.at(worst, robot, delta)
        out.append(worst)
    return np.maximum(out[0], out[1])


def guard_turn(u, pos, course, speed, turn_limit, robot, center, repulsive, dt_s):
    """u (N,) filtered for the robots that own guarded pairs (robot: each pair's robot index; center (P, 2),
    repulsive (P,): its disc; one unit system throughout). Returns (u, changed (N,) bool).
    In one step a limit circle's centre moves at most v·dt (the robot) + ρ·ū·dt (the turn) = 2v·dt, and h is
    1-Lipschitz in it, so wherever h ≥ 2v·dt/α any u passes: only the other robots' candidates are evaluated."""
    n = len(u)
    rho = speed / turn_limit
    alpha = 1.0 - np.exp(-turn_limit * dt_s)
    h_now = certificate(pos[robot], course[robot], rho[robot], robot, center, repulsive, n)
    check = h_now < 2.0 * speed * dt_s / np.maximum(alpha, 1e-300)
    out = np.array(u, dtype=float, copy=True)
    sel = np.flatnonzero(check[robot])
    if len(sel) == 0:
        return out, np.zeros(n, bool)
    rob = robot[sel]
    cand = np.concatenate([out[:, None], np.linspace(-1.0, 1.0, GRID)[None, :] * turn_limit[:, None]], axis=1)
    p1, th1 = arc_step(pos[rob][:, None, :], course[rob][:, None], speed[rob][:, None], cand[rob], dt_s)
    h_next = certificate(p1, th1, rho[rob][:, None], rob, center[sel][:, None, :], repulsive[sel][:, None], n)
    ok = h_next >= (np.minimum(h_now, (1.0 - alpha) * h_now) - 1e-12)[:, None]
    cost = np.where(ok, np.abs(cand - out[:, None]), np.inf)
    pick = np.where(np.isfinite(cost.min(axis=1)), np.argmin(cost, axis=1), np.argmax(h_next, axis=1))
    out = np.where(check, cand[np.arange(n), pick], out)
    return out, out != np.asarray(u, dtype=float)
