"""Procedural closed triangle surfaces for tests and for the built-in default model.

Every builder returns ``(V, F)`` with

* ``V`` -- ``float64`` array of shape ``(n, 3)``, C-contiguous, no duplicate or
  unreferenced vertices;
* ``F`` -- ``int32`` array of shape ``(m, 3)``; the surface is closed and
  edge-manifold (every undirected edge in exactly two triangles), consistently
  oriented (every directed edge exactly once) with outward normals (positive
  signed volume) and without degenerate triangles.

The keyword ``edge`` is the target edge length in model units: grid spacings are
``<= edge``, the longest edges are quad diagonals (``<= ~1.65 * edge``) and the
mean edge length is about ``1.1 * edge``.

Most axis-aligned test solids (boxes, L-block, staircase, ramped square ring,
tray, cuboid screw, bump box, default bracket) are produced by one *column*
builder: the xy-plane is cut into a rectilinear lattice (all feature lines of the
shape plus uniform refinement to spacing ``<= edge``) and every lattice cell holds
a few disjoint z-intervals ``[bottom, top]`` whose end points are linear (or
smooth) functions of x, y.  Interval ends become top/bottom quads; vertical walls
are emitted wherever the occupied z-sets of two neighbouring cells differ and are
triangulated as zipper strips between the vertex columns of the lattice nodes.
The result is conforming by construction, walls lie *exactly* on their lattice
planes (all their vertices share the same float coordinate), flat tops/bottoms
lie exactly on their z planes, and triangles are nearly isotropic.

"Charts" below always means connected components (across shared edges) of the
closest-axis labelling, i.e. each triangle labelled by the signed axis among
±X, ±Y, ±Z that is closest to its normal.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "box",
    "l_block",
    "staircase",
    "square_ring",
    "tray",
    "screw",
    "sphere",
    "torus",
    "rotated",
    "thin_plate",
    "bump_box",
    "nut",
    "nut_available",
    "default_model",
]

_TOL = 1e-9  # z-values closer than this (model units) on one vertex column are merged


# --------------------------------------------------------------------------------------
# generic helpers
# --------------------------------------------------------------------------------------


def _check_edge(edge: float) -> float:
    edge = float(edge)
    if not (edge > 0.0 and math.isfinite(edge)):
        raise ValueError(f"edge must be a positive finite number, got {edge!r}")
    return edge


def _lattice(breaks, edge: float, factors=None) -> np.ndarray:
    """Sorted breakpoints, every interval split uniformly into pieces ``<= edge*factor``."""
    b = np.asarray(breaks, dtype=np.float64)
    if b.ndim != 1 or b.size < 2 or np.any(np.diff(b) <= 0):
        raise ValueError("breakpoints must be strictly increasing")
    if factors is None:
        factors = np.ones(b.size - 1)
    out = [b[:1]]
    for a, c, f in zip(b[:-1], b[1:], factors):
        n = max(1, int(math.ceil((c - a) / (edge * f) - 1e-9)))
        seg = np.linspace(a, c, n + 1)
        seg[0], seg[-1] = a, c
        out.append(seg[1:])
    return np.concatenate(out)


def _finish(V: np.ndarray, F: np.ndarray):
    """Drop unreferenced vertices; return contiguous float64 / int32 arrays."""
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    V = np.ascontiguousarray(np.asarray(V, dtype=np.float64)[used])
    F = np.ascontiguousarray(remap[F].astype(np.int32))
    return V, F


def _ranges(starts: np.ndarray, counts: np.ndarray):
    """Concatenate ``arange(s, s+c)`` for all pairs; also return the group index."""
    counts = np.asarray(counts, dtype=np.int64)
    group = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    local = np.arange(counts.sum()) - np.repeat(first, counts)
    return np.repeat(np.asarray(starts, dtype=np.int64), counts) + local, group, local


# --------------------------------------------------------------------------------------
# the column builder
# --------------------------------------------------------------------------------------


def _column_solid(xb, yb, fn, edge: float, *, xfactors=None, yfactors=None):
    """Closed surface of a solid described by z-intervals over a rectilinear xy lattice.

    Parameters
    ----------
    xb, yb : sequence of float
        Feature breakpoints along x and y (every jump/kink of the description must lie
        on one of these lines).
    fn : callable
        ``fn(X, Y, cx, cy) -> (bot, top)``; ``X, Y`` are the cell corner coordinates
        ``(nc, 4)`` in counter-clockwise order ``(i,j), (i+1,j), (i+1,j+1), (i,j+1)``,
        ``cx, cy`` the cell centres ``(nc,)``.  ``bot``/``top`` have shape ``(nc, 4)``
        or ``(nc, K, 4)``: per cell up to ``K`` disjoint intervals sorted bottom-up,
        NaN for absent intervals.
    edge : float
        Target edge length (lattice spacing and vertical spacing of wall columns).
    """
    xs = _lattice(xb, edge, xfactors)
    ys = _lattice(yb, edge, yfactors)
    nx, ny = len(xs) - 1, len(ys) - 1
    nyn = ny + 1  # nodes per x-line

    I, J = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    I, J = I.ravel(), J.ravel()
    ci = I[:, None] + np.array([0, 1, 1, 0])
    cj = J[:, None] + np.array([0, 0, 1, 1])
    X, Y = xs[ci], ys[cj]
    cx = 0.5 * (xs[I] + xs[I + 1])
    cy = 0.5 * (ys[J] + ys[J + 1])
    bot, top = fn(X, Y, cx, cy)
    bot = np.asarray(bot, dtype=np.float64)
    top = np.asarray(top, dtype=np.float64)
    if bot.ndim == 2:
        bot, top = bot[:, None, :], top[:, None, :]
    nc, K, _ = bot.shape
    valid = ~(np.isnan(bot).any(axis=2) | np.isnan(top).any(axis=2))  # (nc, K)
    if np.any(valid & np.any(top - bot <= _TOL, axis=2)):
        raise ValueError("intervals must have positive height at every cell corner")
    node = ci * nyn + cj  # (nc, 4) node id of each corner

    # ---- vertex columns: key values, merged, then subdivided ---------------------------
    cc, kk = np.nonzero(valid)
    kn = np.concatenate([node[cc].ravel(), node[cc].ravel()])
    kz = np.concatenate([bot[cc, kk].ravel(), top[cc, kk].ravel()])
    order = np.lexsort((kz, kn))
    kn, kz = kn[order], kz[order]
    keep = np.ones(len(kn), dtype=bool)
    keep[1:] = (kn[1:] != kn[:-1]) | (kz[1:] - kz[:-1] > _TOL)
    kn, kz = kn[keep], kz[keep]
    same = kn[1:] == kn[:-1]
    dz = kz[1:] - kz[:-1]
    nsub = np.where(same, np.maximum(1, np.ceil(dz / edge - 1e-9)).astype(np.int64), 1)
    # every key value k is followed by (nsub[k]-1) intermediate levels
    cnt = np.ones(len(kn), dtype=np.int64)
    cnt[:-1] = nsub
    src = np.repeat(np.arange(len(kn)), cnt)
    loc = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    vn = kn[src]
    step = np.zeros(len(kn))
    step[:-1] = np.where(same, dz / nsub, 0.0)
    vz = kz[src] + step[src] * loc
    # exact key values (interpolation only for the intermediate levels)
    vz[loc == 0] = kz
    zmin = float(vz.min())
    scale = float(vz.max() - zmin) + 1.0
    vkey = vn * scale + (vz - zmin)  # strictly increasing

    def lookup(n, z):
        q = n * scale + (z - zmin)
        idx = np.clip(np.searchsorted(vkey, q), 1, len(vkey) - 1)
        left = np.abs(vkey[idx - 1] - q) <= np.abs(vkey[idx] - q)
        idx = np.where(left, idx - 1, idx)
        if np.any((vn[idx] != n) | (np.abs(vz[idx] - z) > 1e-7)):
            raise RuntimeError("column lookup failed")
        return idx

    V = np.column_stack([xs[vn // nyn], ys[vn % nyn], vz])

    # ---- horizontal faces --------------------------------------------------------------
    nodes_v = node[cc]  # (nv, 4)
    tq = lookup(nodes_v, top[cc, kk])
    bq = lookup(nodes_v, bot[cc, kk])
    tris = [
        tq[:, [0, 1, 2]],
        tq[:, [0, 2, 3]],
        bq[:, [0, 2, 1]],
        bq[:, [0, 3, 2]],
    ]

    # ---- walls -------------------------------------------------------------------------
    nanK = np.full((K, 4), np.nan)

    def cell_iv(i, j, ok):
        c = np.where(ok, i * ny + j, 0)
        b = np.where(ok[:, None, None], bot[c], nanK)
        t = np.where(ok[:, None, None], top[c], nanK)
        return b, t

    def pieces(Pb, Pt, Qb, Qt):
        """Parts of P's intervals not covered by Q, one column end. (E,K) -> (E,K,K+1)."""
        inf = np.inf
        Pb = np.where(np.isnan(Pb), inf, Pb)
        Pt = np.where(np.isnan(Pt), inf, Pt)
        Qb = np.where(np.isnan(Qb), inf, Qb)
        Qt = np.where(np.isnan(Qt), inf, Qt)
        E = Pb.shape[0]
        Qt_prev = np.concatenate([np.full((E, 1), -inf), Qt], axis=1)  # j = 0..K
        Qb_next = np.concatenate([Qb, np.full((E, 1), inf)], axis=1)
        lo = np.maximum(Pb[:, :, None], Qt_prev[:, None, :])
        hi = np.minimum(Pt[:, :, None], Qb_next[:, None, :])
        return lo, hi

    walls = []  # (n0, n1, lo0, hi0, lo1, hi1, flip)

    def add_walls(n0, n1, A, B, ca0, ca1, cb0, cb1):
        (Ab, At), (Bb, Bt) = A, B
        for (Pb, Pt, p0, p1), (Qb, Qt, q0, q1), flip in (
            ((Ab, At, ca0, ca1), (Bb, Bt, cb0, cb1), False),
            ((Bb, Bt, cb0, cb1), (Ab, At, ca0, ca1), True),
        ):
            lo0, hi0 = pieces(Pb[:, :, p0], Pt[:, :, p0], Qb[:, :, q0], Qt[:, :, q0])
            lo1, hi1 = pieces(Pb[:, :, p1], Pt[:, :, p1], Qb[:, :, q1], Qt[:, :, q1])
            with np.errstate(invalid="ignore"):
                l0, l1 = hi0 - lo0, hi1 - lo1
            l0 = np.nan_to_num(l0, nan=-np.inf)
            l1 = np.nan_to_num(l1, nan=-np.inf)
            use = (l0 > _TOL) | (l1 > _TOL)
            if np.any(use & ((l0 < -_TOL) | (l1 < -_TOL))):
                raise ValueError("interval boundaries cross inside a lattice edge")
            e, _, _ = np.nonzero(use)
            lo0, hi0, lo1, hi1 = lo0[use], hi0[use], lo1[use], hi1[use]
            hi0 = np.maximum(hi0, lo0)
            hi1 = np.maximum(hi1, lo1)
            walls.append((n0[e], n1[e], lo0, hi0, lo1, hi1, np.full(len(e), flip)))

    # x-edges: nodes (i,j)-(i+1,j); a = cell (i,j-1) (-y side), b = cell (i,j); base normal +y
    ei, ej = np.meshgrid(np.arange(nx), np.arange(ny + 1), indexing="ij")
    ei, ej = ei.ravel(), ej.ravel()
    A = cell_iv(ei, ej - 1, ej >= 1)
    B = cell_iv(ei, ej, ej < ny)
    add_walls(ei * nyn + ej, (ei + 1) * nyn + ej, A, B, 3, 2, 0, 1)
    # y-edges: nodes (i,j)-(i,j+1); a = cell (i,j) (+x side), b = cell (i-1,j); base normal -x
    ei, ej = np.meshgrid(np.arange(nx + 1), np.arange(ny), indexing="ij")
    ei, ej = ei.ravel(), ej.ravel()
    A = cell_iv(ei, ej, ei < nx)
    B = cell_iv(ei - 1, ej, ei >= 1)
    add_walls(ei * nyn + ej, ei * nyn + ej + 1, A, B, 0, 3, 1, 2)

    n0, n1, lo0, hi0, lo1, hi1, flip = (np.concatenate(c) for c in zip(*walls))
    a0, a1 = lookup(n0, lo0), lookup(n0, hi0)
    b0, b1 = lookup(n1, lo1), lookup(n1, hi1)
    la, lb = a1 - a0, b1 - b0  # number of steps on each column

    def params(start, steps, zlo, zhi):
        idx, grp, loc = _ranges(start + 1, steps)  # upper vertex of each step
        rng = (zhi - zlo)[grp]
        s1 = (vz[idx] - zlo[grp]) / np.where(rng > 0, rng, 1.0)
        s0 = (vz[idx - 1] - zlo[grp]) / np.where(rng > 0, rng, 1.0)
        return grp, loc + 1, 0.5 * (s0 + s1)

    ga, ka, sa = params(a0, la, vz[a0], vz[a1])
    gb, kb, sb = params(b0, lb, vz[b0], vz[b1])
    g = np.concatenate([ga, gb])
    key = np.concatenate([sa, sb])
    isb = np.concatenate([np.zeros(len(ga), bool), np.ones(len(gb), bool)])
    k = np.concatenate([ka, kb])
    order = np.lexsort((isb, key, g))
    g, isb, k = g[order], isb[order], k[order]
    # number of B (resp. A) events before each event within its wall
    first = np.searchsorted(g, np.arange(len(n0)))
    cb = np.cumsum(isb) - isb
    ca = np.cumsum(~isb) - (~isb)
    nb_before = cb - cb[first[g]]
    na_before = ca - ca[first[g]]
    tri = np.where(
        isb[:, None],
        np.column_stack([a0[g] + na_before, b0[g] + k, b0[g] + k - 1]),
        np.column_stack([a0[g] + k - 1, a0[g] + k, b0[g] + nb_before]),
    )
    fl = flip[g]
    tri[fl] = tri[fl][:, [0, 2, 1]]
    tris.append(tri)

    return _finish(V, np.concatenate(tris))


# --------------------------------------------------------------------------------------
# axis-aligned solids
# --------------------------------------------------------------------------------------


def box(size=(2.0, 1.0, 0.6), *, edge: float = 0.1):
    """Axis-aligned box with its minimum corner at the origin.

    Parameters
    ----------
    size : (float, float, float)
        Extents along x, y, z.
    edge : float
        Target edge length; every face is a regular grid of right triangles.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 0 (Euler characteristic 2); volume ``sx*sy*sz``;
    closest-axis labelling has 6 charts, 12 chart boundaries and 8 corners
    (it is already a polycube).  1520 triangles (762 vertices) at the defaults.
    """
    edge = _check_edge(edge)
    sx, sy, sz = (float(s) for s in size)
    if min(sx, sy, sz) <= 0:
        raise ValueError("box size must be positive")

    def fn(X, Y, cx, cy):
        return np.zeros_like(X), np.full(X.shape, sz)

    return _column_solid([0.0, sx], [0.0, sy], fn, edge)


def thin_plate(*, size=(1.0, 1.0, 0.05), edge: float = 0.05):
    """Axis-aligned thin plate (a box whose z extent is small), min corner at origin.

    Parameters
    ----------
    size : (float, float, float)
        Extents along x, y, z.
    edge : float
        Target edge length.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 0; volume ``sx*sy*sz``; 6 charts, 12 boundaries,
    8 corners.  With the defaults the thickness equals ``edge`` (one layer of wall
    triangles).  1760 triangles at the defaults.
    """
    return box(size, edge=edge)


def l_block(*, edge: float = 0.1):
    """L-shaped extrusion: the 2x2x1 box ``[0,2]^2 x [0,1]`` minus the quadrant
    ``[1,2] x [1,2] x [0,1]`` (an L-shaped footprint extruded along z).

    Parameters
    ----------
    edge : float
        Target edge length.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 0; volume 3; closest-axis labelling has 8 charts
    (top, bottom and the six walls of the L footprint: -X, -Y, two +X, two +Y),
    18 boundaries, 12 corners; it is already a polycube.  2800 triangles at the
    defaults.
    """
    edge = _check_edge(edge)

    def fn(X, Y, cx, cy):
        inside = ~((cx > 1.0) & (cy > 1.0))
        b = np.where(inside[:, None], 0.0, np.nan) + np.zeros_like(X)
        return b, b + 1.0

    return _column_solid([0.0, 1.0, 2.0], [0.0, 1.0, 2.0], fn, edge)


def staircase(steps: int = 3, *, run: float = 0.5, rise: float = 0.4, width: float = 1.0,
              edge: float = 0.1):
    """Solid axis-aligned staircase climbing along +x.

    Step ``i`` (``i = 0..steps-1``) occupies ``[i*run, (i+1)*run] x [0, width] x
    [0, (i+1)*rise]``.

    Parameters
    ----------
    steps : int
        Number of steps (``steps=1`` is a box).
    run, rise, width : float
        Tread depth (x), step height (z) and staircase width (y).
    edge : float
        Target edge length.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 0; volume ``run*width*rise*steps*(steps+1)/2``;
    closest-axis labelling has ``2*steps + 4`` charts: ``steps`` treads (+Z),
    ``steps`` risers (-X, the first being the front face at x=0), the back (+X),
    the bottom (-Z) and the two staircase-profile sides (±Y).  It is already a
    polycube (10 charts and 1560 triangles at the defaults).
    """
    edge = _check_edge(edge)
    steps = int(steps)
    if steps < 1:
        raise ValueError("steps must be >= 1")

    def fn(X, Y, cx, cy):
        i = np.floor(cx / run).astype(np.int64)
        h = (i + 1) * rise
        return np.zeros_like(X), np.broadcast_to(h[:, None], X.shape).copy()

    xb = [run * i for i in range(steps + 1)]
    return _column_solid(xb, [0.0, width], fn, edge)


def _ring_top(X, Y, cx, cy, outer, hole, height, drop):
    """Top height of the ramped square ring (NaN outside the ring)."""
    w = 0.5 * (outer - hole)
    lo, hi = w, w + hole  # hole is [lo, hi]^2
    mid = w + 0.5 * hole
    L = 4.0 * hole  # ramp length; corners are flat
    s = np.full(X.shape, np.nan)

    def put(mask, val):
        s[mask] = val[mask] if np.ndim(val) else val

    cxb, cyb = cx[:, None] + 0 * X, cy[:, None] + 0 * X
    bottom, top_ = cyb < lo, cyb > hi
    left, right = cxb < lo, cxb > hi
    midx, midy = ~left & ~right, ~bottom & ~top_
    put(bottom & midx & (cxb > mid), X - mid)                         # start of the ramp
    put(bottom & right, 0.5 * hole)
    put(midy & right, 0.5 * hole + (Y - lo))
    put(top_ & right, 1.5 * hole)
    put(top_ & midx, 1.5 * hole + (hi - X))
    put(top_ & left, 2.5 * hole)
    put(midy & left, 2.5 * hole + (hi - Y))
    put(bottom & left, 3.5 * hole)
    put(bottom & midx & (cxb < mid), 3.5 * hole + (X - lo))            # end of the ramp
    return height - drop * s / L


def square_ring(*, outer: float = 3.0, hole: float = 1.0, height: float = 1.2,
                drop: float = 0.3, edge: float = 0.1):
    """Square ring (genus 1) whose top is a descending helical ramp with one step.

    The ring is ``[0,outer]^2 minus the hole [w, w+hole]^2`` (``w = (outer-hole)/2``),
    bottom at z=0.  Walking once counter-clockwise (seen from +z) around the ring,
    starting at the middle of the ``y < w`` side (``x = w + hole/2``), the top
    descends linearly from ``height`` to ``height - drop`` along the four straight
    sides (slope ``drop/(4*hole)``, i.e. 0.075 at the defaults: the ramps still label
    +Z) and is flat over the four ``w x w`` corner squares.  Where the walk returns to
    its start there is one vertical step of height ``drop`` (a plane ``x = w +
    hole/2``, facing -X).  With ``drop=0`` it is a plain square ring.

    Parameters
    ----------
    outer, hole : float
        Side lengths of the outer square and of the centred square hole.
    height : float
        Top height at the start of the ramp.
    drop : float
        Total descent of the ramp = height of the single step (0: plain ring).
    edge : float
        Target edge length.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 1 (Euler characteristic 0); volume
    ``4*w*(w+hole)*(height - drop/2)`` exactly (8.4 at the defaults).
    Closest-axis labelling: 10 charts for ``drop=0`` (top, bottom, 4 outer and
    4 hole walls -- a valid polycube); 11 charts for ``drop>0`` (the step wall is an
    extra -X chart).  The labelling is locally valid, but infeasible in Z: the one
    +Z top chart borders the step on both sides, so the step would need zero
    height (the Sokolov-Ray example).  6778 triangles at the defaults (7040 for
    ``drop=0``).
    """
    edge = _check_edge(edge)
    outer, hole, height, drop = float(outer), float(hole), float(height), float(drop)
    if not (0 < hole < outer) or height <= 0 or not (0 <= drop < height):
        raise ValueError("invalid square_ring dimensions")
    w = 0.5 * (outer - hole)

    def fn(X, Y, cx, cy):
        t = _ring_top(X, Y, cx, cy, outer, hole, height, drop)
        return np.where(np.isnan(t), np.nan, 0.0), t

    br = [0.0, w, w + 0.5 * hole, w + hole, outer]
    return _column_solid(br, [0.0, w, w + hole, outer], fn, edge)


def tray(*, drop: float = 0.3, floor: float = 0.3, outer: float = 3.0, hole: float = 1.0,
         height: float = 1.2, edge: float = 0.1):
    """Genus-0 analogue of :func:`square_ring`: the ramped ring on a closed floor.

    Construction: exactly the ramped square ring of :func:`square_ring` (same
    ``outer``, ``hole``, ``height``, ``drop``), with its central hole filled from
    z=0 up to z=``floor`` -- the through-hole becomes a square blind pocket, the
    bottom is one solid face.  The same descending ramp with one step of height
    ``drop`` runs around the pocket.

    Parameters
    ----------
    drop : float
        Ramp descent / step height, as in :func:`square_ring`.
    floor : float
        Height of the pocket floor (``0 < floor < height - drop``).
    outer, hole, height : float
        As in :func:`square_ring`.
    edge : float
        Target edge length.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 0 (Euler characteristic 2); volume
    ``4*w*(w+hole)*(height - drop/2) + hole^2*floor`` (8.7 at the defaults).
    Closest-axis labelling: 12 charts for ``drop>0`` (ramp top, pocket floor,
    bottom, 4 outer walls, 4 pocket walls, the -X step wall); 11 for ``drop=0``.
    As for the ring, the labelling is locally valid but infeasible in Z (the
    top chart borders both sides of the step).  6938 triangles at the defaults.
    """
    edge = _check_edge(edge)
    outer, hole, height, drop, floor = (float(v) for v in (outer, hole, height, drop, floor))
    if not (0 < hole < outer) or not (0 <= drop < height) or not (0 < floor < height - drop):
        raise ValueError("invalid tray dimensions")
    w = 0.5 * (outer - hole)

    def fn(X, Y, cx, cy):
        t = _ring_top(X, Y, cx, cy, outer, hole, height, drop)
        pocket = ((cx > w) & (cx < w + hole) & (cy > w) & (cy < w + hole))[:, None]
        t = np.where(pocket, floor, t)
        return np.where(np.isnan(t), np.nan, 0.0), t

    br = [0.0, w, w + 0.5 * hole, w + hole, outer]
    return _column_solid(br, [0.0, w, w + hole, outer], fn, edge)


def screw(*, turns: int = 2, core: float = 1.0, outer: float = 2.0, thickness: float = 0.25,
          pitch: float = 0.6, margin: float = 0.3, edge: float = 0.1):
    """Cuboid screw (Sokolov-Ray Fig. 17): a square core with a square thread.

    Core: ``[-c,c]^2 x [0, Hc]`` with ``c = core/2`` and ``Hc = 2*margin + turns*pitch
    + thickness``.  Thread: radially from ``c`` to ``outer/2``, vertical thickness
    ``thickness``; it starts at ``x=-c`` on the ``y<-c`` side at height
    ``z0 = margin`` and winds counter-clockwise (seen from +z) ``turns`` times,
    rising ``pitch`` per turn.  Each straight side is a sheared (convex) prism
    whose bottom and top are planes rising ``pitch/4`` over the side length ``core``
    (slope 0.15 at the defaults, so they label ±Z); the four corner blocks are flat.
    The thread ends after the last corner with a vertical face at ``x=-c`` (+X).

    Parameters
    ----------
    turns : int
        Number of full thread turns.
    core, outer : float
        Side of the square core and outer side of the thread.
    thickness, pitch : float
        Vertical thread thickness and rise per turn (``thickness < pitch``).
    margin : float
        Core length below the thread start and above the thread end.
    edge : float
        Target edge length.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 0 (Euler characteristic 2); volume
    ``core^2*Hc + 4*turns*thickness*(r^2 + core*r)`` with ``r = (outer-core)/2``
    (3.55 at the defaults).  Closest-axis labelling: ``8*turns + 10`` charts
    (26 at the defaults) -- core top and bottom; one helical thread top (+Z) and
    one thread bottom (-Z); ``4*turns + 1`` outer thread walls (one per side and
    turn, plus the lone -Y face of the last corner block); the +X end face; and
    ``4*turns + 4`` core-wall strips between/around the thread turns (the thread's
    -X start face is coplanar with, and part of, the lowest -X core strip).  The
    labelling is infeasible in Z: the thread itself needs the (single) thread-top
    plane above the thread-bottom plane, while a core strip between two turns,
    bounded below by the thread top and above by the thread bottom, needs the
    opposite.  5178 triangles at the defaults.
    """
    edge = _check_edge(edge)
    T = int(turns)
    if T < 1:
        raise ValueError("turns must be >= 1")
    c, b = 0.5 * float(core), 0.5 * float(outer)
    t, p, z0 = float(thickness), float(pitch), float(margin)
    if not (0 < c < b) or not (0 < t < p):
        raise ValueError("invalid screw dimensions")
    Hc = 2 * z0 + T * p + t
    q4 = p / 4.0

    def fn(X, Y, cx, cy):
        nc = len(cx)
        bot = np.full((nc, T, 4), np.nan)
        top = np.full((nc, T, 4), np.nan)
        cxb, cyb = cx[:, None], cy[:, None]
        lo_x, hi_x, lo_y, hi_y = cxb < -c, cxb > c, cyb < -c, cyb > c
        mx, my = ~lo_x & ~hi_x, ~lo_y & ~hi_y
        coremask = (mx & my)[:, 0]
        bot[coremask, 0] = 0.0
        top[coremask, 0] = Hc
        # (region mask, side index s, parameter u in [0,1] or None for flat corners)
        regions = [
            (mx & lo_y, 0, (X + c) / (2 * c)),
            (hi_x & lo_y, 0, None),
            (hi_x & my, 1, (Y + c) / (2 * c)),
            (hi_x & hi_y, 1, None),
            (mx & hi_y, 2, (c - X) / (2 * c)),
            (lo_x & hi_y, 2, None),
            (lo_x & my, 3, (c - Y) / (2 * c)),
            (lo_x & lo_y, 3, None),
        ]
        for mask, s, u in regions:
            m = mask[:, 0]
            for k in range(T):
                q = 4 * k + s
                z = z0 + (q + (1.0 if u is None else u)) * q4
                z = np.broadcast_to(z, X.shape)
                bot[m, k] = z[m]
                top[m, k] = z[m] + t
        return bot, top

    br = [-b, -c, c, b]
    return _column_solid(br, br, fn, edge)


def bump_box(*, size=(2.0, 1.0, 0.8), depth: float = 0.35, length: float = 0.6,
             width: float = 0.5, edge: float = 0.1):
    """Box whose top carries a smooth dent (negative bump) at the ``y = 0`` edge.

    The top is ``z = sz - depth * r(x) * q(y)`` with the compactly supported
    smooth profiles ``r(x) = (1 - ((x - sx/2)/length)^2)^3`` for
    ``|x - sx/2| < length`` and ``q(y) = (1 - y/width)^3`` for ``y < width``
    (zero elsewhere, so the rest of the top is exactly planar).  The side wall
    ``y = 0`` stays exactly planar; its top edge dips to ``sz - depth``.
    Near the middle of that edge the top slopes down towards -y with slope up to
    ``3*depth/width`` (2.1 at the defaults), while ``|dz/dx| < 1`` everywhere.
    The lattice is refined by 2 inside the dent footprint.

    Parameters
    ----------
    size : (float, float, float)
        Box extents ``(sx, sy, sz)``, min corner at the origin.
    depth, length, width : float
        Dent depth, half-length along x and reach along y.
    edge : float
        Target edge length (halved inside the dent footprint).

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Effect on the closest-axis labelling: the steep part of the dent next to the
    edge is labelled -Y and joins the -Y side chart, so the +Z/-Y chart boundary
    leaves the sharp edge, runs over the dent (up to ~0.14 into the top, for
    ``0.74 < x < 1.26`` at the defaults) and comes back -- its y (distance from the edge) and z coordinates
    have a turning point instead of being constant/monotone along x.
    Known truth: genus 0; still 6 charts; volume ``sx*sy*sz -
    depth*length*(32/35)*width/4`` for the smooth surface (the triangulation is
    within 0.1 %).  3366 triangles at the defaults.
    """
    edge = _check_edge(edge)
    sx, sy, sz = (float(s) for s in size)
    x0, A, L, w = 0.5 * sx, float(depth), float(length), float(width)
    if not (0 < L < x0 and 0 < w < sy and 0 < A < sz):
        raise ValueError("invalid bump_box dimensions")

    def fn(X, Y, cx, cy):
        xi = np.clip((X - x0) / L, -1.0, 1.0)
        r = (1.0 - xi * xi) ** 3
        q = np.clip(1.0 - Y / w, 0.0, 1.0) ** 3
        top = sz - A * r * q
        top = np.where((r == 0) | (q == 0), sz, top)  # exactly flat outside
        return np.zeros_like(X), top

    xb = [0.0, x0 - L, x0 + L, sx]
    xf = [1.0, 0.5, 1.0]
    return _column_solid(xb, [0.0, w, sy], fn, edge, xfactors=xf, yfactors=[0.5, 1.0])


def default_model(*, edge: float = 0.25):
    """hexcube's built-in default model: a small axis-aligned genus-1 "bracket".

    Body ``[0,4] x [0,2]``, full height 1.5 for ``x < 2.5`` and a step down to
    height 0.75 for ``x > 2.5``; a rectangular vertical through-hole
    ``[0.75,1.75] x [0.5,1.5]`` in the tall part and a slot (notch)
    ``[3.25,4] x [0.75,1.25]`` cut through the end of the low part.  All feature
    lines are multiples of 0.25, so the default lattice is uniform.

    Parameters
    ----------
    edge : float
        Target edge length.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 1 (Euler characteristic 0); volume 7.96875; closest-axis
    labelling has 16 charts (2 +Z, 1 -Z, 3 -Y, 3 +Y, 2 -X, 5 +X) and is a valid
    polycube.  1156 triangles (578 vertices) at the default ``edge=0.25``.
    """
    edge = _check_edge(edge)

    def fn(X, Y, cx, cy):
        hole = (cx > 0.75) & (cx < 1.75) & (cy > 0.5) & (cy < 1.5)
        notch = (cx > 3.25) & (cy > 0.75) & (cy < 1.25)
        h = np.where(cx < 2.5, 1.5, 0.75)
        h = np.where(hole | notch, np.nan, h)
        t = np.broadcast_to(h[:, None], X.shape).copy()
        return np.where(np.isnan(t), np.nan, 0.0), t

    return _column_solid([0.0, 0.75, 1.75, 2.5, 3.25, 4.0],
                         [0.0, 0.5, 0.75, 1.25, 1.5, 2.0], fn, edge)


# the curved shapes and the helpers for rotating and loading meshes live in curved_shapes.py (one
# module per family of shapes); they are re-exported here so tests keep one import
from .curved_shapes import nut, nut_available, rotated, sphere, torus  # noqa: E402,F401
