"""Ascending-loop witness (stages/repair/_witness.py, algorithm.md §4.4)."""
from stages.mesh import labels, shapes
from stages.mesh.simplices import face_normals
from stages.repair._witness import ascending_loops


def test_ring_ramp_is_the_witness():
    V, F = shapes.square_ring()
    L = labels.closest(face_normals(V, F)[0])
    w = ascending_loops(V, F, L, 2)
    assert w.n_loops == 1
    assert set(L[w.horizontal_faces].tolist()) == {4}  # the +Z ramp chart
    C = V[F[w.wall_faces]].mean(axis=1)
    assert (abs(C[:, 0] - 1.5) < 1e-9).any()  # through the -X step wall (plane x = 1.5)
    assert set(L[w.wall_faces].tolist()) <= {1, 2, 3}  # and walls that climb along the ramp, never +X


def test_no_loop_on_polycubes():
    for shape in ("box", "l_block", "staircase"):
        V, F = getattr(shapes, shape)()
        L = labels.closest(face_normals(V, F)[0])
        assert all(ascending_loops(V, F, L, d).n_loops == 0 for d in range(3))
