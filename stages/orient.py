"""Global orientation of a set of area-weighted unit normals (n, 3): the rotation minimising their L1 norm.

Used by :mod:`stages.deform` (algorithm.md §2.0, after Huang et al. 2014, ``xizhonghua/polycube``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from .mesh.simplices import rotvec_to_matrix

#: (24, 3, 3) rotations of the cube group (signed permutation matrices with det +1)
_CUBE_GROUP = np.array(
    [
        P
        for P in (
            np.eye(3)[list(p)] * np.array(s)[:, None]
            for p in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))
            for s in np.array(np.meshgrid([1, -1], [1, -1], [1, -1])).reshape(3, -1).T
        )
        if np.linalg.det(P) > 0
    ]
)

#: (9³, 3) screening grid of rotation vectors, 11.25° apart, covering the fundamental zone of
#: SO(3) / cube group (every rotation is cube-equivalent to one within 45° about each axis)
_GRID = np.stack(np.meshgrid(*[np.linspace(-np.pi / 4, np.pi / 4, 9)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)


@dataclass(frozen=True)
class Orientation:
    """Best rotation found and its effect on the normalised L1 excess.

    R : (3, 3) float64 rotation, applied as ``n -> R n`` (closest to I among its 24 cube-equivalents)
    excess_before, excess_after : float
        ``(Σ A ‖n‖₁ / Σ A − 1) / (√3 − 1)`` in [0, 1] before and after: 0 when every normal is on an
        axis, 1 when every normal points along a cube diagonal.
    angle_deg : float
        Rotation angle of R.
    """

    R: np.ndarray
    excess_before: float
    excess_after: float
    angle_deg: float

    @property
    def gain(self) -> float:
        return self.excess_before - self.excess_after


def l1_excess(N, A, R=None):
    """Normalised L1 excess of normals ``N`` (n, 3) with weights ``A`` (n,) after rotation ``R``."""
    M = N if R is None else N @ np.asarray(R).T
    mean = float((A @ np.abs(M)).sum() / A.sum())
    return (mean - 1.0) / (np.sqrt(3.0) - 1.0)


def rotation_angle_deg(R):
    """Angle of the rotation ``R`` (3, 3) in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def canonical(R):
    """Of the 24 rotations P R (P in the cube group), all with the same L1 energy, the one closest to I."""
    cand = _CUBE_GROUP @ R
    return cand[np.argmax(np.trace(cand, axis1=1, axis2=2))]


def best_rotation(N, A, *, starts=4, tolerance=1e-7, max_evaluations=400) -> Orientation:
    """Rotation R minimising ``Σ_f A_f ‖R n_f‖₁`` (algorithm.md §2.0).

    Parameters
    ----------
    N : (n, 3) float64 unit normals
    A : (n,) float64 non-negative weights (face areas)
    starts : int
        Number of Nelder–Mead runs, started from the best points of the screening grid.
    tolerance : float
        Nelder–Mead tolerance on the rotation vector (radians) and on the normalised energy.
    max_evaluations : int
        Energy evaluations per starting frame (bounds the cost on flat landscapes such as a sphere).

    Returns
    -------
    Orientation

    Notes
    -----
    The exact (non-smooth) L1 energy is minimised by Nelder–Mead over a rotation vector ``r`` with
    ``R = exp(r) R0``, started from the ``starts`` best rotations ``R0`` of a 729-point screening grid
    (evaluated in one batch). The energy is invariant under the cube group, so the result
    is mapped to its representative closest to the identity (the smallest turn of the shape). Cost:
    the search uses normals merged into bins of about 7° (about a thousand at most), then one polish
    runs on bins of about 1.8°: well under a second for 30k faces.
    """
    N = np.asarray(N, dtype=np.float64)
    A = np.asarray(A, dtype=np.float64)
    if A.sum() <= 0:
        return Orientation(np.eye(3), 0.0, 0.0, 0.0)
    # the search runs on normals merged into ~7° bins (about a thousand at most), the polish on ~1.8° bins
    Nc, wc = _binned(N, A / A.sum(), bins_per_unit=8)
    # screen a grid of rotation vectors covering the fundamental zone (|r_i| <= 45°) in one batch,
    # then run Nelder-Mead from the best few grid points
    grid = rotvec_to_matrix(_GRID)
    screen = np.einsum("n,knd->k", wc, np.abs(np.einsum("nc,kdc->knd", Nc, grid)))
    best_R, best_e = np.eye(3), _energy(np.zeros(3), np.eye(3), Nc, wc)
    for k in np.argsort(screen, kind="stable")[:starts]:
        r, e = _nelder_mead(grid[k], Nc, wc, 0.1, tolerance, max_evaluations)
        if e < best_e - 1e-12:
            best_R, best_e = _rodrigues(r) @ grid[k], e
    Nf, wf = _binned(N, A / A.sum(), bins_per_unit=32)
    r, _ = _nelder_mead(best_R, Nf, wf, 0.02, tolerance, max_evaluations)
    best_R = _rodrigues(r) @ best_R
    R = canonical(best_R)
    before, after = l1_excess(N, A), l1_excess(N, A, R)
    if after >= before:  # never report a turn that does not help on the full data
        return Orientation(np.eye(3), before, before, 0.0)
    return Orientation(R=R, excess_before=before, excess_after=after, angle_deg=rotation_angle_deg(R))


def _rodrigues(r):
    """(3, 3) rotation matrix of one rotation vector (scalar code: called thousands of times)."""
    theta = float(np.sqrt(r @ r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def _energy(r, R0, N, w):
    return float((w @ np.abs(N @ (_rodrigues(r) @ R0).T)).sum())


def _nelder_mead(R0, N, w, size, tolerance, max_evaluations):
    """Local minimum of the L1 energy over ``R = exp(r) R0``: (r, energy)."""
    simplex = np.vstack([np.zeros(3), size * np.eye(3)])
    res = minimize(_energy, np.zeros(3), args=(R0, N, w), method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": tolerance, "fatol": tolerance * 1e-2,
                            "maxfev": max_evaluations})
    return res.x, float(res.fun)


def _binned(N, w, *, bins_per_unit):
    """Normals merged by rounding ``bins_per_unit · n``: (unit mean normal, summed weight) per bin."""
    _, inverse = np.unique(np.round(N * bins_per_unit).astype(np.int64), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    k = int(inverse.max()) + 1
    acc = np.stack([np.bincount(inverse, weights=w * N[:, c], minlength=k) for c in range(3)], axis=1)
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0), np.bincount(inverse, weights=w, minlength=k)
