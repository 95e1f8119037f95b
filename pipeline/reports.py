"""Reports built from stage metrics: flat metric keys, run summary, timing table rows."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from .files import read_json


def _scalar(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_scalar(x) for x in v]
    return v


def flatten(stage: str, metrics) -> dict:
    """``<stage>.<field>`` for scalar fields, ``<group>.<field>`` for a nested dataclass group."""
    d = dataclasses.asdict(metrics) if dataclasses.is_dataclass(metrics) else dict(metrics)
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            for k2, v2 in v.items():
                out[f"{k}.{k2}"] = _scalar(v2)
        else:
            out[f"{stage}.{k}"] = _scalar(v)
    return out


def read_metrics(folder) -> dict:
    try:
        return json.loads((Path(folder) / "metrics.json").read_text())
    except (OSError, ValueError):
        return {}


#: metrics shown in the status/timing tables, when present
KEY_METRICS = (
    "input.n_faces", "tetrahedralize.n_tets", "deform.alignment_error_after", "labeling.charts",
    "labeling.valid", "repair.steps_inserted", "repair.infeasible_axes_after", "polycube.inverted_tets",
    "voxelize.n_hex", "gridmesh.n_hex", "hex.count", "hex.min_scaled_jacobian", "hex.mean_scaled_jacobian",
)


def read_fallback(out) -> dict:
    """The ``fallback.*`` entries of a run folder's ``summary.json``: empty unless its run fell back to
    the grid mesher (``fallback.used``, ``fallback.stage``, ``fallback.type``, ``fallback.error``)."""
    return _summary_entries(out, "fallback.used", "fallback.")


#: suffix of the folder that keeps the mesh of the route that lost the comparison of
#: ``pipeline.compare_grid_below`` (``08_postprocess_runner_up``)
RUNNER_UP = "_runner_up"


def runner_up_folder(folder) -> Path:
    """The :data:`RUNNER_UP` twin of a stage folder (``08_postprocess`` -> ``08_postprocess_runner_up``)."""
    return Path(folder).with_name(Path(folder).name + RUNNER_UP)


#: suffix of the folders that keep the other one of two grid meshes of different cell sizes, made when the
#: grid mesh missed the mean SJ or the distance target only (``pipeline.grid_target_refinements``): its
#: gridmesh and its postprocess folder (``07_gridmesh_other_grid``, ``08_postprocess_other_grid``)
OTHER_GRID = "_other_grid"


def other_grid_folder(folder) -> Path:
    """The :data:`OTHER_GRID` twin of a stage folder."""
    return Path(folder).with_name(Path(folder).name + OTHER_GRID)


def main_folder(folder) -> Path:
    """The stage folder of a folder or of its :data:`RUNNER_UP` or :data:`OTHER_GRID` twin."""
    return Path(folder).with_name(Path(folder).name.removesuffix(RUNNER_UP).removesuffix(OTHER_GRID))


def read_contest(out) -> dict:
    """The ``contest.*`` entries of a run folder's ``summary.json``: empty unless its polycube mesh was
    compared with the grid mesh (``contest.kept``, ``contest.reason``, ``contest.runner_up.<metric>``,
    ``contest.runner_up_folder``, or ``contest.grid_error`` when the grid route failed)."""
    return _summary_entries(out, "contest.kept", "contest.")


def read_finer_grid(out) -> dict:
    """The ``finer_grid.*`` entries of a run folder's ``summary.json``: empty unless its grid mesh was made
    again finer for the mean SJ or the distance target (``finer_grid.kept`` "finer" or "coarser",
    ``finer_grid.reason``, ``finer_grid.other_folder``, ``finer_grid.other.<metric>``, or
    ``finer_grid.error``)."""
    return _summary_entries(out, "finer_grid.kept", "finer_grid.")


def read_finer_tets(out) -> dict:
    """The ``finer_tets.*`` entries of a run folder's ``summary.json``: empty unless its mesh missed a
    target and the run was tried again from finer tets (``finer_tets.kept`` "finer" or "coarser",
    ``finer_tets.reason``, ``finer_tets.other_folder``, ``finer_tets.other.<metric>``, or
    ``finer_tets.error``; :mod:`pipeline.finer_tets`)."""
    return _summary_entries(out, "finer_tets.kept", "finer_tets.")


def read_tet_refinement(out) -> dict:
    """The ``pipeline.*`` entries of a run folder's ``summary.json``: empty unless its run started again
    from a finer tet mesh (``pipeline.tet_refinements``, ``pipeline.refined_after``)."""
    return _summary_entries(out, "pipeline.tet_refinements", "pipeline.")


def _summary_entries(out, marker, prefix) -> dict:
    """The entries of ``summary.json`` whose keys start with ``prefix``, if it has the key ``marker``."""
    data = read_json(Path(out) / "summary.json")
    if data is None or marker not in data:
        return {}
    return {k: v for k, v in data.items() if k.startswith(prefix)}


def key_metrics(flat: dict) -> str:
    parts = []
    for k in KEY_METRICS:
        if k in flat:
            v = flat[k]
            parts.append(f"{k.split('.', 1)[1]}={v:.4g}" if isinstance(v, float) else f"{k.split('.', 1)[1]}={v}")
    return ", ".join(parts)
