"""Collars around tube openings (stages/repair/_collar.py) and the closed sharp loops they start from."""
import numpy as np

from stages.mesh import adjacency, labels, shapes
from stages.mesh.label_cleanup import invalidity_count
from stages.mesh.sharp_edges import closed_sharp_loops
from stages.mesh.simplices import face_normals
from stages.repair._collar import tube_collars, tube_openings
from stages.repair._opposite import opposite_edges


def ring_with_opposite_rim():
    """A plain square ring whose top faces along the +X hole wall's rim are labelled -X, as a grazing
    hole's surroundings are: a tube of axis Z whose top rim carries opposite labels."""
    V, F = shapes.square_ring(drop=0.0, edge=0.1)
    L = labels.closest(face_normals(V, F)[0])
    TT, _ = adjacency.face_adjacency(F)
    C = V[F].mean(axis=1)
    # the +X hole wall is x = 1 (w = 1, hole [1, 2]^2); its top rim runs along x = 1, z = 1.2
    rim_side = (L == 4) & (np.abs(C[:, 0] - 0.95) < 0.05) & (C[:, 1] > 1.0) & (C[:, 1] < 2.0)
    L[rim_side] = 1
    return V, F, L, TT, C


def test_square_ring_has_two_hole_rims_and_no_outer_loop():
    V, F = shapes.square_ring(drop=0.0, edge=0.1)
    loops = closed_sharp_loops(V, F)
    assert len(loops) == 2  # the outer rims meet the outer walls' vertical edges: valence 3 at corners
    for loop in loops:
        assert len(np.unique(loop)) == len(loop)
        steps = np.linalg.norm(V[np.roll(loop, -1)] - V[loop], axis=1)
        assert steps.max() < 0.15  # consecutive vertices are neighbours along the rim
        ring = V[loop]
        assert np.ptp(ring[:, 2]) < 1e-9 and np.allclose(ring[:, :2].min(axis=0), 1.0)
    assert closed_sharp_loops(*shapes.box()) == []  # a box's edges meet three at every corner


def test_collar_gives_the_rim_one_chart_of_the_tube_axis():
    V, F, L, TT, C = ring_with_opposite_rim()
    assert len(opposite_edges(F, L, TT)) > 0
    openings = tube_openings(V, F, L)
    assert len(openings) == 1
    collar, label = openings[0]
    assert label == 4  # the tube runs along Z and the top faces +Z
    assert (C[collar, 2] > 1.2 - 1e-9).all()  # the top only: the walls keep their labels
    dist = np.maximum(np.abs(C[collar, :2] - 1.5).max(axis=1) - 0.5, 0.0)  # to the square rim
    assert dist.max() <= 0.5 + 0.1  # within the hole's half width, the tube's radius
    L2, n = tube_collars(V, F, L, lambda Lx: invalidity_count(V, F, Lx, TT)[0])
    assert n == 1
    assert len(opposite_edges(F, L2, TT)) == 0
    assert (L2[C[:, 2] < 1.2 - 1e-9] == L[C[:, 2] < 1.2 - 1e-9]).all()


def test_no_collar_without_opposite_labels_across_the_rim():
    V, F = shapes.square_ring(drop=0.0, edge=0.1)
    L = labels.closest(face_normals(V, F)[0])
    assert tube_openings(V, F, L) == []
    L2, n = tube_collars(V, F, L, lambda Lx: 0)
    assert n == 0 and np.array_equal(L, L2)
