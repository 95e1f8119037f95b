"""Topology and local operations on (nH, 8) VTK-ordered hex meshes: boundary quads, edges, pillowing, smoothing.

Smoothing never lowers quality: a move is kept only when, for every point it touches, the minimum
8-corner scaled Jacobian of the incident hexes does not decrease (so the global minimum never drops
and no hex gets inverted); moves are proposed for all points at once and rejected where they hurt.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .union_find import classes
from .hex_quality import HEX_EDGES, HEX_FACES, hex_edges, scaled_jacobian, vertex_min_jacobian


def boundary_quads(H):
    """(nQ, 4) int32 boundary quads, outward ((p1-p0) x (p3-p0) points out), and (nQ,) int32 hex of each."""
    H = np.asarray(H)
    faces = H[:, HEX_FACES].reshape(-1, 4)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = np.flatnonzero(counts[inverse.ravel()] == 1)
    return faces[once].astype(np.int32), (once // 6).astype(np.int32)


def quad_edge_pairs(Q):
    """Edges of a quad surface that two quads share: (k, 2) point pairs (sorted) and (k, 2) their quads.
    Non-manifold edges (more than two quads) are left out."""
    e = Q[:, QUAD_EDGES].reshape(-1, 2)
    q = np.repeat(np.arange(len(Q)), 4)
    key = np.sort(e, axis=1)
    uE, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    two = cnt[inv] == 2
    order = np.argsort(inv[two], kind="stable")
    pair_q = q[two][order].reshape(-1, 2)
    return uE[inv[two][order].reshape(-1, 2)[:, 0]], pair_q


def padding_selection(P, H, cos_feat):
    """(nQ,) bool over :func:`boundary_quads`: the smooth patches of the boundary worth a padding layer.

    The boundary splits into patches along its convex sharp edges (quad normals further apart than the
    feature angle ``cos_feat``, the neighbour quad below the quad's plane). A patch is selected when one
    of its hexes has two boundary quads nearly coplanar (an edge of the polycube landed on a smooth part
    of the surface: a hex corner of about 180 degrees that only a layer under the surface opens); the
    other patches (the flat faces of a CAD part) are better unpadded, since a layer costs them the right
    angles of their hexes along the edges. At a convex edge the layer ends cleanly, its side faces in
    the unpadded face (:func:`pillow`); at a concave one it would squeeze the hexes in the corner, so
    concave edges join their two patches.
    """
    Q, qhex = boundary_quads(H)
    _, pair_q = quad_edge_pairs(Q)
    n = unit_quad_normals(P, Q)
    smooth = np.einsum("ij,ij->i", n[pair_q[:, 0]], n[pair_q[:, 1]]) >= cos_feat
    c = P[Q].mean(axis=1)
    concave = np.einsum("ij,ij->i", n[pair_q[:, 0]], c[pair_q[:, 1]] - c[pair_q[:, 0]]) > 0
    _, patch = classes(len(Q), pair_q[smooth | concave])
    flat = smooth & (qhex[pair_q[:, 0]] == qhex[pair_q[:, 1]])
    return np.isin(patch, patch[pair_q[flat, 0]])


def edge_graph(cells, pairs, n):
    """(n x n) symmetric 0/1 CSR adjacency of points joined by the local ``pairs`` of each cell."""
    e = np.asarray(cells)[:, pairs].reshape(-1, 2)
    g = sp.csr_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    g = ((g + g.T) > 0).astype(np.float64)
    return g.tocsr()


QUAD_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])


def quad_normals(P, Q):
    """(nQ, 3) area vectors of quads (half the cross product of the diagonals)."""
    p = P[Q]
    return 0.5 * np.cross(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1])


def unit_quad_normals(P, Q):
    """(nQ, 3) unit normals of quads (zero for a degenerate quad)."""
    n = quad_normals(P, Q)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def point_normals(P, Q, n):
    """(n, 3) unit area-weighted normals of quad-surface points (zero off the surface)."""
    a = quad_normals(P, Q)
    N = np.zeros((n, 3))
    for k in range(4):
        np.add.at(N, Q[:, k], a)
    ln = np.linalg.norm(N, axis=1, keepdims=True)
    return N / np.where(ln > 0, ln, 1.0)


def pillow(P, H, *, offset: float = 0.3, max_halvings: int = 6, quads=None):
    """Add one layer of hexes under the boundary, or under the boundary quads ``quads`` selects (algorithm.md §2.6.1).

    Every boundary point is duplicated; the copy stays on the surface and becomes the new boundary, the
    original is moved inward by ``offset`` x the mean length of its boundary edges, along the mitred
    inward direction v solving n_q . v = -delta for its quad normals (least squares, so box edges and
    corners get a uniform layer). With ``quads`` (a mask over :func:`boundary_quads`), only the selected
    quads get a hex; a point on the border of the selection moves along the unselected quads around it
    (n_q . v = 0 for those), so that where the border runs along a sharp edge the new hexes' side faces
    lie in the unselected surface (selective padding, Cherchi et al. 2019). Points whose move would
    invert a hex have their offset halved, up to ``max_halvings`` times; where that is not enough, a
    point with one hex edge into the interior moves along that edge instead (again halving), and the
    rest keep their smallest offset (a thin layer that the untangler must repair; a point left in place
    would give a flat hex there). The kitten's fold-released 10 k-hex mesh: 33 inverted layer hexes
    instead of 260.

    Returns
    -------
    P2 : (nP + nB, 3) float64; H2 : (nH + nQ, 8) int32 (old hexes first); n_new : int, hexes added.
    """
    P = np.asarray(P, dtype=np.float64)
    H = np.asarray(H, dtype=np.int32)
    Q, _ = boundary_quads(H)
    nP = len(P)
    padded = np.ones(len(Q), dtype=bool) if quads is None else np.asarray(quads, dtype=bool)
    bpts = np.unique(Q[padded].ravel())
    copy_of = np.full(nP, -1, dtype=np.int64)
    copy_of[bpts] = nP + np.arange(len(bpts))
    P2 = np.vstack([P, P[bpts]])
    # new hex: bottom = inner (original) quad, top = its copy; the outward quad orders the bottom so
    # that (p1-p0) x (p3-p0) points to the top, which is the positive VTK orientation
    H_new = np.hstack([Q[padded], copy_of[Q[padded]]]).astype(np.int32)
    H2 = np.vstack([H, H_new])

    # mitred inward offset of the originals
    a = quad_normals(P, Q)
    area = np.linalg.norm(a, axis=1)
    nq = a / np.where(area > 0, area, 1.0)[:, None]
    M = np.zeros((nP, 3, 3))
    b = np.zeros((nP, 3))
    for k in range(4):
        np.add.at(M, Q[:, k], area[:, None, None] * nq[:, :, None] * nq[:, None, :])
        np.add.at(b, Q[padded, k], -area[padded, None] * nq[padded])
    elen = np.linalg.norm(P[Q[:, QUAD_EDGES[:, 1]]] - P[Q[:, QUAD_EDGES[:, 0]]], axis=2)  # (nQ, 4)
    lsum = np.zeros(nP)
    lcnt = np.zeros(nP)
    for k in range(4):
        np.add.at(lsum, Q[:, k], elen.sum(axis=1) / 4.0)
        np.add.at(lcnt, Q[:, k], 1.0)
    Mb, bb = M[bpts], b[bpts]
    w, U = np.linalg.eigh(Mb)
    keep = w > 0.05 * w[:, -1:]  # drop directions with no support (smooth surface: only the normal)
    winv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
    v = np.einsum("bij,bj,bkj,bk->bi", U, winv, U, bb)  # pseudo-inverse solve: unit-thickness mitre
    delta = offset * lsum[bpts] / lcnt[bpts]
    step = delta[:, None] * v
    scale = np.ones(len(bpts))
    was_valid = np.r_[scaled_jacobian(P, H) > 0, np.ones(len(H_new), dtype=bool)]  # hexes already inverted don't block
    # first the mitre; where every halving of it inverts a hex (a folded surface, whose quad normals leave
    # no common inward direction), along the point's one inward hex edge: that keeps its own boundary hexes
    # positive for any fraction of the edge and puts the new hexes' corners at it on the right side
    for retry in (False, True):
        if retry:
            inward = _inward_edge_steps(P, H, bpts, np.unique(Q), offset)
            swap = bad & ~np.isnan(inward[:, 0])
            if not swap.any():
                break
            step[swap], scale[swap] = inward[swap], 1.0
        for _ in range(max_halvings + 1):
            trial = P2.copy()
            trial[bpts] = P[bpts] + scale[:, None] * step
            sj = scaled_jacobian(trial, H2)
            bad_pts = np.zeros(len(P2), dtype=bool)
            bad_pts[H2[(sj <= 0) & was_valid].ravel()] = True
            bad = bad_pts[bpts]
            if not bad.any():
                break
            scale[bad] *= 0.5
        if not bad.any():
            break
    return trial, H2, len(H_new)


def _inward_edge_steps(P, H, bpts, surface, fraction):
    """(len(bpts), 3) ``fraction`` of the one hex edge from each boundary point to an interior point (NaN
    where a point has none or several: on box edges and corners of the mesh); ``surface``: every boundary point."""
    E = hex_edges(H)
    on = np.zeros(len(P), dtype=bool)
    on[surface] = True
    E = E[on[E[:, 0]] != on[E[:, 1]]]
    outer = np.where(on[E[:, 0]], E[:, 0], E[:, 1])
    inner = np.where(on[E[:, 0]], E[:, 1], E[:, 0])
    count = np.bincount(outer, minlength=len(P))
    out = np.full((len(P), 3), np.nan)
    one = count[outer] == 1
    out[outer[one]] = fraction * (P[inner[one]] - P[outer[one]])
    return out[bpts]


def accept_moves(P, H, proposal, movable, sj_old=None, *, max_rejections: int = 20):
    """Positions where every proposed move that would lower a local minimum SJ is reverted.

    Parameters
    ----------
    P : (nP, 3) current positions; H : (nH, 8); proposal : (nP, 3) proposed positions;
    movable : (nP,) bool, points allowed to move.

    Returns
    -------
    P_new : (nP, 3); sj_new : (nH,); n_moved : int.
    """
    if sj_old is None:
        sj_old = scaled_jacobian(P, H)
    nP = len(P)
    local_old = vertex_min_jacobian(sj_old, H, nP)
    moving = movable & np.any(proposal != P, axis=1)
    for _ in range(max_rejections):
        trial = np.where(moving[:, None], proposal, P)
        sj = scaled_jacobian(trial, H)
        local = vertex_min_jacobian(sj, H, nP)
        worse = local < local_old - 1e-12
        if not worse.any():
            return trial, sj, int(moving.sum())
        # revert every point of the hexes that got worse around a point whose local minimum dropped
        hurt = (sj < sj_old - 1e-12) & worse[H].any(axis=1)
        revert = np.zeros(nP, dtype=bool)
        revert[H[hurt].ravel()] = True
        if not (moving & revert).any():
            break
        moving &= ~revert
    return P.copy(), sj_old, 0


def laplacian_targets(P, graph):
    """(nP, 3) mean of the graph neighbours of each point (the point itself where it has none)."""
    deg = np.asarray(graph.sum(axis=1)).ravel()
    mean = graph @ P
    has = deg > 0
    out = P.copy()
    out[has] = mean[has] / deg[has, None]
    return out


def hex_edges_graph(H, n):
    return edge_graph(H, HEX_EDGES, n)
