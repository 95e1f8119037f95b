"""Tests of stages/mesh/graphcut.py (α-expansion of the PolyCut energy, algorithm.md §2.2.2)."""
from itertools import product

import numpy as np

from stages.mesh import graphcut, labels, shapes
from stages.mesh.simplices import face_normals


def test_expansion_move_is_exact_by_brute_force():
    rng = np.random.default_rng(0)
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [0, 5], [1, 4]])
    n = 6
    for _ in range(30):
        unary = rng.integers(0, 50, (n, 6))
        w = rng.integers(0, 40, len(pairs))
        L = rng.integers(0, 6, n)
        a = int(rng.integers(0, 6))
        best = min(
            graphcut.energy(np.where(np.array(m, bool), a, L), unary, pairs, w) for m in product((0, 1), repeat=n)
        )
        got = graphcut.expansion_move(L, a, unary, pairs, w)
        assert graphcut.energy(got, unary, pairs, w) == best
        assert ((got == L) | (got == a)).all()


def test_allowed_mask_freezes_faces():
    rng = np.random.default_rng(3)
    pairs = np.array([[0, 1], [1, 2], [2, 3]])
    unary = rng.integers(0, 50, (4, 6))
    unary[:, 2] = 0  # everybody wants label 2
    allowed = np.array([True, False, True, False])
    out = graphcut.expansion_move(np.zeros(4, int), 2, unary, pairs, np.ones(3, int), allowed)
    assert out.tolist() == [2, 0, 2, 0]


def test_sphere_energy_decreases_and_stays_six_charts():
    V, F = shapes.sphere(edge=0.1)
    N, _ = face_normals(V, F)
    L0 = labels.closest(N)
    unary, pairs, w = graphcut.polycut_costs(V, F)
    L, converged = graphcut.alpha_expansion(L0, unary, pairs, w)
    assert converged
    assert graphcut.energy(L, unary, pairs, w) < graphcut.energy(L0, unary, pairs, w)
    assert 0 < (L != L0).sum() < 0.05 * len(F)   # smoothing touches the ragged chart borders only
    assert L.dtype == np.int8


def test_box_closest_is_a_fixed_point():
    V, F = shapes.box(edge=0.1)
    N, _ = face_normals(V, F)
    L0 = labels.closest(N)
    L, converged = graphcut.graphcut_labels(V, F, L0)
    assert converged and (L == L0).all()
