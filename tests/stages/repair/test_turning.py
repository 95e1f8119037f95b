"""Removal of turning points by local relabels (stages/repair/_turning.py, algorithm.md §5.3 V4)."""
import numpy as np

from stages.mesh import labels, shapes
from stages.mesh.adjacency import face_adjacency
from stages.mesh.simplices import face_normals
from stages.mesh.validity import check_labeling
from stages.repair._turning import remove_turning_points


def hooked_box():
    """A box, closest labels, and a +X tongue on the +Y face whose outline turns back down along Z:
    the +X|+Y boundary climbs the edge, runs in, drops 0.4 and climbs again (two turning points)."""
    V, F = shapes.box(size=(2.0, 1.0, 1.0), edge=0.1)
    L = labels.closest(face_normals(V, F)[0])
    c = V[F].mean(axis=1)
    top = L == 2
    hook = top & (c[:, 0] > 1.5) & (c[:, 2] > 0.5) & (c[:, 2] < 0.7)
    hook |= top & (c[:, 0] > 1.5) & (c[:, 0] < 1.7) & (c[:, 2] > 0.1) & (c[:, 2] <= 0.5)
    hooked = L.copy()
    hooked[hook] = 0
    return V, F, L, hooked, hook


def test_a_hooked_boundary_is_straightened_locally():
    V, F, L, hooked, hook = hooked_box()
    before = check_labeling(V, F, hooked)
    assert before.valid and before.turning_points == 2
    TT, _ = face_adjacency(F)
    given = hooked.copy()
    out, n = remove_turning_points(V, F, hooked, TT)
    after = check_labeling(V, F, out)
    assert after.turning_points == 0 and after.valid and n == 1
    # only faces within three vertex rings (0.1 apart) of the tongue change, all to +X or +Y
    changed = np.flatnonzero(out != hooked)
    centres = V[F].mean(axis=1)
    gap = np.linalg.norm(centres[changed][:, None] - centres[hook][None], axis=2).min(axis=1)
    assert changed.size and gap.max() < 0.35 and set(out[changed].tolist()) <= {0, 2}
    assert out.dtype == np.int8 and np.array_equal(hooked, given)  # the input is not modified


def test_rejected_edits_leave_the_labels_alone():
    V, F, _, hooked, _ = hooked_box()
    TT, _ = face_adjacency(F)
    seen = []
    out, n = remove_turning_points(V, F, hooked, TT, accept=lambda Lx: seen.append(Lx.copy()) and False)
    assert n == 0 and np.array_equal(out, hooked) and seen  # candidates were offered, none was kept


def test_a_monotone_labelling_is_untouched():
    V, F = shapes.l_block()
    L = labels.closest(face_normals(V, F)[0])
    TT, _ = face_adjacency(F)
    out, n = remove_turning_points(V, F, L, TT)
    assert n == 0 and np.array_equal(out, L)
