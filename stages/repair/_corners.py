"""Splitting of corners that break the strict corner rule by a one-ring relabel (algorithm.md §4.5.6, §5.2 V3s).

A vertex where four charts meet with two boundaries of each of two axes (axis counts (0, 2, 2): e.g. the
thread end of a screw flush with an edge of the core, or a step band ending exactly on a wall corner) is
relaxed-valid but no hexahedral corner: it needs two corners of valence 3. Relabelling the faces of one
chart around the vertex with the label of a neighbouring chart there moves that chart off the vertex,
so the other two charts meet along a new short boundary whose ends are the two valence-3 corners (the
paper's degenerate-edge move, Fig. 13/15, at the scale of one vertex ring).
"""
from __future__ import annotations

import numpy as np

from ..mesh import labels
from ..mesh.label_cleanup import invalidity_count
from ..mesh.simplices import face_normals
from ..mesh.validity import strict_corner_ok


def split_corners(V, F, L, TT, *, accept=None, min_fidelity: float = -1e-9, max_tries: int = 8,
                  max_passes: int = 4):
    """Relabel one-ring fans at strictly invalid corners while the V1 + V2 + V3s count drops.

    Parameters
    ----------
    V : (nV, 3) float64 rest geometry; F : (nF, 3) int32; L : (nF,) int8; TT : (nF, 3) int32.
    accept : callable (L_new, axis) -> bool, optional
        Guard on a candidate (the repair loop: the feasibility LP of the new label's axis stays feasible).
    min_fidelity : float
        Every relabelled face keeps n . a_l above this on V (no face turned against its new label).
    max_tries : int
        Candidates offered to ``accept`` per corner, best first.
    max_passes : int
        Bound on the passes over the invalid corners.

    Returns
    -------
    L : (nF,) int8 new labels
    n_fixed : int, number of fans relabelled

    Notes
    -----
    Candidates at a corner v: every (chart label c, other label l around v, l not of c's axis) -- the
    faces labelled c around v take l. They are ranked by the invalidity count, then by the area-weighted
    fidelity n . a_l of the relabelled faces on V; the first that lowers the count and passes ``accept``
    wins. Deterministic.
    """
    L = np.asarray(L, dtype=np.int8).copy()
    N, A = face_normals(V, F)
    base, g = invalidity_count(V, F, L, TT)
    n_fixed = 0
    for _ in range(max_passes):
        bad = g.corners[~strict_corner_ok(g.corner_axis_counts, g.corner_opposite)]
        improved = False
        for v in bad.tolist():  # loop over the few invalid corners, vectorised candidates
            ring = np.flatnonzero((F == v).any(axis=1))
            present = np.unique(L[ring])
            cands = []
            for c in present.tolist():
                fan = ring[L[ring] == c]
                for lab in present[labels.axis(present) != labels.axis(c)].tolist():
                    f = labels.fidelity(N[fan], np.full(len(fan), lab))
                    if f.min() <= min_fidelity:
                        continue
                    trial = L.copy()
                    trial[fan] = lab
                    score, g_t = invalidity_count(V, F, trial, TT)
                    if score < base:
                        cands.append(((score, -float((f * A[fan]).sum() / A[fan].sum()), c, lab), trial, g_t))
            cands.sort(key=lambda t: t[0])
            for key, trial, g_t in cands[:max_tries]:
                if accept is None or accept(trial, int(labels.axis(key[3]))):
                    base, L, g = key[0], trial, g_t
                    n_fixed += 1
                    improved = True
                    break
        if not improved:
            break
    return L, n_fixed
