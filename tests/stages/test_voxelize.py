"""Tests of stages/voxelize.py and stages/quantize.py on axis-aligned shapes that are their own polycube."""
import numpy as np
import pytest

from stages import quantize
from stages.mesh import shapes
from stages.mesh.errors import InvalidMeshError
from stages.mesh.hex_quality import scaled_jacobian
from stages.mesh.labels import closest
from stages.mesh.simplices import face_normals
from stages.tetrahedralize import tetrahedralize
from stages.voxelize import voxelize


def own_polycube(V, F):
    r = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    N, _ = face_normals(r.X, r.F)
    return r, closest(N)


@pytest.mark.parametrize(
    "make, h, n_hex",
    [
        (lambda: shapes.box((2.0, 1.0, 0.6), edge=0.2), 0.2, 150),   # 10 x 5 x 3
        (lambda: shapes.l_block(edge=0.2), 0.2, None),
        (lambda: shapes.staircase(run=0.4, rise=0.4, edge=0.2), 0.2, None),
    ],
)
def test_axis_aligned_shapes_give_exact_unit_grids(make, h, n_hex):
    V, F = make()
    r, L = own_polycube(V, F)
    v = voxelize(r.X, r.T, r.F, L, size=h)
    vol = abs(np.sum(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])))) / 6
    assert v.metrics.n_hex == round(vol / h**3)  # every plane is already a multiple of h
    if n_hex is not None:
        assert v.metrics.n_hex == n_hex
    assert v.metrics.quantization_method == "round"
    assert v.metrics.overlaps == 0 and v.metrics.inverted_tets == 0
    assert np.allclose(v.Xq * h, r.X - r.X.min(axis=0) + np.round(r.X.min(axis=0) / h) * h, atol=1e-9)
    sj = scaled_jacobian(v.points.astype(float), v.H)
    assert np.all(sj == 1.0)
    assert v.H.dtype == np.int32 and v.points.dtype == np.int32 and v.point_tet.dtype == np.int32
    assert np.allclose(v.point_bary.sum(axis=1), 1.0) and v.point_bary.min() >= 0
    # each lattice point is reproduced by its tet and barycentric coordinates
    back = np.einsum("pi,pij->pj", v.point_bary, v.Xq[r.T[v.point_tet]])
    assert np.abs(back - v.points).max() < 1e-9


def test_target_count_sets_the_size():
    V, F = shapes.box((1.0, 1.0, 1.0), edge=0.2)
    r, L = own_polycube(V, F)
    v = voxelize(r.X, r.T, r.F, L, target_count=125)
    assert v.metrics.h == pytest.approx(0.2)
    assert v.metrics.n_hex == 125


def test_default_size_is_the_mean_boundary_edge_unless_that_gives_too_few_hexes():
    V, F = shapes.box((1.0, 1.0, 1.0), edge=0.25)
    r, L = own_polycube(V, F)
    from stages.mesh.simplices import mean_edge_length
    v = voxelize(r.X, r.T, r.F, L, min_count=0)
    assert v.metrics.h == pytest.approx(mean_edge_length(r.X, r.F))
    assert voxelize(r.X, r.T, r.F, L, min_count=10).metrics.h == pytest.approx(mean_edge_length(r.X, r.F))
    floor = voxelize(r.X, r.T, r.F, L)  # the unit box at edge 0.25 has about 64 cells: the minimum count decides
    assert floor.metrics.h == pytest.approx(5000 ** (-1 / 3)) and 0.8 * 5000 <= floor.metrics.n_hex <= 1.2 * 5000


def test_thin_plate_keeps_one_cell_of_thickness():
    # plate 0.05 thick between z = 0.02 and 0.07, h = 0.2: both faces round to 0 -> collapse; MILP keeps 1 layer
    V, F = shapes.thin_plate(size=(1.0, 1.0, 0.05), edge=0.1)
    V = V + [0.0, 0.0, 0.02]
    r, L = own_polycube(V, F)
    v = voxelize(r.X, r.T, r.F, L, size=0.2)
    assert v.metrics.quantization_method == "milp"
    assert v.metrics.rounding_violations >= 1
    assert v.metrics.min_plane_gap >= 1
    assert v.metrics.n_hex == 25  # 5 x 5 x 1
    assert np.ptp(v.points[:, 2]) == 1


def test_milp_collapsing_case_directly():
    # planes 0.0, 0.42, 0.58 (h = 1): rounding puts 0.42 and 0.58 on 0 and 1 fine, but 0.1/0.4 both on 0
    planes = np.array([0.0, 0.1, 0.4, 2.0])
    spans = np.array([[0, 1], [1, 2], [2, 3]])
    ax = quantize.integer_planes(planes, spans, 1.0, method="round")
    assert ax.used_milp and ax.rounding_violations == 2
    assert np.all(np.diff(ax.q) >= 1)
    assert ax.q[0] == 0 and ax.q[-1] - ax.q[0] >= 3
    # non-joined planes may merge: only (0, 3) must be 1 apart
    ax2 = quantize.integer_planes(planes, np.array([[0, 3]]), 1.0, method="milp")
    assert ax2.used_milp and ax2.q.tolist() == [0, 0, 0, 2]


def test_non_planar_chart_is_rejected():
    V, F = shapes.box((1.0, 1.0, 1.0), edge=0.25)
    r, L = own_polycube(V, F)
    Xp = r.X.copy()
    top = np.unique(r.F[L == 4])
    Xp[top[len(top) // 2], 2] += 0.01
    with pytest.raises(InvalidMeshError, match="not a polycube"):
        voxelize(Xp, r.T, r.F, L, size=0.25)


def test_inputs_are_not_mutated():
    V, F = shapes.l_block(edge=0.25)
    r, L = own_polycube(V, F)
    X0, T0, L0 = r.X.copy(), r.T.copy(), L.copy()
    voxelize(r.X, r.T, r.F, L, size=0.25, quantization="milp")
    assert np.array_equal(X0, r.X) and np.array_equal(T0, r.T) and np.array_equal(L0, L)
