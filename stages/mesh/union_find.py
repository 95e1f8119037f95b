"""Equivalence classes of integer ids from pairs (union-find done by sparse connected components)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


def classes(n, pairs):
    """Class id (0..k-1) of each of ``n`` ids after merging every pair in ``pairs`` (m, 2).

    Returns
    -------
    k : int, number of classes
    labels : (n,) int32
    """
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    g = sp.coo_matrix((np.ones(len(pairs), dtype=np.int8), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    k, lab = connected_components(g, directed=False)
    return int(k), lab.astype(np.int32)
