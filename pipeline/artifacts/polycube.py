"""Files of the polycube stage: the tets at Xp with their distortion, and a picture of the labelled boundary."""
from __future__ import annotations

from pathlib import Path

from pipeline import files, render
from stages.polycube import distortion


def write(result, inputs: dict, folder: Path) -> None:
    """``polycube.vtu`` (tets at Xp, cell array ``distortion``) and ``polycube.png`` (boundary at Xp by label)."""
    folder = Path(folder)
    dist = distortion(result.X, result.T, result.Xp)
    files.write_mesh(folder / "polycube.vtu", result.Xp, {"tetra": result.T}, {"distortion": dist})
    m = result.metrics
    render.labels_png(
        folder / "polycube.png", result.Xp, result.F, result.L,
        title=f"polycube: {m.n_charts} charts, {m.n_charts_planes} planes, max distortion {m.max_distortion:.2f}",
    )
