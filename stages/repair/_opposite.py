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
from ..mesh.labeling_graph import charts
from ..mesh.refine import mixed_sign_classes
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


def coplanar_opposite_touches(F, L, nV):
    """Vertices where charts of one axis touch inside a plane class that holds both signs of that axis.

    The polycube gives every plane class one coordinate (:func:`stages.mesh.refine.plane_classes`: the
    vertices of the axis-d faces, merged; :func:`stages.mesh.refine.mixed_sign_classes`), so a +d chart and a -d chart in one class are forced coplanar:
    the part between them collapses. Two charts of axis d share a class only through shared vertices
    (an edge between them is an opposite-label boundary, handled by :func:`separate_opposite`), so
    cutting every such touch inside the offending classes separates them.

    Returns
    -------
    (k,) int64 touch vertices, (k,) int8 axis of each.
    """
    _, f2c, _ = charts(F, L)
    out_v, out_d = [], []
    for d in range(3):
        on, fc, both = mixed_sign_classes(nV, F, L, d)
        if not both.any():
            continue
        # (vertex, chart) incidences of the axis-d faces in the offending classes
        bad = on[both[fc]]
        vc = np.unique(np.stack([F[bad].ravel(), np.repeat(f2c[bad], 3)], axis=1), axis=0)
        v, n = np.unique(vc[:, 0], return_counts=True)
        touch = v[n >= 2]
        out_v.append(touch)
        out_d.append(np.full(len(touch), d, dtype=np.int8))
    if not out_v:
        return np.zeros(0, np.int64), np.zeros(0, np.int8)
    return np.concatenate(out_v).astype(np.int64), np.concatenate(out_d)


def separate_coplanar(V, F, L, TT, invalidity, max_passes: int = 6):
    """Cut the touches of :func:`coplanar_opposite_touches` by one-ring relabels until no plane class
    holds both signs of its axis.

    At a touch vertex v of axis d, the faces around v of every axis-d chart but the largest take the
    label (of another axis, present around v or not) that does not raise the local invalidity and fits
    their normals best on V. Returns (L, number of fans relabelled).
    """
    L = L.copy()
    N, A = face_normals(V, F)
    n_fans = 0
    for _ in range(max_passes):
        touch, axis = coplanar_opposite_touches(F, L, len(V))
        if touch.size == 0:
            break
        _, f2c, _ = charts(F, L)
        size = np.bincount(f2c)
        for v, d in zip(touch.tolist(), axis.tolist()):  # loop over the few touch vertices
            ring = np.flatnonzero((F == v).any(axis=1))
            mine = ring[labels.axis(L[ring]) == d]
            cs = np.unique(f2c[mine])
            if cs.size < 2:
                continue  # an earlier fan of this pass already cut it
            keep = cs[np.argmax(size[cs])]
            fan = mine[f2c[mine] != keep]
            base = invalidity(L)
            best = None
            for lab in np.flatnonzero(labels.axis(np.arange(6)) != d).tolist():
                trial = L.copy()
                trial[fan] = lab
                fid = float((labels.fidelity(N[fan], np.full(fan.size, lab)) * A[fan]).sum())
                score = (invalidity(trial) > base, -fid)
                if best is None or score < best[0]:
                    best = (score, trial)
            L = best[1]
            n_fans += 1
    return L, n_fans
