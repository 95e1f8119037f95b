"""Offscreen pictures of surfaces and meshes (pyvista with VTK's EGL fallback, no display needed)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

#: one colour per label 0..5 (+X, -X, +Y, -Y, +Z, -Z): strong for +, light for -
LABEL_COLORS = np.array(
    [[214, 39, 40], [255, 152, 150], [44, 160, 44], [152, 223, 138], [31, 119, 180], [174, 199, 232]],
    dtype=np.uint8,
)


def _plotter():
    import pyvista as pv

    pv.OFF_SCREEN = True
    p = pv.Plotter(off_screen=True, window_size=(900, 700))
    p.set_background("white")
    return p


def _polydata(V, F):
    import pyvista as pv

    F = np.asarray(F)
    faces = np.hstack([np.full((len(F), 1), F.shape[1]), F]).ravel()
    return pv.PolyData(np.asarray(V, dtype=np.float64), faces)


def _save(p, path, title):
    from .files import atomic_path

    if title:
        p.add_text(title, font_size=11, color="black")
    p.view_isometric()
    p.camera.zoom(1.1)
    with atomic_path(path) as tmp:
        p.screenshot(str(tmp))
    p.close()


def labels_png(path, V, F, L, *, title="", highlight=None):
    """Surface coloured by label; faces in boolean mask ``highlight`` drawn in black-edged yellow."""
    p = _plotter()
    mesh = _polydata(V, F)
    colors = LABEL_COLORS[np.asarray(L)]
    if highlight is not None and np.any(highlight):
        colors = colors.copy()
        colors[np.asarray(highlight, dtype=bool)] = (255, 215, 0)
    mesh.cell_data["rgb"] = colors
    p.add_mesh(mesh, scalars="rgb", rgb=True, show_edges=len(F) < 20000, edge_color=(60, 60, 60), line_width=0.3,
               ambient=0.45, diffuse=0.65, specular=0.0)
    _save(p, Path(path), title)


def scalars_png(path, V, F, values, *, title="", cmap="viridis", clim=None, name="value"):
    """Surface coloured by per-face scalars."""
    p = _plotter()
    mesh = _polydata(V, F)
    mesh.cell_data[name] = np.asarray(values, dtype=np.float64)
    p.add_mesh(mesh, scalars=name, cmap=cmap, clim=clim, show_edges=len(F) < 20000, line_width=0.3)
    _save(p, Path(path), title)


def cells_png(path, points, cells, cell_type, values, *, title="", cmap="RdYlGn", clim=(0.0, 1.0), name="value"):
    """Volume mesh (VTK cell type id, e.g. 12 = hexahedron) coloured by per-cell scalars, outer surface."""
    import pyvista as pv

    cells = np.asarray(cells)
    conn = np.hstack([np.full((len(cells), 1), cells.shape[1]), cells]).ravel()
    grid = pv.UnstructuredGrid(conn, np.full(len(cells), cell_type, dtype=np.uint8), np.asarray(points, float))
    grid.cell_data[name] = np.asarray(values, dtype=np.float64)
    p = _plotter()
    p.add_mesh(grid, scalars=name, cmap=cmap, clim=clim, show_edges=True, line_width=0.3)
    _save(p, Path(path), title)
