"""Local cleanup of face labels L on a closed triangle surface (V, F): spikes, teeth, islands, charts with too few
boundaries (algorithm.md §2.2.3; evocube ``unspikeLabeling`` / ``removeChartMutation``).

Opposite-label bands, high-valence corners and steps are the repair stage's job, not done here.
"""
from __future__ import annotations

import numpy as np

from . import adjacency, labels
from .labeling_graph import charts, labeling_graph
from .refine import plane_classes
from .simplices import face_normals, mean_edge_length
from .validity import MIN_CHART_BOUNDARIES, strict_corner_ok

#: chart edits retried one at a time per pass when a whole pass would increase invalidity
MAX_SINGLE_TRIES = 16


def invalidity_count(V, F, L, TT):
    """Number of V1 + V2 + V3s violations of ``L`` and its labelling graph (turning points not counted)."""
    g = labeling_graph(V, F, L, TT=TT)
    return _count(g), g


def _count(g):
    return int(
        (g.chart_boundaries < MIN_CHART_BOUNDARIES).sum()
        + (g.boundary_axis < 0).sum()
        + (~strict_corner_ok(g.corner_axis_counts, g.corner_opposite)).sum()
    )


def unspike(F, L, TT, *, max_rounds=100):
    """Give every spike the label of its two same-chart neighbours until none is left.

    A spike is a face two of whose edge neighbours share a label different from its own and lie in one
    chart. Each round flips an independent set of spikes (no two adjacent: a spike flips unless a
    neighbour with a smaller id is also a spike), so the result does not depend on a visiting order.
    Every flip removes at least one boundary edge, so the loop ends.

    Returns
    -------
    L : (nF,) int8, n_rounds : int
    """
    L = np.asarray(L, dtype=np.int8).copy()
    nF = len(L)
    for rounds in range(max_rounds):
        _, f2c, _ = charts(F, L, TT)
        nl, nc = L[TT], f2c[TT]  # (nF, 3) neighbour labels / charts
        target = np.full(nF, -1, dtype=np.int16)
        for a, b in ((0, 1), (1, 2), (0, 2)):
            hit = (nl[:, a] == nl[:, b]) & (nc[:, a] == nc[:, b]) & (nl[:, a] != L) & (target < 0)
            target[hit] = nl[hit, a]
        if not _flip_independent(L, target, TT):
            return L, rounds
    return L, max_rounds


def untooth(F, L, TT, *, max_rounds=100):
    """Give every tooth the label of its edge neighbour in whose plane it lies, until none is left.

    A tooth is a face labelled a whose three vertices all lie on one plane class of another axis b
    (the vertices of the faces labelled ±b, merged across shared vertices) and that has an edge
    neighbour in that class: every polycube puts the whole face in that plane, so its label cannot be
    realised (the repair LP's wall row of such a face has no solution). A jagged chart boundary
    leaves them, and :func:`unspike` does not see those with a single edge on the chart. The tooth
    takes its neighbour's label; independent sets per round, as in :func:`unspike`.

    Returns
    -------
    L : (nF,) int8, n_rounds : int
    """
    L = np.asarray(L, dtype=np.int8).copy()
    nF = len(L)
    nV = int(F.max()) + 1 if nF else 0
    for rounds in range(max_rounds):
        target = np.full(nF, -1, dtype=np.int16)
        for b in range(3):
            on = labels.axis(L) == b
            cls = plane_classes(nV, F, L, b)  # -1 off the axis-b faces
            c = cls[F]
            inside = (c[:, 0] >= 0) & (c[:, 0] == c[:, 1]) & (c[:, 1] == c[:, 2]) & ~on
            for k in range(3):
                g = TT[:, k]
                hit = inside & (target < 0) & on[g] & (cls[F[g, 0]] == c[:, 0])
                target[hit] = L[g[hit]]
        if not _flip_independent(L, target, TT):
            return L, rounds
    return L, max_rounds


def _flip_independent(L, target, TT):
    """Set L to ``target`` (-1: keep) on the marked faces with no marked edge neighbour of smaller id, in
    place, so the result does not depend on a visiting order; False when nothing is marked."""
    marked = target >= 0
    if not marked.any():
        return False
    blocked = (marked[TT] & (TT < np.arange(len(L))[:, None])).any(axis=1)
    flip = marked & ~blocked
    L[flip] = target[flip]
    return True


def relabel_targets(V, F, L, g, bad):
    """Best neighbouring label of every chart in ``bad`` (chart ids), by area-weighted normal fidelity.

    Admissible labels are those of neighbouring charts whose opposite is not also a neighbour label
    (relabelling then creates no opposite-label boundary); if a chart has none, any neighbour label.
    Ties go to the label with the longest shared boundary, then the smallest label.
    """
    nC = g.n_charts
    N, A = face_normals(V, F)
    score = np.zeros((nC, 6))
    dots = (N @ labels.DIRECTIONS.T) * A[:, None]
    np.add.at(score, g.facet2chart, dots)
    shared = np.zeros((nC, 6))
    bc = g.boundary_charts
    lab = g.chart_label
    np.add.at(shared, (bc[:, 0], lab[bc[:, 1]]), g.boundary_length)
    np.add.at(shared, (bc[:, 1], lab[bc[:, 0]]), g.boundary_length)
    nb = shared > 0
    adm = nb & ~nb[:, labels.opposite(np.arange(6))]
    use = np.where(adm.any(axis=1, keepdims=True), adm, nb)
    scale = max(float(np.abs(score).max(initial=0.0)), 1e-300)
    key = np.where(use, score / scale + 1e-9 * shared / max(shared.max(initial=0.0), 1e-300), -np.inf)
    return np.argmax(key[bad], axis=1).astype(np.int8), use[bad].any(axis=1)


def cleanup(
    V,
    F,
    L,
    *,
    min_chart_area_rel: float = 4.0,
    min_chart_boundaries: int = 4,
    max_passes: int = 20,
    teeth: bool = False,
    TT=None,
):
    """Remove spikes, islands, charts with too few boundaries (and teeth) without increasing invalidity.

    Parameters
    ----------
    V : (nV, 3) float64
    F : (nF, 3) int32
        Closed, outward, manifold surface.
    L : (nF,) int8
        Labels 0..5 (not modified).
    min_chart_area_rel : float
        Charts smaller than this × ℓ̄² (ℓ̄ = mean edge length) are relabelled.
    min_chart_boundaries : int
        Charts with fewer boundaries are relabelled (V1).
    max_passes : int
        Bound on the outer passes (each pass: unspike, then relabel an independent set of bad charts).
    teeth : bool
        Also flip teeth (:func:`untooth`) with the spikes. The repair does, for its LPs; the label
        stage does not: the polycube stage splits a tooth's tets, and on hexme_i03o_m3 the labels
        with their teeth flipped fold 47 tets where the unflipped ones deform cleanly.
    TT : (nF, 3) int32, optional
        Face adjacency of F.

    Returns
    -------
    L : (nF,) int8
    n_changed : int, number of faces whose label differs from the input

    Notes
    -----
    A bad chart takes the best admissible neighbouring label (:func:`relabel_targets`); in one pass the
    relabelled charts form an independent set (a bad chart waits when a bad neighbour is smaller), so
    every relabelling merges the chart into a neighbour and the chart count drops. A pass is kept only if
    the number of V1 + V2 + V3s violations does not grow; otherwise its chart edits are retried one by
    one (smallest chart first) and kept individually under the same rule. Deterministic.
    """
    if TT is None:
        TT, _ = adjacency.face_adjacency(F)
    L0 = np.asarray(L, dtype=np.int8)
    L = L0.copy()
    min_area = min_chart_area_rel * mean_edge_length(V, F) ** 2
    score, g = invalidity_count(V, F, L, TT)
    present = np.bincount(L, minlength=6) > 0

    def keeps_labels(Lx):  # every closed polycube has all six labels: a cleanup never removes one
        return bool((np.bincount(Lx, minlength=6) > 0)[present].all())

    for _ in range(max_passes):
        changed = False
        Ls, _ = unspike(F, L, TT)
        if teeth:
            Ls, _ = untooth(F, Ls, TT)
        if (Ls != L).any() and keeps_labels(Ls):
            s_new, g_new = invalidity_count(V, F, Ls, TT)
            if s_new <= score:
                L, score, g, changed = Ls, s_new, g_new, True
        bad = np.flatnonzero((g.chart_boundaries < min_chart_boundaries) | (g.chart_area < min_area))
        if bad.size:
            target, ok = relabel_targets(V, F, L, g, bad)
            bad, target = bad[ok], target[ok]
            pick = _independent(g, bad)
            bad, target = bad[pick], target[pick]
            order = np.lexsort((bad, g.chart_area[bad]))
            bad, target = bad[order], target[order]
            Lc = _apply(L, g, bad, target)
            s_new, g_new = invalidity_count(V, F, Lc, TT)
            if s_new <= score and keeps_labels(Lc):
                L, score, g, changed = Lc, s_new, g_new, True
            else:
                for c, lab in zip(bad[:MAX_SINGLE_TRIES].tolist(), target[:MAX_SINGLE_TRIES].tolist()):
                    Lc = _apply(L, g, np.array([c]), np.array([lab]))
                    s_new, g_new = invalidity_count(V, F, Lc, TT)
                    if s_new <= score and keeps_labels(Lc):
                        L, score, g, changed = Lc, s_new, g_new, True
                        break  # chart ids changed: continue in the next pass
        if not changed:
            break
    return L, int((L != L0).sum())


def _independent(g, bad):
    """Mask over ``bad`` of charts with no smaller (area, id) bad neighbour."""
    is_bad = np.zeros(g.n_charts, dtype=bool)
    is_bad[bad] = True
    a, b = g.boundary_charts[:, 0], g.boundary_charts[:, 1]
    both = is_bad[a] & is_bad[b]
    a, b = a[both], b[both]
    a_first = (g.chart_area[a] < g.chart_area[b]) | ((g.chart_area[a] == g.chart_area[b]) & (a < b))
    loser = np.where(a_first, b, a)
    blocked = np.zeros(g.n_charts, dtype=bool)
    blocked[loser] = True
    return ~blocked[bad]


def _apply(L, g, chart_ids, new_labels):
    """Copy of L with every face of the given charts set to the given labels."""
    out = L.copy()
    lab_of_chart = np.full(g.n_charts, -1, dtype=np.int16)
    lab_of_chart[chart_ids] = new_labels
    m = lab_of_chart[g.facet2chart]
    sel = m >= 0
    out[sel] = m[sel]
    return out
