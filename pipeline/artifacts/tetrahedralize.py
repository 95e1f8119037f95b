"""Artifacts of stage tetrahedralize: tets.mesh, tets.vtu (with tet quality) and boundary.obj."""
import numpy as np

from stages.mesh.simplices import scaled_jacobian_tets

from .. import files


def write(result, inputs, folder):
    files.write_tets(folder, "tets", result.X, result.T,
                     cell_data={"scaled_jacobian": scaled_jacobian_tets(result.X, result.T)})
    used = np.unique(result.F)
    remap = np.full(len(result.X), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    files.write_obj(folder / "boundary.obj", result.X[used], remap[result.F])
