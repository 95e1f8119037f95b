"""End-to-end runs of the whole pipeline (the `make run` path and real models).

CI runs the built-in model and one small shared model; set HEXCUBE_E2E_MODELS=all (or a
comma-separated list of model stems) to run more of ../shared/data/surfaces.
"""
import json
import os
import re

import pytest

from pipeline import cli, registry

SMALL_SHARED_MODEL = "hexme_s09o_bridge"
#: models of the "all" list that may mesh through the grid fallback: n10's polycube fails (RESULTS.md), the
#: kitten's on some pytetwild meshes; the grid mesh rounds n10's blade-like edge (Hausdorff 6.5 %)
FALLS_BACK = {"hexme_n10o_qtorus_cyl", "py3dviewer_kitten"}

pytestmark = pytest.mark.slow


def _summary(out):
    return json.loads((out / "summary.json").read_text())


def _require_full_pipeline():
    if registry.names()[-1] != "postprocess":
        pytest.fail(f"the pipeline is incomplete: built stages are {registry.names()}")


def test_builtin_model_meshes_and_second_run_is_all_cache(tmp_path, capsys):
    _require_full_pipeline()
    out = tmp_path / "default"
    assert cli.main(["run", "--out", str(out), "-q"]) == 0
    s = _summary(out)
    assert s["hex.count"] > 100
    assert s["hex.inverted"] == 0
    assert s["hex.min_scaled_jacobian"] > 0.3
    assert s["hex.hausdorff_rel"] < 0.01
    assert (out / f"{len(registry.names()):02d}_postprocess" / "hex.mesh").is_file()
    capsys.readouterr()
    assert cli.main(["run", "--out", str(out), "-q"]) == 0
    err = capsys.readouterr().err
    n = len(registry.names()) + 1
    assert f"{n}/{n} stages from cache" in " ".join(err.split())


def test_a_run_that_misses_a_target_is_tried_again_from_finer_tets(tmp_path, capsys):
    """The built-in model against a min SJ target no mesh of it meets: the whole pipeline runs once more
    from finer tets into other_tets, the attempt nearer the target is kept, and a rerun computes
    nothing."""
    _require_full_pipeline()
    out = tmp_path / "default"
    args = ["run", "--out", str(out), "-q", "--set", "pipeline.contest_min_sj=1", "--set",
            "pipeline.compare_grid_below=0"]  # the polycube mesh alone, on each tet mesh
    assert cli.main(args) == 0
    s = _summary(out)
    assert s["finer_tets.kept"] in ("finer", "coarser") and s["hex.inverted"] == 0
    assert "contest_min_sj = 1" in s["finer_tets.reason"] and (out / "other_tets" / "summary.json").is_file()
    other = _summary(out / "other_tets")
    kept_tets, other_tets = s["tetrahedralize.n_tets"], other["tetrahedralize.n_tets"]
    assert (kept_tets > other_tets) == (s["finer_tets.kept"] == "finer")  # the finer tets: more of them
    assert s["finer_tets.other.hex.min_scaled_jacobian"] == other["hex.min_scaled_jacobian"]
    assert s["hex.min_scaled_jacobian"] >= other["hex.min_scaled_jacobian"]  # what the score compares here
    assert (out / f"{len(registry.names()):02d}_postprocess" / "hex.vtu").is_file()
    capsys.readouterr()
    assert cli.main(args) == 0 and _summary(out)["hex.min_scaled_jacobian"] == s["hex.min_scaled_jacobian"]
    cached = re.search(r"(\d+)/(\d+) stages from cache", " ".join(capsys.readouterr().err.split()))
    assert cached and cached.group(1) == cached.group(2) and int(cached.group(1)) > len(registry.names())


def test_a_polycube_mesh_below_the_quality_floor_gives_way_to_the_grid_mesh(tmp_path):
    """The built-in model's polycube mesh against a floor just above its own min SJ (which varies with
    the machine's tet mesh, 0.97 to 0.995): the grid mesher meshes it instead, and the summary says
    why; with the floor back at 0 the polycube mesh comes back."""
    _require_full_pipeline()
    out = tmp_path / "default"
    assert cli.main(["run", "--out", str(out), "-q", "--set", "pipeline.min_polycube_sj=0"]) == 0
    s = _summary(out)
    assert "fallback.used" not in s and s["hex.min_scaled_jacobian"] > 0.9
    floor = min(1.0, round(s["hex.min_scaled_jacobian"] + 1e-3, 3))
    assert s["hex.min_scaled_jacobian"] < floor, "a polycube mesh of perfect cubes leaves no floor to break"
    assert cli.main(["run", "--out", str(out), "-q", "--set", f"pipeline.min_polycube_sj={floor}"]) == 0
    s = _summary(out)
    assert s["fallback.stage"] == "postprocess" and s["fallback.type"] == "LowQualityError"
    assert f"below pipeline.min_polycube_sj = {floor:g}" in s["fallback.error"]
    assert s["hex.inverted"] == 0 and s["gridmesh.n_hex"] > 0 and (out / "07_gridmesh").is_dir()
    # a distance target this grid mesh misses, the scaled Jacobian ones met: a finer grid mesh is made too
    tight = [f"pipeline.min_polycube_sj={floor}", f"pipeline.contest_hausdorff={0.5 * s['hex.hausdorff_rel']}",
             "pipeline.contest_min_sj=0.01", "pipeline.contest_mean_sj=0.01",
             "pipeline.tet_target_refinement=false"]  # the finer grid alone, not finer tets too
    assert cli.main(["run", "--out", str(out), "-q"] + [a for t in tight for a in ("--set", t)]) == 0
    finer = _summary(out)
    assert finer["finer_grid.kept"] in ("finer", "coarser") and finer["hex.inverted"] == 0
    assert finer["finer_grid.other.hex.count"] > 0 and (out / "08_postprocess_other_grid" / "hex.vtu").is_file()
    sizes = sorted(json.loads((out / f / "metrics.json").read_text())["gridmesh.size"]
                   for f in ("07_gridmesh", "07_gridmesh_other_grid"))
    assert sizes[0] == pytest.approx(finer["finer_grid.cell_factor"] * sizes[1])
    assert finer["finer_grid.cell_factor"] == registry.GRID_TARGET_REFINEMENT_MIN  # twice the distance: the finest
    assert cli.main(["run", "--out", str(out), "-q", "--set", "pipeline.min_polycube_sj=0"]) == 0
    assert "fallback.used" not in _summary(out)


def _models():
    wanted = os.environ.get("HEXCUBE_E2E_MODELS", SMALL_SHARED_MODEL)
    return wanted


@pytest.mark.parametrize("model", _models().split(",") if _models() != "all" else [
    "cinolib_3holes", "cinolib_torus", "hexme_i01o_m1", "hexme_s09o_bridge", "hexme_s16o_torus",
    "hexme_n10o_qtorus_cyl", "mambo_B0", "py3dviewer_kitten",
])
def test_shared_model_goes_to_hexes(model, surfaces_dir, tmp_path):
    _require_full_pipeline()
    path = surfaces_dir / f"{model}.obj"
    out = tmp_path / model
    code = cli.main(["run", "--input", str(path), "--out", str(out), "-q"])
    s = _summary(out)
    assert code == 0, s.get("failed.error")
    assert s["hex.inverted"] == 0
    assert s["hex.count"] > 0
    if "fallback.used" in s:
        assert model in FALLS_BACK, s.get("fallback.error")
        assert s["hex.hausdorff_rel"] < 0.08
    else:
        assert s["hex.hausdorff_rel"] < 0.02


def test_unrealisable_ring_falls_back_to_the_grid_mesher_or_stops_clearly(tmp_path):
    """The ring whose top descends all the way round (T3), with the repair off: the polycube cannot be
    realised, on its tets nor on the finer ones of the retry; by default the grid mesher meshes it
    instead (and the summary says why), and with ``pipeline.fallback = "none"`` the run stops at
    polycube with a non-zero exit code."""
    from pipeline.files import write_obj
    from stages.mesh import shapes

    _require_full_pipeline()
    src = tmp_path / "ring.obj"
    write_obj(src, *shapes.square_ring(edge=0.15))
    out = tmp_path / "ring"
    args = ["run", "--input", str(src), "--out", str(out), "-q", "--set", "repair.enabled=false",
            "--set", "polycube.max_untangle_rounds=10", "--set", "polycube.untangle_iterations=100"]
    assert cli.main(args) == 0
    s = _summary(out)
    assert s["fallback.stage"] == "polycube" and "inverted tets" in s["fallback.error"]
    assert s["hex.inverted"] == 0 and s["hex.count"] > 100 and s["hex.hausdorff_rel"] < 0.03
    assert (out / "07_gridmesh" / "metrics.json").is_file() and not (out / "05_polycube").exists()
    assert s["pipeline.tet_refinements"] == 1 and s["pipeline.refined_after"].startswith("polycube: ")
    memo = json.loads((out / "tet_refinement.json").read_text())
    assert 0.5 <= s["pipeline.tet_edge_factor"] <= 0.8  # as fine as 60 000 tets allow
    assert memo["params"]["edge_length_rel"] == pytest.approx(s["pipeline.tet_edge_factor"])
    assert cli.main(args + ["--set", "pipeline.fallback=none", "--set", "pipeline.tet_refinements=0"]) != 0
    s = _summary(out)
    assert s["failed.stage"] == "polycube" and "fallback.stage" not in s


@pytest.mark.parametrize("user_value, expected", [(None, "1"), ("2", "2")])
def test_one_blas_thread_unless_the_user_sets_it(user_value, expected):
    # spinning OpenBLAS workers slowed two runs side by side down 5 x; the default must be in place
    # before numpy loads, which is why it is set by the package, in a fresh interpreter
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if user_value is not None:
        env["OPENBLAS_NUM_THREADS"] = user_value
    code = "import os, pipeline.cli, numpy; print(os.environ['OPENBLAS_NUM_THREADS'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == expected
