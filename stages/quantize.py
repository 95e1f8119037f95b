"""Integer plane layout of a polycube tet mesh (Xp, T) with boundary charts (F, L) (algorithm.md §2.4, §6).

Every boundary chart (edge-connected faces of one label) lies on a plane x_axis = c. Per axis, the
distinct chart coordinates p_0 < ... < p_{m-1} (clustered within ``tol``) get integer positions
q_0 <= ... <= q_{m-1} in cell units, and Xp is re-mapped by the monotone piecewise-linear 1-D map
p_k -> q_k of each axis (``np.interp``), then chart vertices are snapped exactly onto their integer.
A separable monotone map keeps every chart planar and axis-orthogonal and needs no re-solve of the
polycube deformation; it can still invert a sliver tet that spans slabs of very different stretch,
so the caller counts inverted tets of the result.

Constraints ("no collapse"): for every tet, the planes just outside its extent along the axis,
a (last plane <= its min) and b (first plane >= its max), must stay >= 1 cell apart: q_b - q_a >= 1.
This keeps every pair of facing planes joined by tets (a thin plate) at least one cell apart and
never flattens a tet, while letting planes of unrelated parts merge (Protais et al. 2022 allow the
same). Naive rounding q = round(p / h) is tried first; if it violates a constraint, the MILP
min sum_k |(q_{k+1} - q_k) - (p_{k+1} - p_k) / h| subject to the constraints is solved with
``scipy.optimize.milp`` (HiGHS).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import Bounds, LinearConstraint, milp

from .mesh import adjacency
from .mesh.errors import InvalidMeshError, QuantizationError, first
from .mesh.labels import axis as label_axis
from .mesh.union_find import classes


@dataclass(frozen=True)
class Charts:
    """Boundary charts: chart id per face, axis per chart, plane coordinate per chart."""

    face_chart: np.ndarray   # (nF,) int32
    chart_axis: np.ndarray   # (nc,) int8
    chart_coord: np.ndarray  # (nc,) float64 mean axis coordinate of the chart's vertices
    chart_spread: np.ndarray  # (nc,) float64 max deviation of a chart vertex from chart_coord


@dataclass(frozen=True)
class AxisLayout:
    planes: np.ndarray       # (m,) float64 distinct plane coordinates (Xp units), increasing
    q: np.ndarray            # (m,) int64 integer plane positions (cell units), non-decreasing
    spans: np.ndarray        # (k, 2) int64 plane pairs (a, b) that must stay >= 1 cell apart
    used_milp: bool
    rounding_violations: int  # constraints that naive rounding broke


def charts(Xp, F, L):
    """Edge-connected same-label face groups of the boundary and their plane coordinates."""
    TT, _ = adjacency.face_adjacency(F)
    same = (TT >= 0) & (L[np.maximum(TT, 0)] == L[:, None])
    f = np.repeat(np.arange(len(F)), 3).reshape(-1, 3)
    nc, face_chart = classes(len(F), np.stack([f[same], TT[same]], axis=1))
    chart_axis = np.zeros(nc, dtype=np.int8)
    chart_axis[face_chart] = label_axis(L)
    corner_chart = np.repeat(face_chart, 3)
    coord = Xp[F.ravel(), chart_axis[corner_chart]]
    count = np.bincount(corner_chart, minlength=nc)
    mean = np.bincount(corner_chart, coord, minlength=nc) / count
    spread = np.zeros(nc)
    np.maximum.at(spread, corner_chart, np.abs(coord - mean[corner_chart]))
    return Charts(face_chart.astype(np.int32), chart_axis, mean, spread)


def require_planar(ch: Charts, tol, *, name="Xp"):
    bad = np.flatnonzero(ch.chart_spread > tol)
    if bad.size:
        raise InvalidMeshError(
            f"{name} is not a polycube of L: {bad.size} charts are not planar within {tol:.3g} "
            f"(first: charts {first(bad)}, spreads {first(np.round(ch.chart_spread[bad], 6))}). "
            "Pass the polycube stage's Xp, or raise plane_tol."
        )


def cluster_planes(coords, tol):
    """Distinct plane values (means of clusters closer than ``tol``) and the plane index of each coord."""
    order = np.argsort(coords, kind="stable")
    s = coords[order]
    new = np.concatenate([[True], np.diff(s) > tol])
    cid_sorted = np.cumsum(new) - 1
    planes = np.bincount(cid_sorted, s) / np.bincount(cid_sorted)
    cid = np.empty(len(coords), dtype=np.int64)
    cid[order] = cid_sorted
    return planes, cid


def tet_spans(x, T, planes, tol):
    """(k, 2) unique plane pairs (a, b): a = last plane <= tet min, b = first plane >= tet max."""
    xt = x[T]
    lo, hi = xt.min(axis=1), xt.max(axis=1)
    a = np.searchsorted(planes, lo + tol, side="right") - 1
    b = np.searchsorted(planes, hi - tol, side="left")
    ok = (a >= 0) & (b < len(planes)) & (b > a)
    return np.unique(np.stack([a[ok], b[ok]], axis=1), axis=0)


def integer_planes(planes, spans, h, *, method="round"):
    """Integer positions of the planes of one axis, never closer than 1 cell across a span."""
    m = len(planes)
    f = planes / h
    q = np.round(f).astype(np.int64)
    violations = int(np.sum(q[spans[:, 1]] - q[spans[:, 0]] < 1)) if len(spans) else 0
    if method == "round" and violations == 0:
        return AxisLayout(planes, q, spans, False, 0)
    q = _milp_planes(f, spans)
    return AxisLayout(planes, q, spans, True, violations)


def _milp_planes(f, spans):
    """MILP: integers q (m) and gap deviations d (m-1); min sum d; d >= |dq - df|; spans >= 1; q monotone."""
    m = len(f)
    if m == 1:
        return np.round(f).astype(np.int64)
    g = m - 1
    k = np.arange(g)
    # rows: (q_{k+1} - q_k) - d_k <= df_k ; (q_{k+1} - q_k) + d_k >= df_k ; q_{k+1} - q_k >= 0
    diff = sp.coo_matrix((np.r_[-np.ones(g), np.ones(g)], (np.r_[k, k], np.r_[k, k + 1])), shape=(g, m))
    eye = sp.identity(g, format="coo")
    df = np.diff(f)
    A_up = sp.hstack([diff, -eye])
    A_lo = sp.hstack([diff, eye])
    A_mono = sp.hstack([diff, sp.coo_matrix((g, g))])
    rows = [LinearConstraint(A_up, -np.inf, df), LinearConstraint(A_lo, df, np.inf), LinearConstraint(A_mono, 0, np.inf)]
    if len(spans):
        s = len(spans)
        r = np.arange(s)
        A_span = sp.coo_matrix((np.r_[-np.ones(s), np.ones(s)], (np.r_[r, r], np.r_[spans[:, 0], spans[:, 1]])), shape=(s, m))
        rows.append(LinearConstraint(sp.hstack([A_span, sp.coo_matrix((s, g))]), 1, np.inf))
    q0 = np.round(f[0])
    lb = np.r_[q0, np.full(m - 1, -np.inf), np.zeros(g)]
    ub = np.r_[q0, np.full(m - 1, np.inf), np.full(g, np.inf)]
    c = np.r_[np.zeros(m), np.ones(g)]
    res = milp(c, constraints=rows, integrality=np.r_[np.ones(m), np.zeros(g)], bounds=Bounds(lb, ub))
    if res.x is None or not res.success:
        raise QuantizationError(f"the plane-quantisation MILP failed: {res.message}. Use a smaller hex size.")
    return np.round(res.x[:m]).astype(np.int64)


@dataclass(frozen=True)
class Layout:
    Xq: np.ndarray              # (nX, 3) float64, integer-plane polycube in cell units
    axes: tuple                 # 3 AxisLayout
    n_planes: int
    used_milp: bool
    rounding_violations: int
    min_span_gap: int           # min over all spans of q_b - q_a (>= 1)
    merged_gaps: int            # consecutive distinct planes mapped to one integer


def layout(Xp, T, F, L, h, *, method="round", tol=1e-6):
    """Quantised polycube Xq (cell units) with every chart on an integer plane; see the module docstring."""
    ch = charts(Xp, F, L)
    require_planar(ch, tol)
    Xq = np.empty_like(Xp)
    axes = []
    for d in range(3):
        sel = np.flatnonzero(ch.chart_axis == d)
        if sel.size < 2:
            raise InvalidMeshError(f"L has {sel.size} charts orthogonal to axis {d}; a polycube needs at least 2.")
        planes, cid = cluster_planes(ch.chart_coord[sel], tol)
        spans = tet_spans(Xp[:, d], T, planes, tol)
        ax = integer_planes(planes, spans, h, method=method)
        Xq[:, d] = np.interp(Xp[:, d], planes, ax.q.astype(np.float64))
        # snap chart vertices exactly onto their integer plane
        chart_q = np.zeros(len(ch.chart_axis))
        chart_q[sel] = ax.q[cid]
        on = ch.chart_axis[ch.face_chart] == d
        Xq[F[on].ravel(), d] = np.repeat(chart_q[ch.face_chart[on]], 3)
        axes.append(ax)
    gaps = [a.q[a.spans[:, 1]] - a.q[a.spans[:, 0]] for a in axes if len(a.spans)]
    min_gap = int(min(g.min() for g in gaps)) if gaps else 0
    return Layout(
        Xq=np.ascontiguousarray(Xq),
        axes=tuple(axes),
        n_planes=int(sum(len(a.planes) for a in axes)),
        used_milp=any(a.used_milp for a in axes),
        rounding_violations=int(sum(a.rounding_violations for a in axes)),
        min_span_gap=min_gap,
        merged_gaps=int(sum(np.sum(np.diff(a.q) == 0) for a in axes)),
    )
