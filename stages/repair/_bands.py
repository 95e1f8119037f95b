"""Step bands from the jumps of a slack LP (algorithm.md §4.5-4.6; Sokolov-Ray make-step, §8).

The horizontal faces that the LP of dimension d cannot keep flat form the seeds. Per edge-connected seed
component (inside one chart): its height gamma (rise of h across it), its wall label (from the
LP height gradient: a top face ascending towards +s gets a wall facing -s, a bottom face one facing +s),
and its weight (its LP slack, i.e. gamma x cut length). Only the heaviest
component of every horizontal chart becomes a step in one round (the total-variation optimum is
degenerate: one jump split over parallel cuts costs the same, and every step costs a grid layer). The
chosen seed is widened symmetrically across the wall inside its chart by up to
clamp(round(gamma / l), 1, max_rings) edge lengths, never past ``max_chart_fraction`` of the chart area;
:func:`place_steps` keeps the widest band that does not break local validity.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from ..mesh import adjacency, labels, union_find
from ..mesh.labeling_graph import charts
from ..mesh.simplices import face_normals
from ._axis_lp import scaled_gradients


@dataclass(frozen=True)
class Step:
    """One proposed step: a band relabelled ``label`` (a wall of the LP dimension ``axis``)."""

    candidates: tuple   # (k_i,) int32 bands, widest first, the seed last
    axis: int
    label: int
    height: float
    chart: int          # horizontal chart it splits (ids of the labelling it was computed on)
    weight: float       # gamma x cut length


def face_gradients(G, F, h):
    """(nF, 3) gradient of the P1 function ``h`` on every face of G (zero on degenerate faces)."""
    _, A = face_normals(G, F)
    grad = np.einsum("fk,fkc->fc", h[F], scaled_gradients(G, F))
    return np.divide(grad, 2.0 * A[:, None], out=np.zeros_like(grad), where=A[:, None] > 0)


def seed_components(surf, L, lp, *, rel: float = 1e-6):
    """Seed faces (horizontal, not flat in the LP) and their components.

    Returns
    -------
    comp : (nF,) int32, component id of every seed face, -1 elsewhere
    n_comp : int
    ranges : (nF,) float64, vertex-height range of every face
    """
    F, TT = surf.F, surf.TT
    d = lp.axis
    hF = lp.h[F]
    ranges = hF.max(axis=1) - hF.min(axis=1)
    max_jump = float(ranges[lp.faces].max()) if lp.faces.size else 0.0
    hor = labels.axis(L) == d
    # relative to the largest jump (dual-simplex vertices are sharp), and above round-off
    seed = hor & (ranges > max(rel * max_jump, 1e-7 * surf.ell))
    _, facet2chart, _ = charts(F, L, TT)
    nb = np.where(TT >= 0, TT, 0)
    mask = seed[:, None] & seed[nb] & (facet2chart[:, None] == facet2chart[nb])
    g = adjacency.face_graph(F, mask)
    _, lab = connected_components(g, directed=False)
    ids = np.unique(lab[seed], return_inverse=True)[1] if seed.any() else np.zeros(0, np.int64)
    comp = np.full(len(F), -1, dtype=np.int32)
    comp[seed] = ids
    return comp, int(seed.any() and ids.max() + 1), ranges, facet2chart


def dangling_seeds(surf, L, lp):
    """(nF,) bool faces of the jumps of ``lp`` that do not cut their chart.

    A step cuts its horizontal chart: the band runs from one stretch of the chart's border to another
    (the ring's top, from its inner to its outer loop). A jump whose faces touch the border along one
    stretch only, or not at all, is a local height defect (a face at a chart corner, lifted to the
    next turn of a screw thread) that the LP finds cheaper than a cut; no wall band realises it (it
    becomes a one-face step and an invalid corner). Stretches are counted as touched border vertices
    minus the border edges of the seed faces (a forest of paths); a component touching a whole border
    loop counts as a cut.
    """
    comp, n_comp, _, facet2chart = seed_components(surf, L, lp)
    dangling = np.zeros(surf.nF, dtype=bool)
    if n_comp == 0:
        return dangling
    E2F = surf.E2F
    border = (E2F[:, 1] >= 0) & (facet2chart[E2F[:, 0]] != facet2chart[np.maximum(E2F[:, 1], 0)])
    on_border = np.zeros(surf.nV, dtype=bool)
    on_border[surf.E[border].ravel()] = True
    seeds = np.flatnonzero(comp >= 0)
    # (vertex, component) and (edge, component) keys of the seed faces
    vk = np.unique(surf.F[seeds].astype(np.int64) * n_comp + comp[seeds, None])
    vk = vk[on_border[vk // n_comp]]
    nodes = np.bincount(vk % n_comp, minlength=n_comp)
    ek = np.unique(surf.F2E[seeds].astype(np.int64) * n_comp + comp[seeds, None])
    ek = ek[border[ek // n_comp]]
    runs = nodes - np.bincount(ek % n_comp, minlength=n_comp)
    bad = (runs == 1) | (nodes == 0)
    dangling[seeds] = bad[comp[seeds]]
    return dangling


def propose_steps(surf, G, L, lp, *, max_rings: int = 3, max_chart_fraction: float = 0.3,
                  per_chart: int = 1) -> list[Step]:
    """Steps proposed by the slack LP ``lp`` of dimension ``lp.axis`` (see the module docstring)."""
    F, V = surf.F, surf.V
    d = lp.axis
    comp, n_comp, ranges, facet2chart = seed_components(surf, L, lp)
    if n_comp == 0:
        return []
    seeds = np.flatnonzero(comp >= 0)
    c = comp[seeds]
    # wall label per seed face from the LP gradient in G, area-weighted majority per component
    grad = face_gradients(G, F, lp.h)[seeds]
    sigma = labels.sign(L[seeds])[:, None]
    score = (-sigma * grad) @ labels.DIRECTIONS.T
    score[:, [2 * d, 2 * d + 1]] = -np.inf
    lab = np.argmax(score, axis=1)
    _, A = face_normals(V, F)
    votes = np.zeros((n_comp, 6))
    np.add.at(votes, (c, lab), A[seeds])
    comp_label = np.argmax(votes, axis=1)
    # gamma: total rise of h across the component (the jump may be spread over parallel rows)
    hi = np.full(n_comp, -np.inf)
    lo = np.full(n_comp, np.inf)
    hF = lp.h[F[seeds]]
    np.maximum.at(hi, c, hF.max(axis=1))
    np.minimum.at(lo, c, hF.min(axis=1))
    gamma = hi - lo
    # weight: the LP's slack (height x cut length) inside each component
    tv = np.zeros(len(F))
    tv[lp.faces] = lp.tv
    weight = np.bincount(c, weights=tv[seeds], minlength=n_comp)
    chart_of = facet2chart[seeds[np.unique(c, return_index=True)[1]]]
    # the heaviest component(s) of every chart
    order = np.lexsort((-weight, chart_of))
    rank = np.arange(n_comp) - np.searchsorted(chart_of[order], chart_of[order])
    chosen = order[rank < per_chart]
    chart_area = np.bincount(facet2chart, weights=A)
    Gc = G[F].mean(axis=1)
    steps = []
    for k in chosen:  # loop over charts (at most one step each), vectorised body
        chart = int(chart_of[k])
        lab = int(comp_label[k])
        rings = int(np.clip(round(gamma[k] / surf.ell), 1, max_rings))
        seed = comp == k
        widths = [_slab(seed, facet2chart == chart, Gc, surf, d, labels.axis(lab), r) for r in range(rings, 0, -1)]
        widths = [w for w in widths if A[w].sum() <= max_chart_fraction * chart_area[chart]] + [seed]
        steps.append(Step(tuple(np.flatnonzero(w).astype(np.int32) for w in widths), d, lab,
                          float(gamma[k]), chart, float(weight[k])))
    return steps


def place_steps(L, steps, invalidity, F=None):
    """Relabel the bands of ``steps``; the higher step wins where two overlap (Sokolov-Ray Fig. 14).

    Every step takes its widest candidate band that does not increase ``invalidity(L)`` (the number of
    local validity violations), else its seed band (the cleanup and opposite-label passes follow). With
    ``F``, band faces tied to one horizontal chart are given back to it (:func:`release_tied`).

    Returns
    -------
    L : (nF,) int8 new labels
    faces : list of (k,) int32, the band placed for every step (in the order of ``steps``)
    """
    L = L.copy()
    placed = [None] * len(steps)
    for i in sorted(range(len(steps)), key=lambda i: steps[i].height):
        base = invalidity(L)
        for faces in steps[i].candidates:
            trial = L.copy()
            trial[faces] = steps[i].label
            if F is not None:
                trial = release_tied(F, trial, L, faces, steps[i].axis)
            if invalidity(trial) <= base or faces is steps[i].candidates[-1]:
                L, placed[i] = trial, faces[trial[faces] == steps[i].label].astype(np.int32)
                break
    return L, placed


def tied_faces(F, L, d):
    """Wall faces of dimension ``d`` whose three vertices lie on one horizontal chart class of ``d``.

    Such a face (an ear of a band's boundary, or a face left between two pieces of one chart by a
    relabelling) has no height difference to carry: no polycube of the labels realises it (it
    collapses), and its wall row of the dimension-d LP cannot be satisfied.

    Returns
    -------
    tied : (nF,) bool
    label : (nF,) int8, the label of the horizontal chart each tied face lies on (-1 elsewhere)
    """
    hor = labels.axis(L) == d
    tri = F[hor]
    nV = int(F.max()) + 1
    k, cls = union_find.classes(nV, np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]]]))
    on = np.zeros(nV, dtype=bool)
    on[tri.ravel()] = True
    class_label = np.full(k, -1, dtype=np.int8)
    class_label[cls[tri[:, 0]]] = L[hor]
    c = cls[F]
    tied = ~hor & on[F].all(axis=1) & (c[:, 0] == c[:, 1]) & (c[:, 1] == c[:, 2])
    return tied, np.where(tied, class_label[c[:, 0]], -1).astype(np.int8)


def release_tied(F, L, L_before, faces, d, *, max_passes: int = 4):
    """Give the band ``faces`` that are :func:`tied_faces` of ``d`` back to their labels ``L_before``."""
    L = L.copy()
    faces = np.asarray(faces)
    for _ in range(max_passes):
        tied = tied_faces(F, L, d)[0][faces]
        if not tied.any():
            break
        L[faces[tied]] = L_before[faces[tied]]
    return L


def _slab(seed, inside, Gc, surf, d, s_axis, rings):
    """Faces of ``inside`` connected to ``seed`` within its bounding box widened by ``rings`` edge
    lengths across the wall (axis ``s_axis``) and half an edge along it: a straight band, which does
    not leak around chart corners the way a vertex-ring dilation does."""
    t_axis = 3 - d - s_axis
    lo = Gc[seed].min(axis=0)
    hi = Gc[seed].max(axis=0)
    pad = np.zeros(3)
    pad[d] = np.inf  # the chart need not be flat along d in G (first round: G = the deformed input)
    pad[s_axis] = rings * surf.ell
    pad[t_axis] = 0.5 * surf.ell
    box = inside & np.all((Gc >= lo - pad) & (Gc <= hi + pad), axis=1) | seed
    nb = np.where(surf.TT >= 0, surf.TT, 0)
    g = adjacency.face_graph(surf.F, box[:, None] & box[nb])
    _, comp = connected_components(g, directed=False)
    keep = np.zeros(comp.max() + 1, dtype=bool)
    keep[comp[seed]] = True
    return box & keep[comp]


def placement_tie_break(surf, facet2chart, corners, *, eps: float = 0.1):
    """(nF,) relative extra jump cost in [0, eps]: eps at the chart corners, 0 at the face of each chart
    farthest from them (geodesic distance along mesh edges, normalised per chart).

    The slack LP's total variation does not care where, nor over how many parallel cuts, a jump is
    spread; this makes the optimum unique and puts the step far from existing corners, where a new wall
    creates neither tiny charts nor high-valence corners.
    """
    nV = surf.nV
    if len(corners) == 0:
        return np.zeros(surf.nF)
    g = sp.csr_matrix((surf.edge_length, (surf.E[:, 0], surf.E[:, 1])), shape=(nV, nV))
    dist = dijkstra(g, directed=False, indices=np.asarray(corners), min_only=True)
    dist = np.where(np.isfinite(dist), dist, 0.0)
    dF = dist[surf.F].mean(axis=1)
    far = np.zeros(int(facet2chart.max()) + 1)
    np.maximum.at(far, facet2chart, dF)
    return eps * (1.0 - np.divide(dF, far[facet2chart], out=np.zeros_like(dF), where=far[facet2chart] > 0))
