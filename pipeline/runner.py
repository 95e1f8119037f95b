"""Runs the registered stages in order with the on-disk cache (pipeline only; stages know nothing of it)."""
from __future__ import annotations

import dataclasses
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import alongside, cache, finer_tets, io, registry, report, reports, stage_store, targets
from .errors import ConfigError, LowQualityError
from stages.mesh.errors import HexcubeError
from .files import read_json, write_json, write_obj


INPUT_VERSION = 1


@dataclass
class StageRow:
    name: str
    status: str          # "computed", "cached", "recomputed (corrupt)", "failed" / "failed (cached)" (the grid
                         # fallback took over; "cached": the same inputs failed in an earlier run)
    wall_s: float        # wall time of the stage when it was computed
    folder: Path
    metrics: dict = field(default_factory=dict)


@dataclass
class RunResult:
    out: Path
    rows: list


class _Arrays:
    """Stage outputs by "stage.field": in memory, or loaded lazily (read-only) from a cached folder."""

    def __init__(self):
        self.mem: dict[str, np.ndarray] = {}
        self.folders: dict[str, Path] = {}

    def use_folder(self, stage, folder):
        """Read ``stage``'s outputs from ``folder`` from now on, dropping those held in memory (another
        folder's or an earlier computation's: the grid mesher's two meshes of a distance refinement)."""
        self.mem = {k: v for k, v in self.mem.items() if not k.startswith(f"{stage}.")}
        self.folders[stage] = folder

    def get(self, ref):
        if ref not in self.mem:
            stage = ref.split(".", 1)[0]
            for k, v in cache.load_arrays(self.folders[stage]).items():
                self.mem[f"{stage}.{k}"] = v
        return self.mem[ref]


def folder_name(index: int, name: str) -> str:
    return f"{index:02d}_{name}"


def default_out(source: str) -> Path:
    stem = "default" if source == io.BUILTIN else Path(source).stem
    return Path("runs") / stem


def plan(until=None, only=None):
    """Stages to consider (all up to ``until``/``only``) and the set that may be computed."""
    stages = registry.stages()
    names = [s.name for s in stages]
    for opt, val in (("--until", until), ("--only", only)):
        if val is not None and val not in names:
            raise ConfigError(f"{opt} {val!r} is not a built stage; stages: {', '.join(names)}.")
    last = names.index(only or until) if (only or until) else len(names) - 1
    chosen = stages[: last + 1]
    runnable = {only} if only else {s.name for s in chosen}
    return chosen, runnable


#: run-folder file remembering the finer tet mesh parameters a failed polycube route led to
TET_REFINEMENT_FILE = "tet_refinement.json"


class _RefineTets(Exception):
    """The polycube route failed on a tet mesh that may be refined: run again from the tet mesh (``rows``:
    the rows of every attempt so far, this one's included)."""

    def __init__(self, memo: dict, rows: list):
        super().__init__(memo["pipeline.refined_after"])
        self.memo, self.rows = memo, rows


def run(source, out, config, *, until=None, only=None, force=False, hooks=None) -> RunResult:
    """Run (or reuse) every stage up to ``until`` (or just ``only``) for ``source`` into ``out``.

    ``config`` is the validated effective configuration (pipeline.config.load). ``hooks`` may have
    ``start(name)``, ``end(row)`` and ``fallback(name, info)`` methods (progress display; ``info`` holds
    the ``fallback.*`` entries). The input is read and validated before anything is written, so a
    refused input leaves no folder behind. A full run (no ``until``/``only``) ends with
    ``report.html``, also when a stage fails. When polycube, voxelize or mapback fails and
    ``config["pipeline"]["fallback"] == "grid"``, the grid mesher (registry.FALLBACK) stands in for them;
    when a later stage fails on the grid mesh, the grid mesher runs again with finer cells
    (``config["pipeline"]["grid_refinements"]`` times at most). Before the grid mesher, a failed
    polycube route is retried from a finer tet mesh (``config["pipeline"]["tet_refinements"]`` times at
    most, :func:`registry.refine_tets`); the run folder remembers the finer parameters
    (:data:`TET_REFINEMENT_FILE`), so a rerun with the same input and configuration starts from them.
    A polycube mesh whose min scaled Jacobian is below ``config["pipeline"]["compare_grid_below"]``, or
    whose mean or Hausdorff distance misses ``compare_grid_mean_below`` or ``compare_grid_hausdorff_above``
    (:data:`CONTEST_BOUNDS`), is compared with the grid mesh of the same tets, and the better one is kept (the other one in the stage's runner-up folder,
    :func:`reports.runner_up_folder`). When the polycube route's raw mesh has
    inverted hexes, the grid route runs alongside its postprocess in a child process
    (``config["pipeline"]["grid_alongside"]``, :mod:`pipeline.alongside`); ``hooks.alongside(n)`` is told.
    When the run's mesh is a grid mesh that meets the min SJ target but misses the mean SJ or the distance
    one, the grid route runs again with finer cells (``config["pipeline"]["grid_target_refinements"]``)
    and the mesh nearer the targets is kept, the other one in the :data:`reports.OTHER_GRID` twins;
    ``hooks.finer_grid(info)`` is told. When a full run's mesh still misses a target, the whole run is
    tried once more from finer tets into ``out/other_tets`` and the better attempt kept
    (``config["pipeline"]["tet_target_refinement"]``, :mod:`pipeline.finer_tets`; ``hooks.finer_tets``).
    """
    hooks = hooks or _NoHooks()
    # --force starts a run again from the configured tets; a forced rerun of one stage (``only``) keeps
    # the remembered finer ones, where its cached inputs are
    memo = "file" if not force or only is not None else None
    result = _attempts(source, out, config, until=until, only=only, force=force, hooks=hooks, memo=memo)
    if until is not None or only is not None:
        return result
    return _finer_tets_for_targets(source, Path(out), config, result, force=force, hooks=hooks)


def _finer_tets_for_targets(source, out, config, result, *, force, hooks) -> RunResult:
    """``result``, a finished full run, or the better of it and an attempt from finer tets when its mesh
    misses a target (:mod:`pipeline.finer_tets`): then the summary and the report cover both attempts."""
    def attempt(folder, memo):
        return _attempts(source, folder, config, until=None, only=None, force=force, hooks=hooks, memo=memo).rows

    summary = read_json(out / "summary.json") or {}
    input_key = (cache.read_manifest(out / folder_name(0, "input")) or {}).get("key")
    tried = finer_tets.retry(out, config, summary, result.rows, attempt, hooks, input_key, route_signature(config))
    if tried is None:
        return result
    rows, info, remember = tried
    if remember is not None:  # a rerun starts from the finer tets, the coarser attempt's rows recorded
        write_json(out / TET_REFINEMENT_FILE, remember)
    kept = dict(read_json(out / "summary.json") or {}, **info)
    for r in rows:
        if r.status.endswith(finer_tets.OTHER_STATUS):
            kept[f"time.{r.name}"] = kept.get(f"time.{r.name}", 0.0) + r.wall_s
    write_json(out / "summary.json", kept)
    report.write_report(out, rows=rows)
    return RunResult(out=out, rows=rows)


def _attempts(source, out, config, *, until, only, force, hooks, memo) -> RunResult:
    """:func:`run` without the attempt from finer tets for the targets: the attempts on ever finer tet
    meshes that failures of the polycube route ask for, from ``memo`` ("file", None, or a refinement)."""
    prior: list = []  # rows of the attempts on coarser tet meshes (summary, report and stage table)
    while True:
        side = _Side()
        try:
            return _run(source, out, config, until=until, only=only, force=force, hooks=hooks, memo=memo,
                        prior=prior, side=side)
        except _RefineTets as exc:
            write_json(Path(out) / TET_REFINEMENT_FILE, exc.memo)
            getattr(hooks, "refine_tets", lambda *_: None)(exc.memo)  # optional hook
            prior = exc.rows
            memo = exc.memo  # its count grows by one per attempt: the loop ends
        finally:
            side.close()


class _Side:
    """The grid route running alongside (:mod:`pipeline.alongside`) in one attempt of a run, if any, and
    whether the run came to need it."""

    def __init__(self):
        self.route: alongside.GridAlongside | None = None
        self.needed = False

    def made(self, folder, key) -> bool:
        """Whether the route stored the stage of cache ``key`` in ``folder`` in this run."""
        return self.route is not None and self.route.made.get(str(folder)) == key

    def close(self):
        """Keep what the route stored if the run needed it and it finished; else stop it and remove it."""
        if self.route is not None and not (self.needed and self.route.finished):
            self.route.discard()


def _run(source, out, config, *, until, only, force, hooks, memo, prior, side) -> RunResult:
    """:func:`run` on one tet mesh (``memo``: the refinement to apply, "file" for the remembered one if it
    fits, or None; ``side``: the :class:`_Side` of this attempt); raises :class:`_RefineTets` when the
    polycube route should be tried again on a finer one."""
    chosen, runnable = plan(until, only)
    full_run = until is None and only is None  # a full run ends with report.html
    hooks.start("input")
    t0 = time.perf_counter()
    inp = io.load_input(source, **config["input"])
    t_input = time.perf_counter() - t0
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache.clean_temporaries(out)
    arrays = _Arrays()
    digests: dict[str, str] = {}
    rows = []

    in_arrays = stage_store.result_arrays(inp)
    in_digests = {k: cache.array_digest(v) for k, v in in_arrays.items()}
    key = cache.stage_key("input", INPUT_VERSION, config["input"], in_digests)
    folder = out / folder_name(0, "input")
    state = cache.verify(folder, key)
    flat = reports.flatten("input", inp.metrics)
    if state != "fresh":
        w = cache.StageWriter(folder)
        try:
            write_json(w.tmp / "metrics.json", dict(flat, wall_s=t_input))
            write_obj(w.tmp / "input.obj", inp.V, inp.F)
            w.commit({"stage": "input", "key": key, "outputs": in_digests, "params": config["input"]})
        except BaseException:
            w.abort()
            raise
    arrays.mem.update({f"input.{k}": v for k, v in in_arrays.items()})
    digests.update({f"input.{k}": d for k, d in in_digests.items()})
    row = StageRow("input", "computed" if state != "fresh" else "cached", t_input, folder, flat)
    rows.append(row)
    hooks.end(row)

    config = grid_follows_voxelize(config)
    tet = registry.TET_STAGE
    base_tets = config.get(tet)
    route = route_signature(config)
    if memo == "file":
        memo = _tet_refinement(out, key, base_tets, config["pipeline"]["tet_refinements"], route)
    if memo is not None:
        config = {**config, tet: memo["params"]}
        if not prior:  # a rerun: the attempts on coarser tets ran in the run that refined them
            prior = [_recorded_row(out, r) for r in memo.get("attempts", ())]
    refined = {k: v for k, v in (memo or {}).items() if k.startswith(("pipeline.", "finer_tets."))}
    tet_refinements_left = config["pipeline"]["tet_refinements"] - refined.get("pipeline.tet_refinements", 0)
    input_key = key

    def refine_tets(stage_name, error, attempt_rows):
        """The :class:`_RefineTets` for a failure of ``stage_name`` on the current tet mesh, or None (no
        refinement left, the tet mesh not computed in this run, or the finer mesh would be too large)."""
        tets = next((r for r in rows if r.name == tet), None)
        if (tet_refinements_left <= 0 or stage_name not in registry.FALLBACK_REPLACES or tets is None
                or tet not in runnable):
            return None
        finer = registry.refine_tets(config[tet], tets.metrics, config["pipeline"]["refine_max_tets"])
        if finer is None:
            return None
        finer, factor = finer
        memo = {"input_key": input_key, "base": base_tets, "route": route, "params": finer,
                "pipeline.tet_refinements": refined.get("pipeline.tet_refinements", 0) + 1,
                "pipeline.tet_edge_factor": refined.get("pipeline.tet_edge_factor", 1.0) * factor,
                "pipeline.refined_after": error if error.startswith(f"{stage_name}:") else f"{stage_name}: {error}",
                "attempts": [_row_record(r) for r in prior + rows + attempt_rows]}
        return _RefineTets(memo, prior + rows + attempt_rows)

    fallback = None  # {"fallback.stage": ..., ...} once the grid mesher stands in for the polycube route
    may_fall_back = (config["pipeline"]["fallback"] == "grid"
                     and chosen[-1].name not in registry.FALLBACK_REPLACES
                     and registry.FALLBACK_REPLACES[-1] in {s.name for s in chosen})
    runnable = set(runnable)
    stages_ = list(chosen)

    def grid_chain():
        """The stages still to run once the grid mesher stands in for the polycube route (a stage that
        failed on the polycube route's mesh runs again, on the grid mesh)."""
        done = {r.name for r in rows if not r.status.startswith("failed")}
        return [s for s in registry.with_fallback(tuple(chosen)) if s.name not in done]

    def fall_back(row):
        """Record the failed stage's ``row``, tell the hooks, and return the grid chain to run on."""
        rows.append(row)
        getattr(hooks, "fallback", lambda *_: None)(row.name, fallback)  # optional hook
        runnable.add(registry.FALLBACK.name)
        return grid_chain()

    refinements_left = config["pipeline"]["grid_refinements"]
    contest = None  # the polycube mesh's row while the grid route runs to be compared with it
    contest_info: dict = {}  # the summary's contest.* entries
    target_refinements_left = config["pipeline"]["grid_target_refinements"]
    coarser = None  # (gridmesh row, its parameters, postprocess row, rows before) while a finer grid mesh is made
    finer_info: dict = {}  # the summary's finer_grid.* entries

    def wants_contest(stage_name, row) -> bool:
        """Whether the polycube mesh of ``row`` (a :data:`registry.FALLBACK_AFTER` stage that meets the
        bounds) is poor enough to be compared with the grid mesh."""
        return (may_fall_back and fallback is None and contest is None and stage_name in registry.FALLBACK_AFTER
                and bool(_contest_reasons(row.metrics, config["pipeline"])))

    def start_contest(row):
        """Hold the polycube mesh's ``row`` aside and return the grid route's chain."""
        nonlocal contest
        contest = row
        contest_info["contest.reason"] = " and ".join(_contest_reasons(row.metrics, config["pipeline"]))
        getattr(hooks, "contest", lambda *_: None)(contest_info)  # optional hook
        runnable.add(registry.FALLBACK.name)
        chain = list(registry.with_fallback(tuple(chosen)))
        return chain[[s.name for s in chain].index(registry.FALLBACK.name):]

    def settle_contest(grid_row, error=None):
        """Keep the better of the polycube mesh (``contest``) and the grid mesh (``grid_row``; None when
        the grid route failed with ``error``) in the stage's folder, the other in its runner-up twin."""
        nonlocal fallback
        poly = contest
        grid_wins = grid_row is not None and targets.closer(grid_row.metrics, poly.metrics, config["pipeline"])
        winner, loser = (grid_row, poly) if grid_wins else (poly, grid_row)
        main = keep_in_main(poly.name, winner.folder)
        runner_up = reports.runner_up_folder(main)
        contest_info["contest.kept"] = "grid" if grid_wins else "polycube"
        contest_info["contest.runner_up_folder"] = runner_up.name
        if grid_row is None:
            contest_info["contest.grid_error"] = error
        else:
            contest_info.update({f"contest.runner_up.{m}": loser.metrics[m] for m in targets.OTHER_MESH_METRICS
                                 if m in loser.metrics})
        if grid_wins:
            rows.append(dataclasses.replace(poly, status=f"{poly.status} (runner-up)", folder=runner_up, metrics={}))
            fallback = _fallback_info(poly.name, "GridMeshBetter", _contest_verdict(grid_row, poly))
        else:
            rows[:] = [dataclasses.replace(r, status=f"{r.status} (runner-up)", metrics={})
                       if r.name == registry.FALLBACK.name and not r.status.startswith("failed") else r
                       for r in rows]
            if grid_row is not None:
                rows.append(dataclasses.replace(grid_row, status=f"{grid_row.status} (runner-up)", folder=runner_up,
                                                metrics={}))
        kept = dataclasses.replace(winner, folder=main)
        rows.append(kept)
        getattr(hooks, "contest", lambda *_: None)(contest_info)
        hooks.end(kept)

    def finer_grid_chain():
        """The grid route's chain with :func:`registry.grid_target_factor` x the cell size, when the
        run's mesh, just filed, is a grid mesh that :func:`_finer_grid_reason` finds short of a target a
        finer grid comes nearer and ``pipeline.grid_target_refinements`` allows it (the coarser mesh is
        held aside); else None."""
        nonlocal config, coarser, target_refinements_left
        kept = rows[-1]
        reason = _finer_grid_reason(kept.metrics, config["pipeline"])
        if (fallback is None or coarser is not None or target_refinements_left <= 0 or not reason
                or kept.name not in registry.FALLBACK_AFTER or registry.FALLBACK.name not in runnable):
            return None
        target_refinements_left -= 1
        grid = next(r for r in reversed(rows) if r.name == registry.FALLBACK.name)
        coarser = (grid, config[registry.FALLBACK.name], kept, len(rows))
        factor = registry.grid_target_factor(kept.metrics.get("hex.hausdorff_rel"),
                                             config["pipeline"]["contest_hausdorff"])
        finer = registry.refine_fallback(config[registry.FALLBACK.name], grid.metrics, factor=factor)
        config = {**config, registry.FALLBACK.name: finer}
        finer_info.update({"finer_grid.reason": reason, "finer_grid.cell_factor": factor})
        getattr(hooks, "finer_grid", lambda *_: None)(finer_info)  # optional hook
        chain = list(registry.with_fallback(tuple(chosen)))
        return chain[[s.name for s in chain].index(registry.FALLBACK.name):]

    def settle_finer(row, error=None):
        """Keep the nearer to the targets of the coarser grid mesh (``coarser``) and the finer one (``row``,
        filed; None when the finer grid route failed with ``error``) in the gridmesh and postprocess
        folders, the other one in their :data:`reports.OTHER_GRID` twins."""
        nonlocal config
        coarse_grid, coarse_params, coarse, start = coarser
        finer_rows = rows[start:]
        fine_grid = next((r for r in finer_rows if r.name == registry.FALLBACK.name), None)
        finer_wins = row is not None and targets.closer(row.metrics, coarse.metrics, config["pipeline"])
        if finer_wins:
            winners, losers = (fine_grid, row), (coarse_grid, coarse)
        else:
            winners, losers = (coarse_grid, coarse), finer_rows
            config = {**config, registry.FALLBACK.name: coarse_params}
        kept = {id(r): dataclasses.replace(r, folder=keep_in_main(r.name, r.folder)) for r in winners}
        finer_info["finer_grid.kept"] = "finer" if finer_wins else "coarser"
        finer_info["finer_grid.other_folder"] = reports.other_grid_folder(kept[id(winners[1])].folder).name
        if row is None:
            finer_info["finer_grid.error"] = error
        else:
            other = coarse if finer_wins else row
            finer_info.update({f"finer_grid.other.{m}": other.metrics[m] for m in targets.OTHER_MESH_METRICS
                               if m in other.metrics})

        def filed(r):
            if id(r) in kept:
                return kept[id(r)]
            if any(r is loser for loser in losers) and not r.status.startswith("failed"):
                return dataclasses.replace(r, status=f"{r.status} (other grid)", metrics={},
                                           folder=reports.other_grid_folder(reports.main_folder(r.folder)))
            return r

        rows[:] = [filed(r) for r in rows]
        getattr(hooks, "finer_grid", lambda *_: None)(finer_info)
        if row is not None:
            hooks.end(filed(row))

    def keep_in_main(stage_name, folder) -> Path:
        """Move the kept mesh of ``stage_name`` from ``folder`` into the stage's main folder (swapped with
        its runner-up twin: the kept mesh is where users and reruns look first) and make it the stage's
        outputs, for the digests and arrays that later stages read; returns the main folder."""
        main = reports.main_folder(folder)
        if folder != main:
            cache.swap_folders(folder, main)
        arrays.use_folder(stage_name, main)
        digests.update({f"{stage_name}.{k}": d for k, d in cache.read_manifest(main)["outputs"].items()})
        return main

    def finish(stage_name, row) -> list | None:
        """File a stage's ``row`` (computed or cached); returns the stages to run instead of the rest of
        the chain, or None to go on."""
        if coarser is not None and stage_name in registry.FALLBACK_AFTER:
            rows.append(row)
            settle_finer(row)
            return None
        if contest is not None and stage_name in registry.FALLBACK_AFTER:
            settle_contest(row)
            return finer_grid_chain()
        if may_fall_back and fallback is None and contest is None and too_poor(stage_name, row, row.folder, key):
            return fall_back(StageRow(stage_name, "failed", row.wall_s, row.folder))
        if wants_contest(stage_name, row):
            return start_contest(row)
        if row.folder != reports.main_folder(row.folder) and coarser is None:
            # an earlier comparison's runner-up is this run's mesh, or the grid route's (a fallback's
            # mesh), or the other grid mesh of an earlier distance refinement
            alongside_made = side.made(row.folder, key)
            row = dataclasses.replace(row, folder=keep_in_main(stage_name, row.folder))
            if alongside_made:  # the twin now holds the polycube mesh it replaced: gone, as without the child
                shutil.rmtree(reports.runner_up_folder(row.folder), ignore_errors=True)
        rows.append(row)
        hooks.end(row)
        return finer_grid_chain()

    def too_poor(stage_name, row, folder, key) -> bool:
        """Whether ``row`` is a stage of :data:`registry.FALLBACK_AFTER` on the polycube route whose mesh
        breaks a bound of :data:`registry.QUALITY_BOUNDS`; if so, the failure is remembered for its cache
        key and set as the run's fallback reason (the grid mesher then takes over)."""
        nonlocal fallback
        broken = _broken_bounds(row.metrics, config["pipeline"])
        if stage_name not in registry.FALLBACK_AFTER or not broken:
            return False
        exc = LowQualityError(f"{stage_name}: the polycube mesh's {' and '.join(broken)}")
        measured = {m: row.metrics[m] for m in registry.QUALITY_BOUNDS if m in row.metrics}
        stage_store.remember_failure(folder, key, exc, row.wall_s, metrics=measured)
        fallback = _fallback_info(stage_name, type(exc).__name__, str(exc))
        return True

    def refine_grid(row, error):
        """A stage after the grid mesher failed on its mesh (``row``, recorded; ``error`` its message): the
        grid mesher's chain again, with finer cells."""
        nonlocal config, refinements_left
        refinements_left -= 1
        grid = next(r for r in rows if r.name == registry.FALLBACK.name)
        finer = registry.refine_fallback(config[registry.FALLBACK.name], grid.metrics)
        config = {**config, registry.FALLBACK.name: finer}
        rows.remove(grid)
        rows.append(row)
        fallback["fallback.grid_refinements"] = fallback.get("fallback.grid_refinements", 0) + 1
        fallback["fallback.refined_after"] = error if error.startswith(f"{row.name}:") else f"{row.name}: {error}"
        getattr(hooks, "refine", lambda *_: None)(row.name, error)  # optional hook
        chain = list(registry.with_fallback(tuple(chosen)))
        return chain[[s.name for s in chain].index(registry.FALLBACK.name):]

    def wants_alongside(stage_name) -> bool:
        """Whether the grid route should start alongside the polycube mesh's ``stage_name``: its raw mesh
        has inverted hexes, so the run will likely need the grid mesh (:mod:`pipeline.alongside`)."""
        return (config["pipeline"]["grid_alongside"] and side.route is None and may_fall_back and fallback is None
                and contest is None and stage_name in registry.FALLBACK_AFTER and raw_inverted() > 0)

    def raw_inverted() -> float:
        return max((float(r.metrics.get(registry.RAW_INVERTED, 0)) for r in rows), default=0.0)

    def start_alongside(stage_name, folder):
        """Start the grid route in a child process; its postprocess goes to the twin of ``folder`` (the
        folder the polycube mesh's takes)."""
        grid = registry.FALLBACK
        post = next(s for s in registry.with_fallback(tuple(chosen)) if s.name == stage_name)
        own = {arg: ref for arg, ref in post.inputs.items() if not ref.startswith(f"{grid.name}.")}
        main = reports.main_folder(folder)
        twin = reports.runner_up_folder(main) if folder == main else main
        side.route = alongside.start(
            grid, config[grid.name], {a: arrays.get(r) for a, r in grid.inputs.items()},
            {a: digests[r] for a, r in grid.inputs.items()}, out / _folder(grid),
            post, config[post.name], {a: arrays.get(r) for a, r in own.items()},
            {a: digests[r] for a, r in own.items()}, twin)
        if side.route is not None:
            getattr(hooks, "alongside", lambda *_: None)(int(raw_inverted()))  # optional hook

    index = 0
    while index < len(stages_):
        stage = stages_[index]
        index += 1
        if side.route is not None and (contest is not None or fallback is not None):
            side.needed = True  # the grid route's stages come now: from the child, once it is done
            side.route.wait()
        params = config[stage.name]
        inputs = {arg: digests[ref] for arg, ref in stage.inputs.items()}
        key = cache.stage_key(stage.name, stage.version, params, inputs)
        folder = out / _folder(stage)
        if stage.name in registry.FALLBACK_AFTER or stage.name == registry.FALLBACK.name:
            folder, state = _pick_folder(folder, key, taken=contest.folder if contest is not None else None,
                                         other_grid=coarser is not None)
        else:
            state = cache.verify(folder, key)
        made_alongside = side.made(folder, key)
        recompute = stage.name in runnable and ((force and not made_alongside) or state != "fresh")
        can_fall_back = (may_fall_back and fallback is None and contest is None
                         and stage.name in registry.FALLBACK_REPLACES + registry.FALLBACK_AFTER)
        can_refine = (fallback is not None and refinements_left > 0 and stage.name != registry.FALLBACK.name
                      and coarser is None and any(r.name == registry.FALLBACK.name for r in rows))
        if not recompute and state == "stale" and stage.name == registry.FALLBACK.name:
            state = _refined_grid_state(out, folder, stage, params, inputs)
        if not recompute:
            if (state != "fresh" and can_fall_back
                    and cache.read_manifest(out / _folder(registry.FALLBACK)) is not None):
                # a rerun of a later stage of a run that fell back: the grid mesher's chain, from the cache
                fallback = _earlier_fallback(out, stage.name)
                stages_, index = grid_chain(), 0
                continue
            if state != "fresh":
                raise ConfigError(
                    f"stage {stage.name} is {state} in {out}; run it first (hexcube run --until {stage.name})."
                )
            man = cache.read_manifest(folder)
            arrays.use_folder(stage.name, folder)
            digests.update({f"{stage.name}.{k}": d for k, d in man["outputs"].items()})
            row = StageRow(stage.name, "computed alongside" if made_alongside else "cached",
                           float(reports.read_metrics(folder).get("wall_s", 0.0)), folder, reports.read_metrics(folder))
            instead = finish(stage.name, row)
            if instead is not None:
                stages_, index = instead, 0
            continue
        if state == "corrupt":
            cache.warn_corrupt(stage.name, folder)
        can_refine_tets = tet_refinements_left > 0 and stage.name in registry.FALLBACK_REPLACES
        known = (stage_store.known_failure(folder, key)
                 if (can_fall_back or can_refine or can_refine_tets or contest is not None or coarser is not None)
                 and not force else None)
        if (known is not None and known["type"] == LowQualityError.__name__
                and not _broken_bounds(known.get("metrics", {}), config["pipeline"])):
            known = None  # a mesh too poor for earlier bounds, not for these
        if known is not None:  # this stage failed on these very inputs before: straight to what follows
            row = StageRow(stage.name, "failed (cached)", known["wall_s"], folder)
            retry = refine_tets(stage.name, known["error"], [row])
            if retry is not None:
                raise retry
        if known is not None and coarser is not None:  # the finer grid failed here before: the coarser one stays
            rows.append(row)
            settle_finer(None, known["error"])
            stages_, index = [], 0
            continue
        if known is not None and contest is not None:  # the grid route failed here before: the polycube mesh stays
            rows.append(row)
            settle_contest(None, known["error"])
            stages_, index = [], 0
            continue
        if known is not None and (can_fall_back or can_refine):
            if can_fall_back:
                fallback = _fallback_info(stage.name, known["type"], known["error"])
                stages_, index = fall_back(row), 0
            else:
                stages_, index = refine_grid(row, known["error"]), 0
            continue
        if wants_alongside(stage.name):
            start_alongside(stage.name, folder)
        hooks.start(stage.name)
        kwargs = {arg: arrays.get(ref) for arg, ref in stage.inputs.items()}
        t0 = time.perf_counter()
        try:
            result = stage.func(**kwargs, **params)
        except HexcubeError as exc:
            failure = {"failed.stage": stage.name, "failed.error": str(exc), "failed.type": type(exc).__name__}
            wall = time.perf_counter() - t0
            retry = refine_tets(stage.name, str(exc), [StageRow(stage.name, "failed", wall, folder)])
            if retry is not None:
                stage_store.remember_failure(folder, key, exc, wall)
                raise retry from None
            if coarser is not None:  # the finer grid route failed: the coarser grid mesh stays
                stage_store.remember_failure(folder, key, exc, wall)
                rows.append(StageRow(stage.name, "failed", wall, folder))
                settle_finer(None, str(exc))
                stages_, index = [], 0
                continue
            if contest is not None:  # the grid route failed: the polycube mesh stays
                stage_store.remember_failure(folder, key, exc, wall)
                rows.append(StageRow(stage.name, "failed", wall, folder))
                settle_contest(None, str(exc))
                stages_, index = [], 0
                continue
            if can_fall_back:
                # the polycube route failed: the grid mesher takes over, the reason is kept in the summary
                fallback = _fallback_info(stage.name, type(exc).__name__, str(exc))
                stage_store.remember_failure(folder, key, exc, wall)
                stages_, index = fall_back(StageRow(stage.name, "failed", wall, folder)), 0
                continue
            if can_refine:  # e.g. hexes stay inverted in a part thinner than a grid cell: a finer grid
                stage_store.remember_failure(folder, key, exc, wall)
                stages_, index = refine_grid(StageRow(stage.name, "failed", wall, folder), str(exc)), 0
                continue
            # keep what was done and say where it stopped (reports and benchmarks read this)
            write_summary(out, _shown(prior, rows),
                          failure={**refined, **(fallback or {}), **contest_info, **finer_info, **failure})
            if full_run:
                report.write_report(out, rows=_shown(prior, rows))
            raise
        wall = time.perf_counter() - t0
        res_arrays, out_digests, flat = stage_store.store(stage, result, kwargs, params, key, inputs, folder, wall)
        for k, v in res_arrays.items():
            arrays.mem[f"{stage.name}.{k}"] = v
        digests.update({f"{stage.name}.{k}": d for k, d in out_digests.items()})
        status = "recomputed (corrupt)" if state == "corrupt" else "computed"
        row = StageRow(stage.name, status, wall, folder, dict(flat, wall_s=wall))
        instead = finish(stage.name, row)
        if instead is not None:
            stages_, index = instead, 0
    write_summary(out, _shown(prior, rows), failure={**refined, **(fallback or {}), **contest_info, **finer_info})
    if full_run:
        report.write_report(out, rows=_shown(prior, rows))
    return RunResult(out=out, rows=_shown(prior, rows))


def _shown(prior, rows):
    """The rows of the attempts on coarser tet meshes, then this attempt's after its input row (the input
    is read once per attempt but is the same)."""
    return prior + rows[1:] if prior else rows


def _broken_bounds(metrics, options, bounds=None) -> list[str]:
    """What a polycube mesh with these ``metrics`` breaks of ``bounds`` (metric -> (``pipeline`` option,
    "min" or "max"); default :data:`registry.QUALITY_BOUNDS`) under the ``pipeline`` ``options``, one
    phrase each ("hex.min_scaled_jacobian 0.01 is below pipeline.min_polycube_sj = 0.05"); empty when it
    meets them all (or they are 0, no bound)."""
    broken = []
    for metric, (option, kind) in (registry.QUALITY_BOUNDS if bounds is None else bounds).items():
        bound, value = options.get(option, 0), metrics.get(metric)
        if value is None or not bound > 0:
            continue
        if value < bound if kind == "min" else value > bound:
            broken.append(f"{metric} {value:.3g} is {'below' if kind == 'min' else 'above'} pipeline.{option} = {bound:g}")
    return broken


#: the polycube mesh's figures that make it meet the grid mesh: metric -> (``pipeline`` option, "min" when a
#: value below the option does, "max" when one above it does)
CONTEST_BOUNDS = {"hex.min_scaled_jacobian": ("compare_grid_below", "min"),
                  "hex.mean_scaled_jacobian": ("compare_grid_mean_below", "min"),
                  "hex.hausdorff_rel": ("compare_grid_hausdorff_above", "max")}


def _finer_grid_reason(metrics, options) -> str:
    """Why a grid mesh with these ``metrics`` is made again finer under the ``pipeline`` ``options``
    (``grid_target_refinements``): it has no inverted hex and meets the min scaled Jacobian target
    (``contest_min_sj``) but not the mean one (``contest_mean_sj``: a finer grid leaves a smaller share of
    its hexes in the boundary layer) or the distance one (``contest_hausdorff``: its staircase comes
    nearer the features); the phrases, or "" when it is not (or ``metrics`` are not a mesh's). A finer
    grid does not lift a minimum (the README), so a min miss does not ask for one."""
    missed = targets.misses(metrics, options)
    if not missed or "hex.inverted" in missed or "hex.min_scaled_jacobian" in missed:
        return ""
    return f"{' and '.join(missed.values())}, the min scaled Jacobian target met"


def _contest_reasons(metrics, options) -> list[str]:
    """Why a polycube mesh with these ``metrics`` is compared with the grid mesh under the ``pipeline``
    ``options`` (:data:`CONTEST_BOUNDS`), one phrase each; empty when it is not (or the options are 0)."""
    return _broken_bounds(metrics, options, CONTEST_BOUNDS)


def grid_follows_voxelize(config) -> dict:
    """``config`` with the grid mesher's cell size, count and minimum count taken from voxelize's when the
    grid mesher sets none of them (:data:`registry.SIZE_PARAMS`) and voxelize sets one: the hex size or
    count a run asks for holds for whichever mesher makes its mesh (the fallback, or the grid mesh a
    poor polycube mesh is compared with)."""
    grid, vox = config.get(registry.FALLBACK.name), config.get("voxelize")
    if grid is None or vox is None or any(grid.get(k, 0) > 0 for k in registry.SIZE_PARAMS):
        return config
    if not any(vox.get(k, 0) > 0 for k in registry.SIZE_PARAMS):
        return config
    return {**config, registry.FALLBACK.name: dict(grid, **{k: vox.get(k, 0) for k in registry.SIZE_PARAMS})}


def _contest_verdict(grid_row, poly_row) -> str:
    """``fallback.error`` of a run that kept the grid mesh because it beat the polycube mesh."""
    def figures(m):
        haus = m.get("hex.hausdorff_rel")
        return (f"min SJ {m['hex.min_scaled_jacobian']:.3f}, mean {m['hex.mean_scaled_jacobian']:.3f}"
                + ("" if haus is None else f", Hausdorff {100 * haus:.2f} %"))

    return (f"{poly_row.name}: the grid mesh ({figures(grid_row.metrics)}) beats the polycube mesh "
            f"({figures(poly_row.metrics)})")


def _pick_folder(folder, key, taken=None, other_grid=False) -> tuple[Path, str]:
    """(folder, its cache state) of a :data:`registry.FALLBACK_AFTER` stage or the grid mesher for ``key``:
    ``folder`` or its runner-up or other-grid twin, whichever holds it; else, with ``other_grid`` (the
    finer grid mesh of a distance refinement), the other-grid twin; else the one of ``folder`` and its
    runner-up twin that is not ``taken`` (by the other route's mesh, in a comparison), ``folder`` first."""
    twin, other = reports.runner_up_folder(folder), reports.other_grid_folder(folder)
    states = {candidate: cache.verify(candidate, key) for candidate in (folder, twin, other)}
    fresh = [candidate for candidate, state in states.items() if state == "fresh"]
    pick = fresh[0] if fresh else other if other_grid else twin if taken == folder else folder
    return pick, states[pick]


def _tet_refinement(out, input_key, base_params, allowed, route):
    """The remembered tet refinement of run folder ``out`` (:data:`TET_REFINEMENT_FILE`) when it was made
    for this input (its stage key), these tetrahedralize parameters and this polycube route
    (:func:`route_signature`), in at most ``allowed`` refinements, else None."""
    memo = read_json(Path(out) / TET_REFINEMENT_FILE)
    ok = (memo is not None and memo.get("input_key") == input_key and memo.get("base") == base_params
          and memo.get("route") == route and memo.get("pipeline.tet_refinements", 0) <= allowed)
    return memo if ok and isinstance(memo.get("params"), dict) else None


def route_signature(config) -> str:
    """Digest of the versions and parameters of the stages whose failure refines the tet mesh
    (:data:`registry.FALLBACK_REPLACES`) and of those before them, the tet stage's parameters excepted
    (the remembered refinement keeps them as its base). A remembered refinement holds only for the
    code and parameters it was made with: once a change lets the coarse tet mesh through, a rerun must
    find that out as a fresh run does (the bench's cinolib_bunny kept its finer tet mesh through passes
    over one cache after its coarse polycube no longer failed, and a fresh bench meshed it otherwise)."""
    chain = registry.stages()
    names = [s.name for s in chain]
    last = max((names.index(n) for n in registry.FALLBACK_REPLACES if n in names), default=len(names) - 1)
    route = {s.name: (s.version, None if s.name == registry.TET_STAGE else config.get(s.name))
             for s in chain[:last + 1]}
    return cache.stage_key("route", 1, route, {})


def _row_record(row) -> dict:
    """``row`` as the refinement record keeps an attempt on coarser tets (:func:`_recorded_row`)."""
    return {"name": row.name, "status": row.status, "wall_s": row.wall_s, "folder": row.folder.name,
            "metrics": row.metrics}


def _recorded_row(out, record) -> StageRow:
    """The :class:`StageRow` of an attempt on coarser tets from its ``record`` (:func:`_row_record`), for
    a rerun from the refinement: its summary, report and stage table count that attempt's time as a fresh
    run's do (the bench's cached passes would count the finer attempt only). It shows as cached."""
    status = record["status"] if "cached" in record["status"] else (
        "failed (cached)" if record["status"].startswith("failed") else "cached")
    return StageRow(record["name"], status, float(record["wall_s"]), Path(out) / record["folder"],
                    dict(record.get("metrics", {})))


def adopt_tet_refinement(memo: dict, config) -> dict:
    """The remembered tet refinement ``memo`` made to hold for ``config``'s route (:func:`route_signature`),
    for a run that starts on purpose from another run's tet mesh: the bench's repair-off mode starts from
    its repair-on mode's, whose route differs by ``repair.enabled``; without this it would make and try
    coarse tets of its own, and the two modes would compare on different tets. The other run's attempts
    on coarser tets are not this run's: their times stay out of its summary, and so does its comparison
    of them (``finer_tets.*``)."""
    return {**{k: v for k, v in memo.items() if k != "attempts" and not k.startswith("finer_tets.")},
            "route": route_signature(config)}


def _refined_grid_state(out, folder, stage, params, inputs) -> str:
    """"fresh" when ``folder`` holds the refined grid mesh of the run that fell back, or the finer grid mesh
    that it kept for the distance (its parameters differ from ``params`` only in
    :data:`registry.REFINED_PARAMS`, on the same inputs), else "stale": a rerun of a later stage alone
    then uses it (the refined size is known only from that run)."""
    man = cache.read_manifest(folder)
    refined = (reports.read_fallback(out).get("fallback.grid_refinements")
               or reports.read_finer_grid(out).get("finer_grid.kept") == "finer")
    if man is None or not refined:
        return "stale"
    theirs = man.get("params", {})

    def fixed(p):
        return {k: v for k, v in p.items() if k not in registry.REFINED_PARAMS}

    if fixed(theirs) != fixed(params):
        return "stale"
    return cache.verify(folder, cache.stage_key(stage.name, stage.version, theirs, inputs))


def _fallback_info(stage_name, error_type, error) -> dict:
    """The ``fallback.*`` entries of a run in which ``stage_name`` failed and the grid mesher took over."""
    return {"fallback.used": "grid", "fallback.stage": stage_name, "fallback.error": error,
            "fallback.type": error_type}


def _earlier_fallback(out, stage_name) -> dict:
    """The ``fallback.*`` entries of the run that fell back, for a rerun of a later stage."""
    return reports.read_fallback(out) or _fallback_info(stage_name, "", "(an earlier run)")


def _folder(stage) -> str:
    """``NN_stage``; the grid mesher takes the number of the last stage it replaces (mapback's), so the
    stages after it keep theirs."""
    names = [s.name for s in registry.stages()]
    position = names.index(registry.FALLBACK_REPLACES[-1] if stage is registry.FALLBACK else stage.name)
    return folder_name(position + 1, stage.name)


def write_summary(out, rows, failure=None):
    """``summary.json``: every stage's metrics plus ``time.<stage>`` wall times (and the failure or the
    fallback, if any). A stage that ran twice (it failed on a grid mesh, then ran on the refined one)
    counts with both times."""
    summary = dict(failure or {})
    for r in rows:
        m = dict(r.metrics)
        m.pop("wall_s", None)
        summary.update(m)
        summary[f"time.{r.name}"] = summary.get(f"time.{r.name}", 0.0) + r.wall_s
    write_json(Path(out) / "summary.json", summary)


def status(out, config):
    """Per stage: (name, state, metrics) with state fresh / stale / missing / corrupt, without computing."""
    out = Path(out)
    rows = []
    man = cache.read_manifest(out / folder_name(0, "input"))
    if man is None:
        return [("input", "missing", {})] + [(s.name, "missing", {}) for s in registry.stages()]
    digests = {f"input.{k}": d for k, d in man["outputs"].items()}
    rows.append(("input", "fresh", reports.read_metrics(out / folder_name(0, "input"))))
    memo = _tet_refinement(out, man.get("key"), config.get(registry.TET_STAGE), config["pipeline"]["tet_refinements"],
                           route_signature(config))
    if memo is not None:  # the last run refined the tet mesh
        config = {**config, registry.TET_STAGE: memo["params"]}
    config = grid_follows_voxelize(config)
    broken = False
    chain = registry.stages()
    if reports.read_fallback(out):
        chain = registry.with_fallback(chain)  # the last run fell back to the grid mesher
    for stage in chain:
        folder = out / _folder(stage)
        if broken:
            rows.append((stage.name, "missing" if cache.read_manifest(folder) is None else "stale",
                         reports.read_metrics(folder)))
            continue
        inputs = {arg: digests.get(ref, "?") for arg, ref in stage.inputs.items()}
        key = cache.stage_key(stage.name, stage.version, config[stage.name], inputs)
        state = cache.verify(folder, key)
        if state == "stale" and stage.name == registry.FALLBACK.name:  # the refined grid of the last run
            state = _refined_grid_state(out, folder, stage, config[stage.name], inputs)
        rows.append((stage.name, state, reports.read_metrics(folder)))
        if state == "fresh":
            digests.update({f"{stage.name}.{k}": d for k, d in cache.read_manifest(folder)["outputs"].items()})
        else:
            broken = True
    return rows


class _NoHooks:
    def start(self, name):
        pass

    def end(self, row):
        pass
