"""Collars around the openings of tubes: one chart of the tube's axis around a sharp rim whose two sides
carry opposite labels.

A straight hole of axis d has walls labelled with the four labels of the other two axes; in a polycube it
can only open onto a face of axis d. Where it leaves a curved surface at a grazing angle (hexme_n10o: a
cylinder along X leaving a torus at 29-127 degrees), the closest-axis labels of the surface around its rim
are those of the walls' own axes, so the rim carries opposite labels (+Y outside, -Y on the wall at the
29 degree tip). The one-ring band of :mod:`._opposite` separates them, but leaves the rim a patchwork:
thin +X bands on either side, stretches with the same label on both sides, convex and concave polycube
edges along one knife edge (the bench's min SJ 0.212 there). Relabelling the surface around the rim, out
to the tube's radius, with the one d label makes the rim a single convex polycube edge between
perpendicular charts all the way round (hexme_n10o, radius 0.5: min SJ 0.39-0.48 over four fresh runs;
collars out to 0.3 and to 0.7 gave 0.28: a collar much narrower than the tube squeezes the lip at the
knife's tip, a much wider one reaches charts the tube has nothing to do with).
"""
from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import connected_components

from ..mesh import adjacency, labels
from ..mesh.feature_capture import closest_on_edges
from ..mesh.sharp_edges import closed_loops, interior_dihedrals
from ..mesh.simplices import face_normals

#: a rim is an edge loop sharper than this (interior degrees) all the way round
RIM_DEG = 135.0


def tube_collars(V, F, L, invalidity):
    """Give the surface around every tube opening (:func:`tube_openings`) the tube axis's label.

    Parameters
    ----------
    V : (nV, 3) float64 rest geometry; F : (nF, 3) int32 outward; L : (nF,) int8.
    invalidity : callable L -> int
        Local invalidity count; a collar that raises it is not kept.

    Returns
    -------
    L : (nF,) int8 new labels
    n_collars : int
    """
    L = np.asarray(L).copy()
    n = 0
    for collar, label in tube_openings(V, F, L):
        trial = L.copy()
        trial[collar] = label
        if invalidity(trial) <= invalidity(L):
            L, n = trial, n + 1
    return L, n


def tube_openings(V, F, L):
    """(collar faces, label) for every closed sharp rim (:data:`RIM_DEG`) with opposite labels across it
    whose one side is a tube: its faces along the rim carry at least three labels, none of one axis d.

    The collar is the other side's faces within the tube's radius (the least distance from the rim's
    vertex centroid to the rim) of the rim, reached from it without crossing a sharp edge; its label is
    the sign of d its area-weighted normals point to.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    L = np.asarray(L)
    N, A = face_normals(V, F)
    C = V[F].mean(axis=1)
    E, degrees = interior_dihedrals(V, F)
    sharp = degrees < RIM_DEG
    smooth = adjacency.face_graph(F, ~sharp[adjacency.edge_map(F).F2E])  # E is edge_map(F).E
    out = []
    for rim in closed_loops(E[sharp], len(V)):  # loop over the few rims
        ahead = np.roll(rim, -1)
        left, right = _face_of_directed(F, rim, ahead), _face_of_directed(F, ahead, rim)
        if not (L[left] == labels.opposite(L[right])).any():
            continue
        for tube, seeds in ((left, right), (right, left)):
            present = np.unique(L[tube])
            missing = np.setdiff1d(np.arange(3), labels.axis(present))
            if len(missing) != 1 or len(present) < 3:
                continue
            d = int(missing[0])
            radius = np.linalg.norm(V[rim] - V[rim].mean(axis=0), axis=1).min()
            near = closest_on_edges(C, V, np.stack([rim, ahead], axis=1))[0] < radius
            near[seeds] = True
            collar = _reached(near, smooth, seeds)
            sign = 0 if (A[collar] * N[collar, d]).sum() >= 0.0 else 1
            out.append((collar, np.int8(2 * d + sign)))
            break
    return out


def _face_of_directed(F, a, b):
    """(k,) the face holding the directed edge a[i] -> b[i] of each pair (-1 when none)."""
    n = int(F.max()) + 1
    he = adjacency.directed_edges(F)  # row 3 f + j: edge j of face f
    key = he[:, 0].astype(np.int64) * n + he[:, 1]
    order = np.argsort(key)
    q = np.asarray(a, dtype=np.int64) * n + np.asarray(b, dtype=np.int64)
    i = np.minimum(np.searchsorted(key[order], q), len(key) - 1)
    return np.where(key[order][i] == q, order[i] // 3, -1)


def _reached(allowed, graph, seeds):
    """(k,) faces of ``allowed`` connected to ``seeds`` in the face graph ``graph`` through allowed faces."""
    idx = np.flatnonzero(allowed)
    _, comp = connected_components(graph[idx][:, idx], directed=False)
    hit = np.zeros(comp.max() + 1, dtype=bool)
    hit[comp[np.searchsorted(idx, seeds)]] = True
    return idx[hit[comp]]
