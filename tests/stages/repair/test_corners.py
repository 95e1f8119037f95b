"""Splitting of strictly invalid corners (stages/repair/_corners.py, algorithm.md §4.5.6, §5.2 V3s)."""
import numpy as np

from stages.mesh import labels, shapes
from stages.mesh.adjacency import face_adjacency
from stages.mesh.simplices import face_normals
from stages.mesh.validity import check_labeling
from stages.repair._corners import split_corners


def test_screw_thread_start_corners_are_split():
    V, F = shapes.screw(turns=2)
    L = labels.closest(face_normals(V, F)[0])
    before = check_labeling(V, F, L)
    assert before.valid_relaxed and not before.valid and before.invalid_corners > 0
    TT, _ = face_adjacency(F)
    L2, n = split_corners(V, F, L, TT)
    after = check_labeling(V, F, L2)
    assert after.valid and n == before.invalid_corners
    # one vertex ring per corner, no new chart: a small, local edit
    assert 0 < (L2 != L).sum() <= 4 * n and after.charts == before.charts
    assert L.dtype == L2.dtype == np.int8


def test_valid_labelling_is_untouched():
    V, F = shapes.l_block()
    L = labels.closest(face_normals(V, F)[0])
    TT, _ = face_adjacency(F)
    L2, n = split_corners(V, F, L, TT)
    assert n == 0 and np.array_equal(L2, L)
