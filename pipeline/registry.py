"""The pipeline graph: stages in order, their inputs ("stage.field") and parameter bounds.

A stage module that is not built yet is simply absent (its import fails with ModuleNotFoundError).
"""
from __future__ import annotations

import dataclasses
import importlib
import math
from dataclasses import dataclass, field
from typing import Callable


@dataclass(frozen=True)
class Stage:
    name: str
    module: str                     # "stages.deform"
    function: str                   # "deform"
    inputs: dict                    # argument -> "stage.field" ("input.V" is the loaded input)
    bounds: dict = field(default_factory=dict)   # parameter -> (low, high), None = unbounded

    @property
    def func(self) -> Callable:
        return getattr(importlib.import_module(self.module), self.function)

    @property
    def version(self) -> int:
        return int(getattr(importlib.import_module(self.module), "VERSION"))

    def writer(self):
        """The artifact writer ``write(result, inputs, folder)`` of this stage, or None."""
        try:
            mod = importlib.import_module(f"pipeline.artifacts.{self.name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"pipeline.artifacts.{self.name}":
                raise
            return None
        return getattr(mod, "write", None)


POS = (0.0, None)      # strictly positive values are checked by the stage; >= 0 here
UNIT = (0.0, 1.0)

ALL_STAGES = (
    Stage("tetrahedralize", "stages.tetrahedralize", "tetrahedralize",
          {"V": "input.V", "F": "input.F", "T": "input.T"},
          {"edge_length_rel": (1e-3, 100.0), "edge_length_abs": POS, "min_edge_length_diag": (0.0, 0.5), "max_input_faces": (0, None), "epsilon": (1e-6, 0.1),
           "threads": (0, 256), "max_opt_iter": (1, 10000), "timeout_s": (1.0, None)}),
    Stage("deform", "stages.deform", "deform",
          {"X": "tetrahedralize.X", "T": "tetrahedralize.T", "F": "tetrahedralize.F"},
          {"max_iterations": (0, 10000), "stop_alignment": UNIT, "confidence_delta": (1e-6, 1.0),
           "step": (1e-6, 1.0), "smoothing_sigma_rel": POS, "stall_tolerance": POS,
           "stall_iterations": (1, 1000), "max_stretch": (1.0, 10.0), "min_step": (1e-6, 1.0),
           "orient_min_gain": UNIT}),
    Stage("label", "stages.label", "label",
          {"Y": "deform.Y", "F": "tetrahedralize.F", "X": "tetrahedralize.X"},
          {"compactness": POS, "fidelity": POS, "min_chart_area_rel": POS}),
    Stage("repair", "stages.repair", "repair",
          {"X": "tetrahedralize.X", "F": "tetrahedralize.F", "L": "label.L", "Y": "deform.Y"},
          {"max_rounds": (0, 100)}),
    Stage("polycube", "stages.polycube", "polycube",
          {"X": "tetrahedralize.X", "T": "tetrahedralize.T", "F": "tetrahedralize.F",
           "L": "repair.L", "Y": "deform.Y", "L_input": "label.L"},
          {"iterations": (0, 1000)}),
    Stage("voxelize", "stages.voxelize", "voxelize",
          {"Xp": "polycube.Xp", "T": "polycube.T", "F": "polycube.F", "L": "polycube.L"},
          {"size": POS, "target_count": (0, None), "min_count": (0, None)}),
    Stage("mapback", "stages.mapback", "mapback",
          {"X": "polycube.X", "T": "polycube.T", "point_tet": "voxelize.point_tet",
           "point_bary": "voxelize.point_bary", "H": "voxelize.H"}),
    Stage("postprocess", "stages.postprocess", "postprocess",
          {"P": "mapback.P", "H": "mapback.H", "X": "input.V", "F": "input.F"},
          {"smoothing_iterations": (0, 1000), "feature_angle_deg": (0.0, 180.0), "slide_pull": (0.0, None),
           "release_features_below": (0.0, 1.0), "polish_target": (0.0, 1.0), "mean_polish_floor": (0.0, 1.0),
           "fit_hausdorff": (0.0, 1.0), "fit_min_sj": (0.0, 1.0), "fit_sweeps": (0, 1000)}),
)


#: the grid-based mesher that stands in for polycube -> voxelize -> mapback when one of those fails
#: (``[pipeline] fallback = "grid"``); its outputs P, H replace mapback's as the postprocess inputs
FALLBACK = Stage("gridmesh", "stages.gridmesh", "gridmesh",
                 {"X": "tetrahedralize.X", "T": "tetrahedralize.T", "F": "tetrahedralize.F"},
                 {"size": POS, "target_count": (0, None), "min_count": (0, None), "count_factor": (0.1, 100.0),
                  "depth": (-1.0, 1.0), "layer": (0.0, 1.0), "max_cells": (1, None)})
FALLBACK_REPLACES = ("polycube", "voxelize", "mapback")

#: stages after the replaced ones whose failure on the polycube route's mesh hands over to the grid mesher
#: too (postprocess: hexes of the mapped-back mesh that stay inverted)
FALLBACK_AFTER = ("postprocess",)

#: the bounds on the metrics of a :data:`FALLBACK_AFTER` stage that a polycube mesh must meet: metric ->
#: (the ``pipeline`` option that holds the bound, "min" or "max"); a bound of 0 is no bound
QUALITY_BOUNDS = {"hex.min_scaled_jacobian": ("min_polycube_sj", "min"),
                  "hex.hausdorff_rel": ("max_polycube_hausdorff", "max")}

#: the metric of the polycube route's raw hex mesh whose being above 0 starts the grid route alongside the
#: :data:`FALLBACK_AFTER` stage (``pipeline.grid_alongside``, :mod:`pipeline.alongside`)
RAW_INVERTED = "mapback.n_inverted"

#: cell size of a refined grid mesh, relative to the one a later stage failed on
GRID_REFINEMENT = 0.6

#: cell size of the finer grid mesh made when the grid mesh misses the mean SJ or the distance target only
#: (``pipeline.grid_target_refinements``), relative to its own: at most (4/3 x the cells; a mean miss,
#: or a distance just over its target) and at least (2.4 x the cells: time and memory)
GRID_TARGET_REFINEMENT = 0.75 ** (1.0 / 3.0)
GRID_TARGET_REFINEMENT_MIN = 0.75

#: the distance the finer grid mesh aims at, relative to the target: the staircase's distance to the
#: input's features shrinks with the cell size, not exactly
GRID_DISTANCE_MARGIN = 0.95


def grid_target_factor(hausdorff: float | None, goal: float) -> float:
    """Cell size of the finer grid mesh relative to a grid mesh at ``hausdorff`` from the input (over the
    bbox diagonal; None: not measured) for a distance target ``goal`` (0: none): as much smaller as the
    distance is over :data:`GRID_DISTANCE_MARGIN` x the goal, between :data:`GRID_TARGET_REFINEMENT_MIN`
    and :data:`GRID_TARGET_REFINEMENT`. hexme_i04o_m4's grid mesh at 1.35 % of the diagonal: 0.91 x the
    cells' size gave 1.25 %, 0.83 x 0.99 %, 0.75 x 0.84 % (the same tets)."""
    if hausdorff is None or not goal > 0 or hausdorff <= goal:
        return GRID_TARGET_REFINEMENT
    return min(GRID_TARGET_REFINEMENT, max(GRID_TARGET_REFINEMENT_MIN, GRID_DISTANCE_MARGIN * goal / hausdorff))

#: the parameters of :data:`FALLBACK` that :func:`refine_fallback` changes
REFINED_PARAMS = ("size", "target_count")

#: the hex size parameters that the grid mesher takes from voxelize when it sets none of them
#: (:func:`pipeline.runner.grid_follows_voxelize`)
SIZE_PARAMS = REFINED_PARAMS + ("min_count",)


def refine_fallback(params: dict, metrics: dict, factor: float = GRID_REFINEMENT) -> dict:
    """Parameters of :data:`FALLBACK` for a mesh with cells ``factor`` x as large as the one whose
    ``metrics`` are given (a stage after it failed on that mesh: parts thinner than a cell fold there;
    or, :func:`grid_target_factor`, its staircase rounds the input's features too far or its boundary
    layer pulls the mean down)."""
    return dict(params, size=factor * float(metrics["gridmesh.size"]), target_count=0)


#: tet edge length of a refined tet mesh, relative to the one the polycube route failed on, at most
#: (finest) and at least (coarsest: a smaller change is not worth a second run)
TET_REFINEMENT = 0.5
TET_REFINEMENT_MIN_GAIN = 0.8


#: the stage whose mesh :func:`refine_tets` refines when the polycube route fails
TET_STAGE = "tetrahedralize"


def refine_tets(params: dict, metrics: dict, max_tets: int) -> tuple[dict, float] | None:
    """(parameters, edge factor) of the tetrahedralize stage for a finer mesh than the one (``metrics``: its stage
    metrics) that the polycube route failed on: edges :data:`TET_REFINEMENT` x as long, or as much
    shorter as ``max_tets`` allows (the tet count grows as the inverse cube of the edge length); None
    when that is less than a :data:`TET_REFINEMENT_MIN_GAIN` x change. A coarse mesh leaves holes and
    slots a few triangles wide, too few for their charts to unfold (hexme_i02o, i04o, i12o and n10o of
    the benchmark mesh through the polycube at half the edge length), and the grid fallback takes its
    cell size from the tets too."""
    n_tets = int(metrics.get(f"{TET_STAGE}.n_tets", 0))
    if n_tets <= 0 or max_tets <= 0:
        return None
    f = max(TET_REFINEMENT, (n_tets / max_tets) ** (1.0 / 3.0))
    if f > TET_REFINEMENT_MIN_GAIN:
        return None
    faces = int(params.get("max_input_faces", 0))
    return dict(params, edge_length_rel=f * params["edge_length_rel"],
                edge_length_abs=f * params["edge_length_abs"],
                min_edge_length_diag=f * params["min_edge_length_diag"],
                max_input_faces=math.ceil(faces / f ** 2) if faces > 0 else 0), f


def with_fallback(stages_: tuple) -> tuple:
    """``stages_`` with the stages that :data:`FALLBACK` replaces swapped for it, and every input from
    them read from it instead (``mapback.P`` -> ``gridmesh.P``)."""
    out = []
    for s in stages_:
        if s.name in FALLBACK_REPLACES:
            if FALLBACK not in out:
                out.append(FALLBACK)
            continue
        inputs = {a: (f"{FALLBACK.name}.{r.split('.', 1)[1]}" if r.split(".", 1)[0] in FALLBACK_REPLACES else r)
                  for a, r in s.inputs.items()}
        out.append(dataclasses.replace(s, inputs=inputs))
    return tuple(out)


def _available(stage: Stage) -> bool:
    try:
        stage.func
    except ModuleNotFoundError as exc:
        if exc.name and (stage.module == exc.name or stage.module.startswith(exc.name + ".")):
            return False
        raise
    except AttributeError:
        return False
    return True


def stages() -> tuple[Stage, ...]:
    """The built stages, in pipeline order, up to the first missing one (later ones lack inputs)."""
    out = []
    for s in ALL_STAGES:
        if not _available(s):
            break
        out.append(s)
    return tuple(out)


def names() -> list[str]:
    return [s.name for s in stages()]
