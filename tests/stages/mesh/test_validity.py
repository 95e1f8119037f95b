"""Checker unit tests of algorithm.md §5.4 (stages/mesh/validity.py)."""
import time

import numpy as np
import pytest

from stages.mesh import labels, shapes
from stages.mesh.simplices import face_normals
from stages.mesh.validity import (
    LabelingReport,
    check_labeling,
    invalidity,
    labeling_report,
    relaxed_corner_ok,
    strict_corner_ok,
)


def closest_labels(V, F):
    N, _ = face_normals(V, F)
    return labels.closest(N)


def test_report_fields_are_the_agreed_api():
    names = [f for f in LabelingReport.__dataclass_fields__]
    assert names == [
        "charts", "boundaries", "corners", "invalid_charts", "invalid_boundaries", "invalid_corners",
        "invalid_corners_relaxed", "turning_points", "valid", "valid_relaxed", "monotone",
        "min_fidelity", "mean_fidelity",
    ]


def test_box_valid():
    V, F = shapes.box(edge=0.1)
    r = check_labeling(V, F, closest_labels(V, F))
    assert (r.charts, r.boundaries, r.corners) == (6, 12, 8)
    assert r.valid and r.valid_relaxed and r.monotone
    assert invalidity(r) == 0
    assert r.min_fidelity == pytest.approx(1.0) and r.mean_fidelity == pytest.approx(1.0)


def test_box_with_one_triangle_island_breaks_v1():
    V, F = shapes.box(edge=0.1)
    L = closest_labels(V, F)
    top = np.flatnonzero(L == 4)
    c = V[F[top]].mean(axis=1)
    f = top[np.argmin(np.linalg.norm(c[:, :2] - [1.0, 0.5], axis=1))]  # away from the box edges
    L[f] = 2  # +Y inside +Z: not opposite, so only V1 fails
    r, d = labeling_report(V, F, L)
    assert r.charts == 7 and r.invalid_charts == 1 and not r.valid
    assert r.invalid_boundaries == 0 and r.invalid_corners == 0
    assert d.invalid_charts.tolist() == [d.graph.facet2chart[f]]
    assert r.min_fidelity == pytest.approx(0.0, abs=1e-12)


def knife_prism(thickness=0.05):
    """Triangular prism along y with a sharp edge at x = 0 between a (+Z)-ish and a (-Z)-ish face."""
    t = thickness
    sec = np.array([[0, 0], [1, t], [1, -t]], float)  # (x, z), counter-clockwise seen from -y
    V = np.array([[x, y, z] for y in (0.0, 1.0) for x, z in sec])
    F = np.array(
        [[0, 2, 1], [3, 4, 5],            # ends y = 0 (-Y), y = 1 (+Y)
         [0, 1, 4], [0, 4, 3],            # top, normal ~ +Z
         [1, 2, 5], [1, 5, 4],            # back x = 1, +X
         [2, 0, 3], [2, 3, 5]],           # bottom, ~ -Z
        np.int32,
    )
    return V, F


def test_opposite_labels_across_knife_edge_break_v2():
    V, F = knife_prism()
    N, _ = face_normals(V, F)
    assert np.einsum("ij,ij->i", N[:1], [[0, -1, 0]])[0] > 0.99  # orientation sanity: y = 0 end faces -y
    L = labels.closest(N)
    assert L.tolist() == [3, 2, 4, 4, 0, 0, 5, 5]
    r, d = labeling_report(V, F, L)
    assert r.invalid_boundaries == 1 and not r.valid
    b = d.invalid_boundaries[0]
    assert sorted(d.graph.chart_label[d.graph.boundary_charts[b]].tolist()) == [4, 5]
    assert sorted(d.graph.boundary(b).tolist()) == [0, 3]


def pyramid():
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 0.7]], float)
    F = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4], [0, 2, 1], [0, 3, 2]], np.int32)
    return V, F


def test_pyramid_apex_with_four_side_charts_breaks_v3s():
    V, F = pyramid()
    L = np.array([3, 0, 2, 1, 5, 5], np.int8)  # -Y, +X, +Y, -X sides, -Z base
    r, d = labeling_report(V, F, L)
    assert r.corners == 5
    assert 4 in d.invalid_corners.tolist()                 # apex: 4 boundaries, all of axis Z
    assert 4 in d.invalid_corners_relaxed.tolist()         # a single axis with count 4 is invalid in V3r too
    assert r.invalid_boundaries == 0
    assert r.invalid_corners == 1                          # base corners have X, Y, Z
    assert not r.valid


def test_corner_rules_on_counts():
    counts = np.array([[1, 1, 1], [2, 1, 1], [2, 2, 2], [0, 0, 4], [0, 2, 0], [3, 3, 3], [1, 1, 0], [2, 2, 0]])
    opp = np.zeros(len(counts), int)
    assert strict_corner_ok(counts, opp).tolist() == [True, False, False, False, False, False, False, False]
    assert relaxed_corner_ok(counts, opp).tolist() == [True, False, True, False, True, True, False, True]
    assert not relaxed_corner_ok(np.array([[1, 1, 1]]), np.array([1]))[0]


def test_l_block_valid_with_concave_edges():
    V, F = shapes.l_block()
    r = check_labeling(V, F, closest_labels(V, F))
    assert (r.charts, r.boundaries, r.corners) == (8, 18, 12)
    assert r.valid and r.monotone


def test_square_ring_valid_genus_one():
    V, F = shapes.square_ring(drop=0.0)
    r, d = labeling_report(V, F, closest_labels(V, F))
    assert (r.charts, r.boundaries, r.corners) == (10, 24, 16)
    assert r.valid
    # top and bottom annuli have 8 boundaries each (outer and inner loops both counted)
    g = d.graph
    assert sorted(g.chart_boundaries.tolist()) == [4] * 8 + [8, 8]
    # Euler: V - E + F = 2 - 2 genus on the labelling graph (corners, boundaries, charts)
    assert r.corners - r.boundaries + r.charts == 2


def test_closed_loop_boundaries_counted_per_chart():
    """A square annulus of +X on the top of a box: the annulus has two corner-less loop boundaries, the
    +Z disc inside it one; both are counted (and both charts break V1)."""
    V, F = shapes.box(size=(2.0, 1.0, 0.6), edge=0.05)
    L = closest_labels(V, F)
    c = V[F].mean(axis=1)
    cheb = np.max(np.abs(c[:, :2] - [1.0, 0.5]), axis=1)
    ring = (L == 4) & (cheb > 0.1) & (cheb < 0.25)
    L[ring] = 0
    r, d = labeling_report(V, F, L)
    g = d.graph
    assert (r.charts, r.boundaries, r.corners) == (8, 14, 8)
    assert g.boundary_closed.sum() == 2
    ring_chart = g.facet2chart[np.flatnonzero(ring)[0]]
    disc_chart = g.facet2chart[np.flatnonzero((L == 4) & (cheb < 0.1))[0]]
    assert g.chart_boundaries[ring_chart] == 2 and g.chart_boundaries[disc_chart] == 1
    assert sorted(d.invalid_charts.tolist()) == sorted([ring_chart, disc_chart])
    assert r.invalid_corners == 0 and r.invalid_boundaries == 0


def zigzag_box():
    """Box whose +Y chart reaches into the top with a mushroom-shaped lobe: the +Z/+Y boundary (axis X)
    runs +x along the edge, goes back in -x under the cap and forward again: turning points."""
    V, F = shapes.box(size=(2.0, 1.0, 0.6), edge=0.05)
    L = closest_labels(V, F)
    c = V[F].mean(axis=1)
    top = L == 4
    stem = (np.abs(c[:, 0] - 1.0) < 0.1) & (c[:, 1] > 0.7)
    cap = (np.abs(c[:, 0] - 1.0) < 0.5) & (c[:, 1] > 0.4) & (c[:, 1] < 0.7)
    L[top & (stem | cap)] = 2
    return V, F, L


def test_turning_points_detected_on_zigzag_boundary():
    V, F, L = zigzag_box()
    r, d = labeling_report(V, F, L)
    assert r.invalid_charts == 0 and r.invalid_boundaries == 0
    assert r.turning_points >= 2 and not r.monotone
    g = d.graph
    assert (g.boundary_axis[d.turning_point_boundaries] == 0).all()
    # turning points lie where the lobe folds back: x at 0.5, 0.9, 1.1 or 1.5 (up to one lattice step)
    x = V[d.turning_points, 0]
    assert (np.min(np.abs(x[:, None] - [0.5, 0.9, 1.1, 1.5]), axis=1) <= 0.05 + 1e-9).all()


def test_checker_fast_on_20k_faces():
    V, F = shapes.sphere(edge=0.035)
    L = closest_labels(V, F)
    dt = float("inf")
    for _ in range(3):  # best of 3: the bound is on the code, not on a busy machine
        t = time.perf_counter()
        r = check_labeling(V, F, L)
        dt = min(dt, time.perf_counter() - t)
    assert r.valid and 15000 < len(F) < 30000
    assert dt < 1.0, f"check_labeling took {dt:.2f} s on {len(F)} faces (bound 1 s)"


def test_bad_labels_raise():
    V, F = shapes.box(edge=0.25)
    from stages.mesh.errors import InvalidLabelingError

    with pytest.raises(InvalidLabelingError, match="outside 0..5"):
        check_labeling(V, F, np.full(len(F), 7, np.int8))
    with pytest.raises(InvalidLabelingError, match="one label per face"):
        check_labeling(V, F, np.zeros(3, np.int8))
