"""End-to-end runs of the whole pipeline (the `make run` path and real models).

CI runs the built-in model and one small shared model; set HEXCUBE_E2E_MODELS=all (or a
comma-separated list of model stems) to run more of ../shared/data/surfaces.
"""
import json
import os

import pytest

from pipeline import cli, registry

SMALL_SHARED_MODEL = "hexme_s09o_bridge"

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
    assert s["hex.hausdorff_rel"] < 0.02
