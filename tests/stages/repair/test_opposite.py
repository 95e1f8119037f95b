"""Opposite-label separation (stages/repair/_opposite.py, Sokolov-Ray Fig. 6; test T8)."""
import numpy as np

from stages.mesh import adjacency, labels, shapes
from stages.mesh.label_cleanup import invalidity_count
from stages.mesh.simplices import face_normals
from stages.mesh.validity import check_labeling
from stages.repair._opposite import opposite_edges, separate_opposite


def test_thin_plate_side_labelled_like_the_bottom_gets_a_band():  # T8
    V, F = shapes.thin_plate()
    L = labels.closest(face_normals(V, F)[0])
    side = L == 0
    L[side] = 5  # the +X side strip joins the -Z bottom: -Z now touches the +Z top
    TT, _ = adjacency.face_adjacency(F)
    assert len(opposite_edges(F, L, TT)) > 0
    assert check_labeling(V, F, L).invalid_boundaries > 0
    L2, n = separate_opposite(V, F, L, TT, lambda Lx: invalidity_count(V, F, Lx, TT)[0])
    assert n == 1
    assert len(opposite_edges(F, L2, TT)) == 0
    assert (L2[side] == 0).all()  # the band takes the label its geometry fits best
    assert check_labeling(V, F, L2).valid


def test_nothing_to_do_without_opposite_labels():
    V, F = shapes.box()
    L = labels.closest(face_normals(V, F)[0])
    TT, _ = adjacency.face_adjacency(F)
    L2, n = separate_opposite(V, F, L, TT, lambda Lx: 0)
    assert n == 0 and np.array_equal(L, L2)
