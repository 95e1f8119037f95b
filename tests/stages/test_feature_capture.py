"""Feature capture: hex boundary chains put on the input's sharp curves."""
import numpy as np

from stages.mesh import hexmesh, shapes
from stages.mesh.feature_capture import _without_quad_turns, capture_features, feature_chains, quad_corner_keys
from stages.postprocess import _input_feature_edges, postprocess
from test_postprocess import hexes_of

SIZE = np.array([1.0, 0.6, 0.4])


def cut_box():
    """The exact hex grid of a box with its edge x = 1, y = 0.6 cut off: the points on it moved inward."""
    m, X, F = hexes_of(*shapes.box(tuple(SIZE), edge=0.1), 0.2)
    P = np.array(m.P)
    on_edge = np.isclose(P[:, 0], SIZE[0]) & np.isclose(P[:, 1], SIZE[1])
    P[on_edge] -= [0.06, 0.06, 0.0]
    return P, np.asarray(m.H), X, F, on_edge


def test_chains_split_at_corners_and_keep_loops_whole():
    square = np.array([[0, 1], [1, 2], [2, 3], [3, 0]])
    assert [len(ends) for _, ends in feature_chains(square)] == [0]
    star = np.array([[0, 1], [1, 2], [0, 3], [0, 4], [4, 5]])  # corner 0 of degree 3
    chains = feature_chains(star)
    assert sorted(len(edges) for edges, _ in chains) == [1, 2, 2]
    assert all(0 in ends for _, ends in chains)


def test_capture_puts_the_cut_edge_back_on_the_box_edge():
    P, H, X, F, on_edge = cut_box()
    Q, _ = hexmesh.boundary_quads(H)
    E = _input_feature_edges(X, F, np.cos(np.radians(35.0)))
    out, edges = capture_features(P, Q, X, E)
    assert on_edge.sum() == 3
    # every cut point is back on the box edge (its ends on the box corners) and in the captured edges
    assert np.allclose(out[on_edge, :2], SIZE[:2], atol=1e-9)
    assert set(np.flatnonzero(on_edge)) <= set(edges.ravel().tolist())
    # untouched box edges stay where they were
    assert np.abs(out[~on_edge] - P[~on_edge]).max() < 1e-12


def test_postprocess_with_capture_restores_the_cut_edge():
    P, H, X, F, _ = cut_box()
    with_capture = postprocess(P, H, X, F, padding="off", capture=True)
    without = postprocess(P, H, X, F, padding="off")
    assert with_capture.metrics.hex.inverted == 0
    assert with_capture.metrics.hex.hausdorff_rel < 1e-6 < without.metrics.hex.hausdorff_rel
    assert with_capture.metrics.hex.min_scaled_jacobian > 0.99


def test_a_staircase_keeps_no_turn_inside_one_quad():
    # a 2 x 2 quad grid, points numbered row by row; the staircase 0-1-4-5-8 turns inside quads (0,1,4,3)
    # and (4,5,8,7): its points 1 and 5 go, the curve follows the diagonals 0-4-8
    Q = np.array([[0, 1, 4, 3], [1, 2, 5, 4], [3, 4, 7, 6], [4, 5, 8, 7]])
    keys = quad_corner_keys(Q, 9)
    assert (0 * 9 + 1) * 9 + 4 in keys and (0 * 9 + 1) * 9 + 2 not in keys
    assert _without_quad_turns(np.array([0, 1, 4, 5, 8]), keys, 9).tolist() == [0, 4, 8]
    assert _without_quad_turns(np.array([0, 1, 2]), keys, 9).tolist() == [0, 1, 2]  # straight: all kept


def test_capture_is_kept_where_a_fold_it_did_not_make_stays():
    # a box corner pushed inside the box turns its hex inside out whatever the interior does; the
    # capture, which did not make that fold, still puts the cut edge back
    P, H, X, F, on_edge = cut_box()
    corner = np.flatnonzero(np.all(np.isclose(P, 0.0), axis=1))
    P[corner] = 0.15
    r = postprocess(P, H, X, F, padding="off", capture=True, slide_rings=0, smoothing=False, optimize=False,
                    allow_inverted=True)
    assert np.allclose(r.P[on_edge, :2], SIZE[:2], atol=1e-9)
