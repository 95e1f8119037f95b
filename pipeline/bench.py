"""Batch benchmark runs: every model with and without label repair, one dask task per (model, mode).

Layout of ``--out``: ``<model>/repair_on/`` and ``<model>/repair_off/`` are ordinary run folders (the
cache makes a rerun cheap); the stages up to and including ``label`` of ``repair_on`` are hard-linked
(or copied) into ``repair_off`` so the second mode starts from cache hits. The run folders are the
only state the tasks share. ``results.csv``, ``results.json``, ``RESULTS.md`` and the plots sit in
``--out``; every value in them is read from the runs' ``summary.json``.

Peak memory is the peak resident set size of the task: the worker resets its high-water mark
(``echo 5 > /proc/self/clear_refs``) before the task and reads ``VmHWM`` from ``/proc/self/status``
after it, so it covers numpy and native code (TetWild, HiGHS). Where clear_refs is unavailable it
falls back to ``resource.getrusage(RUSAGE_SELF).ru_maxrss``, the peak since the worker started.
"""
from __future__ import annotations

import json
import os
import resource
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import cache, config as config_mod, io, registry, report, runner
from .errors import ConfigError
from .bench_results import REMEMBERED_PEAK, write_results
from .files import write_json

SHARED_UNTIL = "label"              # stages up to here do not depend on repair.enabled
MODE_DIRS = {"on": "repair_on", "off": "repair_off", "single": "run"}
PEAK_VMHWM = "VmHWM after clear_refs reset (per task)"
PEAK_MAXRSS = "ru_maxrss (peak since worker start)"
PEAK_FILE = "bench_peak.json"  # in a run folder: the peak of the last bench task that computed a stage


@dataclass
class BenchResult:
    out: Path
    records: list                   # one dict per (model, mode), in model then mode order
    modes: tuple
    note: str                       # why only one mode ran, or ""
    files: dict = field(default_factory=dict)   # "csv", "json", "md", plots -> Path


def find_models(paths) -> list[tuple[str, str]]:
    """``(name, source)`` of every mesh file given or inside a given folder (not recursive), sorted.

    No path means the built-in default model. Names are file stems; a repeated stem gets its
    parent folder's name prefixed.
    """
    exts = io.SURFACE_EXTS | io.TET_EXTS
    if not paths:
        return [("default", io.BUILTIN)]
    files = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.is_file() and q.suffix.lower() in exts)
            if not found:
                raise ConfigError(f"folder {p} holds no mesh files ({', '.join(sorted(exts))}).")
            files += found
        elif p.is_file():
            files.append(p)
        else:
            raise ConfigError(f"model {p} does not exist.")
    stems = [f.stem for f in files]
    out, seen = [], set()
    for f in files:
        name = f.stem if stems.count(f.stem) == 1 else f"{f.parent.name}_{f.stem}"
        if name in seen:
            continue  # the same file given twice
        seen.add(name)
        out.append((name, str(f)))
    return out


def plan_modes(until=None) -> tuple[tuple[str, ...], str]:
    """The modes to run (``("on", "off")`` or ``("single",)``) and, for one mode, the reason."""
    chosen, _ = runner.plan(until)
    names = [s.name for s in chosen]
    if "repair" not in names:
        why = "the registry has no repair stage" if "repair" not in registry.names() \
            else f"the runs stop at {names[-1]}, before repair"
        return ("single",), f"one mode only: {why}."
    stage = chosen[names.index("repair")]
    if "enabled" not in config_mod.parameters(stage.func):
        return ("single",), "one mode only: the repair stage has no `enabled` parameter."
    return ("on", "off"), ""


def run_bench(paths=(), *, out="bench", config=None, overrides=(), workers=None, scheduler=None,
              stages_until=None, progress=None) -> BenchResult:
    """Run every model of ``paths`` in every mode, write the result tables and return them.

    Parameters
    ----------
    paths : sequence of path
        Mesh files or folders of mesh files; empty means the built-in model.
    out : path
        Benchmark folder: ``<out>/<model>/repair_on|repair_off/`` plus the result files.
    config : path, optional
        TOML run config (e.g. ``benchmarks/configs/bench.toml``).
    overrides : sequence of str
        ``section.key=value`` overrides; ``repair.enabled`` is set per mode after them.
    workers : int, optional
        Worker processes of the LocalCluster (default: one per model, at most the CPU count).
        ``0`` runs the tasks one by one in the calling process (debugging, monkeypatched registries).
    scheduler : str, optional
        Address ``tcp://host:port`` of a running dask scheduler to use instead of a LocalCluster.
    stages_until : str, optional
        Stop every run after this stage (``hexcube run --until``).
    progress : callable, optional
        Called with each finished record (for a progress display).

    Raises
    ------
    ConfigError
        A config, override, stage name or model path is invalid (checked before anything runs).
    """
    out = Path(out)
    models = find_models(paths)
    modes, note = plan_modes(stages_until)
    chosen, _ = runner.plan(stages_until)
    stage_names = [s.name for s in chosen]
    shared = ["input"] + stage_names[: stage_names.index(SHARED_UNTIL) + 1] if SHARED_UNTIL in stage_names \
        else ["input"] + stage_names
    cfgs = {}
    for mode in modes:
        extra = [] if mode == "single" else [f"repair.enabled={'true' if mode == 'on' else 'false'}"]
        cfgs[mode] = config_mod.load(config, [*overrides, *extra])
    jobs = [
        {"model": name, "source": source, "mode": mode, "run": str(out / name / MODE_DIRS[mode]),
         "until": stages_until, "stages": stage_names, "shared": shared}
        for name, source in models for mode in modes
    ]
    out.mkdir(parents=True, exist_ok=True)
    if workers is None:
        workers = max(1, min(os.cpu_count() or 1, len(models)))
    if workers == 0 and scheduler is None:
        records = _run_in_process(jobs, cfgs, progress)
    else:
        records = _run_on_dask(jobs, cfgs, workers, scheduler, progress)
    order = {(j["model"], j["mode"]): i for i, j in enumerate(jobs)}
    records.sort(key=lambda r: order[(r["model"], r["mode"])])
    for r in records:
        r["run"] = os.path.relpath(r["run"], out)
        r["report"] = f"{r['run']}/{report.REPORT}" if (out / r["run"] / report.REPORT).is_file() else ""
    meta = {"config": str(config) if config else None, "overrides": list(overrides), "until": stages_until,
            "modes": list(modes), "note": note, "workers": workers, "scheduler": scheduler,
            "created": time.strftime("%Y-%m-%d %H:%M:%S"), "code": code_version()}
    files = write_results(out, records, meta)
    return BenchResult(out=out, records=records, modes=modes, note=note, files=files)


def code_version() -> str | None:
    """``git describe``-style id of the hexcube source the stages ran from (``+dirty`` with local edits),
    or None outside a git checkout: benchmark tables name the code that produced them."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "") if head else None


def _run_in_process(jobs, cfgs, progress):
    records, upstream = [], {}
    for job in jobs:
        rec = run_task(job, cfgs[job["mode"]], upstream=upstream.get(job["model"]) if job["mode"] == "off" else None)
        if job["mode"] == "on":
            upstream[job["model"]] = rec
        records.append(rec)
        if progress:
            progress(rec)
    return records


def _run_on_dask(jobs, cfgs, workers, scheduler, progress):
    import logging

    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None, silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        futures, on_future = {}, {}
        for job in jobs:
            up = on_future.get(job["model"]) if job["mode"] == "off" else None
            fut = client.submit(run_task, job, cfgs[job["mode"]], upstream=up, pure=False,
                                key=f"hexcube-{job['model']}-{job['mode']}-{os.urandom(4).hex()}")
            if job["mode"] == "on":
                on_future[job["model"]] = fut
            futures[fut] = job
        records = []
        for fut in as_completed(list(futures)):
            job = futures[fut]
            try:
                rec = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker (KilledWorker) fails this task only
                rec = _crash_record(job, exc)
            records.append(rec)
            if progress:
                progress(rec)
        return records
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_task(job: dict, cfg: dict, *, upstream: dict | None = None) -> dict:
    """Run one (model, mode) in this process and return its record; never raises for a failed run.

    ``upstream`` is the finished record of the model's ``on`` run (for ``off``): its shared stages
    are linked in first, and if it failed in a shared stage this run fails the same way unrun.
    """
    run = Path(job["run"])
    t0 = time.perf_counter()
    if upstream is not None and not upstream["success"] and upstream["failed_stage"] in job["shared"]:
        rec = _record(job, None, t0, (0.0, "not run"), rows=[])
        rec.update(success=False, failed_stage=upstream["failed_stage"],
                   failure=f"{upstream['failure']} (shared stage, same as {MODE_DIRS['on']})")
        return rec
    if upstream is not None:
        share_stages(Path(upstream["run_abs"]), run, job["shared"], config=cfg)
    method = _reset_peak()
    track = _Track()
    failure = None
    try:
        runner.run(job["source"], run, cfg, until=job["until"], hooks=track)
    except Exception as exc:  # noqa: BLE001 - batch boundary: one model's failure must not stop the others
        failure = {"stage": track.current or "after the last stage", "error": type(exc).__name__,
                   "message": str(exc)}
    peak = _remembered_peak(run, (_peak_mb(method), method), any("cached" not in r.status for r in track.rows))
    if failure is not None and run.is_dir():
        # this run's completed stages (and its fallback), not an older run's
        runner.write_summary(run, track.rows, failure=track.fallback_info)
        write_json(run / report.FAILURE, failure)
    elif failure is None:
        (run / report.FAILURE).unlink(missing_ok=True)
    if run.is_dir():
        report.write_report(run, stages=job["stages"], rows=track.rows)
    return _record(job, failure, t0, peak, track.rows)


def share_stages(src, dst, names, *, config=None) -> int:
    """Hard-link (or copy) the committed stage folders ``names`` of run ``src`` into run ``dst``.

    A folder already holding the same cache key is left alone; returns how many were placed. Safe
    with hard links because stage folders are never modified in place (cache.StageWriter swaps in
    new folders). With the tet mesh, its refinement record (:data:`runner.TET_REFINEMENT_FILE`) is
    copied too, made to hold for ``dst``'s ``config`` (:func:`runner.adopt_tet_refinement`) when given,
    or removed from ``dst`` when ``src`` has none: the other mode starts from the same mesh.
    """
    src, dst = Path(src), Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    placed = 0
    for name, folder in report.stage_folders(src):
        if name not in names:
            continue
        man = cache.read_manifest(folder)
        if man is None or cache.verify(folder, man.get("key", "")) != "fresh":
            continue
        target = dst / folder.name
        if (cache.read_manifest(target) or {}).get("key") == man.get("key"):
            continue
        tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.share.", dir=dst))
        shutil.copytree(folder, tmp / "x", copy_function=_link_or_copy)
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp / "x", target)
        shutil.rmtree(tmp, ignore_errors=True)
        placed += 1
    if registry.TET_STAGE in names:  # the shared tet mesh may be a refined one: its parameters go with it
        memo = src / runner.TET_REFINEMENT_FILE
        if memo.is_file():
            record = json.loads(memo.read_text())
            write_json(dst / runner.TET_REFINEMENT_FILE,
                       record if config is None else runner.adopt_tet_refinement(record, config))
        else:
            (dst / runner.TET_REFINEMENT_FILE).unlink(missing_ok=True)
    return placed


def _link_or_copy(a, b):
    try:
        os.link(a, b)
    except OSError:     # another file system, or links not allowed
        shutil.copy2(a, b)


class _Track:
    """Runner hooks that remember the stage being computed and the rows finished so far."""

    def __init__(self):
        self.current = None
        self.rows = []
        self.fallback_info = None  # the fallback.* entries once the run fell back to the grid mesher

    def start(self, name):
        self.current = name

    def end(self, row):
        self.rows.append(row)
        self.current = None

    def fallback(self, name, info):
        self.current = None  # the grid mesher takes over; the run goes on
        self.fallback_info = dict(info)


def _reset_peak() -> str:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return PEAK_VMHWM
    except OSError:
        return PEAK_MAXRSS


def _peak_mb(method) -> float:
    if method == PEAK_VMHWM:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def _remembered_peak(run, peak, computed):
    """The peak memory to report for a run: its own when it computed a stage (then kept in the run
    folder), else that of the last run that did (a run whose stages all come from the cache only loads
    them), or ``(None, ...)`` when none is known."""
    import json

    path = Path(run) / PEAK_FILE
    if computed:
        if Path(run).is_dir():
            write_json(path, {"peak_rss_mb": peak[0], "peak_rss_method": peak[1]})
        return peak
    try:
        data = json.loads(path.read_text())
        return float(data["peak_rss_mb"]), data["peak_rss_method"] + REMEMBERED_PEAK
    except (OSError, ValueError, KeyError, TypeError):
        return None, "unknown (every stage from the cache)"


def _record(job, failure, t0, peak, rows) -> dict:
    import json

    run = Path(job["run"])
    try:
        summary = json.loads((run / "summary.json").read_text()) if rows else {}
    except (OSError, ValueError):
        summary = {}
    return {
        "model": job["model"], "mode": job["mode"], "source": job["source"], "run": str(run),
        "run_abs": str(run.resolve()),
        "success": failure is None,
        "failed_stage": None if failure is None else failure["stage"],
        "failure": None if failure is None else f"{failure['error']}: {failure['message']}",
        "peak_rss_mb": None if peak[0] is None else round(peak[0], 1), "peak_rss_method": peak[1],
        "wall_s": round(time.perf_counter() - t0, 3),
        "stages_cached": sum("cached" in r.status for r in rows),
        "stages_computed": sum("cached" not in r.status for r in rows),
        "summary": summary,
    }


def _crash_record(job, exc) -> dict:
    return {
        "model": job["model"], "mode": job["mode"], "source": job["source"], "run": job["run"],
        "run_abs": str(Path(job["run"]).resolve()), "success": False, "failed_stage": "(task lost)",
        "failure": f"{type(exc).__name__}: {exc}", "peak_rss_mb": None, "peak_rss_method": None,
        "wall_s": None, "stages_cached": 0, "stages_computed": 0, "summary": {},
    }


def add_parser(subparsers):
    """Register ``hexcube bench`` on an argparse sub-parser collection."""
    p = subparsers.add_parser(
        "bench", help="benchmark models with and without label repair (batch runs on dask)",
        description="Run the pipeline on every model twice, with repair on and off (repair.enabled), "
                    "as one dask task per model and mode on a local cluster or a running scheduler. "
                    "The stages up to label are shared between the two modes through the cache; a "
                    "failing model never stops the others and a rerun reuses finished stages. Writes "
                    "results.csv, results.json, RESULTS.md and PNG plots into --out, and report.html "
                    "into every run folder.",
        epilog="example: hexcube bench ../shared/data/surfaces --config benchmarks/configs/bench.toml "
               "--out bench --workers 2",
    )
    p.add_argument("models", nargs="*", metavar="MESH_OR_DIR",
                   help="mesh files, or folders whose mesh files are all used (default: the built-in model)")
    p.add_argument("--config", "-c", help="TOML run config or preset (e.g. benchmarks/configs/bench.toml)")
    p.add_argument("--out", "-o", default="bench", metavar="DIR", help="benchmark folder (default: bench)")
    p.add_argument("--workers", "-w", type=int, default=None, metavar="N",
                   help="local worker processes (default: one per model, at most the CPU count); "
                        "0 = run in this process, one task after the other")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="use a running dask scheduler, e.g. tcp://host:8786, instead of a local cluster")
    p.add_argument("--set", "-s", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value for every run (repeatable)")
    p.add_argument("--until", metavar="STAGE", help="stop every run after this stage")
    return p


def command(args) -> int:
    """``hexcube bench``: run the benchmark, print one line per finished run and the result files."""
    from rich.console import Console

    console = Console(stderr=True)
    if args.workers is not None and args.workers < 0:
        raise ConfigError(f"--workers must be >= 0, got {args.workers}.")

    def progress(rec):
        what = "[green]ok[/]" if rec["success"] else f"[red]failed at {rec['failed_stage']}[/]: {rec['failure']}"
        console.print(f"{rec['model']} ({rec['mode']}): {what}", highlight=False, soft_wrap=True)

    res = run_bench(args.models, out=args.out, config=args.config, overrides=args.set, workers=args.workers,
                    scheduler=args.scheduler, stages_until=args.until, progress=progress)
    if res.note:
        console.print(res.note, highlight=False)
    ok = sum(r["success"] for r in res.records)
    console.print(f"{ok}/{len(res.records)} runs succeeded; results in {res.files.get('md', res.out)}",
                  highlight=False, soft_wrap=True)
    return 0
