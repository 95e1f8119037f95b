"""Input validation of arrays and surfaces: ``as_*`` convert and return, ``require_*`` only raise.

Every function takes ``name=`` so messages name the offending argument.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import connected_components
import scipy.sparse as sp

from . import adjacency
from .errors import (
    DegenerateError,
    InvalidLabelingError,
    InvalidMeshError,
    NonManifoldError,
    OrientationError,
    first,
)
from .simplices import face_normals, signed_volume, tet_volumes


def as_points(V, *, name="V"):
    """(n, 3) float64 C-contiguous copy-free view of finite points."""
    try:
        V = np.ascontiguousarray(V, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} is not a numeric array: {exc}") from None
    if V.ndim != 2 or V.shape[1] != 3:
        raise InvalidMeshError(f"{name} must have shape (n, 3), got {V.shape}.")
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise DegenerateError(
            f"{name} has non-finite coordinates: {int(bad.sum())} vertices with NaN or inf "
            f"(first: {first(np.flatnonzero(bad))}). Fix the input file."
        )
    return V


def as_simplices(S, k, n_vertices, *, name="F"):
    """(m, k) int32 C-contiguous simplices with ids in [0, n_vertices)."""
    S = np.asarray(S)
    if S.size and not np.issubdtype(S.dtype, np.integer):
        raise TypeError(f"{name} must hold integer vertex ids, got dtype {S.dtype}.")
    S = np.ascontiguousarray(S.reshape(-1, k) if S.size == 0 else S, dtype=np.int32)
    if S.ndim != 2 or S.shape[1] != k:
        raise InvalidMeshError(f"{name} must have shape (m, {k}), got {S.shape}.")
    if S.size and (S.min() < 0 or S.max() >= n_vertices):
        raise InvalidMeshError(f"{name} references vertices outside [0, {n_vertices}).")
    return S


def as_labels(L, n_faces, *, name="L"):
    """(n_faces,) int8 labels in 0..5."""
    L = np.asarray(L)
    if L.shape != (n_faces,):
        raise InvalidLabelingError(f"{name} must have one label per face ({n_faces}), got shape {L.shape}.")
    if L.size and not np.issubdtype(L.dtype, np.integer):
        raise TypeError(f"{name} must be integers 0..5, got dtype {L.dtype}.")
    bad = (L < 0) | (L > 5)
    if bad.any():
        raise InvalidLabelingError(
            f"{name} has {int(bad.sum())} labels outside 0..5 (first faces: {first(np.flatnonzero(bad))})."
        )
    return np.ascontiguousarray(L, dtype=np.int8)


def as_surface(V, F, *, name="surface"):
    """Normalised (V, F) pair: float64 points and int32 triangles."""
    V = as_points(V, name=f"{name} vertices")
    F = as_simplices(F, 3, len(V), name=f"{name} faces")
    if len(F) == 0:
        raise InvalidMeshError(f"{name} has no triangles.")
    return V, F


def require_no_degenerate(V, F, *, name="surface", rel_area=1e-12):
    """Raise on triangles with repeated vertices, (near) zero area, or duplicates."""
    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    _, A = face_normals(V, F)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    tiny = A <= rel_area * diag**2
    bad = np.flatnonzero(rep | tiny)
    if bad.size:
        raise DegenerateError(
            f"{name} has {bad.size} degenerate triangles (zero area or repeated vertex; first: "
            f"{first(bad)}). Remove them before meshing."
        )
    key = np.sort(F, axis=1)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    dup = np.flatnonzero(cnt[inv.ravel()] > 1)
    if dup.size:
        raise DegenerateError(
            f"{name} has {dup.size} duplicate triangles (same three vertices; first: {first(dup)}). "
            "Remove the duplicates."
        )


def require_closed_manifold(F, *, name="surface"):
    """Raise unless every edge has exactly two faces, consistently oriented, and every vertex is a single fan."""
    emap = adjacency.edge_map(F)
    open_e = np.flatnonzero(emap.edge_count == 1)
    if open_e.size:
        raise NonManifoldError(
            f"{name} is not closed: {open_e.size} boundary edges (first: {first(emap.E[open_e])}). "
            "Close the holes (the surface must bound a volume)."
        )
    nm = np.flatnonzero(emap.edge_count > 2)
    if nm.size:
        raise NonManifoldError(
            f"{name} is not edge-manifold: {nm.size} edges have more than two faces "
            f"(first: {first(emap.E[nm])}). Clean the input surface before meshing."
        )
    he = adjacency.directed_edges(F)
    _, cnt = np.unique(he, axis=0, return_counts=True)
    if (cnt > 1).any():
        raise OrientationError(
            f"{name} is not consistently oriented: {int((cnt > 1).sum())} edges are used twice in the "
            "same direction. Re-orient the faces consistently."
        )
    _require_vertex_manifold(F, name=name)


def _require_vertex_manifold(F, *, name):
    """Raise when the faces around a vertex form more than one fan (pinched vertex)."""
    nF = len(F)
    TT, TTi = adjacency.face_adjacency(F)
    f = np.repeat(np.arange(nF), 3)
    j = np.tile(np.arange(3), nF)
    g = TT.ravel()
    gi = TTi.ravel()
    # edge j of f is (F[f,j], F[f,j+1]); in g the same edge is reversed: (F[g,gi+1], F[g,gi])
    a = np.concatenate([3 * f + j, 3 * f + (j + 1) % 3])
    b = np.concatenate([3 * g + (gi + 1) % 3, 3 * g + gi])
    n = 3 * nF
    graph = sp.coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    verts = F.ravel()
    fans = np.unique(np.stack([verts, comp], axis=1), axis=0)
    nfan = np.bincount(fans[:, 0], minlength=int(verts.max()) + 1)
    pinched = np.flatnonzero(nfan > 1)
    if pinched.size:
        raise NonManifoldError(
            f"{name} is not vertex-manifold: {pinched.size} vertices join separate fans of faces "
            f"(first: {first(pinched)}). Split or clean these vertices."
        )


def surface_components(F, nV):
    """Number of edge-connected components of a triangle surface and the component id of each face."""
    g = adjacency.face_graph(F)
    k, comp = connected_components(g, directed=False)
    return int(k), comp


def require_single_component(F, nV, *, name="surface"):
    k, comp = surface_components(F, nV)
    if k > 1:
        sizes = np.bincount(comp)
        raise InvalidMeshError(
            f"{name} has {k} separate components (face counts: {first(sorted(sizes.tolist(), reverse=True))}). "
            "Mesh one part at a time, or set input.allow_multiple_components = true."
        )


def require_positive_volume(V, F, *, name="surface"):
    vol = signed_volume(V, F)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    if abs(vol) <= 1e-9 * diag**3:
        raise DegenerateError(f"{name} encloses zero volume ({vol:.3g}). The surface must bound a solid.")
    if vol < 0:
        raise OrientationError(f"{name} is oriented inward (signed volume {vol:.4g}). Flip its faces.")


def require_positive_tets(X, T, *, name="tets"):
    vol = tet_volumes(X, T)
    bad = np.flatnonzero(vol <= 0)
    if bad.size:
        raise InvalidMeshError(
            f"{name} has {bad.size} non-positive tets (first: {first(bad)}, volumes {first(vol[bad])})."
        )
