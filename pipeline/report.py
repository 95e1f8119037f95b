"""Self-contained HTML report of one run folder: outcome, hex-quality headline, pictures, metrics, timings.

Everything comes from the run folder (``<out>/<NN>_<stage>/metrics.json``, ``manifest.json`` and the
PNGs the artifact writers left there); PNGs are embedded as base64 data URIs, so ``report.html`` has no
external resources and can be mailed or archived alone. No stage-specific code: stages are whatever
folders exist, pictures are ordered and captioned from their file names.
"""
from __future__ import annotations

import base64
import datetime as dt
import html
import json
import re
from pathlib import Path

from . import cache, reports
from .errors import ConfigError
from .files import write_text
from .targets import worst_hex_note

REPORT = "report.html"
#: optional ``{"stage", "error", "message"}`` left in a run folder by a batch run whose stage failed
FAILURE = "failure.json"

_FOLDER = re.compile(r"^(\d{2})_([A-Za-z0-9_]+)$")

#: hex-quality headline: flat metric key -> (label, kind) where kind picks the colouring rule
HEADLINE = (
    ("hex.count", "hexes", "count"),
    ("hex.min_scaled_jacobian", "min SJ", "sj"),
    ("hex.mean_scaled_jacobian", "mean SJ", "sj_mean"),
    ("hex.inverted", "inverted (SJ \u2264 0)", "bad_if_positive"),
    ("hex.below_0_2", "SJ < 0.2", "warn_if_positive"),
    ("hex.hausdorff_rel", "Hausdorff / bbox diag.", "plain"),
    ("hex.distance_p99_rel", "99 % of the input within / bbox diag.", "plain"),
)

#: picture order inside one stage folder: file-name words that come first (0) or last (2); others 1
_WORD_RANK = {"input": 0, "before": 0, "rest": 0, "after": 2, "deformed": 2, "output": 2, "final": 2}
_CAPTION_WORDS = {"sj": "SJ", "vtu": "VTU", "obj": "OBJ", "hex": "hex", "lp": "LP"}


def write_report(out, *, stages=None, rows=None) -> Path:
    """Write ``out/report.html`` for the run folder ``out`` and return its path.

    Parameters
    ----------
    out : path
        A run folder written by ``pipeline.runner.run``.
    stages : list of str, optional
        Stage names the run was meant to reach, after ``input`` (default: every built stage of the
        registry). A run stopped on purpose with ``--until`` passes its stages so it reads as a success.
    rows : list of pipeline.runner.StageRow, optional
        The rows of the run that just finished; gives the cache state (computed / cached) per stage.
        Without it the report says whether each stored folder is intact.

    Raises
    ------
    ConfigError
        ``out`` is not a folder or holds no stage folder.
    """
    out = Path(out)
    if not out.is_dir():
        raise ConfigError(f"run folder {out} does not exist.")
    found = stage_folders(out)
    if not found:
        raise ConfigError(f"run folder {out} holds no stage folders (NN_stage/); run the pipeline first.")
    from . import registry

    if stages is None:
        stages = registry.names()
    fell_back = reports.read_fallback(out)
    if fell_back:  # the grid mesher stood in for the polycube route
        stages = [s.name for s in registry.with_fallback(tuple(s for s in registry.stages() if s.name in stages))]
    expected = ["input", *stages]
    done = {name for name, folder in found if cache.read_manifest(folder) is not None}
    missing = [n for n in expected if n not in done]
    failure = _read_failure(out) if missing else None
    if missing:  # folders after the first missing stage are left over from an older run: not this outcome
        cutoff = expected.index(missing[0])
        stale = {name for name, folder in found if int(folder.name[:2]) > cutoff}
        found_live = [(n, f) for n, f in found if n not in stale]
    else:
        # a folder of a stage this run does not have (the grid fallback's, left by an earlier run that
        # fell back, or the polycube route's after one) is not part of its outcome
        stale = {name for name, _ in found if name not in expected}
        found_live = [(n, f) for n, f in found if n not in stale]
    contest = reports.read_contest(out) if not missing else {}
    finer = reports.read_finer_grid(out) if not missing else {}
    runner_up = _runner_up_stages(contest, stale)
    # the other grid mesh of a distance refinement (the coarser or the finer one) is this run's too
    runner_up |= {n for n in stale if finer and n.endswith(reports.OTHER_GRID)}
    stale -= runner_up
    summary = {}
    for _, folder in found_live:
        m = dict(reports.read_metrics(folder))
        m.pop("wall_s", None)
        summary.update(m)
    status = {r.name: r.status for r in rows} if rows is not None else {}
    status.update({name: "other grid" if name.endswith(reports.OTHER_GRID) else "runner-up" for name in runner_up})
    page = _page(out, found, found_live, stale, expected, missing, failure, summary, status, fell_back, contest,
                 [(n, f) for n, f in found if n in runner_up], finer)
    path = out / REPORT
    write_text(path, page)
    return path


def _mesh_figures(entries, prefix) -> str:
    """"min SJ 0.2, mean 0.9, Hausdorff 1.1 %" of the other mesh whose ``hex.*`` figures are the summary
    ``entries`` under ``prefix`` (the runner-up of a comparison, the other attempt's)."""
    return ", ".join(f"{label} {scale * float(entries[f'{prefix}hex.{m}']):.3g}{unit}"
                     for m, label, scale, unit in (("min_scaled_jacobian", "min SJ", 1, ""),
                                                   ("mean_scaled_jacobian", "mean", 1, ""),
                                                   ("hausdorff_rel", "Hausdorff", 100, " %"))
                     if f"{prefix}hex.{m}" in entries)


def _runner_up_stages(contest, stale) -> set[str]:
    """The stages of ``stale`` that made the mesh the comparison of ``pipeline.compare_grid_below`` did not
    keep (this run's, not an older run's): the other route's and the runner-up folder."""
    if not contest:
        return set()
    from . import registry

    other = registry.FALLBACK_REPLACES if contest["contest.kept"] == "grid" else (registry.FALLBACK.name,)
    return {n for n in stale if n in other or n.endswith(reports.RUNNER_UP)}


def stage_folders(out) -> list[tuple[str, Path]]:
    """``(stage, folder)`` of every ``NN_stage`` folder in ``out``, in pipeline (index) order."""
    found = []
    for p in Path(out).iterdir():
        m = _FOLDER.match(p.name)
        if m and p.is_dir():
            found.append((int(m.group(1)), m.group(2), p))
    return [(name, p) for _, name, p in sorted(found)]


def pictures(folder) -> list[Path]:
    """PNGs of a stage folder: "before"/"input" pictures first, "after"/"deformed" last, else by name."""
    pngs = [p for p in Path(folder).rglob("*.png") if not p.name.startswith(".")]

    def rank(p):
        words = p.stem.lower().split("_")
        r = min((_WORD_RANK[w] for w in words if w in _WORD_RANK), default=1)
        return r, str(p.relative_to(folder))

    return sorted(pngs, key=rank)


def caption(stage: str, png) -> str:
    """``"repair: repair before"`` → ``"Repair: before"``; words of the file name, stage name not repeated."""
    words = [w for w in re.split(r"[_\-\s]+", Path(png).stem) if w]
    if len(words) > 1 and words[0].lower() == stage.lower():
        words = words[1:]
    text = " ".join(_CAPTION_WORDS.get(w.lower(), w) for w in words)
    return f"{stage.replace('_', ' ').capitalize()}: {text}"


def format_value(v) -> str:
    """Readable text of a metric: ints with separators, floats to 4 significant digits, yes/no."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        if v != v:
            return "nan"
        if v == 0:
            return "0"
        if abs(v) < 1e-3 or abs(v) >= 1e6:
            return f"{v:.3e}"
        return f"{v:.4g}"
    if v is None:
        return "\u2014"
    if isinstance(v, (list, tuple)):
        return ", ".join(format_value(x) for x in v) if v else "none"
    return str(v)


def _read_failure(out):
    """The failure of a run: ``failure.json`` (written by bench for any exception), else the runner's
    ``failed.*`` keys in ``summary.json`` (written when a stage raised a hexcube error)."""
    for name in (FAILURE, "summary.json"):
        try:
            data = json.loads((Path(out) / name).read_text())
        except (OSError, ValueError):
            continue
        if name == FAILURE and isinstance(data, dict):
            return data
        if isinstance(data, dict) and "failed.stage" in data:
            return {"stage": data["failed.stage"], "error": data.get("failed.type", ""),
                    "message": data.get("failed.error", "")}
    return None


def _model_name(out, found):
    for name, folder in found:
        if name == "input":
            src = reports.read_metrics(folder).get("input.source")
            if src:
                return "built-in model" if str(src).startswith("builtin:") else Path(str(src)).name
    return Path(out).resolve().name


def _e(s) -> str:
    return html.escape(str(s), quote=True)


def _outcome(expected, missing, failure):
    if not missing:
        chain = " \u2192 ".join(expected)
        return "ok", "Success", f"all {len(expected)} stages completed ({_e(chain)})."
    stage = (failure or {}).get("stage") or missing[0]
    text = f"stage <b>{_e(stage)}</b> did not complete"
    if failure and (failure.get("error") or failure.get("message")):
        text += f": <code>{_e(failure.get('error', ''))}</code> {_e(failure.get('message', ''))}"
        text += "" if text.endswith(".") else "."
    else:
        text += "; its folder is missing."
    done = [n for n in expected if n not in missing]
    text += f"<br>Completed: {_e(', '.join(done) or 'none')}; missing: {_e(', '.join(missing))}."
    return "fail", f"Failed at {_e(stage)}", text


def _headline(summary):
    cards = []
    for key, label, kind in HEADLINE:
        if key not in summary:
            continue
        v = summary[key]
        cls = "card"
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if kind == "sj":
                cls += " bad" if v <= 0 else " warn" if v < 0.2 else " good"
            elif kind == "sj_mean":
                cls += " bad" if v <= 0 else " warn" if v < 0.5 else " good"
            elif kind == "bad_if_positive":
                cls += " bad" if v > 0 else " good"
            elif kind == "warn_if_positive":
                cls += " warn" if v > 0 else " good"
        cards.append(f'<div class="{cls}"><div class="v">{_e(format_value(v))}</div>'
                     f'<div class="k">{_e(label)}</div></div>')
    if not cards:
        return ""
    note = worst_hex_note(summary)
    note = f'<p>{_e(note)}</p>' if note else ""
    return '<section><h2>Hex quality</h2><div class="cards">' + "".join(cards) + "</div>" + note + "</section>"


def _stage_table(found, expected, status, stale):
    rows = []
    by_name = dict(found)
    names = list(expected) + [n for n, _ in found if n not in expected]
    total = 0.0
    for pos, name in enumerate(names):
        folder = by_name.get(name)
        i = int(folder.name[:2]) if folder is not None else pos
        man = cache.read_manifest(folder) if folder is not None else None
        if man is None:
            rows.append(f'<tr class="missing"><td>{i:02d}</td><td>{_e(name)}</td>'
                        f'<td><span class="pill fail">missing</span></td><td class="num">\u2014</td>'
                        f"<td></td><td></td></tr>")
            continue
        m = reports.read_metrics(folder)
        wall = m.get("wall_s")
        total += 0.0 if name in stale else float(wall or 0.0)
        if name in stale:
            state, pill = "left over (older run)", "stale"
        elif name in status:
            state = status[name]
            pill = "cached" if state in ("cached", "runner-up", "other grid") else "computed"
        else:
            state = "stored" if cache.verify(folder, man.get("key", "")) == "fresh" else "corrupt"
            pill = "cached" if state == "stored" else "fail"
        created = man.get("created", "").replace("T", " ")[:19] or "\u2014"
        n_png = len(pictures(folder))
        rows.append(
            f"<tr><td>{i:02d}</td><td>{_e(name)}</td><td><span class=\"pill {pill}\">{_e(state)}</span></td>"
            f'<td class="num">{"" if wall is None else f"{float(wall):.2f}"}</td>'
            f'<td class="dim">{_e(created)}</td><td class="num">{n_png or ""}</td></tr>'
        )
    rows.append(f'<tr class="total"><td></td><td>total</td><td></td><td class="num">{total:.2f}</td>'
                f"<td></td><td></td></tr>")
    return ('<section><h2>Stages</h2><table class="stages"><thead><tr><th>#</th><th>stage</th><th>cache</th>'
            '<th class="num">wall s</th><th>created (UTC)</th><th class="num">pictures</th></tr></thead><tbody>'
            + "".join(rows) + "</tbody></table></section>")


def _gallery(found):
    figs = []
    for name, folder in found:
        for png in pictures(folder):
            data = base64.b64encode(png.read_bytes()).decode("ascii")
            cap = caption(name, png)
            figs.append(f'<figure><img alt="{_e(cap)}" src="data:image/png;base64,{data}">'
                        f"<figcaption>{_e(cap)}</figcaption></figure>")
    if not figs:
        return '<section><h2>Pictures</h2><p class="dim">No pictures in the stage folders.</p></section>'
    return '<section><h2>Pictures</h2><div class="gallery">' + "".join(figs) + "</div></section>"


def _metrics_tables(found):
    blocks = []
    for name, folder in found:
        m = reports.read_metrics(folder)
        m.pop("wall_s", None)
        if not m:
            continue
        groups: dict[str, list] = {}
        for key, v in m.items():
            group, _, field = key.partition(".")
            groups.setdefault(group if field else name, []).append((field or key, v))
        rows = []
        for group, items in groups.items():
            if group != name:
                rows.append(f'<tr class="sub"><td colspan="2">{_e(group)}</td></tr>')
            for field, v in items:
                rows.append(f'<tr><td>{_e(field)}</td><td class="num">{_e(format_value(v))}</td></tr>')
        blocks.append(f'<div class="mblock"><h3>{_e(name)}</h3><table class="metrics">'
                      + "".join(rows) + "</table></div>")
    return '<section><h2>Metrics</h2><div class="mgrid">' + "".join(blocks) + "</div></section>"


def _page(out, found, found_live, stale, expected, missing, failure, summary, status, fell_back=None,
          contest=None, runner_up=(), finer=None):
    model = _model_name(out, found)
    cls, title, text = _outcome(expected, missing, failure)
    if contest:
        title += f" ({contest['contest.kept']} mesh kept)"
        text += f"<br>The polycube mesh's {_e(contest.get('contest.reason', ''))}, so the grid mesher meshed the model too"
        if "contest.grid_error" in contest:
            text += f", but failed (<code>{_e(contest['contest.grid_error'])}</code>); the polycube mesh is kept."
        else:
            figures = _mesh_figures(contest, "contest.runner_up.")
            text += (f" and the mesh nearer the quality targets is kept. The {'polycube' if contest['contest.kept'] == 'grid' else 'grid'} "
                     f"mesh ({figures}) is in <code>{_e(contest.get('contest.runner_up_folder', ''))}</code>; "
                     "<code>pipeline.compare_grid_below</code>, <code>compare_grid_mean_below</code> and "
                     "<code>compare_grid_hausdorff_above = 0</code> keep any polycube mesh that meets the bounds.")
    elif fell_back:
        cls = "warn" if cls == "ok" else cls
        title += " (grid fallback)"
        text += (f"<br>Stage <b>{_e(fell_back.get('fallback.stage', ''))}</b> failed (<code>"
                 f"{_e(fell_back.get('fallback.type', ''))}</code> {_e(fell_back.get('fallback.error', ''))}), so the volume was meshed by the grid-based fallback (gridmesh) "
                 "instead of the polycube; <code>pipeline.fallback = \"none\"</code> stops there instead.")
        if fell_back.get("fallback.grid_refinements"):
            from . import registry

            text += (f" The grid was refined {int(fell_back['fallback.grid_refinements'])} time(s) (cells "
                     f"{registry.GRID_REFINEMENT} x as large) after {_e(fell_back.get('fallback.refined_after', ''))}")
    if finer:
        text += (f"<br>The grid mesh's {_e(finer.get('finer_grid.reason', ''))}, so the grid route ran again with "
                 f"finer cells; the {_e(finer['finer_grid.kept'])} grid mesh is kept")
        if "finer_grid.error" in finer:
            text += f" (the finer one failed: <code>{_e(finer['finer_grid.error'])}</code>)."
        else:
            text += (f", the other one is in <code>{_e(finer.get('finer_grid.other_folder', ''))}</code> "
                     "(<code>pipeline.grid_target_refinements = 0</code> keeps the first grid mesh).")
    refined = reports.read_tet_refinement(out)
    if refined:
        text += (f"<br>The tet mesh was refined {int(refined['pipeline.tet_refinements'])} time(s) (edges "
                 f"{float(refined.get('pipeline.tet_edge_factor', 0.5)):.2f} x as long) after "
                 f"{_e(refined.get('pipeline.refined_after', ''))}")
    retried = reports.read_finer_tets(out)
    if retried:
        text += f"<br>The first attempt missed a target ({_e(retried.get('finer_tets.reason', ''))})"
        if "finer_tets.error" in retried:
            text += (f", so the run was tried again from finer tets, which failed (<code>"
                     f"{_e(retried['finer_tets.error'])}</code>); the first attempt is kept.")
        else:
            figures = _mesh_figures(retried, "finer_tets.other.")
            other = "coarser" if retried["finer_tets.kept"] == "finer" else "finer"
            text += (f", so the run was tried again from finer tets; the attempt from the "
                     f"{_e(retried['finer_tets.kept'])} tets is kept, the one from the {other} tets ({figures}) is "
                     f"in <code>{_e(retried.get('finer_tets.other_folder', ''))}</code> "
                     "(<code>pipeline.tet_target_refinement = false</code> keeps the first attempt).")
    now = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>hexcube report: {_e(model)}</title>
<style>{_CSS}</style></head>
<body><main>
<header><div class="brand">hexcube run report</div><h1>{_e(model)}</h1>
<div class="outcome {cls}"><b>{title}</b> &mdash; {text}</div>
<div class="dim">run folder <code>{_e(Path(out).resolve())}</code> &middot; generated {now}</div></header>
{_headline(summary)}
{_stage_table(found, expected, status, stale)}
{_gallery(list(found_live) + list(runner_up))}
{_metrics_tables(found_live)}
</main></body></html>
"""


_CSS = """
:root { --fg:#1d2430; --dim:#6b7482; --line:#e3e6ea; --bg:#f6f7f9; --ok:#1b7f3b; --okbg:#e6f4ea;
        --bad:#b3261e; --badbg:#fce8e6; --warn:#8a5a00; --warnbg:#fff4d6; --acc:#2f5d8a; }
* { box-sizing: border-box; }
body { margin:0; background:var(--bg); color:var(--fg);
       font:15px/1.45 -apple-system, "Segoe UI", Roboto, "DejaVu Sans", Helvetica, Arial, sans-serif; }
main { max-width:1200px; margin:0 auto; padding:24px 28px 48px; }
header { margin-bottom:8px; }
.brand { color:var(--acc); font-weight:600; letter-spacing:.04em; text-transform:uppercase; font-size:12px; }
h1 { margin:2px 0 12px; font-size:28px; }
h2 { font-size:18px; margin:28px 0 10px; padding-bottom:4px; border-bottom:2px solid var(--line); }
h3 { font-size:14px; margin:0 0 6px; color:var(--acc); text-transform:uppercase; letter-spacing:.03em; }
code { font-family:"DejaVu Sans Mono", Menlo, Consolas, monospace; font-size:.9em; }
.dim { color:var(--dim); font-size:13px; }
.outcome { padding:10px 14px; border-radius:6px; margin:0 0 8px; border-left:5px solid; }
.outcome.ok { background:var(--okbg); border-color:var(--ok); }
.outcome.fail { background:var(--badbg); border-color:var(--bad); }
.outcome.warn { background:var(--warnbg); border-color:var(--warn); }
.cards { display:flex; flex-wrap:wrap; gap:12px; }
.card { background:#fff; border:1px solid var(--line); border-radius:8px; padding:10px 16px; min-width:150px;
        border-top:4px solid var(--line); }
.card .v { font-size:24px; font-weight:600; font-variant-numeric:tabular-nums; }
.card .k { color:var(--dim); font-size:13px; }
.card.good { border-top-color:var(--ok); } .card.warn { border-top-color:#e0a800; }
.card.bad { border-top-color:var(--bad); } .card.bad .v { color:var(--bad); }
table { border-collapse:collapse; background:#fff; }
th, td { padding:5px 10px; border-bottom:1px solid var(--line); text-align:left; vertical-align:top; }
th { font-size:12px; text-transform:uppercase; letter-spacing:.03em; color:var(--dim); background:#fafbfc; }
td.num, th.num { text-align:right; font-variant-numeric:tabular-nums; }
table.stages { width:100%; border:1px solid var(--line); border-radius:6px; }
tr.missing td { color:var(--bad); }
tr.total td { font-weight:600; border-top:2px solid var(--line); border-bottom:none; }
.pill { display:inline-block; padding:0 8px; border-radius:10px; font-size:12px; font-weight:600; }
.pill.cached { background:#e8eef6; color:var(--acc); } .pill.computed { background:var(--okbg); color:var(--ok); }
.pill.fail { background:var(--badbg); color:var(--bad); }
.pill.stale { background:var(--warnbg); color:var(--warn); }
tr.stale td { color:var(--dim); }
.gallery { display:grid; grid-template-columns:repeat(auto-fill, minmax(360px, 1fr)); gap:14px; }
figure { margin:0; background:#fff; border:1px solid var(--line); border-radius:8px; padding:8px; }
figure img { width:100%; height:auto; display:block; border-radius:4px; }
figcaption { font-size:13px; color:var(--dim); padding:6px 2px 0; text-align:center; }
.mgrid { display:grid; grid-template-columns:repeat(auto-fill, minmax(340px, 1fr)); gap:14px; align-items:start; }
.mblock { background:#fff; border:1px solid var(--line); border-radius:8px; padding:10px 12px; }
table.metrics { width:100%; font-size:13px; }
table.metrics td { padding:3px 6px; }
table.metrics td:first-child { color:#3b4452; white-space:nowrap; }
table.metrics td.num { overflow-wrap:anywhere; }
table.metrics tr.sub td { font-weight:600; color:var(--dim); background:#fafbfc; font-size:12px; }
table.metrics tr:last-child td { border-bottom:none; }
"""


def add_parser(subparsers):
    """Register ``hexcube report`` on an argparse sub-parser collection."""
    p = subparsers.add_parser(
        "report", help="write a self-contained HTML report (pictures, metrics, timings) of a run folder",
        description="Write OUT/report.html for a run folder: the outcome (success, or which stage did not "
                    "complete), the hex-quality headline, every stage's wall time and cache state, all PNG "
                    "pictures of the stage folders (embedded, no external files) and every stage's metrics.",
    )
    p.add_argument("--out", "-o", required=True, metavar="DIR", help="run folder written by `hexcube run`")
    p.add_argument("--until", metavar="STAGE",
                   help="the run was meant to stop after STAGE (so later missing stages are not a failure)")
    return p


def command(args) -> int:
    """``hexcube report``: write the report and print its path (CLI boundary)."""
    from rich.console import Console

    from . import registry

    stages = None
    if getattr(args, "until", None):
        names = registry.names()
        if args.until not in names:
            raise ConfigError(f"--until {args.until!r} is not a built stage; stages: {', '.join(names)}.")
        stages = names[: names.index(args.until) + 1]
    path = write_report(args.out, stages=stages)
    Console().print(f"report written to {path}", highlight=False, soft_wrap=True)
    return 0
