"""The boundary surface of a tet mesh as a compact triangle surface (V, F) with its edge maps.

The repair works on surface vertices only: ``F`` of the tetrahedralize stage indexes the tet vertices
``X``, interior vertices included, so the LPs would carry unused columns. This module renumbers once.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import adjacency
from ..mesh.simplices import mean_edge_length


@dataclass(frozen=True)
class Surface:
    """A closed triangle surface with the adjacency every repair module needs.

    Attributes
    ----------
    V : (nV, 3) float64
        Rest positions of the surface vertices (the input geometry, used for lengths and fidelity).
    F : (nF, 3) int32
        Triangles into V, outward.
    vert : (nV,) int32
        Id of every surface vertex in the caller's vertex array.
    E : (nE, 2) int32
        Unique sorted edges.
    F2E : (nF, 3) int32
        Edge id of edge j of face f.
    E2F : (nE, 2) int32
        The two faces of every edge.
    TT : (nF, 3) int32
        Face across edge j of face f.
    edge_length : (nE,) float64
        Edge lengths in V.
    ell : float
        Mean edge length of F in V (the unit of relative tolerances).
    diag : float
        Bounding-box diagonal of V.
    """

    V: np.ndarray
    F: np.ndarray
    vert: np.ndarray
    E: np.ndarray
    F2E: np.ndarray
    E2F: np.ndarray
    TT: np.ndarray
    edge_length: np.ndarray
    ell: float
    diag: float

    @property
    def nV(self) -> int:
        return int(self.V.shape[0])

    @property
    def nF(self) -> int:
        return int(self.F.shape[0])


def compact(X, F):
    """Renumber the vertices used by ``F`` in the order of :func:`position_order`; returns (Surface, X2V)
    with X2V = -1 for unused vertices."""
    X = np.asarray(X, dtype=np.float64)
    used = np.zeros(len(X), dtype=bool)
    used[F.ravel()] = True
    vert = np.flatnonzero(used).astype(np.int32)
    vert = vert[position_order(X[vert])]
    X2V = np.full(len(X), -1, dtype=np.int32)
    X2V[vert] = np.arange(len(vert), dtype=np.int32)
    return surface(X[vert], X2V[F], vert=vert), X2V


def position_order(P, *, rel: float = 1e-7):
    """Lexicographic (x, y, z) order of the points P (n, 3), coordinates snapped to ``rel`` x the bbox
    diagonal first, so that round-off (a mesh written to OBJ and read back) does not reorder points
    that share a coordinate, as on every axis-aligned model."""
    P = np.asarray(P, dtype=np.float64)
    if len(P) == 0:
        return np.zeros(0, dtype=np.int64)
    lo = P.min(axis=0)
    step = rel * max(float(np.linalg.norm(P.max(axis=0) - lo)), 1e-300)
    return np.lexsort(np.rint((P - lo) / step).T[::-1])


def canonical_faces(X, F):
    """Faces in an order given by the positions of their vertices alone.

    Each face is rotated (orientation kept) to start at its first vertex in :func:`position_order`,
    and the faces are sorted by their rotated vertex triples. The repair's LPs have degenerate optima
    (one jump spread over parallel cuts costs the same) and its cleanup flips independent sets chosen
    by face id, so without this the result would depend on how the caller numbered the triangles
    (the tet mesher returns a screw's boundary in another order than its input).

    Returns
    -------
    order : (nF,) int64, the caller's face of every canonical face
    F : (nF, 3) int32, the rotated faces ``F[order]``
    """
    X = np.asarray(X, dtype=np.float64)
    F = np.asarray(F)
    used = np.unique(F)
    rank = np.zeros(len(X), dtype=np.int64)
    rank[used[position_order(X[used])]] = np.arange(len(used))
    R = rank[F]
    shift = (np.argmin(R, axis=1)[:, None] + np.arange(3)) % 3
    rows = np.arange(len(F))[:, None]
    order = np.lexsort(R[rows, shift].T[::-1])
    return order, np.ascontiguousarray(F[rows, shift][order], dtype=np.int32)


def surface(V, F, *, vert=None) -> Surface:
    """Build the :class:`Surface` of an already compact (V, F)."""
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int32)
    emap = adjacency.edge_map(F)
    E2F = adjacency.edge_faces(emap.F2E, len(emap.E))
    TT, _ = adjacency.face_adjacency(F)
    length = np.linalg.norm(V[emap.E[:, 1]] - V[emap.E[:, 0]], axis=1)
    return Surface(
        V=V,
        F=F,
        vert=np.arange(len(V), dtype=np.int32) if vert is None else vert,
        E=emap.E,
        F2E=emap.F2E,
        E2F=E2F,
        TT=TT,
        edge_length=length,
        ell=mean_edge_length(V, F),
        diag=float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))),
    )
