"""The foldover-free elliptic energy of a tet mesh and its gradient, as one compiled loop over the tets.

E = sum_t w_t [(1 - theta) tr(J^T J) / chi^(2/3) + theta (1 + det^2) / chi],  chi = chi_eps(det J),
J_t = sum_i x_i (x) G[t, i] (Garanzha et al. 2021; :mod:`stages.mesh.untangle` minimises it).

Why compiled (numba): the numpy version took two sparse mat-vecs (positions to the 9 entries of every
J and back) and some forty temporaries per evaluation. One loop that gathers each tet's 4 points, forms
J, its cofactors and the energy, and scatters the gradient, computes the same in registers: on the
kitten's 10 k-hex mesh (81 792 corner tets) 6.9 ms per evaluation instead of 20-26 ms. One thread:
two threads gained 15 % (5.9 ms), and the bench already runs one model per core.
"""
from __future__ import annotations

import numba
import numpy as np


def energy_and_gradient(x, T, G, w, eps, theta, grad, energy):
    """Energy and its gradient with respect to the flattened coordinates ``x[3 i + d] = X[i, d]``.

    Parameters
    ----------
    x : (3 nX,) float64; T : (nT, 4) int64 tets; G : (nT, 4, 3) float64 reference hat-function
        gradients; w : (nT,) float64 weights; eps, theta : float (chi_eps regularisation, volume weight).
    grad : (3 nX,) float64, overwritten with dE/dx.
    energy : (nT,) float64, overwritten with every tet's weighted energy term.

    Returns
    -------
    E : float, their sum (numpy's pairwise sum: a running sum over ~10^5 terms would lose the digits
    that the L-BFGS stopping test compares).
    """
    _accumulate(x, T, G, w, float(eps), float(theta), grad, energy)
    return float(energy.sum())


@numba.njit(cache=True, error_model="numpy")
def _accumulate(x, T, G, w, eps, theta, grad, energy):  # pragma: no cover - compiled
    grad[:] = 0.0
    e2 = eps * eps
    a = 1.0 - theta
    for t in range(T.shape[0]):
        j00 = j01 = j02 = j10 = j11 = j12 = j20 = j21 = j22 = 0.0
        for i in range(4):
            b = 3 * T[t, i]
            px, py, pz = x[b], x[b + 1], x[b + 2]
            g0, g1, g2 = G[t, i, 0], G[t, i, 1], G[t, i, 2]
            j00 += px * g0
            j01 += px * g1
            j02 += px * g2
            j10 += py * g0
            j11 += py * g1
            j12 += py * g2
            j20 += pz * g0
            j21 += pz * g1
            j22 += pz * g2
        # cofactor matrix C = d det / d J: column k is the cross product of columns k + 1 and k + 2
        c00, c10, c20 = j11 * j22 - j21 * j12, j21 * j02 - j01 * j22, j01 * j12 - j11 * j02
        c01, c11, c21 = j12 * j20 - j22 * j10, j22 * j00 - j02 * j20, j02 * j10 - j12 * j00
        c02, c12, c22 = j10 * j21 - j20 * j11, j20 * j01 - j00 * j21, j00 * j11 - j10 * j01
        D = j00 * c00 + j10 * c10 + j20 * c20
        s = np.sqrt(e2 + D * D)
        chi = e2 / (2.0 * (s - D)) if D < 0 else 0.5 * (D + s)  # no cancellation for D < 0
        inv_chi = 1.0 / chi
        dchi = chi / s
        f = (j00 * j00 + j01 * j01 + j02 * j02 + j10 * j10 + j11 * j11 + j12 * j12
             + j20 * j20 + j21 * j21 + j22 * j22)
        chi_23 = np.cbrt(chi) * inv_chi  # chi^(-2/3)
        energy[t] = w[t] * (a * f * chi_23 + theta * (1.0 + D * D) * inv_chi)
        dD = (a * (-2.0 / 3.0) * f * chi_23 * inv_chi * dchi
              + theta * inv_chi * (2.0 * D - (1.0 + D * D) * dchi * inv_chi))
        kJ = 2.0 * a * chi_23 * w[t]
        kC = dD * w[t]
        d00, d01, d02 = kJ * j00 + kC * c00, kJ * j01 + kC * c01, kJ * j02 + kC * c02
        d10, d11, d12 = kJ * j10 + kC * c10, kJ * j11 + kC * c11, kJ * j12 + kC * c12
        d20, d21, d22 = kJ * j20 + kC * c20, kJ * j21 + kC * c21, kJ * j22 + kC * c22
        for i in range(4):
            b = 3 * T[t, i]
            g0, g1, g2 = G[t, i, 0], G[t, i, 1], G[t, i, 2]
            grad[b] += d00 * g0 + d01 * g1 + d02 * g2
            grad[b + 1] += d10 * g0 + d11 * g1 + d12 * g2
            grad[b + 2] += d20 * g0 + d21 * g1 + d22 * g2
