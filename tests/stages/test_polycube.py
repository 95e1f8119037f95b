"""Tests of the polycube (position-driven) deformation stage (stages/polycube.py)."""
import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

from stages.mesh import labels, shapes
from stages.mesh.errors import InvalidLabelingError, UntangleError
from stages.mesh.simplices import face_normals, tet_volumes
from stages.polycube import PolycubeResult, polycube
from stages.tetrahedralize import tetrahedralize


def tets(V, F):
    r = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    return r.X, r.T, r.F


def closest_labels(P, F):
    N, _ = face_normals(P, F)
    return labels.closest(N)


def chart_spread(res):
    """Max over charts of the spread of the chart coordinate along its axis (absolute)."""
    ax = labels.axis(res.L)
    coord = res.Xp[res.F, ax[:, None]]
    nC = res.face2chart.max() + 1
    hi = np.full(nC, -np.inf)
    lo = np.full(nC, np.inf)
    np.maximum.at(hi, res.face2chart, coord.max(axis=1))
    np.minimum.at(lo, res.face2chart, coord.min(axis=1))
    return float((hi - lo).max())


def assert_valid_polycube(res, diag):
    assert res.metrics.inverted_tets == 0 and res.metrics.flipped_boundary_faces == 0
    assert (tet_volumes(res.Xp, res.T) > 0).all()
    N, _ = face_normals(res.Xp, res.F)
    assert (labels.fidelity(N, res.L) > 1 - 1e-9).all()  # every face is exactly axis-aligned, outward
    assert chart_spread(res) <= 1e-9 * diag
    assert res.metrics.max_nonplanarity_rel <= 1e-9


@pytest.mark.parametrize("make", [lambda: shapes.box((2.0, 1.0, 0.6), edge=0.15), shapes.l_block,
                                  shapes.staircase], ids=["box", "l_block", "staircase"])
def test_axis_aligned_polycubes_are_kept(make):
    X, T, F = tets(*make())
    L = closest_labels(X, F)
    res = polycube(X, T, F, L, X)
    diag = float(np.linalg.norm(np.ptp(X, axis=0)))
    assert_valid_polycube(res, diag)
    assert res.metrics.n_split_edges == 0 and not res.metrics.untangled
    assert np.abs(res.Xp - X).max() <= 1e-9 * diag  # already a polycube: Xp = X
    assert res.metrics.max_distortion == pytest.approx(1.0, abs=1e-9)
    nC = res.metrics.n_charts
    assert res.chart_plane.shape == (nC,) and res.metrics.n_charts_planes <= nC


def test_rotated_box_with_labels_of_the_unrotated_shape():
    V, F = shapes.box((1.0, 0.7, 0.5), edge=0.1)
    Vr, Fr = shapes.rotated(V, F, axis=(1, 2, 3), degrees=30)
    X, T, Fb = tets(Vr, Fr)
    Y, _ = shapes.rotated(X, np.zeros((0, 3), np.int32), axis=(1, 2, 3), degrees=-30)  # Y = X rotated back
    L = closest_labels(Y, Fb)
    res = polycube(X, T, Fb, L, Y)
    diag = float(np.linalg.norm(np.ptp(X, axis=0)))
    assert_valid_polycube(res, diag)
    assert res.metrics.n_charts == 6
    assert res.metrics.max_distortion == pytest.approx(1.0, abs=1e-6)  # a rigid motion of X
    shift = (res.Xp - Y).mean(axis=0)
    assert np.abs(res.Xp - Y - shift).max() <= 1e-6 * diag


def test_thin_plate_keeps_positive_thickness():
    X, T, F = tets(*shapes.thin_plate())
    L = closest_labels(X, F)
    res = polycube(X, T, F, L, X + 0.01 * np.sin(7 * X))  # a perturbed start, not the answer
    diag = float(np.linalg.norm(np.ptp(X, axis=0)))
    assert_valid_polycube(res, diag)
    top = res.Xp[res.F[res.L == 4].ravel(), 2].min()
    bottom = res.Xp[res.F[res.L == 5].ravel(), 2].max()
    assert top - bottom > 0.5 * 0.05  # thickness 0.05 in X, kept to within a factor 2


def test_torus_closest_labels_give_a_valid_polycube():
    """The torus with closest-axis labels on X (10 charts) needs neither splitting nor untangling."""
    X, T, F = tets(*shapes.torus(edge=0.2))
    L = closest_labels(X, F)
    res = polycube(X, T, F, L, X)
    assert_valid_polycube(res, float(np.linalg.norm(np.ptp(X, axis=0))))
    assert res.metrics.n_charts == 10
    assert res.metrics.min_det_ratio > 0


def test_sphere_splits_tied_edges_and_reports_inversions_when_untangling_is_off():
    X, T, F = tets(*shapes.sphere(edge=0.2))
    L = closest_labels(X, F)
    with pytest.raises(UntangleError, match="inverted tets") as info:
        polycube(X, T, F, L, X, untangle=False)
    assert info.value.n_inverted > 0 and len(info.value.charts) > 0
    assert set(info.value.labels) <= set(labels.NAMES)


@pytest.mark.slow
def test_sphere_is_untangled_after_splitting_around_the_left_over_inversions():
    """Closest-axis labels on a coarse sphere: untangling leaves 2 tets wedged against a polycube edge
    inverted (both with two fixed chain vertices); splitting their interior edges and solving again
    removes them."""
    X, T, F = tets(*shapes.sphere(edge=0.2))
    L = closest_labels(X, F)
    with pytest.raises(UntangleError, match="inverted tets") as info:
        polycube(X, T, F, L, X, refine_retries=0)
    assert 0 < info.value.n_inverted <= 4 and info.value.charts
    res = polycube(X, T, F, L, X)
    assert_valid_polycube(res, 2.0)
    assert res.metrics.refine_retries_used == 1 and len(res.X) > len(X)
    # the retry starts from the failed attempt's polycube, where only the split folds are left to undo
    # (2 eps rounds; solving again from ARAP took 9)
    assert res.metrics.untangle_rounds <= 3


@pytest.mark.slow
def test_sphere_with_deform_and_graphcut_labels_is_untangled():
    """The upstream path (deform -> graph-cut label, 6 charts): ARAP folds a few tets, the untangler
    removes every inversion and the charts stay exactly planar."""
    from stages.deform import deform
    from stages.label import label

    X, T, F = tets(*shapes.sphere(edge=0.2))
    Y = deform(X, T, F).Y
    lab = label(Y, F, X)
    assert lab.metrics.labeling.valid
    res = polycube(X, T, F, lab.L, Y)
    assert_valid_polycube(res, 2.0)
    assert res.metrics.n_charts == 6
    assert res.metrics.n_inverted_before_untangle > 0 and res.metrics.untangled
    assert res.metrics.min_det_ratio > 0


def test_forced_flat_tet_is_refined_into_a_valid_polycube():
    """The twisted one-element box: the gap tet has two vertices on the (-Y,-Z) edge line and two on
    the (+Y,+Z) one, so its volume is zero for every value of the class variables (the hexme_i11o_s1
    failure, det -1e-16). Refining it gives a valid polycube; without refinement a clear error."""
    from tests.stages.mesh.test_refine import twisted_box

    X, T, F, L = twisted_box()
    with pytest.raises(UntangleError, match="1 of the inverted tets are forced flat") as info:
        polycube(X, T, F, L, X, split_flat=False, refine_retries=0)
    assert info.value.n_inverted == 1 and info.value.n_forced_flat == 1
    res = polycube(X, T, F, L, X)
    assert_valid_polycube(res, float(np.linalg.norm(np.ptp(X, axis=0))))
    m = res.metrics
    assert m.n_flat_split_edges == 1 and m.n_flat_tets_left == 0 and m.n_face_splits == 0
    assert m.n_frozen_tets_split == 0 and len(res.X) == len(X) + 1 and m.min_det_ratio > 0


def test_frozen_tets_are_refined():
    """A tet whose 4 vertices lie on chart boundaries has all 12 coordinates fixed while untangling
    (likewise a face with its 3 vertices on chart boundaries: its ghost tet is fixed); its longest
    interior (chart-interior) edge is split so that a free vertex can fix its sign (hexme_n10o_qtorus_cyl)."""
    from stages.polycube import _frozen_tets, _split_frozen
    from tests.stages.mesh.test_refine import twisted_box

    X, T, F, L = twisted_box()  # every vertex is a box corner: everything is frozen
    tets_frozen, faces_frozen = _frozen_tets(X, T, F, L)
    assert tets_frozen.all() and faces_frozen.all()
    # at the start only the forced-flat tet is degenerate (the others start positive and stay so)
    assert _frozen_tets(X, T, F, L, X)[0].tolist() == [False] * 6 + [True]
    X2, T2, F2, L2, (Y2,), k = _split_frozen(X, T, F, L, (X + 1.0,), tets_frozen, faces_frozen)
    assert k > 0 and np.allclose(Y2, X2 + 1.0) and (tet_volumes(X2, T2) > 0).all()
    tets_frozen, faces_frozen = _frozen_tets(X2, T2, F2, L2)
    assert not tets_frozen.any() and faces_frozen.sum() < len(F)


@pytest.mark.parametrize("rings", [1, 3, 1000])
def test_local_untangling_of_a_folded_interior_vertex(rings):
    """A start with one interior vertex pushed through its neighbours (iterations=0, so ARAP keeps it):
    the fold-over is untangled in a few rings around it, whatever ``untangle_rings``."""
    X, T, F = tets(*shapes.box((1.0, 1.0, 1.0), edge=0.2))
    L = closest_labels(X, F)
    inner = np.setdiff1d(np.arange(len(X)), F.ravel())
    v = inner[np.argmin(np.linalg.norm(X[inner] - 0.5, axis=1))]
    Y = X.copy()
    Y[v] += np.array([0.35, 0.2, 0.1])
    assert (tet_volumes(Y, T) <= 0).any()
    res = polycube(X, T, F, L, Y, iterations=0, untangle_rings=rings)
    assert_valid_polycube(res, float(np.sqrt(3.0)))
    assert res.metrics.untangled and res.metrics.n_inverted_before_untangle > 0


@pytest.mark.parametrize("rings, passes", [(1, 2), (1000, 1)])
def test_a_local_pass_over_most_of_the_mesh_is_not_repeated_on_the_whole(monkeypatch, rings, passes):
    """An untangler that cannot undo the fold (stubbed: returns its start) gets a second, whole-mesh pass
    only when the local region held at most LOCAL_MAX_FRACTION of the tets; the polycube then fails."""
    import stages.polycube as pc

    X, T, F = tets(*shapes.box((3.0, 1.0, 1.0), edge=0.2))  # the fold at one end
    L = closest_labels(X, F)
    inner = np.setdiff1d(np.arange(len(X)), F.ravel())
    Y = X.copy()
    Y[inner[np.argmin(np.linalg.norm(X[inner] - 0.5, axis=1))]] += np.array([0.35, 0.2, 0.1])
    sizes = []

    def stuck(T_, G, w, B, c, z0, **kw):
        sizes.append(len(T_))
        return SimpleNamespace(z=z0, rounds=1)

    monkeypatch.setattr(pc.elliptic, "untangle", stuck)
    with pytest.raises(UntangleError):
        polycube(X, T, F, L, Y, iterations=0, untangle_rings=rings, refine_retries=0)
    assert len(sizes) == passes
    if passes == 2:  # a small local pass, then the whole mesh (tets and ghost tets)
        assert sizes[0] <= pc.LOCAL_MAX_FRACTION * sizes[1] and sizes[1] == len(T) + len(F)


def test_opposite_labels_in_one_plane_class_are_rejected():
    X, T, F = tets(*shapes.box((1.0, 1.0, 1.0), edge=0.25))
    L = closest_labels(X, F)
    f = np.flatnonzero(L == 0)[0]
    L[f] = 1  # a -X face inside the +X chart: +X and -X would be forced coplanar
    with pytest.raises(InvalidLabelingError, match="opposite charts coplanar"):
        polycube(X, T, F, L, X)


def test_inputs_unchanged_and_result_types():
    X, T, F = tets(*shapes.l_block())
    L = closest_labels(X, F)
    Y = X + 0.01
    copies = [a.copy() for a in (X, T, F, L, Y)]
    res = polycube(X, T, F, L, Y, iterations=3)
    for a, b in zip((X, T, F, L, Y), copies):
        assert np.array_equal(a, b)
    assert isinstance(res, PolycubeResult)
    assert res.Xp.dtype == np.float64 and res.T.dtype == np.int32 and res.F.dtype == np.int32
    assert res.L.dtype == np.int8 and res.face2chart.dtype == np.int32
    assert all(a.flags.c_contiguous for a in (res.X, res.T, res.F, res.L, res.Xp, res.chart_plane))
    for v in dataclasses.asdict(res.metrics).values():
        assert isinstance(v, (int, float, bool, str, list))
    assert res.Xp is not Y and not np.shares_memory(res.X, X)


@pytest.mark.slow
def test_unrealisable_ring_fails_clearly_and_its_repair_gives_a_polycube():
    """The ring whose top descends all the way round (T3): its closest-axis labels cannot be realised, so
    the stage fails with an UntangleError naming charts (no retry: far too many folds for one), never a
    folded polycube; with the repair's step it deforms without a fold."""
    from stages.repair import repair

    X, T, F = tets(*shapes.square_ring(edge=0.15))
    L = closest_labels(X, F)
    with pytest.raises(UntangleError, match="inverted tets") as info:
        polycube(X, T, F, L, X, max_untangle_rounds=10, untangle_iterations=100)
    assert info.value.n_inverted + info.value.n_flipped > 0 and info.value.charts
    r = repair(X, F, L, X)
    assert r.metrics.steps_inserted >= 1 and r.metrics.infeasible_axes_after == []
    res = polycube(X, T, F, r.L, X)
    assert_valid_polycube(res, float(np.linalg.norm(np.ptp(X, axis=0))))


def test_labels_that_cannot_be_realised_fall_back_to_the_input_labels():
    """A +X and a -X face touching at a vertex of the top force one plane for both (InvalidLabelingError);
    given the labels before the repair (L_input), the stage deforms those instead and says so."""
    V, F0 = shapes.box((1.0, 1.0, 1.0), edge=0.25)
    X, T, F = tets(V, F0)
    good = closest_labels(X, F)
    bad = good.copy()
    top = np.flatnonzero(good == 4)
    inner = top[np.all(np.abs(X[F[top]][:, :, :2] - 0.5) < 0.3, axis=(1, 2))]  # away from the top's edges
    v = np.bincount(F[inner].ravel()).argmax()
    ring = inner[(F[inner] == v).any(axis=1)]
    assert len(ring) >= 4
    bad[ring[0]], bad[ring[2]] = 0, 1
    with pytest.raises(InvalidLabelingError, match="coplanar"):
        polycube(X, T, F, bad, X)
    res = polycube(X, T, F, bad, X, good)
    assert res.metrics.used_input_labels and np.array_equal(res.L, good)
    assert_valid_polycube(res, float(np.sqrt(3.0)))
    with pytest.raises(InvalidLabelingError, match="cannot be realised either"):
        polycube(X, T, F, bad, X, bad[::-1].copy())
    with pytest.raises(InvalidLabelingError):
        polycube(X, T, F, bad, X, good, fall_back_to_input_labels=False)
    assert not polycube(X, T, F, good, X, good).metrics.used_input_labels
