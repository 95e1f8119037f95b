"""Artifacts of stage tetrahedralize: tets.mesh, tets.vtu (with tet quality) and boundary.obj."""
from stages.mesh.simplices import scaled_jacobian_tets
from stages.mesh.surface import drop_unused

from .. import files


def write(result, inputs, folder):
    files.write_tets(folder, "tets", result.X, result.T,
                     cell_data={"scaled_jacobian": scaled_jacobian_tets(result.X, result.T)})
    V, F, _ = drop_unused(result.X, result.F)
    files.write_obj(folder / "boundary.obj", V, F)
