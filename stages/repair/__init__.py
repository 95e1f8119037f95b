"""Label repair with steps (Sokolov & Ray 2015) on the boundary surface of a tet mesh (algorithm.md §3-4).

A locally valid polycube labelling can still be impossible to realise: a ring whose top descends all
the way around has a wall whose top and bottom are the same chart. Per axis d, an LP decides whether
the faces labelled ±d can all be flat while every other face keeps a positive extent along e_d
(:mod:`._axis_lp`); where it cannot, the LP's slack says where the height must jump, and a band of
faces there is relabelled as a new wall: a step (:mod:`._bands`). Steps are the only edit, besides the
local cleanup, the separation of opposite labels (:mod:`._opposite`), a collar of the tube's axis around
a sharp rim where a straight hole leaves the surface (:mod:`._collar`) and the one-ring splitting of
four-chart corners (:mod:`._corners`), so the repaired labelling stays close to the input (:mod:`._loop`).

Every LP, before and after edits, runs in the deformed input Y, where the normals agree with the input
labels; an edited face (a step band is horizontal in Y but labelled as a wall) gets the wall row implied
by its label (§4.3 item 3). An axis is reported feasible only when that LP is: the fast polycube of the
labels (§4.2) is no longer the LP geometry, because its own coordinates solve every LP on it by
construction (it hides a missing step by folding the wall, and folded walls carry no row there). It is
kept as a witness: ``quick_polycube_flipped`` (and per axis ``quick_polycube_flipped_axes``) counts the
faces it folds. Last, turning points of the labels kept are taken out of their boundaries by
relabelling a few faces (:mod:`._turning`).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..mesh import checks, strict
from ..mesh.errors import RepairInfeasibleError, first
from ..mesh.labels import NAMES
from ..mesh.validity import LabelingReport, check_labeling
from ..mesh.label_cleanup import invalidity_count
from . import _loop, _surface
from ._collar import tube_collars
from ._axis_lp import horizontal_classes
from ._opposite import coplanar_opposite_touches
from ._quick_polycube import flipped_per_axis, quick_polycube
from ._witness import ascending_loops

VERSION = 17

__all__ = ["repair", "improves", "RepairResult", "RepairMetrics", "VERSION"]


@dataclass(frozen=True)
class RepairMetrics:
    enabled: bool
    infeasible_axes_before: list       # axes (0..2) whose feasibility LP fails on the input labelling
    infeasible_axes_after: list        # the same on the result, in Y with label-implied rows (empty when repaired)
    steps_inserted: int
    triangles_relabeled: int           # faces whose label differs from the input
    rounds: int
    lp_s: float                        # seconds inside HiGHS (a figure of the algorithm, not a stage timing)
    lp_retries: int                    # HiGHS status-4 retries with another method
    lp_disagreements: int              # slack LP feasible although the feasibility LP was not (tolerance)
    opposite_bands: int
    tube_collars: int                  # tube openings whose rim got one chart of the tube's axis around it (._collar)
    coplanar_cuts: int                 # fans relabelled where +d and -d charts shared a plane class (vertex touches)
    cleanup_changed: int               # faces relabelled by the local cleanup
    turning_point_edits: int           # relabels that took a turning point out of a boundary (counted in cleanup_changed)
    stopped_by_guard: bool             # a labelling signature repeated
    strict_cuts: bool                  # the labels come from the second, strict-cuts pass of the loop
    quick_polycube_flipped: int        # flipped or degenerate faces of the fast polycube of the result (after repair)
    quick_polycube_flipped_before: int  # the same for the input labelling
    quick_polycube_flipped_axes: list  # faces of the result's fast polycube folded by its X, Y, Z coordinate
    converged: bool                    # every axis feasible and the labelling strictly valid
    reverted: bool                     # the unfinished repair improved nothing, so the input labels were kept
    labeling: LabelingReport           # validity of the result (on Y)


@dataclass(frozen=True)
class RepairResult:
    L: np.ndarray             # (nF,) int8 repaired labels
    step_faces: np.ndarray    # (Σ k_s,) int32 faces of all steps, step after step
    step_ptr: np.ndarray      # (nS + 1,) int32 CSR offsets into step_faces
    step_axis: np.ndarray     # (nS,) int8 LP dimension d of every step
    step_label: np.ndarray    # (nS,) int8 wall label given to the band
    step_height: np.ndarray   # (nS,) float64 jump height gamma (in the reference geometry)
    step_round: np.ndarray    # (nS,) int32 round that inserted it
    metrics: RepairMetrics


def repair(
    X,
    F,
    L,
    Y,
    *,
    enabled: bool = True,
    max_rounds: int = 6,
    cleanup: bool = True,
    W: float = 1e4,
    eta: float = 0.05,
    beta: float = 1.0,
    tau_rel: float = 1e-7,
    tie_break: float = 0.1,
    max_rings: int = 3,
    max_chart_fraction: float = 0.3,
    raise_infeasible: bool = False,
) -> RepairResult:
    """Make every axis of the labelling ``L`` feasible by inserting steps (Sokolov-Ray).

    Parameters
    ----------
    X : (nX, 3) float64
        Tet-mesh vertices (rest positions); only the vertices used by ``F`` matter.
    F : (nF, 3) int32
        Boundary triangles into X, closed and outward.
    L : (nF,) int8
        Input labels 0..5 (from the label stage).
    Y : (nX, 3) float64
        Deformed positions of X (the rotation-driven deformation): the reference geometry of every LP.
    enabled : bool
        False returns ``L`` unchanged, still reporting ``infeasible_axes_before``.
    max_rounds : int
        Bound on the outer rounds (cleanup, opposite bands, LPs, steps).
    cleanup : bool
        Run the local cleanup (spikes, islands) at the start of every round.
    W : float
        Cost of a height jump per unit cut length (Sokolov-Ray's 10000).
    eta : float
        Walls with 1 - (n . e_d)^2 < eta in Y (nearly horizontal, e.g. a step band) get the row implied by
        their label instead of the projected-e_d row; so do walls whose label is not their closest axis.
    beta : float
        Minimum height growth rate on walls.
    tau_rel : float
        An axis is infeasible when its slack exceeds ``tau_rel`` x bbox diagonal x mean edge length.
    tie_break : float
        Relative extra jump cost near chart corners (makes the step location unique).
    max_rings : int
        Maximum half width of a step band, in mean edge lengths.
    max_chart_fraction : float
        A band never covers more than this fraction of its chart's area.
    raise_infeasible : bool
        True raises RepairInfeasibleError when an axis stays infeasible; False (default) returns the
        partly repaired labelling with ``infeasible_axes_after`` non-empty and ``converged`` False, so
        the polycube stage decides: it either realises the labelling without inversions or fails with
        a clear UntangleError (it never returns a folded polycube).

    Returns
    -------
    RepairResult

    Raises
    ------
    RepairInfeasibleError
        (``enabled`` and ``raise_infeasible`` only) when some axis is still infeasible after the rounds: carries ``axes`` and the
        ``witness_faces`` of an ascending loop. A labelling that is feasible but not strictly valid is
        returned with ``converged = False`` (the polycube stage can still deform it).

    References
    ----------
    Sokolov & Ray, "Fixing normal constraints for generation of polycubes", 2015, §6-§8, Algorithm 1;
    algorithm.md §3, §4.
    """
    X = checks.as_points(X, name="X")
    Y = checks.as_points(Y, name="Y")
    F = checks.as_simplices(F, 3, len(X), name="F")
    L = checks.as_labels(L, len(F), name="L")
    if Y.shape != X.shape:
        raise checks.InvalidMeshError(f"Y must have the shape of X {X.shape}, got {Y.shape}.")
    checks.require_closed_manifold(F, name="F")
    order, F = _surface.canonical_faces(X, F)  # the result must not depend on the triangle numbering
    L = L[order]
    surf, _ = _surface.compact(X, F)
    Ys = Y[surf.vert]
    opt = _loop.Options(max_rounds=max_rounds, W=W, eta=eta, beta=beta, tau_rel=tau_rel, tie_break=tie_break,
                        max_rings=max_rings, max_chart_fraction=max_chart_fraction, cleanup=cleanup)
    if enabled:
        Lc, n_collars = tube_collars(surf.V, surf.F, L, lambda Lx: invalidity_count(Ys, surf.F, Lx, surf.TT)[0])
        out = _loop.repair_labels(surf, Ys, Lc, opt)
        out.tube_collars = n_collars
    else:
        out = _loop.Outcome(L=L.copy())
        out.infeasible_before = _loop.infeasible_axes(Ys, surf.F, L, opt, out)
        out.infeasible_after = list(out.infeasible_before)
    if enabled and raise_infeasible and out.infeasible_after:
        raise _infeasible_error(surf, Ys, out, order)
    report = check_labeling(Ys, surf.F, out.L)
    q = quick_polycube(Ys, surf.F, out.L)
    flipped = (q.n_flipped, quick_polycube(Ys, surf.F, L).n_flipped,
               flipped_per_axis(Ys, surf.F, out.L, q.P).sum(axis=1).tolist())
    reverted = False
    if enabled and (out.L != L).any() and (out.infeasible_after or not report.valid):
        before = check_labeling(Ys, surf.F, L)
        touches = (len(coplanar_opposite_touches(surf.F, L, surf.nV)[0]),
                   len(coplanar_opposite_touches(surf.F, out.L, surf.nV)[0]))
        if not improves(out.infeasible_before, out.infeasible_after, flipped[1], flipped[0],
                        before.valid, report.valid, *touches):
            # an unfinished repair that made nothing better is not kept: the input goes on unchanged
            out = _loop.Outcome(L=L.copy(), infeasible_before=out.infeasible_before,
                                infeasible_after=list(out.infeasible_before), rounds=out.rounds, lp_s=out.lp_s,
                                lp_retries=out.lp_retries, lp_disagreements=out.lp_disagreements)
            report, reverted = before, True
            qp = quick_polycube(Ys, surf.F, L)
            flipped = (qp.n_flipped, qp.n_flipped, flipped_per_axis(Ys, surf.F, L, qp.P).sum(axis=1).tolist())
    if enabled and opt.unturn and report.turning_points:
        _loop.unturn(Ys, surf.F, surf.TT, opt, out)  # on the labels kept: see its docstring
        if out.turning_point_edits:  # else the labels, their report and fast polycube are as they were
            report = check_labeling(Ys, surf.F, out.L)
            q = quick_polycube(Ys, surf.F, out.L)
            flipped = (q.n_flipped, flipped[1], flipped_per_axis(Ys, surf.F, out.L, q.P).sum(axis=1).tolist())
    result = _in_caller_order(_result(out, L, report, flipped, enabled, reverted), order)
    if strict.ON:
        _check_result(result, len(F))
    return result


def improves(axes_before, axes_after, flips_before, flips_after, valid_before, valid_after,
             coplanar_before=0, coplanar_after=0) -> bool:
    """Whether an unfinished repair is worth keeping: fewer touches of opposite charts forced coplanar
    (each one makes the polycube collapse), or fewer infeasible axes, or as many with fewer folded faces
    in the fast polycube; never a valid labelling turned invalid."""
    if valid_before and not valid_after:
        return False
    if coplanar_after < coplanar_before:
        return True
    if len(axes_after) != len(axes_before):
        return len(axes_after) < len(axes_before)
    return flips_after < flips_before


def _result(out, L0, report, flipped, enabled, reverted) -> RepairResult:
    # a step's faces are those that still carry its wall label at the end: a higher step, a later round
    # or a tied-face release can take a band's faces back, and a step left with none is not reported
    steps = [(s, np.asarray(f, dtype=np.int32), r) for s, f, r in out.steps]
    steps = [(s, f[out.L[f] == s.label], r) for s, f, r in steps]
    steps = [(s, f, r) for s, f, r in steps if len(f)]
    faces = [f for _, f, _ in steps]
    ptr = np.zeros(len(faces) + 1, dtype=np.int32)
    ptr[1:] = np.cumsum([len(f) for f in faces])
    metrics = RepairMetrics(
        enabled=bool(enabled),
        infeasible_axes_before=[int(d) for d in out.infeasible_before],
        infeasible_axes_after=[int(d) for d in out.infeasible_after],
        steps_inserted=len(faces),
        triangles_relabeled=int((out.L != L0).sum()),
        rounds=int(out.rounds),
        lp_s=float(out.lp_s),
        lp_retries=int(out.lp_retries),
        lp_disagreements=int(out.lp_disagreements),
        opposite_bands=int(out.opposite_bands),
        tube_collars=int(out.tube_collars),
        coplanar_cuts=int(out.coplanar_cuts),
        cleanup_changed=int(out.cleanup_changed),
        turning_point_edits=int(out.turning_point_edits),
        stopped_by_guard=bool(out.stopped_by_guard),
        strict_cuts=bool(out.strict_cuts),
        quick_polycube_flipped=int(flipped[0]),
        quick_polycube_flipped_before=int(flipped[1]),
        quick_polycube_flipped_axes=[int(n) for n in flipped[2]],
        converged=bool(enabled and not out.infeasible_after and report.valid),
        reverted=bool(reverted),
        labeling=report,
    )
    return RepairResult(
        L=np.ascontiguousarray(out.L, dtype=np.int8),
        step_faces=np.concatenate(faces).astype(np.int32) if faces else np.zeros(0, np.int32),
        step_ptr=ptr,
        step_axis=np.array([s.axis for s, _, _ in steps], dtype=np.int8),
        step_label=np.array([s.label for s, _, _ in steps], dtype=np.int8),
        step_height=np.array([s.height for s, _, _ in steps], dtype=np.float64),
        step_round=np.array([r for _, _, r in steps], dtype=np.int32),
        metrics=metrics,
    )


def _in_caller_order(r: RepairResult, order) -> RepairResult:
    """``r`` with its labels and face ids in the caller's face order (``order``: the caller's face of
    every canonical face, :func:`._surface.canonical_faces`)."""
    L = np.empty_like(r.L)
    L[order] = r.L
    return dataclasses.replace(r, L=L, step_faces=order[r.step_faces].astype(np.int32))


def _infeasible_error(surf, Ys, out, order) -> RepairInfeasibleError:
    """RepairInfeasibleError naming the axes, the horizontal charts on ascending loops and the witness
    (face ids in the caller's order)."""
    parts, witness = [], []
    for d in out.infeasible_after:
        w = ascending_loops(Ys, surf.F, out.L, d, ell=surf.ell)
        witness.extend(order[w.horizontal_faces].tolist())
        _, cls = horizontal_classes(surf.F, out.L, d, surf.nV)
        loop_labels = sorted({NAMES[x] for x in out.L[w.horizontal_faces].tolist()})
        parts.append(f"{'XYZ'[d]} ({w.n_loops} ascending loops through {len(w.horizontal_faces)} faces of "
                     f"{loop_labels} charts, first faces {first(order[w.horizontal_faces])})")
    q = quick_polycube(Ys, surf.F, out.L)
    per_axis = flipped_per_axis(Ys, surf.F, out.L, q.P).sum(axis=1).tolist()
    return RepairInfeasibleError(
        f"L stays infeasible after {out.rounds} rounds and {len(out.steps)} steps (its fast polycube folds "
        f"{q.n_flipped} of {len(surf.F)} faces, {per_axis} by X, Y, Z) along "
        f"{', '.join(parts)}. Raise repair.max_rounds, fix the labelling there, or run with repair.enabled = false "
        "to see the unrepaired result.",
        axes=out.infeasible_after,
        witness_faces=witness,
    )


def _check_result(r: RepairResult, nF: int):
    """Strict-mode postconditions: shapes, dtypes and step arrays consistent with L."""
    assert r.L.shape == (nF,) and r.L.dtype == np.int8
    assert r.step_ptr[-1] == len(r.step_faces) and len(r.step_ptr) == len(r.step_axis) + 1
    assert ((r.step_label // 2) != r.step_axis).all(), "a step band must be a wall of its LP axis"
