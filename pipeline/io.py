"""Reading input meshes: surfaces (OBJ, STL, PLY, OFF) and tet meshes (MEDIT .mesh, VTK .vtu).

Everything is validated and cleaned (stages.mesh.surface.clean) before anything is written.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.mesh import adjacency, checks, surface
from stages.mesh.simplices import tet_volumes
from stages.mesh.errors import ReadError

SURFACE_EXTS = {".obj", ".stl", ".ply", ".off"}
TET_EXTS = {".mesh", ".vtu"}
BUILTIN = "builtin:default"


@dataclass(frozen=True)
class InputMetrics:
    source: str
    n_vertices: int
    n_faces: int
    n_input_tets: int
    merged_vertices: int
    dropped_vertices: int
    flipped_to_outward: bool
    components: int
    bbox_diagonal: float


@dataclass(frozen=True)
class InputResult:
    V: np.ndarray   # (nV, 3) float64
    F: np.ndarray   # (nF, 3) int32 outward
    T: np.ndarray   # (nT, 4) int32, empty for a surface input
    metrics: InputMetrics


def load_input(source: str, *, allow_multiple_components: bool = False) -> InputResult:
    """Read and validate ``source`` (a path, or ``builtin:default`` for the built-in model)."""
    source = str(source)
    if source == BUILTIN:
        from stages.mesh import shapes

        V, F = shapes.default_model()
        T = np.zeros((0, 4), dtype=np.int32)
    else:
        V, F, T = read_mesh(source)
    name = Path(source).name if source != BUILTIN else "built-in model"
    if len(T):
        # a tet mesh: validate its boundary surface, keep the tets (tetrahedralize adopts them)
        V, T = checks.as_points(V, name=name), checks.as_simplices(T, 4, len(V), name=f"{name} tets")
        if (tet_volumes(V, T) < 0).mean() > 0.5:  # consistently negative tets: flip them all
            T = np.ascontiguousarray(T[:, [0, 2, 1, 3]])
        Fout, _, _ = adjacency.boundary_facets(T)
        k = surface.validate(V, Fout, allow_multiple_components=allow_multiple_components, name=name)
        checks.require_positive_volume(V, Fout, name=name)
        Vout, rep = V, surface.CleanReport(0, 0, False, k)
    else:
        Vout, Fout, rep = surface.clean(V, F, allow_multiple_components=allow_multiple_components, name=name)
    diag = float(np.linalg.norm(Vout.max(0) - Vout.min(0)))
    return InputResult(
        V=np.ascontiguousarray(Vout, dtype=np.float64),
        F=np.ascontiguousarray(Fout, dtype=np.int32),
        T=np.ascontiguousarray(T, dtype=np.int32).reshape(-1, 4),
        metrics=InputMetrics(
            source=source, n_vertices=int(len(Vout)), n_faces=int(len(Fout)), n_input_tets=int(len(T)),
            merged_vertices=rep.merged_vertices, dropped_vertices=rep.dropped_vertices,
            flipped_to_outward=rep.flipped, components=rep.components, bbox_diagonal=diag,
        ),
    )


def read_mesh(path):
    """(V, F, T) from a mesh file; T is (0, 4) for surfaces. Raises ReadError with the reason."""
    path = Path(path)
    if not path.exists():
        raise ReadError(f"input file {path} does not exist.")
    if path.is_dir():
        raise ReadError(f"input {path} is a folder, not a mesh file.")
    if path.stat().st_size == 0:
        raise ReadError(f"input file {path} is empty.")
    ext = path.suffix.lower()
    if ext in SURFACE_EXTS:
        V, F = _read_surface(path)
        T = np.zeros((0, 4), dtype=np.int32)
    elif ext == ".mesh":
        V, F, T = read_medit(path)
    elif ext == ".vtu":
        V, F, T = _read_vtu(path)
    else:
        raise ReadError(
            f"input file {path} has an unsupported extension {ext!r}; "
            f"use one of {', '.join(sorted(SURFACE_EXTS | TET_EXTS))}."
        )
    if len(V) == 0 or (len(F) == 0 and len(T) == 0):
        raise ReadError(f"input file {path} holds no triangles or tets.")
    return V, F, T


def _read_surface(path):
    import trimesh

    try:
        mesh = trimesh.load_mesh(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for malformed files
        raise ReadError(f"input file {path} could not be read: {type(exc).__name__}: {exc}") from None
    V = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    F = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if F.ndim != 2 or (F.size and F.shape[1] != 3):
        raise ReadError(f"input file {path} does not hold a triangle mesh.")
    return V, F.reshape(-1, 3)


def _read_vtu(path):
    import meshio

    try:
        m = meshio.read(path)
    except Exception as exc:
        raise ReadError(f"input file {path} could not be read: {type(exc).__name__}: {exc}") from None
    T = np.concatenate([c.data for c in m.cells if c.type == "tetra"] or [np.zeros((0, 4), int)])
    F = np.concatenate([c.data for c in m.cells if c.type == "triangle"] or [np.zeros((0, 3), int)])
    return np.asarray(m.points, dtype=np.float64), F, T


def read_medit(path):
    """Tolerant MEDIT .mesh reader: a keyword's count may share its line with data (some published files)."""
    try:
        tokens = Path(path).read_text(errors="strict").split()
    except UnicodeDecodeError:
        raise ReadError(f"input file {path} is not a text MEDIT file (binary .meshb is not supported).") from None
    sizes = {"Vertices": 4, "Triangles": 4, "Tetrahedra": 5, "Edges": 3, "Quadrilaterals": 5, "Hexahedra": 9,
             "Corners": 1, "Ridges": 1, "RequiredVertices": 1, "RequiredEdges": 1}
    data = {}
    i = 0
    try:
        while i < len(tokens):
            tok = tokens[i]
            if tok.startswith("#"):
                i += 1
                continue
            if tok in ("MeshVersionFormatted", "Dimension"):
                i += 2
                continue
            if tok == "End":
                break
            if tok in sizes:
                n = int(tokens[i + 1])
                w = sizes[tok]
                vals = tokens[i + 2 : i + 2 + n * w]
                if len(vals) < n * w:
                    raise ReadError(f"input file {path}: section {tok} is truncated.")
                data[tok] = np.array(vals, dtype=np.float64).reshape(n, w)
                i += 2 + n * w
                continue
            i += 1
    except ValueError as exc:
        raise ReadError(f"input file {path} is not a valid MEDIT file: {exc}") from None
    if "Vertices" not in data:
        raise ReadError(f"input file {path} has no Vertices section.")
    V = data["Vertices"][:, :3]
    T = (data.get("Tetrahedra", np.zeros((0, 5)))[:, :4] - 1).astype(np.int64)
    F = (data.get("Triangles", np.zeros((0, 4)))[:, :3] - 1).astype(np.int64)
    return V, F, T
