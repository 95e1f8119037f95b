"""Checks of the procedural test surfaces in ``stages.mesh.shapes``.

Every shape must be a closed, edge-manifold, consistently and outwardly oriented
triangle surface without degenerate triangles, with the documented genus, volume
and closest-axis chart count, exactly planar axis-aligned faces, the right dtypes
and edge lengths controlled by ``edge``.  The checks here are self-contained
(numpy/scipy only) so that they do not depend on other hexcube modules.
"""
import math
import time

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from stages.mesh import shapes

PI = math.pi

# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------


def directed_edges(F):
    return np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]).astype(np.int64)


def undirected_edges(F):
    E = np.sort(directed_edges(F), axis=1)
    return np.unique(E, axis=0, return_counts=True)


def signed_volume(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def face_normals(V, F):
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    return n, 0.5 * np.linalg.norm(n, axis=1)


def euler(V, F):
    E, _ = undirected_edges(F)
    return len(V) - len(E) + len(F)


def closest_axis_charts(V, F):
    """Number of edge-connected components of the closest-axis labelling."""
    n, _ = face_normals(V, F)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    lab = np.argmax(np.concatenate([n, -n], axis=1), axis=1)
    E = np.sort(directed_edges(F), axis=1)
    fid = np.tile(np.arange(len(F)), 3)
    key = E[:, 0] * len(V) + E[:, 1]
    o = np.argsort(key, kind="stable")
    ks, fs = key[o], fid[o]
    pair = ks[1:] == ks[:-1]
    f1, f2 = fs[:-1][pair], fs[1:][pair]
    same = lab[f1] == lab[f2]
    g = coo_matrix((np.ones(int(same.sum())), (f1[same], f2[same])), shape=(len(F), len(F)))
    return connected_components(g, directed=False)[0]


def edge_lengths(V, F):
    E, _ = undirected_edges(F)
    return np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)


def check_surface(V, F, *, genus, edge):
    # dtypes / layout
    assert V.dtype == np.float64 and V.ndim == 2 and V.shape[1] == 3
    assert F.dtype == np.int32 and F.ndim == 2 and F.shape[1] == 3
    assert V.flags.c_contiguous and F.flags.c_contiguous
    assert np.isfinite(V).all()
    assert F.min() >= 0 and F.max() < len(V)
    # every vertex used, no duplicate vertices
    assert np.unique(F).size == len(V)
    assert np.unique(V, axis=0).shape[0] == len(V)
    # no repeated vertex inside a triangle, no duplicate triangles
    assert (F[:, 0] != F[:, 1]).all() and (F[:, 1] != F[:, 2]).all() and (F[:, 0] != F[:, 2]).all()
    assert np.unique(np.sort(F, axis=1), axis=0).shape[0] == len(F)
    # closed and edge-manifold: every undirected edge in exactly two triangles
    _, cnt = undirected_edges(F)
    assert (cnt == 2).all()
    # consistently oriented: every directed edge exactly once
    _, dcnt = np.unique(directed_edges(F), axis=0, return_counts=True)
    assert (dcnt == 1).all()
    # no degenerate triangles
    _, area = face_normals(V, F)
    assert area.min() > 1e-12
    # outward
    assert signed_volume(V, F) > 0
    # topology
    assert euler(V, F) == 2 - 2 * genus
    # edge length control
    L = edge_lengths(V, F)
    if edge is not None:
        assert edge / 2 <= L.mean() <= 2 * edge
        assert L.max() <= 2 * edge


def check_axis_planes_exact(V, F, skip=None):
    """Triangles whose normal is an axis: that coordinate is bitwise identical on the
    triangle, and distinct plane values are well separated (no 1e-15 jitter).

    ``skip`` masks triangles of intentionally curved regions (nearly flat there)."""
    n, _ = face_normals(V, F)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    keep = np.ones(len(F), bool) if skip is None else ~skip
    found = 0
    for ax in range(3):
        m = (np.abs(n[:, ax]) > 1.0 - 1e-9) & keep
        if not m.any():
            continue
        found += int(m.sum())
        c = V[F[m], ax]  # (k, 3)
        assert (c == c[:, :1]).all(), "axis-aligned triangle not exactly planar"
        vals = np.unique(c[:, 0])
        if len(vals) > 1:
            assert np.diff(vals).min() > 1e-7, "near-duplicate plane values"
    assert found > 0


# ---------------------------------------------------------------------------------------
# the shapes and their documented truth
# ---------------------------------------------------------------------------------------

RING_W = 1.0  # (outer - hole) / 2 at the defaults

CASES = {
    # name: (builder, edge, genus, volume or None, volume rtol, charts, polyhedral)
    "box": (lambda: shapes.box(), 0.1, 0, 2.0 * 1.0 * 0.6, 1e-12, 6, True),
    "box_cube": (lambda: shapes.box((1.0, 1.0, 1.0), edge=0.25), 0.25, 0, 1.0, 1e-12, 6, True),
    "box_odd_edge": (lambda: shapes.box((1.3, 0.7, 0.45), edge=0.083), 0.083, 0,
                     1.3 * 0.7 * 0.45, 1e-12, 6, True),
    "thin_plate": (lambda: shapes.thin_plate(), 0.05, 0, 0.05, 1e-12, 6, True),
    "l_block": (lambda: shapes.l_block(), 0.1, 0, 3.0, 1e-12, 8, True),
    "staircase": (lambda: shapes.staircase(), 0.1, 0, 0.5 * 1.0 * 0.4 * 6, 1e-12, 10, True),
    "staircase_5": (lambda: shapes.staircase(5, edge=0.15), 0.15, 0,
                    0.5 * 1.0 * 0.4 * 15, 1e-12, 14, True),
    "square_ring": (lambda: shapes.square_ring(), 0.1, 1,
                    4 * RING_W * (RING_W + 1.0) * (1.2 - 0.15), 1e-12, 11, True),
    "square_ring_flat": (lambda: shapes.square_ring(drop=0.0), 0.1, 1, 8.0 * 1.2, 1e-12, 10, True),
    "square_ring_big": (lambda: shapes.square_ring(outer=4.0, hole=2.0, drop=0.5, edge=0.13),
                        0.13, 1, 4 * 1.0 * 3.0 * (1.2 - 0.25), 1e-12, 11, True),
    "tray": (lambda: shapes.tray(), 0.1, 0, 8.0 * (1.2 - 0.15) + 1.0 * 0.3, 1e-12, 12, True),
    "tray_flat": (lambda: shapes.tray(drop=0.0), 0.1, 0, 8.0 * 1.2 + 0.3, 1e-12, 11, True),
    "screw": (lambda: shapes.screw(), 0.1, 0,
              1.0 * (0.6 + 2 * 0.6 + 0.25) + 4 * 2 * 0.25 * (0.25 + 0.5), 1e-12, 26, True),
    "screw_3": (lambda: shapes.screw(turns=3, edge=0.08), 0.08, 0,
                1.0 * (0.6 + 3 * 0.6 + 0.25) + 4 * 3 * 0.25 * (0.25 + 0.5), 1e-12, 34, True),
    "bump_box": (lambda: shapes.bump_box(), 0.1, 0,
                 2.0 * 1.0 * 0.8 - 0.35 * 0.6 * (32 / 35) * 0.5 / 4, 2e-3, 6, True),
    "default_model": (lambda: shapes.default_model(), 0.25, 1, 7.96875, 1e-12, 16, True),
    "sphere": (lambda: shapes.sphere(), 0.1, 0, 4 / 3 * PI, 2e-2, 6, False),
    "sphere_small": (lambda: shapes.sphere(radius=0.5, edge=0.07), 0.07, 0,
                     4 / 3 * PI * 0.125, 2e-2, 6, False),
    "torus": (lambda: shapes.torus(), 0.1, 1, 2 * PI ** 2 * 1.5 * 0.25, 2e-2, 10, False),
}


@pytest.fixture(scope="module")
def built():
    cache = {}

    def get(name):
        if name not in cache:
            t0 = time.perf_counter()
            VF = CASES[name][0]()
            cache[name] = (VF, time.perf_counter() - t0)
        return cache[name]

    return get


@pytest.mark.parametrize("name", sorted(CASES))
def test_surface_is_valid(name, built):
    (V, F), _ = built(name)
    _, edge, genus, _, _, _, _ = CASES[name]
    check_surface(V, F, genus=genus, edge=edge)


@pytest.mark.parametrize("name", sorted(CASES))
def test_volume(name, built):
    (V, F), _ = built(name)
    _, _, _, vol, rtol, _, polyhedral = CASES[name]
    got = signed_volume(V, F)
    assert got == pytest.approx(vol, rel=rtol)
    if not polyhedral:  # inscribed polyhedra of convex-ish smooth solids lose volume
        assert got < vol


@pytest.mark.parametrize("name", sorted(CASES))
def test_closest_axis_charts(name, built):
    (V, F), _ = built(name)
    assert closest_axis_charts(V, F) == CASES[name][5]


def _bump_dent(V, F):
    """Top triangles inside the smooth dent footprint of bump_box (x in [0.4,1.6], y < 0.5)."""
    c = V[F].mean(axis=1)
    n, _ = face_normals(V, F)
    return (c[:, 0] > 0.4) & (c[:, 0] < 1.6) & (c[:, 1] < 0.5) & (n[:, 2] > 0)


@pytest.mark.parametrize("name", sorted(n for n in CASES if CASES[n][6]))
def test_axis_aligned_faces_exactly_planar(name, built):
    (V, F), _ = built(name)
    check_axis_planes_exact(V, F, skip=_bump_dent(V, F) if name == "bump_box" else None)


@pytest.mark.parametrize("name", sorted(CASES))
def test_fast_and_deterministic(name, built):
    (V, F), dt = built(name)
    assert dt < 2.0
    V2, F2 = CASES[name][0]()
    assert np.array_equal(V, V2) and np.array_equal(F, F2)


# ---------------------------------------------------------------------------------------
# shape-specific facts
# ---------------------------------------------------------------------------------------


def test_box_geometry():
    V, F = shapes.box((2.0, 1.0, 0.6), edge=0.1)
    assert np.array_equal(V.min(0), [0.0, 0.0, 0.0])
    assert np.array_equal(V.max(0), [2.0, 1.0, 0.6])
    # every vertex lies exactly on one of the six planes
    on = (V == 0.0) | (V == np.array([2.0, 1.0, 0.6]))
    assert on.any(axis=1).all()
    assert len(F) == 1520


def test_l_block_footprint():
    V, F = shapes.l_block(edge=0.1)
    assert np.array_equal(V.min(0), [0, 0, 0]) and np.array_equal(V.max(0), [2, 2, 1])
    c = V[F].mean(axis=1)
    assert not ((c[:, 0] > 1 + 1e-9) & (c[:, 1] > 1 + 1e-9) & (c[:, 2] > 1e-9)
                & (c[:, 2] < 1 - 1e-9)).any()


def _top_faces(V, F, cos_max=0.9):
    n, _ = face_normals(V, F)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    return n, n[:, 2] > cos_max


@pytest.mark.parametrize("builder", [shapes.square_ring, shapes.tray])
def test_ramp_and_step(builder):
    V, F = builder()
    n, up = _top_faces(V, F)
    c = V[F].mean(axis=1)
    ring = ~((c[:, 0] > 1) & (c[:, 0] < 2) & (c[:, 1] > 1) & (c[:, 1] < 2))
    ramp = up & ring
    # the ramp labels +Z but is only slightly tilted (slope drop/(4*hole) = 0.075)
    tilt = np.degrees(np.arccos(np.clip(n[ramp, 2], -1, 1)))
    assert tilt.max() == pytest.approx(np.degrees(np.arctan(0.075)), abs=1e-6)
    assert tilt.min() == 0.0 or tilt.min() < 1e-6  # flat corner squares
    z = V[F[ramp]][:, :, 2]
    assert z.max() == pytest.approx(1.2) and z.min() == pytest.approx(0.9)
    # one -X step wall at x = 1.5 spanning z in [0.9, 1.2] over y in [0, 1]
    step = (n[:, 0] < -1 + 1e-12) & (np.abs(c[:, 0] - 1.5) < 1e-12)
    assert step.any()
    P = V[F[step]].reshape(-1, 3)
    assert (P[:, 0] == 1.5).all()
    assert P[:, 2].min() == pytest.approx(0.9) and P[:, 2].max() == pytest.approx(1.2)
    assert P[:, 1].min() == 0.0 and P[:, 1].max() == 1.0
    # walking around, the top height decreases monotonically from x=1.5+ back to x=1.5-
    Vtop = V[np.unique(F[ramp])]
    outer = Vtop[(Vtop[:, 1] == 0.0)]  # outer edge of the y<1 side
    right = outer[outer[:, 0] > 1.5]
    left = outer[outer[:, 0] < 1.5]
    assert right[:, 2].min() >= left[:, 2].max() - 1e-12


def test_square_ring_flat_has_no_step():
    V, F = shapes.square_ring(drop=0.0)
    n, up = _top_faces(V, F)
    assert (V[F[up]][:, :, 2] == 1.2).all()
    assert closest_axis_charts(V, F) == 10


def test_screw_thread_ramps_are_slight():
    V, F = shapes.screw()
    n, _ = face_normals(V, F)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    horiz = np.abs(n[:, 2]) > 0.9
    tilt = np.degrees(np.arccos(np.abs(n[horiz, 2])))
    assert tilt.max() == pytest.approx(np.degrees(np.arctan(0.15)), abs=1e-6)
    # every face is either nearly horizontal or exactly vertical
    assert (horiz | (np.abs(n[:, 2]) < 1e-12)).all()
    assert np.allclose(V.min(0), [-1, -1, 0]) and np.allclose(V.max(0), [1, 1, 2.05])


def test_bump_box_bulges_the_side_chart():
    V, F = shapes.bump_box()
    n, _ = face_normals(V, F)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    lab = np.argmax(np.concatenate([n, -n], axis=1), axis=1)
    c = V[F].mean(axis=1)
    onto_top = (lab == 4) & (n[:, 1] > -0.999999)  # -Y label, not on the y=0 wall
    assert onto_top.sum() > 10
    assert 0.05 < c[onto_top, 1].max() < 0.3
    # |dz/dx| < 1 on the dent: no +-X labels except on the two x walls
    xlab = (lab == 0) | (lab == 3)  # labels: 0..2 = +X,+Y,+Z; 3..5 = -X,-Y,-Z
    assert (np.abs(n[xlab, 0]) == 1.0).all()
    # the rest of the top is exactly flat; the y=0 wall stays exactly planar
    wall = n[:, 1] < -1 + 1e-12
    assert (V[F[wall]][:, :, 1] == 0.0).all()
    far = c[:, 1] > 0.5 + 1e-9
    assert np.allclose(n[far & (n[:, 2] > 0.5), 2], 1.0, atol=0, rtol=0)
    assert closest_axis_charts(V, F) == 6


def test_default_model_size():
    V, F = shapes.default_model()
    assert 1000 <= len(F) <= 3000
    assert np.array_equal(V.min(0), [0, 0, 0]) and np.array_equal(V.max(0), [4.0, 2.0, 1.5])


def test_sphere_radius_and_edge_control():
    for edge in (0.3, 0.1, 0.05):
        V, F = shapes.sphere(radius=1.0, edge=edge)
        assert np.allclose(np.linalg.norm(V, axis=1), 1.0, atol=1e-12)
        L = edge_lengths(V, F)
        assert edge / 2 <= L.mean() <= 2 * edge


def test_torus_geometry():
    V, F = shapes.torus(major=1.5, minor=0.5, edge=0.1)
    rho = np.hypot(V[:, 0], V[:, 1])
    assert np.allclose(np.hypot(rho - 1.5, V[:, 2]), 0.5, atol=1e-12)


@pytest.mark.parametrize("axis,deg", [("x", 90), ("y", -90), ("z", 180), ((1, 1, 0), 30)])
def test_rotated(axis, deg):
    V, F = shapes.l_block(edge=0.2)
    W, G = shapes.rotated(V, F, axis=axis, degrees=deg)
    assert W is not V and G is not F
    assert np.array_equal(G, F) and G.dtype == np.int32 and W.dtype == np.float64
    assert W.flags.c_contiguous and G.flags.c_contiguous
    assert signed_volume(W, G) == pytest.approx(3.0, rel=1e-12)
    d0 = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1)
    d1 = np.linalg.norm(W[G[:, 0]] - W[G[:, 1]], axis=1)
    assert np.allclose(d0, d1, atol=1e-12)
    if isinstance(axis, str):  # quarter turns are exact
        check_axis_planes_exact(W, G)
        assert closest_axis_charts(W, G) == 8


def test_rotated_about_center():
    V, F = shapes.box((2.0, 1.0, 0.6), edge=0.2)
    c = np.array([1.0, 0.5, 0.3])
    W, _ = shapes.rotated(V, F, axis="z", degrees=90, center=c)
    assert np.allclose(W.mean(0), V.mean(0))
    assert np.allclose(W.max(0) - W.min(0), [1.0, 2.0, 0.6])


def test_bad_arguments():
    with pytest.raises(ValueError):
        shapes.box(edge=0.0)
    with pytest.raises(ValueError):
        shapes.box((1.0, -1.0, 1.0))
    with pytest.raises(ValueError):
        shapes.square_ring(drop=2.0)
    with pytest.raises(ValueError):
        shapes.screw(turns=0)


@pytest.mark.skipif(not shapes.nut_available(), reason="pyvista's bundled nut.ply is absent")
@pytest.mark.parametrize("edge", [None, 3.0])
def test_nut(edge):
    V, F = shapes.nut(edge=edge)
    check_surface(V, F, genus=1, edge=None)
    assert signed_volume(V, F) == pytest.approx(32171.32, rel=1e-5)
    L = edge_lengths(V, F)
    if edge is None:
        assert len(F) == 1046
    else:
        assert L.max() <= edge and L.mean() >= edge / 2
