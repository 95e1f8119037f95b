"""Fast surface polycube of a labelled triangle surface (V, F, L) (algorithm.md §4.2).

Per axis d, the vertices of every d-chart are merged into one unknown (union-find over the edges of
faces labelled ±d) and the other faces keep their rest edge vectors along d in the least-squares sense
(a graph Laplacian on the merged classes, one factorisation per axis). This is evocube's
``QuickLabelEv`` / robustPolycube's surface cube cover: it serves as the reference geometry G of the
per-axis LPs after a label edit, and as the oracle "a good labelling has a polycube without flips".
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..mesh import adjacency, labels, union_find
from ..mesh.simplices import face_normals
from ..mesh.sparse import eliminate


@dataclass(frozen=True)
class QuickPolycube:
    """Result of :func:`quick_polycube`.

    P : (nV, 3) float64 polycube positions.
    flipped : (nF,) bool, faces with n(P) . a_L <= 0 or (near) zero area in P.
    n_flipped : int, ``flipped.sum()``.
    """

    P: np.ndarray
    flipped: np.ndarray
    n_flipped: int


def axis_coordinate(V, F, L, d):
    """(nV,) coordinate d of the fast polycube: d-charts flat, other faces keep their d-extent."""
    nV = len(V)
    he = adjacency.directed_edges(F)
    on_d = np.repeat(labels.axis(L) == d, 3)
    k, cls = union_find.classes(nV, he[on_d])
    e = he[~on_d]
    a, b = cls[e[:, 0]], cls[e[:, 1]]
    keep = a != b
    a, b = a[keep], b[keep]
    w = V[e[keep, 1], d] - V[e[keep, 0], d]
    # normal equations of sum (x_b - x_a - w)^2 over the class graph
    adj = sp.coo_matrix((np.ones(a.size), (a, b)), shape=(k, k)).tocsr()
    adj = adj + adj.T
    K = sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj
    rhs = np.bincount(b, weights=w, minlength=k) - np.bincount(a, weights=w, minlength=k)
    # one gauge per connected component of the class graph, at the mean rest coordinate of its class
    n_comp, comp = connected_components(adj, directed=False)
    gauge = np.unique(comp, return_index=True)[1]
    mean_d = np.bincount(cls, weights=V[:, d], minlength=k) / np.maximum(np.bincount(cls, minlength=k), 1)
    if n_comp == k:  # every class is alone (e.g. a single chart): nothing to solve
        x = mean_d
    else:
        x = eliminate(K, gauge).solve(rhs, mean_d[gauge])
        # shift each component so its area-agnostic mean matches the rest mean (gauge-independent result)
        shift = np.bincount(comp, weights=mean_d - x, minlength=n_comp) / np.bincount(comp, minlength=n_comp)
        x = x + shift[comp]
    return x[cls]


def flipped_per_axis(V, F, L, P, *, area_rel: float = 1e-8):
    """(3, nF) bool: the faces that coordinate d of the polycube P folds or collapses.

    Every face of V is first turned onto a face of normal a_L (the smallest rotation, as the LP's
    label-implied rows, :func:`._axis_lp.label_directions`); for a wall of dimension d (label axis != d)
    its d coordinate is then replaced by P[:, d]. The face is flipped in d when that hybrid face has
    n . a_L <= 0 or (near) zero area: P[:, d] does not rise along the face's upward direction, i.e. it
    violates the face's wall row of the dimension-d LP. Faces of label axis d are never flipped in d.
    A face flipped in P is flipped in at least one d unless it is already degenerate in V.
    """
    N, _ = face_normals(V, F)
    a = labels.DIRECTIONS[L]
    c = np.einsum("ij,ij->i", N, a)
    k = np.cross(N, a)
    K = np.zeros((len(F), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K = K - K.transpose(0, 2, 1)
    R = np.eye(3) + K + K @ K / np.maximum(1.0 + c, 1e-12)[:, None, None]
    T = np.einsum("fij,fkj->fki", R, V[F])   # (nF, 3 corners, 3) rotated faces, normal a_L
    edge = np.linalg.norm(V[np.roll(F, -1, axis=1)] - V[F], axis=2).mean()
    out = np.zeros((3, len(F)), dtype=bool)
    for d in range(3):
        H = T.copy()
        H[:, :, d] = P[F][:, :, d]
        n2 = np.cross(H[:, 1] - H[:, 0], H[:, 2] - H[:, 0])  # 2A n
        out[d] = (labels.axis(L) != d) & (np.einsum("ij,ij->i", n2, a) <= 2.0 * area_rel * edge**2)
    return out


def quick_polycube(V, F, L, *, area_rel: float = 1e-8) -> QuickPolycube:
    """Fast polycube of labels ``L`` on the surface (V, F).

    Parameters
    ----------
    V : (nV, 3) float64
        Rest positions (the least-squares target edge vectors).
    F : (nF, 3) int32
        Closed, outward triangles.
    L : (nF,) int8
        Labels 0..5.
    area_rel : float
        Faces with polycube area below ``area_rel * l^2`` (l = mean rest edge length) count as flipped.

    Returns
    -------
    QuickPolycube

    Notes
    -----
    Three sparse SPD solves of the size of the number of merged classes. A labelling whose steps
    are missing (a wall whose top and bottom are one chart) collapses that wall: its faces come out
    degenerate, which is what the flipped count detects.
    """
    P = np.stack([axis_coordinate(V, F, L, d) for d in range(3)], axis=1)
    N, A = face_normals(P, F)
    edge = np.linalg.norm(V[np.roll(F, -1, axis=1)] - V[F], axis=2).mean()
    flipped = (labels.fidelity(N, L) <= 0) | (A <= area_rel * edge**2)
    return QuickPolycube(P=np.ascontiguousarray(P), flipped=flipped, n_flipped=int(flipped.sum()))
