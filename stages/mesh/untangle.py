"""Foldover-free untangling of (nT, 4) tet meshes with per-tet reference shapes (Garanzha et al. 2021).

The unknowns are not the vertex coordinates themselves but a vector ``z`` with the linear
parametrisation ``x = B z + c`` of the flattened coordinates ``x[3 i + d] = X[i, d]``:

* polycube: one variable per plane class per axis, so charts stay exactly planar
  (``B`` maps every vertex coordinate of a class to the class variable);
* hex-mesh untangling: each hex split into its 8 corner tets with the unit-cube corner as
  reference (:func:`hex_corner_tets`), boundary coordinates fixed through ``c``
  (:func:`selection` with ``index = -1`` on fixed coordinates).

References
----------
V. Garanzha, I. Kaporin, L. Kudryavtseva, F. Protais, N. Ray, D. Sokolov, "Foldover-free maps in
50 lines of code", ACM TOG 40(4), 2021 (energy, chi_eps regularisation and the eps update rule).
algorithm.md §2.3 (fold-over handling) and §2.6.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import elliptic_energy
from .hex_quality import scaled_jacobian
from .simplices import tangent_frames

#: the 8 corner tets of a VTK-ordered hex: (corner, neighbour along u, along v, along w), positive for a
#: positively oriented hex; with the unit-cube reference each has the identity as reference frame
HEX_CORNER_TETS = np.array(
    [[0, 1, 3, 4], [1, 2, 0, 5], [2, 3, 1, 6], [3, 0, 2, 7],
     [4, 7, 5, 0], [5, 4, 6, 1], [6, 5, 7, 2], [7, 6, 4, 3]],
    dtype=np.int32,
)


@dataclass(frozen=True)
class UntangleOutcome:
    """Result of :func:`untangle`.

    z : (nz,) float64 final variables; X : (nX, 3) float64 positions B z + c.
    det : (nT,) float64 det J_t w.r.t. the (normalised) reference, n_inverted = #(det <= 0).
    rounds : number of eps rounds run; converged : min det > 0 and the energy became static.
    log : (rounds, 5) float64 per round: eps, energy, min det, inverted count, L-BFGS iterations.
    """

    z: np.ndarray
    X: np.ndarray
    det: np.ndarray
    n_inverted: int
    rounds: int
    converged: bool
    log: np.ndarray


def reference_gradients(R, T):
    """Hat-function gradients and volumes of reference tets.

    Parameters
    ----------
    R : (nR, 3) float64 reference positions (for example the rest mesh).
    T : (nT, 4) int32 tets over R.

    Returns
    -------
    G : (nT, 4, 3) float64 gradients (so J_t = sum_i x_i (x) G[t, i]); w : (nT,) float64 |volumes|.
    """
    P = np.asarray(R, dtype=np.float64)[T]
    D = np.stack([P[:, 1] - P[:, 0], P[:, 2] - P[:, 0], P[:, 3] - P[:, 0]], axis=2)
    Dinv = np.linalg.inv(D)
    G = np.empty((len(T), 4, 3))
    G[:, 1:] = Dinv
    G[:, 0] = -Dinv.sum(axis=1)
    return G, np.abs(np.linalg.det(D)) / 6.0


def hex_corner_tets(H, *, edge: float = 1.0):
    """Corner tets of hexes with the cube of side ``edge`` as reference (for hex untangling).

    Parameters
    ----------
    H : (nH, 8) int32 hexes in VTK order.
    edge : float, reference cube side (use the mean hex edge so det J is about 1).

    Returns
    -------
    T : (8 nH, 4) int32 corner tets; G : (8 nH, 4, 3) float64; w : (8 nH,) float64 (edge^3 / 8 each).
    """
    H = np.asarray(H, dtype=np.int32)
    T = H[:, HEX_CORNER_TETS].reshape(-1, 4)
    g = np.vstack([-np.ones((1, 3)), np.eye(3)]) / edge  # corner frame = edge * I
    G = np.broadcast_to(g, (len(T), 4, 3)).copy()
    return T, G, np.full(len(T), edge**3 / 8.0)


def hex_reference_edge(P, H):
    """Mean length of the first edge (corners 0-1) of the hexes H over the points P: the reference cube
    side of :func:`hex_corner_tets` that keeps det J about 1."""
    return float(np.mean(np.linalg.norm(P[H[:, 1]] - P[H[:, 0]], axis=1)))


#: a faster floor of sigma in the eps update (the paper's is 0.1, the default of :func:`untangle`). While
#: tets stay inverted (min det << -eps) the energy rises as eps falls, sigma sits at its floor and eps
#: shrinks by sqrt(1 - sigma_min) per round: 5 % with 0.1, 16 % with 0.3. It pays where the variables can
#: undo the folds: the kitten's polycube (10 k-hex grid) took 22 eps rounds and 23 s instead of 50 rounds
#: and 56 s, with a better worst tet (min det ratio 0.040 instead of 0.0067); its hex mesh's boundary slides
#: (stages/fold_release.py) one pass of 16 rounds, 19 s, instead of three of 30, 76 s. Not for hexes
#: with the boundary fixed, where the folds that remain cannot be undone: stiffer rounds, 2 x the time
#: and a worse result (hexme_n10o's grid mesh: min SJ 0.121 instead of 0.264)
FAST_SIGMA_MIN = 0.3

#: rounds of hex-mesh untangling after the first valid one: the rest only smooth, at 300 L-BFGS
#: iterations per round (the kitten's padded 10 k-hex mesh: 30 such rounds, 165 s, for a mean scaled
#: Jacobian of 0.864 instead of 0.860 after 4). 1 was tried: the kitten's postprocess at 10 k hexes 86 s ->
#: 73 s, but final min SJs lower on the organic models (bench: kitten 0.115 -> 0.083, cinolib_bunny 0.104 ->
#: 0.084, fertility's grid mesh 0.142 -> 0.079)
HEX_VALID_ROUNDS = 3

#: relative energy change per L-BFGS step at which hex-mesh untangling stops (the polycube keeps 1e-12):
#: the kitten's postprocess took 41 s instead of 57 s; the minimum SJ, which hangs on one hex, moved
#: both ways (kitten 0.100 -> 0.095, hexme_i10o 0.418 -> 0.403, fertility 0.132 -> 0.217)
HEX_FTOL = 1e-10


def untangle_hexes(P, H, sj, fixed, *, rounds: int = 30, iterations: int = 300, ftol: float = HEX_FTOL,
                   valid_rounds: int | None = HEX_VALID_ROUNDS):
    """Untangle the points of the hex mesh (P, H) not ``fixed`` (corner tets, unit-cube reference).

    Parameters
    ----------
    P : (nP, 3) float64; H : (nH, 8) int32 VTK hexes; sj : (nH,) float64 their scaled Jacobians.
    fixed : (nP,) bool points that do not move (the boundary).
    rounds, iterations : int, eps rounds and L-BFGS iterations per round of :func:`untangle`.
    ftol : float, relative energy change per L-BFGS step that ends a round (:data:`HEX_FTOL`).
    valid_rounds : int, rounds after the first valid one (:data:`HEX_VALID_ROUNDS`; None: until static).

    Returns
    -------
    P : (nP, 3) float64; sj : (nH,) float64; kept : bool. The result is kept only when it has no more
    inverted hexes and a minimum scaled Jacobian at least as high, else the input comes back.
    """
    free = np.flatnonzero(~np.asarray(fixed, dtype=bool))
    if free.size == 0:
        return P, sj, False
    T, G, w = hex_corner_tets(H, edge=hex_reference_edge(P, H))
    index = np.full((len(P), 3), -1, dtype=np.int64)
    index[free] = np.arange(3 * free.size).reshape(-1, 3)
    B, c = selection(index, P)
    out = untangle(T, G, w, B, c, P[free].ravel(), max_rounds=rounds, max_iter=iterations, ftol=ftol,
                   valid_rounds=valid_rounds)
    sj_new = scaled_jacobian(out.X, H)
    if np.sum(sj_new <= 0) <= np.sum(sj <= 0) and sj_new.min() >= sj.min():
        return np.ascontiguousarray(out.X), sj_new, True
    return P, sj, False


def selection(index, values):
    """Parametrisation ``x = B z + c`` from a variable index per coordinate.

    Parameters
    ----------
    index : (nX, 3) int, variable id of each coordinate (shared ids tie coordinates), -1 = fixed.
    values : (nX, 3) float64, the value of fixed coordinates (others ignored).

    Returns
    -------
    B : (3 nX, nz) CSR; c : (3 nX,) float64; nz = index.max() + 1.
    """
    idx = np.asarray(index).ravel()
    free = idx >= 0
    nz = int(idx.max()) + 1 if free.any() else 0
    rows = np.flatnonzero(free)
    B = sp.csr_matrix((np.ones(rows.size), (rows, idx[free])), shape=(idx.size, nz))
    c = np.where(free, 0.0, np.asarray(values, dtype=np.float64).ravel())
    return B, c


def sliding_selection(P, free, plane, normals, line=None, directions=None):
    """Parametrisation ``x = B z + c`` in which some points move freely, some in a plane, some along a
    line, the rest not.

    Parameters
    ----------
    P : (nX, 3) float64 current positions (the start: z0 reproduces P).
    free : (nf,) int point ids moving in 3D (three variables each).
    plane, normals : (np,) int and (np, 3) unit normals: points moving in the plane through them
        orthogonal to the normal (two variables each, x = p + a t1 + b t2).
    line, directions : (nl,) int and (nl, 3) unit directions, optional: points moving on the line
        through them along the direction (one variable each, x = p + a d).

    Returns
    -------
    B : (3 nX, nz) CSR; c : (3 nX,) float64; z0 : (nz,) float64. The variables are the free points'
    coordinates, then two per plane point, then one per line point.
    """
    P = np.asarray(P, dtype=np.float64)
    free = np.asarray(free, dtype=np.int64)
    plane = np.asarray(plane, dtype=np.int64)
    line = np.zeros(0, dtype=np.int64) if line is None else np.asarray(line, dtype=np.int64)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    d = np.zeros((0, 3)) if directions is None else np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    nf, npl, nl = len(free), len(plane), len(line)
    k = np.arange(3)
    t1, t2 = tangent_frames(n)
    var = 3 * nf + 2 * np.arange(npl)[:, None] + np.arange(2)  # (np, 2)
    rows = np.concatenate([(3 * free[:, None] + k).ravel(),
                           np.repeat(3 * plane[:, None] + k, 2, axis=1).ravel(),  # (point, coord, tangent)
                           (3 * line[:, None] + k).ravel()])
    cols = np.concatenate([np.arange(3 * nf), np.broadcast_to(var[:, None, :], (npl, 3, 2)).ravel(),
                           np.repeat(3 * nf + 2 * npl + np.arange(nl), 3)])
    vals = np.concatenate([np.ones(3 * nf), np.stack([t1, t2], axis=2).ravel(), d.ravel()])
    B = sp.csr_matrix((vals, (rows, cols)), shape=(P.size, 3 * nf + 2 * npl + nl))
    c = P.ravel().copy()
    c[(3 * free[:, None] + k).ravel()] = 0.0
    return B, c, np.concatenate([P[free].ravel(), np.zeros(2 * npl + nl)])


def chi(D, eps):
    """chi_eps(D) = (D + sqrt(eps^2 + D^2)) / 2, evaluated without cancellation for D < 0."""
    s = np.sqrt(eps * eps + D * D)
    neg = D < 0
    out = np.empty_like(D)
    out[~neg] = 0.5 * (D[~neg] + s[~neg])
    out[neg] = eps * eps / (2.0 * (s[neg] - D[neg]))
    return out


def _jacobians(x, T, G):
    return _frames(x.reshape(-1, 3)[T], G)


def _frames(P, G):
    # J[c, j] = sum_i P_i[c] G[i, j]: batched (3 x 4) @ (4 x 3)
    return np.matmul(P.transpose(0, 2, 1), G)


def energy_and_gradient(x, T, G, w, eps, theta):
    """Elliptic energy E_eps(x) and its gradient with respect to the flattened coordinates.

    E = sum_t w_t [(1 - theta) tr(J^T J) / chi^(2/3) + theta (1 + det^2) / chi],  chi = chi_eps(det J).

    Returns
    -------
    E : float; dE/dx : (3 nX,) float64.
    """
    x = np.ascontiguousarray(x, dtype=np.float64).ravel()
    T = np.ascontiguousarray(T, dtype=np.int64)
    grad = np.empty_like(x)
    E = elliptic_energy.energy_and_gradient(x, T, np.ascontiguousarray(G, dtype=np.float64),
                                            np.ascontiguousarray(w, dtype=np.float64), eps, theta, grad,
                                            np.empty(len(T)))
    return E, grad


def determinants(x, T, G):
    """(nT,) det J_t of the positions ``x`` (flattened or (nX, 3))."""
    return np.linalg.det(_jacobians(np.asarray(x, dtype=np.float64).ravel(), T, G))


def _lbfgs(fun, z, max_iter, memory=10, ftol=1e-12, gtol=1e-12):
    """Minimise ``fun(z) -> (E, grad)`` by L-BFGS with Armijo backtracking; returns (z, E, iterations).

    A small numpy implementation: scipy's L-BFGS-B spends milliseconds per iteration in its driver,
    more than one energy evaluation of a few thousand tets.
    """
    E, g = fun(z)
    S, Yd, rho = [], [], []
    it = 0
    for it in range(1, max_iter + 1):
        q = -g
        alpha = []
        for s_k, y_k, r_k in zip(reversed(S), reversed(Yd), reversed(rho)):
            a = r_k * np.dot(s_k, q)
            alpha.append(a)
            q -= a * y_k
        if S:
            q *= np.dot(S[-1], Yd[-1]) / np.dot(Yd[-1], Yd[-1])
        else:
            q *= 1.0 / max(np.abs(g).max(), 1e-300)  # first step moves by at most 1 in any variable
        for s_k, y_k, r_k, a in zip(S, Yd, rho, reversed(alpha)):
            q += (a - r_k * np.dot(y_k, q)) * s_k
        slope = np.dot(g, q)
        if slope >= 0:  # not a descent direction: restart from steepest descent
            S, Yd, rho = [], [], []
            q = -g / max(np.abs(g).max(), 1e-300)
            slope = np.dot(g, q)
        t = 1.0
        while True:
            E_new, g_new = fun(z + t * q)
            if E_new <= E + 1e-4 * t * slope:
                break
            t *= 0.5
            if t < 1e-16:
                return z, E, it
        s_k, y_k = t * q, g_new - g
        sy = np.dot(s_k, y_k)
        if sy > 1e-12 * np.linalg.norm(s_k) * np.linalg.norm(y_k):
            S.append(s_k)
            Yd.append(y_k)
            rho.append(1.0 / sy)
            if len(S) > memory:
                S.pop(0), Yd.pop(0), rho.pop(0)
        z = z + s_k
        done = abs(E - E_new) <= ftol * max(abs(E), abs(E_new), 1.0) or np.abs(g_new).max() <= gtol
        E, g = E_new, g_new
        if done:
            break
    return z, E, it


def _made_progress(n_inv, min_det, eps, best):
    """Whether an eps round beat the best so far, ``best = (fewest inverted, highest min det)``: fewer
    inverted tets, or a min det 1 % higher that is above -eps. Inverted tets held at the barrier scale
    (min det <= -eps) follow eps down, so their min det "rises" every round with no real progress (a
    kitten polycube: 2 tets at -1.5 to -3 x eps through two passes of 30 rounds, 108 s)."""
    return n_inv < best[0] or (min_det > -eps and min_det > best[1] + 0.01 * abs(best[1]))


def untangle(T, G, w, B, c, z0, *, theta: float = 0.25, max_rounds: int = 30, max_iter: int = 300,
             normalize: bool = True, tol_static: float = 1e-5, patience: int = 8,
             prox=None, prox_center=None, ftol: float = 1e-12, sigma_min: float = 0.1,
             valid_rounds: int | None = None) -> UntangleOutcome:
    """Minimise the foldover-free elliptic energy over ``z`` with ``x = B z + c`` (L-BFGS, eps rounds).

    Parameters
    ----------
    T : (nT, 4) int32 tets (or hex corner tets) over the nX vertices.
    G : (nT, 4, 3) float64 reference hat-function gradients (:func:`reference_gradients`,
        :func:`hex_corner_tets`), J_t = sum_i x_i (x) G[t, i].
    w : (nT,) float64 positive weights (reference volumes).
    B : (3 nX, nz) sparse, c : (3 nX,) float64, linear parametrisation of x[3 i + d] = X[i, d].
    z0 : (nz,) float64 start.
    theta : float, weight of the volume term (1/4 for polycubes as robustPolycube; 1/128 there by default).
    max_rounds : int, eps rounds (each one L-BFGS run of at most ``max_iter`` iterations).
    normalize : bool
        Rescale the reference so the w-weighted mean det J of the start is 1 (the energy is tuned for
        det J about 1; the scale of the result is not changed by this).
    tol_static : float, relative energy change below which a round with min det > 0 ends the loop.
    patience : int
        Stop after this many consecutive rounds in which inversions remain and neither their count fell
        nor the minimum determinant rose by 1 % while above -eps (a stalled run only burns time; a min det
        at or below -eps only follows eps down; 0 disables).
    ftol : float, relative energy change per L-BFGS step that ends a round.
    sigma_min : float, floor of sigma in the eps update (the paper's 0.1; :data:`FAST_SIGMA_MIN`).
    valid_rounds : int, optional
        Rounds allowed after the first one that ends with min det > 0 (default: until the energy is
        static). From there on the rounds only lower the distortion, slowly on a large mesh with a
        near-flat element (:data:`HEX_VALID_ROUNDS`).
    prox, prox_center : (nz,) float64, optional
        Weights and centre (default ``z0``) of a proximal term ``sum prox (z - prox_center)^2 / 2``
        added to the energy: it bounds how far the variables move (surface points sliding in tangent
        planes stay near the surface and near where they started).

    Returns
    -------
    UntangleOutcome

    Notes
    -----
    eps starts at sqrt(1e-12 + 0.04 min(det, 0)^2) and follows the paper's rule
    mu = (1 - sigma) chi_eps(min det), eps <- 2 sqrt(mu (mu - min det)) if min det < mu else 1e-10,
    sigma = max(1 - E / E_prev, sigma_min). Cost per evaluation O(nT): x = B z + c, one compiled
    loop over the tets (:mod:`stages.mesh.elliptic_energy`) and B^T times its gradient; the minimiser
    is a small numpy L-BFGS (:func:`_lbfgs`).

    ``B`` may have more rows than real vertices: extra "virtual" vertices whose positions are affine
    in the variables (the polycube's ghost apexes over boundary faces) join tets like real ones.

    Examples
    --------
    Hex-mesh untangling with the boundary fixed (``Q`` hex points, ``H`` VTK hexes, ``on_boundary``)::

        T, G, w = hex_corner_tets(H, edge=mean_hex_edge)
        index = -np.ones((len(Q), 3), dtype=np.int64)          # -1 = fixed coordinate
        index[~on_boundary] = np.arange(3 * (~on_boundary).sum()).reshape(-1, 3)
        B, c = selection(index, Q)
        out = untangle(T, G, w, B, c, Q[~on_boundary].ravel(), theta=1 / 128)
    """
    T = np.ascontiguousarray(T, dtype=np.int64)
    B = sp.csr_matrix(B)
    c = np.asarray(c, dtype=np.float64)
    z = np.asarray(z0, dtype=np.float64).copy()
    w = np.ascontiguousarray(w, dtype=np.float64)
    G = np.ascontiguousarray(G, dtype=np.float64)
    if normalize:
        mean_det = float(np.dot(w, determinants(B @ z + c, T, G)) / w.sum())
        if mean_det > 0:
            G = G / np.cbrt(mean_det)

    Bt = B.T.tocsr()
    grad_x, energy_t = np.empty(B.shape[0]), np.empty(len(T))

    center = z.copy() if prox_center is None else np.asarray(prox_center, dtype=np.float64)
    prox = None if prox is None else np.asarray(prox, dtype=np.float64)

    def fun(zz, eps):
        E = elliptic_energy.energy_and_gradient(B @ zz + c, T, G, w, eps, theta, grad_x, energy_t)
        g = Bt @ grad_x
        if prox is not None:
            dz = zz - center
            E, g = E + 0.5 * float(np.dot(prox, dz * dz)), g + prox * dz
        return E, g

    det = determinants(B @ z + c, T, G)
    eps = float(np.sqrt(1e-12 + 0.04 * min(det.min(), 0.0) ** 2))
    converged = False
    rounds = 0
    log = []
    best, stalled = (np.inf, -np.inf), 0
    valid_at = None
    for rounds in range(1, max_rounds + 1):
        if z.size == 0:  # nothing to move: the determinants are what they are
            rounds = 0
            break
        E_prev, _ = fun(z, eps)
        z, E, nit = _lbfgs(lambda zz: fun(zz, eps), z, max_iter, ftol=ftol)
        det = determinants(B @ z + c, T, G)
        min_det = float(det.min())
        n_inv = int((det <= 0).sum())
        log.append((eps, E, min_det, float(n_inv), float(nit)))
        if min_det > 0 and abs(E_prev - E) <= tol_static * abs(E):
            converged = True
            break
        if min_det > 0 and valid_rounds is not None:
            valid_at = rounds if valid_at is None else valid_at
            if rounds - valid_at >= valid_rounds:
                break
        if _made_progress(n_inv, min_det, eps, best):
            best, stalled = (min(n_inv, best[0]), max(min_det, best[1])), 0
        elif n_inv:
            stalled += 1
            if patience and stalled >= patience:
                break
        sigma = max(1.0 - E / E_prev, sigma_min) if E_prev > 0 else sigma_min
        mu = (1.0 - sigma) * float(chi(np.array([min_det]), eps)[0])
        eps = 2.0 * np.sqrt(mu * (mu - min_det)) if min_det < mu else 1e-10
    x = B @ z + c
    det = determinants(x, T, G)
    return UntangleOutcome(z=z, X=x.reshape(-1, 3), det=det, n_inverted=int((det <= 0).sum()),
                           rounds=rounds, converged=converged, log=np.array(log).reshape(-1, 5))
