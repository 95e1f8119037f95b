"""Axis labels of boundary triangles: 0..5 = +X, -X, +Y, -Y, +Z, -Z (the public polycube tools' convention).

All label arithmetic lives here.
"""
from __future__ import annotations

import numpy as np

NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
NONE = -1

#: (6, 3) float64, unit direction a_l of every label.
DIRECTIONS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64
)


def axis(L):
    """Axis 0..2 of labels ``L``."""
    return np.asarray(L) // 2


def sign(L):
    """+1 for even labels (+X, +Y, +Z), -1 for odd ones."""
    return 1 - 2 * (np.asarray(L) & 1)


def opposite(L):
    """The label pointing the other way along the same axis."""
    return np.asarray(L) ^ 1


def from_axis_sign(ax, sgn):
    """Label of axis ``ax`` with sign ``sgn`` (+1 or -1)."""
    return (2 * np.asarray(ax) + (np.asarray(sgn) < 0)).astype(np.int8)


def closest(N):
    """Closest-axis label of unit normals ``N`` (n, 3): argmax_l N . a_l, as int8."""
    return np.argmax(np.asarray(N) @ DIRECTIONS.T, axis=1).astype(np.int8)


def fidelity(N, L):
    """Per-face N . a_L (1 = perfectly aligned with its label)."""
    return np.einsum("ij,ij->i", np.asarray(N), DIRECTIONS[np.asarray(L)])
