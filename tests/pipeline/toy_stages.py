"""Tiny stand-in stages for runner and cache tests (they count their calls)."""
from dataclasses import dataclass
from typing import Literal

import numpy as np

from stages.mesh.errors import StageFailedError

VERSION = 1
CALLS = {"a": 0, "b": 0, "c": 0}
FALLBACK_CALLS = {"g": 0}


@dataclass(frozen=True)
class M:
    value: float


@dataclass(frozen=True)
class RA:
    Xa: np.ndarray
    metrics: M


@dataclass(frozen=True)
class RB:
    Xb: np.ndarray
    metrics: M


def stage_a(V, F, *, scale: float = 1.0):
    CALLS["a"] += 1
    return RA(Xa=V * scale, metrics=M(float(scale)))


def stage_b(Xa, *, offset: float = 0.0, mode: Literal["plain", "fancy"] = "plain", fail: bool = False,
            max_value: float = float("inf")):
    CALLS["b"] += 1
    if fail or Xa.max() > max_value:
        raise StageFailedError("b cannot do it.")
    return RB(Xb=Xa + offset, metrics=M(float(offset)))


def stage_c(Xb, *, interrupt: bool = False, limit: float = float("inf")):
    CALLS["c"] += 1
    if interrupt:
        raise KeyboardInterrupt
    if Xb.max() > limit:
        raise StageFailedError(f"c cannot take values over {limit}.")
    return RB(Xb=Xb * 2, metrics=M(float(Xb.sum())))


def stage_g(V, *, shift: float = 0.5, fail: bool = False):
    """Stand-in for the grid mesher: gives c its input when b fails."""
    FALLBACK_CALLS["g"] += 1
    if fail:
        raise StageFailedError("g cannot do it.")
    return RB(Xb=V + shift, metrics=M(float(shift)))


QUALITY_CALLS = {"q": 0}


def stage_q(Xb, *, limit: float = float("inf"), distance_scale: float = 0.0):
    """Stand-in for postprocess: its "hexes" are its input values, their scaled Jacobians the values; with
    ``distance_scale``, its Hausdorff distance is that x its min."""
    QUALITY_CALLS["q"] += 1
    if Xb.max() > limit:
        raise StageFailedError(f"q cannot take values over {limit}.")
    quality = {"count": int(Xb.size), "min_scaled_jacobian": float(Xb.min()), "mean_scaled_jacobian": float(Xb.mean()),
               "inverted": 0}
    if distance_scale > 0:
        quality["hausdorff_rel"] = distance_scale * float(Xb.min())
    return RB(Xb=Xb * 2, metrics={"hex": quality})
