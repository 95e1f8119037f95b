"""The quality targets a run's mesh is held to (``pipeline.contest_min_sj``, ``contest_mean_sj``,
``contest_hausdorff``), and how two meshes are compared against them, for every place that weighs one
mesh against another: the polycube against the grid mesh, a coarser against a finer grid, an attempt
on coarser against one on finer tets."""
from __future__ import annotations

from types import SimpleNamespace

from stages.mesh.sharp_edges import angle_bounds
from stages.postprocess import closer_to_targets

#: the figures of the mesh not kept that the summary keeps (``contest.runner_up.<metric>``,
#: ``finer_grid.other.<metric>``, ``finer_tets.other.<metric>``)
OTHER_MESH_METRICS = ("hex.count", "hex.min_scaled_jacobian", "hex.mean_scaled_jacobian", "hex.below_0_2",
                      "hex.hausdorff_rel")


def quality(metrics) -> SimpleNamespace:
    """The hex-quality figures that :func:`stages.postprocess.closer_to_targets` compares, from stage
    ``metrics`` or a run's summary (no Hausdorff distance: None)."""
    return SimpleNamespace(inverted=metrics.get("hex.inverted", 0),
                           min_scaled_jacobian=metrics["hex.min_scaled_jacobian"],
                           mean_scaled_jacobian=metrics["hex.mean_scaled_jacobian"],
                           hausdorff_rel=metrics.get("hex.hausdorff_rel"))


def of_options(options) -> dict:
    """The targets, as :func:`stages.postprocess.closer_to_targets` takes them, from the ``pipeline``
    options ``contest_min_sj``, ``contest_mean_sj`` and ``contest_hausdorff``."""
    return {"min_sj": options["contest_min_sj"], "mean_sj": options["contest_mean_sj"],
            "hausdorff": options["contest_hausdorff"]}


def closer(a_metrics, b_metrics, options) -> bool:
    """Whether the mesh with figures ``a_metrics`` comes nearer the ``pipeline`` ``options``' targets than
    the one with ``b_metrics`` (:func:`stages.postprocess.closer_to_targets`)."""
    return closer_to_targets(quality(a_metrics), quality(b_metrics), **of_options(options))


def misses(metrics, options) -> dict[str, str]:
    """The targets (0: none) that a mesh with these ``metrics`` misses under the ``pipeline`` ``options``:
    metric -> phrase, ``hex.inverted`` first when it has inverted hexes; empty when it meets them all or
    the figures are not a mesh's."""
    if "hex.min_scaled_jacobian" not in metrics:
        return {}
    inverted = int(metrics.get("hex.inverted", 0))
    missed = {"hex.inverted": f"{inverted} inverted hexes"} if inverted else {}
    for metric, option, higher in (("hex.min_scaled_jacobian", "contest_min_sj", True),
                                   ("hex.mean_scaled_jacobian", "contest_mean_sj", True),
                                   ("hex.hausdorff_rel", "contest_hausdorff", False)):
        value, goal = metrics.get(metric), options[option]
        if value is None or not goal > 0 or (value >= goal if higher else value <= goal):
            continue
        missed[metric] = f"{metric} {value:.3g} is {'below' if higher else 'above'} pipeline.{option} = {goal:g}"
    return missed


#: the worst hex's input edge explains its minimum when sharper than this (degrees; sin 37.5 = 0.61 under a
#: padding layer): near a right angle the bounds (1 alone, 0.71 padded) say nothing about a miss, and the
#: facets of tessellated CAD edges come at 85-90 (mambo_B0's worst hex, 0.815, on an edge of 89.5)
SHARP_EDGE_DEG = 75.0


def sharp_edge_bounds(degrees) -> tuple[float, float] | None:
    """(sin theta, sin theta/2) of the worst hex's input edge of ``degrees`` (``worst_hex_edge_deg``; None:
    not measured) when it is sharper than :data:`SHARP_EDGE_DEG`, else None: the rule of every note on it."""
    if degrees is None or degrees >= SHARP_EDGE_DEG:
        return None
    return angle_bounds(degrees)


def worst_hex_note(metrics) -> str | None:
    """A sentence on where the minimum of the mesh in ``metrics`` (a run's summary or postprocess
    metrics) is and what bounds it, when its worst hex has a corner on an input edge sharper than
    :data:`SHARP_EDGE_DEG`; None otherwise."""
    degrees = metrics.get("postprocess.worst_hex_edge_deg")
    center = metrics.get("postprocess.worst_hex_center")
    bounds = sharp_edge_bounds(degrees)
    if bounds is None or not center:
        return None
    alone, padded = bounds
    where = ", ".join(f"{c:.3g}" for c in center)
    return (f"The worst hex (scaled Jacobian {metrics.get('hex.min_scaled_jacobian', float('nan')):.3f}, at "
            f"({where})) has a corner on an input edge of {degrees:.1f}\u00b0: there a hex has at most "
            f"sin \u03b8 = {alone:.2f} with its faces on the two sides of the edge, and sin \u03b8/2 = {padded:.2f} "
            "where a padding layer wraps it.")
