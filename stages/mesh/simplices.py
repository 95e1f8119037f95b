"""Per-simplex geometry of triangle (nF, 3) and tet (nT, 4) lists: normals, areas, volumes, P1 gradients."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def face_normals(V, F):
    """Unit normals and areas of triangles.

    Returns
    -------
    N : (nF, 3) float64 unit normals (zero rows for degenerate faces)
    A : (nF,) float64 areas
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n2 = np.linalg.norm(c, axis=1)
    N = np.divide(c, n2[:, None], out=np.zeros_like(c), where=n2[:, None] > 0)
    return N, 0.5 * n2


def vertex_normals(V, F):
    """(nV, 3) area-weighted unit vertex normals (zero for unreferenced vertices)."""
    V = np.asarray(V, dtype=np.float64)
    c = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    acc = np.zeros_like(V)
    for k in range(3):
        np.add.at(acc, F[:, k], c)
    n = np.linalg.norm(acc, axis=1)
    return np.divide(acc, n[:, None], out=np.zeros_like(acc), where=n[:, None] > 0)


def signed_volume(V, F):
    """Signed volume enclosed by a closed triangle surface (positive when outward)."""
    V = np.asarray(V, dtype=np.float64)
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0)


def mean_edge_length(V, F):
    """Mean length of the (directed, so each interior edge twice) triangle edges."""
    V = np.asarray(V)
    d = V[np.roll(F, -1, axis=1)] - V[F]
    return float(np.linalg.norm(d, axis=2).mean())


def tet_frames(X, T):
    """(nT, 3, 3) edge matrices D_t = [x1-x0 | x2-x0 | x3-x0] (columns)."""
    X = np.asarray(X, dtype=np.float64)
    P = X[T]
    return np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0], P[:, 3] - P[:, 0]], axis=2)


def tet_volumes(X, T):
    """(nT,) signed tet volumes det(D_t) / 6."""
    return np.linalg.det(tet_frames(X, T)) / 6.0


def tet_gradients(X, T):
    """P1 hat-function gradients of every tet.

    Returns
    -------
    G : (nT, 4, 3) float64, G[t, i] = grad phi_i on tet t
    vol : (nT,) float64 signed volumes
    """
    D = tet_frames(X, T)
    vol = np.linalg.det(D) / 6.0
    Dinv = np.linalg.inv(D)  # rows of D^{-1} are grad phi_1..3
    G = np.empty((len(T), 4, 3))
    G[:, 1:] = Dinv
    G[:, 0] = -Dinv.sum(axis=1)
    return G, vol


def deformation_gradients(G, Y, T):
    """(nT, 3, 3) J_t = sum_i y_i (x) grad phi_i of the P1 map sending the rest mesh to ``Y``."""
    return np.einsum("tic,tij->tcj", np.asarray(Y)[T], G)


def stiffness(G, vol, T, n):
    """(n x n) CSR cotangent stiffness matrix K_ij = sum_t |vol_t| grad phi_i . grad phi_j (PSD)."""
    Ke = np.einsum("tij,tkj->tik", G, G) * np.abs(vol)[:, None, None]
    rows = np.repeat(T, 4, axis=1).ravel()
    cols = np.tile(T, (1, 4)).ravel()
    return sp.csr_matrix((Ke.ravel(), (rows, cols)), shape=(n, n))


def gradient_rhs(G, vol, T, n, M):
    """(n, 3) right-hand side b = sum_t |vol_t| grad phi_i^t . M_t[c, :] of min sum |vol| |grad Y - M_t|^2."""
    contrib = np.einsum("tij,tcj->tic", G, M) * np.abs(vol)[:, None, None]
    b = np.zeros((n, 3))
    for k in range(4):
        np.add.at(b, T[:, k], contrib[:, k])
    return b


def polar(J):
    """Closest rotations U V^T of a (k, 3, 3) stack (reflection removed)."""
    U, _, Vt = np.linalg.svd(J)
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0] = 1.0
    U[:, :, 2] *= d[:, None]
    return U @ Vt


def singular_values(J):
    """(k, 3) singular values of a (k, 3, 3) stack, descending."""
    return np.linalg.svd(J, compute_uv=False)


def rotvec_to_matrix(r):
    """(k, 3, 3) rotation matrices from rotation vectors (Rodrigues)."""
    r = np.asarray(r, dtype=np.float64)
    theta = np.linalg.norm(r, axis=1)
    small = theta < 1e-12
    u = np.divide(r, theta[:, None], out=np.zeros_like(r), where=~small[:, None])
    K = np.zeros((len(r), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -u[:, 2], u[:, 1], -u[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = u[:, 2], -u[:, 1], u[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3)[None] + s * K + (1 - c) * (K @ K)


def rotvec_between(n, a):
    """(k, 3) rotation vectors of the minimal rotations taking unit ``n`` to unit ``a``."""
    k = np.cross(n, a)
    s = np.linalg.norm(k, axis=1)
    c = np.einsum("ij,ij->i", n, a)
    theta = np.arctan2(s, c)
    return np.divide(k * theta[:, None], s[:, None], out=np.zeros_like(k), where=s[:, None] > 1e-12)


def scaled_jacobian_tets(X, T):
    """(nT,) scaled Jacobian of tets: min over corners of det of normalised edge vectors, times sqrt(2)."""
    X = np.asarray(X)
    P = X[T]
    corners = np.array([[0, 1, 2, 3], [1, 2, 0, 3], [2, 0, 1, 3], [3, 0, 2, 1]])
    out = np.full(len(T), np.inf)
    for c in corners:
        e = P[:, c[1:]] - P[:, c[:1]]
        e /= np.maximum(np.linalg.norm(e, axis=2, keepdims=True), 1e-300)
        out = np.minimum(out, np.linalg.det(e))
    return out * np.sqrt(2.0)


def tangent_frames(normals):
    """Unit tangents (t1, t2), each (n, 3), with (t1, t2, n) right-handed, of unit normals (n, 3)."""
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = np.cross(n, helper)
    t1 /= np.maximum(np.linalg.norm(t1, axis=1, keepdims=True), 1e-300)
    return t1, np.cross(n, t1)
