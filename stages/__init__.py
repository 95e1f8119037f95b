"""hexcube stages: plain functions from typed inputs and parameters to typed results.

Imports run one way: ``stages.mesh`` (shared geometry helpers) <- stage modules <- ``pipeline``.
"""
