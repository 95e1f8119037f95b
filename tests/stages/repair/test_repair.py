"""End-to-end label repair (stages/repair, algorithm.md §4.10 tests T3-T6, T8, T9 + properties)."""
import json

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from stages.mesh import checks, labels, shapes
from stages.mesh.errors import NonManifoldError, RepairInfeasibleError
from stages.mesh.labeling_graph import labeling_graph
from stages.mesh.simplices import face_normals
from stages.mesh.validity import check_labeling
from stages.repair import repair
from stages.repair import _axis_lp, _loop, _surface
from stages.repair._quick_polycube import quick_polycube
from stages.deform import deform
from stages.tetrahedralize import tetrahedralize


@pytest.fixture(scope="module")
def ring():
    """Tet boundary of the square ring with its closest-axis labels, and its repair (shared by tests)."""
    X, F = tets(*shapes.square_ring(edge=0.15))
    L = closest(X, F)
    return X, F, L, repair(X, F, L, X)


def tets(V, F):
    r = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    return r.X, r.F


def closest(X, F):
    return labels.closest(face_normals(X, F)[0])


def surface_of(X, F):
    used = np.unique(F)
    remap = np.full(len(X), -1)
    remap[used] = np.arange(len(used))
    return X[used], remap[F].astype(np.int32)


def all_feasible(V, F, L, L0):
    """All three feasibility LPs in the input geometry V, with the label-implied rows on the faces edited
    from L0. (Not in the fast polycube of L: its coordinates solve every LP on it, whatever L is.)"""
    return [_axis_lp.feasibility(V, F, L, d, edited=L != L0).status for d in range(3)] == [0, 0, 0]


def ring_direction_axis(C, outer=3.0, hole=1.0):
    """Axis the square ring runs along at points C (its straight sides; -1 in the corner squares)."""
    w = 0.5 * (outer - hole)
    along_x = (C[:, 0] > w) & (C[:, 0] < w + hole)
    along_y = (C[:, 1] > w) & (C[:, 1] < w + hole)
    return np.where(along_x & ~along_y, 0, np.where(along_y & ~along_x, 1, -1))


@pytest.mark.parametrize("shape, charts_before", [("square_ring", 11), ("tray", 12)])
def test_ring_and_tray_get_one_step(shape, charts_before):  # T3, T4
    X, F = tets(*getattr(shapes, shape)())
    L = closest(X, F)
    before = check_labeling(X, F, L)
    assert before.valid and before.charts == charts_before  # locally valid ...
    r = repair(X, F, L, X)
    m = r.metrics
    assert m.infeasible_axes_before == [2]  # ... but infeasible in Z only
    assert m.infeasible_axes_after == [] and m.converged and not m.strict_cuts  # the first pass suffices
    assert m.steps_inserted == 1 and r.step_axis.tolist() == [2]
    assert_steps_hold_their_faces(r)
    band = r.step_faces
    assert (r.L[band] == r.step_label[0]).all() and (L[band] == 4).all()  # cut into the +Z ramp
    # the new wall is perpendicular to Z and to the ring where it crosses it (its normal runs along the ring)
    C = X[F[band]].mean(axis=1)
    direction = ring_direction_axis(C)
    assert (direction == labels.axis(r.step_label[0])).mean() > 0.9
    assert m.labeling.charts == charts_before + 2 and m.labeling.valid
    V, Fs = surface_of(X, F)
    assert all_feasible(V, Fs, r.L, L)
    assert m.quick_polycube_flipped < 0.01 * len(F) and sum(m.quick_polycube_flipped_axes) < 0.01 * len(F)
    assert m.quick_polycube_flipped < m.quick_polycube_flipped_before
    assert m.lp_disagreements == 0 and m.lp_retries == 0


def test_a_step_in_the_wrong_direction_stays_infeasible(ring):
    # the ring's band with the opposite label asks the ramp to jump down where it must jump up: the LP in
    # the input geometry says so (in the fast polycube of that labelling it would pass: the wall folds)
    X, F, L, r = ring
    V, Fs = surface_of(X, F)
    band = r.step_faces
    wrong = r.L.copy()
    wrong[band] = labels.opposite(r.step_label[0])
    assert _axis_lp.feasibility(V, Fs, r.L, 2, edited=r.L != L).status == 0
    assert _axis_lp.feasibility(V, Fs, wrong, 2, edited=wrong != L).status == 2
    G = quick_polycube(V, Fs, wrong).P
    assert _axis_lp.feasibility(G, Fs, wrong, 2).status == 0  # the void check this replaces


def test_one_round_is_not_enough_for_the_screw():
    # one round puts one step on each helical chart at the same angle, which does not make Z feasible
    # (the fast polycube still folds ~3% of the faces, by its Z coordinate): reported, not accepted
    X, F = tets(*shapes.screw(turns=2))
    L = closest(X, F)
    with pytest.raises(RepairInfeasibleError, match="infeasible after 1 rounds") as info:
        repair(X, F, L, X, max_rounds=1, raise_infeasible=True)
    assert info.value.axes == [2]
    r = repair(X, F, L, X, max_rounds=1, raise_infeasible=False)
    m = r.metrics
    assert m.infeasible_axes_after == [2] and not m.converged and m.steps_inserted >= 2
    assert m.quick_polycube_flipped_axes[2] > 0.01 * len(F)
    assert_steps_hold_their_faces(r)


def assert_steps_hold_their_faces(r):
    """Every reported step has faces, and they all carry its wall label in the result."""
    assert len(r.step_axis) == r.metrics.steps_inserted and (np.diff(r.step_ptr) > 0).all()
    for a, b, lab in zip(r.step_ptr[:-1], r.step_ptr[1:], r.step_label):
        assert (r.L[r.step_faces[a:b]] == lab).all()


def test_screw_gets_a_step_on_each_helical_chart():  # T5
    X, F = tets(*shapes.screw(turns=2))
    L = closest(X, F)
    before = check_labeling(X, F, L)
    r = repair(X, F, L, X, max_rounds=6, raise_infeasible=False)
    m = r.metrics
    assert m.infeasible_axes_before == [2]
    assert m.infeasible_axes_after == [] and m.rounds <= 6
    V, Fs = surface_of(X, F)
    assert all_feasible(V, Fs, r.L, L)
    # the fast polycube no longer folds by Z (the input's folds, ~6 % of the faces, are all Z); the few
    # X and Y folds are at the walls of the wide step bands
    assert m.quick_polycube_flipped_axes[2] < 0.002 * len(F) and m.quick_polycube_flipped < 0.015 * len(F)
    # a band on the +Z top and on the -Z bottom of the thread
    assert {4, 5} <= set(L[r.step_faces].tolist())
    # the input has two strict corner violations at the thread start (it is only relaxed-valid)
    assert before.valid_relaxed and before.invalid_corners == 2
    assert m.labeling.valid and m.converged
    assert m.labeling.invalid_charts == 0 and m.labeling.invalid_boundaries == 0
    assert m.strict_cuts  # the first pass ends strictly invalid: the labels are the strict pass's
    assert m.steps_inserted == 4  # on each helical chart one cut per turn
    assert_steps_hold_their_faces(r)


@pytest.mark.parametrize("turns, converged", [(1, [False, True, False, True]), (2, [False, False, True, True])])
def test_screw_needs_both_strict_cut_rules(turns, converged):
    # the first pass follows the LP's cheapest cuts (one per helical chart, one turn above the thread
    # start, LP-realisable through one-face corner jumps) and ends strictly invalid or infeasible;
    # keeping the LP off the dangling jumps, and making cuts at chart corners dearer, are each needed
    # for one of the two screws (options: none, strict cuts, tie-break, both)
    X, F = tets(*shapes.screw(turns=turns))
    L = closest(X, F)
    order, Fc = _surface.canonical_faces(X, F)  # as repair() does
    surf, _ = _surface.compact(X, Fc)
    Y = X[surf.vert]
    L = L[order]
    strict = _loop.STRICT_TIE_BREAK
    kws = (dict(), dict(strict_cuts=True), dict(tie_break=strict), dict(strict_cuts=True, tie_break=strict))
    outcomes = [_loop.run(surf, Y, L, _loop.Options(**kw)) for kw in kws]
    assert [_loop._converged(Y, surf.F, o) for o in outcomes] == converged


def test_screw_repair_in_the_deformed_geometry():
    # as in the pipeline: the LPs run in the rotation-deformed shape; there the second cuts halve the
    # LP slack almost exactly and the progress guard stops the loop, after which the corners are split
    V, F = shapes.screw(turns=2)
    t = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    Y = deform(t.X, t.T, t.F).Y
    r = repair(t.X, t.F, closest(t.X, t.F), Y)
    assert r.metrics.converged and r.metrics.strict_cuts and r.metrics.steps_inserted == 4


def test_screw_repair_survives_round_off():
    # coordinates off by up to 4e-9 (a mesh written with 8 digits and read back): the LP rows of the
    # axis-aligned faces then mix 1e-12 with 1e-1, and HiGHS failed with status 4 on every method
    # before the coefficient snap and the retry without presolve (either one suffices here)
    X, F = tets(*shapes.screw(turns=2))
    L = closest(X, F)
    rng = np.random.default_rng(2)
    Xn = X + (rng.random(X.shape) - 0.5) * 8e-9
    r = repair(Xn, F, L, Xn)
    assert r.metrics.converged and r.metrics.strict_cuts and r.metrics.steps_inserted == 4


def test_repair_does_not_depend_on_the_triangle_numbering():
    X, F = tets(*shapes.screw(turns=2))
    L = closest(X, F)
    perm = np.random.default_rng(5).permutation(len(F))
    rolled = np.roll(F[perm], 1, axis=1)  # same orientation, another first vertex
    a = repair(X, F, L, X)
    b = repair(X, rolled, L[perm], X)
    assert a.metrics.converged and np.array_equal(b.L, a.L[perm])
    steps = lambda r, ids: sorted(sorted(f) for f in np.split(ids[r.step_faces], r.step_ptr[1:-1]))
    assert steps(b, perm) == steps(a, np.arange(len(F)))


def test_noisy_box_is_cleaned_without_steps():  # T6
    X, F = tets(*shapes.box())
    L = closest(X, F)
    rng = np.random.default_rng(7)
    idx = rng.choice(len(F), int(0.02 * len(F)), replace=False)
    L[idx] = (L[idx] + rng.integers(1, 6, len(idx))) % 6
    assert check_labeling(X, F, L).charts > 6
    r = repair(X, F, L, X)
    assert r.metrics.steps_inserted == 0
    assert r.metrics.labeling.charts == 6 and r.metrics.labeling.valid
    assert r.metrics.infeasible_axes_after == []


def test_thin_plate_opposite_labels_are_separated():  # T8
    X, F = tets(*shapes.thin_plate())
    L = closest(X, F)
    L[L == 0] = 5  # +X side strip labelled like the bottom: -Z touches +Z
    assert check_labeling(X, F, L).invalid_boundaries > 0
    r = repair(X, F, L, X)
    assert r.metrics.opposite_bands >= 1
    assert r.metrics.labeling.valid and r.metrics.labeling.invalid_boundaries == 0
    assert r.metrics.infeasible_axes_after == []


def test_bump_box_stays_valid_and_feasible():  # T9 (the dent moves the +Z/-Y boundary off the edge)
    X, F = tets(*shapes.bump_box())
    L = closest(X, F)
    r = repair(X, F, L, X, raise_infeasible=True)
    assert r.metrics.infeasible_axes_after == []
    assert r.metrics.labeling.valid and r.metrics.labeling.charts == 6
    assert r.metrics.labeling.turning_points <= check_labeling(X, F, L).turning_points
    assert r.metrics.steps_inserted == 0  # the tongue is no conflict: the LP's boundary-aligned rows admit it
    assert r.metrics.quick_polycube_flipped < 0.01 * len(F)


def test_by_default_an_unfinished_repair_is_reported_not_raised(ring):
    X, F, L, _ = ring
    r = repair(X, F, L, X, max_rounds=0)
    assert r.metrics.infeasible_axes_after == [2] and not r.metrics.converged
    assert np.array_equal(r.L, L)


def test_disabled_reports_but_does_not_edit(ring):
    X, F, L, _ = ring
    r = repair(X, F, L, X, enabled=False)
    assert np.array_equal(r.L, L) and r.L is not L
    assert r.metrics.infeasible_axes_before == [2] and not r.metrics.converged
    assert r.step_ptr.tolist() == [0] and r.step_faces.size == 0


def test_unrepaired_infeasibility_raises_with_a_witness(ring):
    X, F, L, _ = ring
    with pytest.raises(RepairInfeasibleError, match="infeasible after 0 rounds") as info:
        repair(X, F, L, X, max_rounds=0, raise_infeasible=True)
    assert info.value.axes == [2]
    assert len(info.value.witness_faces) > 0 and set(L[info.value.witness_faces].tolist()) == {4}


def test_inputs_are_not_mutated_and_result_is_deterministic(ring):
    X, F, L, a = ring
    X0, F0, L0 = X.copy(), F.copy(), L.copy()
    b = repair(X, F, L, X)
    assert np.array_equal(X, X0) and np.array_equal(F, F0) and np.array_equal(L, L0)
    assert np.array_equal(a.L, b.L) and np.array_equal(a.step_faces, b.step_faces)
    assert a.L.dtype == np.int8 and a.step_ptr.dtype == np.int32 and a.step_height.dtype == np.float64


def test_artifacts(tmp_path, ring):
    from pipeline.artifacts import repair as artifacts

    X, F, L, r = ring
    artifacts.write(r, {"X": X, "F": F, "L": L, "Y": X}, tmp_path)
    steps = json.loads((tmp_path / "steps.json").read_text())
    assert len(steps) == r.metrics.steps_inserted == 1
    assert steps[0]["axis"] == 2 and len(steps[0]["triangles"]) == r.step_ptr[1]
    assert len((tmp_path / "labeling.txt").read_text().split()) == len(F)
    assert (tmp_path / "repair_before.png").stat().st_size > 0 and (tmp_path / "repair_after.png").stat().st_size > 0


# ---------------------------------------------------------------- properties: unions of unit cubes

def cube_union(cells, degrees, axis):
    """Union of unit cubes at integer ``cells`` (manifold3d), refined to edge <= 0.35, rotated."""
    import manifold3d as m3d
    import trimesh

    solid = None
    for c in cells:
        cube = m3d.Manifold.cube([1.0, 1.0, 1.0]).translate(list(map(float, c)))
        solid = cube if solid is None else solid + cube
    mesh = solid.to_mesh()
    V, F = np.asarray(mesh.vert_properties[:, :3], float), np.asarray(mesh.tri_verts, np.int64)
    V, F = trimesh.remesh.subdivide_to_size(V, F, max_edge=0.35)
    t = trimesh.Trimesh(V, F, process=True)
    # cells touching along an edge only give a non-manifold union once vertices are merged: skip those
    try:
        checks.require_closed_manifold(np.asarray(t.faces, np.int32))
    except NonManifoldError:
        assume(False)
    V, F = shapes.rotated(np.asarray(t.vertices), np.asarray(t.faces, np.int32), axis=axis, degrees=degrees)
    return V, F


@st.composite
def polycube_animals(draw):
    """Face-connected sets of 2-6 cells in a 3x3x2 box (genus 0-2 shapes occur)."""
    n = draw(st.integers(2, 6))
    cells = [(0, 0, 0)]
    while len(cells) < n:
        base = cells[draw(st.integers(0, len(cells) - 1))]
        step = draw(st.sampled_from([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]))
        c = tuple(int(np.clip(b + s, 0, 2 if i < 2 else 1)) for i, (b, s) in enumerate(zip(base, step)))
        if c not in cells:
            cells.append(c)
    degrees = draw(st.floats(0.0, 9.5))
    axis = draw(st.sampled_from([(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1), (1, 2, 0)]))
    return cells, degrees, axis


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(polycube_animals())
def test_rotated_cube_unions_are_feasible_and_get_no_steps(sample):
    V, F = cube_union(*sample)
    L = closest(V, F)
    r = repair(V, F, L, V)
    assert r.metrics.infeasible_axes_before == []
    assert r.metrics.steps_inserted == 0 and r.metrics.infeasible_axes_after == []


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(polycube_animals(), st.integers(0, 2**16))
def test_label_noise_on_cube_unions_is_cleaned_without_steps(sample, seed):
    V, F = cube_union(*sample)
    L = closest(V, F)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(F), max(1, int(0.01 * len(F))), replace=False)
    L[idx] = (L[idx] + rng.integers(1, 6, len(idx))) % 6
    r = repair(V, F, L, V)
    assert r.metrics.steps_inserted == 0 and r.metrics.infeasible_axes_after == []


def test_region_lp_gives_the_whole_surface_result(ring):  # §4.9: the restriction is a speed-up only
    from stages.repair import _loop, _surface

    X, F, L, r = ring
    surf, _ = _surface.compact(X, F)
    whole = _loop.run(surf, X[surf.vert], L, _loop.Options(lp_region_rings=-1))
    assert np.array_equal(whole.L, r.L) and len(whole.steps) == r.metrics.steps_inserted == 1


def test_an_unfinished_repair_is_kept_only_when_it_improves():
    from stages.repair import improves

    assert improves([0, 2], [2], 9, 30, True, True)          # one axis fewer
    assert improves([2], [2], 9, 3, False, False)            # same axes, fewer folded faces
    assert not improves([0, 2], [0, 2], 2, 5, True, False)   # the cinolib_torus case: worse on every count
    assert not improves([2], [], 9, 0, True, False)          # never turn a valid labelling invalid
    assert not improves([1], [0, 1], 0, 0, False, False)


def test_repair_on_a_real_torus_never_makes_it_worse(surfaces_dir):
    # in the benchmark (pytetwild tets) the repair of cinolib_torus once made things worse: the same two
    # axes infeasible, fast-polycube flips 2 -> 5, validity lost; such results must now be reverted
    from pipeline import io
    from stages.deform import deform
    from stages.label import label
    from stages.mesh.validity import check_labeling
    from stages.tetrahedralize import tetrahedralize

    inp = io.load_input(str(surfaces_dir / "cinolib_torus.obj"))
    t = tetrahedralize(inp.V, inp.F, backend="tetgen")
    d = deform(t.X, t.T, t.F)
    lab = label(d.Y, t.F, t.X)
    r = repair(t.X, t.F, lab.L, d.Y)
    m = r.metrics
    assert len(m.infeasible_axes_after) <= len(m.infeasible_axes_before)
    if check_labeling(d.Y, t.F, lab.L).valid:
        assert m.labeling.valid
    if m.reverted:
        assert np.array_equal(r.L, lab.L) and m.steps_inserted == 0


def test_steps_whose_faces_were_taken_back_are_not_reported(ring):
    """A later step, round or tied-face release can relabel a band's faces: the result lists a step only
    with the faces that still carry its wall label, and drops a step left with none."""
    from stages.repair import _loop, _result
    from stages.repair._bands import Step

    X, F, L, _ = ring
    report = check_labeling(X, F, L)
    out = _loop.Outcome(L=L.copy(), L_input=L.copy())
    top = np.flatnonzero(L == 4)[:6]
    out.L[top[:3]] = 0                       # the first step keeps 3 of its faces ...
    first = Step((top,), 2, 0, 0.5, 0, 1.0)
    gone = Step((top[3:],), 2, 1, 0.2, 0, 1.0)  # ... the second none (its faces are +Z again)
    out.steps = [(first, top, 0), (gone, top[3:], 1)]
    r = _result(out, L, report, (0, 0, [0, 0, 0]), True, False)
    assert r.metrics.steps_inserted == 1 and r.step_ptr.tolist() == [0, 3]
    assert r.step_faces.tolist() == top[:3].tolist() and r.step_label.tolist() == [0]
    assert_steps_hold_their_faces(r)


def test_tidy_mends_the_one_face_charts_the_last_steps_leave(ring):
    """The rounds spare the step bands from the cleanup; once every axis is feasible, the final tidy
    does not (hexme_i02o_m2's 3 steps left 3 one- or two-face charts and a +Y|-Y boundary)."""
    from stages.mesh.label_cleanup import invalidity_count

    X, F, L, r = ring
    surf, _ = _surface.compact(X, F)
    Y = X[surf.vert]
    broken = r.L.copy()
    f = r.step_faces[0]
    broken[f] = labels.opposite(broken[f])  # a one-face chart opposite its band: V1 and V2 broken
    assert not check_labeling(Y, surf.F, broken).valid
    out = _loop.Outcome(L=broken.copy(), L_input=L.copy())
    _loop._tidy(Y, surf.F, surf.TT, lambda Lx: invalidity_count(Y, surf.F, Lx, surf.TT)[0], _loop.Options(), out)
    assert check_labeling(Y, surf.F, out.L).valid and all_feasible(Y, surf.F, out.L, L)
    assert out.cleanup_changed >= 1 and (out.L != r.L).sum() <= 3


def test_an_unfinished_repair_is_tidied_without_more_infeasible_axes(ring):
    """A repair that stops with an axis infeasible still gets the final tidy: a chart with too few
    boundaries is never a polycube face (hexme_i02o_m2 stopped by the guard with a two-boundary step
    band, and its polycube folded around it), so it goes when no more axes become infeasible."""
    from stages.mesh.label_cleanup import invalidity_count

    X, F, L, _ = ring
    surf, _ = _surface.compact(X, F)
    Y = X[surf.vert]
    L = closest(Y, surf.F)
    opt = _loop.Options()
    axes = _loop.infeasible_axes(Y, surf.F, L, opt, _loop.Outcome(L=L))
    assert axes == [2]  # the ring's ramp: unrepaired, Z is infeasible
    g = labeling_graph(Y, surf.F, L)
    inner = ~np.isin(surf.F, g.boundary_vertices).any(axis=1) & (L == 0)
    broken = L.copy()
    broken[np.flatnonzero(inner)[0]] = 2  # a one-face +Y island in a +X wall: one boundary, V1 broken
    assert not check_labeling(Y, surf.F, broken).valid
    out = _loop.Outcome(L=broken.copy(), L_input=broken.copy())
    left = _loop._tidy(Y, surf.F, surf.TT, lambda Lx: invalidity_count(Y, surf.F, Lx, surf.TT)[0], opt, out, axes)
    assert check_labeling(Y, surf.F, out.L).valid and np.array_equal(out.L, L)
    assert left == [2] and out.cleanup_changed == 1


@pytest.mark.parametrize("touches, kept", [({"tidy-cut": 1, "cut-tidy": 0}, "cut-tidy"),
                                           ({"tidy-cut": 0, "cut-tidy": 0}, "tidy-cut"),
                                           ({"tidy-cut": 1, "cut-tidy": 1}, "tidy-cut")])
def test_unfinished_repair_keeps_the_tidy_and_cut_order_with_fewer_touches(monkeypatch, touches, kept):
    """hexme_i02o_m2: tidied first, its coplanar cuts were refused and a +Y and a -Y chart met in one
    plane; cut first, they were kept. Tidied first is kept on a tie (cinolib_bunny's better mesh)."""
    def tidy(Y, F, TT, invalidity, opt, out, axes=()):
        out.L = out.L + ["tidy"]
        return list(axes)

    def cut(Y, F, TT, invalidity, out, guard):
        out.L = out.L + ["cut"]
        return None

    monkeypatch.setattr(_loop, "_tidy", tidy)
    monkeypatch.setattr(_loop, "_cut_coplanar", cut)
    monkeypatch.setattr(_loop, "_n_touches", lambda Y, F, L: touches["-".join(L)])
    out = _loop.Outcome(L=[])
    _loop._finish(None, None, None, None, _loop.Options(), out, [0])
    assert "-".join(out.L) == kept and out.infeasible_after == [0]
    finished = _loop.Outcome(L=[])  # every axis feasible: tidied first, no second order tried
    monkeypatch.setattr(_loop, "_split_corners", lambda *a: None)
    _loop._finish(None, None, None, None, _loop.Options(), finished, [])
    assert finished.L == ["tidy", "cut"] and finished.infeasible_after == []
