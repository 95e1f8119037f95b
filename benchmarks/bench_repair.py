"""Timings of the repair stage: valid and infeasible labellings, ~20k triangles.

Run: .venv/bin/python benchmarks/bench_repair.py [surface.obj ...]
Closest-axis labels on the input geometry, X = Y (no deformation), one run each (timings vary with load:
the process CPU time is printed next to the wall time; HiGHS runs single-threaded here). ``flipped``: faces
of the fast polycube of the result that are folded or degenerate (input -> result, and per X, Y, Z
coordinate of the result); a result that stays infeasible is printed, not raised.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stages.mesh import labels, shapes  # noqa: E402
from stages.mesh.errors import RepairInfeasibleError  # noqa: E402
from stages.mesh.simplices import face_normals  # noqa: E402
from stages.repair import repair  # noqa: E402

SURFACES = ROOT.parent / "shared" / "data" / "surfaces"


def load_obj(path):
    import trimesh

    m = trimesh.load(path, force="mesh", process=True)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int32)


def bench(name, V, F, **kw):
    L = labels.closest(face_normals(V, F)[0])
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        r = repair(V, F, L, V, raise_infeasible=False, **kw)
        m = r.metrics
        status = (f"before {m.infeasible_axes_before} after {m.infeasible_axes_after} steps {m.steps_inserted} "
                  f"rounds {m.rounds} lp {m.lp_s:.2f}s valid {m.labeling.valid} converged {m.converged} "
                  f"flipped {m.quick_polycube_flipped_before} -> {m.quick_polycube_flipped} "
                  f"{m.quick_polycube_flipped_axes}")
    except RepairInfeasibleError as exc:
        status = f"RepairInfeasibleError axes {exc.axes}"
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"{name:32s} {len(F):7d} tris  {wall:7.2f} s  (cpu {cpu:6.2f} s)  {status}", flush=True)


def main(paths):
    bench("box (valid, fine)", *shapes.box((2.0, 1.0, 0.6), edge=0.022))
    bench("square_ring (1 step)", *shapes.square_ring(edge=0.05))
    bench("screw 2 turns", *shapes.screw(turns=2, edge=0.06))
    for p in paths or [SURFACES / "mambo_B0.obj", SURFACES / "py3dviewer_kitten.obj"]:
        if Path(p).exists():
            bench(Path(p).name, *load_obj(p))


if __name__ == "__main__":
    main(sys.argv[1:])
