"""Artifacts of stage deform: deformed.vtu (tets at Y), deformed.png (alignment error), iterations.json."""
import numpy as np

from stages.deform import face_alignment_error
from stages.mesh.simplices import tet_volumes

from .. import files, render


def write(result, inputs, folder):
    X, T, F = (np.asarray(inputs[k]) for k in ("X", "T", "F"))
    Y = result.Y
    volume_ratio = tet_volumes(Y, T) / tet_volumes(X, T)
    files.write_mesh(folder / "deformed.vtu", Y, {"tetra": T}, {"volume_ratio": volume_ratio})
    err, _ = face_alignment_error(Y, F)
    m = result.metrics
    render.scalars_png(
        folder / "deformed.png", Y, F, err, clim=(0.0, 0.3), name="1 - max n.a",
        title=f"deform: alignment error {m.alignment_error_before:.4f} -> {m.alignment_error_after:.4f}",
    )
    rows = [
        {"iteration": i + 1, "alignment_error": float(e), "step": float(a), "min_volume_ratio": float(v)}
        for i, (e, a, v) in enumerate(np.asarray(result.log).tolist())
    ]
    files.write_json(folder / "iterations.json", {
        "alignment_error_before": m.alignment_error_before,
        "best_iteration": m.best_iteration,
        "stop_reason": m.stop_reason,
        "rotation": np.asarray(result.R).tolist(),
        "iterations": rows,
    })
