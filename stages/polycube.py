"""Position-driven (polycube) deformation of a labelled tet mesh (algorithm.md §2.3, §2.0 tied edges).

Every chart becomes exactly planar and axis-aligned because the coordinates along axis d of all
vertices of one *plane class* (union of the vertices of the axis-d triangles) are a single unknown.
ARAP local/global iterations from the rest shape X, started at Y, with the plane values free
(cube-cover variant (i)); fold-overs are removed by the foldover-free elliptic untangler over the same
class variables, so planarity survives untangling. An inverted polycube is never returned.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .mesh import checks, labels, refine, sparse, strict
from .mesh import untangle as elliptic
from .mesh.adjacency import edge_keys, grow_vertices
from .mesh.errors import InvalidLabelingError, InvalidMeshError, UntangleError, first
from .mesh.fit_rotations import fit_rotations
from .mesh.labeling_graph import charts, labeling_graph
from .mesh.simplices import (deformation_gradients, face_normals, gradient_rhs, mean_edge_length,
                             singular_values, stiffness, tet_gradients)

VERSION = 9

#: a local untangling pass whose energy held more than this fraction of the tets counts as the whole-mesh
#: pass: the kitten at 10 k hexes, 321 fold-overs spread over the model, had 81 % of them in its local pass
#: and a whole-mesh pass after it (9 eps rounds, 18 s) left the same 2 inverted tets
LOCAL_MAX_FRACTION = 0.5

#: a refine-and-retry is tried only when at most this many tets and faces stay folded: a labelling that
#: cannot be realised leaves many more (the unrepaired ring: 78 tets and 100 faces), and retrying it only
#: costs time
RETRY_MAX_FOLDS = 24


@dataclass(frozen=True)
class PolycubeMetrics:
    inverted_tets: int                 # tets of Xp with det <= 0 (always 0: otherwise UntangleError)
    flipped_boundary_faces: int        # boundary faces with n . a_L <= 0 on Xp (always 0)
    n_inverted_before_untangle: int    # inverted tets of the ARAP result
    n_flipped_before_untangle: int     # flipped boundary faces of the ARAP result
    n_charts: int
    n_charts_planes: int               # plane classes (one unknown each), all axes
    n_planes_per_axis: list            # [x, y, z] plane classes
    max_nonplanarity_rel: float        # max over charts of the spread of the chart coordinate / mean edge
    mean_distortion: float             # volume-weighted mean over tets of max(s1, 1/s3) of grad Xp w.r.t. X
    max_distortion: float
    min_det_ratio: float               # min over tets of det grad Xp = vol(Xp) / vol(X)
    untangled: bool                    # the untangler ran
    untangle_rounds: int               # eps rounds of the untangler (0 when it did not run)
    n_split_edges: int                 # edges split before solving (tied edges and forced-flat tets)
    n_tied_edges_left: int             # tied edges still present after splitting (should be 0)
    n_flat_split_edges: int            # edges split because a tet was forced flat by the plane classes
    n_face_splits: int                 # forced-flat tets refined by splitting an interior face
    n_flat_tets_left: int              # forced-flat tets still present after refinement (should be 0)
    n_frozen_tets_split: int           # tets/faces with every coordinate fixed while untangling and (nearly)
                                       # degenerate at the straightened start, refined before solving
    refine_retries_used: int           # solves repeated after splitting the edges around left-over fold-overs
    used_input_labels: bool            # L could not be realised, the labels before repair (L_input) could


@dataclass(frozen=True)
class PolycubeResult:
    X: np.ndarray            # (nX, 3) float64 rest positions (input plus tied-edge midpoints)
    T: np.ndarray            # (nT, 4) int32 positive tets of X (and of Xp)
    F: np.ndarray            # (nF, 3) int32 boundary faces, outward
    L: np.ndarray            # (nF,) int8 labels of F
    Xp: np.ndarray           # (nX, 3) float64 polycube positions
    face2chart: np.ndarray   # (nF,) int32 chart of each face
    chart_plane: np.ndarray  # (nCharts,) float64 coordinate of each chart along its label axis
    metrics: PolycubeMetrics


def polycube(X, T, F, L, Y, L_input=None, *, iterations: int = 10, split_tied: bool = True, split_flat: bool = True,
             untangle: bool = True,
             max_untangle_rounds: int = 30, untangle_iterations: int = 300,
             untangle_theta: float = 0.25, untangle_rings: int = 3, refine_retries: int = 2,
             fall_back_to_input_labels: bool = True) -> PolycubeResult:
    """Deform the tet mesh so that every chart is planar and orthogonal to its label axis.

    Parameters
    ----------
    X : (nX, 3) float64 rest positions; T : (nT, 4) int32 positive tets.
    F : (nF, 3) int32 boundary faces of T (outward); L : (nF,) int8 labels 0..5.
    Y : (nX, 3) float64 deformed positions (rotation-driven deformation), the start of ARAP.
    L_input : (nF,) int8, optional, the labels before the repair.
    iterations : int, ARAP local/global iterations.
    split_tied : bool, split tied edges first (§2.0); without it flattened tets are left to the untangler.
    split_flat : bool, refine forced-flat tets (volume identically zero under the plane classes, e.g.
        two vertices on one polycube edge line and two on a parallel one) by edge or face splits.
    untangle : bool, run the elliptic untangler when the ARAP result has fold-overs.
    max_untangle_rounds, untangle_iterations : int, eps rounds and L-BFGS iterations per round.
    untangle_theta : float, volume-term weight of the elliptic energy.
    untangle_rings : int, tet rings around the fold-overs that move first (then, if inversions
        remain, the whole mesh).
    refine_retries : int, times the whole solve is repeated after splitting the interior edges of the
        tets still inverted (and the chart-interior edges of the faces still flipped) when untangling
        leaves a few (at most ``RETRY_MAX_FOLDS``): the midpoints are free vertices, which is often all a tet wedged against a
        polycube edge needs (a closest-labelled sphere: 2 inverted tets, none after one retry). The
        retries stop at the first one that does not lower the number of folds.
    fall_back_to_input_labels : bool, when ``L`` cannot be realised and ``L_input`` differs, deform with
        ``L_input`` and return that polycube if it has no fold (metric ``used_input_labels``): the
        repair's LPs are necessary conditions only, and a repaired labelling that the deformation
        cannot realise must not lose a model whose input labels it can (hexme_i02o_m2).

    Returns
    -------
    PolycubeResult

    Raises
    ------
    InvalidLabelingError
        A plane class holds faces of both signs (a +d and a -d chart forced coplanar: collapse).
    UntangleError
        Inverted tets or flipped boundary faces remain; carries ``n_inverted``, ``charts``, ``labels``.

    Notes
    -----
    Per axis d, x_d = B_d z_d with one variable per plane class and per other vertex; the ARAP
    global step solves B_dᵀ K B_d z_d = B_dᵀ b_d with one variable pinned (translation), factorised once
    per axis. The local step fits rotations to grad P (w.r.t. X). Cost: one factorisation per axis,
    then O(iterations) back-substitutions and batched 3x3 SVDs.

    When the ARAP result folds (det <= 0 or n . a_L <= 0), the inner vertices of every chart boundary
    are placed monotonically along their boundary axis (rest arc length between the end corners),
    plane values and those coordinates are frozen, and the elliptic energy is minimised over the
    other variables, plus one ghost tet per boundary face that inverts when the face flips in its
    plane. Planarity is therefore exact after untangling too. Only a neighbourhood of the fold-overs
    (``untangle_rings`` tet rings) is untangled first; the whole mesh only when that is not enough.
    Forced-flat tets and tied edges are refined first (:func:`stages.mesh.refine.refine_for_polycube`).

    References
    ----------
    Gregson, Sheffer, Zhang 2011 (position-driven deformation); robustPolycube ``cube_cover`` and
    ``correct_param``; Garanzha et al. 2021 (untangler, :mod:`stages.mesh.untangle`).
    """
    X = checks.as_points(X, name="X")
    T = checks.as_simplices(T, 4, len(X), name="T")
    F = checks.as_simplices(F, 3, len(X), name="F")
    L = checks.as_labels(L, len(F), name="L")
    Y = checks.as_points(Y, name="Y")
    if Y.shape != X.shape:
        raise InvalidMeshError(f"Y must have the shape of X {X.shape}, got {Y.shape}.")
    checks.require_positive_tets(X, T, name="X")
    args = (iterations, split_tied, split_flat, untangle, max_untangle_rounds, untangle_iterations,
            untangle_theta, untangle_rings, refine_retries)
    try:
        return _with_retries(X, T, F, L, Y, *args)
    except (InvalidLabelingError, UntangleError) as err:
        if not fall_back_to_input_labels or L_input is None:
            raise
        L_input = checks.as_labels(L_input, len(F), name="L_input")
        if np.array_equal(L_input, L):
            raise
        try:
            res = _with_retries(X, T, F, L_input, Y, *args)
        except (InvalidLabelingError, UntangleError):
            err.args = (f"{err.args[0]} The labels before the repair (L_input) cannot be realised either.",)
            raise err from None
        return dataclasses.replace(res, metrics=dataclasses.replace(res.metrics, used_input_labels=True))


def _with_retries(X, T, F, L, Y, iterations, split_tied, split_flat, untangle, max_untangle_rounds,
                  untangle_iterations, untangle_theta, untangle_rings, refine_retries):
    """:func:`_polycube`, repeated after :func:`_split_around` while a few tets or faces stay folded."""
    _require_one_sign_classes(len(X), F, L)
    best = None
    warm = None
    for attempt in range(max(int(refine_retries), 0) + 1):
        try:
            res = _polycube(X, T, F, L, Y, iterations, split_tied, split_flat, untangle, max_untangle_rounds,
                            untangle_iterations, untangle_theta, untangle_rings, warm)
        except UntangleError as err:
            folds = err.n_inverted + err.n_flipped
            improved = best is None or folds < best[0]
            if improved:
                best = (folds, err, attempt)
            # a retry that did not lower the folds is not repeated (on the bunny both retries ended
            # worse than the first attempt, at the price of a full solve each)
            if (not improved or attempt == refine_retries or not untangle or getattr(err, "mesh", None) is None
                    or folds > RETRY_MAX_FOLDS):
                break
            X, T, F, L, Y, warm = _split_around(*err.mesh, err.bad_tets, err.flipped_faces)
            continue
        return dataclasses.replace(res, metrics=dataclasses.replace(res.metrics, refine_retries_used=attempt))
    _, err, at = best
    if attempt:  # the attempt with the fewest folds is the one reported
        err.args = (f"{err.args[0]} (attempt {at + 1} of {attempt + 1}: the edges around the folds were split "
                    f"and the solve repeated {attempt} time(s))",)
    raise err


def _split_around(X, T, F, L, Y, P, bad_tets, flipped_faces):
    """Split every interior edge of the ``bad_tets`` and the longest chart-interior edge of every face in
    ``flipped_faces``; returns the refined (X, T, F, L, Y, P), P (the failed polycube) interpolated."""
    n = len(X)
    E = np.sort(T[bad_tets][:, refine.TET_EDGE_PAIRS].reshape(-1, 2), axis=1).astype(np.int64)
    E = np.unique(E[~np.isin(edge_keys(E, n), _face_edge_keys(F, n))], axis=0)
    if len(E):
        r = refine.split_edges(X, T, F, L, E, attributes=(Y, P))
        X, T, F, L, (Y, P) = r.X, r.T, r.F, r.L, r.attributes
    if len(flipped_faces):
        faces = np.zeros(len(F), dtype=bool)
        faces[flipped_faces[flipped_faces < len(F)]] = True  # the face ids of F before the tet splits
        X, T, F, L, (Y, P), _ = _split_frozen(X, T, F, L, (Y, P), np.zeros(len(T), dtype=bool), faces)
    return X, T, F, L, Y, P


def _require_one_sign_classes(nX, F, L):
    for d in range(3):
        on, fc, both = refine.mixed_sign_classes(nX, F, L, d)
        if both.any():
            raise InvalidLabelingError(
                f"L forces opposite charts coplanar: {int(both.sum())} plane classes of axis {'XYZ'[d]} hold "
                f"both +{'XYZ'[d]} and -{'XYZ'[d]} faces (first faces: {first(on[both[fc]])}). Separate the two "
                "charts (repair the labeling) before the polycube deformation."
            )


def _variables(nX, F, L):
    """(nX, 3) int64 variable id of every coordinate (plane classes first per axis), classes per axis."""
    idx = np.empty((nX, 3), dtype=np.int64)
    n_planes, offset = [], 0
    for d in range(3):
        cls = refine.plane_classes(nX, F, L, d)
        k = int(cls.max()) + 1
        free = cls < 0
        own = np.cumsum(free) - 1 + k
        idx[:, d] = offset + np.where(free, own, cls)
        n_planes.append(k)
        offset += k + int(free.sum())
    return idx, n_planes


def _plane_variables(idx, n_planes):
    """(nz,) bool: the variables of :func:`_variables` that are plane classes (the first of every axis)."""
    is_plane = np.zeros(int(idx.max()) + 1, dtype=bool)
    for d in range(3):
        off = int(idx[:, d].min())
        is_plane[off:off + n_planes[d]] = True
    return is_plane


def _axis_selection(idx_d, offset, n_d):
    nX = len(idx_d)
    return sp.csr_matrix((np.ones(nX), (np.arange(nX), idx_d - offset)), shape=(nX, n_d))


def _class_start(idx, Y, F, L):
    """Start values of the variables: area-weighted mean of Y over each class's faces, else Y."""
    nz = int(idx.max()) + 1
    z = np.zeros(nz)
    z[idx.ravel()] = Y.ravel()
    _, A = face_normals(Y, F)
    ax = labels.axis(L)
    var = idx[F[:, 0], ax]
    val = Y[F, ax[:, None]].mean(axis=1)
    wsum = np.bincount(var, weights=A, minlength=nz)
    vsum = np.bincount(var, weights=A * val, minlength=nz)
    has = wsum > 0
    z[has] = vsum[has] / wsum[has]
    # degenerate (zero-area) classes: plain mean of their face values
    cnt = np.bincount(var, minlength=nz)
    zero = (cnt > 0) & ~has
    z[zero] = (np.bincount(var, weights=val, minlength=nz)[zero] / cnt[zero])
    return z


def _polycube(X, T, F, L, Y, iterations, split_tied, split_flat, untangle, max_rounds, lbfgs_iterations,
              theta, untangle_rings, warm=None):
    """One solve; ``warm`` (nX, 3), the polycube of a failed attempt on this mesh, replaces the ARAP
    iterations as the untangler's start (a retry after refinement: the attempt's few folds are all
    that is left to undo, and ARAP from Y would recreate the hundreds it had already undone)."""
    ell = mean_edge_length(X, F)
    n_split, n_frozen, n_flat, n_faces = 0, 0, 0, 0
    attributes = (Y,) if warm is None else (Y, warm)
    for _ in range(4):
        ref = refine.refine_for_polycube(X, T, F, L, attributes=attributes, split_tied=split_tied,
                                         split_flat=split_flat)
        res = ref.mesh
        X, T, F, L, attributes = res.X, res.T, res.F, res.L, res.attributes
        n_split += res.n_split - ref.n_face_splits
        n_flat += ref.n_flat_split
        n_faces += ref.n_face_splits
        if not (untangle and split_flat):
            break
        frozen, frozen_faces = _frozen_tets(X, T, F, L, attributes[0])
        if not (frozen.any() or frozen_faces.any()):
            break
        n_frozen += int(frozen.sum() + frozen_faces.sum())
        X, T, F, L, attributes, k = _split_frozen(X, T, F, L, attributes, frozen, frozen_faces)
        n_split += k
    Y = attributes[0]
    nX = len(X)
    idx, n_planes = _variables(nX, F, L)
    z = _class_start(idx, Y if warm is None else attributes[1], F, L)

    G, vol = tet_gradients(X, T)
    K = stiffness(G, vol, T, nX)
    offsets = [int(idx[:, d].min()) for d in range(3)]
    sizes = [int(idx[:, d].max()) + 1 - offsets[d] for d in range(3)]
    Bs = [_axis_selection(idx[:, d], offsets[d], sizes[d]) for d in range(3)]
    # one variable per axis pinned (translation); one factorisation per axis reused by every iteration
    systems = [sparse.eliminate((Bs[d].T @ K @ Bs[d]).tocsr(), [0]) for d in range(3)]
    P = Y
    for _ in range(iterations if warm is None else 0):
        R = fit_rotations(deformation_gradients(G, P, T))
        b = gradient_rhs(G, vol, T, nX, R)
        for d in range(3):
            zd = z[offsets[d]:offsets[d] + sizes[d]]
            z[offsets[d]:offsets[d] + sizes[d]] = systems[d].solve(Bs[d].T @ b[:, d], zd[:1])
        P = z[idx]
    P = z[idx]  # (with iterations = 0: Y projected onto the class planes)

    det, flipped = _foldovers(P, T, G, F, L)
    n_inv0, n_flip0 = int((det <= 0).sum()), int(flipped.sum())
    rounds = 0
    ran = False
    if (n_inv0 or n_flip0) and untangle:
        is_plane = _plane_variables(idx, n_planes)
        z, on_chain = _straighten_boundaries(X, F, L, idx, z, is_plane)
        z, rounds = _untangle(X, T, F, L, G, vol, Bs, z, is_plane | on_chain, ell, theta, max_rounds,
                              lbfgs_iterations, untangle_rings)
        ran = True
        P = z[idx]
        det, flipped = _foldovers(P, T, G, F, L)
    nC, face2chart, _ = charts(F, L)
    n_inv, n_flip = int((det <= 0).sum()), int(flipped.sum())
    if n_inv or n_flip:
        flat = refine.flat_tets(nX, T, F, L)
        err = _untangle_error(P, T, F, L, face2chart, det, flipped, ran, flat)
        err.mesh = (X, T, F, L, Y, P)  # the refined mesh and its folded polycube, for a retry
        err.bad_tets, err.flipped_faces = np.flatnonzero(det <= 0), np.flatnonzero(flipped)
        raise err
    if strict.ON:
        checks.require_positive_tets(P, T, name="Xp")

    ax = labels.axis(L)
    coord = P[F, ax[:, None]]  # (nF, 3) chart coordinate at the face's vertices
    hi = np.full(nC, -np.inf)
    lo = np.full(nC, np.inf)
    np.maximum.at(hi, face2chart, coord.max(axis=1))
    np.minimum.at(lo, face2chart, coord.min(axis=1))
    chart_plane = np.bincount(face2chart, weights=coord.mean(axis=1), minlength=nC) / np.bincount(face2chart, minlength=nC)
    dist = distortion(X, T, P)
    metrics = PolycubeMetrics(
        inverted_tets=n_inv,
        flipped_boundary_faces=n_flip,
        n_inverted_before_untangle=n_inv0,
        n_flipped_before_untangle=n_flip0,
        n_charts=int(nC),
        n_charts_planes=int(sum(n_planes)),
        n_planes_per_axis=[int(k) for k in n_planes],
        max_nonplanarity_rel=float((hi - lo).max() / ell),
        mean_distortion=float(np.dot(dist, np.abs(vol)) / np.abs(vol).sum()),
        max_distortion=float(dist.max()),
        min_det_ratio=float(det.min()),
        untangled=ran,
        untangle_rounds=int(rounds),
        n_split_edges=int(n_split),
        n_tied_edges_left=int(ref.n_tied_left),
        n_flat_split_edges=int(n_flat),
        n_face_splits=int(n_faces),
        n_flat_tets_left=int(ref.n_flat_left),
        n_frozen_tets_split=int(n_frozen),
        refine_retries_used=0,
        used_input_labels=False,
    )
    # copies: outputs never alias the inputs (X, T, F, L are the inputs themselves when nothing was split)
    return PolycubeResult(X=np.array(X, dtype=np.float64), T=np.array(T, dtype=np.int32),
                          F=np.array(F, dtype=np.int32), L=np.array(L, dtype=np.int8),
                          Xp=np.ascontiguousarray(P), face2chart=face2chart.astype(np.int32),
                          chart_plane=chart_plane, metrics=metrics)


def _untangle(X, T, F, L, G, vol, Bs, z, fixed, ell, theta, max_rounds, lbfgs_iterations, rings):
    """Elliptic untangling over the variables not ``fixed``, with one ghost tet per boundary face.

    Plane values and the along-axis coordinates of chart-boundary vertices stay fixed, so the chart
    outlines are fixed polygons and untangling is the well-posed fixed-boundary problem of the paper
    (with free planes nothing bounds the scale, and the eps-regularised energy, which for large eps
    rewards shrinking, collapses the polycube; with free boundary vertices reversed boundary edges
    are local minima). The ghost tet of face f has the apex
    centroid + h a_L (affine in the face's vertices), so it inverts exactly when the face flips inside
    its plane; without it a chart can fold over itself with all real tets positive.

    Fold-overs are local: the free variables of the vertices within ``rings`` tet rings of the
    inverted tets and flipped faces move, with only the tets touching them in the energy (a few
    thousand tets instead of the whole mesh); if inversions remain, the whole mesh is untangled from
    there, unless the local pass already had most of the mesh (:data:`LOCAL_MAX_FRACTION`). Returns
    (z, total eps rounds).
    """
    nX, nF = len(X), len(F)
    # block_diag rows are ordered (axis, vertex); the untangler wants x[3 i + d]
    perm = (np.arange(3)[None, :] * nX + np.arange(nX)[:, None]).ravel()
    B = sp.csr_matrix(sp.block_diag(Bs, format="csr")[perm])
    rows = np.repeat(np.arange(3 * nF), 3)
    cols = (3 * F[:, None, :] + np.arange(3)[None, :, None]).ravel()  # (face, axis, corner) order
    average = sp.csr_matrix((np.full(rows.size, 1.0 / 3.0), (rows, cols)), shape=(3 * nF, 3 * nX))
    h = ell
    B_all = sp.vstack([B, average @ B]).tocsr()
    c_dir = np.concatenate([np.zeros(3 * nX), h * labels.DIRECTIONS[L].ravel()])
    N0, _ = face_normals(X, F)
    apex0 = X[F].mean(axis=1) + h * N0
    T_ghost = np.column_stack([F, nX + np.arange(nF)]).astype(np.int32)
    G_ghost, w_ghost = elliptic.reference_gradients(np.vstack([X, apex0]), T_ghost)
    T_all = np.vstack([T, T_ghost])
    G_all = np.concatenate([G, G_ghost])
    w_all = np.concatenate([np.abs(vol), w_ghost])
    corners_real = np.column_stack([T_all[:, :3], np.where(T_all[:, 3] < nX, T_all[:, 3], T_all[:, 0])])
    var_vertex = np.full(len(z), -1, dtype=np.int64)  # the vertex of each own (non-class) variable
    Bc = B.tocoo()
    var_vertex[Bc.col] = Bc.row // 3
    z = z.copy()
    total_rounds = 0
    r = max(int(rings), 1)
    while True:
        det = elliptic.determinants(B_all @ z + c_dir, T_all, G_all)
        bad = det <= 0
        if not bad.any():
            return z, total_rounds
        region = np.zeros(nX, dtype=bool)
        region[corners_real[bad].ravel()] = True
        region = grow_vertices(T, region, r)
        movable = ~fixed & ((var_vertex < 0) | region[np.maximum(var_vertex, 0)])
        if not movable.any():
            return z, total_rounds
        touches = region[corners_real].any(axis=1)
        whole = bool(region.all()) or touches.mean() > LOCAL_MAX_FRACTION
        c_all = c_dir + B_all[:, ~movable] @ z[~movable]
        out = elliptic.untangle(T_all[touches], G_all[touches], w_all[touches], B_all[:, movable], c_all,
                                z[movable], theta=theta, max_rounds=max_rounds, max_iter=lbfgs_iterations,
                                sigma_min=elliptic.FAST_SIGMA_MIN)
        z[movable] = out.z
        total_rounds += out.rounds
        if whole:
            return z, total_rounds
        r = nX  # second try: the whole mesh


def _frozen_tets(X, T, F, L, Y=None, min_ratio=0.1):
    """(nT,) and (nF,) bool: tets and boundary faces all of whose coordinates the untangler keeps fixed
    (plane classes and the along-axis coordinates of chart-boundary vertices). Such a tet (or face,
    whose ghost tet is then fixed) keeps whatever sign the ARAP result and the boundary straightening
    give it, so it is refined before solving. With the start ``Y``, only those whose volume (area)
    ratio at the straightened start projection is below ``min_ratio`` are returned."""
    idx, n_planes = _variables(len(X), F, L)
    is_plane = _plane_variables(idx, n_planes)
    _, on_chain = _straighten_boundaries(X, F, L, idx, np.zeros(len(is_plane)), is_plane)
    fixed = is_plane | on_chain
    tets, faces = fixed[idx[T]].all(axis=(1, 2)), fixed[idx[F]].all(axis=(1, 2))
    if Y is not None:  # only the ones that start (nearly) degenerate or inverted matter
        z, _ = _straighten_boundaries(X, F, L, idx, _class_start(idx, Y, F, L), is_plane)
        P = z[idx]
        G, _ = tet_gradients(X, T)
        tets &= np.linalg.det(deformation_gradients(G, P, T)) < min_ratio
        N, _ = face_normals(P, F)
        faces &= labels.fidelity(N, L) * np.linalg.norm(np.cross(*(P[F[:, 1:]] - P[F[:, :1]]).transpose(1, 0, 2)),
                                                         axis=1) < min_ratio * np.linalg.norm(
            np.cross(*(X[F[:, 1:]] - X[F[:, :1]]).transpose(1, 0, 2)), axis=1)
    return tets, faces


def _longest_allowed(X, S, pairs, allowed_keys, n):
    """Per simplex of S, its longest edge whose key is in ``allowed_keys`` (sorted); (E, has)."""
    a, b = S[:, pairs[:, 0]], S[:, pairs[:, 1]]
    key = np.minimum(a, b).astype(np.int64) * n + np.maximum(a, b)
    ok = np.isin(key, allowed_keys)
    length = np.where(ok, np.linalg.norm(X[a] - X[b], axis=2), -1.0)
    best = length.argmax(axis=1)
    has = ok.any(axis=1)
    rows = np.flatnonzero(has)
    return np.stack([a[rows, best[rows]], b[rows, best[rows]]], axis=1), has


def _face_edge_keys(F, n):
    """(3 nF,) undirected key of every face edge, edge j of all faces after edge j - 1 (so ``np.tile(L, 3)``
    labels them)."""
    return edge_keys(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), n)


def _split_frozen(X, T, F, L, attributes, frozen, frozen_faces):
    """Split the longest interior edge of every frozen tet (its midpoint is free; centroids if none)
    and the longest chart-interior edge of every frozen face (the midpoint is free in the plane);
    returns (X, T, F, L, attributes interpolated, edges split)."""
    n = len(X)
    fkey = _face_edge_keys(F, n)
    bkeys = np.unique(fkey)
    tet_keys = np.unique(edge_keys(T[:, refine.TET_EDGE_PAIRS].reshape(-1, 2), n))
    E, has = _longest_allowed(X, T[frozen], refine.TET_EDGE_PAIRS, np.setdiff1d(tet_keys, bkeys), n)
    # chart-interior boundary edges: both adjacent faces carry the same label
    lab = np.tile(L, 3)
    order = np.argsort(fkey, kind="stable")
    k_sorted, l_sorted = fkey[order], lab[order]
    first = np.flatnonzero(np.r_[True, k_sorted[1:] != k_sorted[:-1]])
    same = l_sorted[first] == l_sorted[np.minimum(first + 1, len(order) - 1)]
    E2, _ = _longest_allowed(X, F[frozen_faces], np.array([[0, 1], [1, 2], [2, 0]]), k_sorted[first][same], n)
    E = np.concatenate([E, E2])
    if len(E):
        res = refine.split_edges(X, T, F, L, E, attributes=attributes)
    else:
        res = refine.split_tets(X, T, F, L, np.flatnonzero(frozen)[~has], attributes=attributes)
    return res.X, res.T, res.F, res.L, res.attributes, res.n_split


def _straighten_boundaries(X, F, L, idx, z, is_plane):
    """Place the inner vertices of every chart boundary monotonically along the boundary axis.

    On a polycube a boundary between two charts is a straight segment, and the orientation of its
    two faces forces every boundary edge to point the same way along it. ARAP keeps the zig-zags of
    the input boundary, which leaves reversed edges (flipped faces) that a local untangler cannot
    undo; so the coordinate along the axis is set by rest arc length between the two end corners.
    """
    g = labeling_graph(X, F, L)
    nB = g.n_boundaries
    ptr = g.boundary_ptr.astype(np.int64)
    counts = np.diff(ptr)
    chain = np.repeat(np.arange(nB), counts)
    verts = g.boundary_vertices.astype(np.int64)
    pos = np.arange(verts.size) - ptr[chain]
    ax = g.boundary_axis[chain].astype(np.int64)
    ok = (g.boundary_axis >= 0) & ~g.boundary_closed
    step = np.zeros(verts.size)
    step[1:] = np.linalg.norm(X[verts[1:]] - X[verts[:-1]], axis=1)
    step[pos == 0] = 0.0
    cum = np.cumsum(step)
    cum -= cum[ptr[chain]]
    total = cum[ptr[chain + 1] - 1]
    s = np.divide(cum, total, out=np.zeros_like(cum), where=total > 0)
    axb = np.maximum(ax, 0)
    start = z[idx[verts[ptr[chain]], axb]]
    end = z[idx[verts[ptr[chain + 1] - 1], axb]]
    inner = ok[chain] & (pos > 0) & (pos < counts[chain] - 1)
    inner &= ~is_plane[idx[verts, axb]]  # a vertex touching a chart of the axis itself keeps its plane
    out = z.copy()
    out[idx[verts[inner], axb[inner]]] = (start + s * (end - start))[inner]
    on_chain = np.zeros(len(z), dtype=bool)
    on_chain[idx[verts[inner], axb[inner]]] = True
    return out, on_chain


def distortion(X, T, Xp):
    """(nT,) float64 per-tet distortion max(s1, 1/s3) of grad Xp w.r.t. X (1 = rigid; inf if degenerate)."""
    G, _ = tet_gradients(X, T)
    s = singular_values(deformation_gradients(G, Xp, T))
    with np.errstate(divide="ignore"):
        return np.maximum(s[:, 0], 1.0 / s[:, 2])


def _foldovers(P, T, G, F, L):
    """det grad P per tet (volume ratio) and the mask of boundary faces whose normal disagrees with L."""
    det = np.linalg.det(deformation_gradients(G, P, T))
    N, _ = face_normals(P, F)
    return det, labels.fidelity(N, L) <= 0


def _untangle_error(P, T, F, L, face2chart, det, flipped, ran, flat):
    bad_tets = np.flatnonzero(det <= 0)
    n_flat = int(flat[bad_tets].sum())
    near = np.zeros(len(P), dtype=bool)
    near[T[bad_tets].ravel()] = True
    faces = np.flatnonzero(near[F].any(axis=1) | flipped)
    bad_charts = np.unique(face2chart[faces])
    _, first_face = np.unique(face2chart, return_index=True)
    chart_labels = [labels.NAMES[k] for k in L[first_face[bad_charts[:8]]].tolist()]
    what = "after untangling" if ran else "and untangling is off"
    err = UntangleError(
        f"Xp has {bad_tets.size} inverted tets (min det ratio {det.min():.3g}) and {int(flipped.sum())} "
        f"flipped boundary faces {what}, near {bad_charts.size} charts (first: {first(bad_charts)}, labels "
        f"{chart_labels}). "
        + (f"{n_flat} of the inverted tets are forced flat by the plane classes (volume identically zero; "
           "refine them, split_flat=True). " if n_flat else "")
        + "Repair the labeling (algorithm.md §4) or refine the tet mesh there."
    )
    err.n_inverted = int(bad_tets.size)
    err.n_forced_flat = n_flat
    err.n_flipped = int(flipped.sum())
    err.charts = bad_charts.tolist()
    err.labels = chart_labels
    return err
