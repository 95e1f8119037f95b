import numpy as np
import pytest
import trimesh

from stages.mesh import shapes
from stages.mesh.sharp_edges import angle_bounds, interior_dihedrals, sharpest_edge_at


@pytest.fixture(scope="module")
def wedge():
    """A prism over a triangle of angles 30, 75 and 75 degrees, the 30 degree apex edge along z at the origin."""
    half = np.tan(np.radians(15.0))
    tri = np.array([[0.0, 0.0], [1.0, -half], [1.0, half]])
    hull = trimesh.convex.convex_hull(np.vstack([np.c_[tri, np.zeros(3)], np.c_[tri, np.ones(3)]]))
    return np.asarray(hull.vertices), np.asarray(hull.faces)


def test_interior_dihedrals_of_a_wedge_and_of_it_turned_inside_out(wedge):
    X, F = wedge
    E, degrees = interior_dihedrals(X, F)
    assert len(E) == len(trimesh.Trimesh(X, F, process=False).edges_unique)
    sharp = np.sort(degrees[degrees < 179.0])
    assert np.allclose(sharp, [30.0, 75.0, 75.0] + [90.0] * 6)  # the side edges; the caps meet the sides at 90
    apex = E[np.argmin(degrees)]
    assert np.allclose(X[apex][:, :2], 0.0)
    _, inside_out = interior_dihedrals(X, F[:, ::-1])
    assert np.allclose(np.sort(inside_out)[-9:], np.sort(360.0 - sharp))  # every edge concave


def test_the_sharpest_edge_a_hex_corner_lies_on(wedge):
    X, F = wedge
    cube = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    at_apex = 0.1 * cube + [0.0, -0.05, 0.4]
    at_apex[[0, 4], 1] = 0.0                     # corners 0 and 4 on the apex edge (x = y = 0)
    assert sharpest_edge_at(at_apex, np.arange(8), X, F) == pytest.approx(30.0)
    inside = 0.1 * cube + [0.5, -0.05, 0.4]    # in the middle of the wedge: on no edge
    assert sharpest_edge_at(inside, np.arange(8), X, F) == 180.0
    V, T = shapes.box((1.0, 1.0, 1.0), edge=0.5)
    assert sharpest_edge_at(cube, np.arange(8), V, T) == pytest.approx(90.0)  # the box itself: on its edges


def test_angle_bounds_are_the_sines_of_the_angle_and_of_its_half():
    assert angle_bounds(60.0) == pytest.approx((np.sqrt(3) / 2, 0.5))
    assert angle_bounds(28.6)[1] == pytest.approx(0.247, abs=1e-3)  # hexme_n10o's sharpest rim edge
