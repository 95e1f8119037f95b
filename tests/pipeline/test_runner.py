"""Runner + cache behaviour on toy stages: reuse, invalidation, corruption, interruption, --only."""
import numpy as np
import pytest

import toy_stages
from pipeline import cache, config, registry, runner
from pipeline.errors import CacheWarning, ConfigError
from pipeline.files import write_obj
from stages.mesh import shapes


@pytest.fixture
def toy(monkeypatch, tmp_path):
    monkeypatch.setattr(registry, "ALL_STAGES", (
        registry.Stage("a", "toy_stages", "stage_a", {"V": "input.V", "F": "input.F"}, {"scale": (0.0, 10.0)}),
        registry.Stage("b", "toy_stages", "stage_b", {"Xa": "a.Xa"}),
        registry.Stage("c", "toy_stages", "stage_c", {"Xb": "b.Xb"}),
    ))
    for k in toy_stages.CALLS:
        toy_stages.CALLS[k] = 0
    V, F = shapes.box((1.0, 1.0, 1.0), edge=0.5)
    src = tmp_path / "cube.obj"
    write_obj(src, V, F)
    return src, tmp_path / "run"


def _run(src, out, overrides=(), **kw):
    return runner.run(str(src), out, config.load(None, overrides), **kw)


def statuses(result):
    return {r.name: r.status for r in result.rows}


def test_second_run_reuses_every_stage(toy):
    src, out = toy
    first = _run(src, out)
    assert statuses(first) == {"input": "computed", "a": "computed", "b": "computed", "c": "computed"}
    second = _run(src, out)
    assert statuses(second) == {"input": "cached", "a": "cached", "b": "cached", "c": "cached"}
    assert toy_stages.CALLS == {"a": 1, "b": 1, "c": 1}
    assert (out / "02_b" / "metrics.json").is_file() and (out / "summary.json").is_file()


def test_parameter_change_reruns_that_stage_and_later_ones(toy):
    src, out = toy
    _run(src, out)
    res = _run(src, out, ["b.offset=1.5"])
    assert statuses(res) == {"input": "cached", "a": "cached", "b": "computed", "c": "computed"}
    assert toy_stages.CALLS == {"a": 1, "b": 2, "c": 2}


def test_version_change_invalidates(toy, monkeypatch):
    src, out = toy
    _run(src, out)
    monkeypatch.setattr(toy_stages, "VERSION", 2)  # every toy stage shares the module VERSION
    res = _run(src, out)
    assert statuses(res)["a"] == "computed"


@pytest.mark.parametrize("damage", ["corrupt", "truncate", "delete"])
def test_damaged_artifact_is_detected_and_recomputed(toy, damage):
    src, out = toy
    _run(src, out)
    npz = out / "02_b" / "result.npz"
    if damage == "corrupt":
        data = bytearray(npz.read_bytes())
        data[len(data) // 2] ^= 0xFF
        npz.write_bytes(bytes(data))
    elif damage == "truncate":
        npz.write_bytes(npz.read_bytes()[:100])
    else:
        npz.unlink()
    with pytest.warns(CacheWarning, match="does not match its manifest"):
        res = _run(src, out)
    assert statuses(res)["b"] == "recomputed (corrupt)"
    assert statuses(res)["c"] == "cached"  # b's recomputed output is identical, so c is still valid
    assert np.array_equal(cache.load_arrays(out / "02_b")["Xb"], cache.load_arrays(out / "01_a")["Xa"])


def test_interrupted_run_resumes_from_last_complete_stage(toy):
    src, out = toy
    with pytest.raises(KeyboardInterrupt):
        _run(src, out, ["c.interrupt=true"])
    assert not (out / "03_c").exists()
    assert not [p for p in out.iterdir() if p.name.startswith(".")], "temporary folders left behind"
    res = _run(src, out)
    assert statuses(res) == {"input": "cached", "a": "cached", "b": "cached", "c": "computed"}
    assert toy_stages.CALLS["a"] == 1


def test_only_reruns_one_stage_and_needs_its_inputs(toy):
    src, out = toy
    with pytest.raises(ConfigError, match="run it first"):
        _run(src, out, only="b")
    _run(src, out, until="b")
    assert not (out / "03_c").exists()
    res = _run(src, out, only="b", force=True)
    assert [r.name for r in res.rows] == ["input", "a", "b"]
    assert statuses(res)["b"] == "computed" and toy_stages.CALLS["b"] == 2


def test_status_reports_fresh_stale_missing(toy):
    src, out = toy
    _run(src, out, until="b")
    st = {n: s for n, s, _ in runner.status(out, config.load(None))}
    assert st == {"input": "fresh", "a": "fresh", "b": "fresh", "c": "missing"}
    st = {n: s for n, s, _ in runner.status(out, config.load(None, ["a.scale=2.0"]))}
    assert st["a"] == "stale" and st["b"] == "stale"


def test_cached_arrays_are_read_only(toy):
    src, out = toy
    _run(src, out)
    a = cache.load_arrays(out / "01_a")["Xa"]
    with pytest.raises(ValueError):
        a[0, 0] = 1.0


def test_stage_failure_is_recorded_in_summary(toy, monkeypatch):
    import json

    from stages.mesh.errors import StageFailedError

    def broken(Xb, *, interrupt: bool = False):
        raise StageFailedError("c cannot work on this input")

    src, out = toy
    monkeypatch.setattr(toy_stages, "stage_c", broken)
    with pytest.raises(StageFailedError):
        _run(src, out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed.stage"] == "c" and "cannot work" in summary["failed.error"]
    assert "b.value" in summary and not (out / "03_c").exists()


# ---------------------------------------------------------------- the grid fallback (toy: g stands in for b)

@pytest.fixture
def toy_fallback(toy, monkeypatch):
    monkeypatch.setattr(registry, "FALLBACK", registry.Stage("g", "toy_stages", "stage_g", {"V": "input.V"}))
    monkeypatch.setattr(registry, "FALLBACK_REPLACES", ("b",))
    toy_stages.FALLBACK_CALLS["g"] = 0
    return toy


def test_failing_stage_falls_back_and_the_run_goes_on(toy_fallback):
    import json

    from pipeline import io as pipeline_io

    src, out = toy_fallback
    res = _run(src, out, ["b.fail=true"])
    assert statuses(res) == {"input": "computed", "a": "computed", "b": "failed", "g": "computed", "c": "computed"}
    assert (out / "02_g" / "metrics.json").is_file() and not (out / "02_b").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fallback.stage"] == "b" and summary["fallback.type"] == "StageFailedError"
    assert "b cannot do it" in summary["fallback.error"] and "failed.stage" not in summary
    V = pipeline_io.load_input(str(src)).V
    assert np.allclose(cache.load_arrays(out / "03_c")["Xb"], 2 * (V + 0.5))  # c ran on g's output
    assert "grid fallback" in (out / "report.html").read_text()
    # a plain rerun knows that b fails on these inputs and does not call it again
    rerun = _run(src, out, ["b.fail=true"])
    assert statuses(rerun) == {"input": "cached", "a": "cached", "b": "failed (cached)", "g": "cached", "c": "cached"}
    assert toy_stages.CALLS["b"] == 1
    assert json.loads((out / "summary.json").read_text())["fallback.error"] == summary["fallback.error"]
    # a rerun of the last stage alone takes g from the cache; the status follows the fallback chain
    again = _run(src, out, ["b.fail=true", "c.interrupt=false"], only="c", force=True)
    assert statuses(again) == {"input": "cached", "a": "cached", "g": "cached", "c": "computed"}
    assert toy_stages.FALLBACK_CALLS["g"] == 1
    assert [name for name, _, _ in runner.status(out, config.load(None, ["b.fail=true"]))] == ["input", "a", "g", "c"]
    # once b succeeds the run takes the normal route again; the leftover g folder is not part of it
    normal = _run(src, out)
    assert statuses(normal) == {"input": "cached", "a": "cached", "b": "computed", "c": "computed"}
    page = (out / "report.html").read_text()
    assert "grid fallback" not in page and "Success" in page
    assert "fallback.used" not in json.loads((out / "summary.json").read_text())


def test_a_stage_that_fails_on_the_grid_mesh_gets_a_finer_one(toy_fallback, monkeypatch):
    import json

    from pipeline import io as pipeline_io
    from stages.mesh.errors import StageFailedError

    # the toy "grid size" is g's shift: c fails on shift 0.5 and takes the refined shift 0.25
    monkeypatch.setattr(registry, "refine_fallback", lambda params, metrics: dict(params, shift=0.5 * metrics["g.value"]))
    monkeypatch.setattr(registry, "REFINED_PARAMS", ("shift",))
    src, out = toy_fallback
    V = pipeline_io.load_input(str(src)).V
    overrides = ["b.fail=true", f"c.limit={V.max() + 0.3}"]
    res = _run(src, out, overrides)
    assert [(r.name, r.status) for r in res.rows] == [
        ("input", "computed"), ("a", "computed"), ("b", "failed"), ("c", "failed"), ("g", "computed"),
        ("c", "computed")]
    assert np.allclose(cache.load_arrays(out / "03_c")["Xb"], 2 * (V + 0.25))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fallback.grid_refinements"] == 1 and "c cannot take values" in summary["fallback.refined_after"]
    assert summary["g.value"] == 0.25 and "failed.stage" not in summary
    assert summary["time.c"] == pytest.approx(sum(r.wall_s for r in res.rows if r.name == "c"))  # both runs of c
    assert "refined 1 time(s)" in (out / "report.html").read_text()
    # a rerun knows that c fails on the coarse mesh: only the cheap grid mesher runs again
    calls = toy_stages.CALLS["c"]
    rerun = _run(src, out, overrides)
    assert [(r.name, r.status) for r in rerun.rows][3:] == [("c", "failed (cached)"), ("g", "computed"), ("c", "cached")]
    assert toy_stages.CALLS["c"] == calls
    # a rerun of the last stage alone takes the refined mesh from the cache
    again = _run(src, out, overrides, only="c", force=True)
    assert [(r.name, r.status) for r in again.rows] == [("input", "cached"), ("a", "cached"), ("g", "cached"),
                                                         ("c", "computed")]
    assert np.allclose(cache.load_arrays(out / "03_c")["Xb"], 2 * (V + 0.25))
    assert [state for _, state, _ in runner.status(out, config.load(None, overrides))] == ["fresh"] * 4
    # without refinements, or when the finer mesh fails too, the run stops with the stage's error
    with pytest.raises(StageFailedError, match="c cannot take values"):
        _run(src, out, overrides + ["pipeline.grid_refinements=0"], force=True)
    with pytest.raises(StageFailedError, match="c cannot take values"):
        _run(src, out, ["b.fail=true", f"c.limit={V.max() + 0.1}"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed.stage"] == "c" and summary["fallback.grid_refinements"] == 1


@pytest.fixture
def toy_refinement(toy_fallback, monkeypatch):
    """The toy "tet mesh" is a's output, its "edge length" a's scale: b fails on scale 1, not on 0.5."""
    monkeypatch.setattr(registry, "TET_STAGE", "a")
    monkeypatch.setattr(registry, "refine_tets", lambda params, metrics, max_tets: (
        (dict(params, scale=0.5 * params["scale"]), 0.5) if metrics["a.value"] > 0.3 else None))
    return toy_fallback


def test_a_run_started_from_another_runs_refined_tet_mesh_keeps_it(toy_refinement, tmp_path):
    from pipeline import bench
    from pipeline import io as pipeline_io

    src, out = toy_refinement
    V = pipeline_io.load_input(str(src)).V
    _run(src, out, [f"b.max_value={0.75 * V.max()}"])  # refines once
    # the other run differs in a parameter of a stage on the route (as the bench's modes differ in
    # repair.enabled): given its configuration, it adopts the shared finer mesh
    other = [f"b.max_value={0.76 * V.max()}"]
    adopted = tmp_path / "adopted"
    bench.share_stages(out, adopted, ["input", "a"], config=config.load(None, other))
    rows = _run(src, adopted, other).rows
    assert [(r.name, r.status) for r in rows] == [("input", "cached"), ("a", "cached"), ("b", "computed"),
                                                 ("c", "computed")]
    # the record as it was made holds for its own route only: the other run tries the coarse mesh first
    copied = tmp_path / "copied"
    bench.share_stages(out, copied, ["input", "a"])
    assert [r.name for r in _run(src, copied, other).rows] == ["input", "a", "b", "a", "b", "c"]


def test_a_failed_polycube_route_is_tried_again_on_a_finer_tet_mesh(toy_refinement, monkeypatch, tmp_path):
    import json

    from pipeline import io as pipeline_io

    src, out = toy_refinement
    V = pipeline_io.load_input(str(src)).V
    overrides = [f"b.max_value={0.75 * V.max()}"]
    res = _run(src, out, overrides)
    assert [(r.name, r.status) for r in res.rows] == [
        ("input", "computed"), ("a", "computed"), ("b", "failed"), ("a", "computed"), ("b", "computed"),
        ("c", "computed")]
    assert np.allclose(cache.load_arrays(out / "03_c")["Xb"], 2 * 0.5 * V)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["pipeline.tet_refinements"] == 1 and "b cannot do it" in summary["pipeline.refined_after"]
    assert summary["a.value"] == 0.5 and "fallback.used" not in summary and "failed.stage" not in summary
    assert summary["time.a"] == pytest.approx(sum(r.wall_s for r in res.rows if r.name == "a"))  # both meshes
    assert "tet mesh was refined 1 time(s) (edges 0.50 x as long)" in (out / "report.html").read_text()
    assert summary["pipeline.tet_edge_factor"] == 0.5
    # a rerun starts from the remembered finer mesh: nothing is computed, and the status agrees
    calls = dict(toy_stages.CALLS)
    rerun = _run(src, out, overrides)
    assert set(statuses(rerun).values()) == {"cached"} and toy_stages.CALLS == calls
    # and counts the attempt on the coarse mesh, as the run that made it did
    assert [(r.name, r.status) for r in rerun.rows] == [
        ("input", "cached"), ("a", "cached"), ("b", "failed (cached)"), ("a", "cached"), ("b", "cached"),
        ("c", "cached")]
    assert [r.wall_s for r in rerun.rows[1:]] == pytest.approx([r.wall_s for r in res.rows[1:]])
    assert json.loads((out / "summary.json").read_text())["time.a"] == pytest.approx(summary["time.a"])
    assert [state for _, state, _ in runner.status(out, config.load(None, overrides))] == ["fresh"] * 4
    assert json.loads((out / "summary.json").read_text())["pipeline.tet_refinements"] == 1
    # a forced rerun of one stage runs on the finer mesh, whose outputs are cached
    again = _run(src, out, overrides, only="c", force=True)
    assert statuses(again) == {"input": "cached", "a": "cached", "b": "cached", "c": "computed"}
    assert toy_stages.CALLS["a"] == calls["a"] and toy_stages.CALLS["c"] == calls["c"] + 1
    # with refinements switched off the remembered finer mesh is not used either
    plain = _run(src, out, overrides + ["pipeline.tet_refinements=0"], until="a")
    assert statuses(plain)["a"] == "computed"
    assert json.loads((out / "summary.json").read_text())["a.value"] == 1.0
    # other parameters of the tet stage: the memory does not apply, the coarse mesh is tried first
    other = _run(src, out, overrides + ["a.scale=0.9"])
    assert [r.name for r in other.rows] == ["input", "a", "b", "a", "b", "c"]
    # nor does it for other parameters or another version of a stage that may fail: the coarse mesh
    # may pass now, as it does in a fresh run (b with a higher bound passes on it)
    _run(src, out, overrides)
    assert json.loads((out / "summary.json").read_text())["a.value"] == 0.5
    looser = _run(src, out, [f"b.max_value={1.5 * V.max()}"])
    assert [r.name for r in looser.rows] == ["input", "a", "b", "c"]
    assert json.loads((out / "summary.json").read_text())["a.value"] == 1.0
    _run(src, out, overrides)
    monkeypatch.setattr(toy_stages, "VERSION", toy_stages.VERSION + 1)
    bumped = _run(src, out, overrides)
    assert [r.name for r in bumped.rows] == ["input", "a", "b", "a", "b", "c"]
    # clearing the cache from the tet stage on forgets the finer parameters; clearing later stages does not
    from pipeline import cli

    assert cli.main(["cache", "clear", "c", "--out", str(out)]) == 0 and (out / runner.TET_REFINEMENT_FILE).exists()
    assert cli.main(["cache", "clear", "--out", str(out)]) == 0 and not (out / runner.TET_REFINEMENT_FILE).exists()
    # when the finer mesh fails too, the grid mesher takes over (one refinement by default)
    fails = _run(src, tmp_path / "run2", ["b.fail=true"])
    assert [(r.name, r.status) for r in fails.rows] == [
        ("input", "computed"), ("a", "computed"), ("b", "failed"), ("a", "computed"), ("b", "failed"),
        ("g", "computed"), ("c", "computed")]
    summary = json.loads((tmp_path / "run2" / "summary.json").read_text())
    assert summary["fallback.stage"] == "b" and summary["pipeline.tet_refinements"] == 1
    # without refinements the grid mesher takes over at once
    at_once = _run(src, tmp_path / "run3", ["b.fail=true", "pipeline.tet_refinements=0"])
    assert [r.name for r in at_once.rows] == ["input", "a", "b", "g", "c"]


def test_the_refined_tet_mesh_has_edges_half_as_long_up_to_a_size_limit():
    params = {"backend": "pytetwild", "edge_length_rel": 1.0, "edge_length_abs": 0.0, "min_edge_length_diag": 0.03,
              "max_input_faces": 5000, "epsilon": 1e-3}
    finer = registry.refine_tets(params, {"tetrahedralize.n_tets": 5000}, 60000)
    assert finer == (dict(params, edge_length_rel=0.5, min_edge_length_diag=0.015, max_input_faces=20000), 0.5)
    capped, factor = registry.refine_tets(params, {"tetrahedralize.n_tets": 16000}, 60000)  # 0.64 x: 60 000 tets
    assert capped["edge_length_rel"] == factor == pytest.approx((16000 / 60000) ** (1 / 3))
    assert 16000 / capped["edge_length_rel"] ** 3 == pytest.approx(60000)
    assert registry.refine_tets(params, {"tetrahedralize.n_tets": 40000}, 60000) is None  # 0.87 x: not worth it
    assert registry.refine_tets(params, {}, 60000) is None


def test_a_stage_that_fails_on_the_polycube_mesh_falls_back_too(toy_fallback, monkeypatch):
    import json

    from pipeline import io as pipeline_io

    # c (the toy postprocess) fails on b's output (max 1.5) and not on g's (max 1.0)
    monkeypatch.setattr(registry, "FALLBACK_AFTER", ("c",))
    src, out = toy_fallback
    V = pipeline_io.load_input(str(src)).V
    overrides = ["b.offset=1.0", f"c.limit={V.max() + 0.7}"]
    res = _run(src, out, overrides)
    assert [(r.name, r.status) for r in res.rows] == [
        ("input", "computed"), ("a", "computed"), ("b", "computed"), ("c", "failed"), ("g", "computed"),
        ("c", "computed")]
    assert np.allclose(cache.load_arrays(out / "03_c")["Xb"], 2 * (V + 0.5))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fallback.stage"] == "c" and "c cannot take values" in summary["fallback.error"]
    assert "failed.stage" not in summary
    # a rerun knows that c fails on b's mesh: nothing is computed again
    calls = dict(toy_stages.CALLS)
    rerun = _run(src, out, overrides)
    assert [(r.name, r.status) for r in rerun.rows][3:] == [("c", "failed (cached)"), ("g", "cached"), ("c", "cached")]
    assert toy_stages.CALLS == calls
    # with pipeline.fallback = none the run stops at c, as before
    from stages.mesh.errors import StageFailedError

    with pytest.raises(StageFailedError, match="c cannot take values"):
        _run(src, out, overrides + ["pipeline.fallback=none"])


def test_a_polycube_mesh_below_the_quality_floor_is_meshed_by_the_grid_mesher(toy_fallback, monkeypatch):
    import json

    # the toy quality is c's value, the sum of its input: negative on b's output, positive on g's
    monkeypatch.setattr(registry, "FALLBACK_AFTER", ("c",))
    monkeypatch.setattr(registry, "QUALITY_BOUNDS", {"c.value": ("min_polycube_sj", "min")})
    src, out = toy_fallback
    overrides = ["b.offset=-1.0", "pipeline.min_polycube_sj=0.5"]
    res = _run(src, out, overrides)
    assert [(r.name, r.status) for r in res.rows] == [
        ("input", "computed"), ("a", "computed"), ("b", "computed"), ("c", "failed"), ("g", "computed"),
        ("c", "computed")]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fallback.type"] == "LowQualityError" and "below pipeline.min_polycube_sj" in summary["fallback.error"]
    assert summary["c.value"] > 0.5  # the grid mesh is not held to the floor
    calls = dict(toy_stages.CALLS)
    rerun = _run(src, out, overrides)
    assert [(r.name, r.status) for r in rerun.rows][3:] == [("c", "failed (cached)"), ("g", "cached"), ("c", "cached")]
    assert toy_stages.CALLS == calls
    # without a floor the polycube route's mesh is kept (c on b's output again)
    kept = _run(src, out, ["b.offset=-1.0", "pipeline.min_polycube_sj=0"])
    assert [r.name for r in kept.rows] == ["input", "a", "b", "c"] and statuses(kept)["c"] == "computed"
    assert "fallback.used" not in json.loads((out / "summary.json").read_text())
    # nor does the floor apply without the grid fallback
    alone = _run(src, out, overrides + ["pipeline.fallback=none"])
    assert [r.name for r in alone.rows] == ["input", "a", "b", "c"]


def test_a_polycube_mesh_over_an_upper_bound_is_meshed_by_the_grid_mesher(toy_fallback, monkeypatch):
    import json

    from pipeline import io as pipeline_io

    # the toy "distance" is c's value, the sum of its input: 3 n x the offset above sum(V) on b's output
    # (offset 1), 3 n x 0.5 on g's
    monkeypatch.setattr(registry, "FALLBACK_AFTER", ("c",))
    monkeypatch.setattr(registry, "QUALITY_BOUNDS", {"c.value": ("max_polycube_hausdorff", "max")})
    src, out = toy_fallback
    V = pipeline_io.load_input(str(src)).V
    bound = float(V.sum()) + 0.75 * V.size
    overrides = ["b.offset=1.0", f"pipeline.max_polycube_hausdorff={bound!r}"]
    res = _run(src, out, overrides)
    assert [(r.name, r.status) for r in res.rows][3:] == [("c", "failed"), ("g", "computed"), ("c", "computed")]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["fallback.type"] == "LowQualityError"
    assert f"is above pipeline.max_polycube_hausdorff = {bound:g}" in summary["fallback.error"]
    # the remembered failure holds for this bound only: with a looser one b's mesh is kept, uncomputed
    calls = dict(toy_stages.CALLS)
    looser = _run(src, out, ["b.offset=1.0", f"pipeline.max_polycube_hausdorff={2 * bound!r}"])
    assert [r.name for r in looser.rows] == ["input", "a", "b", "c"]
    assert toy_stages.CALLS["b"] == calls["b"] and "fallback.used" not in json.loads((out / "summary.json").read_text())



# ------------------------------------------- a poor polycube mesh against the grid mesh (toy: q is postprocess)

@pytest.fixture
def toy_contest(toy_fallback, monkeypatch):
    """a -> b (the polycube route, b.offset sets its mesh's min SJ) -> q, or a -> g (the grid mesher,
    g.shift sets its min SJ) -> q; q's "scaled Jacobians" are its input values (V is in [0, 1])."""
    stages = list(registry.ALL_STAGES)
    stages[2] = registry.Stage("c", "toy_stages", "stage_q", {"Xb": "b.Xb"},
                               {"limit": (0.0, None), "distance_scale": (0.0, None)})
    monkeypatch.setattr(registry, "ALL_STAGES", tuple(stages))
    monkeypatch.setattr(registry, "FALLBACK_AFTER", ("c",))
    # the toy meshes' means are their mid values, all below compare_grid_mean_below = 0.9: only the
    # minimum starts a comparison here (test_a_polycube_mesh_below_the_mean_bound_meets_the_grid_mesh)
    monkeypatch.setattr(runner, "CONTEST_BOUNDS", {"hex.min_scaled_jacobian": ("compare_grid_below", "min")})
    toy_stages.QUALITY_CALLS["q"] = 0
    return toy_fallback


def _summary(out):
    import json

    return json.loads((out / "summary.json").read_text())


def _route(folder):
    """Which route's mesh a cached q folder holds: its input's min, b.offset or g.shift."""
    return float(cache.load_arrays(folder)["Xb"].min()) / 2


def test_a_poor_polycube_mesh_gives_way_to_a_better_grid_mesh(toy_contest):
    src, out = toy_contest
    overrides = ["b.offset=0.1", "pipeline.compare_grid_below=0.3"]  # polycube min SJ 0.1, grid 0.5
    res = _run(src, out, overrides)
    assert [(r.name, r.status) for r in res.rows] == [
        ("input", "computed"), ("a", "computed"), ("b", "computed"), ("g", "computed"),
        ("c", "computed (runner-up)"), ("c", "computed")]
    assert res.rows[-1].folder == out / "03_c" and _route(out / "03_c") == 0.5
    assert _route(out / "03_c_runner_up") == pytest.approx(0.1)
    summary = _summary(out)
    assert summary["hex.min_scaled_jacobian"] == 0.5 and summary["contest.kept"] == "grid"
    assert summary["contest.runner_up.hex.min_scaled_jacobian"] == pytest.approx(0.1)
    assert summary["fallback.type"] == "GridMeshBetter" and "beats the polycube mesh" in summary["fallback.error"]
    assert "below pipeline.compare_grid_below = 0.3" in summary["contest.reason"]
    assert [name for name, _, _ in runner.status(out, config.load(None, overrides))] == ["input", "a", "g", "c"]
    # a rerun takes both meshes from the cache, wherever they are, and keeps the same one
    calls = (dict(toy_stages.CALLS), dict(toy_stages.FALLBACK_CALLS), dict(toy_stages.QUALITY_CALLS))
    rerun = _run(src, out, overrides)
    assert [r.status for r in rerun.rows][1:] == ["cached"] * 3 + ["cached (runner-up)", "cached"]
    assert (dict(toy_stages.CALLS), dict(toy_stages.FALLBACK_CALLS), dict(toy_stages.QUALITY_CALLS)) == calls
    assert _summary(out)["hex.min_scaled_jacobian"] == 0.5
    # a worse grid mesh now: the polycube mesh is swapped back into the stage's folder
    worse = _run(src, out, overrides + ["g.shift=0.05"])
    assert [r.status for r in worse.rows][-2:] == ["computed (runner-up)", "cached"]
    assert _route(out / "03_c") == pytest.approx(0.1) and _route(out / "03_c_runner_up") == pytest.approx(0.05)
    summary = _summary(out)
    assert summary["contest.kept"] == "polycube" and "fallback.used" not in summary
    assert "g.value" not in summary  # the runner-up's stage metrics stay out of the summary
    assert [name for name, _, _ in runner.status(out, config.load(None, overrides + ["g.shift=0.05"]))] == [
        "input", "a", "b", "c"]
    # the grid mesh wins again, then the comparison is turned off: the polycube mesh, the runner-up, is
    # the run's mesh and moves back into the stage's folder
    _run(src, out, overrides)
    assert _route(out / "03_c") == 0.5
    kept = _run(src, out, ["b.offset=0.1", "pipeline.compare_grid_below=0"])
    assert [r.status for r in kept.rows] == ["cached"] * 4 and kept.rows[-1].folder == out / "03_c"
    assert _route(out / "03_c") == pytest.approx(0.1) and _route(out / "03_c_runner_up") == 0.5


def test_a_polycube_mesh_below_the_mean_bound_meets_the_grid_mesh(toy_contest, monkeypatch):
    monkeypatch.setattr(runner, "CONTEST_BOUNDS", {"hex.min_scaled_jacobian": ("compare_grid_below", "min"),
                                                   "hex.mean_scaled_jacobian": ("compare_grid_mean_below", "min")})
    src, out = toy_contest
    above = ["b.offset=0.4", "pipeline.compare_grid_below=0.3"]
    res = _run(src, out, above + ["pipeline.compare_grid_mean_below=0"])
    assert [r.name for r in res.rows] == ["input", "a", "b", "c"] and toy_stages.FALLBACK_CALLS["g"] == 0
    mean = _summary(out)["hex.mean_scaled_jacobian"]
    res = _run(src, out, above + [f"pipeline.compare_grid_mean_below={mean + 0.01}"])
    assert [r.name for r in res.rows][-2:] == ["c", "c"] and toy_stages.FALLBACK_CALLS["g"] == 1
    summary = _summary(out)
    assert summary["contest.reason"] == (f"hex.mean_scaled_jacobian {mean:.3g} is below "
                                         f"pipeline.compare_grid_mean_below = {mean + 0.01:g}")
    assert summary["contest.runner_up.hex.mean_scaled_jacobian" if summary["contest.kept"] == "grid"
                   else "hex.mean_scaled_jacobian"] == pytest.approx(mean)


def test_the_comparison_names_every_bound_the_polycube_mesh_misses():
    options = {"compare_grid_below": 0.3, "compare_grid_mean_below": 0.9, "compare_grid_hausdorff_above": 0.01}
    good = {"hex.min_scaled_jacobian": 0.5, "hex.mean_scaled_jacobian": 0.95, "hex.hausdorff_rel": 0.005}
    assert runner._contest_reasons(good, options) == []
    poor = {**good, "hex.min_scaled_jacobian": 0.2, "hex.hausdorff_rel": 0.02}
    assert runner._contest_reasons(poor, options) == [
        "hex.min_scaled_jacobian 0.2 is below pipeline.compare_grid_below = 0.3",
        "hex.hausdorff_rel 0.02 is above pipeline.compare_grid_hausdorff_above = 0.01"]
    assert runner._contest_reasons(poor, dict.fromkeys(options, 0)) == []  # 0: no comparison
    assert runner._contest_reasons({}, options) == []  # no figures (a failed postprocess): none either


def test_clearing_a_stage_clears_its_runner_up_mesh_too(toy_contest):
    from pipeline import cli

    src, out = toy_contest
    _run(src, out, ["b.offset=0.1"])
    assert (out / "03_c").is_dir() and (out / "03_c_runner_up").is_dir()
    assert cli.main(["cache", "clear", "c", "--out", str(out)]) == 0
    assert not (out / "03_c").exists() and not (out / "03_c_runner_up").exists() and (out / "02_b").is_dir()


def test_a_polycube_mesh_above_the_comparison_bound_is_kept_without_a_grid_mesh(toy_contest):
    src, out = toy_contest
    res = _run(src, out, ["b.offset=0.4", "pipeline.compare_grid_below=0.3"])
    assert [r.name for r in res.rows] == ["input", "a", "b", "c"] and toy_stages.FALLBACK_CALLS["g"] == 0
    assert not any(k.startswith("contest.") for k in _summary(out))
    off = _run(src, out, ["b.offset=0.1", "pipeline.compare_grid_below=0"])
    assert [r.name for r in off.rows] == ["input", "a", "b", "c"] and toy_stages.FALLBACK_CALLS["g"] == 0


def test_the_polycube_mesh_stays_when_the_grid_route_fails(toy_contest):
    src, out = toy_contest
    overrides = ["b.offset=0.1", "c.limit=1.2"]  # the default bound 0.3; q fails on the grid's values (up to 1.5)
    res = _run(src, out, overrides)
    assert [(r.name, r.status) for r in res.rows][3:] == [("g", "computed (runner-up)"), ("c", "failed"),
                                                          ("c", "computed")]
    summary = _summary(out)
    assert summary["contest.kept"] == "polycube" and "q cannot take values" in summary["contest.grid_error"]
    assert summary["hex.min_scaled_jacobian"] == pytest.approx(0.1) and "fallback.used" not in summary
    rerun = _run(src, out, overrides)  # the failure is remembered: q does not run again on the grid mesh
    assert [r.status for r in rerun.rows][3:] == ["cached (runner-up)", "failed (cached)", "cached"]
    assert toy_stages.QUALITY_CALLS["q"] == 2
    failing_grid = _run(src, out, overrides + ["g.fail=true"])
    assert [(r.name, r.status) for r in failing_grid.rows][3:] == [("g", "failed"), ("c", "cached")]
    assert "g cannot do it" in _summary(out)["contest.grid_error"]

# the toy grid mesh's "cell size" is g's shift: its min SJ (the shift) falls and its distance (a tenth of it)
# shrinks with it; the targets make the default grid mesh (shift 0.5) miss the distance only
DISTANCE = ["c.distance_scale=0.1", "pipeline.contest_min_sj=0.3", "pipeline.contest_mean_sj=0.5",
            "pipeline.contest_hausdorff=0.045"]


@pytest.fixture
def toy_finer(toy_contest, monkeypatch):
    factor = {"shift": 0.9, "fail": False}  # the finer grid's shift, relative to the coarser one's
    monkeypatch.setattr(registry, "refine_fallback", lambda params, metrics, **_: dict(
        params, shift=factor["shift"] * metrics["g.value"], fail=factor["fail"]))
    monkeypatch.setattr(registry, "REFINED_PARAMS", ("shift", "fail"))
    return (*toy_contest, factor)


def test_a_grid_mesh_that_misses_the_distance_only_is_made_again_finer(toy_finer):
    src, out, factor = toy_finer
    res = _run(src, out, ["b.fail=true"] + DISTANCE)
    assert [(r.name, r.status) for r in res.rows] == [
        ("input", "computed"), ("a", "computed"), ("b", "failed"), ("g", "computed (other grid)"),
        ("c", "computed (other grid)"), ("g", "computed"), ("c", "computed")]
    assert _route(out / "03_c") == pytest.approx(0.45) and _route(out / "03_c_other_grid") == 0.5
    assert float(cache.load_arrays(out / "02_g")["Xb"].min()) == pytest.approx(0.45)
    summary = _summary(out)
    assert summary["finer_grid.kept"] == "finer" and summary["hex.hausdorff_rel"] == pytest.approx(0.045)
    assert summary["finer_grid.other.hex.hausdorff_rel"] == pytest.approx(0.05) and summary["g.value"] == pytest.approx(0.45)
    assert "above pipeline.contest_hausdorff = 0.045" in summary["finer_grid.reason"]
    assert summary["finer_grid.cell_factor"] == pytest.approx(registry.grid_target_factor(0.05, 0.045))
    assert summary["finer_grid.other_folder"] == "03_c_other_grid"
    page = (out / "report.html").read_text()
    assert "ran again with finer cells" in page and "other grid" in page
    # a rerun takes both grid meshes from the cache and keeps the same one
    calls = (dict(toy_stages.FALLBACK_CALLS), dict(toy_stages.QUALITY_CALLS))
    rerun = _run(src, out, ["b.fail=true"] + DISTANCE)
    assert [r.status for r in rerun.rows][3:] == ["cached (other grid)", "cached (other grid)", "cached", "cached"]
    assert (dict(toy_stages.FALLBACK_CALLS), dict(toy_stages.QUALITY_CALLS)) == calls
    assert _route(out / "03_c") == pytest.approx(0.45) and _summary(out)["finer_grid.kept"] == "finer"
    # without the refinement the coarser grid mesh is the run's, from the cache, back in the stage folders
    off = _run(src, out, ["b.fail=true", "pipeline.grid_target_refinements=0"] + DISTANCE)
    assert [r.status for r in off.rows][3:] == ["cached", "cached"] and _route(out / "03_c") == 0.5
    assert "finer_grid.kept" not in _summary(out) and toy_stages.QUALITY_CALLS == calls[1]
    # a postprocess change: both grid meshes from the cache, each postprocess made again on its own mesh
    changed = _run(src, out, ["b.fail=true", "c.limit=10"] + DISTANCE)
    assert [r.status for r in changed.rows][3:] == ["cached (other grid)", "computed (other grid)", "cached",
                                                    "computed"]
    assert _route(out / "03_c") == pytest.approx(0.45) and _route(out / "03_c_other_grid") == 0.5


def test_a_grid_mesh_that_misses_the_mean_only_is_made_again_finer(toy_finer):
    src, out, factor = toy_finer
    factor["shift"] = 1.2  # the finer grid's "hexes" better: its mean nearer the target
    mean_only = ["b.fail=true", "g.shift=0.3", "pipeline.contest_min_sj=0.2", "pipeline.contest_mean_sj=0.9",
                 "pipeline.contest_hausdorff=0"]  # the toy mesh's mean is about 0.8: V is in [0, 1]
    res = _run(src, out, mean_only)
    assert [r.status for r in res.rows][3:] == ["computed (other grid)", "computed (other grid)", "computed",
                                                "computed"]
    summary = _summary(out)
    assert "below pipeline.contest_mean_sj = 0.9" in summary["finer_grid.reason"]
    assert summary["finer_grid.kept"] == "finer" and _route(out / "03_c") == pytest.approx(0.36)
    assert summary["hex.mean_scaled_jacobian"] > summary["finer_grid.other.hex.mean_scaled_jacobian"]
    # the min target missed as well: no finer grid
    again = _run(src, out, mean_only[:-3] + ["pipeline.contest_min_sj=0.4", "pipeline.contest_mean_sj=0.9",
                                             "pipeline.contest_hausdorff=0"])
    assert [r.status for r in again.rows][3:] == ["cached", "cached"] and "finer_grid.kept" not in _summary(out)


def test_the_coarser_grid_mesh_stays_when_the_finer_one_is_poorer_or_fails(toy_finer):
    src, out, factor = toy_finer
    factor["shift"] = 0.4  # min SJ 0.2: below contest_min_sj
    res = _run(src, out, ["b.fail=true"] + DISTANCE)
    assert [r.status for r in res.rows][3:] == ["computed", "computed", "computed (other grid)",
                                                "computed (other grid)"]
    assert _route(out / "03_c") == 0.5 and _route(out / "03_c_other_grid") == pytest.approx(0.2)
    assert float(cache.load_arrays(out / "02_g")["Xb"].min()) == 0.5
    summary = _summary(out)
    assert summary["finer_grid.kept"] == "coarser" and summary["hex.min_scaled_jacobian"] == 0.5
    assert summary["g.value"] == 0.5 and summary["finer_grid.other.hex.min_scaled_jacobian"] == pytest.approx(0.2)
    factor.update(shift=0.9, fail=True)
    failing = _run(src, out, ["b.fail=true"] + DISTANCE)
    assert [(r.name, r.status) for r in failing.rows][3:] == [("g", "cached"), ("c", "cached"), ("g", "failed")]
    assert _route(out / "03_c") == 0.5 and "g cannot do it" in _summary(out)["finer_grid.error"]


def test_a_grid_mesh_that_beat_the_polycube_mesh_is_made_again_finer_too(toy_finer):
    src, out, factor = toy_finer
    overrides = ["b.offset=0.1"] + DISTANCE  # the polycube mesh's min SJ 0.1
    res = _run(src, out, overrides)
    assert [(r.name, r.status) for r in res.rows][3:] == [
        ("g", "computed (other grid)"), ("c", "computed (runner-up)"), ("c", "computed (other grid)"),
        ("g", "computed"), ("c", "computed")]
    assert _route(out / "03_c") == pytest.approx(0.45) and _route(out / "03_c_other_grid") == 0.5
    assert _route(out / "03_c_runner_up") == pytest.approx(0.1)
    summary = _summary(out)
    assert summary["contest.kept"] == "grid" and summary["finer_grid.kept"] == "finer"
    calls = dict(toy_stages.QUALITY_CALLS)
    rerun = _run(src, out, overrides)
    assert [r.status for r in rerun.rows][3:] == ["cached (other grid)", "cached (runner-up)", "cached (other grid)",
                                                  "cached", "cached"]
    assert toy_stages.QUALITY_CALLS == calls and _route(out / "03_c_runner_up") == pytest.approx(0.1)
    from pipeline import cli

    assert cli.main(["cache", "clear", "b", "--out", str(out)]) == 0  # both grid meshes go with the rest
    assert not list(out.glob("02_*")) and not list(out.glob("03_*")) and (out / "01_a").is_dir()


def test_the_finer_grid_is_as_much_finer_as_the_distance_asks():
    coarsest, finest = registry.GRID_TARGET_REFINEMENT, registry.GRID_TARGET_REFINEMENT_MIN
    assert registry.grid_target_factor(None, 0.01) == coarsest  # a mean miss: the smallest step
    assert registry.grid_target_factor(0.009, 0.01) == coarsest and registry.grid_target_factor(0.02, 0) == coarsest
    assert registry.grid_target_factor(0.0101, 0.01) == coarsest  # just over: the smallest step still
    assert registry.grid_target_factor(0.0125, 0.01) == pytest.approx(registry.GRID_DISTANCE_MARGIN / 1.25)
    assert registry.grid_target_factor(0.05, 0.01) == finest  # far over: no more than 2.4 x the cells
    assert finest < registry.GRID_DISTANCE_MARGIN / 1.25 < coarsest


def test_the_finer_grid_mesh_is_made_for_a_mean_or_distance_miss_only():
    options = {"contest_min_sj": 0.3, "contest_mean_sj": 0.9, "contest_hausdorff": 0.01}
    good = {"hex.min_scaled_jacobian": 0.5, "hex.mean_scaled_jacobian": 0.95, "hex.hausdorff_rel": 0.009}
    assert runner._finer_grid_reason(good, options) == ""
    far = runner._finer_grid_reason({**good, "hex.hausdorff_rel": 0.015}, options)
    assert "0.015 is above pipeline.contest_hausdorff = 0.01" in far and "mean" not in far
    low_mean = runner._finer_grid_reason({**good, "hex.mean_scaled_jacobian": 0.899}, options)
    assert "0.899 is below pipeline.contest_mean_sj = 0.9" in low_mean and "hausdorff" not in low_mean
    both = runner._finer_grid_reason({**good, "hex.mean_scaled_jacobian": 0.89, "hex.hausdorff_rel": 0.02}, options)
    assert "contest_mean_sj" in both and "contest_hausdorff" in both
    for blocker in ({"hex.min_scaled_jacobian": 0.2}, {"hex.inverted": 1}):  # a finer grid does not lift a minimum
        assert runner._finer_grid_reason({**good, "hex.hausdorff_rel": 0.015, **blocker}, options) == ""
        assert runner._finer_grid_reason({**good, "hex.mean_scaled_jacobian": 0.8, **blocker}, options) == ""
    assert runner._finer_grid_reason({**good, "hex.hausdorff_rel": 0.015}, {**options, "contest_hausdorff": 0}) == ""
    assert runner._finer_grid_reason({**good, "hex.mean_scaled_jacobian": 0.8}, {**options, "contest_mean_sj": 0}) == ""
    assert runner._finer_grid_reason({k: v for k, v in good.items() if k != "hex.hausdorff_rel"}, options) == ""
    assert runner._finer_grid_reason({"a.value": 1.0}, options) == ""  # not a mesh's metrics


def test_every_broken_quality_bound_is_named():
    options = {"min_polycube_sj": 0.05, "max_polycube_hausdorff": 0.04}
    both = runner._broken_bounds({"hex.min_scaled_jacobian": 0.01, "hex.hausdorff_rel": 0.055}, options)
    assert both == ["hex.min_scaled_jacobian 0.01 is below pipeline.min_polycube_sj = 0.05",
                    "hex.hausdorff_rel 0.055 is above pipeline.max_polycube_hausdorff = 0.04"]
    assert runner._broken_bounds({"hex.min_scaled_jacobian": 0.3, "hex.hausdorff_rel": 0.01}, options) == []
    # a bound of 0 is none, and a metric that was not measured breaks nothing
    assert runner._broken_bounds({"hex.min_scaled_jacobian": 0.01}, {"min_polycube_sj": 0.0}) == []
    assert runner._broken_bounds({}, options) == []


def test_fallback_none_stops_at_the_failing_stage(toy_fallback):
    from stages.mesh.errors import StageFailedError

    src, out = toy_fallback
    with pytest.raises(StageFailedError, match="b cannot do it"):
        _run(src, out, ["b.fail=true", "pipeline.fallback=none"])
    assert toy_stages.FALLBACK_CALLS["g"] == 0 and not (out / "02_g").exists()


def test_stages_until_the_replaced_one_do_not_fall_back(toy_fallback):
    from stages.mesh.errors import StageFailedError

    src, out = toy_fallback
    with pytest.raises(StageFailedError):
        _run(src, out, ["b.fail=true"], until="b")


def test_the_refined_grid_has_cells_0_6_times_as_large():
    params = {"size": 0.0, "target_count": 5000, "depth": 0.0, "layer": 0.3, "max_cells": 10}
    finer = registry.refine_fallback(params, {"gridmesh.size": 2.0, "gridmesh.n_hex": 7})
    assert finer == dict(params, size=pytest.approx(1.2), target_count=0)
    assert params["size"] == 0.0  # the run's own parameters are not changed


def test_the_grid_mesher_takes_the_hex_size_or_count_asked_of_voxelize():
    asked = config.load(None, ["voxelize.target_count=10000"])
    assert runner.grid_follows_voxelize(asked)["gridmesh"]["target_count"] == 10000
    sized = runner.grid_follows_voxelize(config.load(None, ["voxelize.size=0.02"]))["gridmesh"]
    assert sized["size"] == 0.02 and sized["target_count"] == 0
    own = config.load(None, ["voxelize.target_count=10000", "gridmesh.size=0.05"])
    assert runner.grid_follows_voxelize(own)["gridmesh"] == own["gridmesh"]  # its own setting wins
    floor = runner.grid_follows_voxelize(config.load(None))["gridmesh"]  # voxelize's default minimum count
    assert floor["min_count"] == config.load(None)["voxelize"]["min_count"] > 0 and floor["size"] == 0
    plain = config.load(None, ["voxelize.min_count=0"])
    assert runner.grid_follows_voxelize(plain) is plain


def test_a_stage_after_the_comparison_reads_the_kept_mesh(toy_contest, monkeypatch):
    monkeypatch.setattr(registry, "ALL_STAGES", registry.ALL_STAGES + (
        registry.Stage("d", "toy_stages", "stage_c", {"Xb": "c.Xb"}),))
    src, out = toy_contest
    for shift, kept in (("0.05", 0.1), ("0.5", 0.5)):  # the polycube mesh is kept, then the grid mesh
        res = _run(src, out, ["b.offset=0.1", f"g.shift={shift}"])
        assert res.rows[-1].name == "d" and _summary(out)["contest.kept"] == ("polycube" if kept == 0.1 else "grid")
        assert float(cache.load_arrays(out / "04_d")["Xb"].min()) / 4 == pytest.approx(kept)


@pytest.fixture
def toy_alongside(toy_contest, monkeypatch):
    """toy_contest whose polycube route's "raw mesh" counts b.offset inverted hexes (above 0 when set)."""
    monkeypatch.setattr(registry, "RAW_INVERTED", "b.value")
    return toy_contest


def _hidden(out):
    return [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_the_grid_route_runs_alongside_a_tangled_polycube_mesh(toy_alongside, tmp_path):
    src, out = toy_alongside
    overrides = ["b.offset=0.1"]  # polycube min SJ 0.1: compared with the grid mesh (0.5), which wins
    res = _run(src, out, overrides)
    assert [(r.name, r.status) for r in res.rows][3:] == [
        ("g", "computed alongside"), ("c", "computed (runner-up)"), ("c", "computed alongside")]
    # g and q ran in the child: this process's call counts saw only the polycube mesh's q
    assert toy_stages.FALLBACK_CALLS["g"] == 0 and toy_stages.QUALITY_CALLS["q"] == 1
    assert _route(out / "03_c") == 0.5 and _route(out / "03_c_runner_up") == pytest.approx(0.1)
    summary = _summary(out)
    inline = tmp_path / "inline"
    _run(src, inline, overrides + ["pipeline.grid_alongside=false"])
    assert toy_stages.FALLBACK_CALLS["g"] == 1
    same = ("hex.min_scaled_jacobian", "contest.kept", "contest.runner_up.hex.min_scaled_jacobian", "fallback.type")
    assert {k: summary[k] for k in same} == {k: _summary(inline)[k] for k in same}
    rerun = _run(src, out, overrides)
    assert [r.status for r in rerun.rows][3:] == ["cached", "cached (runner-up)", "cached"]
    assert not _hidden(out)
    poly = tmp_path / "poly"  # a worse grid mesh: the polycube mesh stays, the grid mesh is the runner-up
    res = _run(src, poly, overrides + ["g.shift=0.05"])
    assert [(r.name, r.status) for r in res.rows][3:] == [
        ("g", "computed alongside (runner-up)"), ("c", "computed alongside (runner-up)"), ("c", "computed")]
    assert _route(poly / "03_c") == pytest.approx(0.1) and _route(poly / "03_c_runner_up") == pytest.approx(0.05)


def test_the_grid_mesh_made_alongside_can_be_made_again_finer(toy_alongside, monkeypatch):
    monkeypatch.setattr(registry, "refine_fallback", lambda params, metrics, **_: dict(
        params, shift=0.9 * metrics["g.value"]))
    monkeypatch.setattr(registry, "REFINED_PARAMS", ("shift",))
    src, out = toy_alongside
    res = _run(src, out, ["b.offset=0.1"] + DISTANCE)
    assert [(r.name, r.status) for r in res.rows][3:] == [
        ("g", "computed alongside (other grid)"), ("c", "computed (runner-up)"),
        ("c", "computed alongside (other grid)"), ("g", "computed"), ("c", "computed")]
    assert _route(out / "03_c") == pytest.approx(0.45) and _route(out / "03_c_other_grid") == 0.5
    assert _route(out / "03_c_runner_up") == pytest.approx(0.1) and not _hidden(out)


def test_a_fallback_takes_the_grid_route_computed_alongside(toy_alongside):
    src, out = toy_alongside
    res = _run(src, out, ["b.offset=0.1", "pipeline.min_polycube_sj=0.2"])  # the polycube mesh is too poor
    assert [(r.name, r.status) for r in res.rows][3:] == [
        ("c", "failed"), ("g", "computed alongside"), ("c", "computed alongside")]
    assert _route(out / "03_c") == 0.5 and not (out / "03_c_runner_up").exists()  # as without the child
    assert _summary(out)["fallback.type"] == "LowQualityError" and toy_stages.FALLBACK_CALLS["g"] == 0


def test_an_unneeded_grid_route_alongside_is_removed(toy_alongside):
    src, out = toy_alongside
    res = _run(src, out, ["b.offset=0.4"])  # above compare_grid_below: the polycube mesh is kept
    assert [(r.name, r.status) for r in res.rows] == [("input", "computed"), ("a", "computed"), ("b", "computed"),
                                                      ("c", "computed")]
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["00_input", "01_a", "02_b", "03_c"]
    assert _route(out / "03_c") == pytest.approx(0.4) and not _hidden(out)


def test_nothing_runs_alongside_on_one_core(toy_alongside, monkeypatch):
    from stages.mesh import processes

    monkeypatch.setattr(processes, "cores", lambda: 1)
    src, out = toy_alongside
    res = _run(src, out, ["b.offset=0.1"])
    assert [(r.name, r.status) for r in res.rows][3:] == [
        ("g", "computed"), ("c", "computed (runner-up)"), ("c", "computed")]
    assert toy_stages.FALLBACK_CALLS["g"] == 1 and _route(out / "03_c") == 0.5


def test_the_console_names_the_other_meshs_figures():
    from rich.console import Console

    from pipeline import cli

    console = Console(record=True, width=200)
    hooks = cli._ProgressHooks(console, quiet=True)
    hooks.quiet = False  # no progress display, the messages only
    hooks.finer_grid({"finer_grid.reason": "hex.mean_scaled_jacobian 0.899 is below pipeline.contest_mean_sj = 0.9",
                      "finer_grid.cell_factor": 0.908})
    hooks.finer_grid({"finer_grid.kept": "finer", "finer_grid.other_folder": "08_postprocess_other_grid",
                      "finer_grid.other.hex.min_scaled_jacobian": 0.5, "finer_grid.other.hex.mean_scaled_jacobian": 0.899,
                      "finer_grid.other.hex.hausdorff_rel": 0.0092})
    hooks.finer_tets({"finer_tets.reason": "the mesh's hex.min_scaled_jacobian 0.201 is below pipeline.contest_min_sj",
                      "finer_tets.other_folder": "other_tets", "pipeline.tet_edge_factor": 0.769})
    hooks.finer_tets({"finer_tets.kept": "finer", "finer_tets.other_folder": "other_tets",
                      "finer_tets.other.hex.min_scaled_jacobian": 0.201, "finer_tets.other.hex.mean_scaled_jacobian": 0.907,
                      "finer_tets.other.hex.hausdorff_rel": 0.0088})
    text = " ".join(console.export_text().split())
    assert "0.899 is below pipeline.contest_mean_sj" in text and "grid_target_refinements = 0" in text
    assert "meshing again with cells 0.91 x as large" in text
    assert "the coarser one (min / mean SJ 0.500 / 0.899, Hausdorff 0.92 %) is in 08_postprocess_other_grid" in text
    assert "0.201 is below pipeline.contest_min_sj; meshing again from a tet mesh with edges 0.77 x as long" in text
    assert ("Kept the mesh from the finer tets; the one from the coarser tets (min / mean SJ 0.201 / 0.907, "
            "Hausdorff 0.88 %) is in other_tets") in text


@pytest.fixture
def toy_retry(toy_contest, monkeypatch):
    """toy_contest whose "tet mesh" is a's output: a finer one scales the polycube mesh's values by
    ``factor["scale"]`` (its mean, 0.5 x the scale + b.offset, comes nearer the target or not)."""
    factor = {"scale": 1.5}
    monkeypatch.setattr(registry, "TET_STAGE", "a")
    monkeypatch.setattr(registry, "refine_tets", lambda params, metrics, max_tets: (
        dict(params, scale=factor["scale"] * params["scale"]), 0.77))
    return (*toy_contest, factor)


#: the polycube mesh's min SJ 0.35 meets its target, its mean (about 0.85 on the coarse "tets") misses it
MEAN_MISS = ["b.offset=0.35", "pipeline.compare_grid_below=0", "pipeline.contest_min_sj=0.3",
             "pipeline.contest_mean_sj=0.9", "pipeline.contest_hausdorff=0"]


def test_a_run_that_misses_a_target_is_tried_again_from_finer_tets(toy_retry):
    src, out, factor = toy_retry
    res = _run(src, out, MEAN_MISS)
    other = " (other tets)"
    assert [(r.name, r.status) for r in res.rows] == [
        ("input", "computed" + other), ("a", "computed" + other), ("b", "computed" + other),
        ("c", "computed" + other), ("a", "computed"), ("b", "computed"), ("c", "computed")]
    # the finer attempt is the run's, in its stage folders; the first one in other_tets
    assert float(cache.load_arrays(out / "01_a")["Xa"].max()) == pytest.approx(1.5 * float(
        cache.load_arrays(out / "other_tets" / "01_a")["Xa"].max()))
    summary = _summary(out)
    assert summary["finer_tets.kept"] == "finer" and summary["a.value"] == 1.5
    assert "hex.mean_scaled_jacobian" in summary["finer_tets.reason"] and "contest_mean_sj = 0.9" in summary["finer_tets.reason"]
    assert summary["finer_tets.other.hex.mean_scaled_jacobian"] < 0.9 < summary["hex.mean_scaled_jacobian"]
    assert summary["pipeline.tet_refinements"] == 1 and summary["finer_tets.other_folder"] == "other_tets"
    assert summary["time.a"] == pytest.approx(sum(r.wall_s for r in res.rows if r.name == "a"))  # both attempts
    assert _summary(out / "other_tets")["a.value"] == 1.0  # the first attempt's own summary went with it
    assert "tried again from finer tets" in (out / "report.html").read_text()
    # a rerun starts from the finer tets: nothing computed, both attempts shown, the same figures
    calls = dict(toy_stages.CALLS)
    rerun = _run(src, out, MEAN_MISS)
    assert toy_stages.CALLS == calls and [r.name for r in rerun.rows] == [r.name for r in res.rows]
    assert all("cached" in r.status for r in rerun.rows) and rerun.rows[0].status.endswith(other)
    again = _summary(out)
    assert again["finer_tets.kept"] == "finer" and again["time.a"] == pytest.approx(summary["time.a"])
    assert again["hex.mean_scaled_jacobian"] == summary["hex.mean_scaled_jacobian"]
    assert [state for _, state, _ in runner.status(out, config.load(None, MEAN_MISS))] == ["fresh"] * 4
    # clearing the cache from the tets on removes the other attempt and the finer parameters
    from pipeline import cli

    assert cli.main(["cache", "clear", "a", "--out", str(out)]) == 0
    assert not (out / "other_tets").exists() and not (out / runner.TET_REFINEMENT_FILE).exists()


def test_the_first_attempt_stays_when_the_finer_tets_do_worse(toy_retry):
    src, out, factor = toy_retry
    factor["scale"] = 0.5  # the finer attempt's mean about 0.6
    res = _run(src, out, MEAN_MISS)
    assert [r.status for r in res.rows] == ["computed (other tets)"] * 4 + ["computed"] * 3
    summary = _summary(out)
    assert summary["finer_tets.kept"] == "coarser" and summary["a.value"] == 1.0
    assert "pipeline.tet_refinements" not in summary and not (out / runner.TET_REFINEMENT_FILE).exists()
    assert summary["finer_tets.other.hex.mean_scaled_jacobian"] < summary["hex.mean_scaled_jacobian"]
    assert _summary(out / "other_tets")["a.value"] == 0.5
    # a rerun compares again, from the cache
    calls = dict(toy_stages.CALLS)
    rerun = _run(src, out, MEAN_MISS)
    assert toy_stages.CALLS == calls and _summary(out)["finer_tets.kept"] == "coarser"
    assert [r.status for r in rerun.rows] == ["cached (other tets)"] * 4 + ["cached"] * 3


def test_no_finer_tets_when_the_targets_are_met_or_it_is_off(toy_retry):
    src, out, factor = toy_retry
    met = _run(src, out, MEAN_MISS[:-2] + ["pipeline.contest_mean_sj=0.8", "pipeline.contest_hausdorff=0"])
    assert [r.name for r in met.rows] == ["input", "a", "b", "c"] and not (out / "other_tets").exists()
    for off in ("pipeline.tet_target_refinement=false", "pipeline.tet_refinements=0"):
        res = _run(src, out, MEAN_MISS + [off])
        assert [r.name for r in res.rows] == ["input", "a", "b", "c"] and "finer_tets.kept" not in _summary(out)
    # a run of some stages only is not a finished run: no second attempt either
    assert [r.name for r in _run(src, out, MEAN_MISS, until="c").rows] == ["input", "a", "b", "c"]
    assert not (out / "other_tets").exists()


def test_the_target_misses_name_each_target():
    from pipeline import targets

    options = {"contest_min_sj": 0.3, "contest_mean_sj": 0.9, "contest_hausdorff": 0.01}
    good = {"hex.min_scaled_jacobian": 0.5, "hex.mean_scaled_jacobian": 0.95, "hex.hausdorff_rel": 0.009}
    assert targets.misses(good, options) == {} and targets.misses({}, options) == {}
    bad = targets.misses({"hex.min_scaled_jacobian": 0.2, "hex.mean_scaled_jacobian": 0.85,
                                    "hex.hausdorff_rel": 0.02, "hex.inverted": 3}, options)
    assert list(bad) == ["hex.inverted", "hex.min_scaled_jacobian", "hex.mean_scaled_jacobian", "hex.hausdorff_rel"]
    assert bad["hex.inverted"] == "3 inverted hexes"
    assert "0.2 is below pipeline.contest_min_sj = 0.3" in bad["hex.min_scaled_jacobian"]
    assert targets.misses({**good, "hex.hausdorff_rel": 0.5}, {**options, "contest_hausdorff": 0}) == {}


def test_the_worst_hex_note_names_the_sharp_edge_and_its_bounds():
    from pipeline import targets

    summary = {"hex.min_scaled_jacobian": 0.212, "postprocess.worst_hex_center": [1.872, 2.731, 0.452],
               "postprocess.worst_hex_edge_deg": 38.4}
    note = targets.worst_hex_note(summary)
    assert "0.212" in note and "(1.87, 2.73, 0.452)" in note and "38.4\u00b0" in note
    assert "= 0.62" in note and "= 0.33" in note  # sin 38.4 and sin 19.2 degrees
    assert targets.worst_hex_note(dict(summary, **{"postprocess.worst_hex_edge_deg": 89.5})) is None
    assert targets.worst_hex_note({"hex.min_scaled_jacobian": 0.5}) is None  # an older run: no such figures
