"""Artifacts of the voxelize stage: ``grid.vtu`` (hexes at their integer lattice positions)."""
from __future__ import annotations

import pathlib

import numpy as np

from pipeline import files


def write(result, inputs: dict, folder: pathlib.Path) -> None:
    files.write_mesh(
        pathlib.Path(folder) / "grid.vtu",
        result.points.astype(np.float64),
        {"hexahedron": result.H},
    )
