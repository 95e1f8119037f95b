"""Post-processing of a hex mesh (P, H) against the input surface (X, F): padding, smoothing, untangling, quality (algorithm.md §2.6).

0. Folds at the surface: when hexes stay inverted with the boundary fixed, the boundary points near
   them slide along the input surface (short tangent-plane slides, each projected back onto the input;
   stages/fold_release.py): the map folds there and no interior move undoes it. Before padding. The
   slides leave the boundary quads there crumpled, so the candidates are also finished from the slid
   surface relaxed (``relax_sweeps``, stages/fold_release.relax_slid_surface).
1. Padding: one pillow layer under the boundary, or under its smooth patches that need it (selective;
   stages/mesh/hexmesh.pillow and padding_selection, mitred inward offset). Steps 2-4 finish every
   candidate (no layer, full, selective; and a thinner full layer when the best is below the target
   minimum, ``thin_padding_offset``); the best is kept and polished.
2. Untangling / quality optimisation: the foldover-free elliptic energy (stages/mesh/untangle.py) on
   the 8 corner tets of every hex with the unit cube as reference, boundary points fixed; its result
   is kept only if it has no more inverted hexes and a min scaled Jacobian at least as high.
3. Smoothing sweeps: interior points move towards the mean of their hex-edge neighbours; surface
   points by a tangential Laplacian then onto the closest point of the input surface; points on sharp
   feature curves along the curve then onto the input's feature edges; feature corners stay fixed.
   A move is kept only if it lowers no local minimum SJ (stages/mesh/hexmesh.accept_moves).
4. Min-SJ optimisation: the points of the hexes below ``optimize_target`` search for the move that most
   raises the minimum SJ of their hexes (stages/mesh/hex_optimize.py; interior points in 3D, surface
   points in their tangent plane then onto the input, feature-curve points along the curve), keeping
   the Hausdorff distance within 5 % of what it was (or 0.3 % of the diagonal more, where the guard
   would cost 0.1 of minimum SJ); a second search may free the feature points of the
   worst hexes to leave their curve (``release_features_below``). Smoothing pulls towards the mean
   shape; this aims at the worst hex (bench, repair on: min SJ of cinolib_3holes 0.19 -> 0.50,
   cube_minus_sphere 0.28 -> 0.54, the kitten 0.017 -> 0.079).
5. Polishes of the kept mesh: the min-SJ search again, scored by the mean as much (``polish_target``),
   then, when the hex surface is farther than ``fit_hausdorff`` from the input, its surface points move
   along the input to shrink the quads in error (stages/mesh/boundary_fit.py), then all points for the
   mean, the surface ones within the fit's distance goal, no hex going below a floor (``mean_polish``).

Quality: hex scaled Jacobian = min over the 8 corners of det of the normalised edge vectors (no centre
Jacobian; stages/mesh/hex_quality.py). hausdorff_rel = symmetric Hausdorff distance between the
triangulated hex boundary and the input surface (libigl point-to-surface distances), divided by the
bbox diagonal of the input surface: the hex boundary sampled at its points, the input surface at its
vertices while candidates are compared and, for the kept mesh's figures, about a quarter of a hex edge
apart (:func:`stages.mesh.hex_quality.sampled_surface_fit`).
"""
from __future__ import annotations

import multiprocessing
import signal
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import scipy.sparse as sp

from .fold_release import knife_edges, relax_slid_surface, release_boundary_folds
from .mesh import adjacency, checks, hexmesh
from .mesh.errors import StageFailedError
from .mesh import hex_optimize as opt
from .mesh.boundary_fit import fit_boundary
from .mesh.feature_capture import capture_features
from .mesh.processes import can_fork_two
from .mesh.hex_quality import (hausdorff_rel, quads_to_triangles, relative_hausdorff, sampled_surface_fit,
                               scaled_jacobian, surface_diagonal, surface_distances, surface_samples,
                               vertex_min_jacobian)
from .mesh.projection import ON_FACE, ON_FEATURE, SurfaceProjector
from .mesh.sharp_edges import sharpest_edge_at
from .mesh.simplices import face_normals, mean_edge_length
from .mesh.untangle import untangle_hexes

VERSION = 43


@dataclass(frozen=True)
class HexQuality:
    count: int
    min_scaled_jacobian: float
    mean_scaled_jacobian: float
    inverted: int               # hexes with SJ <= 0
    below_0_2: int              # hexes with SJ < 0.2
    hausdorff_rel: float
    #: all but 1 % of the input's area lies within this of the hex surface (/ bbox diagonal; measured on
    #: the kept mesh only, 0 on the other candidates): the Hausdorff distance is one worst point, this
    #: says how the surface fits
    distance_p99_rel: float = 0.0
    #: the kept mesh's hausdorff_rel and distance_p99_rel sample the input surface about a quarter of a
    #: hex edge apart (:data:`FIT_SAMPLE_SPACING`); this is its Hausdorff distance at the input's
    #: vertices, as the candidates' (and every mesh's until 2026-12-23) is measured
    hausdorff_vertices_rel: float = 0.0


@dataclass(frozen=True)
class PostprocessMetrics:
    hex: HexQuality
    padding_hexes: int
    padding_applied: bool       # with padding="auto": a padded mesh had the better quality
    padding_layer: str          # "none", "full" or "selective" (under the smooth patches only)
    smoothing_iterations_done: int
    untangled: bool             # the untangler's result was kept
    slid_points: int            # boundary points released to slide in their tangent planes (0: not needed)
    surface_relaxed: bool       # the kept mesh was finished from the slid surface relaxed (relax_sweeps)
    #: the scaled Jacobian below which the boundary fit let no hex go (fit_hausdorff), the kept mesh's
    #: minimum before it when the fit cost none; 0 when it did not run or was not kept
    fit_floor: float
    input_min_scaled_jacobian: float
    n_feature_points: int       # hex boundary points on sharp feature curves
    n_corner_points: int        # hex boundary points fixed at feature corners
    thin_padding: bool = False  # the kept mesh has the thinner layer (thin_padding_offset)
    #: where the minimum is: the worst hex's centroid, and the interior angle of the sharpest convex input
    #: edge one of its corners lies on (180: none), which bounds it (:mod:`stages.mesh.sharp_edges`)
    worst_hex_center: tuple = ()
    worst_hex_edge_deg: float = 180.0


@dataclass(frozen=True)
class PostprocessResult:
    P: np.ndarray               # (nP, 3) float64 final hex points
    H: np.ndarray               # (nH, 8) int32 hexes, VTK order
    sj: np.ndarray              # (nH,) float64 8-corner scaled Jacobian
    metrics: PostprocessMetrics


def postprocess(
    P,
    H,
    X,
    F,
    *,
    padding: Literal["auto", "on", "off", "selective"] = "auto",
    padding_offset: float = 0.3,
    thin_padding_offset: float = 0.2,
    smoothing: bool = True,
    smoothing_iterations: int = 10,
    smoothing_step: float = 0.5,
    untangle: bool = True,
    untangle_rounds: int = 30,
    untangle_iterations: int = 300,
    optimize: bool = True,
    optimize_target: float = 0.5,
    release_features_below: float = 0.2,
    optimize_sweeps: int = 30,
    polish_target: float = 0.9,
    mean_polish: bool = True,
    mean_polish_floor: float = 0.5,
    fit_hausdorff: float = 0.01,
    fit_min_sj: float = 0.3,
    fit_sweeps: int = 40,
    slide_rings: int = 3,
    slide_pull: float = 10.0,
    slide_along_knife_edges: bool = True,
    relax_sweeps: int = 10,
    capture: bool = False,
    project: bool = True,
    feature_angle_deg: float = 45.0,
    allow_inverted: bool = False,
) -> PostprocessResult:
    """Pad, untangle and smooth a hex mesh, projecting its boundary onto the input surface.

    Parameters
    ----------
    P : (nP, 3) float64
        Hex points (mapback).
    H : (nH, 8) int32
        Hexes, VTK order.
    X : (nX, 3) float64
        Input tet vertices (only those referenced by F are used).
    F : (nF, 3) int32
        Input boundary surface, outward.
    padding : {'auto', 'on', 'off', 'selective'}
        One pillow layer under the boundary: 'on' always, 'off' never, 'selective' under the smooth
        patches that need it only (:func:`stages.mesh.hexmesh.padding_selection`), 'auto' finishes the
        mesh each of these ways (selective only when it covers some but at most
        :data:`SELECTIVE_MAX_SHARE` of the boundary) and keeps the best
        (:func:`better`: the higher min scaled Jacobian, unless two are within ``MIN_SJ_TIE``, then the
        higher mean), because padding helps where polycube edges land on smooth surface regions and
        costs quality on axis-aligned parts. Selective padding (Cherchi et al. 2019) splits the boundary
        along its convex sharp edges and pads the patches where a hex has two nearly coplanar boundary
        faces; a concave sharp edge does not split, since a layer ending there squeezes the hexes in
        the corner (hexme_i11o_s1: min SJ 0.080 when it did).
    padding_offset : float
        Inward offset of the old boundary, relative to its local mean edge length.
    thin_padding_offset : float
        With ``padding`` 'auto' or 'on', when the best candidate's minimum scaled Jacobian is below
        :data:`THIN_PADDING_BELOW`, the mesh is also finished with a full layer of this offset (from the
        surface the best candidate came from), and kept if :func:`better` (metric ``thin_padding``; 0
        disables). Where the boundary's hexes meet an acute rim, a thinner layer shears less:
        hexme_n10o_qtorus_cyl's polycube mesh 0.262 / 0.926 / 1.53 % -> 0.353 / 0.930 / 1.59 % (the
        bench's raw mesh). As the only offset, 0.2 cost other models: cinolib_bunny's polycube mesh fell
        from 0.462 to 0.085 (see the README).
    smoothing : bool
        Run the smoothing sweeps.
    smoothing_iterations : int
        Maximum number of sweeps (stops early when no move is accepted).
    smoothing_step : float
        Fraction of the Laplacian move proposed per sweep.
    untangle : bool
        Run the elliptic untangler (boundary fixed); its result is kept only if it is better.
    untangle_rounds, untangle_iterations : int
        Upper bounds on the epsilon rounds and L-BFGS iterations per round of the untangler. A mesh
        without inverted hexes converges in a few rounds; a tangled one may need many (the kitten's
        raw mesh: 13 inverted hexes left after 4 rounds, none after 30), and a run that stops making
        progress ends after 8 stalled rounds (:func:`stages.mesh.untangle.untangle`, ``patience``).
    optimize : bool
        Last, move the points of the hexes below ``optimize_target`` to raise the minimum scaled Jacobian
        around them (a pattern search: interior points in 3D, surface points in their tangent plane then
        onto the input, feature-curve points along the curve; :mod:`stages.mesh.hex_optimize`).
    optimize_target : float
        Hexes below this scaled Jacobian have their points optimised.
    optimize_sweeps : int
        Passes of the optimiser at most.
    release_features_below : float
        When feature points have hexes below this scaled Jacobian, the optimiser runs a second time from
        the same start with those points free to leave their curve (two moves along it, six in the
        tangent plane then onto the input) or their corner (eight in the tangent plane), and the run with
        the higher minimum is kept (0 disables).
        Where a polycube corner lands on a smooth feature curve, one quad has two edges on the curve and
        a corner of about 180 degrees there, which no move along the curve opens (postprocess on the
        bench's raw meshes: hexme_s16o_torus min SJ 0.041 -> 0.501, hexme_i15o_s8
        0.187 -> 0.486, hexme_n05o 0.282 -> 0.456, hexme_i03o 0.250 -> 0.367, hexme_i01o 0.136 -> 0.229;
        no model lower). Released in the only run, the same points lost on cylinders whose Hausdorff
        guard has room (min SJ 0.30 -> 0.16): the greedy search then spends the moves elsewhere. A second
        search from the first one's result gained less (n05o and i03o: nothing, their minimum is then
        above 0.2; i11o 0.215 instead of 0.298). Freeing the poor hexes' corners too: hexme_i25o 0.269 ->
        0.308, i01o 0.229 -> 0.301 (Hausdorff 1.89 -> 1.96 % and 1.37 -> 1.36 %).
    polish_target : float
        After the padding choice, the kept mesh's hexes below this scaled Jacobian have their points
        optimised by one more search that scores a point by the mean of its hexes as much as by their
        minimum (:data:`POLISH_MEAN_WEIGHT`), at most :data:`POLISH_SWEEPS` sweeps, with the Hausdorff
        guard; it never lowers the minimum (a move may not lower the worst hex around its point). The
        feature points of hexes still below ``optimize_target`` may leave their curve or corner, as in the
        released search, unless that takes the surface farther than ``fit_hausdorff`` from the input
        where it was within it (then they keep to their curves, or the mesh stays unpolished; the
        released search is held to the same rule). 0, or at most ``optimize_target``, disables it.
        Only the kept mesh is polished: a search costs about as much as finishing a candidate.
        Polishing every candidate before the choice changed it on two bench models, each trading mean
        for minimum (hexme_i03o_m3 0.398 / 0.875 -> 0.458 / 0.860, cinolib_cube_minus_sphere 0.542 / 0.990 -> 0.570 / 0.966), and took the kitten at
        10 k hexes from 2:48 to 3:02. Postprocess on the bench's raw meshes, mean
        SJ: hexme_i03o 0.815 -> 0.871, i25o 0.774 -> 0.816, i01o 0.732 -> 0.784, s16o 0.752 -> 0.797,
        cinolib_torus 0.832 -> 0.864 (and its minimum 0.511 -> 0.719). Releasing the feature points of
        hexes below 0.5 raised the minimum further: i01o 0.301 -> 0.352, i25o 0.308 -> 0.400, i11o 0.298
        -> 0.332, i03o 0.382 -> 0.398 (Hausdorff 2.29 -> 1.80 %); below 0.2 only, it changed one of
        these five; below 0.9 (every polished hex), the means rose by up to another 0.015 but the minima
        fell on fertility's grid mesh (0.271 -> 0.187) and hexme_n05o (0.503 -> 0.456).
    mean_polish : bool
        With ``optimize``, last, the points of the kept mesh move to raise the mean scaled Jacobian of
        their hexes (:func:`stages.mesh.hex_optimize.raise_mean_jacobian`): a move may lower a hex, but
        not below ``mean_polish_floor`` nor below the mesh's minimum. Interior points move freely and,
        with ``project``, surface points off the feature curves in the input surface, as long as the
        input stays within ``fit_hausdorff`` of the hex surface (or, where it is farther, within its own
        distance; :func:`_mean_polish`). The searches before it may not lower the worst hex of a point,
        which holds the mean where a point's hexes are all good but unequal. Postprocess on the 27 raw
        meshes kept by the bench run of ad40132, interior points only, mean SJ: higher on all (the kitten
        0.902 -> 0.913, hexme_i10o's grid mesh 0.876 -> 0.889, cinolib_bunny 0.927 -> 0.934), no minimum
        lower. Sliding the surface points too, the bench run of d6378a5 over the raw meshes of the one of
        5211b15 (min / mean SJ / Hausdorff): every mean higher or the same, by up to 0.015 (hexme_i03o_m3's
        grid mesh 0.505 / 0.891 / 0.94 % -> 0.504 / 0.903 / 0.96 %, hexme_i04o's 0.868 -> 0.883,
        hexme_i15o_s8 0.919 -> 0.934, the kitten 0.362 / 0.912 -> 0.380 / 0.919 at 0.97 %), minima within
        0.01 either way, no distance above 1 % that was not; unguarded, hexme_i25o's grid mesh ended at
        1.04 % (from 0.85 %).
    mean_polish_floor : float
        The scaled Jacobian below which the mean polish lowers no hex (the mesh's minimum, where higher).
    fit_hausdorff : float
        Distance goal of the boundary fit, relative to the input's bbox diagonal (0 disables): when the
        kept mesh's Hausdorff distance (the input sampled, :data:`FIT_SAMPLE_SPACING`) is above it, after
        the polish and before the mean polish, the surface points of the quads farther than
        :data:`FIT_ABOVE` x this from the input move along it towards the quads' error-weighted centres
        (:mod:`stages.mesh.boundary_fit`): quads that are large for the curvature under them (the
        kitten's ear, whose quads map back at twice the mean edge) shrink. The first pass may lower no
        hex below the mesh's minimum; while the goal is not met, the next passes go on with a floor
        :data:`FIT_FLOOR_STEP` lower each, down to ``fit_min_sj``; a pass that meets the goal is kept,
        else the first pass (metric ``fit_floor``). Postprocess of the bench's raw meshes (min / mean SJ
        / Hausdorff): py3dviewer_kitten 0.498 / 0.915 / 1.78 % -> 0.354 / 0.913 / 0.87 %, hexme_i15o_s8
        0.497 / 0.921 / 1.52 % -> 0.398 / 0.919 / 0.90 %, hexme_i02o_m2's grid mesh 0.500 / 0.906 /
        1.23 % -> 0.388 / 0.902 / 0.95 %; see the README for all. Moving the quads from 0.25 hex edges
        away (about half the goal on these) instead: i02o's mean fell to 0.897; from 0.8 x the goal, the
        kitten's quads around the worst ones stayed and it ended at 1.29 %.
    fit_min_sj : float
        The lowest floor of the boundary fit: the minimum scaled Jacobian it may spend to meet its goal
        (at 0 it still inverts no hex).
    fit_sweeps : int
        Sweeps of each fit pass at most (a pass stops after 5 sweeps that lower no error).
    slide_rings : int
        When hexes stay inverted with the boundary fixed (a fold of the polycube map at the surface), the
        boundary points within this many hex rings of them slide along the input surface while the
        mesh is untangled again, before padding and smoothing (0 disables;
        :func:`stages.fold_release.release_boundary_folds`).
    slide_pull : float
        Pull of the sliding points towards where they started (0 = free slide). A free slide can
        retract the boundary from protrusions, uncovering input surface: Hausdorff 5.7 % of the bbox
        diagonal on the kitten (2.5 % with the default pull), 7.6 % on hexme_i03o_m3 (2.3 %), at the
        price of a lower minimum scaled Jacobian on some models.
    slide_along_knife_edges : bool
        Sliding boundary points on a knife edge of the input (convex, interior angle below 60°) move
        along that edge, else in the tangent plane of their closest face, which takes them off it;
        when that leaves folds, the tangent-plane slide is tried too and kept if it leaves fewer
        (:func:`stages.fold_release.knife_edges`). Why: on hexme_n10o's rim (29-38°) the tangent-plane
        slide moved the hex surface off the edge, from 0.89 % of the bbox diagonal in a raw mesh to
        1.61 %; along it, 1.30 %, and the finished mesh went from min SJ 0.051 / Hausdorff 1.61 % to
        0.344 / 1.57 % (see the README for two more raw meshes).
    relax_sweeps : int
        When the fold release slid boundary points, the candidates are finished twice: from the slid
        state, and from it with the slid surface relaxed by this many tangential Laplacian sweeps,
        projected onto the input, with no hex quality check (:func:`stages.fold_release.relax_slid_surface`;
        the slides leave crumpled boundary quads, which the hexes there and a padding layer keep); the
        best of all is kept (metric ``surface_relaxed``). Bench, eighth pass, the polycube meshes'
        min / mean SJ / Hausdorff: cinolib_bunny 0.075 / 0.897 / 0.82 % -> 0.447 / 0.925 / 0.63 %,
        py3dviewer_kitten 0.059 / 0.892 / 1.59 % -> 0.425 / 0.907 / 1.46 %, hexme_i15o 0.103 / 0.934 /
        0.96 % -> 0.506 / 0.925 / 0.82 %, i02o 0.298 -> 0.431, n03o 0.080 -> 0.367, n10o 0.029 -> 0.188.
        Finishing the relaxed candidates only lost hexme_i03o (0.410 -> 0.328) and i12o (0.124 -> 0.061),
        which the unrelaxed candidates keep. 0 disables.
    capture : bool
        Opt-in: after a candidate is untangled, put chains of its boundary edges onto the input's sharp
        feature curves that no hex edge follows (a chamfer whose two sides got one label, a grid mesh's
        staircase; :func:`stages.mesh.feature_capture.capture_features`), untangle the interior to them,
        and put back the captured points of hexes that the capture inverts (:data:`CAPTURE_ROUNDS`); the
        chains then count as feature curves in smoothing. Measured on fresh runs of the bench config
        (min / mean SJ / Hausdorff, off -> on): hexme_n03o's polycube mesh 0.086 / 0.979 / 1.73 % -> 0.427 /
        0.958 / 1.83 % (kept instead of its grid mesh), n10o's 0.323 / 0.914 / 1.44 % -> 0.390 / 0.914 /
        1.44 %, hexme_i12o_s5's kept grid mesh 0.467 / 0.848 / 1.31 % -> 0.484 / 0.828 / 1.21 %; the
        untangling to the captured curves costs time (postprocess of n10o 68 s -> 136 s) and the means
        drop, so it is off by default.
    project : bool
        Let boundary points slide on the input surface (else they stay fixed).
    feature_angle_deg : float
        Dihedral angle above which an edge is a sharp feature (of the input and of the hex boundary).
        35 until 2026-12-24: the facets of a coarsely tessellated cylinder meet at 36-42° (hexme_i01o_m1,
        160 such edges beside its 90° ones), and feature curves there held the hex points that the
        boundary fit would slide to where the input bulges out of a quad (i01o: Hausdorff 1.04 % ->
        0.84 %); see the README for the bench.
    allow_inverted : bool
        Return a mesh that still has inverted hexes (for inspection) instead of failing.

    Returns
    -------
    PostprocessResult

    Raises
    ------
    StageFailedError
        Hexes with scaled Jacobian <= 0 remain after untangling and smoothing (unless
        ``allow_inverted``): a broken mesh is never handed on as a result.
    """
    P = checks.as_points(P, name="P")
    H = checks.as_simplices(H, 8, len(P), name="H")
    X = checks.as_points(X, name="X")
    F = checks.as_simplices(F, 3, len(X), name="F")
    if padding not in ("auto", "on", "off", "selective"):
        raise ValueError(f"padding must be one of {{'auto', 'on', 'off', 'selective'}}, got {padding!r}.")
    sj_in = float(scaled_jacobian(P, H).min()) if len(H) else 0.0
    n_slid = 0
    P_raw = P
    released = bool(untangle and slide_rings > 0 and sj_in <= 0)
    cos_feat = np.cos(np.radians(feature_angle_deg))
    feat_E = _input_feature_edges(X, F, cos_feat)
    projector = SurfaceProjector(X, F, feat_E)
    if released:  # P comes back untangled with the boundary fixed (and slid where that was not enough)
        knives = knife_edges(X, F, feat_E) if slide_along_knife_edges else None
        P, n_slid = release_boundary_folds(P, H, X, F, feat_E, rings=slide_rings, rounds=untangle_rounds,
                                           iterations=untangle_iterations, proximal=slide_pull,
                                           along_edges=knives, projector=projector)
    options = dict(smoothing=smoothing, smoothing_iterations=smoothing_iterations, smoothing_step=smoothing_step,
                   untangle=untangle, untangle_rounds=untangle_rounds, untangle_iterations=untangle_iterations,
                   optimize_sweeps=optimize_sweeps if optimize else 0, optimize_target=optimize_target,
                   release_features_below=release_features_below, capture=capture and project,
                   project=project, cos_feat=cos_feat, projector=projector, fit_hausdorff=fit_hausdorff)
    jobs = _padding_jobs(P, H, padding, padding_offset, cos_feat, options, untangle and not released)
    for job in jobs:
        job["relaxed"] = False
    if n_slid and relax_sweeps > 0 and project:
        relaxed = relax_slid_surface(P, H, np.any(P != P_raw, axis=1), projector, sweeps=relax_sweeps)
        for job in _padding_jobs(relaxed, H, padding, padding_offset, cos_feat, options, untangle):
            jobs.append(dict(job, relaxed=True))
    candidates = _finished(jobs, X, F)
    if jobs[0]["layer"] == "none":
        candidates[0]["untangled"] |= released
    best = candidates[0]
    for other in candidates[1:]:
        if better(other["quality"], best["quality"]):
            best = other
    if (thin_padding_offset > 0 and padding in ("auto", "on") and len(H)
            and best["quality"].min_scaled_jacobian < THIN_PADDING_BELOW):
        P_thin, H_thin, n_thin = hexmesh.pillow(relaxed if best["relaxed"] else P, H, offset=thin_padding_offset)
        thin = _finished([dict(layer="full", P=P_thin, H=H_thin, n_pad=n_thin, options=options,
                               relaxed=best["relaxed"])], X, F)[0]
        if better(thin["quality"], best["quality"]):
            best = dict(thin, thin=True)
    if optimize and optimize_sweeps > 0 and polish_target > optimize_target and len(best["H"]):
        best = _polish(best, X, F, polish_target, min(optimize_sweeps, POLISH_SWEEPS), optimize_target, project,
                       projector, goal=fit_hausdorff if project else 0.0)
    fit_floor = 0.0
    # one sampling of the input for the fit, the mean polish's distance guard and the reported figures,
    # so that the polish keeps the distance it is measured by
    samples = surface_samples(X, F, _fit_spacing(best)) if len(best["Q"]) else None
    if project and fit_hausdorff > 0 and fit_sweeps > 0 and len(best["Q"]):
        best, fit_floor = _fit(best, X, F, projector, fit_hausdorff, fit_min_sj, fit_sweeps, samples)
    if optimize and mean_polish and len(best["H"]):
        best = _mean_polish(best, mean_polish_floor, X, F, projector, fit_hausdorff, samples, slide=project)
    q = best["quality"]
    if len(best["Q"]):
        haus, p99 = sampled_surface_fit(best["P"], quads_to_triangles(best["Q"]), X, F, None, samples=samples)
        q = replace(q, hausdorff_rel=haus, distance_p99_rel=p99, hausdorff_vertices_rel=q.hausdorff_rel)
    if q.inverted and not allow_inverted:
        raise StageFailedError(
            f"postprocess: {q.inverted} of {q.count} hexes remain inverted (scaled Jacobian <= 0, min "
            f"{q.min_scaled_jacobian:.3g}) after untangling and smoothing, so the hex mesh is not usable. "
            "The raw mesh folds there (its n_inverted: 07_mapback for a polycube mesh, 07_gridmesh for the "
            "grid fallback); set postprocess.allow_inverted = true to write it anyway for inspection."
        )
    metrics = PostprocessMetrics(
        hex=q,
        padding_hexes=int(best["n_pad"]),
        padding_applied=best["n_pad"] > 0,
        padding_layer=best["layer"],
        smoothing_iterations_done=int(best["done"]),
        untangled=bool(best["untangled"]),
        slid_points=int(n_slid),
        surface_relaxed=bool(best["relaxed"]),
        fit_floor=float(fit_floor),
        input_min_scaled_jacobian=sj_in,
        n_feature_points=int(np.sum(best["kind"] == 1)),
        n_corner_points=int(np.sum(best["kind"] == 2)),
        thin_padding=bool(best.get("thin", False)),
        **_worst_hex(best["P"], best["H"], best["sj"], X, F),
    )
    return PostprocessResult(P=np.ascontiguousarray(best["P"]), H=np.ascontiguousarray(best["H"], dtype=np.int32),
                             sj=np.ascontiguousarray(best["sj"]), metrics=metrics)


def _worst_hex(P, H, sj, X, F):
    """The worst_hex_* metrics of the mesh (P, H) with scaled Jacobians ``sj`` (none for no hexes)."""
    if not len(H):
        return {}
    w = int(np.argmin(sj))
    return dict(worst_hex_center=tuple(float(c) for c in P[H[w]].mean(axis=0)),
                worst_hex_edge_deg=sharpest_edge_at(P, H[w], X, F))


#: the best candidate's minimum scaled Jacobian below which a thinner full layer is tried too
#: (``thin_padding_offset``): the target minimum
THIN_PADDING_BELOW = 0.3


#: candidates are finished in two processes when there are at least this many (a tangled mesh: its
#: candidates from the slid and from the relaxed surface). With three, one after the other: the largest
#: candidate takes most of the time, and starting workers the rest (the bunny's 16 k-hex grid mesh: 98.8 s
#: serial, 103.7 s with one process per candidate; hexme_n05o 14.3 s, 17.5 s)
PARALLEL_CANDIDATES = 4

_PENDING = None  # (jobs, X, F) while forked workers finish them: they inherit it, nothing is pickled


def _finish_all(jobs, X, F):
    """The finished candidates of ``jobs``, in their order: in two forked processes, the largest first,
    when there are :data:`PARALLEL_CANDIDATES` or more, two cores, ``fork``, and this is no daemonic
    process (a dask worker of ``hexcube bench``, the grid route run alongside); else one after the other.
    Each candidate is finished as it would be alone, so the result is the same either way."""
    global _PENDING
    if len(jobs) < PARALLEL_CANDIDATES or not can_fork_two():
        return [_finish_pending(i, (jobs, X, F)) for i in range(len(jobs))]
    order = sorted(range(len(jobs)), key=lambda i: (-len(jobs[i]["H"]), not jobs[i]["relaxed"], i))
    _PENDING = (jobs, X, F)
    try:
        # the workers ignore Ctrl-C: the parent's KeyboardInterrupt leaves the block, which stops them
        with multiprocessing.get_context("fork").Pool(2, initializer=signal.signal,
                                                      initargs=(signal.SIGINT, signal.SIG_IGN)) as pool:
            done = pool.map(_finish_pending, order, chunksize=1)
    finally:
        _PENDING = None
    out = [None] * len(jobs)
    for i, candidate in zip(order, done):
        out[i] = candidate
    return out


def _finished(jobs, X, F):
    """The finished candidates of ``jobs`` (:func:`_finish_all`), each with its job's layer and surface."""
    return [dict(c, layer=j["layer"], relaxed=j["relaxed"]) for c, j in zip(_finish_all(jobs, X, F), jobs)]


def _finish_pending(i, pending=None):
    jobs, X, F = _PENDING if pending is None else pending
    j = jobs[i]
    return _finish(j["P"], j["H"], X, F, j["n_pad"], **j["options"])


def _padding_jobs(P, H, padding, offset, cos_feat, options, untangle_unpadded):
    """The candidates to finish from (P, H): dicts of layer, P, H, n_pad (padding hexes) and options;
    the unpadded one untangles only when ``untangle_unpadded`` (P may already be untangled)."""
    jobs = []
    selective = padding in ("auto", "selective") and len(H) > 0
    chosen = hexmesh.padding_selection(P, H, cos_feat) if selective else np.zeros(0, dtype=bool)

    def job(layer, P2, H2, n_pad, opts):
        return dict(layer=layer, P=P2, H=H2, n_pad=n_pad, options=opts)

    if padding in ("auto", "off") or (padding == "selective" and not chosen.any()):
        jobs.append(job("none", P, H, 0, dict(options, untangle=options["untangle"] and untangle_unpadded)))
    if padding in ("auto", "on"):
        jobs.append(job("full", *hexmesh.pillow(P, H, offset=offset), options))
    if chosen.any() and (padding == "selective" or chosen.mean() <= SELECTIVE_MAX_SHARE):
        layer = "full" if chosen.all() else "selective"
        jobs.append(job(layer, *hexmesh.pillow(P, H, offset=offset, quads=chosen), options))
    return jobs


#: spacing of the input-surface samples for the kept mesh's fit, its mean polish and its figures
#: (hausdorff_rel, distance_p99_rel), over the hex boundary's mean edge length before the fit (one
#: sampling for the three: until 2026-12-24 each took the edge length of the mesh it measured, and the
#: polish could keep a distance that the figures then found a little larger)
FIT_SAMPLE_SPACING = 0.25


#: the boundary fit moves the quads farther than this x its goal from the input (the quads a little
#: nearer than the goal come along, so that they do not take the error over)
FIT_ABOVE = 0.5

#: the boundary fit's floor goes down by this much each time the distance is above its goal
FIT_FLOOR_STEP = 0.05


#: min scaled Jacobians closer than this count as a tie between the padded and the unpadded mesh, which
#: the mean then decides: the minimum hangs on the one worst hex and moves by a few hundredths with any
#: change (bench history), the mean says how the meshes differ (the kitten at 10 k hexes: padded min SJ
#: 0.034, mean 0.872, 56 hexes below 0.2; unpadded 0.045, 0.850, 148). The count of hexes below 0.2 as
#: the tie-break instead was tried and is noise where it is small (hexme_i11o_s1: 1 against 2 hexes
#: picked the padded mesh, mean 0.751 against 0.840)
MIN_SJ_TIE = 0.02


#: with padding="auto", a selection covering more of the boundary quads than this is no third candidate:
#: it is the full layer but for a few quads, whose rims cost more than they give (raw meshes of the bench:
#: the kitten's 1 940 of 1 950 quads gave min SJ -0.52, the bunny's 2 385 of 2 388 -0.014, at 33 s and 52 s
#: of postprocess; hexme_n10o's 88 % won)
SELECTIVE_MAX_SHARE = 0.9


#: sweeps of the polish at most: its gain comes in the first ones (postprocess on the bench's raw meshes:
#: 10 sweeps within 0.001 of the mean SJ of 30; the kitten at 10 k hexes: 9 s instead of 13 s)
POLISH_SWEEPS = 10

#: weight of the mean SJ of a point's hexes in the polish's score, next to their minimum (the first search's
#: weight is 0.05, where the minimum decides). With 0.05 the polish traded mean for minimum: a warped box
#: mesh at min SJ 0.873 went to 0.881 but its mean from 0.957 to 0.944; with 1.0 it stays, and the bench's
#: raw meshes gain more mean (hexme_i01o 0.732 -> 0.784 instead of 0.775) and less minimum (0.301 instead
#: of 0.330)
POLISH_MEAN_WEIGHT = 1.0


def better(a: HexQuality, b: HexQuality) -> bool:
    """Whether mesh quality ``a`` beats ``b``: no inverted hex first, then the higher min scaled
    Jacobian unless the two are within :data:`MIN_SJ_TIE`, then the higher mean."""
    if (a.inverted == 0) != (b.inverted == 0):
        return a.inverted == 0
    if abs(a.min_scaled_jacobian - b.min_scaled_jacobian) > MIN_SJ_TIE:
        return a.min_scaled_jacobian > b.min_scaled_jacobian
    return a.mean_scaled_jacobian > b.mean_scaled_jacobian


def target_score(q, *, min_sj: float, mean_sj: float, hausdorff: float) -> float:
    """How near mesh quality ``q`` comes to the targets: the product over min SJ, mean SJ and Hausdorff
    distance (``q.hausdorff_rel``; a target <= 0 or a figure that is None is left out) of the share of
    each target reached, at most 1: value / target for the scaled Jacobians, target / value for the
    distance. 1 meets all three; half the min SJ target and twice the distance target cost the same."""
    score = 1.0
    for value, target, higher_is_better in ((q.min_scaled_jacobian, min_sj, True),
                                            (q.mean_scaled_jacobian, mean_sj, True),
                                            (q.hausdorff_rel, hausdorff, False)):
        if value is None or target <= 0:
            continue
        share = value / target if higher_is_better else target / max(value, 1e-300)
        score *= min(1.0, max(0.0, share))
    return score


def closer_to_targets(a, b, **targets) -> bool:
    """Whether mesh quality ``a`` beats ``b`` for a user who wants every target of :func:`target_score`:
    no inverted hex first, then the higher score, then (equal scores) :func:`better`.

    The min-SJ-first rule of :func:`better` suits candidates of one mesh (padded or not), whose boundaries
    fit the input alike; between a polycube and a grid mesh, which cut the input's features off
    differently, it kept hexme_n10o's grid mesh (min / mean SJ / Hausdorff 0.260 / 0.903 / 3.25 %, its
    cylinder rim rounded off) over the polycube mesh (0.234 / 0.909 / 1.25 %; the ddf4415 bench)."""
    if (a.inverted == 0) != (b.inverted == 0):
        return a.inverted == 0
    sa, sb = target_score(a, **targets), target_score(b, **targets)
    if not np.isclose(sa, sb, rtol=1e-9, atol=0.0):
        return sa > sb
    return better(a, b)


def _finish(P, H, X, F, n_pad, *, smoothing, smoothing_iterations, smoothing_step, untangle, untangle_rounds,
            untangle_iterations, optimize_sweeps, optimize_target, release_features_below, capture, project,
            cos_feat, projector, fit_hausdorff=0.0):
    """Untangle, smooth and measure one candidate mesh; returns a dict of its arrays and figures."""
    Q, _ = hexmesh.boundary_quads(H)
    on_surface = np.zeros(len(P), dtype=bool)
    on_surface[Q.ravel()] = True
    untangled = False
    captured = np.zeros((0, 2), dtype=np.int64)
    sj = scaled_jacobian(P, H)
    if untangle and len(H):
        P, sj, untangled = untangle_hexes(P, H, sj, on_surface, rounds=untangle_rounds,
                                          iterations=untangle_iterations)
    if capture and len(Q):
        P, sj, captured, again = _capture(P, H, Q, sj, on_surface, projector, untangle_rounds, untangle_iterations)
        untangled |= again
    kind, curve_graph = _classify_boundary(P, Q, projector, cos_feat, captured)
    done = 0
    if smoothing:
        P, sj, done = _smooth(P, H, Q, projector, kind, curve_graph, on_surface, sj,
                              smoothing_iterations, smoothing_step, project)
    haus = haus_smoothed = hausdorff_rel(P, quads_to_triangles(Q), X, F) if len(Q) else 0.0
    if optimize_sweeps:
        args = (P, H, Q, X, F, projector, kind, curve_graph, on_surface, sj, haus, optimize_sweeps, optimize_target)
        release = project and _released(sj, H, on_surface, kind > 0, release_features_below).any()
        P, sj, haus = _optimize(*args, 0.0, project)
        if release:
            P2, sj2, haus2 = _optimize(*args, release_features_below, project)
            if sj2.min() > sj.min() and not _leaves_the_input(P2, P, Q, X, F, fit_hausdorff):
                P, sj, haus = P2, sj2, haus2
    return dict(P=P, H=H, sj=sj, quality=_quality(sj, haus), n_pad=n_pad, done=done, untangled=untangled,
                kind=kind, Q=Q, curve_graph=curve_graph, on_surface=on_surface, haus_smoothed=haus_smoothed)


def _leaves_the_input(P_released, P_kept, Q, X, F, goal):
    """Whether the released search's surface (``P_released``) is farther than ``goal`` (relative Hausdorff
    distance, sampled as the reported figure is) from the input where the other search's (``P_kept``) is
    within it: feature points set free can leave a sharp rim between the input's vertices, which the
    search's own guard, at the vertices, does not see (hexme_n10o's collared rim, 29-38 degrees: min SJ
    0.448 at 1.09 % released, 0.374 at 0.81 % kept on its curves). False when ``goal`` is 0."""
    if goal <= 0 or not len(Q):
        return False
    T = quads_to_triangles(Q)
    samples = surface_samples(X, F, FIT_SAMPLE_SPACING * mean_edge_length(P_kept, Q))
    released = sampled_surface_fit(P_released, T, X, F, None, samples=samples)[0]
    return released > goal >= sampled_surface_fit(P_kept, T, X, F, None, samples=samples)[0]


#: rounds of :func:`_capture` that put back the captured points of hexes still inverted, at most
CAPTURE_ROUNDS = 3


def _capture(P, H, Q, sj, on_surface, projector, rounds, iterations):
    """``P`` (untangled, scaled Jacobians ``sj``) with the input's feature curves captured
    (:func:`stages.mesh.feature_capture.capture_features`) and the interior untangled to them; the
    captured points of hexes that the capture inverts (inverted now, not before) go back where they
    were, and their curve edges are dropped (:data:`CAPTURE_ROUNDS` times, then all of them).
    Returns (P, sj, captured curve edges, whether the untangler moved the interior)."""
    P0, sj0 = P, sj
    inverted_before = sj0 <= 0
    P, captured = capture_features(P, Q, projector.X, projector.E)
    moved = np.any(P != P0, axis=1)
    untangled = False
    for attempt in range(CAPTURE_ROUNDS + 1):
        if not moved.any():
            break
        sj = scaled_jacobian(P, H)
        if (sj <= 0).any():
            P, sj, kept = untangle_hexes(P, H, sj, on_surface, rounds=rounds, iterations=iterations)
            untangled |= kept
        bad = (sj <= 0) & ~inverted_before
        if not bad.any():
            return P, sj, captured, untangled
        back = np.zeros(len(P), dtype=bool)
        back[H[bad].ravel()] = True
        back &= moved
        if attempt == CAPTURE_ROUNDS or not back.any():
            back = moved
        P = np.where(back[:, None], P0, P)
        P[~on_surface] = P0[~on_surface]  # the interior starts again from the untangled mesh
        moved &= ~back
        captured = captured[~back[captured].any(axis=1)]
    return P0, sj0, np.zeros((0, 2), dtype=np.int64), False


def _polish(candidate, X, F, target, sweeps, release_below, project, projector, goal=0.0):
    """The finished ``candidate`` with its hexes below ``target`` optimised by one more min-SJ search, in
    which the feature points of hexes still below ``release_below`` may leave their curve or corner.

    Its Hausdorff allowance is measured from the smoothed mesh, before the first search, so both searches
    together keep within one allowance. A search that takes the surface farther than ``goal`` from the
    input where the candidate was within it (:func:`_leaves_the_input`) is run again with every feature
    point kept on its curve, and when that one does too the candidate is returned unpolished
    (hexme_n10o's collared rim: min / mean SJ / Hausdorff 0.478 / 0.911 / 1.19 % polished with its rim
    points free, 0.478 / 0.912 / 0.61 % with them held).
    """
    c = candidate
    for release in (release_below, 0.0) if release_below > 0 else (0.0,):
        P, sj, haus = _optimize(c["P"], c["H"], c["Q"], X, F, projector, c["kind"], c["curve_graph"],
                                c["on_surface"], c["sj"], c["quality"].hausdorff_rel, sweeps, target, release,
                                project, mean_weight=POLISH_MEAN_WEIGHT, haus_ref=c["haus_smoothed"])
        if not _leaves_the_input(P, c["P"], c["Q"], X, F, goal):
            return dict(c, P=P, sj=sj, quality=_quality(sj, haus))
    return c


def _fit_spacing(candidate):
    """Spacing of the input-surface samples that measure how ``candidate`` fits (:data:`FIT_SAMPLE_SPACING`)."""
    return FIT_SAMPLE_SPACING * mean_edge_length(candidate["P"], candidate["Q"])


def _fit(candidate, X, F, projector, goal, lowest, sweeps, samples):
    """(candidate, floor): ``candidate`` with its boundary fitted to the input
    (:func:`stages.mesh.boundary_fit.fit_boundary`) when its Hausdorff distance is above ``goal``.

    The fit runs first with the candidate's minimum scaled Jacobian as the floor, so the minimum stays,
    then, while the distance is above ``goal``, again from there with the floor :data:`FIT_FLOOR_STEP`
    lower each time, down to ``lowest``. The first result within ``goal`` is kept; when none is, the
    first one (if it fits closer than the candidate): the minimum is spent only to meet the goal.
    floor 0: the candidate as it was.
    """
    c = candidate
    T = quads_to_triangles(c["Q"])
    start = sampled_surface_fit(c["P"], T, X, F, None, samples=samples)[0]
    if start <= goal:
        return c, 0.0
    movable = c["on_surface"] & (c["kind"] == 0)
    P, sj = c["P"], c["sj"]
    lowest_sj = float(sj.min())
    floors = [lowest_sj] + [f for f in np.arange(np.ceil(lowest_sj / FIT_FLOOR_STEP) - 1, -1, -1) * FIT_FLOOR_STEP
                            if lowest - 1e-9 <= f < lowest_sj]
    above = FIT_ABOVE * goal * surface_diagonal(X, F)
    kept = None
    for floor in floors:
        P, sj, _ = fit_boundary(P, c["H"], c["Q"], sj, movable, projector, samples[0], floor=floor,
                                above=above, sweeps=sweeps)
        haus = sampled_surface_fit(P, T, X, F, None, samples=samples)[0]
        if kept is None or haus <= goal:
            kept = (P, sj, haus, floor)
        if haus <= goal:
            break
    P, sj, haus, floor = kept
    if haus >= start:
        return c, 0.0
    return dict(c, P=P, sj=sj, quality=_quality(sj, hausdorff_rel(P, T, X, F))), floor


def _mean_polish(candidate, floor, X, F, projector, limit, samples, *, slide=True):
    """The finished ``candidate`` with its points moved to raise the mean SJ of their hexes, no hex going
    below ``floor`` or the candidate's minimum (:func:`stages.mesh.hex_optimize.raise_mean_jacobian`).

    Interior points move freely and, with ``slide``, surface points (off the feature curves) in their
    tangent plane and back onto the input, while the input, sampled as for the kept mesh's figures,
    stays within ``limit`` (relative to its bbox diagonal) of the hex surface or, where it is already
    farther, within its own distance. The surface points near the input samples that are already nearly
    that far (:data:`MEAN_SLIDE_NEAR`) stay fixed, and a run that ends farther is made again with those
    near the samples that ended too far fixed too (:data:`MEAN_SLIDE_ATTEMPTS` runs, then the surface
    stays where it is): fixing only after a run, the grid meshes of hexme_i25o_s40 (0.85 % within a goal
    of 1 %) and hexme_n03o (1.30 % at its eight box corners) ended each run a little too far elsewhere
    and kept their surfaces. The surface points are where the mean gains: the padding hexes of a grid
    mesh, two fifths of its hexes, have their outer quads where the staircase's projection put them.
    """
    import igl
    from scipy.spatial import cKDTree

    c = candidate
    floor = max(float(floor), float(c["sj"].min()))
    slides = c["on_surface"] & (c["kind"] == 0) & slide

    def unmoved_surface():
        P, sj = _raise_mean(c, floor, np.zeros(len(c["P"]), dtype=bool), projector)
        return dict(c, P=P, sj=sj, quality=_quality(sj, c["quality"].hausdorff_rel))

    if not slides.any():
        return unmoved_surface()
    T = quads_to_triangles(c["Q"]).astype(np.int64)
    points = samples[0]

    def distances(P):
        return np.sqrt(igl.point_mesh_squared_distance(points, P, T)[0])

    d = distances(c["P"])
    allowed = max(limit * surface_diagonal(X, F), float(d.max()))
    boundary = np.flatnonzero(c["on_surface"])
    tree = cKDTree(c["P"][boundary])
    edge = mean_edge_length(c["P"], c["Q"])
    far = d > MEAN_SLIDE_NEAR * allowed
    for _ in range(MEAN_SLIDE_ATTEMPTS):
        for near in tree.query_ball_point(points[far], d[far] + MEAN_SLIDE_FREEZE * edge):
            slides[boundary[near]] = False
        P, sj = _raise_mean(c, floor, slides, projector)
        d = distances(P)
        if d.max() <= allowed:
            return dict(c, P=P, sj=sj, quality=_quality(sj, hausdorff_rel(P, T, X, F)))
        far = d > allowed
    return unmoved_surface()


#: runs of the mean polish with sliding surface points at most (:func:`_mean_polish`)
MEAN_SLIDE_ATTEMPTS = 3

#: the surface points fixed after a run ends too far: those within the distance of an input sample that
#: ended too far plus this x the mean boundary edge length of it
MEAN_SLIDE_FREEZE = 1.0

#: the surface points near the input samples already farther than this x the allowed distance stay fixed
#: from the first run on
MEAN_SLIDE_NEAR = 0.8


def _raise_mean(candidate, floor, slides, projector):
    """(P, sj) of ``candidate`` after one mean-SJ search: interior points free, the ``slides`` points in
    the input surface, the other surface points fixed."""
    c = candidate
    nP = len(c["P"])
    mobility = np.where(c["on_surface"], opt.FIXED, opt.FREE).astype(np.int8)
    mobility[slides] = opt.IN_SURFACE
    onto = np.where(slides, ON_FACE, -1).astype(np.int8)
    none = np.zeros((nP, 3))
    sliding = bool(slides.any())

    def directions(Z, ids):
        normals = hexmesh.point_normals(Z, c["Q"], nP)[ids] if sliding else none[ids]
        return opt.pattern_directions(mobility[ids], normals, none[ids])

    def land(Z, ids, k):
        return projector.project(Z, onto[ids]) if sliding else Z

    P, sj, _ = opt.raise_mean_jacobian(c["P"], c["H"], c["sj"], mobility, directions, land, floor=floor)
    return P, sj


def _quality(sj, haus):
    return HexQuality(
        count=len(sj),
        min_scaled_jacobian=float(sj.min()) if len(sj) else 0.0,
        mean_scaled_jacobian=float(sj.mean()) if len(sj) else 0.0,
        inverted=int(np.sum(sj <= 0)),
        below_0_2=int(np.sum(sj < 0.2)),
        hausdorff_rel=float(haus),
    )


def _input_feature_edges(X, F, cos_feat):
    """(k, 2) edges of the input surface whose dihedral angle exceeds the feature angle."""
    emap = adjacency.edge_map(F)
    E2F = adjacency.edge_faces(emap.F2E, len(emap.E))
    N, _ = face_normals(X, F)
    two = (E2F >= 0).all(axis=1)
    cosang = np.einsum("ij,ij->i", N[E2F[:, 0]], N[np.maximum(E2F[:, 1], 0)])
    return emap.E[two & (cosang < cos_feat)]


def _classify_boundary(P, Q, projector, cos_feat, captured=None):
    """Kind of every point (0 = surface or interior, 1 = on a feature curve, 2 = fixed corner) and the curve graph.

    A hex boundary edge is a feature when its two quads meet at more than the feature angle and its
    midpoint lies on an input feature edge (within a quarter of its length). A point where three or
    more feature edges meet is a corner; the end of a chain (one feature edge) is a surface point. The
    chain ends where the hex edges stop following an input curve, often short of where the curve ends
    or where a polycube edge leaves it, so fixing it there pinned the worst hexes (postprocess on the
    bench's raw meshes, min SJ: hexme_i03o 0.250 -> 0.374, i12o 0.185 -> 0.279, cinolib_cubespikes
    0.506 -> 0.652, hexme_s16o_torus 0.523 -> 0.668; at most 0.025 lower on five others, i15o 0.216 ->
    0.191; Hausdorff up to 0.55 % of the diagonal higher on i03o, lower on four). The ``captured``
    edges (:func:`_capture`, point pairs) are feature edges whatever their angle.
    """
    nP = len(P)
    uE, pair_q = hexmesh.quad_edge_pairs(Q)  # non-manifold edges are never features
    n = hexmesh.unit_quad_normals(P, Q)
    sharp = np.einsum("ij,ij->i", n[pair_q[:, 0]], n[pair_q[:, 1]]) < cos_feat
    kind = np.zeros(nP, dtype=np.int8)
    captured = np.zeros((0, 2), dtype=np.int64) if captured is None else np.asarray(captured, dtype=np.int64)
    if not len(projector.E) or not (sharp.any() or len(captured)):
        return kind, sp.csr_matrix((nP, nP))
    cand = uE[sharp]
    mid = 0.5 * (P[cand[:, 0]] + P[cand[:, 1]])
    length = np.linalg.norm(P[cand[:, 1]] - P[cand[:, 0]], axis=1)
    fe = cand[np.sqrt(projector.feature_squared_distances(mid)) < 0.25 * length]
    if len(captured):
        fe = np.unique(np.sort(np.vstack([fe.reshape(-1, 2), captured]), axis=1), axis=0)
    deg = np.bincount(fe.ravel(), minlength=nP)
    kind[deg == 2] = 1
    kind[deg >= 3] = 2
    curve = fe[(kind[fe] == 1).any(axis=1)]
    g = sp.csr_matrix((np.ones(len(curve)), (curve[:, 0], curve[:, 1])), shape=(nP, nP))
    return kind, ((g + g.T) > 0).astype(np.float64).tocsr()


def _smooth(P, H, Q, projector, kind, curve_graph, on_surface, sj, iterations, step, project):
    """Quality-monotone smoothing sweeps; returns (P, sj, sweeps that moved something)."""
    nP = len(P)
    g_hex = hexmesh.hex_edges_graph(H, nP)
    g_surf = hexmesh.edge_graph(Q, hexmesh.QUAD_EDGES, nP)
    interior = ~on_surface
    surf = on_surface & (kind == 0)
    curve = on_surface & (kind == 1)
    movable = interior | (project & (surf | curve))
    done = 0
    for _ in range(iterations):
        target = hexmesh.laplacian_targets(P, g_hex)
        prop = P + step * (target - P)
        if project and surf.any():
            nrm = hexmesh.point_normals(P, Q, nP)[surf]
            d = step * (hexmesh.laplacian_targets(P, g_surf)[surf] - P[surf])
            d -= np.einsum("ij,ij->i", d, nrm)[:, None] * nrm
            prop[surf] = projector.onto_faces(P[surf] + d)
        if project and curve.any():
            d = step * (hexmesh.laplacian_targets(P, curve_graph)[curve] - P[curve])
            prop[curve] = projector.onto_features(P[curve] + d)
        P, sj, moved = hexmesh.accept_moves(P, H, prop, movable, sj)
        if moved == 0:
            break
        done += 1
    return P, sj, done


def _optimize(P, H, Q, X, F, projector, kind, curve_graph, on_surface, sj, haus, sweeps, target, release_below,
              project, *, mean_weight: float = opt.MEAN_WEIGHT, haus_ref=None, haus_slack: float = 0.05,
              haus_floor: float = 0.001, attempts: int = 4, trade_gain: float = 0.1, trade_floor: float = 0.003):
    """Min-SJ pattern search (stages/mesh/hex_optimize.py) with the boundary kept on the input surface.

    A boundary slide near an input corner that no hex corner reached moves the hex surface further from
    it (hexme_i03o_m3: min SJ 0.11 -> 0.21 but Hausdorff 2.3 % -> 3.1 %). So when the slides cost more
    than ``haus_slack`` (relative) of Hausdorff distance and more than ``haus_floor`` of the bbox
    diagonal, the boundary points around the input vertices that ended too far stay fixed and the search
    is run again from the start (``attempts`` times, then only interior points move). The floor is for
    meshes that already fit closely, where 5 % is a few hundredths of a cell (hexme_s07o_notch, 0.09 %:
    min SJ 0.087 -> 0.154 at 0.14 %; fertility's grid mesh 0.142 -> 0.179; hexme_s11o 0.255 -> 0.262 at
    0.39 % instead of 0.33 %; postprocess rerun on the bench's raw meshes, the other 13 models with a
    Hausdorff distance below 2 % as they were). ``haus`` is P's distance; the allowance is measured from
    ``haus_ref`` (default ``haus``). A guard can cost much: the first, unguarded search is kept after all
    when its minimum is ``trade_gain`` above the guarded result's and its distance within ``trade_floor``
    of the diagonal above the reference (hexme_s07o_notch's polycube mesh, 0.18 %: min SJ 0.174 guarded,
    0.627 at 0.11 % unguarded; as a plain floor of 0.003, the kitten's traded 0.2 % for +0.002 and
    hexme_n10o's fell from 0.21 to 0.03). Returns (P, sj, hausdorff_rel).
    """
    from scipy.spatial import cKDTree

    frozen = np.zeros(len(P), dtype=bool)
    unguarded = None  # the first search's (P, sj, hausdorff_rel), when the boundary slides
    if project and len(Q):
        T = quads_to_triangles(Q)
        used = np.unique(F)
        ref = haus if haus_ref is None else haus_ref
        limit = max(ref * (1.0 + haus_slack), ref + haus_floor)
        edge = float(np.mean(np.linalg.norm(P[Q[:, 1]] - P[Q[:, 0]], axis=1)))
        boundary = np.unique(Q)
        tree = cKDTree(P[boundary])
        for _ in range(attempts):
            P2, sj2, _ = _optimize_points(P, H, Q, projector, kind, curve_graph, on_surface, sj, sweeps,
                                          target, release_below, True, frozen, mean_weight)
            d_hex, d, diag = surface_distances(P2, T, X, F)  # d: of the input vertices X[used]
            haus2 = relative_hausdorff(d_hex, d, diag)  # = hausdorff_rel(P2, T, X, F)
            if unguarded is None:
                unguarded = (P2, sj2, haus2)
            if haus2 <= limit:
                return _traded(unguarded, (P2, sj2, haus2), ref + trade_floor, trade_gain)
            far = d > limit * diag
            if not far.any():  # the excess is a hex point off the input: no input vertex to guard
                break
            for near in tree.query_ball_point(X[used][far], d[far] + edge):
                frozen[boundary[near]] = True
    P, sj, _ = _optimize_points(P, H, Q, projector, kind, curve_graph, on_surface, sj, sweeps, target, release_below,
                                False, frozen, mean_weight)
    if unguarded is not None:
        return _traded(unguarded, (P, sj, haus), ref + trade_floor, trade_gain)
    return P, sj, haus


def _traded(unguarded, guarded, max_haus, gain):
    """The ``unguarded`` search result (P, sj, hausdorff_rel) when it is within ``max_haus`` and its minimum
    scaled Jacobian ``gain`` above the ``guarded`` one's, else ``guarded``."""
    if unguarded[2] <= max_haus and unguarded[1].min() >= guarded[1].min() + gain:
        return unguarded
    return guarded


def _released(sj, H, on_surface, feature, below):
    """(nP,) bool: the ``feature`` points (curve points and corners) with a hex below ``below`` (none when
    ``below`` <= 0), which the second min-SJ search lets leave their curve or corner."""
    if below <= 0:
        return np.zeros(len(on_surface), dtype=bool)
    return on_surface & feature & (vertex_min_jacobian(sj, H, len(on_surface)) < below)


def _optimize_points(P, H, Q, projector, kind, curve_graph, on_surface, sj, sweeps, target, release_below, slide,
                     frozen, mean_weight):
    """One run of the pattern search: interior points free, boundary points sliding (``slide``) or fixed,
    ``frozen`` points fixed; returns (P, sj, sweeps done)."""
    nP = len(P)
    mobility = np.full(nP, opt.FREE, dtype=np.int8)
    mobility[on_surface] = opt.FIXED
    if slide:
        mobility[on_surface & (kind == 0)] = opt.IN_SURFACE
        mobility[on_surface & (kind == 1)] = opt.ALONG_CURVE
        freed = _released(sj, H, on_surface, kind > 0, release_below)
        mobility[freed & (kind == 1)] = opt.CURVE_OR_SURFACE
        mobility[freed & (kind == 2)] = opt.IN_SURFACE  # a corner has no curve to keep to
    mobility[frozen] = opt.FIXED
    onto = np.full(nP, -1, dtype=np.int8)
    onto[mobility == opt.IN_SURFACE] = ON_FACE
    onto[mobility == opt.ALONG_CURVE] = ON_FEATURE
    released = mobility == opt.CURVE_OR_SURFACE
    on_curve = np.flatnonzero((mobility == opt.ALONG_CURVE) | released)
    ends = curve_graph[on_curve].indices.reshape(-1, 2)  # a curve point has its two curve neighbours

    def directions(Z, ids):
        tangents = np.zeros((nP, 3))
        t = Z[ends[:, 1]] - Z[ends[:, 0]]
        tangents[on_curve] = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-300)
        return opt.pattern_directions(mobility[ids], hexmesh.point_normals(Z, Q, nP)[ids], tangents[ids])

    def land(Z, ids, k):
        where = onto[ids]
        where[released[ids]] = ON_FEATURE if k < opt.CURVE_MOVES else ON_FACE
        return projector.project(Z, where)

    return opt.raise_min_jacobian(P, H, sj, mobility, directions, land, target=target, sweeps=sweeps,
                                  mean_weight=mean_weight)
