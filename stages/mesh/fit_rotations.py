"""Closest rotations of a (k, 3, 3) stack of matrices via libigl (about 3x faster than simplices.polar)."""
from __future__ import annotations

import numpy as np


def fit_rotations(J):
    """(k, 3, 3) closest rotations ``U Vᵀ`` (det +1) of ``J``, the same as :func:`simplices.polar`.

    Notes
    -----
    ``igl.fit_rotations`` takes the k matrices interleaved (row ``i·k + t`` is row i of matrix t) and
    returns the transposed rotations side by side (3, 3k); both layouts are undone here.
    50k matrices: 0.07 s (numpy SVD 0.21 s) on the 2-core test machine.
    """
    import igl

    J = np.asarray(J, dtype=np.float64)
    if len(J) == 0:
        return np.zeros((0, 3, 3))
    S = np.ascontiguousarray(J.transpose(1, 0, 2).reshape(-1, 3))
    R = igl.fit_rotations(S, False)
    return np.ascontiguousarray(R.reshape(3, -1, 3).transpose(1, 2, 0))
