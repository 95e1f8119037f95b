"""Artifacts of stage label: labeling.txt, surface.obj, labels_input.png, labels_deformed.png, labeling_report.json."""
from __future__ import annotations

import numpy as np

from stages.mesh.validity import labeling_report

from .. import files, render


def write(result, inputs, folder):
    X, Y, F, L = inputs["X"], inputs["Y"], np.asarray(inputs["F"]), result.L
    files.write_labels(folder / "labeling.txt", L)  # one label per boundary triangle, in the order of F
    used = np.unique(F)
    remap = np.full(len(X), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    Fs = remap[F]
    files.write_obj(folder / "surface.obj", np.asarray(X)[used], Fs)
    report, details = labeling_report(np.asarray(Y)[used], Fs, L)
    g = details.graph
    bad_faces = np.isin(g.facet2chart, details.invalid_charts)
    title = (f"{report.charts} charts, {report.corners} corners, "
             f"{'valid' if report.valid else 'INVALID'}: V1 {report.invalid_charts}, "
             f"V2 {report.invalid_boundaries}, V3 {report.invalid_corners}, TP {report.turning_points}")
    render.labels_png(folder / "labels_input.png", np.asarray(X)[used], Fs, L, title="input: " + title,
                      highlight=bad_faces)
    render.labels_png(folder / "labels_deformed.png", np.asarray(Y)[used], Fs, L, title="deformed: " + title,
                      highlight=bad_faces)
    payload = {"report": {k: getattr(report, k) for k in report.__dataclass_fields__}}
    detail = details.to_json()
    # details index the re-indexed surface.obj vertices; also give the tet-vertex ids (X / Y / F numbering)
    for key in ("invalid_corners", "invalid_corners_relaxed", "turning_points"):
        detail[key + "_X"] = used[np.asarray(detail[key], dtype=np.int64)].tolist()
    payload["details"] = detail
    payload["note"] = ("vertex ids index surface.obj (0-based); *_X fields index the tet vertices X; "
                       "chart ids are those of the labelling graph of labeling.txt")
    files.write_json(folder / "labeling_report.json", payload)
