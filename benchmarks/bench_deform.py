"""Benchmark of stage deform on shared surfaces: model | tets | time | alignment before/after | inverted.

Usage (from the repository root)::

    .venv/bin/python benchmarks/bench_deform.py [--tets 50000] [--backend tetgen] [model ...]

Models are file stems in ../shared/data/surfaces (default: a few CAD and smooth ones). Each surface is
tetrahedralised with a target edge chosen so that the mesh has about ``--tets`` tets (the input
triangles bound the resolution from below with tetgen, so counts vary).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.io import load_input  # noqa: E402
from stages.deform import deform  # noqa: E402
from stages.mesh.simplices import signed_volume  # noqa: E402
from stages.tetrahedralize import tetrahedralize  # noqa: E402

SURFACES = ROOT.parent / "shared" / "data" / "surfaces"
DEFAULT_MODELS = ("cinolib_bunny", "hexme_s12o_cube_rounded_1", "cinolib_torus", "py3dviewer_kitten")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", default=list(DEFAULT_MODELS))
    parser.add_argument("--tets", type=int, default=50000, help="target tet count")
    parser.add_argument("--backend", default="tetgen", choices=("tetgen", "pytetwild"))
    parser.add_argument("--orient", default="auto", choices=("auto", "on", "off"))
    args = parser.parse_args(argv)
    header = (f"{'model':32s} | {'tets':>7s} | {'time s':>6s} | {'align before':>12s} | {'align after':>11s} | "
              f"{'<10° area':>9s} | {'its':>3s} | {'stop':>14s} | {'orient°':>7s} | inverted")
    print(header)
    print("-" * len(header))
    for model in args.models:
        inp = load_input(str(SURFACES / f"{model}.obj"))
        # a regular tet of edge e has volume e³/(6√2); tetgen's quality mesh has ~2.5x the ideal count
        edge = (6 * np.sqrt(2) * signed_volume(inp.V, inp.F) * 2.5 / args.tets) ** (1 / 3)
        tets = tetrahedralize(inp.V, inp.F, backend=args.backend, edge_length_abs=edge)
        start = time.perf_counter()
        result = deform(tets.X, tets.T, tets.F, orient=args.orient)
        elapsed = time.perf_counter() - start
        m = result.metrics
        print(f"{model:32s} | {len(tets.T):7d} | {elapsed:6.1f} | {m.alignment_error_before:12.4f} | "
              f"{m.alignment_error_after:11.4f} | {m.aligned_area_10deg:9.3f} | {m.iterations:3d} | "
              f"{m.stop_reason:>14s} | {m.orientation_angle_deg:7.2f} | {m.inverted_tets}", flush=True)


if __name__ == "__main__":
    main()
