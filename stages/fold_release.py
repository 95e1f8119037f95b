"""Release of hex folds at the surface (postprocess step 0; algorithm.md §2.6).

Hexes that stay inverted when the interior points are untangled with the boundary fixed are folds of
the polycube map at the surface: no interior move undoes them, the boundary points near them must move
along the surface. They slide in the tangent planes of the input surface at their closest points (two
variables each) while the interior around them is untangled, with a proximal term that pulls them
towards where they started, and are then projected back onto the input; while folds remain, the slide
is repeated from the projected points with the region grown around the new folds.

Why the proximal term: a free slide pulls the boundary back from protrusions, uncovering input surface
(kitten ear: the symmetric Hausdorff distance went from 2.2 % of the bbox diagonal in the raw hex mesh
to 5.7 % after one free slide; with the pull, 2.5 %). Why the projection: a slide in a tangent plane
leaves a curved surface.

The result is the slid state with the fewest folds, with every slid point projected whose projection
inverts no hex and leaves none below a quality floor.
"""
from __future__ import annotations

import numpy as np

from .mesh import adjacency, hexmesh
from .mesh.adjacency import grow_vertices
from .mesh import untangle as ut
from .mesh.hex_quality import CORNER_NEIGHBOURS, corner_jacobians, scaled_jacobian
from .mesh.projection import SurfaceProjector
from .mesh.sharp_edges import interior_dihedrals
from .mesh.simplices import face_normals


def release_boundary_folds(P, H, X, F, feature_edges=None, *, rings: int = 3, rounds: int = 30,
                           iterations: int = 300, slides: int = 4, proximal: float = 10.0, stuck_rounds: int = 6,
                           max_slide: float = 4.0, along_edges=None, projector=None):
    """Untangle the hex mesh (P, H) with its boundary fixed, then slide boundary points where that is not enough.

    Parameters
    ----------
    P : (nP, 3) float64 hex points; H : (nH, 8) int32 VTK hexes.
    X, F : the input surface (F indexes X), onto which slid points are projected.
    feature_edges : (k, 2) int, optional, sharp edges of the input: points on them are projected onto
        them (not onto a face next to them), points at their corners (ends, junctions) back onto the corner.
    rings : int, hex rings around the inverted hexes whose boundary points slide.
    rounds, iterations : int, eps rounds and L-BFGS iterations of every untangling.
    slides : int, slide-and-project passes at most.
    proximal : float, weight of the pull of slid points towards their start (per point: its corner-tet
        volume / edge^2); 0 lets them go as far as the untangler takes them.
    stuck_rounds : int, eps rounds of the first, fixed-boundary untangling when an inverted hex corner
        has boundary points only (no interior move can turn it: the slides must).
    max_slide : float, a slide that takes a point further than this x the hex edge from its start is
        no result and ends the slides. The slides of the benchmark's tangled polycube meshes move
        points 2.3 edges at most; one of cinolib_torus, on 3 nearly flat hexes (SJ -5e-7), flung 88
        points 12 edges off the surface (Hausdorff 15 % of the bbox diagonal) and called it untangled.
    along_edges : (m, 2) int, optional, feature edges (the knife edges, :func:`knife_edges`) whose
        sliding points move along their edge, one variable each,
        instead of in the tangent plane of their closest face, from which the projection cannot always
        take them back (it is skipped where it would flatten a hex, and on a knife edge that is where it
        is needed): on hexme_n10o's 29-38° convex rim such slides moved the hex surface off the rim (the
        raw mesh 0.89 % of the bbox diagonal from the input, 1.61 % after the slide; along it, 1.30 %).
        When folds remain, the tangent-plane slide is tried too and kept if it leaves fewer.
    projector : SurfaceProjector, optional, of (X, F, feature_edges) when the caller has one (its AABB
        trees are then not built again).

    Returns
    -------
    P : (nP, 3) float64; n_slid : int, boundary points that moved (0 when the boundary stayed fixed).
    The slid result is kept only when it has fewer inverted hexes than the fixed-boundary one.
    """
    Q, _ = hexmesh.boundary_quads(H)
    on_surface = np.zeros(len(P), dtype=bool)
    on_surface[Q.ravel()] = True
    # A hex corner of boundary points only cannot be turned with the boundary fixed: then that untangling
    # just prepares the slides, in a few rounds (all 30 cost the kitten at 10 k hexes 100 s, folds left)
    corners = corner_jacobians(P, H)
    stuck = ((corners <= 0) & on_surface[H] & on_surface[H[:, CORNER_NEIGHBOURS]].all(axis=2)).any()
    P1, sj1, _ = ut.untangle_hexes(P, H, corners.min(axis=1), on_surface,
                                   rounds=min(rounds, stuck_rounds) if stuck else rounds, iterations=iterations)
    n_bad = int(np.sum(sj1 <= 0))
    if n_bad == 0:
        return P1, 0
    if projector is None:
        projector = SurfaceProjector(X, F, feature_edges)
    N, _ = face_normals(X, F)
    edge = ut.hex_reference_edge(P1, H)
    kind = np.zeros(len(P), dtype=np.int8)
    kind[on_surface], corner_of = _feature_kind(P1[on_surface], projector, 0.25 * edge)
    corner = np.full(len(P), -1)
    corner[on_surface] = corner_of

    def project(Z, ids):  # kinds 0 and 1 are ON_FACE and ON_FEATURE; corners go back to their corner
        out = projector.project(Z[ids], kind[ids])
        at = kind[ids] == 2
        out[at] = X[corner[ids[at]]]
        return out

    def slide_passes(along):
        """The slid state with the fewest folds (None when no slide beat the fixed boundary), its count
        and its slid points; the points on a knife edge slide along it when ``along``."""
        folded = sj1 <= 0
        best, best_bad, best_slide, Pk = None, n_bad, None, P1
        for _ in range(slides):
            # only the neighbourhood of the folds moves: its surface points slide, its interior points follow
            near = _near(H, folded, rings)
            slide = on_surface & near
            ids = np.flatnonzero(slide)
            interior = np.flatnonzero(~on_surface & grow_vertices(H, near, 2))
            moving = slide.copy()
            moving[interior] = True
            T, G, w = ut.hex_corner_tets(H[moving[H].any(axis=1)], edge=edge)
            point_weight = np.bincount(T.ravel(), weights=np.repeat(w / 4.0, 4), minlength=len(P))
            on_line = ids[on_knife[ids]] if along else ids[:0]
            in_plane = np.setdiff1d(ids, on_line)
            _, face = projector.closest_faces(Pk[in_plane])
            B, c, z0 = ut.sliding_selection(Pk, interior, in_plane, N[face], on_line,
                                            projector.feature_directions(Pk[on_line]))
            prox = np.zeros(len(z0))
            prox[3 * len(interior):] = proximal * np.concatenate(
                [np.repeat(point_weight[in_plane], 2), point_weight[on_line]]) / edge**2
            # centred on the start P1 (its offset in the current tangent planes): the total slide is bounded
            # (the interior variables have no pull, so their entries of the centre do not matter)
            center = z0 + B.T @ (P1.ravel() - B @ z0 - c)
            slid = ut.untangle(T, G, w, B, c, z0, max_rounds=rounds, max_iter=iterations, prox=prox,
                               prox_center=center, ftol=ut.HEX_FTOL, valid_rounds=ut.HEX_VALID_ROUNDS,
                               sigma_min=ut.FAST_SIGMA_MIN).X
            if np.linalg.norm(slid[ids] - P1[ids], axis=1).max() > max_slide * edge:
                break  # flung off the surface: neither a result nor a start for the next slide
            n_slid_bad = int(np.sum(scaled_jacobian(slid, H) <= 0))
            if n_slid_bad <= best_bad:  # ties: the later slide, closer to the surface
                best, best_bad, best_slide = slid, n_slid_bad, ids
            if n_slid_bad == 0:
                break
            Pk = slid.copy()  # the next slide starts on the surface, around the folds left there
            Pk[ids] = project(slid, ids)
            folded |= scaled_jacobian(Pk, H) <= 0
        return best, best_bad, best_slide

    on_knife = np.zeros(len(P), dtype=bool)
    if along_edges is not None and len(along_edges) and len(projector.E):
        n = len(projector.X)
        knife = np.isin(adjacency.edge_keys(projector.E, n), adjacency.edge_keys(along_edges, n))
        on_knife[on_surface] = (kind[on_surface] == 1) & knife[projector.closest_feature_edges(P1[on_surface])]
    best, best_bad, best_slide = slide_passes(on_knife.any())
    if on_knife.any() and best_bad > 0:
        # held on their edges, the knife-edge points may leave folds that sliding off them releases
        other = slide_passes(False)
        if other[0] is not None and other[1] < best_bad:
            best, best_bad, best_slide = other
    if best is None or best_bad >= n_bad:
        return P1, 0
    return _project_where_valid(best, H, best_slide, project(best, best_slide)), len(best_slide)


#: interior angle (degrees) below which a convex feature edge is a knife edge, whose points the fold
#: release slides along it. Below a right angle would take the facets of tessellated 90° CAD edges
#: (hexme_i05o_m5: 227 edges at 90°, 14 at 100°, none at 120° between their normals); holding those on
#: their edges cost i05o's grid mesh min SJ 0.500 -> 0.161 in the bench. hexme_n10o's rim, where the
#: tangent-plane slides lost its hex points, is 28.6-38.4° over most of its length
KNIFE_ANGLE_DEG = 60.0


def knife_edges(X, F, E):
    """The edges ``E`` (of the closed, outward surface (X, F)) that are knife edges: convex, with an
    interior angle below :data:`KNIFE_ANGLE_DEG`."""
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    edges, degrees = interior_dihedrals(X, F)
    knives = adjacency.edge_keys(edges[degrees < KNIFE_ANGLE_DEG], len(X))
    return E[np.isin(adjacency.edge_keys(E, len(X)), knives)]


def relax_slid_surface(P, H, moved, projector, *, sweeps: int = 10, step: float = 0.5, rings: int = 1):
    """Tangential Laplacian sweeps of the boundary points ``moved`` by a slide and of ``rings`` quad rings
    around them (those on a face of the input, not on a feature), each projected onto the input.

    No hex quality guards the moves: a slide leaves the boundary quads where it released the folds
    crumpled (the kitten: 59 of 2 304 boundary quads with a corner sine below 0.3, some folded over),
    which the hexes there then keep, and a padding layer inherits (every hex below 0.2 of the padded
    kitten, hexme_i15o and i04o had a point of a raw inverted hex). The caller finishes this state as
    another candidate, so a relaxation that costs quality is not kept.
    """
    Q, _ = hexmesh.boundary_quads(H)
    on_surface = np.zeros(len(P), dtype=bool)
    on_surface[Q.ravel()] = True
    region = grow_vertices(Q, moved & on_surface, rings) & on_surface
    ids = np.flatnonzero(region)
    edge = ut.hex_reference_edge(P, H)
    kind, _ = _feature_kind(P[ids], projector, 0.25 * edge)
    ids = ids[kind == 0]
    P = np.array(P, dtype=np.float64)
    if not len(ids) or sweeps <= 0:
        return P
    graph = hexmesh.edge_graph(Q, hexmesh.QUAD_EDGES, len(P))
    for _ in range(sweeps):
        normal = hexmesh.point_normals(P, Q, len(P))[ids]
        d = step * (hexmesh.laplacian_targets(P, graph)[ids] - P[ids])
        d -= np.einsum("ij,ij->i", d, normal)[:, None] * normal
        P[ids] = projector.onto_faces(P[ids] + d)
    return P


def _near(H, bad, rings):
    """(nP,) bool points of the hexes ``bad`` and of ``rings`` hex rings around them."""
    near = np.zeros(int(H.max()) + 1, dtype=bool)
    near[H[bad].ravel()] = True
    return grow_vertices(H, near, rings)


def _feature_kind(points, projector, tol):
    """Where points on the input lie: kind (n,) int8, 0 on a face, 1 within ``tol`` of a feature edge of
    the projector's input, 2 within ``tol`` of a feature corner (a vertex with other than two feature
    edges); and corner (n,) int, that corner's vertex id for kind 2 (-1 elsewhere)."""
    from scipy.spatial import cKDTree

    X, E = projector.X, projector.E
    kind = np.zeros(len(points), dtype=np.int8)
    corner = np.full(len(points), -1)
    if len(E) == 0 or len(points) == 0:
        return kind, corner
    d2 = projector.feature_squared_distances(points)
    kind[d2 < tol * tol] = 1
    degree = np.bincount(E.ravel(), minlength=len(X))
    corners = np.flatnonzero((degree > 0) & (degree != 2))
    if len(corners):
        dist, nearest = cKDTree(X[corners]).query(points)
        at = dist < tol
        kind[at], corner[at] = 2, corners[nearest[at]]
    return kind, corner


def _project_where_valid(P, H, ids, target, *, floor: float = 0.2, max_passes: int = 20):
    """Move the points ``ids`` of P to ``target`` (their projections), except the points of hexes the move
    would invert or leave with a scaled Jacobian lower than before and below ``floor`` (a projection that
    flattens a hex costs more than the distance it removes: the smoothing projects again, monotonely)."""
    sj0 = scaled_jacobian(P, H)
    move = np.ones(len(ids), dtype=bool)
    position = np.full(len(P), -1)
    position[ids] = np.arange(len(ids))
    for _ in range(max_passes):
        Q = P.copy()
        Q[ids[move]] = target[move]
        sj = scaled_jacobian(Q, H)
        harmed = (sj < sj0) & (sj < floor)  # floor > 0: inverted hexes are below it
        if not harmed.any():
            return Q
        at = position[np.unique(H[harmed])]
        move[at[at >= 0]] = False
    return P
