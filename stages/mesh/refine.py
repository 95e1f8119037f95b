"""Edge splitting of a tet mesh (nT, 4) with its labelled boundary (nF, 3): tied edges (algorithm.md §2.0).

A *tied edge* of axis d joins two vertices of one plane class of axis d (union of the vertices of all
boundary triangles whose label axis is d) without being an edge of an axis-d triangle. The polycube
constraints force such an edge into the class plane although it is not part of the chart, which
flattens the tets around it. Splitting it at its midpoint gives a free vertex in between.

A *forced-flat tet* has vertices so constrained by the plane classes that its volume is identically
zero whatever the free coordinates (e.g. two vertices on one polycube edge line and two on a parallel
one). Detection is exact and combinatorial (:func:`flat_tets`); :func:`refine_for_polycube` splits
tied edges and flat tets until none is left (robustPolycube's "split bad tets" preprocessing).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from . import labels, union_find
from .adjacency import directed_edges, edge_keys
from .errors import first

#: the 6 edges of a tet as pairs of local vertex indices
TET_EDGE_PAIRS = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]], dtype=np.int32)


@dataclass(frozen=True)
class SplitResult:
    """Refined mesh: X (nX', 3), T (nT', 4), F (nF', 3), L (nF',) int8, ``attributes`` interpolated
    like X (midpoints), n_split edges split in total, rounds of independent splits used."""

    X: np.ndarray
    T: np.ndarray
    F: np.ndarray
    L: np.ndarray
    attributes: tuple
    n_split: int
    rounds: int


def plane_classes(nX, F, L, d):
    """Plane class of every vertex for axis ``d``: (nX,) int32, -1 for vertices on no axis-d face."""
    on = labels.axis(L) == d
    Fd = F[on]
    pairs = np.concatenate([Fd[:, [0, 1]], Fd[:, [1, 2]]])
    _, cls = union_find.classes(nX, pairs)
    touched = np.zeros(nX, dtype=bool)
    touched[Fd.ravel()] = True
    _, compact = np.unique(cls[touched], return_inverse=True)
    out = np.full(nX, -1, dtype=np.int32)
    out[touched] = compact.astype(np.int32)
    return out


def mixed_sign_classes(nX, F, L, d):
    """The axis-d faces, the plane class of each, and the (k,) mask of the classes that hold both +d and
    -d faces (such charts are forced coplanar: the solid between them collapses)."""
    on = np.flatnonzero(labels.axis(L) == d)
    if on.size == 0:
        return on, np.zeros(0, dtype=np.int32), np.zeros(0, dtype=bool)
    cls = plane_classes(nX, F, L, d)[F[on, 0]]
    k = int(cls.max()) + 1
    sgn = labels.sign(L[on])
    both = (np.bincount(cls, weights=sgn > 0, minlength=k) > 0) & (np.bincount(cls, weights=sgn < 0, minlength=k) > 0)
    return on, cls, both


def class_variables(nX, F, L):
    """(nX, 3) int64 variable id per vertex and axis: the plane class, else a vertex-own id.

    Two coordinates of one axis are tied iff their ids are equal (ids of different axes are unrelated).
    """
    idx = np.empty((nX, 3), dtype=np.int64)
    for d in range(3):
        cls = plane_classes(nX, F, L, d).astype(np.int64)
        idx[:, d] = np.where(cls >= 0, cls, nX + np.arange(nX))
    return idx


def _pattern_codes(V):
    """(n,) 6-bit code of the equality pattern of the 4 ids of each row of V (n, 4) (bit k: pair k equal)."""
    eq = V[:, TET_EDGE_PAIRS[:, 0]] == V[:, TET_EDGE_PAIRS[:, 1]]
    return (eq * (1 << np.arange(6))).sum(axis=1)


@lru_cache(maxsize=1)
def _flat_table():
    """(2**18,) bool: is a tet with per-axis equality codes (cx, cy, cz) identically flat?

    Per axis d the column of the d-coordinates of the 4 vertices ranges over V_d, the span of the
    indicator vectors of the equality groups. det[1 | c_x | c_y | c_z] is not identically zero iff one
    can pick independent w_d in V_d / <1>, i.e. (Rado) iff dim(sum_{d in S} V_d) - 1 >= |S| for every
    non-empty subset S of the axes.
    """
    codes, mats = [], []
    for code in range(64):
        eq = [(code >> k) & 1 for k in range(6)]
        same = np.eye(4, dtype=bool)
        for k, (a, b) in enumerate(TET_EDGE_PAIRS):
            same[a, b] = same[b, a] = eq[k]
        if not (same == ((same.astype(int) @ same.astype(int)) > 0)).all():
            continue  # not transitive: no partition has this code
        groups = np.unique(same, axis=0).T.astype(float)  # (4, k) indicator columns
        M = np.zeros((4, 4))
        M[:, :groups.shape[1]] = groups
        codes.append(code)
        mats.append(M)
    codes, mats = np.array(codes), np.array(mats)
    n = len(codes)
    ix, iy, iz = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(n), np.arange(n), indexing="ij"))
    flat = np.zeros(ix.size, dtype=bool)
    for S in ((0,), (1,), (2,), (0, 1), (0, 2), (1, 2), (0, 1, 2)):
        parts = [mats[(ix, iy, iz)[d]] for d in S]
        rank = np.linalg.matrix_rank(np.concatenate(parts, axis=2))
        flat |= rank - 1 < len(S)
    table = np.zeros(1 << 18, dtype=bool)
    table[codes[ix] | (codes[iy] << 6) | (codes[iz] << 12)] = flat
    return table


def flat_in_parametrisation(V):
    """(n,) bool: tets whose per-axis variable ids V (n, 4, 3) make the volume identically zero."""
    V = np.asarray(V)
    code = _pattern_codes(V[:, :, 0]) | (_pattern_codes(V[:, :, 1]) << 6) | (_pattern_codes(V[:, :, 2]) << 12)
    return _flat_table()[code]


def flat_tets(nX, T, F, L):
    """(nT,) bool: forced-flat tets, whose volume is zero for every value of the class variables."""
    return flat_in_parametrisation(class_variables(nX, F, L)[np.asarray(T)])


def tied_edges(nX, T, F, L):
    """Tied edges of all three axes.

    Returns
    -------
    E : (k, 2) int32 sorted unique edges (a tet edge may be tied in several axes; it appears once).
    axes : (k,) int8, the first axis in which each edge is tied.
    """
    TE = np.unique(np.sort(T[:, TET_EDGE_PAIRS].reshape(-1, 2), axis=1), axis=0)
    tied_axis = np.full(len(TE), -1, dtype=np.int8)
    for d in (2, 1, 0):  # reversed so the smallest axis wins
        cls = plane_classes(nX, F, L, d)
        same = (cls[TE[:, 0]] >= 0) & (cls[TE[:, 0]] == cls[TE[:, 1]])
        chart_keys = np.unique(edge_keys(directed_edges(F[labels.axis(L) == d]), nX))
        in_chart = np.isin(edge_keys(TE, nX), chart_keys)
        tied_axis[same & ~in_chart] = d
    keep = tied_axis >= 0
    return TE[keep].astype(np.int32), tied_axis[keep]


def _independent(T, keys_req, n):
    """Subset of requested edges (sorted keys) such that no tet holds two of them; never empty."""
    tk = edge_keys(T[:, TET_EDGE_PAIRS].reshape(-1, 2), n).reshape(-1, 6)
    pos = np.searchsorted(keys_req, tk)
    hit = keys_req[np.minimum(pos, len(keys_req) - 1)] == tk
    rank = np.where(hit, pos, len(keys_req))
    winner = rank.min(axis=1)  # per tet, the requested edge of smallest rank wins
    lost = np.zeros(len(keys_req), dtype=bool)
    lose = hit & (rank != winner[:, None])
    lost[rank[lose]] = True
    return keys_req[~lost]


def _split_once(X, T, F, L, attributes, keys_sel):
    n = len(X)
    a, b = keys_sel // n, keys_sel % n
    m = n + np.arange(len(keys_sel))
    X2 = np.vstack([X, 0.5 * (X[a] + X[b])])
    attrs = tuple(np.concatenate([A, 0.5 * (A[a] + A[b])]) for A in attributes)

    def split(S, pairs, extra=None):
        k = len(pairs)
        sk = edge_keys(S[:, pairs].reshape(-1, 2), n).reshape(len(S), k)
        pos = np.searchsorted(keys_sel, sk)
        hit = keys_sel[np.minimum(pos, len(keys_sel) - 1)] == sk
        rows = np.flatnonzero(hit.any(axis=1))
        j = hit[rows].argmax(axis=1)  # the split edge of each hit simplex (only one by independence)
        e = pos[rows, j]
        li, lj = pairs[j, 0], pairs[j, 1]
        c1 = S[rows].copy()
        c2 = S[rows].copy()
        c1[np.arange(len(rows)), lj] = m[e]  # replacing one endpoint by the midpoint keeps orientation
        c2[np.arange(len(rows)), li] = m[e]
        keep = np.ones(len(S), dtype=bool)
        keep[rows] = False
        S2 = np.vstack([S[keep], c1, c2])
        if extra is None:
            return S2, None
        return S2, np.concatenate([extra[keep], extra[rows], extra[rows]])

    T2, _ = split(T, TET_EDGE_PAIRS)
    F2, L2 = split(F, np.array([[0, 1], [1, 2], [2, 0]], dtype=np.int32), L)
    return X2, T2.astype(np.int32), F2.astype(np.int32), L2.astype(np.int8), attrs


def split_edges(X, T, F, L, E, *, attributes=()) -> SplitResult:
    """Split every edge of ``E`` at its midpoint, in rounds of edges that share no tet.

    Parameters
    ----------
    X : (nX, 3) float64; T : (nT, 4) int32 positive tets; F : (nF, 3) int32 boundary faces (outward);
    L : (nF,) int8 labels, copied to both halves of a split face.
    E : (k, 2) int edges of T to split.
    attributes : tuple of (nX, ...) float arrays interpolated to the midpoints like X (e.g. deformed Y).

    Returns
    -------
    SplitResult. New vertices are appended after the old ones; every tet and face containing a split
    edge is replaced by its two halves (same orientation).
    """
    X = np.asarray(X, dtype=np.float64)
    T, F, L = np.asarray(T), np.asarray(F), np.asarray(L)
    attributes = tuple(np.asarray(A, dtype=np.float64) for A in attributes)
    todo = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    if len(todo):
        tet_keys = np.unique(edge_keys(T[:, TET_EDGE_PAIRS].reshape(-1, 2), len(X)))
        bad = ~np.isin(edge_keys(todo, len(X)), tet_keys)
        if bad.any():
            raise ValueError(f"E has {int(bad.sum())} pairs that are not tet edges (first: {first(todo[bad])}).")
    rounds = 0
    n_split = 0
    while len(todo):
        n = len(X)
        keys = np.unique(edge_keys(todo, n))
        sel = _independent(T, keys, n)
        X, T, F, L, attributes = _split_once(X, T, F, L, attributes, sel)
        rest = keys[~np.isin(keys, sel)]
        todo = np.stack([rest // n, rest % n], axis=1)  # old vertex ids are unchanged by appending
        n_split += len(sel)
        rounds += 1
    return SplitResult(X=np.ascontiguousarray(X), T=np.ascontiguousarray(T, dtype=np.int32),
                       F=np.ascontiguousarray(F, dtype=np.int32), L=np.ascontiguousarray(L, dtype=np.int8),
                       attributes=attributes, n_split=n_split, rounds=rounds)


def split_tied_edges(X, T, F, L, *, attributes=(), max_passes: int = 8) -> SplitResult:
    """Split tied edges until none is left (new midpoints can create new tied edges on boundaries).

    Returns the refined mesh; ``n_split`` counts all split edges. Stops after ``max_passes``
    detection passes (the caller checks :func:`tied_edges` on the result if it needs none left).
    """
    res = SplitResult(X=np.asarray(X, dtype=np.float64), T=np.asarray(T, dtype=np.int32),
                      F=np.asarray(F, dtype=np.int32), L=np.asarray(L, dtype=np.int8),
                      attributes=tuple(np.asarray(A, dtype=np.float64) for A in attributes), n_split=0, rounds=0)
    for _ in range(max_passes):
        E, _ = tied_edges(len(res.X), res.T, res.F, res.L)
        if len(E) == 0:
            break
        nxt = split_edges(res.X, res.T, res.F, res.L, E, attributes=res.attributes)
        res = SplitResult(X=nxt.X, T=nxt.T, F=nxt.F, L=nxt.L, attributes=nxt.attributes,
                          n_split=res.n_split + nxt.n_split, rounds=res.rounds + nxt.rounds)
    return res


def _chart_edge_keys(F, L, n):
    """Per axis, sorted unique keys of the edges of the axis-d boundary triangles."""
    ax = labels.axis(L)
    return [np.unique(edge_keys(directed_edges(F[ax == d]), n)) for d in range(3)]


def _flat_tet_edges(X, T, F, L, flat):
    """For every flat tet, the edge whose midpoint split leaves both halves non-flat (-1 if none).

    Candidates are scored exactly: the midpoint joins the axis-d class of the edge when the edge is an
    edge of an axis-d triangle and is free otherwise. Interior edges are preferred (the midpoint is free
    in all axes), then the longest. Returns (k,) int local edge ids (0..5, -1 = no edge works).
    """
    n = len(X)
    idx = class_variables(n, F, L)
    Tf = np.asarray(T)[flat]
    k = len(Tf)
    V = idx[Tf]  # (k, 4, 3)
    chart_keys = _chart_edge_keys(F, L, n)
    a, b = Tf[:, TET_EDGE_PAIRS[:, 0]], Tf[:, TET_EDGE_PAIRS[:, 1]]  # (k, 6)
    ek = edge_keys(np.stack([a.ravel(), b.ravel()], axis=1), n).reshape(k, 6)
    on_chart = np.stack([np.isin(ek, chart_keys[d]) for d in range(3)], axis=2)  # (k, 6, 3)
    fresh = 3 * n + np.arange(k * 6 * 3).reshape(k, 6, 3)  # ids no vertex has
    m = np.where(on_chart, idx[a], fresh)  # (k, 6, 3) ids of each candidate midpoint
    ok = np.ones((k, 6), dtype=bool)
    for e, (i, j) in enumerate(TET_EDGE_PAIRS):
        for drop in (i, j):
            child = V.copy()
            child[:, drop] = m[:, e]
            ok[:, e] &= ~flat_in_parametrisation(child)
    length = np.linalg.norm(X[a] - X[b], axis=2)
    score = np.where(ok, length + np.where(on_chart.any(axis=2), 0.0, length.max() + 1.0), -np.inf)
    best = score.argmax(axis=1)
    return np.where(ok.any(axis=1), best, -1)


def split_tets(X, T, F, L, tets, *, attributes=()) -> SplitResult:
    """Insert the centroid of every tet of ``tets`` (1-to-4 split; the centroid is a free interior vertex).

    Boundary faces are unchanged; the children keep the orientation (vertex k replaced by the centroid).
    """
    X = np.asarray(X, dtype=np.float64)
    T = np.asarray(T, dtype=np.int32)
    tets = np.unique(np.asarray(tets, dtype=np.int64))
    n = len(X)
    m = n + np.arange(len(tets))
    X2 = np.vstack([X, X[T[tets]].mean(axis=1)])
    attrs = tuple(np.concatenate([A, np.asarray(A, dtype=np.float64)[T[tets]].mean(axis=1)]) for A in attributes)
    children = np.repeat(T[tets][:, None, :], 4, axis=1)  # (k, 4, 4)
    children[:, np.arange(4), np.arange(4)] = m[:, None]
    keep = np.ones(len(T), dtype=bool)
    keep[tets] = False
    T2 = np.vstack([T[keep], children.reshape(-1, 4)]).astype(np.int32)
    return SplitResult(X=X2, T=T2, F=np.asarray(F, dtype=np.int32), L=np.asarray(L, dtype=np.int8),
                       attributes=attrs, n_split=len(tets), rounds=1)


#: the 4 faces of a tet as local vertex indices, face j opposite vertex j (the vertices other than j)
TET_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], dtype=np.int32)


def split_faces(X, T, F, L, tets, *, attributes=()) -> SplitResult:
    """Split one interior face of every tet of ``tets`` at its centroid (1-to-3 for the tet and for its
    neighbour across the face; the centroid is a free interior vertex).

    A face split, not a centroid (:func:`split_tets`), refines a forced-flat tet with no edge to split:
    the children of a 1-to-4 split sum to the parent's volume wherever the new point lies, and that
    volume is held at zero, so one child at least stays flat or inverted (cinolib_bunny: 3 of 4 children
    at det -1e-12 after untangling, the one fold of its polycube). A point on a face frees the tet's
    volume: it moves towards the neighbour, which gives up what the tet gains. The face taken is the
    tet's largest interior one; a tet whose face or neighbour another split of this call has taken waits
    for the next call (``n_split`` counts the faces split). Boundary faces are unchanged; the children
    keep the orientation (one face vertex replaced by the centroid).
    """
    X = np.asarray(X, dtype=np.float64)
    T = np.asarray(T, dtype=np.int32)
    tets = np.unique(np.asarray(tets, dtype=np.int64))
    n = len(X)
    corners = T[:, TET_FACES]  # (nT, 4, 3)
    key = np.sort(corners, axis=2).astype(np.int64) @ np.array([n * n, n, 1], dtype=np.int64)  # (nT, 4)
    flat_key = key.ravel()
    order = np.argsort(flat_key, kind="stable")
    sk = flat_key[order]
    twin = np.full(len(flat_key), -1, dtype=np.int64)  # the other (tet, face) slot of an interior face
    same = np.flatnonzero(sk[1:] == sk[:-1])
    twin[order[same]], twin[order[same + 1]] = order[same + 1], order[same]
    P = X[corners[tets]]  # (k, 4, 3, 3)
    area = np.linalg.norm(np.cross(P[:, :, 1] - P[:, :, 0], P[:, :, 2] - P[:, :, 0]), axis=2)
    interior = twin.reshape(-1, 4)[tets] >= 0
    face = np.where(interior, area, -1.0).argmax(axis=1)
    slots = 4 * tets + face
    used = np.zeros(len(T), dtype=bool)
    chosen = []
    for slot, ok in zip(slots.tolist(), interior.any(axis=1).tolist()):  # a handful of tets: greedy
        other = int(twin[slot])
        if ok and not used[slot // 4] and not used[other // 4]:
            used[slot // 4] = used[other // 4] = True
            chosen.append((slot, other))
    if not chosen:
        return SplitResult(X=X, T=T, F=np.asarray(F, dtype=np.int32), L=np.asarray(L, dtype=np.int8),
                           attributes=tuple(np.asarray(A, dtype=np.float64) for A in attributes), n_split=0,
                           rounds=0)
    pairs = np.array(chosen, dtype=np.int64)  # (m, 2) slots
    tri = corners.reshape(-1, 3)[pairs[:, 0]]  # (m, 3) the split faces
    m = n + np.arange(len(pairs))
    X2 = np.vstack([X, X[tri].mean(axis=1)])
    attrs = tuple(np.concatenate([A, np.asarray(A, dtype=np.float64)[tri].mean(axis=1)]) for A in attributes)
    split_slots = pairs.ravel()
    owner, opposite = split_slots // 4, split_slots % 4
    new_vertex = np.repeat(m, 2)
    children = np.repeat(T[owner][:, None, :], 3, axis=1)  # (2m, 3, 4): replace each face vertex in turn
    local = TET_FACES[opposite]  # (2m, 3) local ids of the face vertices
    rows = np.arange(len(owner))[:, None]
    children[rows, np.arange(3)[None, :], local] = new_vertex[:, None]
    keep = np.ones(len(T), dtype=bool)
    keep[owner] = False
    T2 = np.vstack([T[keep], children.reshape(-1, 4)]).astype(np.int32)
    return SplitResult(X=X2, T=T2, F=np.asarray(F, dtype=np.int32), L=np.asarray(L, dtype=np.int8),
                       attributes=attrs, n_split=len(pairs), rounds=1)


@dataclass(frozen=True)
class PolycubeRefinement:
    """Result of :func:`refine_for_polycube`: the refined mesh (``mesh``, a :class:`SplitResult`), the
    numbers of tied-edge splits, flat-tet edge splits and face splits, and what is left."""

    mesh: SplitResult
    n_tied_split: int
    n_flat_split: int
    n_face_splits: int
    n_tied_left: int
    n_flat_left: int


def refine_for_polycube(X, T, F, L, *, attributes=(), split_tied: bool = True, split_flat: bool = True,
                        max_passes: int = 12) -> PolycubeRefinement:
    """Split tied edges and forced-flat tets until none is left (or ``max_passes`` detection passes).

    Per pass: tied edges (if ``split_tied``) and, for every forced-flat tet, the edge whose split makes
    both halves non-flat are split at their midpoints together; a flat tet with no such edge gets an
    interior face split (:func:`split_faces`) in a pass without edge splits. Splits can create new tied
    edges or flat tets (midpoints of boundary edges join plane classes), hence the passes.
    """
    res = SplitResult(X=np.asarray(X, dtype=np.float64), T=np.asarray(T, dtype=np.int32),
                      F=np.asarray(F, dtype=np.int32), L=np.asarray(L, dtype=np.int8),
                      attributes=tuple(np.asarray(A, dtype=np.float64) for A in attributes), n_split=0, rounds=0)
    n_tied = n_flat = n_faces = 0
    for _ in range(max_passes):
        n = len(res.X)
        tied = tied_edges(n, res.T, res.F, res.L)[0] if split_tied else np.zeros((0, 2), np.int32)
        flat = flat_tets(n, res.T, res.F, res.L) if split_flat else np.zeros(len(res.T), bool)
        if len(tied) == 0 and not flat.any():
            break
        E = tied
        no_edge = np.zeros(0, dtype=np.int64)
        if flat.any():
            best = _flat_tet_edges(res.X, res.T, res.F, res.L, flat)
            Tf = res.T[flat]
            has = best >= 0
            pick = TET_EDGE_PAIRS[best[has]]
            Ef = np.stack([Tf[has][np.arange(has.sum()), pick[:, 0]], Tf[has][np.arange(has.sum()), pick[:, 1]]], 1)
            E = np.concatenate([E, Ef]).astype(np.int64)
            no_edge = np.flatnonzero(flat)[~has]
            n_flat += len(np.unique(edge_keys(Ef, n))) if len(Ef) else 0
        if len(E):
            nxt = split_edges(res.X, res.T, res.F, res.L, E, attributes=res.attributes)
            n_tied += len(tied)
        else:
            nxt = split_faces(res.X, res.T, res.F, res.L, no_edge, attributes=res.attributes)
            n_faces += nxt.n_split
            if nxt.n_split == 0:  # no interior face (a one-tet mesh): nothing refines it
                break
        res = SplitResult(X=nxt.X, T=nxt.T, F=nxt.F, L=nxt.L, attributes=nxt.attributes,
                          n_split=res.n_split + nxt.n_split, rounds=res.rounds + nxt.rounds)
    n = len(res.X)
    return PolycubeRefinement(mesh=res, n_tied_split=n_tied, n_flat_split=n_flat, n_face_splits=n_faces,
                              n_tied_left=len(tied_edges(n, res.T, res.F, res.L)[0]),
                              n_flat_left=int(flat_tets(n, res.T, res.F, res.L).sum()))
