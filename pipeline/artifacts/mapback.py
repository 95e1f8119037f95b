"""Artifacts of the mapback stage: ``hex_raw.vtu`` with the per-hex 8-corner scaled Jacobian."""
from __future__ import annotations

import pathlib

from pipeline import files
from stages.mesh.hex_quality import scaled_jacobian


def write(result, inputs: dict, folder: pathlib.Path) -> None:
    files.write_mesh(
        pathlib.Path(folder) / "hex_raw.vtu",
        result.P,
        {"hexahedron": result.H},
        {"scaled_jacobian": scaled_jacobian(result.P, result.H)},
    )
