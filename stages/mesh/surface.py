"""Cleaning of an input triangle surface (n, 3) / (m, 3): merge duplicate vertices, drop unused, orient outward."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import checks
from .simplices import signed_volume


@dataclass(frozen=True)
class CleanReport:
    merged_vertices: int
    dropped_vertices: int
    flipped: bool
    components: int


def merge_vertices(V, F, *, tol_rel=1e-9):
    """Merge vertices closer than ``tol_rel`` x bbox diagonal (STL soups); returns new V, F, and #merged."""
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) or 1.0
    q = np.round((V - V.min(axis=0)) / (tol_rel * diag)).astype(np.int64)
    _, first_idx, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first_idx)  # keep first-occurrence order
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    Vn = V[first_idx[order]]
    Fn = remap[inverse.ravel()][F]
    return np.ascontiguousarray(Vn), Fn.astype(np.int32), len(V) - len(Vn)


def drop_unused(V, F):
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    return np.ascontiguousarray(V[used]), remap[F].astype(np.int32), int((~used).sum())


def validate(V, F, *, allow_multiple_components=False, name="surface"):
    """Raise unless (V, F) is a closed, consistently oriented 2-manifold without degenerate faces.

    Returns the number of components. Orientation (inward or outward) is not judged here.
    """
    checks.require_no_degenerate(V, F, name=name)
    checks.require_closed_manifold(F, name=name)
    k, _ = checks.surface_components(F, len(V))
    if not allow_multiple_components:
        checks.require_single_component(F, len(V), name=name)
    return k


def clean(V, F, *, allow_multiple_components=False, name="surface"):
    """Validated, outward, closed 2-manifold surface.

    Raises the specific :mod:`errors` subclass on open boundaries, non-manifold edges or vertices,
    several components (unless allowed), degenerate or duplicate triangles, non-finite coordinates
    or zero volume. An inward surface is flipped (reported in the returned :class:`CleanReport`).
    """
    V, F = checks.as_surface(V, F, name=name)
    V, F, merged = merge_vertices(V, F)
    V, F, dropped = drop_unused(V, F)
    k = validate(V, F, allow_multiple_components=allow_multiple_components, name=name)
    flipped = signed_volume(V, F) < 0
    if flipped:
        F = np.ascontiguousarray(F[:, ::-1])
    checks.require_positive_volume(V, F, name=name)
    return V, F, CleanReport(merged, dropped, bool(flipped), k)
