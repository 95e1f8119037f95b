"""Voxelisation of a polycube tet mesh (Xp, T) with labelled boundary (F, L) into lattice hexes (algorithm.md §2.4).

Steps: hex size h → integer plane layout Xq (stages/quantize.py: rounding, MILP when rounding collapses
a gap, monotone piecewise-linear re-map per axis) → unit cells whose centre lies in a tet of Xq (libigl
AABB + ``in_element``) → hexes from their 8 lattice corners (VTK order) → each lattice point located in
a tet with barycentric coordinates for the map back.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from . import quantize
from .mesh import checks
from .mesh.errors import StageFailedError, first
from .mesh.hex_quality import HEX_CORNERS
from .mesh.simplices import mean_edge_length, tet_volumes

VERSION = 2

#: a lattice point is located by a query moved this far (cell units) towards the centre of one of its
#: cells, which lies strictly inside the polycube; its barycentric coordinates are then taken exactly.
_NUDGE = 1e-7


@dataclass(frozen=True)
class VoxelizeMetrics:
    n_hex: int
    n_points: int
    h: float                    # hex size in Xp units
    n_planes: int               # distinct chart planes over the 3 axes
    quantization_method: str    # "round" or "milp" (the MILP ran because rounding collapsed a gap, or by request)
    rounding_violations: int    # plane pairs naive rounding brought closer than 1 cell
    min_plane_gap: int          # cells, min over plane pairs joined by a tet (>= 1)
    merged_plane_gaps: int      # consecutive distinct planes put on the same integer
    inverted_tets: int          # tets of Xq with volume <= 0 after the piecewise-linear re-map
    overlaps: int               # cells covered twice (tet volume of Xq minus inside cell count); 0 or the stage fails
    min_point_bary: float       # min barycentric coordinate of a lattice point in its tet (>= -1e-9)


@dataclass(frozen=True)
class VoxelizeResult:
    Xq: np.ndarray              # (nX, 3) float64 quantised polycube in cell units (chart planes on integers)
    points: np.ndarray          # (nP, 3) int32 lattice points
    point_tet: np.ndarray       # (nP,) int32 tet of T containing each point
    point_bary: np.ndarray      # (nP, 4) float64 barycentric coordinates in that tet
    H: np.ndarray               # (nH, 8) int32 hexes into points, VTK order
    metrics: VoxelizeMetrics


def voxelize(
    Xp,
    T,
    F,
    L,
    *,
    size: float = 0.0,
    target_count: int = 0,
    min_count: int = 5000,
    quantization: Literal["round", "milp"] = "round",
    plane_tol: float = 1e-6,
    max_cells: int = 50_000_000,
) -> VoxelizeResult:
    """Unit-cell hexes inside the integer-plane version of polycube ``Xp``.

    Parameters
    ----------
    Xp : (nX, 3) float64
        Polycube positions (every chart of L planar and orthogonal to its axis).
    T : (nT, 4) int32
        Positive tets.
    F : (nF, 3) int32
        Boundary faces, outward.
    L : (nF,) int8
        Labels 0..5 of F.
    size : float
        Hex size h in Xp units (used when > 0).
    target_count : int
        Approximate number of hexes N when ``size`` is 0: h = (vol(Xp) / N)^(1/3).
    min_count : int
        With neither ``size`` nor ``target_count``, h is the mean boundary edge length of Xp, or smaller
        where that gives fewer than about this many hexes (before padding): h = min(edge,
        (vol(Xp) / min_count)^(1/3)); 0: the edge length. A mesh of a few hundred hexes cannot follow a
        model's curves and features, and its padding layer is most of it (bench models meshed from
        their cached polycubes at 5 000 instead of 700-2 300 hexes: mean SJ hexme_s16o_torus 0.805 ->
        0.912, i01o 0.879 -> 0.916, i11o 0.866 -> 0.914, i25o 0.889 -> 0.939, cinolib_cubespikes
        0.931 -> 0.953; Hausdorff i03o 2.5 % -> 1.0 %, i11o 2.3 % -> 0.8 %, s16o 1.9 % -> 0.4 %;
        min SJ i03o 0.374 -> 0.410, i11o 0.325 -> 0.417, but s16o 0.668 -> 0.558, i25o 0.531 -> 0.485,
        cubespikes 0.652 -> 0.624).
    quantization : {'round', 'milp'}
        'round': round plane coordinates to the nearest integer and solve the MILP only if rounding
        brings two planes joined by a tet closer than 1 cell (reported in ``quantization_method``);
        'milp': always solve the MILP.
    plane_tol : float
        Relative to the mean boundary edge length of Xp: charts must be planar within it, and planes
        closer than it are one plane.
    max_cells : int
        Limit on the candidate cells of the bounding box (memory guard).

    Returns
    -------
    VoxelizeResult

    Raises
    ------
    InvalidMeshError
        Xp is not a polycube of L (non-planar charts) or an axis has fewer than 2 charts.
    QuantizationError
        The MILP found no integer layout.
    StageFailedError
        The polycube overlaps itself globally, or a lattice point could not be located.

    Notes
    -----
    With neither ``size`` nor ``target_count`` given, h = the mean boundary edge length of Xp (the
    polycube is close to isometric, so hexes are about as large as the input's triangles; §7 default),
    made smaller for ``min_count``.
    """
    if quantization not in ("round", "milp"):
        raise ValueError(f"quantization must be one of 'round', 'milp', got {quantization!r}.")
    Xp = checks.as_points(Xp, name="Xp")
    T = checks.as_simplices(T, 4, len(Xp), name="T")
    F = checks.as_simplices(F, 3, len(Xp), name="F")
    L = checks.as_labels(L, len(F), name="L")
    checks.require_positive_tets(Xp, T, name="Xp")
    ell = mean_edge_length(Xp, F)
    vol = float(tet_volumes(Xp, T).sum())
    if size > 0:
        h = float(size)
    elif target_count > 0:
        h = (vol / target_count) ** (1.0 / 3.0)
    else:
        h = min(ell, (vol / min_count) ** (1.0 / 3.0)) if min_count > 0 else ell
    lay = quantize.layout(Xp, T, F, L, h, method=quantization, tol=plane_tol * ell)
    return _voxelize(lay, T, h, quantization, max_cells)


def _voxelize(lay, T, h, quantization, max_cells):
    import igl

    Xq = lay.Xq
    T64 = T.astype(np.int64)
    volq = tet_volumes(Xq, T)
    tree = igl.AABB()
    tree.init(Xq, T64)

    lo = np.floor(Xq.min(axis=0)).astype(np.int64)
    hi = np.ceil(Xq.max(axis=0)).astype(np.int64)
    shape = hi - lo
    if int(np.prod(shape)) > max_cells:
        raise StageFailedError(
            f"voxelize would test {int(np.prod(shape))} cells (> max_cells={max_cells}). Use a larger size."
        )
    grid = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1).reshape(-1, 3) + lo
    centre_tet = igl.in_element(Xq, T64, grid + 0.5, tree)
    cells = grid[centre_tet >= 0]
    if len(cells) == 0:
        raise StageFailedError("voxelize found no cell inside the polycube. Use a smaller size.")

    overlap = float(volq.sum()) - len(cells)
    if overlap > 0.5 or overlap < -0.5:
        raise StageFailedError(
            f"Xq overlaps itself globally (or misses cells): its tets hold {volq.sum():.3f} cells of volume "
            f"but {len(cells)} cell centres are inside. Vertices of overlapping sheets would be merged; the "
            "polycube must be globally injective (multi-sheet extraction is not implemented)."
        )

    corners = (cells[:, None, :] + HEX_CORNERS[None]).reshape(-1, 3)
    points, first_idx, inverse = np.unique(corners, axis=0, return_index=True, return_inverse=True)
    H = inverse.reshape(-1, 8).astype(np.int32)
    towards_centre = 0.5 - HEX_CORNERS[first_idx % 8]          # (±0.5, ±0.5, ±0.5)
    query = points + 2.0 * _NUDGE * towards_centre
    point_tet = igl.in_element(Xq, T64, query, tree)
    lost = np.flatnonzero(point_tet < 0)
    if lost.size:
        raise StageFailedError(
            f"voxelize could not locate {lost.size} lattice points in Xq (first: {first(points[lost])}). "
            "Xq has inverted or degenerate tets there."
        )
    pf = points.astype(np.float64)
    corners_t = Xq[T[point_tet]]
    bary = igl.barycentric_coordinates(pf, *[np.ascontiguousarray(corners_t[:, i]) for i in range(4)])
    min_bary = float(bary.min())
    bary = np.clip(bary, 0.0, None)  # roundoff only: points lie in their closed tet (min_bary reports it)
    bary /= bary.sum(axis=1, keepdims=True)

    metrics = VoxelizeMetrics(
        n_hex=len(H),
        n_points=len(points),
        h=float(h),
        n_planes=lay.n_planes,
        quantization_method="milp" if lay.used_milp else "round",
        rounding_violations=lay.rounding_violations,
        min_plane_gap=lay.min_span_gap,
        merged_plane_gaps=lay.merged_gaps,
        inverted_tets=int(np.sum(volq <= 0)),
        overlaps=int(round(max(overlap, 0.0))),
        min_point_bary=min_bary,
    )
    return VoxelizeResult(
        Xq=Xq,
        points=np.ascontiguousarray(points, dtype=np.int32),
        point_tet=point_tet.astype(np.int32),
        point_bary=np.ascontiguousarray(bary),
        H=np.ascontiguousarray(H),
        metrics=metrics,
    )
