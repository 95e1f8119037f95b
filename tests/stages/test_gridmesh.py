"""Tests of stages/gridmesh.py: the grid-based fallback mesher."""
from itertools import product

import numpy as np
import pytest

from stages import gridmesh as gm
from stages.mesh import shapes
from stages.mesh.errors import StageFailedError
from stages.mesh.hex_quality import scaled_jacobian
from stages.mesh.hexmesh import boundary_quads
from stages.postprocess import postprocess


def fan_tets(V, F):
    """A star-shaped surface filled with one tet per face and its centroid (enough for gridmesh's volume)."""
    X = np.vstack([V, V.mean(axis=0)])
    return X, np.column_stack([F[:, [0, 2, 1]], np.full(len(F), len(V))]).astype(np.int32)


def well_composed_everywhere(cells):
    c = np.pad(cells, 1)
    m = c.shape
    code = np.zeros(tuple(k - 1 for k in m), dtype=np.int64)
    for b, (i, j, k) in enumerate(product((0, 1), repeat=3)):
        code |= c[i:m[0] - 1 + i, j:m[1] - 1 + j, k:m[2] - 1 + k].astype(np.int64) << b
    return bool(gm._BLOCK_OK[code].all())


@pytest.mark.parametrize("second", [(1, 1, 0), (1, 1, 1)])
def test_cells_touching_along_an_edge_or_at_a_vertex_only_lose_one(second):
    cells = np.zeros((2, 2, 2), dtype=bool)
    cells[0, 0, 0] = cells[second] = True
    out = gm.well_composed(cells)
    assert out.sum() == 1 and well_composed_everywhere(out)


def test_face_connected_cells_are_kept():
    cells = np.zeros((4, 3, 3), dtype=bool)
    cells[:, 1, 1] = True
    cells[0, :, 1] = True  # an L of face-connected cells
    assert np.array_equal(gm.well_composed(cells), cells)


def test_random_cell_sets_end_well_composed():
    rng = np.random.default_rng(3)
    cells = rng.random((8, 7, 6)) < 0.6
    out = gm.well_composed(cells)
    assert well_composed_everywhere(out) and not (out & ~cells).any() and out.sum() > 0.3 * cells.sum()


@pytest.mark.parametrize("gap_share, kept", [(0.4, 3), (0.0, 1)])
def test_a_broken_block_is_filled_where_that_changes_less_volume(gap_share, kept):
    cells = np.zeros((2, 2, 1), dtype=bool)
    cells[0, 0, 0] = cells[1, 1, 0] = True  # touching along an edge
    inside = np.where(cells, 1.0, gap_share)
    out = gm.well_composed(cells, inside=inside)  # fill one gap cell (0.6 outside) or lose a cell (1.0)
    assert out.sum() == kept and well_composed_everywhere(out)
    assert out[cells].all() == (kept == 3)  # filling keeps both cells


def test_random_cell_sets_with_shares_end_well_composed():
    rng = np.random.default_rng(5)
    share = rng.random((9, 8, 7))
    out = gm.well_composed(share > 0.4, inside=share)
    assert well_composed_everywhere(out) and (out & ~(share > 0.4)).any()


def _diagonal_rod(width):
    V, F = shapes.box((8.0, width, width), edge=0.3)
    c = np.sqrt(0.5)
    return V @ np.array([[c, c, 0.0], [-c, c, 0.0], [0.0, 0.0, 1.0]]).T, F


def test_a_rod_across_the_cells_is_kept_by_filling():
    from stages.mesh.hex_quality import quads_to_triangles, surface_distances

    V, F = _diagonal_rod(1.2)  # its cells' centres inside touch along edges only
    X, T = fan_tets(V, F)

    def distance(r):
        return surface_distances(r.P, quads_to_triangles(boundary_quads(r.H)[0]), V, F)[1].max()

    removed = gm.gridmesh(X, T, F, size=1.0, fill_cells=False)
    assert removed.metrics.n_cells == 1 and distance(removed) > 6.0  # all of the rod but one cell is gone
    filled = gm.gridmesh(X, T, F, size=1.0)
    assert filled.metrics.n_added_for_manifold > 0 and filled.metrics.n_removed_for_manifold == 0
    assert filled.metrics.n_cells > 8 and distance(filled) < 0.5
    q = postprocess(filled.P, filled.H, V, F).metrics.hex
    assert q.inverted == 0 and q.hausdorff_rel < 0.06


def test_block_table_accepts_exactly_the_well_composed_blocks():
    assert gm._BLOCK_OK[0] and gm._BLOCK_OK[255] and gm._BLOCK_OK[0b00000011]  # two face neighbours
    assert not gm._BLOCK_OK[0b10000001]                                         # opposite corners
    for m in np.flatnonzero(~gm._BLOCK_OK):
        assert gm._BLOCK_OK[m & ~gm._BLOCK_REMOVAL[m]] and gm._BLOCK_REMOVAL[m] & m == gm._BLOCK_REMOVAL[m]


def test_sphere_boundary_lies_on_the_surface_and_cells_are_cubes():
    V, F = shapes.sphere(edge=0.1)
    X, T = fan_tets(V, F)
    r = gm.gridmesh(X, T, F, size=0.25)
    m = r.metrics
    assert m.n_hex == m.n_cells + m.n_padding and m.n_removed_for_manifold == 0
    assert abs(m.n_cells - 4.19 / 0.25 ** 3) < 0.2 * 4.19 / 0.25 ** 3  # about vol / h^3 cells
    import igl

    Q, _ = boundary_quads(r.H)
    d2, _, _ = igl.point_mesh_squared_distance(r.P[np.unique(Q)], X, F.astype(np.int64))
    assert np.sqrt(d2.max()) < 1e-7
    inner = ~np.isin(r.H[:m.n_cells], np.unique(r.H[m.n_cells:])).any(axis=1)
    assert inner.sum() > 50 and np.allclose(scaled_jacobian(r.P, r.H[:m.n_cells][inner]), 1.0)
    assert m.n_inverted == 0 and m.min_sj > 0.1


def test_sphere_through_postprocess_is_a_good_mesh():
    V, F = shapes.sphere(edge=0.1)
    X, T = fan_tets(V, F)
    r = gm.gridmesh(X, T, F, size=0.25)
    q = postprocess(r.P, r.H, X, F).metrics.hex
    assert q.inverted == 0 and q.min_scaled_jacobian > 0.5 and q.mean_scaled_jacobian > 0.8
    assert q.hausdorff_rel < 0.01


def test_default_size_is_the_mean_edge_and_target_count_sets_it():
    V, F = shapes.sphere(edge=0.2)
    X, T = fan_tets(V, F)
    a = gm.gridmesh(X, T, F, count_factor=1.0)
    assert abs(a.metrics.size - 0.2) < 0.05
    finer = gm.gridmesh(X, T, F)  # the default count_factor: three times the cells
    assert finer.metrics.size == pytest.approx(a.metrics.size / 3.0 ** (1 / 3))
    assert 2.4 < finer.metrics.n_cells / a.metrics.n_cells < 3.6
    for count in (500, 3000):  # the count holds the padding layer's hexes too
        b = gm.gridmesh(X, T, F, target_count=count)
        assert abs(b.metrics.n_hex - count) < 0.2 * count, (count, b.metrics.n_hex)
        assert b.metrics.n_padding > 0.3 * b.metrics.n_hex  # a sphere this coarse is mostly its boundary
    floor = gm.gridmesh(X, T, F, min_count=1500, count_factor=1.0)  # the mean edge gives fewer cells
    assert floor.metrics.size < a.metrics.size
    assert abs(floor.metrics.n_cells - 1500) < 0.2 * 1500  # cells: the padding layer comes on top
    assert gm.gridmesh(X, T, F, min_count=10, count_factor=1.0).metrics.size == a.metrics.size


def test_the_cell_size_for_a_count_solves_cells_plus_padding():
    h = gm._cell_size_for(1000, 2.0, 9.0)
    assert 2.0 / h**3 + gm.STAIRCASE_AREA * 9.0 / h**2 == pytest.approx(1000)


def test_too_large_cells_fail_clearly():
    V, F = shapes.box((1.0, 1.0, 0.1), edge=0.1)
    X, T = fan_tets(V, F)
    with pytest.raises(StageFailedError, match="no grid cell"):
        gm.gridmesh(X, T, F, size=0.5, depth=0.5)
    with pytest.raises(StageFailedError, match="max_cells"):
        gm.gridmesh(X, T, F, size=0.01, max_cells=1000)
