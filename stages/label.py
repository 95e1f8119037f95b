"""Axis labelling of the boundary surface (algorithm.md §2.2): closest axis on the deformed normals, PolyCut
graph-cut smoothing (optional), local cleanup of spikes, islands and charts with too few boundaries.

The labelling is not required to be valid here: opposite-label boundaries, bad corners and infeasible
axes are the repair stage's job; the ``labeling`` metrics group says where it stands.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .mesh import adjacency, checks, labels, strict
from .mesh.errors import InvalidMeshError
from .mesh.graphcut import graphcut_labels
from .mesh.label_cleanup import cleanup as cleanup_labels
from .mesh.simplices import face_normals
from .mesh.validity import LabelingReport, check_labeling

VERSION = 4


@dataclass(frozen=True)
class LabelMetrics:
    method: str
    n_changed_by_graphcut: int    # faces whose label the graph cut changed from the closest axis
    graphcut_converged: bool      # an α-expansion cycle brought no improvement (True for "closest")
    n_changed_by_cleanup: int     # faces whose label the cleanup changed
    mean_fidelity_input: float    # area-weighted mean n·a_L on the input geometry X
    min_fidelity_input: float
    labeling: LabelingReport      # validity figures on the deformed geometry Y


@dataclass(frozen=True)
class LabelResult:
    L: np.ndarray                 # (nF,) int8 labels 0..5 of the boundary faces F
    metrics: LabelMetrics


def label(
    Y,
    F,
    X,
    *,
    method: Literal["closest", "graphcut"] = "graphcut",
    compactness: float = 1.0,
    fidelity: float = 3.0,
    min_chart_area_rel: float = 4.0,
    cleanup: bool = True,
) -> LabelResult:
    """Label every boundary face with one of ±X, ±Y, ±Z.

    Parameters
    ----------
    Y : (nX, 3) float64
        Deformed tet-mesh vertices (output of ``deform``); labels are read off its face normals.
    F : (nF, 3) int32
        Boundary faces into X / Y, outward, closed 2-manifold.
    X : (nX, 3) float64
        Input tet-mesh vertices (only for the input-fidelity metrics).
    method : {"closest", "graphcut"}
        "closest": argmax_l n_f·a_l. "graphcut": the closest-axis labels smoothed by α-expansion of the
        PolyCut energy (fidelity + compactness, :mod:`stages.mesh.graphcut`).
    compactness, fidelity : float
        Weights of the pairwise and data terms of the graph cut (validity-first defaults 1 and 3).
    min_chart_area_rel : float
        Cleanup relabels charts smaller than this × ℓ̄² (ℓ̄ = mean boundary edge length of Y).
    cleanup : bool
        Run the local cleanup (:func:`stages.mesh.label_cleanup.cleanup`).

    Returns
    -------
    LabelResult

    Raises
    ------
    InvalidMeshError
        Y and X differ in shape, or F is not a closed, consistently oriented manifold.

    References
    ----------
    Gregson, Sheffer & Zhang 2011 (closest axis on the deformed shape); Livesu et al. 2013 (PolyCut
    energy); Dumery et al. 2022 (evocube cleanup operators). algorithm.md §2.2, §5.

    Examples
    --------
    >>> from stages.mesh import shapes
    >>> V, F = shapes.box(edge=0.25)
    >>> r = label(V, F, V)
    >>> r.metrics.labeling.charts, r.metrics.labeling.valid
    (6, True)
    """
    if method not in ("closest", "graphcut"):
        raise ValueError(f"method must be one of 'closest', 'graphcut', got {method!r}.")
    Y = checks.as_points(Y, name="Y")
    X = checks.as_points(X, name="X")
    if Y.shape != X.shape:
        raise InvalidMeshError(f"Y must have the shape of X {X.shape}, got {Y.shape}.")
    F = checks.as_simplices(F, 3, len(X), name="F")
    if len(F) == 0:
        raise InvalidMeshError("F has no triangles.")
    checks.require_closed_manifold(F, name="F")
    return _label(Y, F, X, method, float(compactness), float(fidelity), float(min_chart_area_rel), bool(cleanup))


def _label(Y, F, X, method, compactness, fidelity, min_chart_area_rel, do_cleanup):
    TT, _ = adjacency.face_adjacency(F)
    N, _ = face_normals(Y, F)
    L = labels.closest(N)
    n_gc, converged = 0, True
    if method == "graphcut":
        Lg, converged = graphcut_labels(Y, F, L, fidelity=fidelity, compactness=compactness, TT=TT)
        n_gc, L = int((Lg != L).sum()), Lg
    n_clean = 0
    if do_cleanup:
        L, n_clean = cleanup_labels(Y, F, L, min_chart_area_rel=min_chart_area_rel, TT=TT)
    L = np.ascontiguousarray(L, dtype=np.int8)
    if strict.ON:
        checks.as_labels(L, len(F), name="L")
    report = check_labeling(Y, F, L)
    NX, AX = face_normals(X, F)
    fid = labels.fidelity(NX, L)
    return LabelResult(
        L=L,
        metrics=LabelMetrics(
            method=method,
            n_changed_by_graphcut=n_gc,
            graphcut_converged=bool(converged),
            n_changed_by_cleanup=int(n_clean),
            mean_fidelity_input=float((fid * AX).sum() / max(AX.sum(), 1e-300)),
            min_fidelity_input=float(fid[AX > 0].min()) if (AX > 0).any() else 0.0,
            labeling=report,
        ),
    )
