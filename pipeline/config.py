"""Run configuration: TOML tables bound 1:1 to stage keyword parameters, validated before any work.

``[deform] max_iterations = 20`` overrides the keyword ``max_iterations`` of ``stages.deform.deform``.
Defaults live only in the function signatures; ``hexcube config show`` prints the effective values.
"""
from __future__ import annotations

import difflib
import inspect
import typing
from pathlib import Path

from . import registry
from .errors import ConfigError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"

#: tables that are not stages: name -> (function whose keywords they bind, bounds)
def _extra_tables():
    from . import io

    return {"input": (io.load_input, {}),
            "pipeline": (pipeline_options, {"grid_refinements": (0, 4), "grid_target_refinements": (0, 1),
                                            "tet_refinements": (0, 3),
                                            "refine_max_tets": (0, None), "min_polycube_sj": (0.0, 1.0),
                                            "max_polycube_hausdorff": (0.0, None),
                                            "compare_grid_below": (0.0, 1.0), "compare_grid_mean_below": (0.0, 1.0),
                                            "compare_grid_hausdorff_above": (0.0, None),
                                            "contest_min_sj": (0.0, 1.0),
                                            "contest_mean_sj": (0.0, 1.0),
                                            "contest_hausdorff": (0.0, None)})}


def pipeline_options(*, fallback: typing.Literal["grid", "none"] = "grid", grid_refinements: int = 1,
                     grid_target_refinements: int = 1, tet_refinements: int = 1, tet_target_refinement: bool = True,
                     refine_max_tets: int = 60000,
                     min_polycube_sj: float = 0.05, max_polycube_hausdorff: float = 0.04,
                     compare_grid_below: float = 0.3, compare_grid_mean_below: float = 0.9,
                     compare_grid_hausdorff_above: float = 0.01,
                     contest_min_sj: float = 0.3, contest_mean_sj: float = 0.9, contest_hausdorff: float = 0.01,
                     grid_alongside: bool = True):
    """How the run goes on when the polycube route fails or its mesh is poor.

    Parameters
    ----------
    fallback : {'grid', 'none'}
        'grid': when polycube, voxelize or mapback fails, mesh the volume with the grid-based mesher
        (stages/gridmesh.py) and go on with postprocess; the run reports ``fallback.*`` and why.
        'none': the run stops at the failing stage with its error (after ``tet_refinements``).
    grid_refinements : int
        When a stage after the grid mesher fails on its mesh (postprocess: hexes stay inverted in a
        part thinner than a cell), the grid mesher runs again with cells 0.6 x as large, this many
        times at most (``fallback.grid_refinements`` counts them; 0: the run stops there).
    grid_target_refinements : int
        When the run's mesh is a grid mesh with no inverted hex that meets the min scaled Jacobian
        target (``contest_min_sj``) but not the mean one (``contest_mean_sj``) or the distance one
        (``contest_hausdorff``), the grid route runs again with finer cells, and the mesh nearer the
        targets is kept (as the comparison below scores them; the other one in the ``_other_grid`` twins
        of the gridmesh and postprocess folders, the summary's ``finer_grid.*`` entries). The grid's
        staircase rounds the features that no grid plane follows by a share of a cell, and its boundary
        layer, the hexes below the mean, is a smaller share of a finer mesh. The cells are 0.91 x as
        large (4/3 x the cells) for a mean miss, and as much smaller as the distance is over 0.95 x its
        target down to 0.75 x (2.4 x the cells; :func:`pipeline.registry.grid_target_factor`,
        ``finer_grid.cell_factor``): hexme_i04o_m4's grid mesh 0.480 / 0.914 / 1.35 % -> 0.404 / 0.935 /
        0.84 % at 0.75 x (1.25 % at 0.91 x), hexme_i05o_m5's 0.500 / 0.899 / 0.92 % -> 0.460 / 0.908 /
        0.94 %.
        A min miss does not ask for it: the finer grid mesh's minimum was lower on hexme_i04o_m4 and
        cinolib_bunny (see the README). 0: no finer grid; at most 1.
    tet_refinements : int
        When polycube, voxelize or mapback fails, the run starts again from a tet mesh with edges half
        as long, this many times at most, before the grid fallback (``pipeline.tet_refinements`` in the
        summary counts them, ``pipeline.refined_after`` says why; 0: straight to the fallback).
    tet_target_refinement : bool
        When a full run's mesh misses a target (``contest_min_sj``, ``contest_mean_sj``,
        ``contest_hausdorff``, or has inverted hexes) on tets that were not refined and ``tet_refinements``
        is at least 1, the whole pipeline runs once more from a tet mesh with shorter edges (as for a
        failure, within ``refine_max_tets``) into the run folder's ``other_tets``, and the attempt
        nearer the targets is kept (scored as the comparison below scores meshes; the other one in
        ``other_tets``, the summary's ``finer_tets.*`` entries; :mod:`pipeline.finer_tets`). The tet
        mesh is a draw: on one, cinolib_bunny's best mesh had min SJ 0.201, on tets with edges 0.77 x as
        long 0.358. False: the first attempt is the run's.
    refine_max_tets : int
        The finer tet mesh's edges are only as much shorter as keeps it under this many tets (the count
        grows 8 x at half the edge length), and no refinement is tried for less than 0.8 x.
    min_polycube_sj : float
        A polycube mesh whose minimum scaled Jacobian after postprocess is below this counts as a
        failure of the polycube route: with ``fallback = 'grid'`` the grid mesher meshes the model
        instead (0, or ``fallback = 'none'``: any polycube mesh is kept). The grid mesh is not held to it.
    max_polycube_hausdorff : float
        The same for the Hausdorff distance between the polycube mesh's boundary and the input, over the
        bbox diagonal (``hex.hausdorff_rel``): a polycube mesh this far from the input has boundary
        points that did not land on it (their projection would invert hexes) or lost a part of it, and
        gives way to the grid mesh (0: no bound).
    compare_grid_below : float
        A polycube mesh that meets those bounds but whose minimum scaled Jacobian is below this is
        compared with the grid mesh of the same tets (``fallback = 'grid'`` only): the grid mesher and
        postprocess run too, and the mesh that comes nearer the targets is kept
        (:func:`stages.postprocess.closer_to_targets`: no inverted hex first, then the product of the
        shares reached of ``contest_min_sj``, ``contest_mean_sj`` and ``contest_hausdorff``). The other mesh
        stays in ``08_postprocess_runner_up`` and the summary's ``contest.*`` entries; a kept grid mesh
        is reported as a fallback from postprocess (``fallback.type = 'GridMeshBetter'``). 0: no
        comparison for the minimum.
    compare_grid_mean_below : float
        The same comparison for a polycube mesh whose mean scaled Jacobian is below this (0: none for the
        mean): the grid mesh can meet the mean target where the polycube mesh misses it.
    compare_grid_hausdorff_above : float
        The same for a polycube mesh whose Hausdorff distance (``hex.hausdorff_rel``) is above this
        (0: none for the distance).
    contest_min_sj : float
        The min scaled Jacobian target of that comparison (0: left out of it); apart from
        ``compare_grid_below``, so that comparing more meshes does not change how they are scored (tied
        to it, ``compare_grid_below = 1`` scored hexme_s16o_torus's polycube mesh, 0.572 / 0.922 /
        0.43 %, below its grid mesh, 0.620 / 0.878 / 0.52 %).
    contest_mean_sj : float
        The mean scaled Jacobian target of that comparison (0: left out of it).
    contest_hausdorff : float
        Its Hausdorff distance target, over the bbox diagonal (0: left out of it).
    grid_alongside : bool
        When the polycube route's mapped-back mesh has inverted hexes, the grid route (gridmesh, then
        postprocess on its mesh) runs meanwhile in a child process on a second core, because such a
        mesh's postprocess is slow and often ends in the fallback or the comparison anyway (7 of the 13
        bench models with inverted hexes there); the runner then takes the grid route's stages from
        the cache (status "computed alongside"). Unneeded, the child is stopped and its folders removed.
        Nothing runs alongside on one core or in a daemonic process (the workers of ``hexcube bench``).
    """


def parameters(func) -> dict[str, inspect.Parameter]:
    """Keyword-only parameters of ``func`` (the configurable knobs)."""
    return {
        n: p for n, p in inspect.signature(func).parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY
    }


def defaults(func) -> dict:
    return {n: p.default for n, p in parameters(func).items()}


def tables() -> dict[str, tuple]:
    """Every configurable table: name -> (function, bounds)."""
    out = dict(_extra_tables())
    for s in registry.stages():
        out[s.name] = (s.func, s.bounds)
    if registry.FALLBACK_REPLACES[-1] in out:  # the grid mesher stands in for the polycube route
        out[registry.FALLBACK.name] = (registry.FALLBACK.func, registry.FALLBACK.bounds)
    return out


def load(path=None, overrides=()) -> dict[str, dict]:
    """Effective configuration {table: {key: value}} from a TOML file and ``table.key=value`` overrides."""
    raw: dict = {}
    source = "defaults"
    if path is not None:
        path = Path(path)
        if not path.is_file():
            alt = CONFIG_DIR / f"{path}.toml"
            if alt.is_file():
                path = alt
            else:
                raise ConfigError(f"config file {path} does not exist (presets: {', '.join(presets())}).")
        try:
            raw = tomllib.loads(path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"config file {path} is not valid TOML: {exc}") from None
        source = str(path)
    for item in overrides:
        table, key, value = _parse_override(item)
        raw.setdefault(table, {})[key] = value
    return validate(raw, source=source)


def presets() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def _parse_override(item: str):
    if "=" not in item or "." not in item.split("=", 1)[0]:
        raise ConfigError(f"override {item!r} must look like section.key=value (e.g. deform.max_iterations=20).")
    lhs, rhs = item.split("=", 1)
    table, key = lhs.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {rhs.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs.strip()  # bare words are strings: --set tetrahedralize.backend=tetgen
    return table, key.strip(), value


def validate(raw: dict, *, source: str = "config") -> dict[str, dict]:
    """Check tables, keys, types and bounds; return the full effective parameters of every table."""
    known = tables()
    out = {}
    for table, values in raw.items():
        if table not in known:
            hint = difflib.get_close_matches(table, known, n=1)
            raise ConfigError(
                f"{source}: unknown table [{table}]"
                + (f"; did you mean [{hint[0]}]?" if hint else f"; known tables: {', '.join(known)}.")
            )
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: [{table}] must be a table of keys, got {type(values).__name__}.")
    for table, (func, bounds) in known.items():
        params = parameters(func)
        hints = typing.get_type_hints(func)
        eff = {n: p.default for n, p in params.items()}
        for key, value in raw.get(table, {}).items():
            if key not in params:
                hint = difflib.get_close_matches(key, params, n=1)
                raise ConfigError(
                    f"{source}: unknown key {key!r} in [{table}]"
                    + (f"; did you mean {hint[0]!r}?" if hint else f"; valid keys: {', '.join(params)}.")
                )
            eff[key] = _check_value(table, key, value, hints.get(key), bounds.get(key), source)
        out[table] = eff
    return out


def _check_value(table, key, value, annotation, bound, source):
    where = f"{source}: [{table}] {key}"
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        choices = typing.get_args(annotation)
        if value not in choices:
            raise ConfigError(f"{where} = {value!r} is not one of {{{', '.join(map(repr, choices))}}}.")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}.")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}.")
    elif annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} must be a number, got {value!r}.")
        value = float(value)
    elif annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}.")
    if bound is not None and isinstance(value, (int, float)):
        lo, hi = bound
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            rng = f"[{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
            raise ConfigError(f"{where} = {value!r} is out of range {rng}.")
    return value


def to_toml(config: dict[str, dict]) -> str:
    """TOML text of an effective configuration (for ``hexcube config show``)."""
    lines = []
    for table, values in config.items():
        lines.append(f"[{table}]")
        for k, v in values.items():
            lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if v is None:
        return '""'
    return repr(v)


def _param_docs(func) -> dict[str, str]:
    """First line of each parameter's description in a numpydoc ``Parameters`` section."""
    doc = inspect.getdoc(func) or ""
    lines = doc.splitlines()
    out, current, in_params = {}, None, False
    for i, line in enumerate(lines):
        if line.strip() == "Parameters" and i + 1 < len(lines) and set(lines[i + 1].strip()) == {"-"}:
            in_params = True
            continue
        if not in_params:
            continue
        if line and not line.startswith(" ") and i + 1 < len(lines) and set(lines[i + 1].strip()) == {"-"} \
                and line.strip() != "Parameters":
            break  # next section
        if line and not line.startswith(" ") and not set(line.strip()) <= {"-"}:
            current = line.split(":")[0].strip()
        elif current and line.strip() and current not in out:
            out[current] = line.strip()
    return out


def documented_toml(config: dict[str, dict] | None = None) -> str:
    """Every table and key with its default, commented out, with the parameter's documentation."""
    config = config or validate({})
    lines = [
        "# hexcube configuration reference: every key with its default value.",
        "# Keys are the keyword parameters of the stage functions; uncomment a line to override it.",
        "# Generated by `hexcube config show --doc`; tests check it stays in sync with the code.",
        "",
    ]
    for table, (func, bounds) in tables().items():
        docs = _param_docs(func)
        summary = (inspect.getdoc(func) or "").splitlines()[:1]
        lines.append(f"[{table}]" + (f"  # {summary[0]}" if summary else ""))
        for key, value in config[table].items():
            note = docs.get(key, "")
            if key in bounds:
                lo, hi = bounds[key]
                note += f" (range [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}])"
            lines.append(f"# {key} = {_toml_value(value)}" + (f"  # {note.strip()}" if note.strip() else ""))
        lines.append("")
    return "\n".join(lines)
