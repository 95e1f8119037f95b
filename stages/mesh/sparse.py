"""Sparse SPD factorisation with the fastest available backend, and solves with eliminated unknowns."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def backend() -> str:
    """Name of the SPD factorisation backend in use: 'cholmod', 'pardiso' or 'scipy'."""
    try:
        import sksparse.cholmod  # noqa: F401

        return "cholmod"
    except ImportError:
        pass
    try:
        import pypardiso  # noqa: F401

        return "pardiso"
    except ImportError:
        return "scipy"


def factorize(A):
    """Factor the sparse SPD matrix ``A`` once; returns ``solve(b)`` for (n,) or (n, k) right-hand sides."""
    A = sp.csc_matrix(A)
    name = backend()
    if name == "cholmod":
        from sksparse.cholmod import cholesky

        return cholesky(A)
    if name == "pardiso":
        import pypardiso

        solver = pypardiso.PyPardisoSolver(mtype=2)
        Au = sp.triu(A, format="csr")
        solver.factorize(Au)
        return lambda b: solver.solve(Au, np.asarray(b, dtype=np.float64))
    lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    return lu.solve


@dataclass
class EliminatedSystem:
    """K x = b with the unknowns in ``fixed`` prescribed, factored once.

    ``solve(b, x_fixed)`` returns the full x with x[fixed] = x_fixed.
    """

    free: np.ndarray
    fixed: np.ndarray
    K_FC: sp.csr_matrix
    _solve: object

    def solve(self, b, x_fixed):
        b = np.asarray(b, dtype=np.float64)
        x_fixed = np.asarray(x_fixed, dtype=np.float64)
        n = len(self.free) + len(self.fixed)
        x = np.zeros((n,) + b.shape[1:])
        x[self.fixed] = x_fixed
        rhs = b[self.free] - self.K_FC @ x_fixed
        x[self.free] = self._solve(rhs)
        return x


def eliminate(K, fixed) -> EliminatedSystem:
    """Prepare K x = b with prescribed values on ``fixed`` unknowns (boolean mask or indices)."""
    K = sp.csr_matrix(K)
    n = K.shape[0]
    mask = np.zeros(n, dtype=bool)
    mask[fixed] = True
    free = np.flatnonzero(~mask)
    fix = np.flatnonzero(mask)
    K_FF = K[free][:, free]
    return EliminatedSystem(free=free, fixed=fix, K_FC=K[free][:, fix], _solve=factorize(K_FF))
