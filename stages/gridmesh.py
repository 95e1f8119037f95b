"""Grid-based hex mesh of a closed volume: the fallback when no fold-free polycube of the labels is found.

Cells of a regular grid whose centres lie inside the surface are kept, then made *well-composed*
(every 2x2x2 block of cells has face-connected filled and empty parts, so the cell set's boundary is a
2-manifold) by removing or filling cells, whichever changes less volume; each boundary point of the
cell set goes along its normal onto the surface, and one padding hex per boundary quad joins it to an
inner copy under the surface. The postprocess stage then releases folds, untangles and smooths as it
does for a polycube mesh. Interior hexes are exact cubes, so only the padding layer and its neighbours
are distorted; sharp features that are not grid-aligned are rounded, and parts thinner than a cell are
lost.

References: Schneiders 1996 (grid-based hex meshing); Mitchell & Tautges 1995 (pillowing);
Latecki 1997 (well-composed sets).
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np

from .mesh import checks
from .mesh.errors import StageFailedError
from .mesh.hex_quality import HEX_CORNERS, scaled_jacobian
from .mesh.hexmesh import boundary_quads, point_normals
from .mesh.simplices import face_normals, mean_edge_length, tet_volumes

VERSION = 8


@dataclass(frozen=True)
class GridMetrics:
    size: float                  # cell edge h
    n_cells: int                 # grid cells kept (before padding)
    n_removed_for_manifold: int  # cells removed to make the cell set well-composed
    n_added_for_manifold: int    # cells filled to make it well-composed (``fill_cells``)
    n_padding: int               # padding hexes (one per boundary quad of the cell set)
    n_hex: int
    min_sj: float                # 8-corner scaled Jacobian of the raw hexes
    mean_sj: float
    n_inverted: int


@dataclass(frozen=True)
class GridResult:
    P: np.ndarray                # (nP, 3) float64 hex points (boundary points on the surface)
    H: np.ndarray                # (nH, 8) int32 hexes, VTK order
    metrics: GridMetrics


def gridmesh(X, T, F, *, size: float = 0.0, target_count: int = 0, min_count: int = 0,
             count_factor: float = 3.0, depth: float = 0.0, layer: float = 0.3, fill_cells: bool = True,
             max_cells: int = 20_000_000) -> GridResult:
    """All-hex mesh of the volume bounded by F from a regular grid plus one padding layer.

    Parameters
    ----------
    X : (nX, 3) float64 tet vertices; T : (nT, 4) int32 tets; F : (nF, 3) int32 boundary faces, outward.
    size : float
        Cell edge h (used when > 0).
    target_count : int
        Approximate number of hexes N, the padding layer's included, when ``size`` is 0: h solves
        vol / h^3 + 1.5 area / h^2 = N (the staircase boundary has about 1.5 x the area of a surface
        whose normals point every way, and each of its quads gets a padding hex); with neither, h = the
        mean boundary edge length (as the voxelize stage does for a polycube).
    min_count : int
        With neither ``size`` nor ``target_count``, h is made smaller where the mean boundary edge
        length gives fewer than this many grid cells, vol / h^3 (the padding layer comes on top), as
        voxelize's ``min_count`` counts the polycube's cells (which a run passes on when the grid mesher
        sets none of the three); 0: the edge length. Counted with the padding, as until 2026-12-23, the
        same count gave a grid mesh half the cells of a polycube mesh, nine tenths of its hexes in the
        padding layer and the layer under it, and a mean SJ of 0.87-0.88 (see the README).
    count_factor : float
        With neither ``size`` nor ``target_count``, the grid has this many times the cells of the
        size that the mean edge length and ``min_count`` give (h divided by its cube root): a grid mesh
        puts 35-50 % of its hexes in the padding layer, where a polycube mesh of the same cells puts
        21-35 %, and the grid's staircase rounds the sharp features that no grid plane follows by up to
        about 0.8 h. With the polycube's count (1), five bench models stayed at means of 0.87-0.89;
        with twice it (2, until 2026-12-24) hexme_i05o_m5 still had 0.894. The grid route on the
        bench's tets, twice -> three -> four times (min / mean SJ / Hausdorff): i05o 0.500 / 0.894 /
        0.98 % -> 0.500 / 0.905 / 0.97 % -> 0.475 / 0.908 / 0.95 %, hexme_i04o_m4 0.394 / 0.905 / 1.54 %
        -> 0.502 / 0.915 / 1.50 % -> 0.323 / 0.923 / 0.98 %; four times meets every target on every
        grid mesh of the bench but hexme_n10o's, where three hexes stay inverted after 631 s of
        postprocess and the fallback's finer grid then runs for more than 15 minutes, so three (see the
        README). 1: the polycube's count.
    depth : float
        A cell is kept when its centre is at least ``depth`` x h inside the surface (0: inside).
    layer : float
        Minimum thickness of the padding layer along the normal, relative to h.
    fill_cells : bool
        Make the cell set well-composed by filling cells too, where that changes less volume than
        removing them (:func:`well_composed` with each cell's share inside the surface). Removing only,
        as until 2026-12-23, cut off parts joined to the rest by an edge of cells: the grid mesh of
        cinolib_bunny kept a Hausdorff distance of 3.2 % (a bump 1.3 cells from its hexes), 1.5 % with
        this; hexme_i05o_m5 1.7 % -> 1.3 %; see the README.
    max_cells : int
        Limit on the candidate cells of the bounding box (memory guard).

    Returns
    -------
    GridResult

    Raises
    ------
    StageFailedError
        No cell fits inside (h too large for the volume) or the grid exceeds ``max_cells``.
    """
    import igl

    X = checks.as_points(X, name="X")
    T = checks.as_simplices(T, 4, len(X), name="T")
    F = checks.as_simplices(F, 3, len(X), name="F")

    if size > 0:
        h = float(size)
    elif target_count > 0:
        h = _cell_size_for(target_count, tet_volumes(X, T).sum(), face_normals(X, F)[1].sum())
    else:
        h = mean_edge_length(X, F)
        if min_count > 0:
            h = min(h, (tet_volumes(X, T).sum() / min_count) ** (1.0 / 3.0))
        h /= count_factor ** (1.0 / 3.0)
    lo, hi = X[F].reshape(-1, 3).min(axis=0), X[F].reshape(-1, 3).max(axis=0)
    n = np.ceil((hi - lo) / h).astype(np.int64) + 1
    if np.prod(n) > max_cells:
        raise StageFailedError(f"the grid of cell size {h:.4g} has {int(np.prod(n))} cells, over "
                               f"max_cells = {max_cells}.")
    # centred: a lattice through the bbox corner puts the axis-aligned faces there exactly on lattice
    # planes, and the points on them cannot move to the features (hexme_i02o_m2, i04, i10: 2-21 hexes
    # stay inverted, none with the centred lattice)
    origin = 0.5 * (lo + hi) - 0.5 * h * n
    F64 = F.astype(np.int64)
    index = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), axis=-1).reshape(-1, 3)
    centres = origin + h * (index + 0.5)
    sd, _, _, _ = igl.signed_distance(centres, X, F64, sign_type=igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER)
    start = (sd <= -depth * h).reshape(tuple(n))
    inside = _shares_inside(centres, sd, h, X, F64) if fill_cells else None
    cells = well_composed(start, inside=None if inside is None else inside.reshape(tuple(n)))
    n_added, n_removed = int((cells & ~start).sum()), int((start & ~cells).sum())
    if not cells.any():
        raise StageFailedError(f"no grid cell of size {h:.4g} fits inside the surface; lower the size.")
    P, H = cell_hexes(cells, origin, h)
    Q, _ = boundary_quads(H)
    on = np.unique(Q.ravel())
    S, N = _surface_points(P, Q, on, X, F64, max_distance=2.0 * h)
    # padding layer: the boundary points go onto the surface, their inner copies at least
    # ``layer`` x h under it along the normal (staircase points outside the surface included)
    below = np.einsum("ij,ij->i", S - P[on], N)
    inner = np.where((below < layer * h)[:, None], S - layer * h * N, P[on])
    P[on] = inner
    outer = np.full(len(P), -1, dtype=np.int64)
    outer[on] = len(P) + np.arange(len(on))
    pad = np.concatenate([Q, outer[Q]], axis=1).astype(np.int32)
    P = np.vstack([P, S])
    H = np.vstack([H, pad])
    sj = scaled_jacobian(P, H)
    metrics = GridMetrics(size=h, n_cells=int(cells.sum()),
                          n_removed_for_manifold=n_removed, n_added_for_manifold=n_added,
                          n_padding=len(pad), n_hex=len(H), min_sj=float(sj.min()), mean_sj=float(sj.mean()),
                          n_inverted=int((sj <= 0).sum()))
    return GridResult(P=P, H=H, metrics=metrics)


#: staircase boundary area over the surface's: the mean of |n_x| + |n_y| + |n_z| over directions
STAIRCASE_AREA = 1.5


def _cell_size_for(count, volume, area) -> float:
    """The cell edge h for which ``volume`` / h^3 cells and :data:`STAIRCASE_AREA` ``area`` / h^2 padding
    hexes make ``count`` hexes (the positive root in 1/h)."""
    roots = np.roots([float(volume), STAIRCASE_AREA * float(area), 0.0, -float(count)])
    inv_h = max(r.real for r in roots if abs(r.imag) < 1e-9 * max(abs(r), 1.0) and r.real > 0)
    return 1.0 / float(inv_h)


#: samples per cell edge for a cell's share inside the surface (27 points)
SHARE_SAMPLES = 3


def _shares_inside(centres, sd, h, X, F64):
    """Each cell's share of volume inside the surface (cells of edge ``h`` at ``centres``, whose centres
    are at signed distance ``sd``): 1 or 0 for the cells the surface does not cross, else the share of
    :data:`SHARE_SAMPLES` ^ 3 points of the cell inside (fast winding number)."""
    import igl

    share = (sd <= 0).astype(np.float64)
    cut = np.flatnonzero(np.abs(sd) < 0.5 * np.sqrt(3.0) * h)  # within half a cell diagonal
    sub = ((np.arange(SHARE_SAMPLES) + 0.5) / SHARE_SAMPLES - 0.5) * h
    offsets = np.stack(np.meshgrid(sub, sub, sub, indexing="ij"), axis=-1).reshape(-1, 3)
    points = (centres[cut, None, :] + offsets[None]).reshape(-1, 3)
    d, _, _, _ = igl.signed_distance(points, X, F64, sign_type=igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER)
    share[cut] = (d.reshape(len(cut), -1) <= 0).mean(axis=1)
    return share


def _surface_points(P, Q, on, X, F64, *, max_distance):
    """Where the lines through the boundary points ``on`` of the quad surface (P, Q) along their normals
    first meet the surface (X, F64), forwards or backwards; the closest surface point where neither ray
    meets it within ``max_distance``.

    Moving along the normal keeps every quad at the point facing the same way (a closest point can lie
    in the plane of one of the quads, at convex edges of the staircase: a flat hex)."""
    import igl

    O, N = P[on], point_normals(P, Q, len(P))[on]
    tree = igl.AABB()
    tree.init(X, F64)
    _, _, C = tree.squared_distance(X, F64, O)  # the closest points, from the same tree as the rays
    best = np.full(len(on), np.inf)
    for sign in (1.0, -1.0):
        face, t, _ = tree.intersect_ray_first(X, F64, O, sign * N)
        hit = (face >= 0) & (t >= 0) & (t <= max_distance) & (t < best)
        C[hit] = O[hit] + sign * t[hit, None] * N[hit]
        best[hit] = t[hit]
    return C, N


def cell_hexes(cells, origin, h):
    """Points and VTK hexes of the True cells of a boolean grid (cell (i, j, k) spans origin + h [i, i+1] x ...)."""
    idx = np.argwhere(cells)
    shape = np.array(cells.shape) + 1
    corner_ids = np.ravel_multi_index((idx[:, None, :] + HEX_CORNERS[None]).reshape(-1, 3).T, shape).reshape(-1, 8)
    used, H = np.unique(corner_ids, return_inverse=True)
    P = origin + h * np.stack(np.unravel_index(used, shape), axis=1).astype(np.float64)
    return P, H.reshape(-1, 8).astype(np.int32)


def _block_fixes():
    """Per 8-bit 2x2x2 block configuration: the fewest filled cells to remove so the filled and the empty
    cells are each face-connected in the block (bit b = cell (b >> 2 & 1, b >> 1 & 1, b & 1))."""
    adjacent = [[a ^ (1 << s) for s in range(3)] for a in range(8)]

    def connected(mask):
        members = [b for b in range(8) if mask >> b & 1]
        if not members:
            return True
        seen, stack = {members[0]}, [members[0]]
        while stack:
            for nb in adjacent[stack.pop()]:
                if mask >> nb & 1 and nb not in seen:
                    seen.add(nb)
                    stack.append(nb)
        return len(seen) == len(members)

    ok = np.array([connected(m) and connected(255 ^ m) for m in range(256)])
    removal = np.zeros(256, dtype=np.int64)
    by_size = sorted(range(256), key=lambda r: (bin(r).count("1"), r))
    for m in np.flatnonzero(~ok):
        removal[m] = next(r for r in by_size if r & m == r and ok[m & ~r])
    return ok, removal


_BLOCK_OK, _BLOCK_REMOVAL = _block_fixes()


#: passes of :func:`well_composed` that may fill cells; removal alone, which only shrinks the set, ends
#: what they leave (a block filled by one pass can be broken by its neighbour's fix)
FILL_PASSES = 20


def well_composed(cells, max_passes: int = 50, inside=None):
    """Copy of the boolean cell grid changed until every 2x2x2 block is well-composed (its filled and
    its empty cells each face-connected): then the boundary of the cell set is a 2-manifold (no two
    cells sharing only an edge or a vertex).

    Without ``inside``, cells are removed only, so the set stays inside its start. With ``inside`` (each
    cell's share of volume inside the shape, the grid's shape), a broken block is mended by removing
    its fewest filled cells or by filling its fewest empty ones, whichever changes less volume (the
    removed cells' shares against the filled cells' shares outside; a tie removes), for the first
    :data:`FILL_PASSES` passes, then by removal only for up to ``max_passes`` more."""
    c = np.pad(np.asarray(cells, dtype=bool), 1)
    share = None if inside is None else np.pad(np.asarray(inside, dtype=np.float64), 1)
    offsets = list(product((0, 1), repeat=3))

    def blocks(grid, b):  # the grid's values at corner b of every block
        i, j, k = offsets[b]
        m = grid.shape
        return grid[i:m[0] - 1 + i, j:m[1] - 1 + j, k:m[2] - 1 + k]

    fill_passes = 0 if share is None else FILL_PASSES
    for p in range(fill_passes + max_passes):
        code = np.zeros(tuple(k - 1 for k in c.shape), dtype=np.int64)
        for b in range(8):
            code |= blocks(c, b).astype(np.int64) << b
        bad = ~_BLOCK_OK[code]
        if not bad.any():
            return c[1:-1, 1:-1, 1:-1].copy()
        rem = _BLOCK_REMOVAL[code] * bad
        if p < fill_passes:
            fill = _BLOCK_REMOVAL[255 ^ code] * bad  # the block's empty cells are the complement's filled
            lost = sum((rem >> b & 1) * blocks(share, b) for b in range(8))
            gained = sum((fill >> b & 1) * (1.0 - blocks(share, b)) for b in range(8))
            filling = gained < lost
            rem[filling] = 0
            fill[~filling] = 0
            for b in range(8):
                blocks(c, b)[(fill >> b & 1).astype(bool)] = True
        for b in range(8):
            blocks(c, b)[(rem >> b & 1).astype(bool)] = False
    raise StageFailedError(f"the grid cells are not well-composed after {fill_passes + max_passes} passes.")
