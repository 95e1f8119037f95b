"""Artifacts of the grid fallback mesher: ``hex_raw.vtu`` with the per-hex 8-corner scaled Jacobian."""
from pipeline.artifacts.mapback import write  # same raw hex mesh file as mapback's

__all__ = ["write"]
