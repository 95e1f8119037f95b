"""Tests of stages/mesh/label_cleanup.py (algorithm.md §2.2.3)."""
import numpy as np
import pytest

from stages.mesh import adjacency, labels, shapes
from stages.mesh.label_cleanup import cleanup, unspike, untooth
from stages.mesh.simplices import face_normals
from stages.mesh.validity import check_labeling, invalidity


def closest_labels(V, F):
    N, _ = face_normals(V, F)
    return labels.closest(N)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_box_with_two_percent_noise_restored(seed):
    V, F = shapes.box(edge=0.1)
    L0 = closest_labels(V, F)
    rng = np.random.default_rng(seed)
    noisy = L0.copy()
    m = rng.random(len(F)) < 0.02
    noisy[m] = rng.integers(0, 6, int(m.sum()))
    assert check_labeling(V, F, noisy).charts > 6
    L, n = cleanup(V, F, noisy)
    r = check_labeling(V, F, L)
    assert r.charts == 6 and r.valid
    # noise inside a side is a spike and is restored exactly; a noisy face at a box corner may keep the
    # label of an adjacent side (it just moves the chart border): allow that only for faces on box edges
    wrong = np.flatnonzero(L != L0)
    on_bound = (np.isclose(V, 0) | np.isclose(V, V.max(axis=0))).sum(axis=1) >= 2  # vertices on box edges
    assert on_bound[F[wrong]].any(axis=1).all()
    assert wrong.size <= max(1, int(0.1 * m.sum()))
    assert n == int((L != noisy).sum())


def test_cleanup_does_not_modify_input_and_is_deterministic():
    V, F = shapes.sphere(edge=0.1)
    L0 = closest_labels(V, F)
    rng = np.random.default_rng(5)
    L0[rng.random(len(F)) < 0.05] = 4
    before = L0.copy()
    a, na = cleanup(V, F, L0)
    b, nb = cleanup(V, F, L0)
    assert (L0 == before).all()
    assert (a == b).all() and na == nb


def test_unspike_single_face_island():
    V, F = shapes.box(edge=0.1)
    L = closest_labels(V, F)
    TT, _ = adjacency.face_adjacency(F)
    c = V[F].mean(axis=1)
    f = np.argmin(np.linalg.norm(c - [1.0, 0.5, 0.6], axis=1))
    L2 = L.copy()
    L2[f] = 0
    out, rounds = unspike(F, L2, TT)
    assert (out == L).all() and rounds == 1


def test_never_increases_invalidity_on_shapes():
    rng = np.random.default_rng(11)
    for V, F in (shapes.l_block(), shapes.torus(edge=0.15), shapes.staircase()):
        L = closest_labels(V, F)
        m = rng.random(len(F)) < 0.05
        L[m] = rng.integers(0, 6, int(m.sum()))
        before = invalidity(check_labeling(V, F, L))
        out, _ = cleanup(V, F, L)
        after = check_labeling(V, F, out)
        assert invalidity(after) <= before
        assert after.valid


def test_small_chart_relabelled_by_fidelity():
    """A 4-boundary but tiny +Y patch on the +Z top goes back to +Z (area below 4 mean edge²)."""
    V, F = shapes.box(edge=0.05)
    L = closest_labels(V, F)
    c = V[F].mean(axis=1)
    patch = (L == 4) & (np.abs(c[:, 0] - 1.0) < 0.05) & (np.abs(c[:, 1] - 0.5) < 0.05)
    L2 = L.copy()
    L2[patch] = 2
    out, n = cleanup(V, F, L2)
    assert (out == L).all() and n == int(patch.sum())


def teeth(F, L, TT):
    """Faces with an edge neighbour of another axis b whose plane class (faces of axis b merged across
    shared vertices) holds all three of their vertices (brute force, one class walk per axis)."""
    out = set()
    for b in range(3):
        on = L // 2 == b
        parent = list(range(int(F.max()) + 1))

        def find(v):
            while parent[v] != v:
                parent[v] = parent[parent[v]]
                v = parent[v]
            return v

        for tri in F[on]:
            for u, w in ((tri[0], tri[1]), (tri[1], tri[2])):
                parent[find(u)] = find(w)
        touched = set(F[on].ravel().tolist())
        for f, tri in enumerate(F):
            if on[f] or not all(v in touched for v in tri):
                continue
            roots = {find(v) for v in tri}
            if len(roots) == 1 and any(on[g] and find(F[g, 0]) in roots for g in TT[f]):
                out.add(f)
    return sorted(out)


def test_untooth_flips_faces_lying_in_a_neighbouring_chart_plane():
    # the dent of the bump box leaves a zig-zag +Z/-Y boundary with faces of one label whose three
    # vertices all lie on the other chart's plane (they would be degenerate in any polycube)
    V, F = shapes.bump_box()
    L0 = closest_labels(V, F)
    TT, _ = adjacency.face_adjacency(F)
    before = teeth(F, L0, TT)
    assert before
    L, rounds = untooth(F, L0, TT)
    assert rounds >= 1 and teeth(F, L, TT) == []
    changed = np.flatnonzero(L != L0)
    assert 0 < len(changed) <= len(before)
    assert set(L0[changed].tolist()) | set(L[changed].tolist()) <= {labels.NAMES.index("+Z"), labels.NAMES.index("-Y")}


def test_untooth_keeps_a_clean_labelling():
    V, F = shapes.l_block()
    L0 = closest_labels(V, F)
    TT, _ = adjacency.face_adjacency(F)
    L, rounds = untooth(F, L0, TT)
    assert rounds == 0 and np.array_equal(L, L0)


def test_cleanup_with_teeth_leaves_none():  # the repair's cleanup (the label stage's keeps them)
    V, F = shapes.bump_box()
    L0 = closest_labels(V, F)
    TT, _ = adjacency.face_adjacency(F)
    L, n = cleanup(V, F, L0, teeth=True, TT=TT)
    assert n > 0 and teeth(F, L, TT) == []


def test_cleanup_never_removes_a_label():
    # a thin plate whose +X side strip is labelled like the bottom: the -Z plane class then reaches the
    # top rim, every one-face-high side face becomes a tooth, and in this face order the teeth and the
    # charts left with too few boundaries used to cascade until the whole plate was -Z
    from stages.repair._surface import canonical_faces

    V, F = shapes.thin_plate()
    L0 = closest_labels(V, F)
    L0[L0 == 0] = 5
    order, F = canonical_faces(V, F)
    L0 = L0[order]
    TT, _ = adjacency.face_adjacency(F)
    L, _ = cleanup(V, F, L0, teeth=True, TT=TT)
    assert set(L.tolist()) == set(L0.tolist())
