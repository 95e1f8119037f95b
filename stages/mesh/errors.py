"""Exception types of hexcube (one place; the CLI maps them to exit codes).

Messages follow ``<name> <what is wrong>: <count and first offenders>. <what to do>``.
"""
from __future__ import annotations

import reprlib

_short = reprlib.Repr()
_short.maxlist = 5
_short.maxother = 60


def first(items) -> str:
    """Short, bounded representation of offending items for error messages."""
    try:
        items = list(items)
    except TypeError:
        return _short.repr(items)
    return _short.repr([x.tolist() if hasattr(x, "tolist") else x for x in items[:5]] + (["..."] if len(items) > 5 else []))


class HexcubeError(Exception):
    """Base class of every error hexcube raises on purpose."""


class InvalidMeshError(HexcubeError, ValueError):
    """The input mesh violates a structural or topological precondition."""


class ReadError(InvalidMeshError):
    """A mesh file is missing, empty or unreadable."""


class NonManifoldError(InvalidMeshError):
    """Open boundary, non-manifold edge or vertex."""


class OrientationError(InvalidMeshError):
    """Inconsistent or inverted orientation."""


class DegenerateError(InvalidMeshError):
    """Degenerate or duplicate elements, non-finite coordinates, zero volume."""


class InvertedElementError(InvalidMeshError):
    """Elements with non-positive volume where positive ones are required."""


class InvalidLabelingError(HexcubeError, ValueError):
    """A labeling has the wrong shape or values, or is not a valid polycube labeling."""


class StageFailedError(HexcubeError, RuntimeError):
    """An algorithm could not produce a result that the next stage can use."""


class RepairInfeasibleError(StageFailedError):
    """The label repair could not make every axis feasible."""

    def __init__(self, message: str, *, axes=(), witness_faces=()):
        super().__init__(message)
        self.axes = list(axes)
        self.witness_faces = list(witness_faces)


class UntangleError(StageFailedError):
    """Inverted elements remain after untangling."""


class QuantizationError(StageFailedError):
    """No integer polycube layout could be found."""
