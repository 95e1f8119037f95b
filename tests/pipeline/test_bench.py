"""Benchmark batches: two modes sharing cached stages, failure isolation, result files, a real dask cluster."""
import argparse
import csv
import json
import os
from dataclasses import dataclass

import numpy as np
import pytest

from pipeline import bench, registry
from pipeline.errors import ConfigError
from pipeline.files import write_obj
from stages.mesh import shapes
from stages.postprocess import HexQuality as Hex
from stages.mesh.errors import InvalidLabelingError, StageFailedError

VERSION = 1
CALLS = {"label": 0, "repair": 0, "post": 0}


@dataclass(frozen=True)
class Labeling:
    charts: int
    corners: int


@dataclass(frozen=True)
class LabelM:
    labeling: Labeling


@dataclass(frozen=True)
class RepairM:
    steps_inserted: int
    infeasible_axes_before: int
    infeasible_axes_after: int


@dataclass(frozen=True)
class PostM:
    hex: Hex


@dataclass(frozen=True)
class R:
    L: np.ndarray
    metrics: object


def toy_label(V, F):
    """Fails for a wide model (x extent > 2), like an unlabelable input."""
    CALLS["label"] += 1
    if np.ptp(V[:, 0]) > 2.0:
        raise InvalidLabelingError("L has 1 invalid chart (first: 0); the toy label refuses wide models.")
    return R(L=np.zeros(len(F), dtype=np.int8), metrics=LabelM(Labeling(6, 8)))


def toy_repair(V, L, *, enabled: bool = True, max_rounds: int = 4):
    """A tall model (z extent > 1.5) needs 2 steps; without repair its labels stay infeasible."""
    CALLS["repair"] += 1
    hard = np.ptp(V[:, 2]) > 1.5
    fixed = enabled and hard
    L2 = L + (1 if fixed else 0)
    return R(L=L2.astype(np.int8), metrics=RepairM(2 if fixed else 0, int(hard), int(hard and not fixed)))


def toy_post(V, L):
    CALLS["post"] += 1
    if np.ptp(V[:, 2]) > 1.5 and not L.any():
        raise StageFailedError("Xp is inverted: the labelling is infeasible along Z.")
    return R(L=L, metrics=PostM(Hex(int(len(V)), 0.25 + 0.1 * L.max(), 0.9, 0, 1, 0.003)))


def _toy_registry(monkeypatch, with_repair=True):
    stages = [registry.Stage("label", "test_bench", "toy_label", {"V": "input.V", "F": "input.F"})]
    if with_repair:
        stages.append(registry.Stage("repair", "test_bench", "toy_repair", {"V": "input.V", "L": "label.L"}))
    stages.append(registry.Stage("post", "test_bench", "toy_post",
                                 {"V": "input.V", "L": ("repair.L" if with_repair else "label.L")}))
    monkeypatch.setattr(registry, "ALL_STAGES", tuple(stages))
    monkeypatch.setattr(registry.Stage, "writer", lambda self: None)  # no real artifact writers
    for k in CALLS:
        CALLS[k] = 0


@pytest.fixture
def models(tmp_path):
    d = tmp_path / "models"
    d.mkdir()
    for name, size in [("easy", (1.0, 1.0, 1.0)), ("hard", (1.0, 1.0, 2.0)), ("wide", (3.0, 1.0, 1.0))]:
        V, F = shapes.box(size, edge=0.5)
        write_obj(d / f"{name}.obj", V, F)
    return d


def _by(res):
    return {(r["model"], r["mode"]): r for r in res.records}


def test_toy_bench_runs_both_modes_and_isolates_failures(monkeypatch, models, tmp_path):
    _toy_registry(monkeypatch)
    out = tmp_path / "bench"
    res = bench.run_bench([models], out=out, workers=0)
    assert res.modes == ("on", "off") and res.note == ""
    by = _by(res)
    assert by["easy", "on"]["success"] and by["easy", "off"]["success"] and by["hard", "on"]["success"]
    assert by["hard", "off"]["failed_stage"] == "post"
    assert by["hard", "off"]["failure"].startswith("StageFailedError: Xp is inverted")
    assert by["wide", "on"]["failed_stage"] == "label"
    assert by["wide", "on"]["failure"].startswith("InvalidLabelingError: L has 1 invalid chart")
    assert by["wide", "off"]["failed_stage"] == "label" and "shared stage" in by["wide", "off"]["failure"]
    # label runs once per model: repair_off starts from repair_on's (hard-linked) input and label folders
    assert CALLS == {"label": 3, "repair": 4, "post": 4}
    on, off = out / "easy" / "repair_on" / "01_label", out / "easy" / "repair_off" / "01_label"
    assert os.path.samefile(on / "result.npz", off / "result.npz")
    assert by["easy", "off"]["stages_cached"] == 2 and by["easy", "off"]["stages_computed"] == 2
    assert by["hard", "on"]["summary"]["repair.steps_inserted"] == 2
    assert all(r["peak_rss_mb"] > 0 for r in res.records if r["stages_computed"])
    assert (out / "hard" / "repair_off" / "report.html").is_file()

    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["model"], r["mode"]) for r in rows] == [(m, mode) for m in ("easy", "hard", "wide")
                                                       for mode in ("on", "off")]
    assert rows[2]["steps_inserted"] == "2" and rows[2]["hexes"] == "42" and rows[2]["min_sj"] == "0.35"
    assert {"t_input", "t_label", "t_repair", "t_post", "t_total", "peak_rss_mb"} <= set(rows[0])
    data = json.loads((out / "results.json").read_text())
    assert data["meta"]["modes"] == ["on", "off"] and len(data["runs"]) == 6
    md = (out / "RESULTS.md").read_text()
    assert data["meta"]["code"] == bench.code_version()  # None outside a git checkout
    assert data["meta"]["code"] is None or f"from code `{data['meta']['code']}`" in md
    for text in ["## Repair on", "## Repair off", "| model | #tets | #charts | #corners | #steps | #hex | min SJ",
                 "## With and without repair", "| meshed through the polycube | 2/3 (67 %) | 1/3 (33 %) |", "| meshed by the grid fallback | 0/3 | 0/3 |",
                 "**hard**: the polycube route succeeds only with repair on", "[easy](easy/repair_on/report.html)",
                 "![Min scaled Jacobian per model](min_sj.png)", "0.13 \u2013 0.27", "0.887",
                 "## Label repair", "| model | #tri | infeasible before | infeasible after | #steps |"]:
        assert text in md, text
    repair_rows = [ln for ln in md.split("## Label repair")[1].splitlines() if ln.startswith("| hard |")]
    assert len(repair_rows) == 1 and "| 1 | 0 | 2 |" in repair_rows[0]  # before, after, steps
    for png in ("min_sj.png", "success.png", "stage_times.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"

    again = _by(bench.run_bench([models], out=out, workers=0))     # rerun: finished runs come from the cache
    assert again["easy", "on"]["stages_computed"] == 0 and again["easy", "off"]["stages_computed"] == 0
    assert again["hard", "on"]["stages_computed"] == 0
    assert CALLS == {"label": 4, "repair": 4, "post": 5}            # only the failing stages are retried


def test_single_mode_without_a_repair_stage(monkeypatch, models, tmp_path):
    _toy_registry(monkeypatch, with_repair=False)
    res = bench.run_bench([models / "easy.obj"], out=tmp_path / "b", workers=0)
    assert res.modes == ("single",) and "no repair stage" in res.note
    assert res.records[0]["success"] and (tmp_path / "b" / "easy" / "run" / "summary.json").is_file()
    assert "no repair stage" in (tmp_path / "b" / "RESULTS.md").read_text()


def test_find_models(models, tmp_path):
    assert [n for n, _ in bench.find_models([models])] == ["easy", "hard", "wide"]
    other = tmp_path / "other"
    other.mkdir()
    write_obj(other / "easy.obj", *shapes.box((1.0, 1.0, 1.0), edge=0.5))
    names = [n for n, _ in bench.find_models([models / "easy.obj", other / "easy.obj"])]
    assert names == ["models_easy", "other_easy"]
    assert bench.find_models([]) == [("default", "builtin:default")]
    with pytest.raises(ConfigError, match="does not exist"):
        bench.find_models([tmp_path / "nope.obj"])
    with pytest.raises(ConfigError, match="holds no mesh files"):
        bench.find_models([_empty(tmp_path)])


def _empty(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    return d


def test_bench_subcommand_help():
    parser = argparse.ArgumentParser(prog="hexcube")
    bench.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["bench", "a.obj", "dir", "--workers", "3", "--scheduler", "tcp://h:8786",
                              "--set", "repair.max_rounds=2", "--out", "o"])
    assert args.models == ["a.obj", "dir"] and args.workers == 3 and args.set == ["repair.max_rounds=2"]
    text = parser._subparsers._group_actions[0].choices["bench"].format_help()
    for opt in ("--config", "--out", "--workers", "--scheduler", "--set", "MESH_OR_DIR"):
        assert opt in text


def test_real_pipeline_on_a_two_worker_local_cluster(tmp_path):
    """Real stages in dask worker processes: a broken model fails alone, a rerun is all cache hits."""
    d = tmp_path / "models"
    d.mkdir()
    V, F = shapes.box((1.0, 1.0, 1.0), edge=0.5)
    write_obj(d / "cube.obj", V, F)
    write_obj(d / "slab.obj", *shapes.box((1.0, 0.5, 0.5), edge=0.5))
    write_obj(d / "open.obj", V, F[:-2])                           # two triangles missing: not closed
    out = tmp_path / "bench"
    kw = dict(out=out, workers=2, stages_until="tetrahedralize", overrides=["tetrahedralize.backend=tetgen"])
    res = bench.run_bench([d], **kw)
    by = _by(res)
    assert res.modes == ("single",)
    assert by["open", "single"]["failed_stage"] == "input"
    assert by["open", "single"]["failure"].startswith("NonManifoldError: open.obj is not closed")
    assert by["cube", "single"]["success"] and by["slab", "single"]["success"]
    assert by["cube", "single"]["summary"]["tetrahedralize.n_tets"] > 0
    assert by["cube", "single"]["peak_rss_method"] == bench.PEAK_VMHWM
    for name in ("results.csv", "results.json", "RESULTS.md", "min_sj.png", "success.png", "stage_times.png"):
        assert (out / name).is_file(), name
    assert (out / "cube" / "run" / "report.html").is_file()
    again = _by(bench.run_bench([d], **kw))
    assert again["cube", "single"]["stages_cached"] == 2 and again["cube", "single"]["stages_computed"] == 0
    assert again["slab", "single"]["stages_computed"] == 0 and not again["open", "single"]["success"]


@dataclass(frozen=True)
class Grid:
    n_hex: int


def toy_grid(V):
    """Stand-in for the grid mesher: an 'L' the final stage accepts."""
    return R(L=np.ones(len(V), dtype=np.int8), metrics=Grid(int(len(V))))


FINAL_FAILS = {"on": False}


def toy_final(V, L):
    if FINAL_FAILS["on"] and L.max() == 1:
        raise StageFailedError("the grid mesh of the toy is inverted.")
    return R(L=L, metrics=PostM(Hex(int(len(V)), 0.2 + 0.1 * L.max(), 0.8, 0, 2, 0.01)))


def _toy_fallback_registry(monkeypatch):
    _toy_registry(monkeypatch)
    final = registry.Stage("final", "test_bench", "toy_final", {"V": "input.V", "L": "post.L"})
    monkeypatch.setattr(registry, "ALL_STAGES", registry.ALL_STAGES + (final,))
    monkeypatch.setattr(registry, "FALLBACK", registry.Stage("grid", "test_bench", "toy_grid", {"V": "input.V"}))
    monkeypatch.setattr(registry, "FALLBACK_REPLACES", ("post",))


def test_runs_that_fall_back_are_reported_as_such(monkeypatch, models, tmp_path):
    """The hard model without repair fails at 'post'; the grid stand-in meshes it, and the tables keep
    it apart from the runs that went through the polycube."""
    _toy_fallback_registry(monkeypatch)
    out = tmp_path / "bench"
    res = bench.run_bench([models], out=out, workers=0)
    by = _by(res)
    hard_off = by["hard", "off"]
    assert hard_off["success"] and hard_off["summary"]["fallback.stage"] == "post"
    assert "fallback.stage" not in by["hard", "on"]["summary"]
    md = (out / "RESULTS.md").read_text()
    assert "grid fallback (post failed)" in md
    assert "| meshed through the polycube | 2/3 (67 %) | 1/3 (33 %) |" in md
    assert "| meshed by the grid fallback | 0/3 | 1/3 |" in md
    assert "**hard**: the polycube route succeeds only with repair on (repair off: `post` failed" in md


def test_a_run_that_falls_back_and_then_fails_keeps_both_in_its_summary(monkeypatch, models, tmp_path):
    _toy_fallback_registry(monkeypatch)
    monkeypatch.setitem(FINAL_FAILS, "on", True)
    res = bench.run_bench([models], out=tmp_path / "bench", workers=0)
    hard_off = _by(res)["hard", "off"]
    assert not hard_off["success"] and hard_off["failed_stage"] == "final"
    summary = json.loads((tmp_path / "bench" / "hard" / "repair_off" / "summary.json").read_text())
    assert summary["fallback.stage"] == "post" and "Xp is inverted" in summary["fallback.error"]
    page = (tmp_path / "bench" / "hard" / "repair_off" / "report.html").read_text()
    assert "Failed at final (grid fallback)" in page


def test_a_run_served_from_the_cache_reports_the_peak_of_the_run_that_computed_it(tmp_path):
    run = tmp_path / "model" / "repair_on"
    run.mkdir(parents=True)
    assert bench._remembered_peak(run, (140.0, "VmHWM"), computed=False)[0] is None  # nothing known yet
    assert bench._remembered_peak(run, (612.5, "VmHWM"), computed=True) == (612.5, "VmHWM")
    peak, method = bench._remembered_peak(run, (140.0, "VmHWM"), computed=False)
    assert peak == 612.5 and "of the run that computed it" in method
    # the table names the method once and says what the remembered figures are
    from pipeline import bench_results

    rows = [{"model": m, "mode": "on", "success": True, "peak_rss_method": how}
            for m, how in (("a", "VmHWM"), ("b", method))]
    md = bench_results.results_markdown(rows, {"modes": ["on"]}, {})
    assert ("Peak memory: VmHWM; a run whose stages all came from the cache shows the peak of the run that "
            "computed them.") in md


def test_a_run_on_a_finer_tet_mesh_or_grid_says_so_in_the_results_table():
    from pipeline import bench_results

    rec = {"model": "m", "mode": "on", "success": True, "failed_stage": None, "failure": None,
           "summary": {"pipeline.tet_refinements": 1, "hex.count": 10}}
    row = bench_results.flat_row(rec)
    assert row["tet_refinements"] == 1
    md = bench_results.results_markdown([row], {"modes": ["on"]}, {})
    assert "| ok, on a finer tet mesh |" in md
    rec["summary"]["finer_grid.kept"] = "finer"  # and a grid mesh made again finer for the targets
    md = bench_results.results_markdown([bench_results.flat_row(rec)], {"modes": ["on"]}, {})
    assert "| ok, on a finer tet mesh, on a finer grid for the targets |" in md
    rec["summary"] = {"pipeline.tet_refinements": 1, "finer_tets.kept": "finer", "hex.count": 10}
    md = bench_results.results_markdown([bench_results.flat_row(rec)], {"modes": ["on"]}, {})
    assert "| ok, on a finer tet mesh for the targets |" in md
    rec["summary"] = {"finer_tets.kept": "coarser", "hex.count": 10}  # tried, the first attempt kept
    md = bench_results.results_markdown([bench_results.flat_row(rec)], {"modes": ["on"]}, {})
    assert "| ok (a finer tet mesh did worse) |" in md


def test_a_worst_hex_on_a_sharp_input_edge_is_noted_in_the_results_table():
    from pipeline import bench_results

    rec = {"model": "m", "mode": "on", "success": True, "failed_stage": None, "failure": None,
           "summary": {"hex.count": 10, "postprocess.worst_hex_edge_deg": 38.4}}
    row = bench_results.flat_row(rec)
    assert row["worst_hex_edge_deg"] == 38.4
    md = bench_results.results_markdown([row], {"modes": ["on"]}, {})
    assert "| ok; worst hex on a 38\u00b0 input edge (at most 0.62, 0.33 padded) |" in md
    rec["summary"]["postprocess.worst_hex_edge_deg"] = 89.5  # a (tessellated) right angle bounds nothing
    md = bench_results.results_markdown([bench_results.flat_row(rec)], {"modes": ["on"]}, {})
    assert "| ok |" in md


def test_sharing_the_tet_mesh_shares_its_refinement_record(tmp_path):
    from pipeline import runner

    src, dst = tmp_path / "on", tmp_path / "off"
    src.mkdir()
    (src / runner.TET_REFINEMENT_FILE).write_text('{"pipeline.tet_refinements": 1}')
    bench.share_stages(src, dst, ["tetrahedralize", "deform"])
    assert (dst / runner.TET_REFINEMENT_FILE).read_text().count("tet_refinements") == 1
    (src / runner.TET_REFINEMENT_FILE).unlink()
    bench.share_stages(src, dst, ["tetrahedralize"])
    assert not (dst / runner.TET_REFINEMENT_FILE).exists()


def test_a_grid_mesh_kept_over_a_poorer_polycube_mesh_is_told_apart_from_a_fallback():
    from pipeline import bench_results

    def record(model, mode, **summary):
        return {"model": model, "mode": mode, "success": True, "failed_stage": None, "failure": None,
                "summary": {"hex.min_scaled_jacobian": 0.5, "hex.mean_scaled_jacobian": 0.9, "hex.inverted": 0,
                            "time.post": 1.0, **summary}}

    beaten = {"fallback.stage": "postprocess", "fallback.type": "GridMeshBetter", "contest.kept": "grid",
              "contest.runner_up.hex.min_scaled_jacobian": 0.071}
    records = [record("kitten", "on", **beaten), record("kitten", "off", **beaten),
               record("ring", "on", **{"contest.kept": "polycube", "contest.runner_up.hex.min_scaled_jacobian": 0.14}),
               record("ring", "off", **{"fallback.stage": "polycube", "fallback.type": "StageFailedError"})]
    rows = [bench_results.flat_row(r) for r in records]
    md = bench_results.results_markdown(rows, {"modes": ["on", "off"]}, {})
    assert "| grid mesh, better than the polycube mesh (min SJ 0.071) |" in md
    assert "| ok, better than the grid mesh (min SJ 0.140) |" in md and "grid fallback (polycube failed)" in md
    assert "| meshed through the polycube | 1/2 (50 %) | 0/2 (0 %) |" in md
    assert "| grid mesh kept over a poorer polycube mesh | 1/2 | 1/2 |" in md
    assert "| meshed by the grid fallback | 0/2 | 1/2 |" in md
    # the kitten's polycube route worked in both modes: repair changed the outcome of the ring only
    assert "**ring**: the polycube route succeeds only with repair on" in md and "**kitten**" not in md


def test_an_outcome_that_differs_by_mode_where_the_repair_left_the_labels_is_not_put_on_the_repair():
    from pipeline import bench_results

    def record(model, mode, **summary):
        return {"model": model, "mode": mode, "success": True, "failed_stage": None, "failure": None,
                "summary": {"hex.min_scaled_jacobian": 0.5, "hex.mean_scaled_jacobian": 0.9, "hex.inverted": 0,
                            "repair.steps_inserted": 0, "repair.triangles_relabeled": 0, **summary}}

    failed = {"fallback.stage": "polycube", "fallback.type": "UntangleError"}
    records = [record("reverted", "on", **failed, **{"repair.reverted": True, "repair.triangles_relabeled": 40}),
               record("reverted", "off"),
               record("untouched", "on", **failed), record("untouched", "off"),
               record("stepped", "on", **{"repair.steps_inserted": 2, "repair.triangles_relabeled": 37}),
               record("stepped", "off", **failed)]
    md = bench_results.results_markdown([bench_results.flat_row(r) for r in records], {"modes": ["on", "off"]}, {})
    repair, noise = md.split("Models where repair changes the outcome:")[1].split("Models whose outcome differs")
    assert "**stepped**: the polycube route succeeds only with repair on" in repair
    assert "reverted" not in repair and "untouched" not in repair
    assert "**reverted**: the polycube route succeeds only with repair off" in noise
    assert "**untouched**: the polycube route succeeds only with repair off" in noise
