"""Tetrahedralisation of a closed surface (V, F) into a positive tet mesh (X, T) with its boundary F.

Backends: ``pytetwild`` (fTetWild, MPL-2.0; robust, approximate boundary, not deterministic) and
``tetgen`` (libigl's copyleft TetGen, AGPL, opt-in; keeps the input triangles exactly, deterministic,
fails on self-intersecting input). pytetwild runs in a child process with a time limit because it
can stall (docs/toolchain.md).
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .mesh import adjacency, checks
from .mesh.errors import StageFailedError
from .mesh.simplices import mean_edge_length, scaled_jacobian_tets, tet_volumes

VERSION = 3


@dataclass(frozen=True)
class TetrahedralizeMetrics:
    backend: str
    n_vertices: int
    n_tets: int
    n_boundary_faces: int
    min_tet_sj: float       # scaled Jacobian of tets (1 = regular), min
    mean_tet_sj: float
    hausdorff_rel: float    # vertex-sampled symmetric Hausdorff(tet boundary, input) / bbox diagonal
    mean_edge: float        # mean boundary edge length (the unit of relative tolerances downstream)
    meshed_faces: int       # triangles given to the tet mesher (fewer than the input when simplified)


@dataclass(frozen=True)
class TetrahedralizeResult:
    X: np.ndarray           # (nX, 3) float64 tet vertices
    T: np.ndarray           # (nT, 4) int32 positive tets
    F: np.ndarray           # (nF, 3) int32 boundary faces into X, outward
    bface_tet: np.ndarray   # (nF,) int32 tet of each boundary face
    metrics: TetrahedralizeMetrics


def tetrahedralize(
    V,
    F,
    T=None,
    *,
    backend: Literal["pytetwild", "tetgen"] = "pytetwild",
    edge_length_rel: float = 1.0,
    edge_length_abs: float = 0.0,
    min_edge_length_diag: float = 0.03,
    max_input_faces: int = 5000,
    epsilon: float = 1e-3,
    threads: int = 0,
    max_opt_iter: int = 80,
    timeout_s: float = 600.0,
) -> TetrahedralizeResult:
    """Tetrahedralise the solid bounded by (V, F), or adopt the given tets ``T``.

    Parameters
    ----------
    V : (nV, 3) float64
    F : (nF, 3) int32, closed, outward
    T : (nT, 4) int, optional
        Tets of an input tet mesh over V; when non-empty, meshing is skipped (tets are re-oriented positive).
    backend : {'pytetwild', 'tetgen'}
    edge_length_rel : float
        Target tet edge length relative to the mean input edge length (used unless ``edge_length_abs`` > 0).
    edge_length_abs : float
        Target edge length in model units; 0 = use ``edge_length_rel``.
    min_edge_length_diag : float
        Lower bound of the relative target, as a fraction of the bbox diagonal, so that finely
        tessellated inputs do not give huge tet meshes (0 disables; ignored with ``edge_length_abs``).
    max_input_faces : int
        With pytetwild, surfaces with more triangles are simplified (quadric decimation) before
        meshing, because fTetWild's envelope tests make it minutes slower on dense inputs (18.5k
        faces: > 15 min, 4k: 35 s); fTetWild remeshes the boundary anyway, so the decimation's long
        triangles do not reach the tets. Later stages project onto the original surface, so the hex
        mesh keeps its fidelity; ``hausdorff_rel`` reports the tet boundary's distance. TetGen keeps
        the input triangles, so it is never given a simplified surface. 0 = never simplify.
    epsilon : float
        pytetwild envelope, relative to the bbox diagonal.
    threads : int
        pytetwild threads (0 = all cores).
    max_opt_iter : int
        pytetwild optimisation iterations (bounded so a stall ends).
    timeout_s : float
        Time limit of the pytetwild child process.
    """
    V, F = checks.as_surface(V, F, name="input")
    if T is not None and len(T):
        X, T = V, checks.as_simplices(T, 4, len(V), name="input tets")
        flip = tet_volumes(X, T) < 0
        T = T.copy()
        T[flip] = T[flip][:, [0, 2, 1, 3]]
        used = np.unique(T)
        remap = np.full(len(X), -1, dtype=np.int32)
        remap[used] = np.arange(len(used), dtype=np.int32)
        X, T = X[used], remap[T]
        used_backend = "input"
        Fm = F
    else:
        diag = float(np.linalg.norm(V.max(0) - V.min(0)))
        simplify = backend == "pytetwild" and 0 < max_input_faces < len(F)
        Vm, Fm = _simplify(V, F, max_input_faces) if simplify else (V, F)
        if edge_length_abs > 0:
            target = edge_length_abs
        else:
            target = max(edge_length_rel * mean_edge_length(Vm, Fm), min_edge_length_diag * diag)
        if backend == "pytetwild":
            X, T = _run_pytetwild(Vm, Fm, target / diag, epsilon, threads, max_opt_iter, timeout_s)
        elif backend == "tetgen":
            X, T = _run_tetgen(Vm, Fm, target)
        else:
            raise ValueError(f"backend must be one of {{'pytetwild', 'tetgen'}}, got {backend!r}.")
        used_backend = backend
    X = np.ascontiguousarray(X, dtype=np.float64)
    T = np.ascontiguousarray(T, dtype=np.int32)
    checks.require_positive_tets(X, T, name="tet mesh")
    Fb, bface_tet, _ = adjacency.boundary_facets(T)
    sj = scaled_jacobian_tets(X, T)
    metrics = TetrahedralizeMetrics(
        backend=used_backend,
        n_vertices=int(len(X)),
        n_tets=int(len(T)),
        n_boundary_faces=int(len(Fb)),
        min_tet_sj=float(sj.min()),
        mean_tet_sj=float(sj.mean()),
        hausdorff_rel=_hausdorff_rel(X, Fb, V, F),
        mean_edge=mean_edge_length(X, Fb),
        meshed_faces=int(len(Fm)),
    )
    return TetrahedralizeResult(X=X, T=T, F=np.ascontiguousarray(Fb), bface_tet=bface_tet, metrics=metrics)


def _simplify(V, F, n_faces):
    """Quadric decimation of (V, F) to about ``n_faces`` triangles (vtkQuadricDecimation via pyvista)."""
    import pyvista as pv

    mesh = pv.PolyData(V, np.hstack([np.full((len(F), 1), 3), F]).ravel())
    out = mesh.decimate(1.0 - n_faces / len(F), volume_preservation=True)
    Fs = out.faces.reshape(-1, 4)[:, 1:]
    if len(Fs) == 0:
        raise StageFailedError("surface simplification produced no triangles; set max_input_faces = 0.")
    return np.ascontiguousarray(out.points, dtype=np.float64), np.ascontiguousarray(Fs, dtype=np.int32)


def _hausdorff_rel(XA, FA, XB, FB):
    """Symmetric vertex-sampled Hausdorff distance between two surfaces over the bbox diagonal of B."""
    import igl

    ua = np.unique(FA)
    ub = np.unique(FB)
    dab, _, _ = igl.point_mesh_squared_distance(XA[ua], XB, FB.astype(np.int64))
    dba, _, _ = igl.point_mesh_squared_distance(XB[ub], XA, FA.astype(np.int64))
    diag = float(np.linalg.norm(XB.max(0) - XB.min(0)))
    return float(np.sqrt(max(dab.max(), dba.max())) / diag)


def _pytetwild_worker(folder):
    """Child-process entry: read input.npz in ``folder``, write output.npz there."""
    import pytetwild

    data = np.load(os.path.join(folder, "input.npz"))
    X, T = pytetwild.tetrahedralize(
        data["V"], data["F"], edge_length_fac=float(data["fac"]), epsilon=float(data["epsilon"]),
        num_threads=int(data["threads"]), num_opt_iter=int(data["max_opt_iter"]),
        vtk_ordering=True, quiet=True,
    )
    np.savez(os.path.join(folder, "output.npz"), X=np.asarray(X), T=np.asarray(T))


def _run_pytetwild(V, F, fac, epsilon, threads, max_opt_iter, timeout_s):
    # a subprocess (not multiprocessing) so a stall can be killed and the parent's __main__ is irrelevant;
    # its working folder is temporary because pytetwild writes __tracked_surface.stl there
    with tempfile.TemporaryDirectory(prefix="hexcube-tetwild-") as tmp:
        np.savez(os.path.join(tmp, "input.npz"), V=V, F=F.astype(np.int32), fac=fac, epsilon=epsilon,
                 threads=threads, max_opt_iter=max_opt_iter)
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
        code = f"from stages.tetrahedralize import _pytetwild_worker; _pytetwild_worker({tmp!r})"
        try:
            proc = subprocess.run([sys.executable, "-c", code], cwd=tmp, env=env, capture_output=True,
                                  text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise StageFailedError(
                f"pytetwild did not finish within {timeout_s:.0f} s (it can stall on some inputs). "
                "Try a larger tetrahedralize.edge_length_rel, backend='tetgen', or a larger timeout_s."
            ) from None
        if proc.returncode != 0:
            tail = (proc.stderr or "").strip().splitlines()[-1:] or [f"exit code {proc.returncode}"]
            raise StageFailedError(f"pytetwild failed: {tail[0]}")
        out = np.load(os.path.join(tmp, "output.npz"))
        X, T = out["X"], out["T"]
    if len(T) == 0:
        raise StageFailedError("pytetwild returned no tets; the input may not bound a volume.")
    return X, T


def _run_tetgen(V, F, target_edge):
    import igl.copyleft.tetgen as tetgen

    vol = target_edge**3 / (6 * np.sqrt(2))  # volume of a regular tet with that edge
    out = tetgen.tetrahedralize(V, F.astype(np.int64), flags=f"pq1.414a{vol:.6g}YQ")
    X, T, status = out[0], out[1], out[-1]
    if len(T) == 0:
        raise StageFailedError("tetgen failed (self-intersecting input?); use backend='pytetwild'.")
    return X, T
