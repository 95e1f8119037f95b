"""Tests of stages/mapback.py: identity map back on a box, and a curved fake polycube (box tets warped)."""
import numpy as np
import pytest

from stages.mapback import mapback
from stages.mesh import shapes
from stages.mesh.hexmesh import boundary_quads
from stages.mesh.labels import closest
from stages.mesh.simplices import face_normals
from stages.tetrahedralize import tetrahedralize
from stages.voxelize import voxelize


def ballish(X, t=0.5):
    """Bijective radial warp of the unit cube towards a ball (t = 0: identity)."""
    Y = X - 0.5
    n2 = np.linalg.norm(Y, axis=1)
    ninf = np.abs(Y).max(axis=1)
    s = np.where(n2 > 0, ninf / np.where(n2 > 0, n2, 1.0), 1.0)
    return 0.5 + Y * (1 - t + t * s)[:, None]


@pytest.fixture(scope="module")
def cube():
    V, F = shapes.box((1.0, 1.0, 1.0), edge=0.125)
    r = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    N, _ = face_normals(r.X, r.F)
    return r, voxelize(r.X, r.T, r.F, closest(N), size=1 / 6)


def test_identity_map_back_is_the_scaled_grid(cube):
    r, v = cube
    m = mapback(r.X, r.T, v.point_tet, v.point_bary, v.H)
    assert np.abs(m.P - v.points / 6.0).max() < 1e-12
    assert m.metrics.min_sj == pytest.approx(1.0) and m.metrics.n_inverted == 0
    assert m.metrics.n_hex == 216 and np.array_equal(m.H, v.H)


def test_boundary_points_land_on_the_input_surface(cube):
    import igl

    r, v = cube
    X = ballish(r.X)
    m = mapback(X, r.T, v.point_tet, v.point_bary, v.H)
    Q, _ = boundary_quads(m.H)
    on = np.unique(Q)
    d2, _, _ = igl.point_mesh_squared_distance(m.P[on], X, r.F.astype(np.int64))
    diag = np.linalg.norm(X.max(0) - X.min(0))
    assert np.sqrt(d2.max()) <= 1e-9 * diag
    assert m.metrics.boundary_distance_rel <= 1e-9
    assert m.metrics.n_inverted == 0 and m.metrics.min_sj > 0.5  # measured 0.736


def test_bad_inputs_are_rejected(cube):
    r, v = cube
    with pytest.raises(ValueError, match="point_tet"):
        mapback(r.X, r.T, np.full_like(v.point_tet, len(r.T)), v.point_bary, v.H)
    with pytest.raises(ValueError, match="point_bary"):
        mapback(r.X, r.T, v.point_tet, v.point_bary[:, :3], v.H)
