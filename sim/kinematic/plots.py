"""Plots of a kinematic run (matplotlib, Agg backend): trajectories with the path, obstacles, repulsive circles Q and
the latched reactive boundaries R (level set φ = γ: radius sqrt(r_Q² + γ·ℓ²), R5), γ_i(t), path errors and
coordination errors on all pairs."""
from __future__ import annotations

from pathlib import Path as FsPath

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dscvf_gcs.palette import sysid_colour  # noqa: E402
from sim.kinematic import metrics  # noqa: E402

LEGEND_MAX_ROBOTS = 12      # bigger fleets: no per-robot legend, coordination plotted on graph edges only


def _color(result, i):
    """Robot i's colour: its sysid's, the same in every plot (dscvf_gcs/palette.py)."""
    return sysid_colour(result.scenario.sysids[i])


def repulsive_radius_m(result):
    """r_Q per (robot, obstacle) (R3)."""
    sc = result.scenario
    r_c = np.asarray(sc.robots.safety_radius_m, dtype=float)
    return float(sc.options.k_s) * np.asarray(sc.obstacles.radius_m, dtype=float)[None, :] + r_c[:, None]


def latched_boundaries(result):
    """(robot, obstacle, γ) of every static-obstacle episode seen in the recorded γ series.

    A fixed γ gives the same boundary for every obstacle. For adaptive γ each episode latches γ = φ(ξ) at the
    trigger, so the robot sits on R there; an episode is attributed to the obstacle whose R passes through the robot
    at the episode's first sample (within 10 %), which leaves out robot–robot episodes."""
    sc = result.scenario
    centers = np.asarray(sc.obstacles.center_m, dtype=float).reshape(-1, 2)
    if centers.size == 0:
        return []
    ell = float(sc.options.length_scale_m)
    r_q = repulsive_radius_m(result)
    fixed = sc.options.gamma_fixed if hasattr(sc.options, "gamma_fixed") else None
    if fixed is not None:
        return [(0, j, float(fixed)) for j in range(centers.shape[0])]
    out = []
    g = result.gamma
    for i in range(g.shape[1]):
        active = np.isfinite(g[:, i])
        starts = np.flatnonzero(active & ~np.concatenate([[False], active[:-1]]))
        seen = set()
        for s in starts:
            gamma = float(g[s, i])
            d = np.linalg.norm(centers - result.pos_m[s, i], axis=1)
            radius = np.sqrt(r_q[i] ** 2 + max(gamma, 0.0) * ell ** 2)
            j = int(np.argmin(np.abs(d - radius) / radius))
            key = (j, round(gamma, 3))
            if abs(d[j] - radius[j]) <= 0.1 * radius[j] and key not in seen:
                seen.add(key)
                out.append((i, j, gamma))
    return out


def draw_trajectories(ax, result, title="", show_boundaries=True):
    sc = result.scenario
    ell = float(sc.options.length_scale_m)
    for p_idx, path in enumerate(sc.paths):
        w = path.sample_w(2000) if path.period_w is not None else np.linspace(
            np.nanmin(result.w), np.nanmax(result.w), 2000)
        pts = path.f(w)
        ax.plot(pts[:, 0], pts[:, 1], color="0.6", lw=1.0, ls="--", label="path" if p_idx == 0 else None)
    centers = np.asarray(sc.obstacles.center_m, dtype=float).reshape(-1, 2)
    radii = np.asarray(sc.obstacles.radius_m, dtype=float).reshape(-1)
    r_q = repulsive_radius_m(result)
    for j in range(centers.shape[0]):
        ax.add_patch(plt.Circle(centers[j], radii[j], color="0.3", alpha=0.5, lw=0))
        ax.add_patch(plt.Circle(centers[j], r_q[:, j].max(), fill=False, color="k", lw=1.2,
                                label="Q (repulsive)" if j == 0 else None))
    if show_boundaries:
        first = True
        for i, j, gamma in latched_boundaries(result):
            radius = np.sqrt(r_q[i, j] ** 2 + max(gamma, 0.0) * ell ** 2)
            ax.add_patch(plt.Circle(centers[j], radius, fill=False, ls=":", lw=1.0,
                                    color=_color(result, i) if sc.options.gamma_fixed is None else "tab:red",
                                    label="R (reactive, latched)" if first else None))
            first = False
    for i in range(result.pos_m.shape[1]):
        p = result.pos_m[:, i]
        label = f"robot {sc.sysids[i]}" if result.pos_m.shape[1] <= LEGEND_MAX_ROBOTS else None
        ax.plot(p[:, 0], p[:, 1], color=_color(result, i), lw=1.0, label=label)
        ax.plot(p[0, 0], p[0, 1], "o", color=_color(result, i), ms=4)
        ax.plot(p[-1, 0], p[-1, 1], "s", color=_color(result, i), ms=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(title)
    ax.legend(fontsize=6, loc="upper right")   # robots are labelled only in small fleets


def _small(result):
    return result.w.shape[1] <= LEGEND_MAX_ROBOTS


def draw_gamma(ax, result, title="γ_i(t)"):
    for i in range(result.gamma.shape[1]):
        ax.plot(result.t_s, result.gamma[:, i], color=_color(result, i), lw=1.0,
                label=f"γ sysid {result.scenario.sysids[i]}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("latched γ (normalised)")
    ax.set_title(title)
    ax.set_xlim(result.t_s[0], result.t_s[-1])
    if not np.isfinite(result.gamma).any():
        ax.text(0.5, 0.5, "no avoidance episode", transform=ax.transAxes, ha="center", va="center")
    if _small(result):
        ax.legend(fontsize=6)


def draw_path_error(ax, result, title="√(φ1² + φ2²)"):
    for i in range(result.path_error_m.shape[1]):
        ax.plot(result.t_s, result.path_error_m[:, i], color=_color(result, i), lw=1.0,
                label=f"robot {result.scenario.sysids[i]}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance to virtual point (m)")
    ax.set_title(title)
    if _small(result):
        ax.legend(fontsize=6)


def draw_coordination(ax, result, title="w_i − w_j − Δ_ij (all pairs)"):
    n = result.w.shape[1]
    if _small(result):
        i, j = np.triu_indices(n, 1)
    else:
        i, j = metrics.laplacian_edges(result.scenario.coordination.laplacian)
        title = title.replace("all pairs", "graph edges")
    err = metrics.pair_errors(result.w, result.scenario.coordination.w_star, i, j)
    for k in range(err.shape[1]):
        ax.plot(result.t_s, err[:, k], lw=1.0, label=f"{i[k] + 1}-{j[k] + 1}")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("w units")
    ax.set_title(title)
    if _small(result):
        ax.legend(fontsize=6, ncol=2)


def has_gamma(result) -> bool:
    """A γ plot has content: at least one avoidance episode latched a γ."""
    return bool(np.isfinite(np.asarray(result.gamma, dtype=float)).any())


def plot_run(result, out_dir) -> list:
    """trajectories.png, gamma.png (only when an episode latched a γ: has_gamma), path_error.png,
    coordination.png into out_dir."""
    out = FsPath(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for name, drawer, size in (("trajectories", draw_trajectories, (7, 7)), ("gamma", draw_gamma, (8, 3.5)),
                               ("path_error", draw_path_error, (8, 3.5)),
                               ("coordination", draw_coordination, (8, 3.5))):
        if name == "gamma" and not has_gamma(result):
            continue
        fig, ax = plt.subplots(figsize=size)
        drawer(ax, result)
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=110)
        plt.close(fig)
        files.append(out / f"{name}.png")
    return files
