"""Tests of stages/mesh/labeling_graph.py and stages/mesh/turning_points.py (algorithm.md §5.1, §5.3, §5.4)."""
import numpy as np
import pytest

from stages.mesh import labels, shapes
from stages.mesh.labeling_graph import labeling_graph
from stages.mesh.simplices import face_normals
from stages.mesh.turning_points import turning_points


def closest_labels(V, F):
    N, _ = face_normals(V, F)
    return labels.closest(N)


def test_box_graph_counts_and_chains():
    V, F = shapes.box(edge=0.1)
    L = closest_labels(V, F)
    g = labeling_graph(V, F, L)
    assert (g.n_charts, g.n_boundaries, g.n_corners) == (6, 12, 8)
    assert sorted(g.chart_label.tolist()) == [0, 1, 2, 3, 4, 5]
    assert (g.chart_boundaries == 4).all()
    assert not g.boundary_closed.any()
    assert (g.corner_axis_counts == 1).all() and (g.corner_opposite == 0).all()
    # every boundary is a straight box edge: its chain is connected and runs between two corners
    for b in range(g.n_boundaries):
        chain = g.boundary(b)
        assert chain[0] in g.corners and chain[-1] in g.corners
        assert not np.isin(chain[1:-1], g.corners).any()
        d = np.diff(V[chain], axis=0)
        assert (np.abs(d[:, g.boundary_axis[b]]) > 0).all()            # moves along its axis only
        assert np.allclose(np.delete(d, g.boundary_axis[b], axis=1), 0)
    # total boundary length = sum of the 12 box edges (4 x (2 + 1 + 0.6))
    assert g.boundary_length.sum() == pytest.approx(4 * 3.6, rel=1e-12)
    # half-edges belong to the left chart and run along the vertex chain
    he = g.boundary_halfedges
    f, j = he // 3, he % 3
    assert (g.facet2chart[f] == np.repeat(g.boundary_charts[:, 0], np.diff(g.boundary_edge_ptr))).all()
    src = F[f, j]
    starts = np.delete(g.boundary_vertices, g.boundary_ptr[1:] - 1)
    assert (src == starts).all()
    assert g.chart_area.sum() == pytest.approx(2 * (2 * 1 + 2 * 0.6 + 1 * 0.6), rel=1e-12)


def test_island_is_closed_loop_boundary():
    V, F = shapes.box(edge=0.1)
    L = closest_labels(V, F)
    top = np.flatnonzero(L == 4)
    c = V[F[top]].mean(axis=1)
    f = top[np.argmin(np.linalg.norm(c[:, :2] - [1.0, 0.5], axis=1))]
    L[f] = 0
    g = labeling_graph(V, F, L)
    assert (g.n_charts, g.n_boundaries, g.n_corners) == (7, 13, 8)
    loop = np.flatnonzero(g.boundary_closed)
    assert loop.size == 1
    chain = g.boundary(loop[0])
    assert chain.size == 4 and chain[0] == chain[-1]
    assert sorted(chain[:3].tolist()) == sorted(F[f].tolist())
    assert g.chart_boundaries[g.facet2chart[f]] == 1
    assert g.chart_boundaries[g.facet2chart[top[0] if top[0] != f else top[1]]] == 5


def test_tet_all_charts_meet_at_corners():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], np.int32)
    g = labeling_graph(V, F, np.array([5, 3, 1, 0], np.int8))
    assert (g.n_charts, g.n_boundaries, g.n_corners) == (4, 6, 4)
    assert (g.boundary_axis == -1).sum() == 1      # the -X / +X edge
    assert (g.corner_opposite.sum()) == 2          # seen from both of its corners


def test_viterbi_chain_and_loop():
    up = [[0, 0, z] for z in range(4)]
    over = [[1, 0, 3]]
    down = [[1, 0, z] for z in (2, 1, 0)]
    P = np.array(up + over + down, float)
    tp, chain, states = turning_points(P, [0, len(P)], [2], [False])
    assert tp.size == 1 and tp[0] in (3, 4)       # the switch happens across the horizontal edge
    assert states[0] == 0 and states[-1] == 1
    # same polyline closed by a bottom edge: two turning points
    Q = np.vstack([P, P[:1]])
    tp, chain, _ = turning_points(Q, [0, len(Q)], [2], [True])
    assert tp.size == 2
    # monotone staircase along x: no turning point even with perpendicular steps
    S = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 1, 0], [2, 2, 0], [3, 2, 0]], float)
    assert turning_points(S, [0, 6], [0], [False])[0].size == 0


def test_viterbi_batch_equals_single():
    rng = np.random.default_rng(1)
    chains = [np.cumsum(rng.normal(size=(k, 3)), axis=0) for k in (2, 9, 30, 5, 17)]
    axes = [0, 1, 2, 2, 1]
    closed = [False, True, False, True, False]
    chains = [np.vstack([c, c[:1]]) if cl else c for c, cl in zip(chains, closed)]
    ptr = np.concatenate([[0], np.cumsum([len(c) for c in chains])])
    tp_all, ch_all, st_all = turning_points(np.vstack(chains), ptr, axes, closed)
    for b, c in enumerate(chains):
        tp, _, st = turning_points(c, [0, len(c)], [axes[b]], [closed[b]])
        assert sorted((tp + ptr[b]).tolist()) == sorted(tp_all[ch_all == b].tolist())
        assert (st == st_all[ptr[b] - b : ptr[b + 1] - b - 1]).all()


def test_viterbi_is_optimal_by_brute_force():
    """The DP minimum equals exhaustive search over all 2^K state sequences on short random chains."""
    from itertools import product

    from stages.mesh.turning_points import data_cost, pair_cost

    rng = np.random.default_rng(7)
    for trial in range(20):
        K = int(rng.integers(2, 9))
        closed = bool(trial % 2)
        P = np.cumsum(rng.normal(size=(K + 1, 3)), axis=0)
        if closed:
            P[-1] = P[0]
        U = np.diff(P, axis=0)
        U /= np.linalg.norm(U, axis=1)[:, None]
        D = data_cost(U[:, 2])
        nxt = np.r_[np.arange(1, K), 0]
        pc = pair_cost((U * U[nxt]).sum(1))
        pairs = K if closed else K - 1

        def energy(s):
            s = np.array(s)
            return D[np.arange(K), s].sum() + (pc[:pairs] * (s[:pairs] != s[nxt[:pairs]])).sum()

        best = min(energy(s) for s in product((0, 1), repeat=K))
        _, _, states = turning_points(P, [0, K + 1], [2], [closed])
        assert energy(states) == pytest.approx(best, abs=1e-9)


def test_graph_is_fast_on_20k_faces():
    import time

    V, F = shapes.sphere(edge=0.035)
    assert 15000 < len(F) < 30000
    L = closest_labels(V, F)
    dt = float("inf")
    for _ in range(3):  # best of 3: the bound is on the code, not on a busy machine
        t = time.perf_counter()
        g = labeling_graph(V, F, L)
        dt = min(dt, time.perf_counter() - t)
    assert g.n_charts == 6
    assert dt < 1.0, f"labeling_graph took {dt:.2f} s on {len(F)} faces (bound 1 s)"


def test_single_chart_and_single_loop():
    V, F = shapes.box(edge=0.2)
    g = labeling_graph(V, F, np.zeros(len(F), np.int8))
    assert (g.n_charts, g.n_boundaries, g.n_corners) == (1, 0, 0)
    assert g.boundary_ptr.tolist() == [0] and g.chart_boundaries.tolist() == [1 - 1]
    # +Z top against one -X chart everywhere else: one corner-less loop around the top rim
    L = np.where(closest_labels(V, F) == 4, 4, 1).astype(np.int8)
    g = labeling_graph(V, F, L)
    assert (g.n_charts, g.n_boundaries, g.n_corners) == (2, 1, 0)
    assert g.boundary_closed.tolist() == [True] and g.boundary_ends.tolist() == [[-1, -1]]
    chain = g.boundary(0)
    assert chain[0] == chain[-1] and np.unique(chain[:-1]).size == chain.size - 1
    assert np.allclose(V[chain, 2], V[:, 2].max())
    assert g.boundary_length[0] == pytest.approx(2 * (2.0 + 1.0))
