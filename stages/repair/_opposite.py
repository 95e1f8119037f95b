"""Separation of adjacent opposite labels by a thin band of a third axis (Sokolov-Ray Fig. 6, §2.2.3).

Where a chart labelled l touches one labelled l ^ 1 (a "hard edge": no fold-over-free polycube can
realise it), one ring of faces on one side of that boundary (the faces sharing a vertex with it) is
relabelled with one of the four labels of the other two axes. Candidates: both sides x four labels;
the winner does not increase the local invalidity and has the best mean fidelity n . a_l on the rest
geometry (the band then becomes the thin wall the geometry most resembles).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..mesh import labels
from ..mesh.simplices import face_normals


def opposite_edges(F, L, TT):
    """(k, 2) int32 face pairs (f, g), f < g, adjacent across an edge with opposite labels."""
    nF = len(F)
    f = np.repeat(np.arange(nF), 3)
    g = TT.ravel()
    ok = (g > f) & (L[f] == labels.opposite(L[np.maximum(g, 0)]))
    return np.stack([f[ok], g[ok]], axis=1).astype(np.int32)


def separate_opposite(V, F, L, TT, invalidity):
    """Insert a band between every group of adjacent opposite labels.

    Parameters
    ----------
    V : (nV, 3) float64 rest geometry; F : (nF, 3) int32; L : (nF,) int8; TT : (nF, 3) int32.
    invalidity : callable L -> int
        Local invalidity count (candidates that raise it are tried last).

    Returns
    -------
    L : (nF,) int8 new labels
    n_bands : int, number of bands inserted
    """
    L = L.copy()
    pairs = opposite_edges(F, L, TT)
    if len(pairs) == 0:
        return L, 0
    nF, nV = len(F), len(V)
    N, _ = face_normals(V, F)
    # group hard-edge face pairs that share vertices (one band per group)
    shared = _shared_vertices(F, pairs)  # (k, 2) vertices of each hard edge
    g = sp.coo_matrix((np.ones(len(shared)), (shared[:, 0], shared[:, 1])), shape=(nV, nV))
    _, vcomp = connected_components(g, directed=False)
    group = vcomp[shared[:, 0]]
    VF = sp.csr_matrix((np.ones(3 * nF), (F.ravel(), np.repeat(np.arange(nF), 3))), shape=(nV, nF))
    n_bands = 0
    for grp in np.unique(group):  # loop over hard-edge groups, vectorised body
        on = np.zeros(nV)
        on[shared[group == grp].ravel()] = 1.0
        ring = (VF.T @ on) > 0
        side_labels = np.unique(L[pairs[group == grp].ravel()])
        best = None
        base = invalidity(L)
        for side in side_labels:
            band = ring & (L == side)
            for lab in np.flatnonzero(labels.axis(np.arange(6)) != labels.axis(side)):
                trial = L.copy()
                trial[band] = lab
                score = (invalidity(trial) > base, -float(labels.fidelity(N[band], np.full(band.sum(), lab)).mean()))
                if best is None or score < best[0]:
                    best = (score, trial)
        L = best[1]
        n_bands += 1
    return L, n_bands


def _shared_vertices(F, pairs):
    """(k, 2) the two vertices of the edge shared by each face pair."""
    a, b = F[pairs[:, 0]], F[pairs[:, 1]]
    common = (a[:, :, None] == b[:, None, :]).any(axis=2)  # (k, 3) vertices of a that are in b
    idx = np.argsort(~common, axis=1, kind="stable")[:, :2]
    return np.take_along_axis(a, idx, axis=1)
