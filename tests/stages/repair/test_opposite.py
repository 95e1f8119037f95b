"""Opposite-label separation (stages/repair/_opposite.py, Sokolov-Ray Fig. 6; test T8)."""
import numpy as np

from stages.mesh import adjacency, labels, shapes
from stages.mesh.label_cleanup import invalidity_count
from stages.mesh.simplices import face_normals
from stages.mesh.validity import check_labeling
from stages.mesh.refine import plane_classes
from stages.repair._opposite import (coplanar_opposite_touches, opposite_edges, separate_coplanar,
                                     separate_opposite)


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


def one_sign_classes(F, L, nV):
    for d in range(3):
        on = np.flatnonzero(labels.axis(L) == d)
        cls = plane_classes(nV, F, L, d)[F[on, 0]]
        for c in np.unique(cls):
            if len(np.unique(labels.sign(L[on[cls == c]]))) > 1:
                return False
    return True


def test_opposite_charts_touching_at_a_vertex_are_cut_apart():
    """A +X and a -X face meeting only at a vertex of the top: one plane class holds both signs (the
    polycube would make them coplanar: a collapse); one fan relabel separates them."""
    V, F = shapes.box(edge=0.25)
    L = labels.closest(face_normals(V, F)[0])
    TT, _ = adjacency.face_adjacency(F)
    top = np.flatnonzero(L == 4)
    centre = V[F[top]].mean(axis=(0, 1))
    v = F[top].ravel()[np.argmin(np.linalg.norm(V[F[top].ravel()] - centre, axis=1))]
    ring = np.flatnonzero((F == v).any(axis=1))
    a = ring[0]
    b = next(f for f in ring[1:] if not np.isin(TT[a], f).any())  # no shared edge with a
    L[a], L[b] = 0, 1
    touch, axis = coplanar_opposite_touches(F, L, len(V))
    assert touch.tolist() == [v] and axis.tolist() == [0] and not one_sign_classes(F, L, len(V))
    assert len(opposite_edges(F, L, TT)) == 0  # invisible to the edge-based separation
    L2, n = separate_coplanar(V, F, L, TT, lambda Lx: invalidity_count(V, F, Lx, TT)[0])
    assert n == 1 and one_sign_classes(F, L2, len(V))
    assert coplanar_opposite_touches(F, L2, len(V))[0].size == 0
    changed = np.flatnonzero(L2 != L)
    assert changed.size == 1 and changed[0] in (a, b) and L2[changed[0]] == 4  # back to the top's label


def test_an_unfinished_repair_that_cuts_coplanar_touches_is_kept():
    from stages.repair import improves

    assert improves([0, 1], [0, 1], 5, 9, False, False, 16, 0)   # hexme_i05o_m5: 16 touches cut
    assert not improves([0, 1], [0, 1], 5, 9, False, False, 2, 3)
