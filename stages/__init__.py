"""hexcube stages: plain functions from typed inputs and parameters to typed results.

Imports run one way: ``stages.mesh`` (shared geometry helpers) <- stage modules <- ``pipeline``.
"""
import os

# One OpenBLAS thread unless the user says otherwise (set before numpy loads OpenBLAS). hexcube's BLAS
# calls are tiny batched 3x3 products, and OpenBLAS's idle workers spin: with a second busy process on a
# 2-core machine every run slowed down up to 5 x (two kitten postprocesses side by side took 320 s each
# with the default threads and 57 s with one), and the threaded reductions rounded differently from the
# single-threaded benchmark workers, so the same input gave another mesh there.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
