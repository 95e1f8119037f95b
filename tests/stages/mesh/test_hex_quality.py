"""Tests of stages/mesh/hex_quality.py: 8-corner scaled Jacobian and Hausdorff."""
import numpy as np
import pytest

from stages.mesh import hex_quality as hq
from stages.mesh.hex_quality import CORNER_NEIGHBOURS, HEX_CORNERS, corner_jacobians

CUBE = hq.HEX_CORNERS.astype(np.float64)
ONE = np.arange(8)[None]


def test_unit_cube_has_sj_one_at_every_corner():
    assert np.allclose(hq.corner_jacobians(CUBE, ONE), 1.0, atol=1e-15)


def test_box_scaled_and_rotated_keeps_sj_one():
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    P = (CUBE * [3.0, 0.2, 1.5]) @ R.T + 5.0
    assert hq.scaled_jacobian(P, ONE)[0] == pytest.approx(1.0, abs=1e-12)


def test_sheared_hex_is_below_one_and_matches_the_angle():
    P = CUBE.copy()
    P[:, 0] += 0.5 * P[:, 2]  # shear x by z: angle between z-edge and x-edge is atan(2)
    sj = hq.scaled_jacobian(P, ONE)[0]
    assert sj == pytest.approx(1.0 / np.sqrt(1.25), abs=1e-12)
    assert sj < 1.0


def test_inverted_hex_is_negative():
    P = CUBE.copy()
    P[6] = [0.2, 0.2, -0.5]  # pull the top corner below the bottom face
    assert hq.scaled_jacobian(P, ONE)[0] < 0
    mirrored = CUBE * [-1, 1, 1]  # a reflected cube: every corner inverted
    assert np.allclose(hq.corner_jacobians(mirrored, ONE), -1.0)


def test_degenerate_edge_counts_as_inverted():
    P = CUBE.copy()
    P[1] = P[0]
    assert hq.scaled_jacobian(P, ONE)[0] == -1.0


def test_faces_point_outward():
    Fq = hq.HEX_FACES
    centre = CUBE.mean(axis=0)
    p = CUBE[Fq]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 3] - p[:, 0])
    assert (np.einsum("ij,ij->i", n, p.mean(axis=1) - centre) > 0).all()


def test_hausdorff_of_offset_surfaces():
    from stages.mesh.shapes import box

    V, F = box((1.0, 1.0, 1.0), edge=0.25)
    W = V * 1.1  # box() has its min corner at the origin: the far corner moves by 0.1 per axis
    d = hq.hausdorff_rel(W, F, V, F)
    diag = np.linalg.norm(V.max(0) - V.min(0))
    expect = np.abs(W - V).max() * np.sqrt(3) / diag  # the corner moves furthest: along the diagonal
    assert d == pytest.approx(expect, rel=1e-6)
    extra = np.vstack([V, [[100.0, 100.0, 100.0]]])  # an unreferenced far vertex is ignored
    assert hq.hausdorff_rel(extra, F, V, F) == pytest.approx(0.0, abs=1e-12)


def test_surface_distances_are_one_sided_per_referenced_vertex():
    """A unit box and the same box with one face pushed out by 0.5: the pushed vertices are 0.5 from
    the small box; of the small box's vertices only the centre of that face, now inside the big box, is
    off it (0.5 from the pushed face). The guard of postprocess's optimiser reads these per-vertex
    distances."""
    from stages.mesh.shapes import box

    V, F = box((1.0, 1.0, 1.0), edge=0.5)
    W = V.copy()
    W[np.isclose(V[:, 0], 1.0), 0] = 1.5
    dA, dB, diag = hq.surface_distances(W, F, V, F)
    assert len(dA) == len(np.unique(F)) and len(dB) == len(np.unique(F))
    moved = np.isclose(W[np.unique(F), 0], 1.5)
    assert np.allclose(dA[moved], 0.5) and np.allclose(dA[~moved], 0.0, atol=1e-12)
    U = V[np.unique(F)]
    inside = np.isclose(U[:, 0], 1.0) & (np.abs(U[:, 1:] - 0.5) < 0.4).all(axis=1)
    assert inside.sum() == 1 and np.allclose(dB[inside], 0.5) and np.allclose(dB[~inside], 0.0, atol=1e-12)
    assert diag == pytest.approx(np.sqrt(3.0))
    assert hq.hausdorff_rel(W, F, V, F) == pytest.approx(0.5 / np.sqrt(3.0))


def test_surface_samples_cover_each_triangle_with_its_area():
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 0.3]])
    F = np.array([[0, 1, 2], [0, 1, 3]])
    points, weights = hq.surface_samples(V, F, spacing=0.1)
    assert weights.sum() == pytest.approx(1.0 + 0.15)
    assert len(np.unique(points, axis=0)) == len(points)  # the shared corners (0 and 1) once each
    rng = np.random.default_rng(0)
    uv = rng.random((500, 2))
    uv[uv.sum(axis=1) > 1] = 1 - uv[uv.sum(axis=1) > 1]
    for f in F:  # every point of a triangle is within a spacing of a sample
        inside = V[f[0]] + uv[:, :1] * (V[f[1]] - V[f[0]]) + uv[:, 1:] * (V[f[2]] - V[f[0]])
        assert np.linalg.norm(inside[:, None] - points[None], axis=2).min(axis=1).max() < 0.1


def test_the_sampled_fit_sees_the_surface_between_the_vertices():
    """A regular tetrahedron inscribed in the unit cube: its vertices are cube corners (distance 0 at
    the vertices), its faces cut through the cube, the centroids 1/3 from its surface."""
    from stages.mesh.shapes import box

    C, FC = box((1.0, 1.0, 1.0), edge=0.25)
    C = C - C.min(axis=0)
    V = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert hq.surface_distances(C, FC, V, F)[1].max() == pytest.approx(0.0, abs=1e-12)
    haus, far = hq.sampled_surface_fit(C, FC, V, F, spacing=0.01, q=1.0)
    assert far * np.sqrt(3.0) == pytest.approx(1.0 / 3.0, abs=0.01)
    corner = 1.0 / np.sqrt(3.0)  # the cube's other corners, (1, 1, 1) and the like, from the faces
    assert haus * np.sqrt(3.0) == pytest.approx(corner, abs=1e-9)
    _, p50 = hq.sampled_surface_fit(C, FC, V, F, spacing=0.01, q=0.5)
    assert 0.0 < p50 < far


def test_hex_edges_lists_each_shared_edge_once():
    two = np.array([[0, 1, 2, 3, 4, 5, 6, 7], [4, 5, 6, 7, 8, 9, 10, 11]])  # stacked: they share a face
    E = hq.hex_edges(two)
    assert len(hq.hex_edges(two[:1])) == 12 and len(E) == 20
    assert (E[:, 0] < E[:, 1]).all() and len(np.unique(E, axis=0)) == len(E)


def test_corner_jacobians_are_those_of_each_corners_own_normalised_edges():
    """The shared-edge evaluation gives det[e1, e2, e3] of every corner's three edge vectors each
    normalised on its own, to the last bits (the sum of the three products may round in another order),
    and -1 at a corner with a zero-length edge."""
    rng = np.random.default_rng(3)
    P = np.vstack([HEX_CORNERS + rng.normal(scale=0.2, size=(8, 3)) for _ in range(200)])
    H = np.arange(len(P)).reshape(-1, 8)
    H[:5, 1] = H[:5, 0]  # a zero-length edge 0-1
    e = P[H[:, CORNER_NEIGHBOURS]] - P[H][:, :, None, :]
    n = np.linalg.norm(e, axis=3)
    e = e / np.where(n > 0, n, 1.0)[..., None]
    expected = np.where((n > 0).all(axis=2),
                        np.einsum("hci,hci->hc", e[:, :, 0], np.cross(e[:, :, 1], e[:, :, 2])), -1.0)
    got = corner_jacobians(P, H)
    assert np.abs(got - expected).max() <= 4 * np.finfo(float).eps
    assert (got[:5, [0, 1]] == -1.0).all()
