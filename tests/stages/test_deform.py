"""Tests of stage deform (algorithm.md §2.0–2.1) and its orientation helper, on shapes built in code."""
import json

import numpy as np
import pytest

from stages import orient
from stages.deform import DeformResult, alignment_error, deform
from stages.mesh import shapes
from stages.mesh.errors import InvalidMeshError
from stages.mesh.simplices import face_normals, rotvec_to_matrix, tet_volumes
from stages.tetrahedralize import tetrahedralize

SKEW = (1.0, 2.0, 3.0)


def _tets(V, F):
    return tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)


@pytest.fixture(scope="module")
def box():
    return _tets(*shapes.box(edge=0.2))


@pytest.fixture(scope="module")
def rotated_box():
    return _tets(*shapes.rotated(*shapes.box(edge=0.2), axis=SKEW, degrees=20.0))


@pytest.fixture(scope="module")
def sphere():
    return _tets(*shapes.sphere(edge=0.15))


@pytest.fixture(scope="module")
def torus():
    return _tets(*shapes.torus(edge=0.2))


@pytest.fixture(scope="module")
def rotated_l_block():
    return _tets(*shapes.rotated(*shapes.l_block(edge=0.1), axis=SKEW, degrees=15.0))


def _diag(X):
    return float(np.linalg.norm(X.max(0) - X.min(0)))


def _min_volume_ratio(r, Y):
    return float((tet_volumes(Y, r.T) / tet_volumes(r.X, r.T)).min())


def test_axis_aligned_box_is_left_alone(box):
    d = deform(box.X, box.T, box.F)
    assert isinstance(d, DeformResult)
    # already aligned: no iteration, no rotation, Y equals X up to round-off
    assert np.abs(d.Y - box.X).max() < 1e-9 * _diag(box.X)
    assert d.metrics.alignment_error_after < 1e-12
    assert d.metrics.aligned_area_10deg == pytest.approx(1.0)
    assert d.metrics.orientation_applied is False
    assert d.metrics.converged and d.metrics.stop_reason == "aligned"
    assert d.Y.dtype == np.float64 and d.Y.flags.c_contiguous and d.Y.shape == box.X.shape


@pytest.mark.parametrize("mode", ["auto", "on"])
def test_rotated_box_is_turned_back(rotated_box, mode):
    d = deform(rotated_box.X, rotated_box.T, rotated_box.F, orient=mode)
    m = d.metrics
    assert m.alignment_error_before > 0.02
    assert m.alignment_error_after < 1e-2
    assert m.inverted_tets == 0 and _min_volume_ratio(rotated_box, d.Y) > 0
    assert m.orientation_applied is True
    # the best rotation is the inverse of the 20° turn (its cube-equivalent closest to I)
    assert m.orientation_angle_deg == pytest.approx(20.0, abs=0.1)
    assert np.allclose(d.R @ d.R.T, np.eye(3), atol=1e-12) and np.linalg.det(d.R) == pytest.approx(1.0)


def test_rotated_box_without_orientation_still_improves(rotated_box):
    d = deform(rotated_box.X, rotated_box.T, rotated_box.F, orient="off")
    m = d.metrics
    assert m.orientation_applied is False and np.array_equal(d.R, np.eye(3))
    assert m.inverted_tets == 0
    # measured: 0.0338 -> 0.0235 on this coarse box (σ_s = 2ℓ̄ is a third of its thickness)
    assert m.alignment_error_after < 0.8 * m.alignment_error_before


def test_sphere_becomes_a_rounded_cube(sphere):
    d = deform(sphere.X, sphere.T, sphere.F)
    m = d.metrics
    # a sphere has no preferred frame: 'auto' must not turn it
    assert m.orientation_applied is False and m.orientation_gain < 0.05
    assert m.inverted_tets == 0 and _min_volume_ratio(sphere, d.Y) > 0
    # measured (edge 0.15, 4.1k tets): 0.169 -> 0.060, 63 % of the area within 10°; bounds leave a margin
    assert m.alignment_error_before > 0.15
    assert m.alignment_error_after < 0.5 * m.alignment_error_before
    assert m.aligned_area_10deg > 0.5
    # volume is kept (uniform rescale each iteration)
    assert tet_volumes(d.Y, sphere.T).sum() == pytest.approx(tet_volumes(sphere.X, sphere.T).sum(), rel=1e-9)


def test_torus_improves_without_inversions(torus):
    d = deform(torus.X, torus.T, torus.F)
    m = d.metrics
    assert m.inverted_tets == 0 and _min_volume_ratio(torus, d.Y) > 0
    # measured (edge 0.2, 4.1k tets): 0.139 -> 0.094, 59 % of the area within 10°
    assert m.alignment_error_after < 0.8 * m.alignment_error_before
    assert m.aligned_area_10deg > 0.45
    assert len(d.log) == m.iterations and m.iterations <= 40
    assert np.all(d.log[:, 2] > 0) and np.all((d.log[:, 1] > 0) & (d.log[:, 1] <= 1))


def test_rotated_l_block(rotated_l_block):
    r = rotated_l_block
    off = deform(r.X, r.T, r.F, orient="off")
    assert off.metrics.inverted_tets == 0 and _min_volume_ratio(r, off.Y) > 0
    # measured: 0.0212 -> 0.0061 (97 % of the area within 10°) without the global rotation
    assert off.metrics.alignment_error_after < 0.5 * off.metrics.alignment_error_before
    auto = deform(r.X, r.T, r.F)
    assert auto.metrics.orientation_applied is True
    assert auto.metrics.alignment_error_after < 1e-2


def test_inputs_unchanged_and_deterministic(torus):
    X, T, F = torus.X.copy(), torus.T.copy(), torus.F.copy()
    a = deform(torus.X, torus.T, torus.F, max_iterations=5)
    b = deform(torus.X, torus.T, torus.F, max_iterations=5)
    assert np.array_equal(torus.X, X) and np.array_equal(torus.T, T) and np.array_equal(torus.F, F)
    assert np.array_equal(a.Y, b.Y) and np.array_equal(a.log, b.log) and a.metrics == b.metrics
    assert not np.shares_memory(a.Y, torus.X)


def test_max_iterations_and_metrics_are_json(torus):
    d = deform(torus.X, torus.T, torus.F, max_iterations=2, stall_tolerance=0.0)
    m = d.metrics
    assert m.iterations == 2 and m.stop_reason == "max_iterations" and m.converged is False
    from dataclasses import asdict

    json.dumps(asdict(m))  # every metric is a JSON scalar
    assert d.log.shape == (2, 3) and d.log.dtype == np.float64


def test_alignment_error_matches_definition():
    V, F = shapes.rotated(*shapes.box(edge=0.5), axis=(0, 0, 1), degrees=30.0)
    err, within10 = alignment_error(V, F)
    # four side faces are 30° off (1 - cos 30°), top and bottom are aligned
    N, A = face_normals(V, F)
    side = np.abs(N[:, 2]) < 0.5
    expected = (1 - np.cos(np.radians(30))) * A[side].sum() / A.sum()
    assert err == pytest.approx(expected, rel=1e-9)
    assert within10 == pytest.approx(A[~side].sum() / A.sum(), rel=1e-9)


def test_best_rotation_recovers_a_known_turn():
    V, F = shapes.box(edge=0.5)
    turn = rotvec_to_matrix(np.radians(25.0) * np.array([SKEW]) / np.linalg.norm(SKEW))[0]
    N, A = face_normals(V @ turn.T, F)
    o = orient.best_rotation(N, A)
    assert np.abs(o.R @ turn - np.eye(3)).max() < 1e-5
    assert o.excess_after < 1e-6 < 0.3 < o.excess_before
    assert orient.rotation_angle_deg(orient.canonical(o.R @ rotvec_to_matrix(np.array([[0, 0, np.pi / 2]]))[0])) \
        == pytest.approx(25.0, abs=1e-3)


@pytest.mark.parametrize(
    "bad, match",
    [
        (dict(T=np.zeros((0, 4), dtype=np.int32)), "needs tets"),
        (dict(F=np.array([[0, 1, 10**6]])), "F references vertices"),
        (dict(X=np.zeros((4, 2))), "X must have shape"),
    ],
)
def test_invalid_input(box, bad, match):
    args = dict(X=box.X, T=box.T, F=box.F) | bad
    with pytest.raises(InvalidMeshError, match=match):
        deform(args["X"], args["T"], args["F"])


def test_invalid_parameters(box):
    with pytest.raises(ValueError, match="orient must be one of"):
        deform(box.X, box.T, box.F, orient="sometimes")
    with pytest.raises(ValueError, match="step must be in"):
        deform(box.X, box.T, box.F, step=0.0)


def test_inverted_input_tets_are_rejected(box):
    T = box.T.copy()
    T[0] = T[0, [1, 0, 2, 3]]
    with pytest.raises(InvalidMeshError, match="non-positive tets"):
        deform(box.X, T, box.F)
