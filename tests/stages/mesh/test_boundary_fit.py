"""Tests of stages/mesh/boundary_fit.py and of the boundary fit in postprocess (fit_hausdorff)."""
import numpy as np
import pytest

from stages.mesh import hexmesh, shapes
from stages.mesh.boundary_fit import fit_boundary, quad_errors
from stages.mesh.hex_quality import HEX_CORNERS, scaled_jacobian, surface_samples
from stages.mesh.projection import SurfaceProjector
from stages.mesh.simplices import mean_edge_length
from stages.postprocess import postprocess


def ball_hexes(n=6, stretch=0.3):
    """A hex grid of [-1, 1]^3 mapped radially onto the unit ball, its cells (1 + stretch) / (1 - stretch)
    times as wide at x = +1 as at x = -1: large quads on one side, as where a polycube shrank a bulge."""
    t = np.linspace(-1.0, 1.0, n + 1)
    g = np.stack(np.meshgrid(t, t, t, indexing="ij"), axis=-1).reshape(-1, 3)
    g[:, 0] += stretch * (g[:, 0] ** 2 - 1.0)
    idx = np.arange((n + 1) ** 3).reshape((n + 1,) * 3)
    i, j, k = (a.ravel() for a in np.meshgrid(*(np.arange(n),) * 3, indexing="ij"))
    H = np.stack([idx[i + a, j + b, k + c] for a, b, c in HEX_CORNERS], axis=1)
    radius, cube = np.linalg.norm(g, axis=1), np.abs(g).max(axis=1)
    return g * np.divide(cube, radius, out=np.ones_like(radius), where=radius > 0)[:, None], H


@pytest.fixture(scope="module")
def ball():
    P, H = ball_hexes()
    V, F = shapes.sphere(radius=1.0, edge=0.05)
    projector = SurfaceProjector(V, F)
    Q, _ = hexmesh.boundary_quads(H)
    boundary = np.unique(Q)
    P[boundary] = projector.onto_faces(P[boundary])
    return P, H, Q, projector, surface_samples(V, F, 0.25 * mean_edge_length(P, Q))[0]


def test_quad_errors_are_the_farthest_samples_nearest_each_quad():
    P = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    samples = np.array([[0.5, 0.5, 0.2], [0.2, 0.7, -0.3], [3.0, 0.5, 0.0]])  # the last one 2 off the edge
    assert quad_errors(P, np.array([[0, 1, 2, 3]]), samples) == pytest.approx([2.0])


def test_the_fit_shrinks_the_quads_in_error_on_the_surface_above_the_floor(ball):
    P, H, Q, projector, samples = ball
    sj = scaled_jacobian(P, H)
    start = quad_errors(P, Q, samples)
    movable = np.zeros(len(P), dtype=bool)
    movable[np.unique(Q)] = True
    movable[P[:, 0] < -0.5] = False  # the small quads' side stays: only movable points move
    floor = 0.5
    P2, sj2, errors = fit_boundary(P, H, Q, sj, movable, projector, samples, floor=floor,
                                   above=0.5 * start.max())
    assert errors == pytest.approx(quad_errors(P2, Q, samples))
    assert errors.max() < 0.85 * start.max()  # measured 0.79 x (0.71 x with every point movable)
    assert np.allclose(sj2, scaled_jacobian(P2, H))
    assert np.all(sj2 >= np.minimum(sj, floor) - 1e-12)  # no hex below the floor or its own start
    moved = np.any(P2 != P, axis=1)
    assert moved.any() and not (moved & ~movable).any()
    assert np.allclose(projector.onto_faces(P2[moved]), P2[moved], atol=1e-12)  # still on the input


def test_no_floor_still_inverts_no_hex(ball):
    P, H, Q, projector, samples = ball
    sj = scaled_jacobian(P, H)
    movable = np.zeros(len(P), dtype=bool)
    movable[np.unique(Q)] = True
    P2, sj2, _ = fit_boundary(P, H, Q, sj, movable, projector, samples, floor=-1.0, above=0.0, step=2.0,
                              sweeps=5)  # without the guard: 25 hexes inverted
    assert np.any(P2 != P) and np.all(sj2 > 0)


def test_nothing_moves_where_no_quad_is_in_error(ball):
    P, H, Q, projector, samples = ball
    sj = scaled_jacobian(P, H)
    movable = np.zeros(len(P), dtype=bool)
    movable[np.unique(Q)] = True
    above = 1.01 * quad_errors(P, Q, samples).max()
    P2, sj2, _ = fit_boundary(P, H, Q, sj, movable, projector, samples, floor=0.0, above=above)
    assert np.array_equal(P2, P) and np.array_equal(sj2, sj)


@pytest.fixture(scope="module")
def padded_ball():
    """Postprocess of a coarse radial ball grid (padded: min / mean SJ 0.72 / 0.89) at three fit goals:
    none, one its minimum can meet (0.8 % of the diagonal; 0.95 % without the fit) and one it cannot.
    Without the mean polish, which comes after the fit and may raise the minimum (0.72 -> 0.76 with no
    goal), so that the figures are the fit's."""
    P, H = ball_hexes(5, 0.0)
    V, F = shapes.sphere(radius=1.0, edge=0.05)
    return {goal: postprocess(P, H, V, F, padding="on", fit_hausdorff=goal, mean_polish=False).metrics
            for goal in (0.0, 0.008, 0.006)}


def test_the_fit_spends_min_sj_to_meet_its_goal(padded_ball):
    off, met = padded_ball[0.0], padded_ball[0.008]
    assert off.fit_floor == 0.0
    assert met.hex.hausdorff_rel <= 0.008 < off.hex.hausdorff_rel  # measured 0.77 %, 0.95 %
    # one floor lower than the minimum (0.722 -> 0.70) was needed; no hex went below it
    assert met.fit_floor == pytest.approx(0.70) and met.fit_floor < off.hex.min_scaled_jacobian
    assert met.hex.min_scaled_jacobian >= met.fit_floor - 1e-12
    assert met.hex.inverted == 0


def test_the_fit_keeps_the_minimum_for_a_goal_it_cannot_meet(padded_ball):
    off, unmet = padded_ball[0.0], padded_ball[0.006]
    assert 0.006 < unmet.hex.hausdorff_rel < off.hex.hausdorff_rel  # measured 0.80 %: the first pass, kept
    assert unmet.fit_floor == pytest.approx(off.hex.min_scaled_jacobian, abs=1e-6)
    assert unmet.hex.min_scaled_jacobian >= off.hex.min_scaled_jacobian - 1e-12
