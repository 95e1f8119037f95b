"""Shared geometry helpers (leaf package: numpy/scipy only, no stage or pipeline imports)."""
