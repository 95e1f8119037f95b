"""Adjacency of (nF, 3) triangle lists and (nT, 4) tet lists, by sorting (no loops over elements).

Convention (everywhere in hexcube): edge j of face f joins F[f, j] and F[f, (j + 1) % 3].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

#: local facets of a tet, each ordered so that its normal points out of a positive tet
TET_FACETS = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]], dtype=np.int32)


@dataclass(frozen=True)
class EdgeMap:
    """Unique edges of a triangle list.

    E : (nE, 2) int32, sorted rows (E[:, 0] < E[:, 1]), lexicographic order.
    F2E : (nF, 3) int32, edge id of edge j of face f.
    edge_count : (nE,) int32, number of faces using each edge (2 on a closed manifold).
    """

    E: np.ndarray
    F2E: np.ndarray
    edge_count: np.ndarray


def edge_keys(E, n):
    """(k,) int64 keys ``a * n + b`` of the undirected edges ``E`` (k, 2) with a < b, n > every vertex id:
    equal for the same edge either way round, so edge sets compare with np.isin / np.unique."""
    E = np.sort(np.asarray(E, dtype=np.int64).reshape(-1, 2), axis=1)
    return E[:, 0] * n + E[:, 1]


def directed_edges(F):
    """(3 nF, 2) directed half-edges, row 3 f + j = (F[f, j], F[f, (j+1)%3])."""
    F = np.asarray(F)
    return np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)


def edge_map(F) -> EdgeMap:
    """Unique undirected edges of ``F`` and the face-to-edge map."""
    he = directed_edges(F)
    key = np.sort(he, axis=1)
    E, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return EdgeMap(
        E=E.astype(np.int32),
        F2E=inverse.reshape(-1, 3).astype(np.int32),
        edge_count=counts.astype(np.int32),
    )


def edge_faces(F2E, nE):
    """(nE, 2) int32 faces of each edge of a closed manifold (-1 where an edge has one face).

    Edges used by more than two faces keep the first two; check manifoldness first.
    """
    nF = F2E.shape[0]
    e = F2E.ravel()
    f = np.repeat(np.arange(nF, dtype=np.int32), 3)
    order = np.argsort(e, kind="stable")
    e, f = e[order], f[order]
    start = np.searchsorted(e, np.arange(nE))
    E2F = np.full((nE, 2), -1, dtype=np.int32)
    E2F[:, 0] = f[start]
    second = start + 1
    ok = (second < e.size) & (e[np.minimum(second, e.size - 1)] == np.arange(nE))
    E2F[ok, 1] = f[second[ok]]
    return E2F


def face_adjacency(F):
    """Face-face adjacency across edges.

    Returns
    -------
    TT : (nF, 3) int32
        TT[f, j] = face across edge j of f, -1 if none.
    TTi : (nF, 3) int32
        Index of the shared edge inside TT[f, j], -1 if none.
    """
    F = np.asarray(F)
    nF = F.shape[0]
    emap = edge_map(F)
    E2F = edge_faces(emap.F2E, emap.E.shape[0])
    f = np.repeat(np.arange(nF, dtype=np.int32), 3).reshape(nF, 3)
    e = emap.F2E
    a, b = E2F[e, 0], E2F[e, 1]
    TT = np.where(a == f, b, a).astype(np.int32)
    TTi = np.full((nF, 3), -1, dtype=np.int32)
    has = TT >= 0
    # local index of edge e inside the neighbour: where its F2E row equals e
    nb_rows = emap.F2E[np.where(has, TT, 0)]
    TTi[has] = np.argmax(nb_rows == e[:, :, None], axis=2)[has]
    return TT, TTi


def vertex_faces(F, nV):
    """CSR (nV x nF) incidence matrix: row v holds the faces using v (value 1)."""
    F = np.asarray(F)
    nF = F.shape[0]
    rows = F.ravel()
    cols = np.repeat(np.arange(nF), F.shape[1])
    return sp.csr_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(nV, nF))


def face_graph(F, mask=None):
    """Sparse symmetric (nF x nF) face adjacency across edges; ``mask`` (nF, 3) keeps some edges only."""
    TT, _ = face_adjacency(F)
    nF = TT.shape[0]
    f = np.repeat(np.arange(nF), 3).reshape(nF, 3)
    keep = TT >= 0 if mask is None else (TT >= 0) & mask
    g = sp.csr_matrix((np.ones(keep.sum(), dtype=np.int8), (f[keep], TT[keep])), shape=(nF, nF))
    return g.maximum(g.T)


def boundary_facets(T):
    """Boundary triangles of a tet mesh, outward for positive tets.

    Returns
    -------
    F : (nF, 3) int32 boundary faces
    bface_tet : (nF,) int32 tet of each face
    bface_local : (nF,) int32 local facet index 0..3 (the face opposite local vertex k)
    """
    T = np.asarray(T)
    nT = T.shape[0]
    faces = T[:, TET_FACETS].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = counts[inverse.ravel()] == 1
    idx = np.flatnonzero(once)
    return (
        faces[idx].astype(np.int32),
        (idx // 4).astype(np.int32),
        (idx % 4).astype(np.int32),
    )


def tet_edges(T):
    """(nE, 2) int32 unique sorted edges of a tet mesh."""
    T = np.asarray(T)
    pairs = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
    e = np.sort(T[:, pairs].reshape(-1, 2), axis=1)
    return np.unique(e, axis=0).astype(np.int32)


def grow_vertices(cells, mask, rings):
    """(nV,) bool ``mask`` grown by ``rings`` cell rings: each ring adds every vertex of a cell that has a
    marked vertex (cells: (n, k) int, triangles, tets or hexes). ``mask`` is not modified.

    Examples
    --------
    >>> grow_vertices(np.array([[0, 1, 2], [2, 3, 4]]), np.array([1, 0, 0, 0, 0, 0], bool), 2).tolist()
    [True, True, True, True, True, False]
    """
    cells = np.asarray(cells)
    mask = np.array(mask, dtype=bool)
    marked = np.count_nonzero(mask)
    for _ in range(rings):
        mask[cells[mask[cells].any(axis=1)].ravel()] = True
        # a ring that adds nothing is the fixpoint: callers pass rings = n_vertices for "the whole
        # component" (the polycube's second untangling pass: 13 s a call on 54 k tets before this stop)
        grown = np.count_nonzero(mask)
        if grown == marked:
            break
        marked = grown
    return mask
