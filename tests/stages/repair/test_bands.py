"""Step bands from the slack LP (stages/repair/_bands.py, algorithm.md §4.5-4.6)."""
import numpy as np

from stages.mesh import labels, shapes
from stages.mesh.labeling_graph import labeling_graph
from stages.mesh.simplices import face_normals
from stages.repair import _axis_lp, _bands, _surface


def ring_lp():
    V, F = shapes.square_ring()
    L = labels.closest(face_normals(V, F)[0])
    s = _surface.surface(V, F)
    g = labeling_graph(V, F, L)
    eps = _bands.placement_tie_break(s, g.facet2chart, g.corners)
    lp = _axis_lp.slack_lp(s, V, L, 2, tau=1e-9, tie_break=eps)
    return V, F, L, s, lp, eps


def test_tie_break_is_bounded_and_zero_far_from_corners():
    V, F, L, s, lp, eps = ring_lp()
    assert eps.min() == 0.0 and eps.max() <= 0.1 + 1e-12


def test_one_straight_step_per_chart():
    V, F, L, s, lp, _ = ring_lp()
    steps = _bands.propose_steps(s, V, L, lp)
    assert len(steps) == 1  # one horizontal chart (the ramp top) -> one step
    st = steps[0]
    assert st.axis == 2 and labels.axis(st.label) != 2
    assert st.height > 0.1
    # candidates widest first, each containing the seed, all inside the +Z chart
    sizes = [len(c) for c in st.candidates]
    assert sizes == sorted(sizes, reverse=True)
    assert all(set(st.candidates[-1].tolist()) <= set(c.tolist()) for c in st.candidates)
    assert all((L[c] == 4).all() for c in st.candidates)
    # straight: the band spans the ring's width 1 across, at most ~2 x 3 edge lengths along the wall normal
    C = V[F[st.candidates[0]]].mean(axis=1)
    s_ax = labels.axis(st.label)
    assert np.ptp(C[:, s_ax]) <= 7 * s.ell
    assert np.ptp(C[:, 3 - 2 - s_ax]) > 0.85


def test_place_steps_relabels_the_band():
    V, F, L, s, lp, _ = ring_lp()
    steps = _bands.propose_steps(s, V, L, lp)
    L2, placed = _bands.place_steps(L, steps, lambda Lx: 0)
    assert np.array_equal(np.flatnonzero(L2 != L), np.sort(placed[0]))
    assert (L2[placed[0]] == steps[0].label).all()
    assert len(placed[0]) == len(steps[0].candidates[0])  # nothing broke validity: widest kept


def test_feasible_lp_proposes_nothing():
    V, F = shapes.box()
    L = labels.closest(face_normals(V, F)[0])
    s = _surface.surface(V, F)
    lp = _axis_lp.slack_lp(s, V, L, 2, tau=1e-9)
    assert _bands.propose_steps(s, V, L, lp) == []


def test_tied_faces_are_found_and_given_back():
    # one -Y wall triangle whose three vertices lie on one +Z chart (test_axis_lp's tied wall)
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0, 1], [0, 1, 0], [1, 1, 0],
                  [5, 5, 0], [6, 5, 0], [5, 6, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2], [0, 3, 4], [0, 4, 1], [5, 7, 6]], np.int32)
    L = np.array([3, 4, 4, 4, 4, 5], np.int8)
    tied, lab = _bands.tied_faces(F, L, 2)
    assert tied.tolist() == [True, False, False, False, False, False] and lab[0] == 4
    L2 = _bands.release_tied(F, L, np.full(6, 4, np.int8), np.array([0]), 2)
    assert L2[0] == 4 and (L2[1:] == L[1:]).all()


def test_the_ring_cut_is_not_dangling():
    V, F, L, s, lp, _ = ring_lp()
    seeds = _bands.seed_components(s, L, lp)[0] >= 0
    assert seeds.any() and not _bands.dangling_seeds(s, L, lp).any()


def test_screw_corner_jumps_dangle_and_cuts_do_not():
    # the screw's first Z slack LP: one cut across the thread top and one across its bottom, one turn
    # above the thread start, plus a one-face jump at the core corner of the start on each (it lifts
    # one vertex there to the next turn): only the one-face jumps dangle
    V, F = shapes.screw(turns=2)
    L = labels.closest(face_normals(V, F)[0])
    s = _surface.surface(V, F)
    g = labeling_graph(V, F, L)
    eps = _bands.placement_tie_break(s, g.facet2chart, g.corners)
    lp = _axis_lp.slack_lp(s, V, L, 2, tau=1e-9, tie_break=eps)
    comp, n_comp, _, _ = _bands.seed_components(s, L, lp)
    dangling = _bands.dangling_seeds(s, L, lp)
    sizes = np.bincount(comp[comp >= 0])
    hit = np.unique(comp[dangling])
    assert n_comp == 4 and set(L[comp >= 0].tolist()) == {4, 5}
    assert sorted(sizes[hit].tolist()) == [1, 1] and (sizes[np.setdiff1d(np.arange(n_comp), hit)] > 5).all()
    # the dangling faces touch the core corner line x = y = -core/2 of the thread start
    corner = np.all(np.isclose(V[F[dangling]][..., :2], -0.5), axis=-1).any(axis=1)
    assert corner.all()
