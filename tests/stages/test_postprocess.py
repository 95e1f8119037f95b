"""Tests of stages/postprocess.py and stages/mesh/hexmesh.py: padding, monotone smoothing, projection, quality."""
import inspect

import numpy as np
import igl
import pytest
import trimesh

from stages.fold_release import relax_slid_surface, release_boundary_folds
from stages.mapback import mapback
from stages.mesh import hexmesh, shapes
from stages.mesh.hex_quality import HEX_CORNERS, scaled_jacobian
from stages.mesh.labels import closest
from stages.mesh.simplices import face_normals
from stages.mesh.errors import StageFailedError
from stages.mesh.untangle import hex_reference_edge
from stages.postprocess import (MIN_SJ_TIE, HexQuality, _input_feature_edges, _leaves_the_input, better,
                                closer_to_targets, postprocess, target_score)
from stages.tetrahedralize import tetrahedralize
from stages.voxelize import voxelize
from test_mapback import ballish


def hexes_of(V, F, h, warp=None):
    r = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    N, _ = face_normals(r.X, r.F)
    v = voxelize(r.X, r.T, r.F, closest(N), size=h)
    X = r.X if warp is None else warp(r.X)
    return mapback(X, r.T, v.point_tet, v.point_bary, v.H), X, r.F


@pytest.fixture(scope="module")
def box():
    return hexes_of(*shapes.box((1.0, 0.6, 0.4), edge=0.1), 0.2)


@pytest.fixture(scope="module")
def curved():
    return hexes_of(*shapes.box((1.0, 1.0, 1.0), edge=0.125), 1 / 6, warp=ballish)


def test_a_search_that_leaves_the_input_is_told_apart(box):
    # the box mesh fits its input exactly; one corner pulled in by 5 % of the diagonal leaves it
    m, X, F = box
    Q, _ = hexmesh.boundary_quads(m.H)
    corner = np.argmax(m.P.sum(axis=1))
    pulled = m.P.copy()
    pulled[corner] -= 0.05 * np.linalg.norm(np.ptp(X, axis=0)) / np.sqrt(3.0)
    assert _leaves_the_input(pulled, m.P, Q, X, F, 0.01)
    assert not _leaves_the_input(m.P, pulled, Q, X, F, 0.01)  # the other way round it comes closer
    assert not _leaves_the_input(pulled, m.P, Q, X, F, 0.1)  # within a looser goal
    assert not _leaves_the_input(pulled, m.P, Q, X, F, 0.0)  # no goal


def test_box_without_padding_stays_exact(box):
    m, X, F = box
    p = postprocess(m.P, m.H, X, F, padding="off")
    assert p.metrics.hex.count == 30 and p.metrics.padding_hexes == 0
    assert np.allclose(p.sj, 1.0) and p.metrics.hex.min_scaled_jacobian == pytest.approx(1.0)
    assert p.metrics.hex.hausdorff_rel < 1e-12
    assert np.abs(p.P - m.P).max() < 1e-12  # a perfect grid is a fixed point of the smoothing


def test_box_with_padding_keeps_high_quality(box):
    m, X, F = box
    p = postprocess(m.P, m.H, X, F, padding="on")
    nq = len(hexmesh.boundary_quads(m.H)[0])
    assert p.metrics.padding_hexes == nq and p.metrics.hex.count == 30 + nq
    assert p.metrics.hex.inverted == 0
    # the mitred layer at a box corner is a cube corner cut at 45 degrees: SJ 1/sqrt(3) there
    assert p.metrics.hex.min_scaled_jacobian >= 0.55
    assert p.metrics.hex.hausdorff_rel < 1e-9  # the new boundary is the old one, on the box
    # the worst hexes are the layer's at the box's corners and edges, on the box's 90 degree edges
    assert p.metrics.worst_hex_edge_deg == pytest.approx(90.0)
    assert np.all((np.asarray(p.metrics.worst_hex_center) > X.min(0)) & (np.asarray(p.metrics.worst_hex_center) < X.max(0)))


def test_curved_fake_polycube(curved):
    m, X, F = curved
    for padding in ("off", "on"):
        p = postprocess(m.P, m.H, X, F, padding=padding)
        q = p.metrics.hex
        assert q.inverted == 0
        assert q.min_scaled_jacobian >= 0.6  # measured 0.87 (no padding), 0.70 (padding); raw 0.74
        assert q.hausdorff_rel < 0.01  # measured 3.5e-3: the hex quads chord the curved surface
        assert 0.0 < q.distance_p99_rel <= q.hausdorff_rel
        if padding == "off":
            assert q.min_scaled_jacobian >= m.metrics.min_sj - 1e-12  # never worse than the input
        assert np.allclose(scaled_jacobian(p.P, p.H), p.sj)


def test_auto_padding_keeps_the_better_mesh(box, curved):
    m, X, F = box
    p = postprocess(m.P, m.H, X, F, padding="auto")
    assert not p.metrics.padding_applied and p.metrics.hex.min_scaled_jacobian == pytest.approx(1.0)
    m, X, F = curved
    auto = postprocess(m.P, m.H, X, F, padding="auto").metrics.hex
    off, on = (postprocess(m.P, m.H, X, F, padding=pad).metrics.hex for pad in ("off", "on"))
    assert auto == (on if better(on, off) else off)


def test_a_poor_best_candidate_is_tried_with_a_thinner_layer_too(curved, monkeypatch):
    import stages.postprocess as pp

    m, X, F = curved
    default = postprocess(m.P, m.H, X, F, padding="auto")  # min 0.87: above the bound, no thinner layer
    assert not default.metrics.thin_padding
    assert default.metrics.hex == postprocess(m.P, m.H, X, F, padding="auto", thin_padding_offset=0).metrics.hex
    monkeypatch.setattr(pp, "THIN_PADDING_BELOW", 1.01)  # every mesh is "poor": the thinner layer is tried
    off, on, thin = (postprocess(m.P, m.H, X, F, padding=pad, padding_offset=offset, thin_padding_offset=0).metrics.hex
                     for pad, offset in (("off", 0.3), ("on", 0.3), ("on", 0.15)))
    first = on if better(on, off) else off
    auto = postprocess(m.P, m.H, X, F, padding="auto", thin_padding_offset=0.15).metrics
    assert auto.hex == (thin if better(thin, first) else first)
    assert auto.thin_padding == better(thin, first) and auto.hex.inverted == 0


def test_min_sj_within_the_tie_goes_to_the_higher_mean():
    def quality(min_sj, below, mean, inverted=0):
        return HexQuality(count=100, min_scaled_jacobian=min_sj, mean_scaled_jacobian=mean, inverted=inverted,
                          below_0_2=below, hausdorff_rel=0.01)

    unpadded, padded = quality(0.045, 148, 0.850), quality(0.034, 56, 0.872)  # the kitten at 10 k hexes
    assert better(padded, unpadded) and not better(unpadded, padded)
    assert not better(quality(0.1796, 1, 0.751), quality(0.1799, 2, 0.840))  # hexme_i11o_s1
    far = quality(0.045 - 2 * MIN_SJ_TIE, 0, 0.99)
    assert better(unpadded, far)  # a clearly lower minimum loses whatever the rest
    assert better(quality(0.01, 500, 0.5), quality(0.5, 0, 0.99, inverted=1))  # no inverted hex first
    assert not better(unpadded, unpadded)  # ties keep the first candidate


def test_the_contest_keeps_the_mesh_nearer_the_targets():
    def quality(min_sj, mean, haus, inverted=0):
        return HexQuality(count=100, min_scaled_jacobian=min_sj, mean_scaled_jacobian=mean, inverted=inverted,
                          below_0_2=0, hausdorff_rel=haus)

    targets = {"min_sj": 0.3, "mean_sj": 0.9, "hausdorff": 0.01}
    assert target_score(quality(0.5, 0.95, 0.005), **targets) == 1.0
    assert target_score(quality(0.15, 0.95, 0.005), **targets) == pytest.approx(0.5)
    assert target_score(quality(0.5, 0.95, 0.02), **targets) == pytest.approx(0.5)
    assert target_score(quality(-0.2, 0.95, 0.005), **targets) == 0.0
    assert target_score(quality(0.15, 0.45, None), **targets) == pytest.approx(0.25)  # no distance measured
    assert target_score(quality(0.15, 0.45, 0.02), min_sj=0.3, mean_sj=0.0, hausdorff=0.0) == pytest.approx(0.5)
    # the ddf4415 bench (polycube, grid): hexme_n10o's grid mesh rounds its cylinder rim off and
    # loses; the bunny's polycube mesh is at min SJ 0.120 and loses, as do the kitten's and i04o's
    cases = {"n10o": ((0.234, 0.909, 0.0125), (0.260, 0.903, 0.0325), False),
             "bunny": ((0.120, 0.869, 0.0224), (0.258, 0.897, 0.0317), True),
             "kitten": ((0.080, 0.859, 0.0151), (0.565, 0.896, 0.0089), True),
             "i04o": ((0.221, 0.928, 0.0270), (0.471, 0.879, 0.0159), True)}
    for name, (poly, grid, grid_wins) in cases.items():
        assert closer_to_targets(quality(*grid), quality(*poly), **targets) == grid_wins, name
        assert closer_to_targets(quality(*poly), quality(*grid), **targets) != grid_wins, name
    assert closer_to_targets(quality(0.01, 0.5, 0.5), quality(0.5, 0.99, 0.001, inverted=1), **targets)
    # equal scores (both meet every target): postprocess's rule decides
    assert closer_to_targets(quality(0.6, 0.95, 0.001), quality(0.5, 0.99, 0.001), **targets)


def test_smoothing_never_lowers_the_minimum(curved):
    m, X, F = curved
    p = postprocess(m.P, m.H, X, F, padding="off", untangle=False, smoothing_iterations=5)
    assert p.metrics.hex.min_scaled_jacobian >= m.metrics.min_sj - 1e-12
    assert p.metrics.untangled is False


def test_inverted_hexes_fail_the_stage_unless_allowed(box):
    from stages.mesh.errors import StageFailedError

    m, X, F = box
    P = m.P.copy()
    interior = np.setdiff1d(np.arange(len(P)), hexmesh.boundary_quads(m.H)[0].ravel())
    P[interior[0]] += 3.0 * (P[m.H[0, 6]] - P[m.H[0, 0]]) + 5.0  # fold a hex through its neighbours
    kw = dict(padding="off", untangle=False, smoothing=False, optimize=False)
    with pytest.raises(StageFailedError, match="hexes remain inverted"):
        postprocess(P, m.H, X, F, **kw)
    p = postprocess(P, m.H, X, F, allow_inverted=True, **kw)
    assert p.metrics.hex.inverted > 0


def test_accept_moves_rejects_an_inverting_move():
    P = HEX_CORNERS.astype(float)
    H = np.arange(8)[None]
    prop = P.copy()
    prop[6] = [0.2, 0.2, -0.5]
    out, sj, moved = hexmesh.accept_moves(P, H, prop, np.ones(8, dtype=bool))
    assert moved == 0 and np.array_equal(out, P) and sj[0] == 1.0


def test_pillow_adds_one_positive_hex_per_boundary_quad():
    P = HEX_CORNERS.astype(float)
    H = np.arange(8, dtype=np.int32)[None]
    P2, H2, n = hexmesh.pillow(P, H, offset=0.2)
    assert n == 6 and len(H2) == 7 and len(P2) == 16
    sj = scaled_jacobian(P2, H2)
    assert (sj > 0).all()
    assert np.allclose(P2[:8], 0.5 + (P - 0.5) * 0.6)  # mitred: every face moves in by 0.2


def test_pillow_offsets_a_crumpled_point_along_its_inward_edge(monkeypatch):
    """A 3 x 3 x 3 grid whose top surface is crumpled (every hex positive): at one point no halving of
    the mitred offset keeps the new hexes positive (its quad normals leave no common inward direction).
    Along the point's one hex edge into the interior the layer is positive everywhere."""
    n = 3
    idx = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)
    P = np.stack(np.meshgrid(*[np.arange(n + 1.0)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    i, j, k = (a.ravel() for a in np.meshgrid(*[np.arange(n)] * 3, indexing="ij"))
    H = np.stack([idx[i, j, k], idx[i + 1, j, k], idx[i + 1, j + 1, k], idx[i, j + 1, k],
                  idx[i, j, k + 1], idx[i + 1, j, k + 1], idx[i + 1, j + 1, k + 1], idx[i, j + 1, k + 1]], axis=1)
    top = np.flatnonzero(P[:, 2] == n)
    P[top] += np.random.default_rng(9855).normal(0.0, 0.45, (len(top), 3))
    assert scaled_jacobian(P, H).min() > 0.04
    P2, H2, _ = hexmesh.pillow(P, H)
    assert (scaled_jacobian(P2, H2) > 0).all()
    monkeypatch.setattr(hexmesh, "_inward_edge_steps", lambda P, H, bpts, on, f: np.full((len(bpts), 3), np.nan))
    P3, H3, _ = hexmesh.pillow(P, H)  # the mitre alone
    assert (scaled_jacobian(P3, H3) <= 0).sum() == 1


def arched(X):
    """Smooth bijective warp of the box [0, 1] x [0, 1] x [0, 0.5] whose cross-section (y, z) becomes a
    half disc (the elliptical square-to-disc map): top and sides one smooth arch, with the polycube edges
    between them on it; the bottom and the two ends stay flat and meet the arch at 90 degrees."""
    u, v = 2.0 * X[:, 1] - 1.0, 2.0 * X[:, 2]
    return np.column_stack([X[:, 0], 0.5 + 0.5 * u * np.sqrt(1 - v**2 / 2), 0.5 * v * np.sqrt(1 - u**2 / 2)])


@pytest.fixture(scope="module")
def arch():
    return hexes_of(*shapes.box((1.0, 1.0, 0.5), edge=0.0625), 1 / 8, warp=arched)


def test_padding_selection_is_the_smooth_patch_with_polycube_edges_on_it(arch):
    m, X, F = arch
    Q, _ = hexmesh.boundary_quads(m.H)
    c = m.P[Q].mean(axis=1)
    chosen = hexmesh.padding_selection(m.P, m.H, np.cos(np.radians(35.0)))
    on_arch = (c[:, 2] > 1e-9) & (c[:, 0] > 1e-9) & (c[:, 0] < 1 - 1e-9)
    assert np.array_equal(chosen, on_arch)


def test_selective_padding_of_a_box_is_no_padding(box):
    m, X, F = box
    assert not hexmesh.padding_selection(m.P, m.H, np.cos(np.radians(35.0))).any()  # nothing to mend
    p = postprocess(m.P, m.H, X, F, padding="selective")
    assert p.metrics.padding_layer == "none" and p.metrics.padding_hexes == 0
    assert np.allclose(p.sj, 1.0)


def test_pillow_of_one_box_face_keeps_the_box_exact():
    """Only the top face padded: the points on its rim move down the side faces, so the new hexes and the
    shortened ones under them keep right angles and the boundary stays the box."""
    m, X, F = hexes_of(*shapes.box((1.0, 0.6, 0.4), edge=0.1), 0.2)
    Q, _ = hexmesh.boundary_quads(m.H)
    top = m.P[Q][:, :, 2].min(axis=1) > 0.4 - 1e-9
    P2, H2, n = hexmesh.pillow(m.P, m.H, offset=0.3, quads=top)
    assert n == top.sum() == 15 and len(H2) == len(m.H) + n
    assert np.allclose(scaled_jacobian(P2, H2), 1.0)
    assert np.allclose(P2.min(axis=0), 0.0) and np.allclose(P2.max(axis=0), (1.0, 0.6, 0.4))


def test_selective_padding_beats_full_padding_on_the_arch(arch):
    """Padding mends the hexes at the polycube edges on the arch (two boundary faces at about 180
    degrees); the full layer also cuts the right angles of the flat bottom and ends, the selective one
    keeps them."""
    m, X, F = arch
    q = {pad: postprocess(m.P, m.H, X, F, padding=pad).metrics.hex for pad in ("off", "on", "selective", "auto")}
    assert all(v.inverted == 0 for v in q.values())
    # measured min / mean: off 0.224 / 0.872, on 0.215 / 0.852, selective 0.430 / 0.893
    assert q["selective"].min_scaled_jacobian > max(q["off"].min_scaled_jacobian, q["on"].min_scaled_jacobian) + 0.1
    assert q["selective"].mean_scaled_jacobian > q["on"].mean_scaled_jacobian + 0.02
    assert q["auto"] == q["selective"]


def test_inputs_are_not_mutated(curved):
    m, X, F = curved
    P0, H0, X0 = m.P.copy(), m.H.copy(), X.copy()
    postprocess(m.P, m.H, X, F, smoothing_iterations=2)
    assert np.array_equal(P0, m.P) and np.array_equal(H0, m.H) and np.array_equal(X0, X)


def test_a_fold_at_the_surface_is_released_by_sliding_boundary_points(box):
    """A top-surface point pushed tangentially past its neighbour folds two boundary hexes. No interior
    move undoes that (the untangler keeps the boundary fixed), so before padding the boundary points
    near the fold slide along the input surface."""
    m, X, F = box
    P = m.P.copy()
    top = np.flatnonzero(np.isclose(P[:, 2], P[:, 2].max()) & (P[:, 0] > 0.1) & (P[:, 0] < 0.9)
                         & (P[:, 1] > 0.1) & (P[:, 1] < 0.5))
    v = top[np.argmin(np.abs(P[top, 0] - 0.4) + np.abs(P[top, 1] - 0.2))]
    P[v, 0] += 0.3  # 1.5 cells along +x, in the top plane
    assert (scaled_jacobian(P, m.H) <= 0).sum() >= 2
    P1, n_slid = release_boundary_folds(P, m.H, X, F, rounds=4, iterations=200)
    assert n_slid > 0 and (scaled_jacobian(P1, m.H) > 0).all()
    assert np.abs(P1[v, 2] - P[v, 2]) < 1e-9  # slid in the (flat) top plane
    p = postprocess(P, m.H, X, F, padding="off")
    assert p.metrics.slid_points > 0 and p.metrics.hex.inverted == 0
    assert not postprocess(P, m.H, X, F, padding="off", relax_sweeps=0).metrics.surface_relaxed
    assert p.metrics.hex.hausdorff_rel < 1e-4 and p.metrics.hex.min_scaled_jacobian > 0.99
    assert postprocess(P, m.H, X, F, padding="off", smoothing=False).metrics.hex.inverted == 0
    with pytest.raises(StageFailedError, match="remain inverted"):  # the fixed-boundary untangler alone
        postprocess(P, m.H, X, F, padding="off", smoothing=False, slide_rings=0, optimize=False)
    # the min-SJ optimiser slides boundary points too: alone, it also undoes this fold
    assert postprocess(P, m.H, X, F, padding="off", smoothing=False, slide_rings=0).metrics.hex.inverted == 0


def test_candidates_finished_in_two_processes_give_the_serial_result(box, monkeypatch):
    """The box fold of the test above has candidates from the slid and from the relaxed surface: enough
    to finish them in two forked processes, which must keep exactly what one process keeps."""
    import stages.postprocess as pp

    monkeypatch.setattr(pp, "can_fork_two", lambda: True)  # forked workers run on one core too
    m, X, F = box
    P = m.P.copy()
    top = np.flatnonzero(np.isclose(P[:, 2], P[:, 2].max()) & (P[:, 0] > 0.1) & (P[:, 0] < 0.9)
                         & (P[:, 1] > 0.1) & (P[:, 1] < 0.5))
    P[top[np.argmin(np.abs(P[top, 0] - 0.4) + np.abs(P[top, 1] - 0.2))], 0] += 0.3
    sizes, finish_all = [], pp._finish_all
    monkeypatch.setattr(pp, "_finish_all", lambda jobs, X, F: sizes.append(len(jobs)) or finish_all(jobs, X, F))
    two = postprocess(P, m.H, X, F)
    assert sizes[0] >= pp.PARALLEL_CANDIDATES and two.metrics.slid_points > 0
    monkeypatch.setattr(pp, "PARALLEL_CANDIDATES", 10**6)
    one = postprocess(P, m.H, X, F)
    assert np.array_equal(two.P, one.P) and np.array_equal(two.H, one.H) and two.metrics == one.metrics


def test_the_slid_surface_relaxes_on_the_input_and_off_its_features(box):
    """A slide leaves a top point 0.4 cells off its grid place: the relaxation takes it back most of the
    way, in the top plane; a moved point on a box edge (a feature), the interior and the boundary away
    from the moved points stay where they are."""
    from stages.mesh.projection import SurfaceProjector

    m, X, F = box
    h = hex_reference_edge(m.P, m.H)
    P = m.P.copy()
    top = np.flatnonzero(np.isclose(P[:, 2], P[:, 2].max()))
    v = top[np.argmin(np.abs(P[top, 0] - 0.4) + np.abs(P[top, 1] - 0.2))]
    edge_point = top[np.argmin(np.abs(P[top, 0] - 0.4) + np.abs(P[top, 1]))]  # on the y = 0 box edge
    P[v, 0] += 0.4 * h
    P[edge_point, 0] += 0.2 * h
    moved = np.zeros(len(P), dtype=bool)
    moved[[v, edge_point]] = True
    projector = SurfaceProjector(X, F, _input_feature_edges(X, F, np.cos(np.radians(35.0))))
    R = relax_slid_surface(P, m.H, moved, projector)
    assert np.linalg.norm(R[v] - m.P[v]) < 0.25 * np.linalg.norm(P[v] - m.P[v])
    assert abs(R[v, 2] - P[v, 2]) < 1e-9 and np.array_equal(R[edge_point], P[edge_point])
    Q, _ = hexmesh.boundary_quads(m.H)
    still = np.ones(len(P), dtype=bool)
    still[Q.ravel()] = False  # interior points
    far = np.linalg.norm(P - P[v], axis=1) > 3 * h
    assert np.array_equal(R[still | far], P[still | far])


def test_a_fold_on_a_curved_surface_is_released_on_the_surface(curved):
    """The same fold on the ball-like mesh: the slid points end on the curved input (they are projected
    back), and the pull towards their start keeps the slide short (measured: the boundary points move
    4.5 cells in total, at most 0.73 of a cell, against 21.8 and 1.36 for a free slide)."""
    import igl

    m, X, F = curved
    P = m.P.copy()
    Q, _ = hexmesh.boundary_quads(m.H)
    on = np.unique(Q)
    top = on[P[on, 2] > P[on, 2].max() - 0.05]
    v = top[np.argmin(np.linalg.norm(P[top, :2] - P[top, :2].mean(axis=0), axis=1))]
    h = hex_reference_edge(P, m.H)
    P[v, 0] += 1.5 * h
    P[v] = igl.point_mesh_squared_distance(P[v:v + 1], X, F.astype(np.int64))[2][0]  # still on the input
    assert (scaled_jacobian(P, m.H) <= 0).sum() >= 2
    P1, n_slid = release_boundary_folds(P, m.H, X, F)
    assert n_slid > 0 and (scaled_jacobian(P1, m.H) > 0).all()
    diag = np.linalg.norm(X.max(axis=0) - X.min(axis=0))
    off = np.sqrt(igl.point_mesh_squared_distance(P1[on], X, F.astype(np.int64))[0])
    assert off.max() < 1e-9 * diag  # every boundary point on the input surface
    moved = np.linalg.norm(P1[on] - P[on], axis=1)
    free = release_boundary_folds(P, m.H, X, F, proximal=0.0)[0]
    assert (scaled_jacobian(free, m.H) > 0).all()
    moved_free = np.linalg.norm(free[on] - P[on], axis=1)
    assert moved.max() < h and moved.sum() < 0.5 * moved_free.sum()
    # a slide that goes further than max_slide edges is no result: the boundary stays, the fold too
    held, n_held = release_boundary_folds(P, m.H, X, F, proximal=0.0, max_slide=0.5 * moved_free.max() / h)
    assert n_held == 0 and np.array_equal(held[on], P[on]) and (scaled_jacobian(held, m.H) <= 0).any()


def test_a_proximal_term_holds_the_variables_near_its_centre():
    from stages.mesh import untangle as ut

    H = np.arange(8, dtype=np.int32)[None]
    cube = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    T, G, w = ut.hex_corner_tets(H)
    P = cube.copy()
    P[6] = [0.4, 0.4, 0.4]  # corner 6 pushed inside: the hex folds there
    index = np.full((8, 3), -1)
    index[6] = [0, 1, 2]
    B, c = ut.selection(index, P)
    free = ut.untangle(T, G, w, B, c, P[6])
    assert free.n_inverted == 0
    held = ut.untangle(T, G, w, B, c, P[6], prox=np.full(3, 1e6), prox_center=np.array([0.4, 0.4, 0.4]))
    assert np.abs(held.z - 0.4).max() < 0.05 < np.abs(free.z - 0.4).max()


def test_the_min_sj_optimiser_raises_the_minimum_and_keeps_the_surface(curved):
    m, X, F = curved
    kw = dict(padding="on", optimize_target=0.95)
    plain = postprocess(m.P, m.H, X, F, optimize=False, **kw)
    optimised = postprocess(m.P, m.H, X, F, **kw)
    assert optimised.metrics.hex.min_scaled_jacobian > plain.metrics.hex.min_scaled_jacobian + 0.005  # 0.697 -> 0.707
    assert optimised.metrics.hex.hausdorff_rel <= 1.05 * plain.metrics.hex.hausdorff_rel + 1e-12
    assert np.allclose(scaled_jacobian(optimised.P, optimised.H), optimised.sj)
    Q, _ = hexmesh.boundary_quads(optimised.H)
    _, d = closest_on(X, F, optimised.P[np.unique(Q)])
    assert d.max() < 1e-9  # boundary points slid on the input surface


def test_the_polish_raises_the_mean_and_never_lowers_the_minimum(curved):
    m, X, F = curved
    for padding in ("on", "off"):
        kw = dict(padding=padding, mean_polish=False)
        smoothed = postprocess(m.P, m.H, X, F, optimize=False, **kw).metrics.hex
        first = postprocess(m.P, m.H, X, F, polish_target=0.0, **kw).metrics.hex
        polished = postprocess(m.P, m.H, X, F, **kw)
        q = polished.metrics.hex
        assert q.min_scaled_jacobian >= first.min_scaled_jacobian - 1e-12
        assert q.mean_scaled_jacobian >= first.mean_scaled_jacobian - 1e-12
        assert q.hausdorff_rel <= max(1.05 * smoothed.hausdorff_rel, smoothed.hausdorff_rel + 0.001) + 1e-12
        assert np.allclose(scaled_jacobian(polished.P, polished.H), polished.sj)
        if padding == "on":  # measured: mean 0.916 -> 0.922, min 0.697 -> 0.706 (the pillow's edge hexes)
            assert q.mean_scaled_jacobian > first.mean_scaled_jacobian + 0.003


def test_a_guard_that_costs_much_minimum_gives_way_to_the_unguarded_search():
    """_traded: the unguarded search (P, sj, Hausdorff) wins only with both a real gain and a distance
    within the bound; either missing, the guarded result stays."""
    from stages.postprocess import _traded

    P = np.zeros((1, 3))
    guarded = (P, np.array([0.17, 0.9]), 0.0018)
    assert _traded((P, np.array([0.63, 0.9]), 0.0011), guarded, 0.0048, 0.1)[1].min() == 0.63
    assert _traded((P, np.array([0.25, 0.9]), 0.0011), guarded, 0.0048, 0.1) is guarded  # gain 0.08
    assert _traded((P, np.array([0.63, 0.9]), 0.0050), guarded, 0.0048, 0.1) is guarded  # too far


def closest_on(X, F, points):
    import igl

    d2, _, C = igl.point_mesh_squared_distance(points, X, F.astype(np.int64))
    return C, np.sqrt(d2)


def test_a_fold_of_boundary_points_only_goes_to_the_slides_early(box, monkeypatch):
    """A point of a box edge pushed 1.5 cells along the edge folds a hex corner whose four points are all
    on the boundary: the fixed-boundary untangling cannot turn it, so it runs a few rounds only
    (``stuck_rounds``) before the boundary slides; a fold with an interior point gets every round."""
    from stages.mesh import untangle as ut

    m, X, F = box
    rounds_used = []
    real = ut.untangle_hexes
    monkeypatch.setattr(ut, "untangle_hexes", lambda *a, **k: rounds_used.append(k["rounds"]) or real(*a, **k))
    P = m.P.copy()
    edge = np.flatnonzero(np.isclose(P[:, 2], P[:, 2].max()) & np.isclose(P[:, 1], P[:, 1].min())
                          & (P[:, 0] > 0.1) & (P[:, 0] < 0.9))
    v = edge[np.argmin(np.abs(P[edge, 0] - 0.4))]
    P[v, 0] += 0.3
    assert (scaled_jacobian(P, m.H) <= 0).any()
    P1, n_slid = release_boundary_folds(P, m.H, X, F, rounds=30, iterations=200)
    assert rounds_used == [6]
    assert n_slid > 0 and (scaled_jacobian(P1, m.H) > 0).all()
    rounds_used.clear()
    P = m.P.copy()
    top = np.flatnonzero(np.isclose(P[:, 2], P[:, 2].max()) & (P[:, 0] > 0.1) & (P[:, 0] < 0.9)
                         & (P[:, 1] > 0.1) & (P[:, 1] < 0.5))
    P[top[np.argmin(np.abs(P[top, 0] - 0.4) + np.abs(P[top, 1] - 0.2))], 0] += 0.3
    release_boundary_folds(P, m.H, X, F, rounds=30, iterations=200)
    assert rounds_used == [30]


def test_points_on_the_given_edges_slide_along_them(box, monkeypatch):
    """A point of a box edge pushed 1.5 cells along it folds a hex corner; with the box's edges as
    ``along_edges`` the slide that releases the fold moves the edge's points along the edge, not off it
    in the tangent plane of a face beside it (from where, on a knife edge, the projection may not take
    them back). The slid positions are checked before any projection (which would put them back on the
    edge anyway); the box corners, not on one edge, slide in a plane either way."""
    import stages.fold_release as fr
    from stages.postprocess import _input_feature_edges

    m, X, F = box
    monkeypatch.setattr(fr, "_project_where_valid", lambda P, H, ids, target, **_: P)
    E = _input_feature_edges(X, F, np.cos(np.radians(45.0)))
    assert len(fr.knife_edges(X, F, E)) == 0  # right angles: the postprocess would not pass them
    P = m.P.copy()
    on_edge = (np.isclose(P[:, 2], P[:, 2].max()) & np.isclose(P[:, 1], P[:, 1].min())
               & (P[:, 0] > 0.05) & (P[:, 0] < 0.95))
    edge = np.flatnonzero(on_edge & (P[:, 0] > 0.1) & (P[:, 0] < 0.9))
    v = edge[np.argmin(np.abs(P[edge, 0] - 0.4))]
    P[v, 0] += 0.3
    off_edge = {}
    for along in (E, None):
        P1, n_slid = fr.release_boundary_folds(P, m.H, X, F, E, rounds=30, iterations=200, along_edges=along)
        assert n_slid > 0 and (scaled_jacobian(P1, m.H) > 0).all()
        off_edge[along is None] = np.abs(P1[on_edge][:, 1:] - P[on_edge][:, 1:]).max()
    assert off_edge[False] < 1e-12 and off_edge[True] > 1e-3


def test_knife_edges_are_the_convex_edges_sharper_than_60_degrees():
    """A prism over a triangle of angles 30, 75 and 75 degrees: its knife edge is the one at the 30
    degree apex (75 is above the knife angle, the caps meet the sides at 90); turned inside out, every
    edge is concave and none is a knife."""
    import trimesh

    from stages.fold_release import knife_edges
    from stages.postprocess import _input_feature_edges

    half = np.tan(np.radians(15.0))
    tri = np.array([[0.0, 0.0], [1.0, -half], [1.0, half]])  # the apex at the origin
    pts = np.vstack([np.c_[tri, np.zeros(3)], np.c_[tri, np.ones(3)]])
    hull = trimesh.convex.convex_hull(pts)
    X, F = np.asarray(hull.vertices), np.asarray(hull.faces)
    E = _input_feature_edges(X, F, np.cos(np.radians(45.0)))
    K = knife_edges(X, F, E)
    assert len(E) == 9 and len(K) == 1
    assert np.allclose(X[K[0]][:, :2], 0.0)  # the apex edge
    assert len(knife_edges(X, F[:, ::-1], E)) == 0

@pytest.mark.slow
def test_released_feature_points_open_polycube_corners_on_a_smooth_rim(surfaces_dir, tmp_path):
    """hexme_s16o_torus (deterministic tetgen tet mesh, ~1 500 hexes asked): polycube corners land on its
    smooth rims, where a quad has two edges on the rim and a corner of about 180 degrees. Kept on their
    curves the rim points leave min SJ 0.036; the second search, with the feature points of hexes below
    0.2 free to leave their curve, reaches 0.379, with the Hausdorff distance within the guard."""
    from pipeline import cli, io

    path = surfaces_dir / "hexme_s16o_torus.obj"
    out = tmp_path / "s16"
    assert cli.main(["run", "--input", str(path), "--out", str(out), "--until", "mapback", "-q",
                     "--set", "tetrahedralize.backend=tetgen", "--set", "voxelize.target_count=1500"]) == 0
    raw = np.load(out / "07_mapback" / "result.npz")
    surface = io.load_input(path)
    # the second search alone: the polish releases the feature points of hexes below 0.5 too (kept: 0.511);
    # the rims are features at 35° (at the default 45° they are none, and the kept mesh is at 0.506)
    kw = dict(polish_target=0.0, feature_angle_deg=35.0)
    kept = postprocess(raw["P"], raw["H"], surface.V, surface.F, release_features_below=0.0, **kw).metrics.hex
    freed = postprocess(raw["P"], raw["H"], surface.V, surface.F, release_features_below=0.2, **kw).metrics.hex
    assert kept.min_scaled_jacobian < 0.1 and freed.min_scaled_jacobian > 0.3
    assert freed.inverted == 0 and freed.hausdorff_rel <= 1.05 * kept.hausdorff_rel



def test_the_ends_of_a_feature_chain_are_surface_points_not_corners(box):
    from stages import postprocess as pp
    from stages.mesh.projection import SurfaceProjector

    m, X, F = box
    Q, _ = hexmesh.boundary_quads(m.H)
    cos = np.cos(np.radians(35.0))
    E = _input_feature_edges(X, F, cos)
    lo, hi = X[np.unique(F)].min(axis=0), X[np.unique(F)].max(axis=0)
    # the input's sharp edges along half of one box edge (y and z at their minimum, x up to the middle)
    ends = X[E]
    along = (np.abs(ends[:, :, 1] - lo[1]) < 1e-9).all(1) & (np.abs(ends[:, :, 2] - lo[2]) < 1e-9).all(1)
    half = along & (ends[:, :, 0] <= 0.5 * (lo[0] + hi[0]) + 1e-9).all(1)
    kind, graph = pp._classify_boundary(m.P, Q, SurfaceProjector(X, F, E[half]), cos)
    chain = np.flatnonzero(np.asarray(graph.sum(axis=1)).ravel() > 0)
    assert (kind == 2).sum() == 0  # no corner: two chain ends, each with one feature edge
    assert len(chain) >= 3 and (kind[chain] == 1).sum() == len(chain) - 2
    assert sorted(m.P[chain[kind[chain] == 0], 0]) == pytest.approx([lo[0], 0.5 * (lo[0] + hi[0]) + 0.1])
    # with every sharp edge of the box, its eight corners are fixed and its edge points follow the curves
    kind, _ = pp._classify_boundary(m.P, Q, SurfaceProjector(X, F, E), cos)
    assert (kind == 2).sum() == 8 and (kind == 1).sum() > 0


def test_the_mean_polish_raises_the_mean_and_keeps_the_surface_on_the_input(curved):
    m, X, F = curved
    for padding in ("on", "off"):
        before = postprocess(m.P, m.H, X, F, padding=padding, mean_polish=False)
        after = postprocess(m.P, m.H, X, F, padding=padding)
        qb, qa = before.metrics.hex, after.metrics.hex
        assert qa.min_scaled_jacobian >= qb.min_scaled_jacobian - 1e-12
        assert qa.mean_scaled_jacobian >= qb.mean_scaled_jacobian - 1e-12
        assert np.allclose(scaled_jacobian(after.P, after.H), after.sj)
        assert np.array_equal(after.H, before.H)
        Q, _ = hexmesh.boundary_quads(after.H)
        b = np.unique(Q)
        moved = b[np.linalg.norm(after.P[b] - before.P[b], axis=1) > 1e-12]
        # measured padded: mean 0.9224 -> 0.9281 (0.9276 with the surface fixed); unpadded no move gains
        if padding == "on":
            assert qa.mean_scaled_jacobian > qb.mean_scaled_jacobian + 0.005
            assert len(moved) > 0  # surface points slid ...
        d = np.sqrt(igl.point_mesh_squared_distance(after.P[moved], X, F.astype(np.int64))[0])
        assert d.max(initial=0.0) < 1e-9  # ... in the input surface
        assert qa.hausdorff_rel <= max(0.01, qb.hausdorff_rel) + 1e-12  # within the fit's goal


def test_the_mean_polish_keeps_the_surface_without_projection_or_room(curved):
    m, X, F = curved
    fixed = postprocess(m.P, m.H, X, F, padding="on", mean_polish=False, project=False)
    after = postprocess(m.P, m.H, X, F, padding="on", project=False)
    Q, _ = hexmesh.boundary_quads(after.H)
    b = np.unique(Q)
    assert np.array_equal(after.P[b], fixed.P[b])  # project=False: only interior points move
    assert after.metrics.hex.mean_scaled_jacobian > fixed.metrics.hex.mean_scaled_jacobian
    tight = postprocess(m.P, m.H, X, F, padding="on", mean_polish=False)
    goal = 0.5 * tight.metrics.hex.hausdorff_rel  # a goal the mesh misses: it may get no farther
    kept = postprocess(m.P, m.H, X, F, padding="on", fit_hausdorff=goal, mean_polish=False)
    polished = postprocess(m.P, m.H, X, F, padding="on", fit_hausdorff=goal)
    assert polished.metrics.hex.hausdorff_rel <= kept.metrics.hex.hausdorff_rel + 1e-12
    assert polished.metrics.hex.mean_scaled_jacobian >= kept.metrics.hex.mean_scaled_jacobian


def test_the_creases_of_a_coarse_cylinder_are_no_features_by_default():
    # nine sides: neighbouring facets meet at 40°, the caps at 90°
    c = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=9)
    X, F = np.asarray(c.vertices), np.asarray(c.faces)
    angle = inspect.signature(postprocess).parameters["feature_angle_deg"].default
    E = _input_feature_edges(X, F, np.cos(np.radians(angle)))
    assert len(E) == 18 and np.all(np.abs(X[E][:, :, 2]) == 1.0)  # the two rims only
    assert len(_input_feature_edges(X, F, np.cos(np.radians(35.0)))) == 27  # and the sides at 35°
