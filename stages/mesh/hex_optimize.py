"""Raise the minimum scaled Jacobian of a hex mesh by moving the points of its worst hexes (pattern search).

Untangling minimises a smooth distortion energy and smoothing moves points towards their neighbours;
neither aims at the worst hex, which is what the minimum scaled Jacobian measures. Here every movable
point of a hex below a target quality tries a few moves of its own step length (8 directions: the cube
diagonals inside, 8 directions of the tangent plane on the surface, the two ways along a feature curve,
or those two and 6 of the tangent plane for a feature point allowed to leave its curve) and keeps the
one that most raises the minimum SJ of its hexes, ties broken by their mean; a point that finds nothing
better halves its step. Surface points are projected back onto the input after each move
(the caller's ``project``), so the boundary stays on the surface and on its feature curves.

Points that share no hex move together (one independent set at a time): every hex then depends on one
moving point, each point's score is exact, and no hex drops below the minimum of its point's old score,
so the global minimum never decreases (nor does the number of inverted hexes: a move may not invert a hex
of its point, even one that stays above the point's old minimum). Cost per sweep: 8 evaluations of the
hexes around the candidate points per independent set (about 8-30 sets), all vectorised.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .hex_quality import hex_edges, scaled_jacobian, vertex_min_jacobian
from .simplices import tangent_frames

#: mobility of a point: how many directions it may move in (CURVE_OR_SURFACE: a feature-curve point that
#: may also leave its curve: two moves along the curve, six in the tangent plane)
FIXED, ALONG_CURVE, IN_SURFACE, FREE, CURVE_OR_SURFACE = 0, 1, 2, 3, 4

#: the trial directions of a CURVE_OR_SURFACE point that stay on its curve
CURVE_MOVES = 2

#: weight of the mean SJ of a point's hexes in its score next to their minimum (which dominates)
MEAN_WEIGHT = 0.05

_DIAGONALS = np.array([[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)]) / np.sqrt(3.0)
_ANGLES = np.arange(8) * (np.pi / 4.0)


def pattern_directions(mobility, normals, tangents):
    """(n, 8, 3) unit trial directions per point: cube diagonals (FREE), 8 directions in the plane
    orthogonal to ``normals`` (IN_SURFACE), plus and minus ``tangents`` (ALONG_CURVE, the other 6 zero;
    CURVE_OR_SURFACE: the other 6 in the plane, 60 degrees apart)."""
    mobility = np.asarray(mobility)
    n = len(mobility)
    out = np.zeros((n, 8, 3))
    out[mobility == FREE] = _DIAGONALS
    surf = mobility == IN_SURFACE
    if surf.any():
        out[surf] = _in_plane(normals[surf], _ANGLES)
    both = mobility == CURVE_OR_SURFACE
    if both.any():
        off_curve = 8 - CURVE_MOVES
        out[both, CURVE_MOVES:] = _in_plane(normals[both], np.arange(off_curve) * (2.0 * np.pi / off_curve))
    curve = (mobility == ALONG_CURVE) | both
    out[curve, 0] = tangents[curve]
    out[curve, 1] = -tangents[curve]
    return out


def _in_plane(normals, angles):
    """(n, len(angles), 3) unit directions at ``angles`` in the planes orthogonal to ``normals``."""
    t1, t2 = tangent_frames(normals)
    return np.cos(angles)[None, :, None] * t1[:, None] + np.sin(angles)[None, :, None] * t2[:, None]


def independent_sets(incidence, ids, *, seed: int = 0):
    """Split the points ``ids`` into sets in which no two points share a hex (Luby rounds, deterministic).

    incidence : (nP, nH) sparse point-hex incidence. Returns a list of index arrays into ``ids``.
    """
    A = sp.csr_matrix(incidence)[ids]
    conflict = (A @ A.T).tocsr()
    conflict.setdiag(0)
    conflict.eliminate_zeros()
    conflict.data[:] = 1.0
    priority = np.random.default_rng(seed).random(len(ids)) + 1e-9
    remaining = np.ones(len(ids), dtype=bool)
    sets = []
    while remaining.any():
        live = np.where(remaining, priority, 0.0)
        neighbour_max = _row_max(conflict, live)
        chosen = remaining & (live > neighbour_max)
        sets.append(np.flatnonzero(chosen))
        remaining &= ~chosen
    return sets


def _row_max(C, values):
    """Per row of the CSR pattern C, the largest of ``values`` (>= 0) at its columns; 0 for an empty row.
    (One reduceat over the stored entries: scipy's ``multiply(...).max(axis=1)`` converts to COO and back
    on every call, a tenth of the kitten's postprocess time in Luby rounds.)"""
    out = np.zeros(C.shape[0])
    nonempty = np.flatnonzero(np.diff(C.indptr) > 0)
    if len(nonempty):
        out[nonempty] = np.maximum.reduceat(values[C.indices], C.indptr[nonempty])
    return out


def raise_mean_jacobian(P, H, sj, mobility, directions, project, *, floor: float, sweeps: int = 40,
                        step: float = 0.1, min_step: float = 1.0 / 256.0):
    """Move every movable point to raise the mean scaled Jacobian of its hexes, none of them going below
    ``floor`` or, where one already is, below the lowest of them (the same pattern search as
    :func:`raise_min_jacobian`, scored by the mean alone). With ``floor`` at least the mesh's minimum, the
    minimum never decreases. Returns (P, sj, sweeps_done).

    Shorter and finer steps than the min-SJ search's: the mean gains by small moves of points whose hexes
    are all fair (hexme_i10o_simp's grid mesh, postprocess defaults otherwise: mean SJ 0.876 -> 0.884
    with that search's steps, 0.885 starting at 0.1, 0.889 stopping at 1/256 of the edge length too)."""
    return raise_min_jacobian(P, H, sj, mobility, directions, project, target=np.inf, sweeps=sweeps, step=step,
                              min_step=min_step, mean_weight=1.0, floor=floor)


def raise_min_jacobian(P, H, sj, mobility, directions, project, *, target: float = 0.5, sweeps: int = 30,
                       step: float = 0.25, min_step: float = 1.0 / 64.0, mean_weight: float = MEAN_WEIGHT,
                       floor: float | None = None):
    """Move the points of hexes with scaled Jacobian below ``target`` to raise the local minimum SJ.

    Parameters
    ----------
    P : (nP, 3) float64; H : (nH, 8) int VTK hexes; sj : (nH,) float64 their scaled Jacobians.
    mobility : (nP,) int, FIXED / ALONG_CURVE / IN_SURFACE / FREE / CURVE_OR_SURFACE.
    directions : callable ``(P, ids) -> (len(ids), 8, 3)`` unit trial directions (:func:`pattern_directions`).
    project : callable ``(Z, ids, k) -> (len(ids), 3)``: where the points ``ids`` moved to ``Z`` (len(ids), 3)
        along their trial direction ``k`` land (onto the surface or a feature curve; the identity for
        interior points; a CURVE_OR_SURFACE point onto its curve for k < CURVE_MOVES, else the surface).
    target : float, points of hexes below this quality are optimised.
    sweeps : int, passes at most (stops earlier when no point moves).
    step, min_step : float, initial step and the step below which a point stops, relative to the mean
        length of the hex edges at the point.
    mean_weight : float, weight of the mean SJ of a point's hexes in its score (the minimum dominates).
    floor : float or None, None: a move may not lower the worst hex of its point. A number: it may, down
        to ``floor`` (or the old worst, where that is lower), and the score is the weighted mean alone
        (:func:`raise_mean_jacobian`).

    Returns
    -------
    P : (nP, 3) float64; sj : (nH,) float64; sweeps_done : int, sweeps that moved a point.
    """
    P = np.array(P, dtype=np.float64)
    H = np.asarray(H)
    sj = np.array(sj, dtype=np.float64)
    nP, nH = len(P), len(H)
    mobility = np.asarray(mobility)
    incidence = sp.csr_matrix((np.ones(8 * nH), (H.ravel(), np.repeat(np.arange(nH), 8))), shape=(nP, nH))
    scale = _point_edge_length(P, H)
    length = step * scale
    slot = np.full(nP, -1)
    low_weight = 1.0 if floor is None else 0.0
    done = 0
    for _ in range(sweeps):
        local = vertex_min_jacobian(sj, H, nP)
        ids = np.flatnonzero((mobility != FIXED) & (local < target) & (length > min_step * scale))
        if not len(ids):
            break
        trial_dirs = directions(P, ids)
        moved = 0
        for members in independent_sets(incidence, ids):
            S = ids[members]
            hexes = np.unique(incidence[S].indices)
            slot[S] = np.arange(len(S))
            owner = slot[H[hexes]].max(axis=1)  # the one point of S in each hex
            slot[S] = -1
            count = np.bincount(owner, minlength=len(S))

            def score(values):
                low = np.full(len(S), np.inf)
                np.minimum.at(low, owner, values)
                inverted = np.bincount(owner, values <= 0, minlength=len(S))
                mean = np.bincount(owner, values, minlength=len(S)) / count
                return low, inverted, low_weight * low + mean_weight * mean

            base_low, base_inverted, best = score(sj[hexes])
            if floor is not None:
                base_low = np.minimum(base_low, floor)
            start = P[S].copy()
            best_pos, best_sj = start.copy(), sj[hexes].copy()
            for k in range(trial_dirs.shape[1]):
                P[S] = project(start + length[S, None] * trial_dirs[members, k], S, k)
                values = scaled_jacobian(P, H[hexes])
                low, inverted, f = score(values)
                better = (low >= base_low - 1e-12) & (inverted <= base_inverted) & (f > best + 1e-9)
                best = np.where(better, f, best)
                best_pos[better] = P[S][better]
                take = better[owner]
                best_sj[take] = values[take]
            P[S] = best_pos
            sj[hexes] = best_sj
            improved = np.any(best_pos != start, axis=1)
            length[S[~improved]] *= 0.5
            moved += int(improved.sum())
        if moved == 0:
            break
        done += 1
    return P, sj, done


def _point_edge_length(P, H):
    """(nP,) mean length of the hex edges at each point."""
    E = hex_edges(H)
    lengths = np.linalg.norm(P[E[:, 1]] - P[E[:, 0]], axis=1)
    total = np.bincount(E.ravel(), np.repeat(lengths, 2), minlength=len(P))
    count = np.bincount(E.ravel(), minlength=len(P))
    return total / np.maximum(count, 1)
