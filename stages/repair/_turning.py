"""Removal of turning points (V4, algorithm.md §5.3) by relabelling a few faces at each one.

A boundary of axis d is a straight polycube edge along e_d, so the polycube stage places its vertices
monotonically between its two end corners; where the boundary turns back along e_d in the reference
geometry, the tets there must fold (hexme_i03o_m3: 49 of its 82 folds sat at its 6 turning points).
Moving the faces of one of the boundary's two charts near the turning point over to the other chart
takes the hook out of the boundary.
"""
from __future__ import annotations

import numpy as np

from ..mesh import labels
from ..mesh.adjacency import grow_vertices
from ..mesh.labeling_graph import labeling_graph
from ..mesh.simplices import face_normals
from ..mesh.validity import invalidity, labeling_report


def remove_turning_points(V, F, L, TT, *, accept=None, max_rings: int = 3, min_fidelity: float = -0.25,
                          max_edits: int = 64):
    """Relabel faces at turning points while their count drops and the invalidity does not rise.

    Parameters
    ----------
    V : (nV, 3) float64 reference geometry; F : (nF, 3) int32; L : (nF,) int8; TT : (nF, 3) int32.
    accept : callable L_new -> bool, optional
        Guard on a candidate (the repair loop: no more axes infeasible, no collapsed walls).
    max_rings : int
        Widest candidate: the faces within this many vertex rings of the turning point.
    min_fidelity : float
        Every relabelled face keeps n . a_l above this on V: no face turned against its new label, but
        faces at right angles to it are allowed, because a turning point often sits on a sharp edge
        (hexme_i03o_m3: all 6, the relabelled faces at -0.16 .. 0.13 to their new labels).
    max_edits : int
        Bound on the edits kept.

    Returns
    -------
    L : (nF,) int8 new labels
    n_edits : int, number of relabels kept

    Notes
    -----
    At a turning point v of the boundary between charts A and B, the candidates are the faces of A
    within k vertex rings of v taking B's label, and those of B taking A's, for k = 1 .. ``max_rings``
    (narrowest first; of the two, the one whose faces fit their new label best first). The first
    candidate that lowers the number of turning points, does not raise the V1 + V2 + V3s count and
    passes ``accept`` is kept; the turning points are then found again. Deterministic.
    """
    L = np.asarray(L, dtype=np.int8).copy()
    N, _ = face_normals(V, F)
    report, details = _report(V, F, L, TT)
    base = invalidity(report)
    n_edits = 0
    while report.turning_points and n_edits < max_edits:
        kept = None
        g = details.graph
        for v, b in zip(details.turning_points.tolist(), details.turning_point_boundaries.tolist()):
            kept = _first_accepted(V, F, L, TT, N, g, v, b, report.turning_points, base, accept, max_rings,
                                   min_fidelity)
            if kept is not None:
                break
        if kept is None:
            break
        L, base, report, details = kept
        n_edits += 1
    return L, n_edits


def _first_accepted(V, F, L, TT, N, g, v, b, n_turning, base, accept, max_rings, min_fidelity):
    """(L, invalidity, report, details) of the first candidate at turning point ``v`` of boundary ``b``
    (:func:`remove_turning_points`), or None."""
    near = np.zeros(len(V), dtype=bool)
    near[v] = True
    charts = g.boundary_charts[b]
    for _ in range(max_rings):
        near = grow_vertices(F, near, 1)
        inside = near[F].all(axis=1)
        cands = []
        for src, dst in ((charts[0], charts[1]), (charts[1], charts[0])):
            faces = np.flatnonzero(inside & (g.facet2chart == src))
            lab = int(g.chart_label[dst])
            fid = labels.fidelity(N[faces], np.full(faces.size, lab))
            if faces.size and fid.min() > min_fidelity:
                cands.append((-float(fid.mean()), faces, lab))
        for _, faces, lab in sorted(cands, key=lambda c: c[0]):  # the faces that fit their new label best first
            trial = L.copy()
            trial[faces] = lab
            report, details = _report(V, F, trial, TT)
            if report.turning_points >= n_turning:
                continue
            score = invalidity(report)  # V1 + V2 + V3s of the graph the report was built on
            if score <= base and (accept is None or accept(trial)):
                return trial, score, report, details
    return None


def _report(V, F, L, TT):
    """:func:`stages.mesh.validity.labeling_report` on the labelling graph built with the adjacency ``TT``."""
    return labeling_report(V, F, L, graph=labeling_graph(V, F, L, TT=TT))
