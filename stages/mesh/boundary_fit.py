"""Move hex boundary points along the input surface so that the hex surface covers it closely.

Postprocess keeps every boundary point on the input, but a quad is a chord of the surface: where the
quads are large for the curvature under them (a polycube that shrank a protrusion, so the grid's cells
map back large onto it: the kitten's ear, 2 x the mean edge), the input bulges out of the hex surface
by most of a hex edge there. Each sweep here measures, for every boundary quad, how far the input
samples nearest to it lie (its error), and moves the surface points of the quads in error towards the
error-weighted mean of their quads' centres, in the tangent plane and back onto the input: the quads in
error shrink and their neighbours grow, as a sizing field would have asked. A move is kept when no hex
it touches goes below the lower of its own scaled Jacobian and ``floor``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from . import hexmesh
from .hex_quality import quads_to_triangles, scaled_jacobian
from .simplices import mean_edge_length

#: by default, a quad is in error when its farthest input sample is more than this x the mean boundary edge away
ERROR_EDGES = 0.25

#: errors below this x the mean boundary edge weigh as this much (a quad the input touches still pulls)
MIN_WEIGHT_EDGES = 0.1

#: times a sweep reverts the points of the hexes its moves took below the floor, at most
MAX_REVERTS = 20


def quad_errors(P, Q, samples):
    """(nQ,) distance of the farthest of ``samples`` (points on the input) whose nearest point on the
    triangulated quads (P, Q) lies on that quad (0 for a quad nearest to none)."""
    return _errors(*_nearest_quads(P, Q, samples), len(Q))


def _nearest_quads(P, Q, samples):
    """(distance, quad) of each of ``samples`` to the triangulated quads (P, Q)."""
    import igl

    d2, tri, _ = igl.point_mesh_squared_distance(samples, P, quads_to_triangles(Q))
    return np.sqrt(d2), tri % len(Q)


def _errors(distance, quad, nQ):
    error = np.zeros(nQ)
    np.maximum.at(error, quad, distance)
    return error


def fit_boundary(P, H, Q, sj, movable, projector, samples, *, floor: float, above: float | None = None,
                 sweeps: int = 40, step: float = 0.1, patience: int = 5):
    """Sweeps of the error-driven tangential moves (module docstring).

    Parameters
    ----------
    P : (nP, 3) float64 hex points; H : (nH, 8) hexes; Q : (nQ, 4) their boundary quads, outward.
    sj : (nH,) scaled Jacobians of P.
    movable : (nP,) bool, the boundary points that may move (those on a face of the input, not on a
        feature curve or corner).
    projector : :class:`stages.mesh.projection.SurfaceProjector` of the input.
    samples : (n, 3) points covering the input (:func:`stages.mesh.hex_quality.surface_samples`).
    floor : float
        No hex goes below the lower of its scaled Jacobian and this, and none inverts (a floor <= 0
        allows any move that inverts nothing).
    above : float, optional
        The points of the quads with an error above this distance move (default :data:`ERROR_EDGES` x
        the mean boundary edge).
    sweeps : int
        Sweeps at most.
    step : float
        Fraction of the way to the weighted mean moved per sweep: larger steps are reverted more often
        near the worst hexes, where the quads in error usually are (the kitten: 0.5 moved none of the
        worst quad's points).
    patience : int
        Stop after this many sweeps without a lower largest error.

    Returns
    -------
    P : (nP, 3) float64; sj : (nH,) float64; errors : (nQ,) the quad errors of P (:func:`quad_errors`).
    """
    nP, nQ = len(P), len(Q)
    incidence = sp.csr_matrix((np.ones(4 * nQ), (Q.ravel(), np.repeat(np.arange(nQ), 4))), shape=(nP, nQ))
    edge = mean_edge_length(P, Q)
    P = np.array(P, dtype=np.float64)
    distance, nearest = _nearest_quads(P, Q, samples)
    error = _errors(distance, nearest, nQ)
    best, stalled = error.max(initial=0.0), 0
    above = ERROR_EDGES * edge if above is None else float(above)
    for _ in range(sweeps):
        hot = movable & (incidence @ (error > above) > 0)
        ids = np.flatnonzero(hot)
        if not len(ids):
            break
        weight = (np.maximum(error, MIN_WEIGHT_EDGES * edge) / edge) ** 2
        centre = P[Q].mean(axis=1)
        target = (incidence[ids] @ (weight[:, None] * centre)) / (incidence[ids] @ weight)[:, None]
        normal = hexmesh.point_normals(P, Q, nP)[ids]
        move = step * (target - P[ids])
        move -= np.einsum("ij,ij->i", move, normal)[:, None] * normal
        proposal = P.copy()
        proposal[ids] = projector.onto_faces(P[ids] + move)
        before = P
        P, sj = _accept_above(P, H, proposal, hot, sj, floor)
        # only the samples nearest to a quad within a ring of the moved points are measured again: the
        # others' quads stayed, so their distance can only have shrunk (a moved quad came nearer)
        moved_quads = incidence.T @ np.any(P != before, axis=1) > 0
        ring = incidence.T @ (incidence @ moved_quads > 0) > 0
        again = ring[nearest]
        if again.any():
            distance[again], nearest[again] = _nearest_quads(P, Q, samples[again])
        error = _errors(distance, nearest, nQ)
        if error.max(initial=0.0) < best * (1.0 - 1e-3):
            best, stalled = error.max(initial=0.0), 0
        else:
            stalled += 1
            if stalled >= patience:
                break
    return P, sj, quad_errors(P, Q, samples)


def _accept_above(P, H, proposal, moving, sj, floor):
    """(P, sj) with the ``moving`` points at ``proposal``, but for the points of every hex that would go
    below the lower of its scaled Jacobian ``sj`` and ``floor``, or invert whatever the floor
    (reverted, :data:`MAX_REVERTS` times)."""
    moving = moving.copy()
    bound = np.minimum(sj, floor) - 1e-12
    for _ in range(MAX_REVERTS):
        trial = np.where(moving[:, None], proposal, P)
        sj_trial = scaled_jacobian(trial, H)
        low = (sj_trial < bound) | ((sj_trial <= 0) & (sj > 0))
        if not low.any():
            return trial, sj_trial
        back = np.zeros(len(P), dtype=bool)
        back[H[low].ravel()] = True
        if not (moving & back).any():
            break
        moving &= ~back
    return P, sj
