"""Ascending-loop witness of an infeasible dimension on a labelled surface (algorithm.md §4.4).

Vertices tied by horizontal faces (labelled ±d) are contracted into classes; every pair of vertices
of a wall face that rises steeply along e_d in the geometry G gives an arc "lower -> higher". A strongly
connected component with at least one arc that contains a horizontal class is a loop that climbs and
comes back to where it started: the Sokolov-Ray obstruction (e.g. the ramp of a ring with a step).
Heuristic explanation only (error messages, reports, restricting the slack LP); the LP is authoritative.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..mesh import labels
from ..mesh.adjacency import grow_vertices
from ._axis_lp import horizontal_classes


@dataclass(frozen=True)
class Witness:
    """Faces on ascending loops of dimension ``axis``.

    horizontal_faces : (k,) int32, horizontal faces whose class lies on a loop.
    wall_faces : (m,) int32, wall faces carrying an arc of a loop.
    n_loops : int, number of strongly connected components found.
    """

    axis: int
    horizontal_faces: np.ndarray
    wall_faces: np.ndarray
    n_loops: int


def ascending_loops(G, F, L, d, *, rise_rel: float = 0.5, steep_deg: float = 30.0, ell: float | None = None) -> Witness:
    """Ascending loops of dimension ``d`` in geometry ``G`` (see the module docstring).

    Parameters
    ----------
    G : (nV, 3) float64
        Geometry in which walls are walls (the input or the deformed surface, not a polycube in which
        the offending wall has collapsed).
    F : (nF, 3) int32; L : (nF,) int8
    d : int
        Dimension 0..2.
    rise_rel : float
        Minimum rise of an arc along e_d, relative to the mean edge length ``ell``.
    steep_deg : float
        Minimum elevation angle of an arc.
    """
    nV = len(G)
    if ell is None:
        ell = float(np.linalg.norm(G[np.roll(F, -1, axis=1)] - G[F], axis=2).mean())
    k, cls = horizontal_classes(F, L, d, nV)
    wall = np.flatnonzero(labels.axis(L) != d)
    pairs = np.array([[0, 1], [1, 2], [2, 0]])
    u = F[wall][:, pairs[:, 0]].ravel()
    v = F[wall][:, pairs[:, 1]].ravel()
    face = np.repeat(wall, 3)
    delta = G[v] - G[u]
    rise = delta[:, d]
    flat = np.linalg.norm(np.delete(delta, d, axis=1), axis=1)
    steep = np.abs(rise) >= np.tan(np.radians(steep_deg)) * flat
    up = steep & (np.abs(rise) >= rise_rel * ell)
    # orient every steep pair from low to high
    lo = np.where(rise > 0, cls[u], cls[v])[up]
    hi = np.where(rise > 0, cls[v], cls[u])[up]
    face = face[up]
    g = sp.csr_matrix((np.ones(lo.size), (lo, hi)), shape=(k, k))
    n_scc, scc = connected_components(g, directed=True, connection="strong")
    size = np.bincount(scc, minlength=n_scc)
    # an arc inside one SCC (a self-loop counts) marks it as a loop
    inner = scc[lo] == scc[hi]
    on_loop = np.zeros(n_scc, dtype=bool)
    on_loop[scc[lo[inner]]] = True
    hor_faces = np.flatnonzero(labels.axis(L) == d)
    hor_cls = np.zeros(k, dtype=bool)
    hor_cls[cls[F[hor_faces, 0]]] = True
    has_hor = np.zeros(n_scc, dtype=bool)
    has_hor[scc[hor_cls]] = True
    loop = on_loop & has_hor & ((size > 1) | on_loop)
    w_hor = hor_faces[loop[scc[cls[F[hor_faces, 0]]]]].astype(np.int32)
    w_wall = np.unique(face[inner & loop[scc[lo]]]).astype(np.int32)
    return Witness(d, w_hor, w_wall, int(loop.sum()))


def conflict_region(surf, G, L, d, *, rings: int):
    """Faces of the conflicting region of dimension ``d`` and its free horizontal faces, or None.

    The region is the horizontal faces on ascending loops plus the wall faces carrying loop arcs,
    widened by ``rings`` vertex rings over the whole surface (algorithm.md §4.9: restrict the slack LP
    to the loop charts and their walls). The free faces are the loop charts' faces: the other charts
    of the region stay flat. None when no loop is found (the witness is a heuristic: the caller then
    solves on the whole surface).

    Returns
    -------
    region : (nF,) bool; free : (nF,) bool
    """
    F = surf.F
    w = ascending_loops(G, F, L, d, ell=surf.ell)
    if w.n_loops == 0:
        return None
    free = np.zeros(len(F), dtype=bool)
    free[w.horizontal_faces] = True
    region = free.copy()
    region[w.wall_faces] = True
    if rings > 0:  # vertex-ring dilation: the faces touching the region's vertices grown by rings - 1
        on = np.zeros(surf.nV, dtype=bool)
        on[F[region].ravel()] = True
        region = grow_vertices(F, on, rings - 1)[F].any(axis=1)
    return region, free
