"""Upward directions of the wall faces of one LP dimension, aligned with their chart boundaries.

The wall row of a face asks its height to rise along an "upward" direction u. Projecting e_d onto the
face in the reference geometry G is right inside a chart but wrong next to a chart boundary that G
bends: in a polycube, a boundary between a wall and a horizontal chart (an X-type boundary for d = Y,
say) is level, so u must cross it at a right angle, and a boundary between two walls whose cross
product is ±e_d is vertical, so u must run along it. Where G lets such a boundary wander along e_d (a
chart reaching into a dent as a tongue) the projected e_d runs along a level boundary, and the rows
become infeasible although a polycube exists. This is the per-face counterpart of Sokolov-Ray's
meta-face quad decomposition (§5), whose streamlines follow two smooth fields aligned with the
meta-edges of each axis.

The field minimises, over the wall faces, a Laplacian between neighbouring faces of one chart plus
boundary terms ``mu |u - s m|P e_d||^2`` (level boundary: m the in-face normal of the edge, s its
side: +1 where the wall rises away from the chart, -1 where it rises towards it, from the convexity
the labels imply) or ``mu |u - (u . t) t|^2`` (vertical boundary, t the edge
tangent), plus a weak pull ``lam |u - P e_d|^2`` towards the projected axis that fixes the
sign and the magnitude away from the boundaries. One sparse SPD solve per dimension.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..mesh import adjacency, labels
from ..mesh.labeling_graph import charts
from ..mesh.simplices import face_normals


def wall_directions(G, F, L, d, *, TT=None, mu: float = 10.0, lam: float = 0.05):
    """(nF, 3) in-plane upward directions of the faces not labelled ±d (zero on the ±d faces).

    Where no boundary constrains it the result is the projection P e_d of e_d onto the face in G; it
    is rescaled so that |u| = |P e_d| on every face (the wall rows keep their rate).
    """
    G = np.asarray(G, dtype=np.float64)
    F = np.asarray(F)
    nF = len(F)
    if TT is None:
        TT, _ = adjacency.face_adjacency(F)
    N, _ = face_normals(G, F)
    e = np.zeros(3)
    e[d] = 1.0
    target = e - N[:, d:d + 1] * N  # P e_d
    size = np.linalg.norm(target, axis=1)
    wall = labels.axis(L) != d
    out = np.zeros((nF, 3))
    nW = int(wall.sum())
    if nW == 0:
        return out
    idx = np.full(nF, -1, dtype=np.int64)
    idx[wall] = np.arange(nW)
    f = np.repeat(np.arange(nF), 3)
    g = TT.ravel()
    j = np.tile(np.arange(3), nF)
    ok = (g >= 0) & wall[f]
    f, g, j = f[ok], g[ok], j[ok]
    # Laplacian between neighbouring faces of one chart, once per coordinate
    same = L[f] == L[g]
    a, b = idx[f[same]], idx[g[same]]
    A = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(nW, nW)).tocsr()
    lap = sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A
    K = sp.kron(lap, sp.eye(3), format="csr")
    # boundary terms on the wall face f across edge j from the other chart's face g
    cross = ~same & (labels.axis(L[g]) != labels.axis(L[f]))  # opposite labels: no direction
    f, g, j = f[cross], g[cross], j[cross]
    p, q, r = G[F[f, j]], G[F[f, (j + 1) % 3]], G[F[f, (j + 2) % 3]]
    t = q - p
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
    inward = (r - p) - np.einsum("ij,ij->i", r - p, t)[:, None] * t
    inward /= np.maximum(np.linalg.norm(inward, axis=1, keepdims=True), 1e-300)
    level = labels.axis(L[g]) == d
    # level boundary: up crosses it. The polycube edge runs along a x b (a, b the label directions of
    # f and g) and is convex when the edge, in f's counter-clockwise order, runs along +a x b; then the
    # wall leaves the edge away from g (up into f above a -d chart), concave edges the other way.
    along = np.einsum("ij,ij->i", np.cross(labels.DIRECTIONS[L[f]], labels.DIRECTIONS[L[g]]), q - p)
    # one convexity per pair of charts (a polycube edge is convex or concave along its whole length;
    # G may zig-zag a boundary so that single edges run across a x b)
    n_charts, f2c, _ = charts(F, L, TT)
    pair = f2c[f].astype(np.int64) * n_charts + f2c[g]
    key, inv = np.unique(pair, return_inverse=True)
    convex = np.sign(np.bincount(inv.ravel(), weights=along, minlength=len(key)))[inv.ravel()]
    up = (-labels.sign(L[g]) * convex * size[f])[:, None] * inward
    tt = t[:, :, None] * t[:, None, :]
    C = mu * np.where(level[:, None, None], np.eye(3), np.eye(3) - tt)
    rhs = np.zeros((nW, 3))
    np.add.at(rhs, idx[f[level]], mu * up[level])
    rows = np.broadcast_to(3 * idx[f][:, None, None] + np.arange(3)[None, :, None], C.shape).ravel()
    cols = np.broadcast_to(3 * idx[f][:, None, None] + np.arange(3)[None, None, :], C.shape).ravel()
    Cb = sp.coo_matrix((C.ravel(), (rows, cols)), shape=(3 * nW, 3 * nW)).tocsr()
    M = (K + Cb + lam * sp.eye(3 * nW)).tocsc()
    u = spla.spsolve(M, (lam * target[wall] + rhs).ravel()).reshape(nW, 3)
    n = N[wall]
    u -= np.einsum("ij,ij->i", u, n)[:, None] * n
    length = np.linalg.norm(u, axis=1, keepdims=True)
    want = size[wall, None]
    out[wall] = np.where(length > 1e-12, u * (want / np.maximum(length, 1e-300)), target[wall])
    return out
