"""Stages chained as the pipeline chains them, on small shapes (algorithm.md §4.10 T7)."""
import numpy as np
import pytest

from stages.deform import deform
from stages.label import label
from stages.mesh import shapes
from stages.mesh.labels import closest
from stages.mesh.simplices import face_normals
from stages.mesh.validity import check_labeling
from stages.repair import repair
from stages.tetrahedralize import tetrahedralize


@pytest.fixture(scope="module")
def rotated_cube():
    V, F = shapes.box((1.0, 1.0, 1.0), edge=0.125)
    V, F = shapes.rotated(V, F, axis=(0, 0, 1), degrees=45.0)
    # side normals sit exactly between two axes: a 1e-9 jitter decides each face's label at random
    V = V + 1e-9 * np.random.default_rng(0).standard_normal(V.shape)
    r = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    return r.X, r.T, r.F


def test_rotated_cube_needs_the_orientation_step(rotated_cube):
    """T7: closest-axis labels of a cube turned 45 deg about Z are ties, hence invalid; with the
    global orientation of the deform stage the pipeline finds the 6 charts and every axis is feasible."""
    X, T, F = rotated_cube
    raw = check_labeling(X, F, closest(face_normals(X, F)[0]))
    assert not raw.valid and raw.charts > 6

    d = deform(X, T, F, orient="auto")
    assert d.metrics.orientation_applied and d.metrics.inverted_tets == 0
    lab = label(d.Y, F, X)
    assert lab.metrics.labeling.charts == 6 and lab.metrics.labeling.valid
    rep = repair(X, F, lab.L, d.Y)
    assert rep.metrics.infeasible_axes_before == [] and rep.metrics.steps_inserted == 0
    assert np.array_equal(rep.L, lab.L)
