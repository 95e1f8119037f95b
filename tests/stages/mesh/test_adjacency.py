"""Tests of stages/mesh/adjacency.py."""
import numpy as np

from stages.mesh.adjacency import grow_vertices


def test_grown_rings_stop_at_the_component_and_huge_ring_counts_cost_nothing():
    # a strip of 6 triangles (vertices 0-7) and a separate triangle (8-10)
    strip = np.array([[i, i + 1, i + 2] for i in range(6)])
    cells = np.vstack([strip, [[8, 9, 10]]])
    seed = np.zeros(11, dtype=bool)
    seed[0] = True
    assert np.flatnonzero(grow_vertices(cells, seed, 1)).tolist() == [0, 1, 2]
    assert np.flatnonzero(grow_vertices(cells, seed, 2)).tolist() == [0, 1, 2, 3, 4]
    whole = grow_vertices(cells, seed, 10**12)  # "the whole component": ends at the fixpoint
    assert np.flatnonzero(whole).tolist() == list(range(8))
    assert not seed[1:].any()  # the input mask is not modified
    assert not grow_vertices(cells, np.zeros(11, dtype=bool), 10**12).any()
