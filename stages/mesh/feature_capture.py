"""Sharp feature curves of the input captured by chains of hex boundary edges.

Where no polycube edge follows an input feature curve (a chamfer whose two sides got one label, the grid
mesher's staircase), the hex boundary crosses the curve and its points, projected onto the nearest
face, cut the edge off: the largest distances from the input to the hex surface sit on such curves
(the bench's hexme_i12o_s5: every input vertex more than 1 % of the bbox diagonal away lies on a
feature curve, 0.66 hex edges inside it). Capturing a curve means finding the chain of hex boundary
edges that runs closest along it (a shortest path whose edge costs grow with the distance to the
curve) and putting the chain's points on it, its ends on the curve's corners.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from .hexmesh import QUAD_EDGES

#: cost of a hex edge on a path: its length plus this times the mean distance of its ends from the curve
DISTANCE_WEIGHT = 4.0


def feature_chains(E):
    """The curves of a feature edge set: list of (edges (k, 2), ends (0 or 2,) vertex ids).

    A curve runs between vertices where the edge count is not 2 (corners and loose ends); a closed loop
    of degree-2 vertices has no ends.
    """
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    if not len(E):
        return []
    n = int(E.max()) + 1
    deg = np.bincount(E.ravel(), minlength=n)
    # two feature edges belong to one curve when they share a vertex of degree 2
    inner = np.flatnonzero(deg == 2)
    at = np.repeat(np.arange(len(E)), 2)
    v = E.ravel()
    keep = deg[v] == 2
    order = np.argsort(v[keep], kind="stable")
    pairs = at[keep][order].reshape(-1, 2) if len(inner) else np.zeros((0, 2), dtype=np.int64)
    g = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(E), len(E)))
    _, label = csgraph.connected_components(g, directed=False)
    chains = []
    for c in np.unique(label):
        edges = E[label == c]
        count = np.bincount(edges.ravel(), minlength=n)
        ends = np.flatnonzero((count == 1) | ((count >= 1) & (deg != 2)))
        chains.append((edges, ends[:2] if len(ends) >= 2 else ends[:0]))
    return chains


def capture_features(P, Q, X, E, *, reach: float = 1.0):
    """Hex boundary points (``Q``'s) put on the input feature curves (edges ``E`` of ``X``).

    For every curve (:func:`feature_chains`), the chain of quad edges from the hex point nearest its one
    end to the one nearest its other end (a closed loop: from one vertex to the farthest and back the
    other way) that costs least, each edge costing its length plus :data:`DISTANCE_WEIGHT` times the
    distance of its ends from the curve, through points within ``reach`` mean quad edges of the curve
    and not on a chain found before. Corners take the nearest hex point once, for all their curves.

    Returns
    -------
    P : (nP, 3) the points with the chains' points moved onto their curves (ends onto the curve's end
    vertices); edges : (k, 2) int hex point pairs along the captured curves.
    """
    P = np.array(P, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.int64)
    X = np.asarray(X, dtype=np.float64)
    chains = feature_chains(E)
    if not len(Q) or not chains:
        return P, np.zeros((0, 2), dtype=np.int64)
    e = np.sort(Q[:, QUAD_EDGES].reshape(-1, 2), axis=1)
    e = np.unique(e, axis=0)
    h = float(np.mean(np.linalg.norm(P[e[:, 1]] - P[e[:, 0]], axis=1)))
    boundary = np.unique(Q)
    corner_keys = quad_corner_keys(Q, len(P))
    tree = cKDTree(P[boundary])
    taken = np.zeros(len(P), dtype=bool)  # interior points of chains already found
    anchors: dict[int, int] = {}  # input end vertex -> hex point
    found = []

    def anchor(v):
        if v not in anchors:
            d, i = tree.query(X[v])
            anchors[v] = int(boundary[i]) if d <= reach * h else -1
        return anchors[v]

    for edges, ends in chains:
        seg_length = np.linalg.norm(X[edges[:, 1]] - X[edges[:, 0]], axis=1)
        length = float(seg_length.sum())
        verts = np.unique(edges)
        radius = reach * h + 0.5 * float(seg_length.max())
        hits = tree.query_ball_point(X[verts], radius)
        near = boundary[np.unique(np.concatenate([np.asarray(i, dtype=np.int64) for i in hits]))]
        d_near, c_near = closest_on_edges(P[near], X, edges)
        if len(ends) == 2:
            a, b = anchor(int(ends[0])), anchor(int(ends[1]))
            targets = {a: X[ends[0]], b: X[ends[1]]}
        else:  # a loop: from its first vertex to the farthest one, both ways
            far = verts[np.argmax(np.linalg.norm(X[verts] - X[verts[0]], axis=1))]
            a, b = anchor(int(verts[0])), anchor(int(far))
            targets = {}
        if a < 0 or b < 0 or a == b:
            continue
        ok = (d_near <= reach * h) & (~taken[near] | np.isin(near, (a, b)))
        if not (np.isin(a, near[ok]) and np.isin(b, near[ok])):
            continue
        paths = _cheapest_paths(P, e, near[ok], d_near[ok], a, b, loop=len(ends) != 2,
                                max_edges=3.0 * length / h + 4)
        for path in paths:
            taken[path[1:-1]] = True
            path = _without_quad_turns(path, corner_keys, len(P))
            inner = path[1:-1]
            P[inner] = c_near[ok][np.searchsorted(near[ok], inner)]
            found.append(np.column_stack([path[:-1], path[1:]]))
        if paths:
            for p, x in targets.items():
                P[p] = x
    edges_out = np.unique(np.sort(np.vstack(found), axis=1), axis=0) if found else np.zeros((0, 2), dtype=np.int64)
    return P, edges_out


def _without_quad_turns(path, corner_keys, n):
    """``path`` without the points where it turns inside one quad (a, b, c three corners of a quad): put
    on a straight curve, such a quad would fold flat; without b, the curve follows its diagonal a-c.

    A staircase of hex edges along a curve that no hex edge line follows (the grid mesher's, or a
    polycube's where no chart boundary runs) turns at every other point."""
    keep = np.ones(len(path), dtype=bool)
    last = 0
    for i in range(1, len(path) - 1):
        a, b, c = sorted((int(path[last]), int(path[i]), int(path[i + 1])))
        if (a * n + b) * n + c in corner_keys:
            keep[i] = False
        else:
            last = i
    return path[keep]


def quad_corner_keys(Q, n):
    """The set of keys ``(a * n + b) * n + c`` of every three corners a < b < c of a quad of ``Q`` (``n``
    points): where a path a-b-c turns inside one quad (:func:`_without_quad_turns`)."""
    T = np.sort(np.asarray(Q, dtype=np.int64)[:, [[0, 1, 2], [1, 2, 3], [2, 3, 0], [3, 0, 1]]], axis=2).reshape(-1, 3)
    return set(((T[:, 0] * n + T[:, 1]) * n + T[:, 2]).tolist())


def _cheapest_paths(P, e, nodes, d, a, b, *, loop, max_edges):
    """The cheapest path from ``a`` to ``b`` through the sorted ``nodes`` (at distances ``d`` from the
    curve) along the quad edges ``e``, None when it takes more than ``max_edges`` edges (a detour, not a
    chain along the curve); with ``loop`` a second one avoiding the first's inner points (the other half
    of a closed curve)."""
    index = -np.ones(len(P), dtype=np.int64)
    index[nodes] = np.arange(len(nodes))
    sub = e[(index[e[:, 0]] >= 0) & (index[e[:, 1]] >= 0)]
    ia, ib = index[sub[:, 0]], index[sub[:, 1]]
    cost = np.linalg.norm(P[sub[:, 1]] - P[sub[:, 0]], axis=1) + DISTANCE_WEIGHT * 0.5 * (d[ia] + d[ib])
    paths = []
    blocked = np.zeros(len(nodes), dtype=bool)
    for _ in range(2 if loop else 1):
        use = ~(blocked[ia] | blocked[ib])
        g = sp.coo_matrix((cost[use], (ia[use], ib[use])), shape=(len(nodes),) * 2).tocsr()
        dist, pred = csgraph.dijkstra(g, directed=False, indices=index[a], return_predecessors=True)
        if not np.isfinite(dist[index[b]]):
            break
        walk = [index[b]]
        while walk[-1] != index[a]:
            walk.append(pred[walk[-1]])
        if len(walk) - 1 > max_edges:
            break
        path = nodes[np.array(walk[::-1])]
        paths.append(path)
        blocked[index[path[1:-1]]] = True
    return paths


def closest_on_edges(points, X, edges):
    """(n,) distances from ``points`` to the nearest of the segments ``edges`` of ``X`` and (n, 3) the
    closest points (libigl's AABB tree over the segments)."""
    import igl

    tree = igl.AABB()
    X = np.ascontiguousarray(X, dtype=np.float64)
    edges = np.ascontiguousarray(edges, dtype=np.int64)
    tree.init(X, edges)
    d2, _, closest = tree.squared_distance(X, edges, np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3))
    return np.sqrt(np.maximum(d2, 0.0)), closest
