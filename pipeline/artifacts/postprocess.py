"""Artifacts of the postprocess stage: hex.mesh (MEDIT), hex.vtu (cell array scaled_jacobian),
hex_quality.png (hexes coloured by SJ) and sj_histogram.png (0.1 bins)."""
from __future__ import annotations

import pathlib

import numpy as np

from pipeline import files, render

_VTK_HEXAHEDRON = 12


def write(result, inputs: dict, folder: pathlib.Path) -> None:
    folder = pathlib.Path(folder)
    files.write_mesh(folder / "hex.mesh", result.P, {"hexahedron": result.H})
    files.write_mesh(folder / "hex.vtu", result.P, {"hexahedron": result.H}, {"scaled_jacobian": result.sj})
    q = result.metrics.hex
    title = f"{q.count} hexes, min SJ {q.min_scaled_jacobian:.3f}, mean {q.mean_scaled_jacobian:.3f}"
    render.cells_png(folder / "hex_quality.png", result.P, result.H, _VTK_HEXAHEDRON, result.sj,
                     title=title, cmap="RdYlGn", clim=(0.0, 1.0), name="scaled_jacobian")
    _histogram(folder / "sj_histogram.png", result.sj, title)


def _histogram(path, sj, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    lo = min(-1.0, np.floor(float(sj.min()) * 10) / 10) if len(sj) else 0.0
    bins = np.round(np.arange(lo, 1.0 + 1e-9, 0.1), 10)
    ax.hist(np.asarray(sj), bins=bins, color="#3a7dc9", edgecolor="black")
    ax.set_xlabel("scaled Jacobian (min over 8 corners)")
    ax.set_ylabel("hexes")
    ax.set_yscale("log")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with files.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
