"""Tests of stages/mesh/hex_optimize.py (min-SJ pattern search) and stages/mesh/projection.py."""
import numpy as np
import pytest
import scipy.sparse as sp

from stages.gridmesh import cell_hexes
from stages.mesh import hex_optimize as opt
from stages.mesh.hex_quality import scaled_jacobian
from stages.mesh.hexmesh import boundary_quads
from stages.mesh.projection import ON_FACE, ON_FEATURE, SurfaceProjector


def grid(n):
    """Unit-spaced n x n x n hex grid: points (n+1)^3, VTK hexes."""
    return cell_hexes(np.ones((n, n, n), dtype=bool), np.zeros(3), 1.0)


def interior_only(P, H):
    Q, _ = boundary_quads(H)
    mobility = np.full(len(P), opt.FREE)
    mobility[Q.ravel()] = opt.FIXED
    return mobility


def free_directions(P, ids):
    return opt.pattern_directions(np.full(len(ids), opt.FREE), np.zeros((len(ids), 3)), np.zeros((len(ids), 3)))


def stay(Z, ids, k):
    return Z


def test_independent_sets_partition_the_points_and_share_no_hex():
    P, H = grid(4)
    incidence = sp.csr_matrix((np.ones(H.size), (H.ravel(), np.repeat(np.arange(len(H)), 8))))
    ids = np.arange(len(P))
    sets = opt.independent_sets(incidence, ids)
    assert np.array_equal(np.sort(np.concatenate(sets)), ids)
    for members in sets:
        per_hex = np.isin(H, ids[members]).sum(axis=1)
        assert per_hex.max() <= 1
    assert len(sets) <= 27  # a structured grid needs 8; greedy rounds stay well below the worst case


def test_the_row_maximum_matches_scipy_with_empty_rows():
    rng = np.random.default_rng(3)
    C = sp.random(300, 300, density=0.004, random_state=3, format="csr")
    C = (C + C.T).tocsr()
    C.data[:] = 1.0
    values = rng.random(300) * (rng.random(300) > 0.3)
    assert (np.diff(C.indptr) == 0).any() and (np.diff(C.indptr) > 0).any()
    expected = C.multiply(values[None, :]).max(axis=1).toarray().ravel()
    assert np.array_equal(opt._row_max(C, values), expected)
    assert np.array_equal(opt._row_max(sp.csr_matrix((4, 4)), np.ones(4)), np.zeros(4))


def test_perturbed_interior_points_are_moved_back_to_good_hexes():
    P, H = grid(4)
    mobility = interior_only(P, H)
    rng = np.random.default_rng(3)
    moved = P.copy()
    inner = mobility == opt.FREE
    moved[inner] += rng.uniform(-0.35, 0.35, size=(inner.sum(), 3))
    sj0 = scaled_jacobian(moved, H)
    P1, sj1, sweeps = opt.raise_min_jacobian(moved, H, sj0, mobility, free_directions, stay, target=0.9)
    assert sweeps > 0
    assert np.allclose(sj1, scaled_jacobian(P1, H))  # the returned qualities are those of the points
    assert sj1.min() > sj0.min() + 0.5  # measured 0.16 -> 0.90
    assert np.array_equal(P1[~inner], moved[~inner])  # fixed points do not move


def test_the_minimum_and_the_inverted_count_never_get_worse():
    P, H = grid(3)
    mobility = interior_only(P, H)
    rng = np.random.default_rng(7)
    for _ in range(5):
        moved = P.copy()
        moved[mobility == opt.FREE] += rng.uniform(-0.9, 0.9, size=((mobility == opt.FREE).sum(), 3))
        sj0 = scaled_jacobian(moved, H)
        _, sj1, _ = opt.raise_min_jacobian(moved, H, sj0, mobility, free_directions, stay, target=1.0)
        assert sj1.min() >= sj0.min() - 1e-12
        assert np.sum(sj1 <= 0) <= np.sum(sj0 <= 0)


def test_the_mean_search_raises_the_mean_and_keeps_every_hex_above_its_floor():
    P, H = grid(4)
    mobility = interior_only(P, H)
    rng = np.random.default_rng(5)
    inner = mobility == opt.FREE
    for floor in (0.5, 0.8):
        moved = P.copy()
        moved[inner] += rng.uniform(-0.3, 0.3, size=(inner.sum(), 3))
        sj0 = scaled_jacobian(moved, H)
        P1, sj1, sweeps = opt.raise_mean_jacobian(moved, H, sj0, mobility, free_directions, stay, floor=floor)
        assert sweeps > 0
        assert np.allclose(sj1, scaled_jacobian(P1, H))
        assert sj1.mean() > sj0.mean() + 0.05  # measured 0.79 -> 0.99 (floor 0.5)
        assert sj1.min() >= min(floor, sj0.min()) - 1e-12
        assert np.array_equal(P1[~inner], moved[~inner])


def test_the_mean_search_keeps_its_floor_and_gains_more_below_a_point_s_worst_hex():
    # one free point: with a floor under its worst hex a move may lower that hex on the way to a better
    # mean; with floor 1.0 no move may (the rule of raise_min_jacobian), and the search stops short
    P, H = grid(2)
    mobility = interior_only(P, H)
    centre = np.flatnonzero(mobility == opt.FREE)
    moved = P.copy()
    moved[centre] += [0.25, 0.1, 0.0]
    sj0 = scaled_jacobian(moved, H)
    means = {}
    for floor in (0.0, 0.6, 1.0):
        _, sj1, _ = opt.raise_mean_jacobian(moved, H, sj0, mobility, free_directions, stay, floor=floor)
        assert sj1.min() >= min(floor, sj0.min()) - 1e-12
        assert sj1.mean() >= sj0.mean() - 1e-12
        means[floor] = sj1.mean()
    assert means[0.6] > means[1.0] + 0.01  # measured 0.9995 against 0.9826


def test_a_point_sliding_in_a_face_stays_on_it():
    # the bottom face z = 0 of a 4^3 grid is the surface; one of its points is pushed sideways
    P, H = grid(4)
    Q, _ = boundary_quads(H)
    on_surface = np.zeros(len(P), dtype=bool)
    on_surface[Q.ravel()] = True
    mobility = np.where(on_surface, opt.FIXED, opt.FREE)
    bottom = on_surface & (P[:, 2] == 0) & (P[:, :2] > 0).all(axis=1) & (P[:, :2] < 4).all(axis=1)
    mobility[bottom] = opt.IN_SURFACE
    moved = P.copy()
    victim = np.flatnonzero(bottom)[4]
    moved[victim, :2] += 0.45
    up = np.tile([0.0, 0.0, 1.0], (len(P), 1))

    def directions(Z, ids):
        return opt.pattern_directions(mobility[ids], up[ids], np.zeros((len(ids), 3)))

    def onto_plane(Z, ids, k):
        out = Z.copy()
        out[mobility[ids] == opt.IN_SURFACE, 2] = 0.0
        return out

    sj0 = scaled_jacobian(moved, H)
    P1, sj1, _ = opt.raise_min_jacobian(moved, H, sj0, mobility, directions, onto_plane, target=0.95)
    assert sj1.min() > 0.9 > sj0.min()  # measured 0.63 -> 0.99
    assert np.all(P1[bottom, 2] == 0.0)
    assert np.linalg.norm(P1[victim] - P[victim]) < 0.3  # pushed 0.64 away; measured 0.21 back (its neighbours follow)


def test_curve_points_get_two_directions_along_their_tangent():
    d = opt.pattern_directions(np.array([opt.ALONG_CURVE, opt.FIXED]), np.zeros((2, 3)),
                               np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    assert np.allclose(d[0, :2], [[1, 0, 0], [-1, 0, 0]]) and np.allclose(d[0, 2:], 0.0)
    assert np.allclose(d[1], 0.0)


def test_surface_directions_lie_in_the_tangent_plane():
    normal = np.array([[0.0, 0.6, 0.8]])
    d = opt.pattern_directions(np.array([opt.IN_SURFACE]), normal, np.zeros((1, 3)))[0]
    assert np.allclose(d @ normal[0], 0.0) and np.allclose(np.linalg.norm(d, axis=1), 1.0)
    assert len(np.unique(d.round(9), axis=0)) == 8


def test_projector_sends_each_kind_to_its_elements():
    X = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0]], dtype=np.float64)
    proj = SurfaceProjector(X, np.array([[0, 1, 2]]), np.array([[0, 1]]))
    Z = np.array([[0.5, 0.5, 1.0], [0.5, 0.5, 1.0], [0.5, 0.5, 1.0]])
    out = proj.project(Z, np.array([ON_FACE, ON_FEATURE, -1]))
    assert np.allclose(out, [[0.5, 0.5, 0.0], [0.5, 0.0, 0.0], [0.5, 0.5, 1.0]])
    assert np.allclose(SurfaceProjector(X, np.array([[0, 1, 2]])).onto_features(Z), Z)  # no feature edges
    C, face = proj.closest_faces(np.zeros((0, 3)))
    assert C.shape == (0, 3) and face.shape == (0,)
    assert np.allclose(proj.feature_squared_distances(Z[:1]), [1.25])  # 0.5^2 + 1^2 to the edge y = z = 0
    assert np.isinf(SurfaceProjector(X, np.array([[0, 1, 2]])).feature_squared_distances(Z[:1])).all()
    two = SurfaceProjector(X, np.array([[0, 1, 2]]), np.array([[0, 1], [2, 0]]))  # the edges x and y = 0
    assert np.allclose(two.feature_directions(np.array([[1.5, 0.2, 0.0], [0.1, 1.5, 0.3]])),
                       [[1, 0, 0], [0, -1, 0]])
    assert np.allclose(SurfaceProjector(X, np.array([[0, 1, 2]])).feature_directions(Z[:1]), 0.0)


@pytest.mark.parametrize("n", [1, 2])
def test_a_mesh_of_good_hexes_is_left_alone(n):
    P, H = grid(n)
    mobility = np.full(len(P), opt.FREE)
    sj = scaled_jacobian(P, H)
    P1, sj1, sweeps = opt.raise_min_jacobian(P, H, sj, mobility, free_directions, stay)
    assert sweeps == 0 and np.array_equal(P1, P) and np.array_equal(sj1, sj)


def test_a_released_curve_point_tries_its_curve_and_its_surface():
    """CURVE_OR_SURFACE: the first CURVE_MOVES trial directions run along the curve tangent (the caller
    lands them on the curve), the others are distinct unit directions of the tangent plane (landed on the
    surface)."""
    n = np.array([[0.0, 0.0, 1.0]])
    t = np.array([[1.0, 0.0, 0.0]])
    d = opt.pattern_directions(np.array([opt.CURVE_OR_SURFACE]), n, t)[0]
    assert np.allclose(d[:opt.CURVE_MOVES], [[1, 0, 0], [-1, 0, 0]])
    rest = d[opt.CURVE_MOVES:]
    assert np.allclose(np.linalg.norm(rest, axis=1), 1.0) and np.allclose(rest[:, 2], 0.0)
    assert len(np.unique(np.round(rest, 6), axis=0)) == 8 - opt.CURVE_MOVES
