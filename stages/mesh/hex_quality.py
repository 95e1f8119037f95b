"""Quality of (nH, 8) VTK-ordered hexahedra: 8-corner scaled Jacobian, and surface Hausdorff distance.

Scaled Jacobian (algorithm.md §2.6.4): at each of the 8 corners take the three incident edge vectors in
right-handed order, normalise them, and take the determinant; the hex SJ is the minimum over the 8
corners. This is the evocube / robustPolycube definition. Verdict additionally evaluates the Jacobian at
the hex centre; hexcube does **not** (a hex with all 8 corner SJ = 1 is a parallelepiped with right angles).
SJ = 1 for a rectangular box, < 1 when sheared, <= 0 when a corner is inverted or degenerate.
"""
from __future__ import annotations

import numba
import numpy as np

from .simplices import face_normals

#: VTK hexahedron corner offsets (unit cube): bottom 0-3 counter-clockwise seen from +z, top 4-7 above them
HEX_CORNERS = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.int32
)

#: for corner c, its three neighbours (e1, e2, e3) with det[e1, e2, e3] > 0 on the unit cube
CORNER_NEIGHBOURS = np.array(
    [[1, 3, 4], [2, 0, 5], [3, 1, 6], [0, 2, 7], [7, 5, 0], [4, 6, 1], [5, 7, 2], [6, 4, 3]], dtype=np.int32
)

#: the 6 faces of a VTK hex, each ordered so that its normal ((p1-p0) x (p3-p0)) points outward
HEX_FACES = np.array(
    [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]], dtype=np.int32
)

#: the 12 edges of a VTK hex
HEX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]], dtype=np.int32
)


def hex_edges(H):
    """(nE, 2) the edges of the hexes H, each once, as sorted point-id pairs."""
    return np.unique(np.sort(np.asarray(H)[:, HEX_EDGES].reshape(-1, 2), axis=1), axis=0)


def _corner_edges():
    """(8, 3) the HEX_EDGES id of each corner's three edges (in CORNER_NEIGHBOURS order) and (8,) the
    sign that turns the determinant of those edges as stored (first point to second) into the corner's."""
    edge_id = {}
    for i, (a, b) in enumerate(HEX_EDGES.tolist()):
        edge_id[a, b], edge_id[b, a] = (i, 1.0), (i, -1.0)
    pairs = [[edge_id[c, int(n)] for n in CORNER_NEIGHBOURS[c]] for c in range(8)]
    return (np.array([[i for i, _ in row] for row in pairs]),
            np.array([np.prod([sign for _, sign in row]) for row in pairs]))


_CORNER_EDGE, _CORNER_SIGN = _corner_edges()


def corner_jacobians(P, H):
    """(nH, 8) scaled Jacobian of every corner of every hex.

    Parameters
    ----------
    P : (nP, 3) float64
    H : (nH, 8) int, VTK order

    Returns
    -------
    (nH, 8) float64 in [-1, 1]; a corner with a zero-length edge gets -1 (degenerate counts as inverted).

    Notes
    -----
    One compiled loop over the hexes: the 12 edges of a hex are normalised once and shared by the two
    corners at their ends (negating an edge is exact, so every value is the one of normalising each
    corner's three edge vectors). The min-SJ search calls this on sets of a few hundred hexes tens of
    thousands of times per mesh, where numpy spent its time on the calls: 300 hexes in 30 us instead of
    300 us.
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    H = np.ascontiguousarray(H)
    out = np.empty((len(H), 8))
    _corner_jacobians(P, H, HEX_EDGES, _CORNER_EDGE, _CORNER_SIGN, out)
    return out


@numba.njit(cache=True, error_model="numpy")
def _corner_jacobians(P, H, edges, corner_edge, corner_sign, out):  # pragma: no cover - compiled
    e = np.empty((12, 3))
    nonzero = np.empty(12, dtype=np.bool_)
    for h in range(H.shape[0]):
        for k in range(12):
            a, b = H[h, edges[k, 0]], H[h, edges[k, 1]]
            x, y, z = P[b, 0] - P[a, 0], P[b, 1] - P[a, 1], P[b, 2] - P[a, 2]
            n = np.sqrt(x * x + y * y + z * z)
            nonzero[k] = n > 0
            d = n if n > 0 else 1.0
            e[k, 0], e[k, 1], e[k, 2] = x / d, y / d, z / d
        for c in range(8):
            i, j, k = corner_edge[c, 0], corner_edge[c, 1], corner_edge[c, 2]
            if not (nonzero[i] and nonzero[j] and nonzero[k]):
                out[h, c] = -1.0
                continue
            jk_x = e[j, 1] * e[k, 2] - e[j, 2] * e[k, 1]
            jk_y = e[j, 2] * e[k, 0] - e[j, 0] * e[k, 2]
            jk_z = e[j, 0] * e[k, 1] - e[j, 1] * e[k, 0]
            out[h, c] = (e[i, 0] * jk_x + e[i, 1] * jk_y + e[i, 2] * jk_z) * corner_sign[c]


def scaled_jacobian(P, H):
    """(nH,) hex scaled Jacobian = min over the 8 corners (no centre Jacobian; see module docstring).

    Examples
    --------
    >>> scaled_jacobian(HEX_CORNERS.astype(float), np.arange(8)[None]).tolist()
    [1.0]
    """
    if len(H) == 0:
        return np.zeros(0)
    return corner_jacobians(P, H).min(axis=1)


def vertex_min_jacobian(sj, H, nP):
    """(nP,) minimum hex SJ over the hexes incident to each point (+inf for unused points)."""
    out = np.full(nP, np.inf)
    np.minimum.at(out, np.asarray(H).ravel(), np.repeat(sj, 8))
    return out


def quads_to_triangles(Q):
    """(2 nQ, 3) triangles splitting each quad along its 0-2 diagonal (same orientation)."""
    Q = np.asarray(Q)
    return np.concatenate([Q[:, [0, 1, 2]], Q[:, [0, 2, 3]]]).astype(np.int64)


def hausdorff_rel(PA, FA, VB, FB):
    """Symmetric vertex-to-surface Hausdorff distance between two triangle surfaces, / bbox diagonal of B.

    max(min(va, B), min(vb, A)) over the vertices referenced by FA and FB (as ``igl.hausdorff``, which
    would also sample unreferenced vertices): see :func:`surface_distances`.
    """
    return relative_hausdorff(*surface_distances(PA, FA, VB, FB))


def relative_hausdorff(dA, dB, diag):
    """The symmetric Hausdorff distance / ``diag`` from the one-sided distances of :func:`surface_distances`."""
    return max(float(dA.max(initial=0.0)), float(dB.max(initial=0.0))) / diag


#: most lattice divisions of one triangle's edge in :func:`surface_samples` (a memory guard)
MAX_SAMPLE_DIVISIONS = 64


def surface_samples(V, F, spacing: float):
    """Points covering the triangle surface (V, F) about ``spacing`` apart, and their area weights.

    Each triangle gets the barycentric lattice of k + 1 points per edge, its corners included, with k
    = ceil(longest edge / spacing) (at most :data:`MAX_SAMPLE_DIVISIONS`); each of its points weighs
    its area over their count. A point that several triangles give (a shared corner) is kept once with
    their weights summed: on a finely triangulated input many lattice points are shared corners (the
    kitten at a quarter of a hex edge: 197 k lattice points, 112 k distinct). Returns (points (n, 3),
    weights (n,))."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    tri = V[F]
    longest = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    k = np.clip(np.ceil(longest / spacing), 1, MAX_SAMPLE_DIVISIONS).astype(np.int64)
    _, area = face_normals(V, F)
    points, weights = [], []
    for divisions in np.unique(k):  # a few distinct counts; each is one vectorised lattice
        a, b = np.meshgrid(np.arange(divisions + 1), np.arange(divisions + 1), indexing="ij")
        inside = a + b <= divisions
        bary = np.stack([a[inside], b[inside], divisions - a[inside] - b[inside]], axis=1) / divisions
        sel = k == divisions
        points.append(np.einsum("sj,fjd->fsd", bary, tri[sel]).reshape(-1, 3))
        weights.append(np.repeat(area[sel] / len(bary), len(bary)))
    points, inverse = np.unique(np.vstack(points), axis=0, return_inverse=True)
    return points, np.bincount(inverse.ravel(), weights=np.concatenate(weights), minlength=len(points))


def surface_diagonal(V, F):
    """Bounding-box diagonal of the vertices of V that the triangles F use."""
    used = np.asarray(V)[np.unique(F)]
    return float(np.linalg.norm(used.max(axis=0) - used.min(axis=0)))


def sampled_surface_fit(PA, FA, VB, FB, spacing: float, q: float = 0.99, samples=None):
    """(Hausdorff distance, area-weighted ``q`` quantile of the distance from B to A), both / the bbox
    diagonal of B, with B sampled ``spacing`` apart (:func:`surface_samples`, or ``samples``, its
    (points, weights) for B and ``spacing``, when the caller measures several surfaces against one B) and
    A at its vertices.

    The vertex-sampled measure (:func:`hausdorff_rel`, and until 2026-12-23 the quantile) misses what lies
    between B's vertices: a CAD input of a few large triangles whose edge between two corners the hex
    surface cuts off (hexme_i10o_simp's grid mesh in the ddf4415 bench: 0.73 % at the vertices, 1.43 %
    sampled at a quarter of a hex edge)."""
    import igl

    PA, VB = np.asarray(PA, dtype=np.float64), np.asarray(VB, dtype=np.float64)
    FA, FB = np.asarray(FA, dtype=np.int64), np.asarray(FB, dtype=np.int64)
    diag = surface_diagonal(VB, FB)
    points, weight = surface_samples(VB, FB, spacing) if samples is None else samples
    dB = np.sqrt(igl.point_mesh_squared_distance(points, PA, FA)[0])
    dA = np.sqrt(igl.point_mesh_squared_distance(PA[np.unique(FA)], VB, FB)[0])
    order = np.argsort(dB)
    cumulative = np.cumsum(weight[order])
    k = min(int(np.searchsorted(cumulative, q * cumulative[-1])), len(order) - 1)
    return max(float(dA.max()), float(dB.max())) / diag, float(dB[order][k]) / diag


def surface_distances(PA, FA, VB, FB):
    """Distances from the vertices of each triangle surface to the other one (libigl AABB trees).

    Returns
    -------
    dA : distances of the vertices ``np.unique(FA)`` of A to the surface B; dB : of ``np.unique(FB)``
    to A; diag : float, bounding-box diagonal of those vertices of B.
    """
    import igl

    PA, VB = np.asarray(PA, dtype=np.float64), np.asarray(VB, dtype=np.float64)
    FA, FB = np.asarray(FA, dtype=np.int64), np.asarray(FB, dtype=np.int64)
    ua, ub = np.unique(FA), np.unique(FB)
    dA = np.sqrt(igl.point_mesh_squared_distance(PA[ua], VB, FB)[0])
    dB = np.sqrt(igl.point_mesh_squared_distance(VB[ub], PA, FA)[0])
    return dA, dB, surface_diagonal(VB, FB)
