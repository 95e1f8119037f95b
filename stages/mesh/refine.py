"""Edge splitting of a tet mesh (nT, 4) with its labelled boundary (nF, 3): tied edges (algorithm.md §2.0).

A *tied edge* of axis d joins two vertices of one plane class of axis d (union of the vertices of all
boundary triangles whose label axis is d) without being an edge of an axis-d triangle. The polycube
constraints force such an edge into the class plane although it is not part of the chart, which
flattens the tets around it. Splitting it at its midpoint gives a free vertex in between.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import labels, union_find
from .adjacency import directed_edges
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


def _keys(E, n):
    E = np.sort(np.asarray(E, dtype=np.int64), axis=1)
    return E[:, 0] * n + E[:, 1]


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
        chart_keys = np.unique(_keys(directed_edges(F[labels.axis(L) == d]), nX))
        in_chart = np.isin(_keys(TE, nX), chart_keys)
        tied_axis[same & ~in_chart] = d
    keep = tied_axis >= 0
    return TE[keep].astype(np.int32), tied_axis[keep]


def _independent(T, keys_req, n):
    """Subset of requested edges (sorted keys) such that no tet holds two of them; never empty."""
    tk = _keys(T[:, TET_EDGE_PAIRS].reshape(-1, 2), n).reshape(-1, 6)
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
        sk = _keys(S[:, pairs].reshape(-1, 2), n).reshape(len(S), k)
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
        tet_keys = np.unique(_keys(T[:, TET_EDGE_PAIRS].reshape(-1, 2), len(X)))
        bad = ~np.isin(_keys(todo, len(X)), tet_keys)
        if bad.any():
            raise ValueError(f"E has {int(bad.sum())} pairs that are not tet edges (first: {first(todo[bad])}).")
    rounds = 0
    n_split = 0
    while len(todo):
        n = len(X)
        keys = np.unique(_keys(todo, n))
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
