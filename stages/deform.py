"""Rotation-driven volumetric deformation of a tet mesh (X, T) with boundary F (algorithm.md §2.0, §2.1).

Boundary normals are pulled towards their nearest axis while the tets stay locally rigid: per
iteration, target rotations of the boundary vertices are smoothed on the surface, extended
harmonically into the volume, applied to the current local frames of the tets, and a Poisson solve
with the rest stiffness (factored once) gives the new positions.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp

from . import orient as _orient
from .mesh import checks, sparse, strict
from .mesh.errors import InvalidMeshError
from .mesh.fit_rotations import fit_rotations
from .mesh.labels import DIRECTIONS
from .mesh.simplices import (
    deformation_gradients,
    face_normals,
    gradient_rhs,
    mean_edge_length,
    rotvec_between,
    rotvec_to_matrix,
    stiffness,
    tet_gradients,
    vertex_normals,
)

VERSION = 1

_COS_10DEG = float(np.cos(np.radians(10.0)))


@dataclass(frozen=True)
class DeformMetrics:
    alignment_error_before: float   # area-weighted mean of 1 - max_l n_f . a_l on X (before any rotation)
    alignment_error_after: float    # the same on Y
    aligned_area_10deg: float       # share of the boundary area of Y within 10° of an axis
    inverted_tets: int              # tets of Y with det(grad Y) <= 0 (always 0)
    min_volume_ratio: float         # min over tets of vol(Y) / vol(X)
    iterations: int                 # accepted iterations
    best_iteration: int             # the returned iterate (lowest alignment error; 0 = the rest shape)
    n_step_halvings: int            # α back-offs caused by inverted tets
    converged: bool                 # stopped because aligned or stalled (not by max_iterations / α underflow)
    stop_reason: str                # 'aligned', 'stalled', 'max_iterations' or 'step_underflow'
    orientation_applied: bool
    orientation_angle_deg: float    # angle of the applied global rotation (0 when none)
    orientation_gain: float         # drop of the normalised L1 excess the best rotation offers (0 if orient='off')
    solver: str                     # sparse factorisation backend


@dataclass(frozen=True)
class DeformResult:
    Y: np.ndarray       # (nX, 3) float64 deformed positions of X (global rotation included)
    R: np.ndarray       # (3, 3) float64 global rotation applied before deforming (I when none)
    log: np.ndarray     # (k, 3) float64 per accepted iteration: alignment error, step α, min volume ratio
    metrics: DeformMetrics


def deform(
    X,
    T,
    F,
    *,
    max_iterations: int = 40,
    stop_alignment: float = 1e-3,
    stall_tolerance: float = 1e-4,
    stall_iterations: int = 3,
    confidence_delta: float = 0.1,
    smoothing_sigma_rel: float = 2.0,
    step: float = 1.0,
    max_stretch: float = 1.5,
    min_step: float = 1.0 / 16.0,
    orient: Literal["auto", "on", "off"] = "auto",
    orient_min_gain: float = 0.05,
) -> DeformResult:
    """Deform the tet mesh so that its boundary normals approach the nearest coordinate axis.

    Parameters
    ----------
    X : (nX, 3) float64 rest positions
    T : (nT, 4) int32 positively oriented tets
    F : (nF, 3) int32 boundary triangles into X, outward
    max_iterations : int
        Upper bound on accepted iterations.
    stop_alignment : float
        Stop when the alignment error (area-weighted mean of ``1 - max_l n·a_l``) falls below this.
    stall_tolerance, stall_iterations : float, int
        Stop when the error improved by less than ``stall_tolerance`` for ``stall_iterations`` iterations in a row.
    confidence_delta : float
        δ_w of the confidence weight ``w = min(1, (c1 - c2) / δ_w)`` (c1 ≥ c2 the two best axis cosines).
    smoothing_sigma_rel : float
        Width σ_s of the implicit smoothing of the rotation field, in mean boundary edge lengths.
    step : float
        Step factor α ∈ (0, 1] on the target rotations.
    max_stretch : float
        Target frames keep the current stretch of each tet, with singular values clipped to
        ``[1/max_stretch, max_stretch]``; 1 = pure rotations (algorithm.md §2.1.6), which stalls far from
        alignment on curved shapes because the shape cannot change without stretch.
    min_step : float
        α is halved when a tet inverts; below ``min_step`` the stage stops with the last good Y.
    orient : {'auto', 'on', 'off'}
        Global rotation minimising ``Σ A_f ‖R n_f‖₁`` before deforming: 'on' always, 'off' never, 'auto'
        when it lowers the normalised L1 excess (0 = all normals on axes, 1 = all on cube diagonals)
        by at least ``orient_min_gain``.
    orient_min_gain : float
        Threshold of 'auto' (0.05 ≈ every face turned about 2° closer to an axis).

    Returns
    -------
    DeformResult

    Raises
    ------
    InvalidMeshError
        Bad shapes or ids, non-positive tets, or an empty mesh.

    Notes
    -----
    One iteration (algorithm.md §2.1): vertex normals n_i of Y on F; nearest axis a_i, minimal rotation
    vector r_i (n_i → a_i) and confidence w_i; ``(M_s + σ_s² K_s) r̃ = M_s (α w r)`` on the rest surface;
    harmonic extension ``K_II r_I = -K_IB r̃_B``; per tet ``R_t = exp(mean r)``, target frame
    ``R_t clip(∇Y)`` (∇Y with its singular values clipped to the stretch band; the pure-rotation target
    ``R_t polar(∇Y)`` of algorithm.md is ``max_stretch = 1``); ``K⁰ Y = b`` with one vertex pinned,
    then recentred and uniformly rescaled to the rest volume (the clipped targets shrink the shape a
    little each iteration; a uniform scale leaves normals unchanged). All three matrices are factored
    once. α is halved and the iteration redone when a tet inverts; after an accepted iteration α
    doubles again (up to ``step``). The returned Y is the accepted iterate with the lowest alignment
    error (the flow can overshoot once rotation and rigidity balance); ``log`` has every iterate.
    Cost per iteration O(nT): batched 3x3 algebra (SVDs only for tets outside the stretch band) and
    three right-hand sides per factored system.

    Why clipped stretch: with pure-rotation targets a sphere stalls at alignment error 0.118 (18 % of
    the area within 10° of an axis); with max_stretch = 1.5 it reaches 0.063 (76 %), a rounded cube
    with one-triangle-wide edges, still without inverted tets (measured on a 6k-tet icosphere).

    References
    ----------
    Gregson, Sheffer, Zhang, "All-hex mesh generation via volumetric polycube deformation", SGP 2011
    (structure); Huang et al., "L1-based construction of polycube maps", SIGGRAPH Asia 2014 (global
    orientation); algorithm.md §2.0–2.1.
    """
    X = checks.as_points(X, name="X")
    T = checks.as_simplices(T, 4, len(X), name="T")
    F = checks.as_simplices(F, 3, len(X), name="F")
    if len(T) == 0 or len(F) == 0:
        raise InvalidMeshError(f"deform needs tets and boundary faces, got {len(T)} tets and {len(F)} faces.")
    checks.require_positive_tets(X, T, name="T")
    if orient not in ("auto", "on", "off"):
        raise ValueError(f"orient must be one of {{'auto', 'on', 'off'}}, got {orient!r}.")
    if max_stretch < 1.0:
        raise ValueError(f"max_stretch must be >= 1, got {max_stretch}.")
    if not 0.0 < step <= 1.0:
        raise ValueError(f"step must be in (0, 1], got {step}.")
    return _deform(X, T, F, max_iterations, stop_alignment, stall_tolerance, stall_iterations, confidence_delta,
                   smoothing_sigma_rel, step, max_stretch, min_step, orient, orient_min_gain)


def face_alignment_error(Y, F):
    """(nF,) per-face ``1 - max_l n_f·a_l`` of the surface (Y, F), and (nF,) face areas."""
    N, A = face_normals(Y, F)
    return 1.0 - (N @ DIRECTIONS.T).max(axis=1), A


def alignment_error(Y, F):
    """Area-weighted mean of :func:`face_alignment_error` and the area share within 10° of an axis."""
    err, A = face_alignment_error(Y, F)
    total = A.sum()
    return float(err @ A / total), float(A[1.0 - err >= _COS_10DEG].sum() / total)


@dataclass(frozen=True)
class _Operators:
    """Everything that depends only on the rest mesh, factored once."""

    G: np.ndarray           # (nT, 4, 3) rest hat-function gradients
    vol: np.ndarray         # (nT,) rest volumes
    bverts: np.ndarray      # (nB,) boundary vertex ids
    smooth: object          # solve((nB, 3)) of M_s + σ² K_s
    mass: np.ndarray        # (nB,) lumped surface mass
    extend: object          # EliminatedSystem of K⁰ with boundary (and unused) vertices fixed, or None
    position: object        # EliminatedSystem of K⁰ with the gauge (and unused) vertices fixed
    used: np.ndarray        # (nX,) bool, vertex belongs to a tet


def _deform(X, T, F, max_iterations, stop_alignment, stall_tolerance, stall_iterations, confidence_delta,
            smoothing_sigma_rel, step, max_stretch, min_step, orient, orient_min_gain):
    error_before, _ = alignment_error(X, F)
    R, gain = np.eye(3), 0.0
    if orient != "off":
        N, A = face_normals(X, F)
        best = _orient.best_rotation(N, A)
        gain = best.gain
        if orient == "on" or gain >= orient_min_gain:
            R = best.R
    applied = not np.array_equal(R, np.eye(3))
    used = np.zeros(len(X), dtype=bool)
    used[T.ravel()] = True
    center = X[used].mean(axis=0)
    X0 = (X - center) @ R.T + center if applied else X.copy()

    ops = _operators(X0, T, F, used, smoothing_sigma_rel)
    Y, J, rows, halvings, stop_reason, best_iteration = _iterate(
        X0, T, F, ops, center, max_iterations, stop_alignment, stall_tolerance, stall_iterations,
        confidence_delta, step, max_stretch, min_step)

    Y = np.ascontiguousarray(Y, dtype=np.float64)
    det = np.linalg.det(np.asarray(J))
    if strict.ON:
        checks.require_positive_tets(Y, T, name="deformed Y")
    error_after, aligned = alignment_error(Y, F)
    metrics = DeformMetrics(
        alignment_error_before=error_before,
        alignment_error_after=error_after,
        aligned_area_10deg=aligned,
        inverted_tets=int((det <= 0).sum()),
        min_volume_ratio=float(det.min()),
        iterations=len(rows),
        best_iteration=best_iteration,
        n_step_halvings=halvings,
        converged=stop_reason in ("aligned", "stalled"),
        stop_reason=stop_reason,
        orientation_applied=bool(applied),
        orientation_angle_deg=_orient.rotation_angle_deg(R) if applied else 0.0,
        orientation_gain=float(gain),
        solver=sparse.backend(),
    )
    log = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    return DeformResult(Y=Y, R=np.ascontiguousarray(R), log=log, metrics=metrics)


def _iterate(X0, T, F, ops, center, max_iterations, stop_alignment, stall_tolerance, stall_iterations,
             confidence_delta, step, max_stretch, min_step):
    """The outer iterations of §2.1; returns the best iterate (lowest alignment error) and the log."""
    Y, J = X0, np.broadcast_to(np.eye(3), (len(T), 3, 3))
    error, _ = alignment_error(Y, F)
    best = (error, Y, J, 0)
    alpha, halvings, stalls, rows = step, 0, 0, []
    stop_reason = "aligned" if error < stop_alignment else "max_iterations"
    while stop_reason == "max_iterations" and len(rows) < max_iterations:
        r_vol = _rotation_field(Y, F, ops, confidence_delta)
        Q = _frames(J, max_stretch)
        while True:
            Y_new, J_new = _position_step(Y, T, ops, center, alpha * r_vol, Q)
            det = np.linalg.det(J_new)
            if det.min() > 0.0:
                break
            alpha, halvings = alpha / 2.0, halvings + 1
            if alpha < min_step:
                stop_reason = "step_underflow"
                break
        if stop_reason == "step_underflow":
            break
        Y, J = Y_new, J_new
        new_error, _ = alignment_error(Y, F)
        rows.append((new_error, alpha, float(det.min())))
        if new_error < best[0]:
            best = (new_error, Y, J, len(rows))
        # a rise counts as a stall too: the flow has reached the balance of rotation and rigidity
        stalls = stalls + 1 if error - new_error < stall_tolerance else 0
        error = new_error
        alpha = min(step, 2.0 * alpha)
        if error < stop_alignment:
            stop_reason = "aligned"
        elif stalls >= stall_iterations:
            stop_reason = "stalled"
    _, Y, J, best_iteration = best
    return Y, J, rows, halvings, stop_reason, best_iteration


def _operators(X0, T, F, used, smoothing_sigma_rel):
    n = len(X0)
    G, vol = tet_gradients(X0, T)
    K = stiffness(G, vol, T, n)
    bverts = np.unique(F)
    local = np.full(n, -1, dtype=np.int64)
    local[bverts] = np.arange(len(bverts))
    Ks, mass = _surface_laplacian(X0[bverts], local[F])
    sigma = smoothing_sigma_rel * mean_edge_length(X0, F)
    smooth = sparse.factorize(sp.diags(mass) + sigma**2 * Ks)
    unused = np.flatnonzero(~used)
    interior = used.copy()
    interior[bverts] = False
    extend = sparse.eliminate(K, np.union1d(bverts, unused)) if interior.any() else None
    gauge = np.union1d(np.flatnonzero(used)[:1], unused)
    position = sparse.eliminate(K, gauge)
    return _Operators(G=G, vol=vol, bverts=bverts, smooth=smooth, mass=mass, extend=extend,
                      position=position, used=used)


def _surface_laplacian(V, F):
    """Cotangent stiffness K_s (PSD, CSR) and lumped mass (nV,) of a triangle surface.

    K_ij = Σ_f A_f ∇φ_i·∇φ_j = Σ_f e_i·e_j / (4 A_f), with e_i the edge opposite vertex i.
    """
    P = V[F]
    e = np.stack([P[:, 2] - P[:, 1], P[:, 0] - P[:, 2], P[:, 1] - P[:, 0]], axis=1)
    A = 0.5 * np.linalg.norm(np.cross(e[:, 0], e[:, 1]), axis=1)
    inv4A = np.divide(0.25, A, out=np.zeros_like(A), where=A > 0)  # degenerate faces add nothing
    Ke = np.einsum("fic,fjc->fij", e, e) * inv4A[:, None, None]
    rows = np.repeat(F, 3, axis=1).ravel()
    cols = np.tile(F, (1, 3)).ravel()
    K = sp.csr_matrix((Ke.ravel(), (rows, cols)), shape=(len(V), len(V)))
    mass = np.bincount(F.ravel(), weights=np.repeat(A / 3.0, 3), minlength=len(V))
    return K, mass


def _rotation_field(Y, F, ops, confidence_delta):
    """(nX, 3) rotation vectors: boundary targets, confidence-weighted, smoothed, extended into the volume."""
    n = vertex_normals(Y, F)[ops.bverts]
    cos = n @ DIRECTIONS.T
    order = np.sort(cos, axis=1)
    weight = np.minimum(1.0, (order[:, -1] - order[:, -2]) / confidence_delta)
    r = rotvec_between(n, DIRECTIONS[np.argmax(cos, axis=1)]) * weight[:, None]
    r_smooth = ops.smooth(ops.mass[:, None] * r)
    field = np.zeros((len(Y), 3))
    field[ops.bverts] = r_smooth
    if ops.extend is not None:
        fixed = ops.extend.fixed
        field = ops.extend.solve(np.zeros((len(Y), 3)), field[fixed])
    return field


def _frames(J, max_stretch):
    """Current local frames of the tets: J itself, with singular values clipped to the allowed band.

    Only tets whose stretch leaves the band need an SVD; the band test uses the closed-form
    eigenvalues of JᵀJ (an SVD of every tet costs more than the rest of an iteration).
    """
    if max_stretch <= 1.0:
        return fit_rotations(J)
    J = np.asarray(J)
    lo, hi = _stretch_range(J)
    out = np.array(J)
    bad = np.flatnonzero((lo < 1.0 / max_stretch) | (hi > max_stretch))
    if bad.size:
        U, S, Vt = np.linalg.svd(J[bad])
        out[bad] = (U * np.clip(S, 1.0 / max_stretch, max_stretch)[:, None, :]) @ Vt
    return out


def _stretch_range(J):
    """Smallest and largest singular values of a (k, 3, 3) stack from the eigenvalues of JᵀJ (trig. formula)."""
    C = np.matmul(J.transpose(0, 2, 1), J)
    a, b, c = C[:, 0, 0], C[:, 1, 1], C[:, 2, 2]
    d, e, f = C[:, 0, 1], C[:, 1, 2], C[:, 0, 2]
    q = (a + b + c) / 3.0
    a, b, c = a - q, b - q, c - q
    p = np.sqrt(np.maximum((a * a + b * b + c * c + 2.0 * (d * d + e * e + f * f)) / 6.0, 0.0))
    det = a * (b * c - e * e) - d * (d * c - e * f) + f * (d * e - b * f)
    half_det = det / (2.0 * np.where(p > 1e-150, p, 1.0) ** 3)
    phi = np.arccos(np.clip(half_det, -1.0, 1.0)) / 3.0
    big = q + 2.0 * p * np.cos(phi)
    small = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return np.sqrt(np.maximum(small, 0.0)), np.sqrt(np.maximum(big, 0.0))


def _position_step(Y, T, ops, center, r_vol, Q):
    """Positions solving K⁰ Y = b for target frames exp(mean r) Q, recentred; and their gradients."""
    R_tet = rotvec_to_matrix(r_vol[T].mean(axis=1))
    b = gradient_rhs(ops.G, ops.vol, T, len(Y), R_tet @ Q)
    fixed = ops.position.fixed
    Y_new = ops.position.solve(b, Y[fixed])
    J_new = deformation_gradients(ops.G, Y_new, T)
    # translation is free in the Poisson problem: keep the centroid; uniform scale does not change
    # normals: undo the slow shrinking of the clipped-stretch targets by keeping the total volume
    scale = float(np.cbrt(ops.vol.sum() / (np.linalg.det(J_new) @ ops.vol)))
    mean = Y_new[ops.used].mean(axis=0)
    Y_new[ops.used] = center + scale * (Y_new[ops.used] - mean)
    return Y_new, scale * J_new
