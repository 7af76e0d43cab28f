"""Cooperative path field X_P (DSCVF.md section 1, paper eqs. 4-8), graphs and offsets.

Readings: everything is normalised by ℓ (R2): ξ̃ = ξ/ℓ, f̃ = f/ℓ, f̃′ = f′/ℓ. The consensus term is
c = −L(w − w*), equal to −Σ_j (w_i − w_j − Δ_ij) with Δ_ij = w*_i − w*_j; w is never wrapped.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


# ---- graphs (section 1: undirected graph, Laplacian L = D − A) ----
def edges_graph(n: int, edges) -> sp.csr_matrix:
    """Laplacian (n, n) of the undirected graph with the given (i, j) edges."""
    if int(n) != n or n < 1:
        raise ValueError(f"graph size n must be an integer >= 1, got {n!r}")
    n = int(n)
    e = np.asarray(list(edges), dtype=np.int64).reshape(-1, 2)
    if e.size and (e.min() < 0 or e.max() >= n):
        raise ValueError(f"edges must index robots 0..{n - 1}, got {e.min()}..{e.max()}")
    if np.any(e[:, 0] == e[:, 1]):
        raise ValueError("edges must not contain self-loops (i, i)")
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    a = ((a + a.T) > 0).astype(float)
    degree = np.asarray(a.sum(axis=1)).ravel()
    return (sp.diags(degree) - a).tocsr()


def sub_laplacian(laplacian, keep: np.ndarray) -> sp.csr_matrix:
    """Laplacian of the graph restricted to the `keep` nodes (others isolated: a removed aircraft neither pulls
    nor is pulled, section 1)."""
    lap = sp.csr_matrix(laplacian, dtype=float)
    adj = sp.diags(lap.diagonal()) - lap
    mask = sp.diags(np.asarray(keep, dtype=float))
    adj = mask @ adj @ mask
    adj.eliminate_zeros()
    degree = np.asarray(adj.sum(axis=1)).ravel()
    return (sp.diags(degree) - adj).tocsr()


def laplacian_edges(laplacian) -> np.ndarray:
    """(E, 2) node pairs i < j of the graph."""
    coo = sp.coo_matrix(laplacian)
    sel = (coo.row < coo.col) & (coo.data != 0)
    return np.stack([coo.row[sel], coo.col[sel]], axis=1)


def ring_graph(n: int) -> sp.csr_matrix:
    if n <= 2:
        return line_graph(n)
    return edges_graph(n, [(i, (i + 1) % n) for i in range(n)])


def line_graph(n: int) -> sp.csr_matrix:
    return edges_graph(n, [(i, i + 1) for i in range(int(n) - 1)])


def complete_graph(n: int) -> sp.csr_matrix:
    return edges_graph(n, [(i, j) for i in range(int(n)) for j in range(i + 1, int(n))])


def even_offsets(n: int, period_w: float) -> np.ndarray:
    """w*_i = i·period/n: robots spread evenly over one period of a closed path."""
    if not (period_w is not None and np.isfinite(period_w) and period_w > 0):
        raise ValueError(f"even_offsets needs a closed path: period_w must be > 0, got {period_w!r}")
    return np.arange(int(n), dtype=float) * float(period_w) / int(n)


def consensus_term(w: np.ndarray, coordination) -> np.ndarray:
    """c = −L (w − w*) (section 1), or the caller's precomputed ``coordination.consensus`` if given."""
    given = getattr(coordination, "consensus", None)
    if given is not None:
        return np.asarray(given, dtype=float)
    return -(coordination.laplacian @ (np.asarray(w, dtype=float) - coordination.w_star))


# ---- the path field ----
def path_points(paths, path_index: np.ndarray, w: np.ndarray, scale_m: float):
    """f̃(w), f̃′(w) of each robot's own path, normalised by ℓ; loops over distinct paths only."""
    n = len(w)
    f = np.empty((n, 2))
    df = np.empty((n, 2))
    for p in np.unique(path_index):
        sel = path_index == p
        f[sel] = paths[p].f(w[sel])
        df[sel] = paths[p].df(w[sel])
    return f / scale_m, df / scale_m


def path_field(pos_n: np.ndarray, f_n: np.ndarray, df_n: np.ndarray, k1: float, k2: float):
    """X_pf (eq. 4-8) in normalised units, shape (N, 3), and the error φ = ξ̃ − f̃ (N, 2)."""
    phi = pos_n - f_n
    x = np.empty((len(pos_n), 3))
    x[:, 0] = df_n[:, 0] - k1 * phi[:, 0]
    x[:, 1] = df_n[:, 1] - k2 * phi[:, 1]
    x[:, 2] = 1.0 + k1 * phi[:, 0] * df_n[:, 0] + k2 * phi[:, 1] * df_n[:, 1]
    return x, phi


def cooperative_field(pos_n, f_n, df_n, c, options):
    """X_P = X_pf + k_c·[0, 0, c_i] (section 1), shape (N, 3)."""
    x, phi = path_field(pos_n, f_n, df_n, options.k1, options.k2)
    x[:, 2] += options.k_c * c
    return x, phi
