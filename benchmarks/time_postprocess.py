"""Wall time of the postprocess stage alone on the raw hex mesh of a finished run.

    .venv/bin/python benchmarks/time_postprocess.py runs/bench/hexme_n05o_box_min_pcyls/repair_on

Reads the run's input surface (00_input) and raw mesh (07_mapback, or 07_gridmesh for a grid run), runs
``stages.postprocess.postprocess`` with its defaults and prints the time and the kept mesh's quality.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import trimesh

import stages.postprocess as pp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder (with 00_input and 07_mapback or 07_gridmesh)")
    args = parser.parse_args()
    raw_dir = next(d for d in (args.run / "07_mapback", args.run / "07_gridmesh") if d.is_dir())
    raw = np.load(raw_dir / "result.npz")
    surface = trimesh.load(args.run / "00_input" / "input.obj", process=False)
    X, F = np.asarray(surface.vertices, dtype=np.float64), np.asarray(surface.faces, dtype=np.int32)
    start = time.perf_counter()
    result = pp.postprocess(raw["P"], raw["H"], X, F)
    q = result.metrics.hex
    print(f"{args.run}: postprocess {time.perf_counter() - start:.1f} s, "
          f"{result.metrics.padding_layer} layer, {q.count} hexes, min SJ {q.min_scaled_jacobian:.4f}, "
          f"mean {q.mean_scaled_jacobian:.4f}")


if __name__ == "__main__":
    main()
