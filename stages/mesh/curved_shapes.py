"""Curved test surfaces (sphere, torus, pyvista's bundled nut) and rigid rotation of a surface.

Same conventions as :mod:`shapes`: closed, outward, (V float64, F int32) with target edge ``edge``.
"""
from __future__ import annotations

import math
import os
from importlib import util as _importlib_util

import numpy as np

from .shapes import _check_edge, _finish
from .simplices import signed_volume


# --------------------------------------------------------------------------------------
# smooth solids
# --------------------------------------------------------------------------------------


def _icosahedron():
    phi = (1.0 + 5.0 ** 0.5) / 2.0
    V = np.array([
        [-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0],
        [0, -1, phi], [0, 1, phi], [0, -1, -phi], [0, 1, -phi],
        [phi, 0, -1], [phi, 0, 1], [-phi, 0, -1], [-phi, 0, 1],
    ], dtype=np.float64)
    F = np.array([
        [0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
        [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
        [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
        [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1],
    ], dtype=np.int64)
    return V / np.linalg.norm(V, axis=1, keepdims=True), F


def sphere(*, radius: float = 1.0, edge: float = 0.1):
    """Geodesic (class-I icosphere) sphere centred at the origin.

    Each icosahedron face is split into ``n^2`` triangles with
    ``n = round(1.1 * radius / edge)`` (any integer frequency, not only powers of
    two) and the points are projected onto the sphere.  Shared edge points are
    computed canonically, so merging is exact.

    Parameters
    ----------
    radius : float
        Sphere radius.
    edge : float
        Target edge length.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 0 (Euler characteristic 2); volume slightly below
    ``4/3*pi*radius^3`` (inscribed polyhedron, about -0.5 % at the defaults);
    closest-axis labelling has 6 charts (one cap per axis direction) meeting
    at 8 corners.  2420 triangles at the defaults (``n = 11``).
    """
    edge = _check_edge(edge)
    radius = float(radius)
    if radius <= 0:
        raise ValueError("radius must be positive")
    n = max(1, int(round(1.1 * radius / edge)))
    IV, IF = _icosahedron()
    # integer barycentric points (i, j) with i + j <= n per face
    ii, jj = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    m = (ii + jj) <= n
    ii, jj = ii[m], jj[m]
    lid = -np.ones((n + 1, n + 1), dtype=np.int64)
    lid[ii, jj] = np.arange(len(ii))
    w = np.column_stack([n - ii - jj, ii, jj])  # weights of face corners 0,1,2
    # canonical key per (face, point): corner vertex ids sorted, zero weights dropped
    nf, npnt = len(IF), len(ii)
    vid = np.broadcast_to(IF[:, None, :], (nf, npnt, 3))
    wt = np.broadcast_to(w[None, :, :], (nf, npnt, 3))
    vid = np.where(wt > 0, vid, -1)
    o = np.argsort(vid, axis=2, kind="stable")
    vid = np.take_along_axis(vid, o, axis=2).reshape(-1, 3)
    wt = np.take_along_axis(wt, o, axis=2).reshape(-1, 3)
    wt = np.where(vid >= 0, wt, 0)
    keys = np.concatenate([vid, wt], axis=1)
    ukeys, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    uv, uw = ukeys[:, :3], ukeys[:, 3:].astype(np.float64)
    P = np.zeros((len(ukeys), 3))
    for col in range(3):  # canonical summation order
        P += uw[:, col:col + 1] * np.where(uv[:, col:col + 1] >= 0, IV[np.maximum(uv[:, col], 0)], 0.0)
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    P *= radius
    # local triangles
    ui, uj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    up = (ui + uj) <= n - 1
    t_up = np.column_stack([lid[ui[up], uj[up]], lid[ui[up] + 1, uj[up]], lid[ui[up], uj[up] + 1]])
    dn = (ui + uj) <= n - 2
    t_dn = np.column_stack([lid[ui[dn] + 1, uj[dn]], lid[ui[dn] + 1, uj[dn] + 1],
                            lid[ui[dn], uj[dn] + 1]])
    loc = np.concatenate([t_up, t_dn])
    glob = (np.arange(nf)[:, None, None] * npnt + loc[None]).reshape(-1, 3)
    F = inv[glob]
    # icosahedron faces are outward (counter-clockwise seen from outside)
    return _finish(P, F)


def torus(*, major: float = 1.5, minor: float = 0.5, edge: float = 0.1):
    """Torus around the z axis, centred at the origin.

    A regular ``(theta, phi)`` grid with ``ceil(2*pi*major/edge)`` sections around z
    and ``ceil(2*pi*minor/edge)`` around the tube, each quad split into two
    triangles (same construction as ``trimesh.creation.torus``, vectorised).

    Parameters
    ----------
    major, minor : float
        Distance of the tube centre from the z axis, and tube radius.
    edge : float
        Target edge length.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 1 (Euler characteristic 0); volume slightly below
    ``2*pi^2*major*minor^2`` (inscribed, about -0.7 % at the defaults).
    Closest-axis labelling: 10 charts (+Z and -Z annuli, and for each of ±X, ±Y
    one chart on the outer side and one on the inner side of the hole).  6080
    triangles at the defaults.
    """
    edge = _check_edge(edge)
    R, r = float(major), float(minor)
    if not (0 < r < R):
        raise ValueError("need 0 < minor < major")
    nM = max(3, int(math.ceil(2 * math.pi * R / edge - 1e-9)))
    nm = max(3, int(math.ceil(2 * math.pi * r / edge - 1e-9)))
    th = 2 * np.pi * np.arange(nM) / nM
    ph = 2 * np.pi * np.arange(nm) / nm
    T, P = np.meshgrid(th, ph, indexing="ij")
    rho = R + r * np.cos(P)
    V = np.column_stack([(rho * np.cos(T)).ravel(), (rho * np.sin(T)).ravel(),
                         (r * np.sin(P)).ravel()])
    I, J = np.meshgrid(np.arange(nM), np.arange(nm), indexing="ij")
    I, J = I.ravel(), J.ravel()
    v00 = I * nm + J
    v10 = ((I + 1) % nM) * nm + J
    v11 = ((I + 1) % nM) * nm + (J + 1) % nm
    v01 = I * nm + (J + 1) % nm
    # d/dtheta x d/dphi points outwards
    F = np.concatenate([np.column_stack([v00, v10, v11]), np.column_stack([v00, v11, v01])])
    return _finish(V, F)


# --------------------------------------------------------------------------------------
# helpers / external
# --------------------------------------------------------------------------------------


def rotated(V, F, *, axis, degrees: float, center=None):
    """Rigidly rotate a surface (right-hand rule about ``axis`` through ``center``).

    Parameters
    ----------
    V, F : array_like
        Surface; ``F`` is returned as a copy (``int32``), connectivity unchanged.
    axis : {'x', 'y', 'z'} or (3,) array_like
        Rotation axis.
    degrees : float
        Rotation angle in degrees.
    center : (3,) array_like, optional
        Point on the axis; the origin by default.

    Returns
    -------
    V : ndarray of float64 (n, 3), F : ndarray of int32 (m, 3)

    Notes
    -----
    Rotation matrix entries within 1e-12 of an integer are rounded, so quarter
    turns about the coordinate axes are exact (axis-aligned planes stay exactly
    planar).  Orientation and volume are preserved.
    """
    if isinstance(axis, str):
        ax = {"x": (1.0, 0, 0), "y": (0, 1.0, 0), "z": (0, 0, 1.0)}[axis.lower()]
    else:
        ax = axis
    ax = np.asarray(ax, dtype=np.float64)
    nrm = np.linalg.norm(ax)
    if nrm == 0:
        raise ValueError("axis must be non-zero")
    ax = ax / nrm
    th = math.radians(float(degrees))
    Kx = np.array([[0, -ax[2], ax[1]], [ax[2], 0, -ax[0]], [-ax[1], ax[0], 0]])
    Rm = np.eye(3) + math.sin(th) * Kx + (1 - math.cos(th)) * (Kx @ Kx)
    rnd = np.round(Rm)
    Rm = np.where(np.abs(Rm - rnd) < 1e-12, rnd, Rm)
    V = np.asarray(V, dtype=np.float64)
    c = np.zeros(3) if center is None else np.asarray(center, dtype=np.float64)
    Vn = (V - c) @ Rm.T + c if center is not None else V @ Rm.T
    return np.ascontiguousarray(Vn, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int32).copy()


def _nut_path():
    spec = _importlib_util.find_spec("pyvista")
    if spec is None or not spec.submodule_search_locations:
        return None
    p = os.path.join(list(spec.submodule_search_locations)[0], "examples", "nut.ply")
    return p if os.path.isfile(p) else None


def nut_available() -> bool:
    """True if pyvista's bundled ``examples/nut.ply`` is present (no network needed)."""
    return _nut_path() is not None


def nut(*, edge: float | None = None):
    """The hex nut shipped inside pyvista (``pyvista/examples/nut.ply``), offline.

    Coordinates are as shipped (bounding box about ``[58.3,104.4] x [-96.4,-67.4]
    x [-104.4,-58.3]``, nut axis along y, width ~46).  With ``edge`` given, long
    edges are split by ``trimesh.remesh.subdivide_to_size`` so no edge exceeds
    ``edge``; with ``edge=None`` the original 1046 triangles (523 vertices, mean
    edge ~4.5) are returned.

    Parameters
    ----------
    edge : float or None
        Maximum edge length after subdivision; ``None`` keeps the shipped mesh.

    Returns
    -------
    V : ndarray of float64, shape (n, 3)
    F : ndarray of int32, shape (m, 3)

    Notes
    -----
    Known truth: genus 1 (Euler characteristic 0), volume about 32171.3; its
    closest-axis labelling has 25 charts (as shipped and after subdivision).
    Raises ``FileNotFoundError`` if pyvista (or its bundled file) is missing.
    """
    import trimesh

    path = _nut_path()
    if path is None:
        raise FileNotFoundError("pyvista's bundled nut.ply is not available")
    m = trimesh.load(path, process=False, force="mesh")
    m = trimesh.Trimesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces),
                        process=True, validate=True)
    V = np.asarray(m.vertices, dtype=np.float64)
    F = np.asarray(m.faces, dtype=np.int64)
    if edge is not None:
        edge = _check_edge(edge)
        V, F = trimesh.remesh.subdivide_to_size(V, F, max_edge=edge)
        mm = trimesh.Trimesh(V, F, process=True)
        V, F = np.asarray(mm.vertices), np.asarray(mm.faces)
    V, F = _finish(V, F)
    if signed_volume(V, F) < 0:
        F = np.ascontiguousarray(F[:, ::-1])
    return V, F
