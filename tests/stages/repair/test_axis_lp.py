"""Per-axis feasibility and slack LPs (stages/repair/_axis_lp.py, algorithm.md §4.3-4.4, tests T1, T2, T10)."""
import numpy as np
import pytest

from stages.mesh import adjacency, labels, shapes
from stages.mesh.simplices import face_normals
from stages.mesh.label_cleanup import untooth
from stages.repair import _axis_lp, _direction_field, _surface


def setup(V, F, L=None):
    L = labels.closest(face_normals(V, F)[0]) if L is None else L
    s = _surface.surface(V, F)
    return s, L, 1e-7 * s.diag * s.ell


@pytest.mark.parametrize("shape", ["box", "l_block", "staircase"])
def test_polycubes_are_feasible_with_zero_slack(shape):  # T1, T2
    V, F = getattr(shapes, shape)()
    s, L, tau = setup(V, F)
    for d in range(3):
        assert _axis_lp.feasibility(V, F, L, d).status == 0
        lp = _axis_lp.slack_lp(s, V, L, d, tau=tau)
        assert lp.feasible and lp.slack <= tau


def test_ring_with_step_is_infeasible_in_z_only():  # T3 (before)
    V, F = shapes.square_ring()
    s, L, tau = setup(V, F)
    status = [_axis_lp.feasibility(V, F, L, d).status for d in range(3)]
    assert status == [0, 0, 2]
    lp = _axis_lp.slack_lp(s, V, L, 2, tau=tau)
    # the jump is the step height 0.3 across a cut of the ring's width 1 (L1 length of an axis cut)
    assert lp.slack == pytest.approx(0.3, rel=0.02)


@pytest.mark.parametrize("shape", ["box", "square_ring", "screw"])
def test_feasibility_and_slack_agree(shape):  # cross-check of §4.4
    V, F = getattr(shapes, shape)()
    s, L, tau = setup(V, F)
    for d in range(3):
        infeasible = _axis_lp.feasibility(V, F, L, d).status == 2
        assert infeasible == (not _axis_lp.slack_lp(s, V, L, d, tau=tau).feasible)


def tied_wall():
    """One -Y wall triangle (p0, p1 at z = 0, p2 at z = 1) whose three vertices all belong to one +Z chart
    of four faces, plus a separate -Z triangle that no wall touches."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0, 1], [0, 1, 0], [1, 1, 0],
                  [5, 5, 0], [6, 5, 0], [5, 6, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2], [0, 3, 4], [0, 4, 1], [5, 7, 6]], np.int32)
    L = np.array([3, 4, 4, 4, 4, 5], np.int8)
    return V, F, L


def test_tied_wall_is_infeasible_and_slack_lands_on_its_chart():  # T10
    V, F, L = tied_wall()
    s, _, tau = setup(V, F, L)
    assert _axis_lp.feasibility(V, F, L, 2).status == 2
    lp = _axis_lp.slack_lp(s, V, L, 2, tau=tau)
    assert not lp.feasible
    jumped = lp.faces[lp.tv > 1e-9]
    assert jumped.size and set(jumped.tolist()) <= {1, 2, 3, 4}  # the +Z chart, never the -Z triangle
    # the wall must rise at least beta * (wall height) = 1 between its bottom and its apex
    assert lp.h[2] - max(lp.h[0], lp.h[1]) >= 1.0 - 1e-7


def test_tied_wall_other_axes_have_no_horizontal_conflict():
    V, F, L = tied_wall()
    for d in (0, 1):
        assert _axis_lp.feasibility(V, F, L, d).status == 0


def test_wall_rows_identity_is_tight():
    # h = G[:, d] satisfies every wall row with equality (the rows are 2A grad h . e_d >= 2A |P e_d|^2)
    V, F = shapes.sphere(edge=0.3)
    L = labels.closest(face_normals(V, F)[0])
    rows = _axis_lp.wall_rows(V, F, L, 2)
    lhs = np.einsum("rk,rk->r", rows.coef, V[F[rows.faces], 2])
    assert np.allclose(lhs, rows.rhs, atol=1e-12)
    assert rows.n_degenerate == 0


def test_flat_classes_are_certified_without_highs():
    # in a fast polycube of the labels the d-charts are flat, so h = G[:, d] solves both LPs exactly
    from stages.repair._quick_polycube import quick_polycube

    V, F = shapes.square_ring()
    s, L, tau = setup(V, F)
    G = quick_polycube(V, F, L).P
    for d in range(3):
        sol = _axis_lp.feasibility(G, F, L, d)
        assert sol.status == 0 and sol.method == "identity"
        lp = _axis_lp.slack_lp(s, G, L, d, tau=tau)
        assert lp.feasible and lp.slack == 0.0 and lp.solve.method == "identity"
    # the input geometry is not flat: HiGHS decides (and finds the Z conflict)
    assert _axis_lp.feasibility(V, F, L, 2).method != "identity"


def test_region_lp_matches_the_full_lp_on_the_ring():  # §4.9 restriction to the conflicting region
    from stages.repair._witness import conflict_region

    V, F = shapes.square_ring()
    s, L, tau = setup(V, F)
    region, free = conflict_region(s, V, L, 2, rings=3)
    assert 0 < region.sum() < len(F) and (L[free] == 4).all()
    part = _axis_lp.region_slack_lp(s, V, L, 2, region, free=free, tau=tau)
    full = _axis_lp.slack_lp(s, V, L, 2, tau=tau)
    assert not part.feasible and part.slack == pytest.approx(full.slack, rel=1e-6)
    assert part.h.shape == (s.nV,) and part.tv.shape == part.faces.shape
    # the jump lies on the loop chart; every other horizontal face stays flat
    hF = part.h[F]
    jumped = np.flatnonzero((hF.max(axis=1) - hF.min(axis=1) > 1e-6) & (labels.axis(L) == 2))
    assert jumped.size and free[jumped].all()


def test_feasible_axes_have_no_conflict_region():
    from stages.repair._witness import conflict_region

    V, F = shapes.box()
    s, L, _ = setup(V, F)
    assert all(conflict_region(s, V, L, d, rings=3) is None for d in range(3))


def test_label_directions_follow_the_step_rule():  # §4.3 item 3, §4.5.3
    # a top face (+Z normal) labelled -X (a riser facing -x) ascends towards +x; a bottom face labelled
    # -Y ascends towards -y; a face tilted in the (a_L, e_d) plane gets the direction of P e_d
    N = np.array([[0, 0, 1.0], [0, 0, -1.0], [0.6, 0, 0.8]])
    u = _axis_lp.label_directions(N, np.array([1, 3, 0]), 2)
    assert np.allclose(u, [[1, 0, 0], [0, -1, 0], [-0.8, 0, 0.6]])
    assert np.allclose(np.einsum("ij,ij->i", u, N), 0.0)  # tangent


def test_a_horizontal_face_labelled_as_a_wall_gets_a_strict_row():
    # in the input geometry a step band is flat; its label still makes it rise (it used to get no row)
    V, F = shapes.box()
    L = labels.closest(face_normals(V, F)[0])
    top = np.flatnonzero(L == 4)[:5]
    L[top] = 1
    rows = _axis_lp.wall_rows(V, F, L, 2)
    assert rows.n_transition == 5 and set(top.tolist()) <= set(rows.faces.tolist())
    assert (rows.rhs[np.isin(rows.faces, top)] > 0).all()


@pytest.mark.parametrize("shape", ["box", "l_block", "staircase"])
def test_boundary_aligned_directions_are_the_axis_on_polycubes(shape):
    # convex and concave level boundaries (box, L-block, staircase) all give the wall the upward e_d
    V, F = getattr(shapes, shape)()
    L = labels.closest(face_normals(V, F)[0])
    for d in range(3):
        u = _direction_field.wall_directions(V, F, L, d)
        wall = labels.axis(L) != d
        e = np.zeros(3)
        e[d] = 1.0
        assert np.allclose(u[wall], e, atol=1e-6) and np.allclose(u[~wall], 0.0)


def test_a_tongue_into_a_dent_is_feasible_along_boundary_aligned_directions():  # T9 (the LP part)
    # the -Y chart reaches into the dent with flanks along +y: rising along the projected e_y would make
    # the +Z faces beside the flanks climb along a level boundary, so only the aligned rows admit Y
    V, F = shapes.bump_box()
    L = labels.closest(face_normals(V, F)[0])
    L, _ = untooth(F, L, adjacency.face_adjacency(F)[0])
    assert _axis_lp._feasibility(V, F, L, 1).status == 2
    assert _axis_lp._feasibility(V, F, L, 1, aligned=True).status == 0
    assert [_axis_lp.feasibility(V, F, L, d).status for d in range(3)] == [0, 0, 0]
