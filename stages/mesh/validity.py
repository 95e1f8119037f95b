"""Validity of a polycube labelling L on a closed triangle surface (V, F): criteria V1–V4 (algorithm.md §5.2).

* V1: every chart has at least 4 boundaries (boundaries, not neighbour charts).
* V2: no boundary between opposite labels.
* V3s: every corner has exactly 3 boundaries, one per axis (strict rule).
* V3r: relaxed corner rule of validity-first (``Corner::compute_validity`` without allowing opposite-label
  boundaries): valid if the per-axis counts are all 0, or 2 of a single axis; invalid if a single axis
  remains; otherwise valid iff the counts mod 2 are (0,0,0) or (1,1,1).
* V4: monotone boundaries (no turning points, :mod:`turning_points`).

``valid = V1 ∧ V2 ∧ V3s`` and ``valid_relaxed = V1 ∧ V2 ∧ V3r``; V4 is reported as ``monotone``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import checks, labels
from .labeling_graph import LabelingGraph, labeling_graph
from .simplices import face_normals
from .turning_points import turning_points

MIN_CHART_BOUNDARIES = 4


@dataclass(frozen=True)
class LabelingReport:
    """Scalar validity figures of a labelling (JSON scalars; embedded as metrics group ``labeling``)."""

    charts: int
    boundaries: int
    corners: int
    invalid_charts: int            # V1: charts with fewer than 4 boundaries
    invalid_boundaries: int        # V2: boundaries between opposite labels
    invalid_corners: int           # V3s: corners breaking the strict rule
    invalid_corners_relaxed: int   # V3r
    turning_points: int            # V4
    valid: bool                    # V1 and V2 and V3s
    valid_relaxed: bool            # V1 and V2 and V3r
    monotone: bool                 # no turning points
    min_fidelity: float            # min over faces of n_f . a_L (on the given V)
    mean_fidelity: float           # area-weighted mean of n_f . a_L


@dataclass(frozen=True)
class LabelingDetails:
    """Per-element details for editors (all int32 arrays, ascending)."""

    invalid_charts: np.ndarray             # chart ids (V1)
    invalid_boundaries: np.ndarray         # boundary ids (V2)
    invalid_corners: np.ndarray            # vertex ids (V3s)
    invalid_corners_relaxed: np.ndarray    # vertex ids (V3r)
    turning_points: np.ndarray             # vertex ids (V4), one per turning point
    turning_point_boundaries: np.ndarray   # boundary of each turning point
    graph: LabelingGraph

    def to_json(self) -> dict:
        """Plain lists for ``labeling_report.json``."""
        g = self.graph
        return {
            "invalid_charts": self.invalid_charts.tolist(),
            "invalid_chart_labels": [labels.NAMES[x] for x in g.chart_label[self.invalid_charts]],
            "invalid_chart_boundaries": g.chart_boundaries[self.invalid_charts].tolist(),
            "invalid_boundaries": self.invalid_boundaries.tolist(),
            "invalid_boundary_charts": g.boundary_charts[self.invalid_boundaries].tolist(),
            "invalid_corners": self.invalid_corners.tolist(),
            "invalid_corners_relaxed": self.invalid_corners_relaxed.tolist(),
            "turning_points": self.turning_points.tolist(),
            "turning_point_boundaries": self.turning_point_boundaries.tolist(),
        }


def strict_corner_ok(axis_counts, opposite):
    """V3s per corner: exactly one boundary of each axis and none between opposite labels."""
    return (axis_counts == 1).all(axis=1) & (opposite == 0)


def relaxed_corner_ok(axis_counts, opposite):
    """V3r per corner (validity-first rule, opposite-label boundaries not allowed)."""
    c = np.asarray(axis_counts)
    nonzero = (c > 0).sum(axis=1)
    none_left = nonzero == 0
    on_boundary = (nonzero == 1) & (c.max(axis=1) == 2)
    single_axis = nonzero == 1
    parity = c % 2
    matched = (parity == 0).all(axis=1) | (parity == 1).all(axis=1)
    ok = none_left | on_boundary | (~single_axis & matched)
    return ok & (np.asarray(opposite) == 0)


def labeling_report(V, F, L, *, graph: LabelingGraph | None = None):
    """Validity figures and per-element details of labelling ``L``.

    Parameters
    ----------
    V : (nV, 3) float64
        Geometry on which directions (turning points) and fidelity are measured.
    F : (nF, 3) int32
        Closed, outward, manifold triangles.
    L : (nF,) int8
        Labels 0..5.
    graph : LabelingGraph, optional
        Reuse an already built graph of (V, F, L).

    Returns
    -------
    report : LabelingReport
    details : LabelingDetails

    Examples
    --------
    >>> V = np.array([[0,0,0],[1,0,0],[0,1,0],[0,0,1]], float)
    >>> F = np.array([[0,2,1],[0,1,3],[0,3,2],[1,2,3]], np.int32)
    >>> r, d = labeling_report(V, F, np.array([5, 3, 1, 0], np.int8))
    >>> r.valid, r.invalid_charts, r.invalid_boundaries
    (False, 4, 1)
    """
    V, F = checks.as_surface(V, F)
    L = checks.as_labels(L, len(F))
    g = labeling_graph(V, F, L) if graph is None else graph

    bad_charts = np.flatnonzero(g.chart_boundaries < MIN_CHART_BOUNDARIES).astype(np.int32)
    bad_bounds = np.flatnonzero(g.boundary_axis < 0).astype(np.int32)
    strict = strict_corner_ok(g.corner_axis_counts, g.corner_opposite)
    relaxed = relaxed_corner_ok(g.corner_axis_counts, g.corner_opposite)
    tp, tp_chain, _ = turning_points(V[g.boundary_vertices], g.boundary_ptr, g.boundary_axis, g.boundary_closed)
    tp_vertices = g.boundary_vertices[tp].astype(np.int32)

    N, A = face_normals(V, F)
    fid = labels.fidelity(N, L)
    used = A > 0
    min_fid = float(fid[used].min()) if used.any() else 0.0
    mean_fid = float((fid * A).sum() / A.sum()) if A.sum() > 0 else 0.0

    v1, v2 = bad_charts.size == 0, bad_bounds.size == 0
    report = LabelingReport(
        charts=g.n_charts,
        boundaries=g.n_boundaries,
        corners=g.n_corners,
        invalid_charts=int(bad_charts.size),
        invalid_boundaries=int(bad_bounds.size),
        invalid_corners=int((~strict).sum()),
        invalid_corners_relaxed=int((~relaxed).sum()),
        turning_points=int(tp.size),
        valid=bool(v1 and v2 and strict.all()),
        valid_relaxed=bool(v1 and v2 and relaxed.all()),
        monotone=bool(tp.size == 0),
        min_fidelity=min_fid,
        mean_fidelity=mean_fid,
    )
    details = LabelingDetails(
        invalid_charts=bad_charts,
        invalid_boundaries=bad_bounds,
        invalid_corners=g.corners[~strict],
        invalid_corners_relaxed=g.corners[~relaxed],
        turning_points=tp_vertices,
        turning_point_boundaries=tp_chain.astype(np.int32),
        graph=g,
    )
    return report, details


def check_labeling(V, F, L, *, graph: LabelingGraph | None = None) -> LabelingReport:
    """Scalar validity figures of labelling ``L`` on (V, F); see :func:`labeling_report`."""
    return labeling_report(V, F, L, graph=graph)[0]


def invalidity(report: LabelingReport) -> int:
    """Number of V1–V3s violations (the quantity the local editors must never increase)."""
    return report.invalid_charts + report.invalid_boundaries + report.invalid_corners
