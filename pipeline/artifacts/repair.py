"""Artifacts of the repair stage: repaired labelling, the list of steps, before/after pictures."""
from __future__ import annotations

import pathlib

import numpy as np

from .. import files, render


def write(result, inputs: dict, folder: pathlib.Path) -> None:
    """``labeling.txt``, ``steps.json``, ``repair_before.png`` and ``repair_after.png`` (steps highlighted)."""
    folder = pathlib.Path(folder)
    files.write_labels(folder / "labeling.txt", result.L)
    ptr = result.step_ptr
    steps = [
        {
            "axis": int(result.step_axis[s]),
            "wall_label": int(result.step_label[s]),
            "height": float(result.step_height[s]),
            "round": int(result.step_round[s]),
            "triangles": result.step_faces[ptr[s]:ptr[s + 1]].tolist(),
        }
        for s in range(len(result.step_axis))
    ]
    files.write_json(folder / "steps.json", steps)
    X, F = np.asarray(inputs["X"]), np.asarray(inputs["F"])
    highlight = np.zeros(len(F), dtype=bool)
    highlight[result.step_faces] = True
    m = result.metrics
    render.labels_png(folder / "repair_before.png", X, F, inputs["L"], highlight=highlight,
                      title=f"before: infeasible axes {m.infeasible_axes_before}")
    render.labels_png(folder / "repair_after.png", X, F, result.L, highlight=highlight,
                      title=f"after: {m.steps_inserted} steps, infeasible axes {m.infeasible_axes_after}")
