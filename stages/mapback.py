"""Map lattice points of the polycube back to the input tet mesh (X, T) by barycentric interpolation (algorithm.md §2.5).

x(p) = sum_i bary_i X[T[t, i]] for the tet t of the polycube that holds lattice point p (the polycube and
X share connectivity). Points on the polycube boundary have a zero coordinate for the vertex opposite a
boundary face, so they land on the boundary triangles of X exactly (up to roundoff).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import adjacency, checks
from .mesh.errors import InvalidMeshError
from .mesh.hex_quality import scaled_jacobian
from .mesh.hexmesh import boundary_quads

VERSION = 2


@dataclass(frozen=True)
class MapbackMetrics:
    n_hex: int
    n_points: int
    min_sj: float                  # 8-corner scaled Jacobian of the raw hexes (stages/mesh/hex_quality.py)
    mean_sj: float
    n_inverted: int                # hexes with SJ <= 0
    boundary_distance_rel: float   # max distance of hex-boundary points to the boundary of (X, T) / bbox diagonal


@dataclass(frozen=True)
class MapbackResult:
    P: np.ndarray                  # (nP, 3) float64 hex points in the input's space
    H: np.ndarray                  # (nH, 8) int32 hexes, VTK order (a copy of the input H)
    metrics: MapbackMetrics


def mapback(X, T, point_tet, point_bary, H) -> MapbackResult:
    """Hex points in the input's space from lattice points located in the polycube's tets.

    Parameters
    ----------
    X : (nX, 3) float64
        Tet vertices in the input's space (same connectivity as the polycube).
    T : (nT, 4) int32
    point_tet : (nP,) int32
        Tet of each lattice point (voxelize).
    point_bary : (nP, 4) float64
        Barycentric coordinates of each lattice point in its tet.
    H : (nH, 8) int32
        Hexes into the lattice points, VTK order.

    Returns
    -------
    MapbackResult
    """
    import igl

    X = checks.as_points(X, name="X")
    T = checks.as_simplices(T, 4, len(X), name="T")
    point_tet = np.ascontiguousarray(point_tet, dtype=np.int32).ravel()
    if point_tet.size and (point_tet.min() < 0 or point_tet.max() >= len(T)):
        raise InvalidMeshError(f"point_tet references tets outside [0, {len(T)}).")
    point_bary = np.ascontiguousarray(point_bary, dtype=np.float64)
    if point_bary.shape != (len(point_tet), 4):
        raise InvalidMeshError(f"point_bary must have shape ({len(point_tet)}, 4), got {point_bary.shape}.")
    H = checks.as_simplices(H, 8, len(point_tet), name="H")

    P = np.einsum("pi,pij->pj", point_bary, X[T[point_tet]])
    sj = scaled_jacobian(P, H)
    Fb, _, _ = adjacency.boundary_facets(T)
    Q, _ = boundary_quads(H)
    on = np.unique(Q.ravel())
    d2, _, _ = igl.point_mesh_squared_distance(P[on], X, Fb.astype(np.int64))
    diag = float(np.linalg.norm(X.max(axis=0) - X.min(axis=0)))
    metrics = MapbackMetrics(
        n_hex=len(H),
        n_points=len(P),
        min_sj=float(sj.min()) if len(sj) else 0.0,
        mean_sj=float(sj.mean()) if len(sj) else 0.0,
        n_inverted=int(np.sum(sj <= 0)),
        boundary_distance_rel=float(np.sqrt(d2.max()) / diag) if len(on) else 0.0,
    )
    return MapbackResult(P=np.ascontiguousarray(P), H=np.ascontiguousarray(H), metrics=metrics)
