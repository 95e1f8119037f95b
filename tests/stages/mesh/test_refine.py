"""Tests of tied-edge detection and edge splitting (stages/mesh/refine.py)."""
import numpy as np
import pytest

from stages.mesh import adjacency, labels, refine
from stages.mesh.shapes import box
from stages.mesh.simplices import face_normals, signed_volume, tet_volumes
from stages.tetrahedralize import tetrahedralize

PZ, PX, PY = 4, 0, 2


def one_tet():
    """A single positive tet whose faces (1,2,3) and (0,2,1) are both +Z: edge (0, 3) joins two
    vertices of that chart without being in it."""
    X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, 1]], dtype=float)
    T = np.array([[0, 1, 2, 3]], dtype=np.int32)
    F, _, _ = adjacency.boundary_facets(T)
    L = np.full(len(F), PY, dtype=np.int8)
    L[(np.sort(F, axis=1) == [1, 2, 3]).all(axis=1)] = PZ
    L[(np.sort(F, axis=1) == [0, 1, 2]).all(axis=1)] = PZ
    L[(np.sort(F, axis=1) == [0, 2, 3]).all(axis=1)] = PX
    return X, T, F, L


def test_tied_edge_of_a_hand_built_tet():
    X, T, F, L = one_tet()
    E, axes = refine.tied_edges(len(X), T, F, L)
    assert E.tolist() == [[0, 3]] and axes.tolist() == [2]


def test_split_exactly_that_edge_keeps_labels_and_orientation():
    X, T, F, L = one_tet()
    Y = 2.0 * X
    res = refine.split_tied_edges(X, T, F, L, attributes=(Y,))
    assert res.n_split == 1
    assert len(res.X) == 5 and np.allclose(res.X[4], 0.5 * (X[0] + X[3]))
    assert np.allclose(res.attributes[0][4], 0.5 * (Y[0] + Y[3]))
    assert len(res.T) == 2 and (tet_volumes(res.X, res.T) > 0).all()
    assert tet_volumes(res.X, res.T).sum() == pytest.approx(tet_volumes(X, T).sum())
    # the two +Z faces do not contain the edge: unchanged; the +X and +Y faces are halved
    assert len(res.F) == 6
    assert np.bincount(res.L, minlength=6).tolist() == [2, 0, 2, 0, 2, 0]
    N, _ = face_normals(res.X, res.F)
    N0, _ = face_normals(X, F)
    # every face (half or untouched) has the normal and the label of one parent face
    match = (N @ N0.T > 1 - 1e-12) & (res.L[:, None] == L[None, :])
    assert match.any(axis=1).all()
    assert signed_volume(res.X, res.F) == pytest.approx(signed_volume(X, F))
    edges = adjacency.tet_edges(res.T)
    assert not ((edges == [0, 3]).all(axis=1)).any()
    assert len(refine.tied_edges(len(res.X), res.T, res.F, res.L)[0]) == 0


def test_split_many_edges_of_a_tet_mesh_in_independent_rounds():
    V, F = box((1.0, 1.0, 1.0), edge=0.25)
    r = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    N, _ = face_normals(r.X, r.F)
    L = labels.closest(N)
    E = adjacency.tet_edges(r.T)[::3]  # many edges, often several per tet
    res = refine.split_edges(r.X, r.T, r.F, L, E)
    assert res.n_split == len(E) and res.rounds > 1
    assert len(res.X) == len(r.X) + len(E)
    assert (tet_volumes(res.X, res.T) > 0).all()
    assert tet_volumes(res.X, res.T).sum() == pytest.approx(1.0)
    Fb, _, _ = adjacency.boundary_facets(res.T)
    assert np.array_equal(np.unique(np.sort(Fb, axis=1), axis=0), np.unique(np.sort(res.F, axis=1), axis=0))
    Nn, _ = face_normals(res.X, res.F)
    assert (labels.closest(Nn) == res.L).all()  # halves keep the label of their (planar) parent


def test_plane_classes_of_a_box():
    V, F = box((1.0, 1.0, 1.0), edge=0.5)
    N, _ = face_normals(V, F)
    L = labels.closest(N)
    for d in range(3):
        cls = refine.plane_classes(len(V), F, L, d)
        assert cls.max() == 1  # two planes per axis
        on = cls >= 0
        assert np.allclose(V[on, d], np.where(cls[on] == 0, V[on, d].min(), V[on, d].max())) or np.allclose(
            V[on, d], np.where(cls[on] == 1, V[on, d].min(), V[on, d].max()))


def test_split_rejects_non_edges():
    X, T, F, L = one_tet()
    with pytest.raises(ValueError, match="not tet edges"):
        refine.split_edges(np.vstack([X, [[5, 5, 5]]]), T, F, L, [[0, 4]])


def twisted_box(theta=0.3):
    """A box one element across, twisted about x: 8 vertices on the 4 x-parallel edge lines, two
    prisms of 3 tets each and the gap tet (0, 1, 2, 3) between their different quad diagonals. With
    closest-axis labels, vertices 0, 1 lie on the (-Y, -Z) edge line and 2, 3 on the (+Y, +Z) one, so
    the gap tet is forced flat (positive at rest, zero volume for every value of the class variables)."""
    yz = np.array([[0, 0], [0, 0], [1, 1], [1, 1], [1, 0], [1, 0], [0, 1], [0, 1]], float)
    x = np.array([0, 1, 0, 1, 0, 1, 0, 1], float)
    c, s = np.cos(theta * x), np.sin(theta * x)
    q = yz - 0.5
    X = np.column_stack([2 * x, 0.5 + c * q[:, 0] - s * q[:, 1], 0.5 + s * q[:, 0] + c * q[:, 1]])
    T = np.array([[0, 4, 2, 1], [4, 2, 1, 5], [2, 1, 5, 3], [2, 6, 0, 3], [6, 0, 3, 7], [0, 3, 7, 1],
                  [0, 1, 2, 3]])
    v = tet_volumes(X, T)
    T[v < 0] = T[v < 0][:, [1, 0, 2, 3]]
    T = T.astype(np.int32)
    F, _, _ = adjacency.boundary_facets(T)
    N, _ = face_normals(X, F)
    return X, T, F, labels.closest(N)


def test_twisted_box_is_a_valid_mesh_with_one_forced_flat_tet():
    X, T, F, L = twisted_box()
    assert (tet_volumes(X, T) > 0).all() and len(F) == 12
    assert tet_volumes(X, T).sum() == pytest.approx(signed_volume(X, F))
    assert refine.flat_tets(len(X), T, F, L).tolist() == [False] * 6 + [True]
    assert len(refine.tied_edges(len(X), T, F, L)[0]) == 0  # the tied-edge rule does not see it


@pytest.mark.parametrize("ids, flat", [
    ([[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]], False),  # all free
    ([[0, 0, 0], [1, 0, 0], [2, 1, 1], [3, 1, 1]], True),   # two vertices on each of two parallel lines
    ([[0, 0, 0], [1, 1, 0], [2, 2, 0], [3, 3, 0]], True),   # all four in one plane class
    ([[0, 0, 0], [1, 1, 0], [2, 2, 0], [3, 3, 1]], False),  # a face in a plane, apex off it
    ([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 3, 3]], True),   # three vertices on one line
    ([[0, 0, 0], [1, 0, 0], [2, 2, 2], [3, 3, 3]], False),  # one edge on a line
    ([[0, 0, 0], [1, 1, 0], [2, 1, 1], [3, 0, 1]], False),  # one vertex on each edge line of a box
])
def test_flat_in_parametrisation_of_hand_picked_patterns(ids, flat):
    assert refine.flat_in_parametrisation(np.array([ids])).tolist() == [flat]


def test_flat_table_agrees_with_random_determinants():
    """Exact rule = 'the determinant vanishes for random values of the variables' (generic check)."""
    rng = np.random.default_rng(0)
    V = rng.integers(0, 3, size=(4000, 4, 3))
    vals = rng.standard_normal((4000, 3, 3))
    P = np.take_along_axis(vals[:, None, :, :].repeat(4, 1), V[..., None], axis=3)[..., 0]  # (n, 4, 3)
    det = np.linalg.det(P[:, 1:] - P[:, :1])
    assert np.array_equal(refine.flat_in_parametrisation(V), np.abs(det) < 1e-9)


def test_refine_for_polycube_splits_the_edge_between_the_two_lines():
    X, T, F, L = twisted_box()
    Y = X + 1.0
    ref = refine.refine_for_polycube(X, T, F, L, attributes=(Y,))
    res = ref.mesh
    assert ref.n_flat_split == 1 and ref.n_face_splits == 0 and ref.n_flat_left == 0 and ref.n_tied_left == 0
    assert len(res.X) == 9 and np.allclose(res.attributes[0], res.X + 1.0)
    assert (tet_volumes(res.X, res.T) > 0).all()
    assert tet_volumes(res.X, res.T).sum() == pytest.approx(tet_volumes(X, T).sum())
    assert not refine.flat_tets(len(res.X), res.T, res.F, res.L).any()


def test_split_tets_inserts_centroids():
    X, T, F, L = twisted_box()
    res = refine.split_tets(X, T, F, L, [6], attributes=(2 * X,))
    assert len(res.T) == 10 and len(res.X) == 9 and res.n_split == 1
    assert np.allclose(res.X[8], X[T[6]].mean(axis=0)) and np.allclose(res.attributes[0][8], 2 * res.X[8])
    assert (tet_volumes(res.X, res.T) > 0).all()
    assert tet_volumes(res.X, res.T).sum() == pytest.approx(tet_volumes(X, T).sum())
    assert np.array_equal(res.F, F)
    # the centroid is free in all axes and no face of the flat tet is forced degenerate: no flat child
    assert not refine.flat_tets(len(res.X), res.T, res.F, res.L).any()


def capped_box():
    """A unit box (tetgen) with a cap tet on one top face: the cap's three outer faces are +Z, so its four
    vertices share one plane class (forced flat) and all six of its edges are +Z chart edges (the one
    fold of cinolib_bunny's polycube). Returns X, T, F, L and the cap's tet id and apex."""
    V, F0 = box((1.0, 1.0, 1.0), edge=0.25)
    r = tetrahedralize(V, F0, backend="tetgen", edge_length_rel=1.5)
    centre = r.X[r.F].mean(axis=1)
    top = int(np.flatnonzero(np.isclose(centre[:, 2], 1.0))[0])
    apex = len(r.X)
    X = np.vstack([r.X, centre[top] + [0.0, 0.0, 0.02]])
    a, b, c = r.F[top]
    T = np.vstack([r.T, [[a, b, c, apex]]]).astype(np.int32)  # (a, b, c) is outward: the apex above it
    F, _, _ = adjacency.boundary_facets(T)
    N, _ = face_normals(X, F)
    L = labels.closest(N)
    L[(F == apex).any(axis=1)] = PZ
    return X, T, F, L, len(T) - 1, apex


def test_a_flat_cap_gets_its_interior_face_split_and_can_then_have_volume():
    X, T, F, L, cap, apex = capped_box()
    assert tet_volumes(X, T).min() > 0 and np.flatnonzero(refine.flat_tets(len(X), T, F, L)).tolist() == [cap]
    ref = refine.refine_for_polycube(X, T, F, L, attributes=(X + 1.0,))
    res = ref.mesh
    assert ref.n_face_splits == 1 and ref.n_flat_split == 0 and ref.n_flat_left == 0
    assert len(res.T) == len(T) + 4 and len(res.X) == len(X) + 1 and np.array_equal(res.F, F)
    face = T[cap, :3]
    assert np.allclose(res.X[-1], X[face].mean(axis=0)) and np.allclose(res.attributes[0], res.X + 1.0)
    assert (tet_volumes(res.X, res.T) > 0).all()
    assert tet_volumes(res.X, res.T).sum() == pytest.approx(tet_volumes(X, T).sum())
    # a polycube puts the apex in the plane of its chart; the new point, a little below, keeps every tet
    # positive (the four children of a centroid would sum to the cap's volume, zero)
    P = res.X.copy()
    P[apex, 2] = 1.0
    P[-1, 2] = 0.98
    assert (tet_volumes(P, res.T) > 0).all()


def test_split_faces_splits_each_tet_once_per_call():
    X, T, F, L, cap, _ = capped_box()
    neighbour = [t for t in range(len(T) - 1) if np.isin(T[cap, :3], T[t]).all()]
    res = refine.split_faces(X, T, F, L, [cap, *neighbour])  # both tets hold the cap's interior face
    assert len(neighbour) == 1 and res.n_split == 1 and len(res.T) == len(T) + 4
    lone = T[:1]
    none = refine.split_faces(X, lone, F[:0], L[:0], [0])  # a lone tet has no interior face
    assert none.n_split == 0 and np.array_equal(none.T, lone)
