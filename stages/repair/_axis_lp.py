"""Per-axis Sokolov-Ray LP on a labelled triangle surface (algorithm.md §4.3-4.4).

For the LP dimension d, faces labelled ±d are *horizontal* (their vertices should share one height
per chart) and the others are *walls* (the height must increase along e_d at a positive rate, in the
reference geometry G). Two problems are built from the same wall rows:

* :func:`feasibility` (zero objective, g = 0): the vertices of every horizontal chart are merged into
  one unknown, so the LP has one column per chart plus one per wall-interior vertex. Infeasible
  (HiGHS status 2) iff no fold-over-free height function aligns the labels (Sokolov-Ray §6).
* :func:`slack_lp` (always feasible): every edge of the horizontal faces in ``free`` gets an L1 slack
  of weight W * length; the optimum says where the height *must* jump (the step-placement LP of
  Sokolov-Ray §7). Infeasible iff the weighted slack exceeds tau.

An axis counts as feasible when the rows along the projected e_d or along boundary-aligned upward
directions (:mod:`._direction_field`) admit heights (:func:`feasibility`). Both problems are skipped
when h = G[:, d] already solves them (:func:`identity_heights`: the classes are flat in G, as in every
fast polycube), and :func:`region_slack_lp` solves the slack LP on a sub-surface only.

Wall rows are ``2A_t grad_t h . e_d >= 2A_t beta |P_t e_d|^2``; multiplying by 2A_t makes the
coefficients ``(n_t x (p_{k+2} - p_{k+1}))_d``, O(edge length), which keeps HiGHS stable on
near-degenerate faces (prototype, §4.8). A wall whose label is not the closest axis of its normal in G
(an edit: a step band is horizontal in G) gets the row of its label-implied upward direction instead
(:func:`label_directions`, §4.3 item 3, strict: rate >= beta), and the closest-axis walls touching such a
face only must not descend (rate >= 0: G does not show the new chart corners at a band's ends).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from ..mesh import labels, union_find
from ..mesh.errors import StageFailedError
from ..mesh.simplices import face_normals
from ._direction_field import wall_directions

#: (method, presolve) tried in order when HiGHS reports a numerical failure (status 4); HiGHS's presolve
#: fails ("Not Set") on some feasibility LPs of free heights that every method solves without it
_METHODS = (("highs-ds", True), ("highs-ds", False), ("highs", True), ("highs-ipm", False))


@dataclass(frozen=True)
class WallRows:
    """Monotone-wall constraints of one dimension: ``coef @ h[F[faces]] >= rhs`` per row."""

    faces: np.ndarray      # (nR,) int32 wall faces with a constraint
    coef: np.ndarray       # (nR, 3) float64 coefficients of the three vertices
    rhs: np.ndarray        # (nR,) float64
    n_degenerate: int      # walls skipped: tiny area, or normal nearly opposite to the label, in G
    n_transition: int      # walls whose label is not the closest axis in G: label-implied rows


@dataclass(frozen=True)
class Solve:
    """Outcome of one HiGHS call (after retries)."""

    x: np.ndarray | None
    status: int
    method: str
    retries: int
    seconds: float


@dataclass(frozen=True)
class SlackLP:
    """Result of :func:`slack_lp` for dimension ``axis``.

    h : (nV,) heights; faces : (nS,) int32 free horizontal faces; tv : (nS,) their slack
    A |grad h|_1 (height x cut length); slack : tv.sum(); feasible : slack <= tau.
    """

    axis: int
    h: np.ndarray
    faces: np.ndarray
    tv: np.ndarray
    slack: float
    tau: float
    feasible: bool
    solve: Solve


def wall_rows(G, F, L, d, *, eta: float = 0.05, beta: float = 1.0, area_rel: float = 1e-10,
              min_fidelity: float = -0.5, min_agree: float = 0.5, edited=None, aligned: bool = False) -> WallRows:
    """Rows of the monotone-wall inequality for every usable wall face of dimension ``d`` in G.

    A wall whose label is the closest axis of its normal in G or within 60 degrees of it (fidelity >=
    ``min_agree``), and with 1 - (n . e_d)^2 >= ``eta``, gets the §4.3 item 2 row along the projection of
    e_d; any other wall (a step band, which is horizontal in G; a relabelled island; an
    opposite-label band) gets the label-implied row of :func:`label_directions` (§4.3 item 3), so a
    labelling edit never removes the constraint that makes an axis infeasible. Walls of (near) zero area
    in G, or whose normal is nearly opposite to their label (fidelity <= ``min_fidelity``), get no row.
    ``edited`` (nF,) bool marks the faces relabelled by the repair: closest-axis walls sharing a vertex
    with one of them only must not descend (G does not show the chart corners of a new band's ends).
    ``aligned`` replaces the projected e_d of those walls by the boundary-aligned upward directions of
    :func:`._direction_field.wall_directions` (same length, so the same rate).
    """
    N, A = face_normals(G, F)
    wall = labels.axis(L) != d
    pi = 1.0 - N[:, d] ** 2
    tiny = A <= area_rel * max(float(A.mean()), 1e-300)
    fid = labels.fidelity(N, L)
    closest = (labels.closest(N) == L) | (fid >= min_agree)
    agree = wall & ~tiny & closest & (pi >= eta)  # pi >= 1/4 for these walls: eta <= 0.25 is a no-op
    rule = wall & ~tiny & ~agree & (fid > min_fidelity)
    use_a = np.flatnonzero(agree)
    use_r = np.flatnonzero(rule)
    use = np.concatenate([use_a, use_r]).astype(np.int32)
    grad = scaled_gradients(G, F[use])
    u = np.zeros((len(use), 3))
    if aligned:  # upward directions that cross level chart boundaries at right angles (_direction_field)
        u[:len(use_a)] = wall_directions(G, F, L, d)[use_a]
    else:
        u[:len(use_a), d] = 1.0
    u[len(use_a):] = label_directions(N[use_r], L[use_r], d)
    coef = np.einsum("rkc,rc->rk", grad, u)
    rhs = 2.0 * A[use] * beta * np.concatenate([pi[use_a], np.ones(len(use_r))])
    if edited is not None:  # a step band's end edge lies along the upward direction of the wall it ends on
        near = np.zeros(len(G), dtype=bool)
        near[F[edited].ravel()] = True
        rhs[:len(use_a)][near[F[use_a]].any(axis=1)] = 0.0
    return WallRows(use, coef, rhs, int((wall & ~agree & ~rule).sum()), len(use_r))


def label_directions(N, L, d):
    """(n, 3) unit "upward" direction of dimension ``d`` inside faces whose normal N disagrees with their
    wall label L: ``Q e_d``, Q the smallest rotation taking a_L onto N (so Q^T maps the face onto a
    face of normal a_L, in which e_d is upward).

    For a face that is horizontal in G (n = sigma e_d) this is ``-sigma a_L``: a top face ascending towards
    +s becomes a wall facing -s (§4.5.3), the transition-triangle direction of §4.3 item 3; for a face
    tilted in the plane of a_L and e_d it is the direction of ``P e_d`` (the item 2 row).
    """
    a = labels.DIRECTIONS[L]
    c = np.einsum("ij,ij->i", a, N)
    k = np.cross(a, N)
    e = np.zeros(3)
    e[d] = 1.0
    # Rodrigues: Q v = c v + k x v + k (k . v) / (1 + c)
    return c[:, None] * e + np.cross(k, e) + k * (k[:, d] / (1.0 + c))[:, None]


def horizontal_classes(F, L, d, nV, faces=None):
    """Merge the vertices of horizontal faces (all of them, or the mask ``faces``): (k, cls (nV,))."""
    hor = labels.axis(L) == d if faces is None else faces
    tri = F[hor]
    pairs = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]]])
    return union_find.classes(nV, pairs)


def _solve(c, A_ub, b_ub, A_eq, b_eq, bounds, *, allow_infeasible: bool) -> Solve:
    """linprog with the dual simplex first; status 4 (numerical) retries with the next of ``_METHODS``."""
    t0 = time.perf_counter()
    names = [m if presolve else f"{m} (no presolve)" for m, presolve in _METHODS]
    for retries, (method, presolve) in enumerate(_METHODS):
        res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method=method,
                      options={"presolve": presolve})
        if res.status == 0 or (res.status == 2 and allow_infeasible):
            return Solve(res.x if res.status == 0 else None, int(res.status), names[retries], retries,
                         time.perf_counter() - t0)
        if res.status != 4:
            break
    raise StageFailedError(
        f"repair LP failed: HiGHS status {res.status} ({res.message}) after {retries + 1} methods "
        f"{names[:retries + 1]}. The reference geometry has near-degenerate walls; refine or clean the mesh."
    )


def _rows_matrix(rows: WallRows, F, cls, k):
    """(nR, k) CSR matrix of the wall rows on the class unknowns (duplicate classes summed)."""
    nR = len(rows.faces)
    r = np.repeat(np.arange(nR), 3)
    return sp.csr_matrix((rows.coef.ravel(), (r, cls[F[rows.faces]].ravel())), shape=(nR, k))


def feasibility(G, F, L, d, **row_options) -> Solve:
    """Pure feasibility LP of dimension d on merged horizontal-chart unknowns (status 0 or 2).

    An axis is feasible when the rows along the projected e_d or, failing those, the rows along the
    boundary-aligned upward directions (:mod:`._direction_field`) have a solution: the first are
    exact where G is a polycube, the second where G bends a level chart boundary along e_d (a chart
    reaching into a dent as a tongue). Both are per-face approximations of the polycube's height
    function; the slack LP (step placement) keeps the projected rows, whose walls alone are always
    solvable (h = G_d), so it only runs on axes that both row sets reject.
    """
    sol = _feasibility(G, F, L, d, **row_options)
    if sol.status == 2 and not row_options.get("aligned"):
        aligned = _feasibility(G, F, L, d, **dict(row_options, aligned=True))
        if aligned.status == 0:
            return dataclasses.replace(aligned, seconds=sol.seconds + aligned.seconds)
        return dataclasses.replace(sol, seconds=sol.seconds + aligned.seconds)
    return sol


def _feasibility(G, F, L, d, **row_options) -> Solve:
    rows = wall_rows(G, F, L, d, **row_options)
    k, cls = horizontal_classes(F, L, d, len(G))
    if len(rows.faces) == 0:
        return Solve(np.zeros(k), 0, "trivial", 0, 0.0)
    M = _rows_matrix(rows, F, cls, k)
    t0 = time.perf_counter()
    h0 = identity_heights(G, d, cls, k, M, rows.rhs)
    if h0 is not None:
        return Solve(h0, 0, "identity", 0, time.perf_counter() - t0)
    return _solve(np.zeros(k), -M, -rows.rhs, None, None, (None, None), allow_infeasible=True)


def identity_heights(G, d, cls, k, M, rhs, *, rel: float = 1e-9):
    """(k,) class heights G[:, d] when they solve the wall rows exactly, else None (an exact shortcut).

    The rows are tight on h = G[:, d] (``2A grad G_d . e_d = 2A |P e_d|^2``), so wherever the classes are
    flat along d in G -- always in a fast polycube of the current labels (§4.2) -- this h is feasible with
    zero slack and minimal wall stretch: an optimum of both LPs, found without HiGHS.
    """
    z = G[:, d]
    cnt = np.bincount(cls, minlength=k)
    h = np.bincount(cls, weights=z, minlength=k) / np.maximum(cnt, 1)
    scale = max(float(np.abs(z).max(initial=0.0)), 1e-300)
    if np.abs(z - h[cls]).max(initial=0.0) > rel * scale:
        return None
    if len(rhs) and (rhs - M @ h).max() > rel * max(float(np.abs(rhs).max()), 1e-300):
        return None
    return h


def slack_lp(surf, G, L, d, *, free=None, W: float = 1e4, tie_break=None,
             tau: float, **row_options) -> SlackLP:
    """Repair LP of dimension d: wall rows + anisotropic L1 slack on the in-plane gradient of ``free`` faces.

    Parameters
    ----------
    surf : Surface
        The surface (F and the rest positions V, used where a horizontal face is degenerate in G).
    G : (nV, 3) float64
        Reference geometry; L : (nF,) int8 labels.
    free : (nF,) bool, optional
        Horizontal faces that may be non-flat; the other horizontal faces stay exactly flat (their
        vertices are merged), which shrinks the LP to the conflicting region (§4.9). Default: all.
    W : float
        Weight of a jump per unit cut length (Sokolov-Ray's 10000).
    tie_break : (nF,) float64 >= 0, optional
        Relative extra cost per face (epsilon), to make the cut location unique.
    tau : float
        Infeasibility threshold on the slack.

    Notes
    -----
    The slack of a horizontal face t is ``A_t (|grad h . e_a| + |grad h . e_b|)`` with a, b the two
    other axes: the total variation of h measured in the L1 norm of the chart plane. It is zero iff the
    chart is flat, and it makes an axis-aligned cut of length c and height gamma cost gamma c, a
    diagonal one sqrt(2) gamma c: the LP prefers the cuts that are polycube walls (the per-edge slack
    of §4.3 instead prefers cuts along the triangulation's diagonals).    """
    F = surf.F
    nV = len(G)
    hor = labels.axis(L) == d
    free = hor if free is None else (free & hor)
    rows = wall_rows(G, F, L, d, **row_options)
    t0 = time.perf_counter()
    k_all, cls_all = horizontal_classes(F, L, d, nV)
    h0 = identity_heights(G, d, cls_all, k_all, _rows_matrix(rows, F, cls_all, k_all), rows.rhs)
    if h0 is not None:  # every horizontal face flat in G and the rows hold: zero slack, no LP needed
        faces = np.flatnonzero(free).astype(np.int32)
        solve = Solve(None, 0, "identity", 0, time.perf_counter() - t0)
        return SlackLP(d, h0[cls_all], faces, np.zeros(len(faces)), 0.0, tau, True, solve)
    k, cls = horizontal_classes(F, L, d, nV, faces=hor & ~free)
    faces = np.flatnonzero(free).astype(np.int32)
    nS = len(faces)
    M = _rows_matrix(rows, F, cls, k)
    # objective: integrated wall stretch sum A_t grad h . e_d = 1/2 sum_rows coef . h, plus W/2 (1 + eps) |s|
    c_h = 0.5 * np.asarray(M.sum(axis=0)).ravel()
    eps = np.zeros(nS) if tie_break is None else tie_break[faces]
    w = np.tile(0.5 * W * (1.0 + eps), 2)  # two in-plane axes per face
    c = np.concatenate([c_h, w, w])
    A_ub = sp.hstack([-M, sp.csr_matrix((M.shape[0], 4 * nS))], format="csr")
    A_eq = _plane_gradient_rows(surf, G, faces, d, cls, k) if nS else None
    bounds = np.zeros((k + 4 * nS, 2))
    bounds[:k] = (-np.inf, np.inf)
    bounds[k:, 1] = np.inf
    bounds[_gauge(F, cls, k)] = 0.0
    sol = _solve(c, A_ub, -rows.rhs, A_eq, np.zeros(2 * nS) if nS else None, bounds, allow_infeasible=False)
    h = sol.x[:k][cls]
    s = sol.x[k:].reshape(2, 2 * nS)
    tv = 0.5 * (s[0] + s[1]).reshape(2, nS).sum(axis=0) if nS else np.zeros(0)
    slack = float(tv.sum())
    return SlackLP(d, h, faces, tv, slack, tau, slack <= tau, sol)


#: entries of a face's scaled gradients below this fraction of its largest are round-off, set to 0
SNAP_REL = 1e-6


def scaled_gradients(G, F):
    """(nF, 3, 3) 2A_t grad phi_k of the three hat functions of every face: n x (p_{k+2} - p_{k+1}).

    Entries below ``SNAP_REL`` x the face's largest are zeroed: on an axis-aligned face they are
    exactly 0 up to the round-off of the input coordinates (a CAD mesh read from OBJ), and HiGHS fails
    on rows that mix 1e-12 with 1e-1 (status 4 with every method)."""
    N, _ = face_normals(G, F)
    P = G[F]
    g = np.cross(N[:, None, :], np.roll(P, -2, axis=1) - np.roll(P, -1, axis=1))
    scale = np.abs(g).max(axis=(1, 2), keepdims=True)
    g[np.abs(g) < SNAP_REL * scale] = 0.0
    return g


def _plane_gradient_rows(surf, G, faces, d, cls, k, area_rel: float = 1e-10):
    """Rows ``2A grad h . e_a - s+ + s- = 0`` for the two in-plane axes a of every face (rest geometry
    where the face is degenerate in G, so that flatness is still imposed there)."""
    F = surf.F[faces]
    _, A = face_normals(G, F)
    Gt = np.where((A <= area_rel * max(float(A.mean()), 1e-300))[:, None, None], surf.V[F], G[F])
    grad = scaled_gradients(Gt.reshape(-1, 3), np.arange(3 * len(F)).reshape(-1, 3))
    nS = len(faces)
    blocks = []
    for i, a in enumerate(x for x in range(3) if x != d):
        r = i * nS + np.arange(nS)
        blocks.append((np.repeat(r, 3), cls[F].ravel(), grad[:, :, a].ravel()))
    rr = np.concatenate([b[0] for b in blocks])
    cc = np.concatenate([b[1] for b in blocks])
    vv = np.concatenate([b[2] for b in blocks])
    rs = np.arange(2 * nS)
    rows = np.concatenate([rr, rs, rs])
    cols = np.concatenate([cc, k + rs, k + 2 * nS + rs])
    vals = np.concatenate([vv, -np.ones(2 * nS), np.ones(2 * nS)])
    return sp.csr_matrix((vals, (rows, cols)), shape=(2 * nS, k + 4 * nS))


def _gauge(F, cls, k):
    """One class id per connected component of the surface (the class of its first vertex)."""
    nV = len(cls)
    pairs = np.concatenate([F[:, [0, 1]], F[:, [1, 2]]])
    _, comp = union_find.classes(nV, pairs)
    first_vertex = np.unique(comp, return_index=True)[1]
    return np.unique(cls[first_vertex])


def region_slack_lp(surf, G, L, d, region, *, free=None, tie_break=None, tau: float, **options) -> SlackLP:
    """:func:`slack_lp` on the sub-surface of the faces ``region`` (nF,) bool, returned at full size.

    The conflicting region of an infeasible axis (the charts on its ascending loops and the walls
    around the loop arcs, algorithm.md §4.9) carries the whole jump; the walls and charts outside it
    only add columns. Dropping them relaxes the LP, so its slack is a lower bound of the full one
    (the caller falls back to the full LP when it is not infeasible). Outside the region, ``h`` is 0
    on walls and constant on every horizontal class; ``tv`` is 0 there.
    """
    F = surf.F
    sub = np.flatnonzero(region)
    used = np.zeros(surf.nV, dtype=bool)
    used[F[sub].ravel()] = True
    vert = np.flatnonzero(used)
    remap = np.full(surf.nV, -1, dtype=np.int32)
    remap[vert] = np.arange(len(vert), dtype=np.int32)
    part = _SubSurface(surf.V[vert], remap[F[sub]])
    if options.get("edited") is not None:
        options = dict(options, edited=options["edited"][sub])
    lp = slack_lp(part, G[vert], L[sub], d, free=None if free is None else free[sub],
                  tie_break=None if tie_break is None else tie_break[sub], tau=tau, **options)
    h = np.zeros(surf.nV)
    h[vert] = lp.h
    k, cls = horizontal_classes(F, L, d, surf.nV)
    hor = labels.axis(L) == d
    fixed = hor if free is None else hor & ~free
    flat = np.zeros(surf.nV, dtype=bool)
    flat[F[fixed].ravel()] = True  # vertices of merged classes: one height per class, as in slack_lp
    mean = np.bincount(cls[flat], weights=h[flat], minlength=k) / np.maximum(np.bincount(cls[flat], minlength=k), 1)
    h[flat] = mean[cls[flat]]
    faces = np.flatnonzero(hor if free is None else free & hor).astype(np.int32)
    tv = np.zeros(len(F))
    tv[sub[lp.faces]] = lp.tv
    return SlackLP(d, h, faces, tv[faces], lp.slack, tau, lp.feasible, lp.solve)


@dataclass(frozen=True)
class _SubSurface:
    """The two fields of a Surface that :func:`slack_lp` reads."""

    V: np.ndarray
    F: np.ndarray
