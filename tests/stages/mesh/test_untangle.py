"""Tests of the foldover-free elliptic untangler (stages/mesh/untangle.py)."""
import numpy as np
import pytest

from stages.mesh import untangle as U
from stages.mesh.shapes import box
from stages.tetrahedralize import tetrahedralize


@pytest.fixture(scope="module")
def cube():
    V, F = box((1.0, 1.0, 1.0), edge=0.25)
    r = tetrahedralize(V, F, backend="tetgen", edge_length_rel=1.5)
    return r.X, r.T, r.F


@pytest.mark.parametrize("eps", [1e-3, 0.5])
def test_gradient_matches_finite_differences(cube, eps):
    X, T, _ = cube
    G, w = U.reference_gradients(X, T)
    rng = np.random.default_rng(1)
    x = (X + 0.05 * rng.standard_normal(X.shape)).ravel()
    E, g = U.energy_and_gradient(x, T, G, w, eps, 0.25)
    d = rng.standard_normal(x.size)
    h = 1e-6
    Ep, _ = U.energy_and_gradient(x + h * d, T, G, w, eps, 0.25)
    Em, _ = U.energy_and_gradient(x - h * d, T, G, w, eps, 0.25)
    assert (Ep - Em) / (2 * h) == pytest.approx(g @ d, rel=1e-5)


def test_identity_is_the_minimum_at_rest(cube):
    X, T, _ = cube
    G, w = U.reference_gradients(X, T)
    det = U.determinants(X, T, G)
    assert np.allclose(det, 1.0, atol=1e-12)
    # at J = I with eps -> 0 the gradient vanishes (f = 3 / 1, g = 2 / 1 are stationary)
    _, g = U.energy_and_gradient(X.ravel(), T, G, w, 1e-12, 0.25)
    assert np.abs(g).max() < 1e-9


def test_untangles_one_inverted_vertex_with_fixed_boundary(cube):
    X, T, F = cube
    G, w = U.reference_gradients(X, T)
    boundary = np.unique(F)
    inner = np.setdiff1d(np.arange(len(X)), boundary)
    Xb = X.copy()
    Xb[inner[0]] += 0.6 * (X[boundary].mean(axis=0) - X[inner[0]]) + np.array([0.3, 0.2, 0.1])
    assert (U.determinants(Xb, T, G) <= 0).sum() >= 1
    index = -np.ones((len(X), 3), dtype=np.int64)
    index[inner] = np.arange(3 * len(inner)).reshape(-1, 3)
    B, c = U.selection(index, Xb)
    out = U.untangle(T, G, w, B, c, Xb[inner].ravel())
    assert out.n_inverted == 0 and out.det.min() > 0
    assert np.array_equal(out.X[boundary], Xb[boundary])  # fixed coordinates are exactly kept
    assert out.converged
    assert out.log.shape == (out.rounds, 5)


def test_valid_rounds_bound_the_smoothing_after_the_first_valid_round(cube):
    """Once min det > 0 the rounds only lower the distortion: ``valid_rounds`` caps them."""
    X, T, F = cube
    G, w = U.reference_gradients(X, T)
    boundary = np.unique(F)
    inner = np.setdiff1d(np.arange(len(X)), boundary)
    rng = np.random.default_rng(5)
    Xb = X.copy()
    Xb[inner] += 0.15 * rng.standard_normal((len(inner), 3))
    assert (U.determinants(Xb, T, G) <= 0).sum() > 0
    index = -np.ones((len(X), 3), dtype=np.int64)
    index[inner] = np.arange(3 * len(inner)).reshape(-1, 3)
    B, c = U.selection(index, Xb)
    kw = dict(max_iter=2, tol_static=0.0)  # short rounds, static only when nothing moves any more
    free = U.untangle(T, G, w, B, c, Xb[inner].ravel(), max_rounds=25, **kw)
    first_valid = int(np.argmax(free.log[:, 2] > 0)) + 1
    assert free.log[first_valid - 1, 2] > 0 and free.rounds > first_valid + 2
    for extra in (0, 2):
        out = U.untangle(T, G, w, B, c, Xb[inner].ravel(), max_rounds=25, valid_rounds=extra, **kw)
        assert out.n_inverted == 0 and out.rounds == first_valid + extra
        assert np.array_equal(out.log, free.log[: out.rounds])


def test_tied_variables_stay_tied(cube):
    """A shared variable (one plane) keeps all its coordinates equal, as the polycube needs."""
    X, T, F = cube
    G, w = U.reference_gradients(X, T)
    top = np.flatnonzero(np.isclose(X[:, 2], 1.0))
    index = np.arange(3 * len(X)).reshape(-1, 3)
    index[top, 2] = index[top[0], 2]
    _, index = np.unique(index, return_inverse=True)
    index = index.reshape(-1, 3)
    rng = np.random.default_rng(3)
    Xs = X + 0.08 * rng.standard_normal(X.shape)
    Xs[top, 2] = 1.0
    B, c = U.selection(index, np.zeros_like(X))
    z0 = np.zeros(index.max() + 1)
    z0[index.ravel()] = Xs.ravel()
    out = U.untangle(T, G, w, B, c, z0, max_rounds=5)
    assert np.ptp(out.X[top, 2]) == 0.0


def test_hex_corner_tets_of_a_unit_cube_have_identity_frames():
    P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    H = np.arange(8, dtype=np.int32)[None]
    T, G, w = U.hex_corner_tets(H, edge=1.0)
    assert T.shape == (8, 4) and w.sum() == pytest.approx(1.0)
    assert np.allclose(U.determinants(P, T, G), 1.0)
    # a hex with one corner pushed through the opposite face has inverted corner tets; untangle the corner
    Q = P.copy()
    Q[6] = [0.3, 0.3, 0.2]
    assert (U.determinants(Q, T, G) <= 0).any()
    index = -np.ones((8, 3), dtype=np.int64)
    index[6] = [0, 1, 2]
    B, c = U.selection(index, Q)
    out = U.untangle(T, G, w, B, c, Q[6])
    assert out.n_inverted == 0


def test_nothing_to_move_returns_the_start(cube):
    X, T, _ = cube
    G, w = U.reference_gradients(X, T)
    B, c = U.selection(-np.ones((len(X), 3), dtype=np.int64), X)
    out = U.untangle(T, G, w, B, c, np.zeros(0))
    assert out.rounds == 0 and out.n_inverted == 0 and np.array_equal(out.X, X)


def test_a_hopeless_run_stops_when_it_stalls(cube):
    """A boundary vertex pushed through the cube with the boundary fixed cannot be untangled: the run
    stops after ``patience`` rounds without progress instead of using every round."""
    X, T, F = cube
    G, w = U.reference_gradients(X, T)
    boundary = np.unique(F)
    inner = np.setdiff1d(np.arange(len(X)), boundary)
    corner = boundary[np.argmin(np.linalg.norm(X[boundary], axis=1))]  # the (0, 0, 0) corner
    Xb = X.copy()
    Xb[corner] = [0.9, 0.9, 0.9]
    index = -np.ones((len(X), 3), dtype=np.int64)
    index[inner] = np.arange(3 * len(inner)).reshape(-1, 3)
    B, c = U.selection(index, Xb)
    kw = dict(max_rounds=40, max_iter=30)
    out = U.untangle(T, G, w, B, c, Xb[inner].ravel(), patience=4, **kw)
    assert out.n_inverted > 0 and not out.converged
    assert out.rounds < 40
    full = U.untangle(T, G, w, B, c, Xb[inner].ravel(), patience=0, **kw)
    assert full.rounds == 40 and full.n_inverted >= out.n_inverted - 2


@pytest.mark.parametrize("sigma_min", [0.1, U.FAST_SIGMA_MIN])
def test_stuck_rounds_shrink_eps_by_the_sigma_floor(cube, sigma_min):
    """With a fold no move undoes, the energy rises as eps falls, so sigma sits at its floor and eps
    shrinks by about sqrt(1 - sigma_min) per round (the polycube and the boundary slides use the faster
    floor)."""
    X, T, F = cube
    G, w = U.reference_gradients(X, T)
    boundary = np.unique(F)
    inner = np.setdiff1d(np.arange(len(X)), boundary)
    corner = boundary[np.argmin(np.linalg.norm(X[boundary], axis=1))]
    Xb = X.copy()
    Xb[corner] = [0.9, 0.9, 0.9]
    index = -np.ones((len(X), 3), dtype=np.int64)
    index[inner] = np.arange(3 * len(inner)).reshape(-1, 3)
    B, c = U.selection(index, Xb)
    out = U.untangle(T, G, w, B, c, Xb[inner].ravel(), max_rounds=8, patience=0, sigma_min=sigma_min)
    assert out.n_inverted > 0 and out.rounds == 8
    eps = out.log[:, 0]
    assert eps[-4:] / eps[-5:-1] == pytest.approx(np.sqrt(1.0 - sigma_min), rel=0.03)


def test_a_min_det_that_only_follows_eps_down_is_no_progress():
    best = (2, -0.0379)  # a kitten polycube's log: 2 tets inverted, min det about -3 x eps
    assert not U._made_progress(2, -0.0313, 0.011, best)  # rose by 17 %, but below -eps
    assert U._made_progress(2, -0.0050, 0.011, best)      # above -eps: real progress
    assert U._made_progress(1, -0.0313, 0.011, best)      # one inverted tet fewer
    assert not U._made_progress(2, -0.0378, 0.1, best)    # above -eps but less than 1 % higher


def test_compiled_energy_is_the_formula_on_folded_and_valid_tets():
    # a plain numpy evaluation of E = sum w [(1 - theta) |J|^2 / chi^(2/3) + theta (1 + det^2) / chi]
    rng = np.random.default_rng(3)
    nX, nT, eps, theta = 60, 400, 0.05, 0.25
    x = rng.standard_normal(3 * nX)
    T = np.array([rng.choice(nX, 4, replace=False) for _ in range(nT)])
    G, w = rng.standard_normal((nT, 4, 3)), rng.random(nT)
    J = np.einsum("tic,tij->tcj", x.reshape(-1, 3)[T], G)
    D = np.linalg.det(J)
    assert (D < 0).sum() > 100 and (D > 0).sum() > 100
    s = np.sqrt(eps**2 + D**2)
    chi = np.where(D < 0, eps**2 / (2 * (s - D)), 0.5 * (D + s))  # (D + s) / 2 without cancellation
    expected = np.sum(w * ((1 - theta) * np.einsum("tcj,tcj->t", J, J) / chi ** (2 / 3)
                           + theta * (1 + D**2) / chi))
    E, g = U.energy_and_gradient(x, T, G, w, eps, theta)
    assert E == pytest.approx(expected, rel=1e-12)
    # the gradient: each coordinate's central difference
    h = 1e-6
    for k in rng.choice(x.size, 12, replace=False):
        step = np.zeros_like(x)
        step[k] = h
        fd = (U.energy_and_gradient(x + step, T, G, w, eps, theta)[0]
              - U.energy_and_gradient(x - step, T, G, w, eps, theta)[0]) / (2 * h)
        assert fd == pytest.approx(g[k], rel=1e-5, abs=1e-6 * np.abs(g).max())


def test_sliding_selection_moves_points_freely_in_planes_and_on_lines():
    P = np.arange(12, dtype=np.float64).reshape(4, 3)  # point 3 stays fixed
    d = np.array([[0.6, 0.8, 0.0]])
    B, c, z0 = U.sliding_selection(P, [0], [1], np.array([[0.0, 0.0, 1.0]]), [2], d)
    assert B.shape == (12, 3 + 2 + 1) and np.allclose(B @ z0 + c, P.ravel())
    z = z0.copy()
    z[:3] += 1.0
    z[3:5] = [0.3, -0.4]
    z[5] = 2.0
    X = (B @ z + c).reshape(4, 3)
    assert np.allclose(X[0], P[0] + 1.0)
    assert np.isclose(X[1, 2], P[1, 2]) and np.isclose(np.linalg.norm(X[1] - P[1]), 0.5)  # in its plane
    assert np.allclose(X[2], P[2] + 2.0 * d[0]) and np.allclose(X[3], P[3])
