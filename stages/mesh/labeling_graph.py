"""Charts, boundaries and corners of a labelled closed triangle surface (V, F, L) (algorithm.md §5.1, §5.4).

Everything is built in O(nF) with sorting and scatter operations; the only sequential part, ordering the
boundary edges into chains, is done by pointer jumping (list ranking) in a vectorised loop of
O(log chain length) rounds.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import adjacency, labels, strict, union_find
from .simplices import face_normals


@dataclass(frozen=True)
class LabelingGraph:
    """The labelling graph of a closed, outward, vertex-manifold surface.

    Attributes
    ----------
    TT : (nF, 3) int32
        Face adjacency across edge j (from :func:`adjacency.face_adjacency`), kept for editors.
    facet2chart : (nF,) int32
        Chart of every face. A chart is an edge-connected set of faces with one label.
    chart_label : (nC,) int8
        Label of every chart.
    chart_area : (nC,) float64
        Area of every chart (on the given V).
    chart_boundaries : (nC,) int32
        Number of boundaries of every chart (boundaries, not neighbour charts: a chart meeting the same
        neighbour along two boundaries counts two).
    chart_ptr, chart_facets : (nC + 1,), (nF,) int32
        CSR list of the faces of every chart (ascending face ids).
    boundary_ptr, boundary_vertices : (nB + 1,), (nB + Σ K_b,) int32
        CSR ordered vertex chains. Boundary b with K_b edges has K_b + 1 vertices
        ``boundary_vertices[boundary_ptr[b]:boundary_ptr[b + 1]]``; a closed loop repeats its first vertex
        at the end, so the count is K_b + 1 in every case.
    boundary_edge_ptr, boundary_halfedges : (nB + 1,), (Σ K_b,) int32
        CSR ordered half-edges ``3 f + j`` (edge j of face f, from F[f, j] to F[f, (j+1) % 3]) of each
        boundary; face f lies in the left chart ``boundary_charts[b, 0]``.
    boundary_charts : (nB, 2) int32
        Left and right chart of every boundary (left < right).
    boundary_axis : (nB,) int8
        Axis the boundary runs along, ``3 - axis(l) - axis(r)``, or -1 when the two labels are opposite.
    boundary_closed : (nB,) bool
        True for a corner-less closed loop.
    boundary_ends : (nB, 2) int32
        Start and end corner vertex (-1 for closed loops).
    boundary_length : (nB,) float64
        Length of every boundary (on the given V).
    vertex_valence : (nV,) int32
        Number of boundary edges incident to every vertex.
    corners : (nK,) int32
        Vertices with at least 3 incident boundary edges, ascending.
    corner_axis_counts : (nK, 3) int32
        Number of incident boundaries (ends, so a boundary leaving and returning counts twice) per axis.
    corner_opposite : (nK,) int32
        Number of incident boundaries between opposite labels.

    Notes
    -----
    Corners are counted per vertex; on a vertex-manifold surface (required by every stage) the vertex
    ring is a single fan, so this is the per-ring count of validity-first's ``VertexRingWithBoundaries``.
    """

    TT: np.ndarray
    facet2chart: np.ndarray
    chart_label: np.ndarray
    chart_area: np.ndarray
    chart_boundaries: np.ndarray
    chart_ptr: np.ndarray
    chart_facets: np.ndarray
    boundary_ptr: np.ndarray
    boundary_vertices: np.ndarray
    boundary_edge_ptr: np.ndarray
    boundary_halfedges: np.ndarray
    boundary_charts: np.ndarray
    boundary_axis: np.ndarray
    boundary_closed: np.ndarray
    boundary_ends: np.ndarray
    boundary_length: np.ndarray
    vertex_valence: np.ndarray
    corners: np.ndarray
    corner_axis_counts: np.ndarray
    corner_opposite: np.ndarray

    @property
    def n_charts(self) -> int:
        return int(self.chart_label.shape[0])

    @property
    def n_boundaries(self) -> int:
        return int(self.boundary_axis.shape[0])

    @property
    def n_corners(self) -> int:
        return int(self.corners.shape[0])

    def boundary(self, b):
        """Ordered vertex ids of boundary ``b`` (closed loops repeat the first vertex)."""
        return self.boundary_vertices[self.boundary_ptr[b] : self.boundary_ptr[b + 1]]


def charts(F, L, TT=None):
    """Chart id of every face: connected components of faces joined across equal-label edges.

    Returns
    -------
    nC : int
    facet2chart : (nF,) int32
    TT : (nF, 3) int32
    """
    if TT is None:
        TT, _ = adjacency.face_adjacency(F)
    nF = len(F)
    f = np.repeat(np.arange(nF, dtype=np.int32), 3)
    g = TT.ravel()
    same = (g >= 0) & (L[f] == L[np.maximum(g, 0)])
    nC, facet2chart = union_find.classes(nF, np.stack([f[same], g[same]], axis=1))
    return nC, facet2chart, TT


def labeling_graph(V, F, L, *, TT=None) -> LabelingGraph:
    """Build the :class:`LabelingGraph` of labels ``L`` on the closed surface (V, F).

    Parameters
    ----------
    V : (nV, 3) float64
        Vertex positions (only lengths and areas depend on them).
    F : (nF, 3) int32
        Closed, outward, edge- and vertex-manifold triangles (not re-checked here).
    L : (nF,) int8
        Labels 0..5.
    TT : (nF, 3) int32, optional
        Face adjacency of F, if already known (editors rebuild the graph after every change).

    Returns
    -------
    LabelingGraph

    Notes
    -----
    O(nF) apart from sorting; chains are ordered by pointer jumping (O(nB log K)).
    algorithm.md §5.4 steps 1–5.

    Examples
    --------
    >>> import numpy as np
    >>> V = np.array([[0,0,0],[1,0,0],[0,1,0],[0,0,1]], float)
    >>> F = np.array([[0,2,1],[0,1,3],[0,3,2],[1,2,3]], np.int32)
    >>> g = labeling_graph(V, F, np.array([5, 3, 1, 0], np.int8))
    >>> g.n_charts, g.n_boundaries, g.n_corners
    (4, 6, 4)
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int32)
    L = np.asarray(L, dtype=np.int8)
    nV, nF = len(V), len(F)
    nC, facet2chart, TT = charts(F, L, TT)

    chart_label = np.zeros(nC, dtype=np.int8)
    chart_label[facet2chart] = L
    _, area = face_normals(V, F)
    chart_area = np.bincount(facet2chart, weights=area, minlength=nC)
    chart_facets = np.argsort(facet2chart, kind="stable").astype(np.int32)
    chart_ptr = np.concatenate([[0], np.cumsum(np.bincount(facet2chart, minlength=nC))]).astype(np.int32)

    # boundary half-edges, one per boundary edge: the side whose (left) chart has the smaller id
    he_face = np.repeat(np.arange(nF, dtype=np.int32), 3)
    he_j = np.tile(np.arange(3, dtype=np.int32), nF)
    nb = TT.ravel()
    left = facet2chart[he_face]
    right = facet2chart[np.maximum(nb, 0)]
    keep = np.flatnonzero((nb >= 0) & (left < right))
    hid = (3 * he_face[keep] + he_j[keep]).astype(np.int32)
    src = F[he_face[keep], he_j[keep]]
    dst = F[he_face[keep], (he_j[keep] + 1) % 3]
    hl, hr = left[keep], right[keep]
    nH = hid.size

    vertex_valence = (np.bincount(src, minlength=nV) + np.bincount(dst, minlength=nV)).astype(np.int32)
    is_corner = vertex_valence >= 3

    order, comp, nB, chain_len = _chains(src, dst, is_corner, nV)
    hid, src, dst, hl, hr, comp = hid[order], src[order], dst[order], hl[order], hr[order], comp[order]

    edge_ptr = np.concatenate([[0], np.cumsum(chain_len)]).astype(np.int32)
    first_h, last_h = edge_ptr[:-1], edge_ptr[1:] - 1
    # vertices: sources of all half-edges plus the destination of the last one of each chain
    boundary_vertices = np.insert(src, edge_ptr[1:], dst[last_h]).astype(np.int32)
    boundary_ptr = (edge_ptr + np.arange(nB + 1)).astype(np.int32)

    boundary_charts = np.stack([hl[first_h], hr[first_h]], axis=1).astype(np.int32)
    la, lb = chart_label[boundary_charts[:, 0]], chart_label[boundary_charts[:, 1]]
    ax_a, ax_b = labels.axis(la), labels.axis(lb)
    boundary_axis = np.where(ax_a == ax_b, -1, 3 - ax_a - ax_b).astype(np.int8)
    boundary_closed = ~is_corner[src[first_h]] if nB else np.zeros(0, bool)
    boundary_ends = np.stack([src[first_h], dst[last_h]], axis=1).astype(np.int32)
    boundary_ends[boundary_closed] = -1
    seg = np.linalg.norm(V[dst] - V[src], axis=1)
    boundary_length = np.bincount(comp, weights=seg, minlength=nB) if nH else np.zeros(0)

    chart_boundaries = np.bincount(boundary_charts.ravel(), minlength=nC).astype(np.int32)

    corners = np.flatnonzero(is_corner).astype(np.int32)
    vertex2corner = np.full(nV, -1, dtype=np.int64)
    vertex2corner[corners] = np.arange(corners.size)
    open_b = np.flatnonzero(~boundary_closed)
    ends = boundary_ends[open_b].ravel()
    end_axis = np.repeat(boundary_axis[open_b], 2).astype(np.int64)
    k = vertex2corner[ends]
    counts = np.zeros((corners.size, 4), dtype=np.int32)  # column 3 = opposite (axis -1)
    np.add.at(counts, (k, np.where(end_axis < 0, 3, end_axis)), 1)

    if strict.ON:
        _check_chains(src, dst, edge_ptr, boundary_closed, is_corner)

    return LabelingGraph(
        TT=TT,
        facet2chart=facet2chart,
        chart_label=chart_label,
        chart_area=chart_area,
        chart_boundaries=chart_boundaries,
        chart_ptr=chart_ptr,
        chart_facets=chart_facets,
        boundary_ptr=boundary_ptr,
        boundary_vertices=boundary_vertices,
        boundary_edge_ptr=edge_ptr,
        boundary_halfedges=hid,
        boundary_charts=boundary_charts,
        boundary_axis=boundary_axis,
        boundary_closed=np.ascontiguousarray(boundary_closed, dtype=bool),
        boundary_ends=boundary_ends,
        boundary_length=boundary_length,
        vertex_valence=vertex_valence,
        corners=corners,
        corner_axis_counts=np.ascontiguousarray(counts[:, :3]),
        corner_opposite=np.ascontiguousarray(counts[:, 3]),
    )


def _check_chains(src, dst, edge_ptr, closed, is_corner):
    """Strict-mode postcondition: every chain is connected, corner-free inside, and loops close."""
    nB = len(edge_ptr) - 1
    last = edge_ptr[1:] - 1
    inner = np.ones(src.size, dtype=bool)
    inner[last] = False
    k = np.flatnonzero(inner)
    if (dst[k] != src[k + 1]).any() or is_corner[dst[k]].any():
        raise AssertionError("labeling_graph: a boundary chain is broken or passes through a corner")
    if nB and (closed != (src[edge_ptr[:-1]] == dst[last]) & ~is_corner[src[edge_ptr[:-1]]]).any():
        raise AssertionError("labeling_graph: a closed boundary does not close, or an open one has no corners")


def _chains(src, dst, is_corner, nV):
    """Order boundary half-edges (src -> dst) into chains between corners, or closed loops.

    At a non-corner vertex exactly one chosen half-edge leaves (the chain of the smaller chart continues),
    so ``next`` is a function; chains start at half-edges leaving a corner, and every corner-less cycle is
    cut at its smallest half-edge id.

    Returns
    -------
    order : (nH,) int64, half-edges sorted by (chain, position in chain)
    comp : (nH,) int32, chain id of every half-edge (in the input order)
    nB : int
    chain_len : (nB,) int64
    """
    nH = src.size
    if nH == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int32), 0, np.zeros(0, np.int64)
    idx = np.arange(nH)
    out_of = np.full(nV, -1, dtype=np.int64)
    pass_through = ~is_corner[src]
    out_of[src[pass_through]] = idx[pass_through]
    nxt = np.where(is_corner[dst], -1, out_of[dst])
    linked = nxt >= 0
    nB, comp = union_find.classes(nH, np.stack([idx[linked], nxt[linked]], axis=1))

    # cut corner-less cycles at their smallest half-edge
    has_start = np.zeros(nB, dtype=bool)
    has_start[comp[is_corner[src]]] = True
    smallest = np.full(nB, nH, dtype=np.int64)
    np.minimum.at(smallest, comp, idx)
    cut = linked & ~has_start[comp]
    cut &= nxt == smallest[comp]
    nxt = np.where(cut, -1, nxt)

    # list ranking by pointer jumping: distance of every half-edge to the end of its chain
    dist = (nxt >= 0).astype(np.int64)
    jump = nxt.copy()
    while True:
        m = jump >= 0
        if not m.any():
            break
        safe = np.where(m, jump, 0)
        dist = dist + np.where(m, dist[safe], 0)
        jump = np.where(m, jump[safe], -1)
    order = np.lexsort((-dist, comp))
    chain_len = np.bincount(comp, minlength=nB)
    return order, comp.astype(np.int32), nB, chain_len
