"""Interior dihedral angles of a closed surface's edges, and what its sharp edges cost the hexes along them.

A hex with a corner on a convex edge of interior angle theta, its faces on the two sides of the edge,
has a scaled Jacobian of at most sin(theta) there; where a padding layer wraps the edge, the two layer
hexes share the angle and each gets at most sin(theta / 2). hexme_n10o's cylindrical hole leaves its
torus at 29-38 degrees: a padded mesh that follows that rim has hexes of at most 0.25-0.33 there. Before
the repair's tube collars (:mod:`stages.repair._collar`) its rim was a patchwork of polycube edges, the
bench's worst hex, 0.212, had a corner on its 38 degree stretch, and an unpadded or selectively padded
mesh lost more at the polycube edges on the smooth cylinder and torus (full layer 0.212, selective
0.056, torus-only layer 0.037, none 0.028). Collared, the rim is one convex polycube edge that the
selective layer leaves unwrapped: a fresh run's worst hex, 0.478, sits at the 28.6 degree tip, where
sin(theta) = 0.48.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from . import adjacency
from .hex_quality import HEX_EDGES
from .simplices import face_normals


def interior_dihedrals(X, F):
    """(E, degrees): the edges (k, 2) of the closed outward surface (X, F) and the interior dihedral angle
    at each, in degrees: 180 where flat, below 180 at a convex edge (a knife edge near 0), above at a
    concave one."""
    X = np.asarray(X, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    emap = adjacency.edge_map(F)
    E2F = adjacency.edge_faces(emap.F2E, len(emap.E))
    E = np.asarray(emap.E, dtype=np.int64)
    f0, f1 = E2F[:, 0], np.maximum(E2F[:, 1], 0)
    N, _ = face_normals(X, F)
    turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", N[f0], N[f1]), -1.0, 1.0)))
    third = F[f1].sum(axis=1) - E.sum(axis=1)  # the vertex of f1 off the edge
    convex = np.einsum("ij,ij->i", N[f0], X[third] - X[E[:, 0]]) < 0.0  # below the plane of f0
    return E, np.where(convex, 180.0 - turn, 180.0 + turn)


def closed_sharp_loops(X, F, below: float = 135.0):
    """The closed loops of convex edges sharper than ``below`` degrees on the closed outward surface (X, F)
    (:func:`closed_loops` of those edges)."""
    E, degrees = interior_dihedrals(X, F)
    return closed_loops(E[degrees < below], len(X))


def closed_loops(S, n):
    """The closed loops of the edge set ``S`` (k, 2) of ``n`` vertices: a list of (m,) vertex arrays in
    walking order, one per connected set of the edges in which every vertex has exactly two of them (a
    rim, not a network of creases)."""
    G = sp.coo_matrix((np.ones(len(S)), (S[:, 0], S[:, 1])), shape=(n, n))
    G = (G + G.T).tocsr()
    _, comp = connected_components(G, directed=False)
    valence = np.diff(G.indptr)
    loops = []
    for c in np.unique(comp[S[:, 0]]):  # loop over the few sharp components
        vs = np.flatnonzero(comp == c)
        if (valence[vs] != 2).any():
            continue
        walk = np.empty(len(vs), dtype=np.int64)
        walk[0], prev = vs[0], -1
        for i in range(1, len(vs)):  # a walk along one loop: its length, not the surface's size
            nb = G.indices[G.indptr[walk[i - 1]]:G.indptr[walk[i - 1] + 1]]
            walk[i] = nb[0] if nb[0] != prev else nb[1]
            prev = walk[i - 1]
        loops.append(walk)
    return loops


#: a hex corner within this x the hex's mean edge length of an input edge counts as on it
ON_EDGE = 0.25


def sharpest_edge_at(P, hex_points, X, F):
    """Interior angle (degrees) of the sharpest convex edge of the surface (X, F) that a corner of the hex
    with points ``hex_points`` (8,) of ``P`` lies on (within :data:`ON_EDGE` of its edge length); 180 when
    none does."""
    E, degrees = interior_dihedrals(X, F)
    convex = degrees < 180.0
    E, degrees = E[convex], degrees[convex]
    if not len(E):
        return 180.0
    C = np.asarray(P, dtype=np.float64)[np.asarray(hex_points)]
    reach = ON_EDGE * np.linalg.norm(C[HEX_EDGES[:, 1]] - C[HEX_EDGES[:, 0]], axis=1).mean()
    A, B = np.asarray(X)[E[:, 0]], np.asarray(X)[E[:, 1]]
    ab = B - A
    t = np.clip(np.einsum("cej,ej->ce", C[:, None] - A, ab) / np.maximum((ab * ab).sum(axis=1), 1e-300), 0.0, 1.0)
    dist = np.linalg.norm(A + t[..., None] * ab - C[:, None], axis=2).min(axis=0)  # (k,) to the nearest corner
    on = dist <= reach
    return float(degrees[on].min()) if on.any() else 180.0


def angle_bounds(degrees: float) -> tuple[float, float]:
    """(sin theta, sin theta/2): the best scaled Jacobian of a hex corner on an edge of ``degrees``, alone
    and under a padding layer that wraps the edge."""
    theta = np.radians(degrees)
    return float(np.sin(theta)), float(np.sin(theta / 2.0))
