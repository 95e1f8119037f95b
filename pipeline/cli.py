"""The ``hexcube`` command line. The only place that prints and maps exceptions to exit codes."""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import warnings
from pathlib import Path

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


def _parser():
    p = argparse.ArgumentParser(
        prog="hexcube",
        description="Polycube all-hex meshing of closed surfaces, with Sokolov-Ray label repair.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="run (or resume) the pipeline on a model",
                       description="Run every stage (reusing cached ones) on a mesh; without CONFIG and "
                                   "--input, mesh the built-in default model.")
    r.add_argument("config", nargs="?", help="TOML config file or preset name in configs/ (default: none)")
    r.add_argument("--input", "-i", help="input mesh: .obj .stl .ply .off (surface) or .mesh .vtu (tets)")
    r.add_argument("--out", "-o", help="run folder (default: runs/<input name>)")
    r.add_argument("--set", "-s", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config value (repeatable), e.g. --set deform.max_iterations=20")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--until", metavar="STAGE", help="stop after this stage")
    g.add_argument("--only", metavar="STAGE", help="rerun just this stage (its inputs must be cached)")
    r.add_argument("--force", action="store_true", help="recompute the selected stages even if cached")
    r.add_argument("--quiet", "-q", action="store_true", help="no progress display")

    s = sub.add_parser("status", help="show which stages of a run folder are fresh, stale or missing")
    s.add_argument("config", nargs="?", help="config the run used (default: none)")
    s.add_argument("--out", "-o", required=True, help="run folder")
    s.add_argument("--set", "-s", action="append", default=[], metavar="SECTION.KEY=VALUE")

    c = sub.add_parser("config", help="show the effective configuration")
    c.add_argument("action", choices=["show"], help="show: print every key with its effective value")
    c.add_argument("config", nargs="?", help="config file or preset")
    c.add_argument("--doc", action="store_true", help="every key commented out, with its documentation")
    c.add_argument("--set", "-s", action="append", default=[], metavar="SECTION.KEY=VALUE")

    k = sub.add_parser("cache", help="manage cached stages of a run folder")
    k.add_argument("action", choices=["clear"], help="clear: delete cached stage folders")
    k.add_argument("stage", nargs="?", help="only this stage and the ones after it")
    k.add_argument("--out", "-o", required=True, help="run folder")

    from . import bench, report

    report.add_parser(sub)
    bench.add_parser(sub)
    p.add_argument("--version", action="version", version="hexcube 0.1.0")
    return p


def main(argv=None) -> int:
    os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    args = _parser().parse_args(argv)
    from rich.console import Console
    from rich.markup import escape  # messages name tables as [label]: not rich markup

    err = Console(stderr=True)
    from stages.mesh.errors import HexcubeError, InvalidLabelingError, InvalidMeshError

    from .errors import CacheWarning, ConfigError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always", CacheWarning)
            return _COMMANDS[args.command](args)
    except ConfigError as exc:
        err.print(f"[bold red]hexcube: configuration error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
        return EXIT_USAGE
    except (InvalidMeshError, InvalidLabelingError) as exc:
        err.print(f"[bold red]hexcube: invalid input:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
        return EXIT_INPUT
    except HexcubeError as exc:
        err.print(f"[bold red]hexcube: failed:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
        return EXIT_FAILED
    except KeyboardInterrupt:
        err.print("[bold yellow]hexcube: interrupted[/]; completed stages are kept, rerun to resume.", soft_wrap=True)
        return EXIT_INTERRUPTED


def _cmd_run(args) -> int:
    from rich.console import Console

    from . import config, io, runner

    console = Console(stderr=True)
    cfg = config.load(args.config, args.set)
    source = args.input or io.BUILTIN
    out = Path(args.out) if args.out else runner.default_out(source)
    hooks = _ProgressHooks(console, quiet=args.quiet)
    try:
        result = runner.run(source, out, cfg, until=args.until, only=args.only, force=args.force, hooks=hooks)
    finally:
        hooks.close()
    _timing_table(console, result)
    _worst_hex_note(console, result.out)
    return EXIT_OK


def _cmd_status(args) -> int:
    from rich.console import Console
    from rich.table import Table

    from . import config, reports, runner

    out = Path(args.out)
    if not out.is_dir():
        from .errors import ConfigError

        raise ConfigError(f"run folder {out} does not exist.")
    cfg = config.load(args.config, args.set)
    table = Table(title=f"hexcube status: {out}")
    for col in ("stage", "state", "wall s", "key metrics"):
        table.add_column(col)
    colors = {"fresh": "green", "stale": "yellow", "missing": "red", "corrupt": "red"}
    for name, state, metrics in runner.status(out, cfg):
        wall = metrics.get("wall_s")
        table.add_row(name, f"[{colors[state]}]{state}[/]", "" if wall is None else f"{wall:.2f}",
                      reports.key_metrics(metrics))
    Console().print(table)
    return EXIT_OK


def _cmd_config(args) -> int:
    from . import config

    cfg = config.load(args.config, args.set)
    print(config.documented_toml(cfg) if args.doc else config.to_toml(cfg), end="")
    return EXIT_OK


def _cmd_cache(args) -> int:
    from . import registry, reports

    out = Path(args.out)
    names = ["input"] + registry.names()
    if args.stage is not None and args.stage not in names:
        from .errors import ConfigError

        raise ConfigError(f"unknown stage {args.stage!r}; stages: {', '.join(names)}.")
    start = names.index(args.stage) if args.stage else 0
    removed = 0
    for i, name in enumerate(names[start:], start=start):
        main = out / f"{i:02d}_{name}"
        # the runner-up mesh and the other grid mesh go too
        for folder in (main, reports.runner_up_folder(main), reports.other_grid_folder(main)):
            if folder.is_dir():
                shutil.rmtree(folder)
                removed += 1
            folder.with_name(f"{folder.name}.failed.json").unlink(missing_ok=True)  # a remembered failure
    if registry.TET_STAGE in names and start <= names.index(registry.TET_STAGE):
        from .finer_tets import forget
        from .runner import TET_REFINEMENT_FILE

        (out / TET_REFINEMENT_FILE).unlink(missing_ok=True)  # the finer tet parameters go with the tets
        forget(out)  # and so does the other attempt, made from other tets
    last = registry.FALLBACK_REPLACES[-1]  # the grid fallback's folder goes with the stages it replaces
    fallback = out / f"{names.index(last) if last in names else 0:02d}_{registry.FALLBACK.name}"
    if last in names and start <= names.index(last):
        for folder in (fallback, reports.other_grid_folder(fallback)):
            if folder.is_dir():
                shutil.rmtree(folder)
                removed += 1
    print(f"removed {removed} cached stage folder(s) from {out}")
    return EXIT_OK


def _cmd_report(args) -> int:
    from . import report

    return report.command(args)


def _cmd_bench(args) -> int:
    from . import bench

    return bench.command(args)


_COMMANDS = {"run": _cmd_run, "status": _cmd_status, "config": _cmd_config, "cache": _cmd_cache,
             "report": _cmd_report, "bench": _cmd_bench}


def _shorten(message, limit=200):
    """``message`` cut to ``limit`` characters with an ellipsis (the whole of it is in summary.json)."""
    return message if len(message) <= limit else message[:limit - 1] + "…"


def _figures(info, prefix) -> str:
    """"min / mean SJ 0.500 / 0.899, Hausdorff 0.92 %" of the other mesh, from its ``hex.*`` entries under
    ``prefix`` in ``info``."""
    nan = float("nan")
    return (f"min / mean SJ {info.get(prefix + 'hex.min_scaled_jacobian', nan):.3f} / "
            f"{info.get(prefix + 'hex.mean_scaled_jacobian', nan):.3f}, Hausdorff "
            f"{100 * info.get(prefix + 'hex.hausdorff_rel', nan):.2f} %")


class _ProgressHooks:
    """A rich progress display: one line per stage with a spinner and elapsed time."""

    def __init__(self, console, quiet=False):
        from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.console, self.quiet = console, quiet
        self.progress = None if quiet else Progress(
            SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(), console=console,
            transient=False,
        )
        self.tasks = {}
        if self.progress:
            self.progress.start()

    def start(self, name):
        if self.progress and name not in self.tasks:
            self.tasks[name] = self.progress.add_task(f"{name}", total=1)

    def end(self, row):
        if not self.progress:
            return
        if row.name not in self.tasks:
            self.tasks[row.name] = self.progress.add_task(row.name, total=1)
        self.progress.update(self.tasks[row.name], completed=1, description=f"{row.name} ({row.status})")

    def fallback(self, name, info):
        if name in self.tasks and self.progress:
            self.progress.update(self.tasks[name], completed=1, description=f"{name} (failed: grid fallback)")
        if not self.quiet:
            from rich.markup import escape

            self.console.print(f"[yellow]{name} failed[/yellow] ({info['fallback.type']}: "
                               f"{escape(_shorten(info['fallback.error']))}); meshing with the grid-based fallback "
                               "(pipeline.fallback = \"none\" stops here).")

    def contest(self, info):
        if self.quiet:
            return
        if "contest.kept" not in info:
            self.console.print(f"[yellow]The polycube mesh's {info['contest.reason']}[/yellow]; meshing with the grid "
                               "mesher too, to keep the mesh nearer the quality targets "
                               "(pipeline.compare_grid_below, compare_grid_mean_below and compare_grid_hausdorff_above = 0 "
                               "turn this off).")
        elif "contest.grid_error" in info:
            from rich.markup import escape

            self.console.print(f"The grid route failed ({escape(_shorten(info['contest.grid_error']))}); keeping "
                               "the polycube mesh.")
        else:
            other = "polycube" if info["contest.kept"] == "grid" else "grid"
            self.console.print(f"Kept the {info['contest.kept']} mesh; the {other} mesh (min SJ "
                               f"{info.get('contest.runner_up.hex.min_scaled_jacobian', float('nan')):.3f}) is in "
                               f"{info['contest.runner_up_folder']}.")

    def finer_grid(self, info):
        if self.quiet:
            return
        if "finer_grid.kept" not in info:
            self.console.print(f"[yellow]The grid mesh's {info['finer_grid.reason']}[/yellow]; meshing again with "
                               f"cells {info['finer_grid.cell_factor']:.2f} x as large "
                               "(pipeline.grid_target_refinements = 0 turns this off).")
        elif "finer_grid.error" in info:
            from rich.markup import escape

            self.console.print(f"The finer grid route failed ({escape(_shorten(info['finer_grid.error']))}); "
                               "keeping the coarser grid mesh.")
        else:
            other = "coarser" if info["finer_grid.kept"] == "finer" else "finer"
            self.console.print(f"Kept the {info['finer_grid.kept']} grid mesh; the {other} one "
                               f"({_figures(info, 'finer_grid.other.')}) is in {info['finer_grid.other_folder']}.")

    def finer_tets(self, info):
        from rich.markup import escape

        if "finer_tets.kept" not in info:
            if self.progress:  # the finer attempt gets lines of its own
                self.tasks = {}
            if not self.quiet:
                self.console.print(f"[yellow]{escape(_shorten(info['finer_tets.reason']))}[/yellow]; meshing again "
                                   f"from a tet mesh with edges {info['pipeline.tet_edge_factor']:.2f} x as long into "
                                   f"{info['finer_tets.other_folder']} (pipeline.tet_target_refinement = false "
                                   "turns this off).")
        elif self.quiet:
            return
        elif "finer_tets.error" in info:
            self.console.print(f"The attempt from finer tets failed ({escape(_shorten(info['finer_tets.error']))}); "
                               "keeping the first one.")
        else:
            other = "coarser" if info["finer_tets.kept"] == "finer" else "finer"
            self.console.print(f"Kept the mesh from the {info['finer_tets.kept']} tets; the one from the {other} "
                               f"tets ({_figures(info, 'finer_tets.other.')}) is in {info['finer_tets.other_folder']}.")

    def alongside(self, n_inverted):
        if not self.quiet:
            self.console.print(f"The polycube route's raw mesh has {n_inverted} inverted hexes; the grid route runs "
                               "alongside on a second core, in case the run needs it (pipeline.grid_alongside).")

    def refine(self, name, error):
        if name in self.tasks and self.progress:
            self.progress.update(self.tasks[name], completed=1, description=f"{name} (failed: finer grid)")
        if not self.quiet:
            from rich.markup import escape

            from . import registry

            self.console.print(f"[yellow]{name} failed on the grid mesh[/yellow] ({escape(_shorten(error))}); meshing "
                               f"again with cells {registry.GRID_REFINEMENT} x as large (pipeline.grid_refinements).")

    def refine_tets(self, memo):
        if self.progress:  # the stage that failed ends its line; the finer attempt gets lines of its own
            stage = memo["pipeline.refined_after"].split(":", 1)[0]
            if stage in self.tasks:
                self.progress.update(self.tasks[stage], completed=1, description=f"{stage} (failed: finer tets)")
            self.tasks = {}
        if not self.quiet:
            from rich.markup import escape

            self.console.print(f"[yellow]{escape(_shorten(memo['pipeline.refined_after']))}[/yellow]; meshing again "
                               f"from a tet mesh with edges {memo['pipeline.tet_edge_factor']:.2f} x as long "
                               "(pipeline.tet_refinements).")

    def close(self):
        if self.progress:
            self.progress.stop()


def _timing_table(console, result):
    from rich.table import Table

    from . import reports

    table = Table(title=f"hexcube run: {result.out}")
    for col in ("stage", "status", "wall s", "key metrics"):
        table.add_column(col)
    total = 0.0
    for r in result.rows:
        total += 0.0 if "cached" in r.status else r.wall_s
        table.add_row(r.name, r.status, f"{r.wall_s:.2f}", reports.key_metrics(r.metrics))
    hits = sum("cached" in r.status for r in result.rows)
    side = sum(r.wall_s for r in result.rows if "alongside" in r.status)
    table.caption = f"{hits}/{len(result.rows)} stages from cache; {total:.1f} s computed this run" + (
        f" ({side:.1f} s of it alongside, on a second core)" if side else "")
    console.print(table)


def _worst_hex_note(console, out):
    from .files import read_json
    from .targets import worst_hex_note

    note = worst_hex_note(read_json(Path(out) / "summary.json") or {})
    if note:
        console.print(note)


if __name__ == "__main__":
    sys.exit(main())
