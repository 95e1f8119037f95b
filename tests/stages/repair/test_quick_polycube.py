"""Fast surface polycube (stages/repair/_quick_polycube.py, algorithm.md §4.2)."""
import numpy as np

from stages.mesh import labels, shapes
from stages.mesh.simplices import face_normals
from stages.repair._quick_polycube import quick_polycube


def closest(V, F):
    return labels.closest(face_normals(V, F)[0])


def test_box_is_its_own_polycube():
    V, F = shapes.box()
    q = quick_polycube(V, F, closest(V, F))
    assert q.n_flipped == 0
    assert np.abs(q.P - V).max() < 1e-9  # an axis-aligned box already is a polycube


def test_charts_come_out_flat():
    V, F = shapes.square_ring()
    L = closest(V, F)
    q = quick_polycube(V, F, L)
    top = L == 4
    assert np.ptp(q.P[F[top], 2]) < 1e-9  # the tilted ramp top is flattened to one height


def test_missing_step_collapses_the_wall():
    # the ring's step wall has its top and bottom in one chart: the polycube squashes it
    V, F = shapes.square_ring()
    L = closest(V, F)
    q = quick_polycube(V, F, L)
    wall = (L == 1) & (np.abs(V[F].mean(axis=1)[:, 0] - 1.5) < 1e-9)  # the step plane x = w + hole/2
    assert wall.any()
    assert q.flipped[wall].mean() > 0.5  # rows inside the wall keep some height: folded, not all flat
    assert q.n_flipped < 0.02 * len(F)  # and nothing else


def test_flips_are_attributed_to_the_collapsing_axis():
    from stages.repair._quick_polycube import flipped_per_axis

    V, F = shapes.square_ring()
    L = closest(V, F)
    q = quick_polycube(V, F, L)
    per_axis = flipped_per_axis(V, F, L, q.P)
    assert per_axis.shape == (3, len(F))
    assert per_axis[2].sum() >= 0.9 * q.n_flipped and per_axis[:2].sum() == 0  # the Z step is missing
    assert not (per_axis[2] & (labels.axis(L) == 2)).any()
    box_V, box_F = shapes.box()
    box_L = closest(box_V, box_F)
    assert not flipped_per_axis(box_V, box_F, box_L, quick_polycube(box_V, box_F, box_L).P).any()
