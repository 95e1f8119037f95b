"""Atomic file writers for run artifacts (JSON, labelings, OBJ, MEDIT .mesh, VTK .vtu)."""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; it replaces ``path`` only if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text(path, text):
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text)


def write_json(path, obj):
    write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def read_json(path) -> dict | None:
    """The JSON object in ``path``, or None when the file is missing, unreadable or holds no object."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_labels(path, L):
    """One integer per triangle (0=+X 1=-X 2=+Y 3=-Y 4=+Z 5=-Z), one per line."""
    write_text(path, "\n".join(map(str, np.asarray(L, dtype=int).tolist())) + "\n")


def read_labels(path):
    return np.loadtxt(path, dtype=np.int64, ndmin=1).astype(np.int8)


def write_obj(path, V, F):
    lines = [f"v {x:.17g} {y:.17g} {z:.17g}" for x, y, z in np.asarray(V)]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(F)]
    write_text(path, "\n".join(lines) + "\n")


def write_mesh(path, points, cells, cell_data=None):
    """Write a meshio mesh (``cells`` = {"tetra": T} or {"hexahedron": H}) to .mesh or .vtu atomically."""
    import meshio

    path = Path(path)
    mesh = meshio.Mesh(
        np.asarray(points, dtype=np.float64),
        [(k, np.asarray(v, dtype=np.int64)) for k, v in cells.items()],
        cell_data={k: [np.asarray(v)] for k, v in (cell_data or {}).items()},
    )
    fmt = {".mesh": "medit", ".vtu": "vtu"}[path.suffix]
    if fmt == "medit":
        mesh = meshio.Mesh(mesh.points, mesh.cells)  # MEDIT has no named cell data
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format=fmt)


def write_tets(folder, stem, X, T, cell_data=None):
    """``stem``.mesh and ``stem``.vtu of a tet mesh."""
    for ext in (".mesh", ".vtu"):
        write_mesh(Path(folder) / f"{stem}{ext}", X, {"tetra": T}, cell_data if ext == ".vtu" else None)
