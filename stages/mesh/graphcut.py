"""Multi-label graph-cut smoothing of face labels on a triangle surface (V, F) by α-expansion (algorithm.md §2.2.2).

PolyCut energy (evocube ``graphcut_labeling.cpp``, validity-first ``labeling_graphcuts.cpp`` costs)::

    E(L) = Σ_f fidelity · a_f · D_f(L_f) + Σ_(f,g) compactness · ℓ_fg · S_fg · [L_f ≠ L_g]
    D_f(l) = 1 − exp(−½ ((n_f·a_l − 1) / 0.2)²),   S_fg = exp(−½ ((n_f·n_g − 1) / 0.25)²)

with a_f = area / mean area and ℓ_fg = edge length / mean edge length (so the energy does not depend on
the triangulation density), all costs ×100 and rounded to integers. The pairwise term is Potts, a metric,
so every expansion move is an exact binary s–t min cut (Boykov, Veksler & Zabih 2001; construction of
Kolmogorov & Zabih 2004), solved with ``scipy.sparse.csgraph.maximum_flow`` and a residual-graph BFS.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, maximum_flow

from . import adjacency, labels
from .simplices import face_normals

SIGMA_DATA = 0.2
SIGMA_SMOOTH = 0.25
SCALE = 100.0


def polycut_costs(V, F, *, fidelity=3.0, compactness=1.0, TT=None):
    """Integer unary (nF, 6) and pairwise (nP,) costs and the adjacent face pairs (nP, 2) of the energy."""
    N, A = face_normals(V, F)
    if TT is None:
        TT, _ = adjacency.face_adjacency(F)
    nF = len(F)
    dots = N @ labels.DIRECTIONS.T
    a = A / max(A.mean(), 1e-300)
    D = fidelity * a[:, None] * (1.0 - np.exp(-0.5 * ((dots - 1.0) / SIGMA_DATA) ** 2))
    unary = np.rint(SCALE * D).astype(np.int64)
    f = np.repeat(np.arange(nF), 3)
    j = np.tile(np.arange(3), nF)
    g = TT.ravel()
    once = (g > f)  # every interior edge once
    f, j, g = f[once], j[once], g[once]
    length = np.linalg.norm(V[F[f, (j + 1) % 3]] - V[F[f, j]], axis=1)
    ell = length / max(length.mean(), 1e-300)
    S = np.exp(-0.5 * ((np.einsum("ij,ij->i", N[f], N[g]) - 1.0) / SIGMA_SMOOTH) ** 2)
    pair_w = np.rint(SCALE * compactness * ell * S).astype(np.int64)
    return unary, np.stack([f, g], axis=1), pair_w


def energy(L, unary, pairs, pair_w):
    """Integer PolyCut energy of labelling ``L``."""
    L = np.asarray(L)
    return int(unary[np.arange(len(L)), L].sum() + pair_w[L[pairs[:, 0]] != L[pairs[:, 1]]].sum())


def expansion_move(L, alpha, unary, pairs, pair_w, allowed=None):
    """Best labelling within one α-expansion of ``L`` (exact min cut).

    ``allowed`` (nF,) bool marks faces that may switch to α (others keep their label).
    """
    L = np.asarray(L)
    nF = len(L)
    var = (L != alpha) if allowed is None else (L != alpha) & allowed
    nvar = int(var.sum())
    if nvar == 0:
        return L.copy()
    node = np.full(nF, -1, dtype=np.int64)
    node[var] = np.arange(nvar)
    cost0 = unary[var, L[var]].astype(np.int64)       # keep the current label (source side)
    cost1 = unary[var, alpha].astype(np.int64)        # switch to alpha (sink side)

    p, q = pairs[:, 0], pairs[:, 1]
    vp, vq = var[p], var[q]
    # one variable, the other fixed: unary term on the variable
    for a_side, b_side, mask in ((p, q, vp & ~vq), (q, p, vq & ~vp)):
        m = np.flatnonzero(mask)
        w = pair_w[m]
        u = node[a_side[m]]
        fixed_lab = L[b_side[m]]
        np.add.at(cost0, u, w * (L[a_side[m]] != fixed_lab))
        np.add.at(cost1, u, w * (fixed_lab != alpha))
    # both variables: A + (w - A) x_p - w x_q + (2w - A)(1 - x_p) x_q
    m = np.flatnonzero(vp & vq)
    w = pair_w[m]
    A = w * (L[p[m]] != L[q[m]])
    up, uq = node[p[m]], node[q[m]]
    np.add.at(cost1, up, w - A)
    np.add.at(cost0, uq, w)
    edge_cap = 2 * w - A

    base = np.minimum(cost0, cost1)
    c_src = cost1 - base   # cut when the node is on the sink side (switches)
    c_snk = cost0 - base   # cut when the node stays on the source side
    s, t = nvar, nvar + 1
    rows = np.concatenate([np.full(nvar, s), np.arange(nvar), up])
    cols = np.concatenate([np.arange(nvar), np.full(nvar, t), uq])
    caps = np.concatenate([c_src, c_snk, edge_cap])
    keep = caps > 0
    if caps.max(initial=0) > np.iinfo(np.int32).max:
        raise OverflowError("graph-cut capacities exceed int32; lower fidelity/compactness scale")
    C = sp.csr_matrix(
        (caps[keep].astype(np.int32), (rows[keep], cols[keep])), shape=(nvar + 2, nvar + 2)
    )
    C.sum_duplicates()
    flow = maximum_flow(C, s, t, method="dinic").flow
    # residual graph: capacity minus the antisymmetric flow (reverse arcs get the flow back)
    R = (C.astype(np.int64) - flow.astype(np.int64)).tocsr()
    R.data = (R.data > 0).astype(np.int8)
    R.eliminate_zeros()
    reach = breadth_first_order(R, s, directed=True, return_predecessors=False)
    on_source = np.zeros(nvar + 2, dtype=bool)
    on_source[reach] = True
    out = L.copy()
    idx = np.flatnonzero(var)
    out[idx[~on_source[:nvar]]] = alpha
    return out


def alpha_expansion(L0, unary, pairs, pair_w, *, max_cycles=5, allowed=None, labels_to_try=range(6)):
    """Local minimum of the energy by α-expansion cycles starting from ``L0``.

    Returns
    -------
    L : (nF,) int8
    converged : bool, True when a full cycle brought no improvement
    """
    L = np.asarray(L0, dtype=np.int8).copy()
    E = energy(L, unary, pairs, pair_w)
    for _ in range(max_cycles):
        improved = False
        for alpha in labels_to_try:
            cand = expansion_move(L, alpha, unary, pairs, pair_w, allowed)
            Ec = energy(cand, unary, pairs, pair_w)
            if Ec < E:
                L, E, improved = cand.astype(np.int8), Ec, True
        if not improved:
            return L, True
    return L, False


def graphcut_labels(V, F, L0, *, fidelity=3.0, compactness=1.0, max_cycles=5, TT=None):
    """PolyCut-smoothed labels of (V, F) from the initial labelling ``L0`` (e.g. closest axis).

    Returns
    -------
    L : (nF,) int8
    converged : bool
    """
    unary, pairs, pair_w = polycut_costs(V, F, fidelity=fidelity, compactness=compactness, TT=TT)
    return alpha_expansion(L0, unary, pairs, pair_w, max_cycles=max_cycles)
