"""Benchmark result files: results.csv, results.json, RESULTS.md and plots, all read from the runs' summary.json."""
from __future__ import annotations

from pathlib import Path

from .files import write_json
from .targets import sharp_edge_bounds

#: how a run that computed nothing reports its peak memory: that of the run that computed its stages
REMEMBERED_PEAK = " (of the run that computed it)"

#: result column -> candidate summary keys, first present wins
COLUMNS = (
    ("triangles", ("input.n_faces",)),
    ("tets", ("tetrahedralize.n_tets",)),
    ("charts", ("labeling.charts",)),
    ("corners", ("labeling.corners",)),
    ("steps_inserted", ("repair.steps_inserted",)),
    ("infeasible_axes_before", ("repair.infeasible_axes_before",)),
    ("infeasible_axes_after", ("repair.infeasible_axes_after",)),
    ("triangles_relabeled", ("repair.triangles_relabeled",)),
    ("repair_rounds", ("repair.rounds",)),
    ("repair_converged", ("repair.converged",)),
    ("repair_reverted", ("repair.reverted",)),
    ("repair_lp_s", ("repair.lp_s",)),
    ("quick_polycube_flipped", ("repair.quick_polycube_flipped",)),
    ("labeling_valid", ("labeling.valid",)),
    ("hexes", ("hex.count", "voxelize.n_hex")),
    ("min_sj", ("hex.min_scaled_jacobian",)),
    ("mean_sj", ("hex.mean_scaled_jacobian",)),
    ("inverted_hexes", ("hex.inverted",)),
    ("hexes_sj_below_0_2", ("hex.below_0_2",)),
    ("hausdorff_rel", ("hex.hausdorff_rel",)),
    ("hausdorff_vertices_rel", ("hex.hausdorff_vertices_rel",)),  # at the input's vertices only
    ("distance_p99_rel", ("hex.distance_p99_rel",)),
    ("fallback", ("fallback.stage",)),   # the polycube-route stage whose failure the grid mesher covered
    ("fallback_type", ("fallback.type",)),  # GridMeshBetter: the grid mesh beat a poor polycube mesh
    ("kept", ("contest.kept",)),          # polycube / grid, when a poor polycube mesh met the grid mesh
    ("runner_up_min_sj", ("contest.runner_up.hex.min_scaled_jacobian",)),
    ("worst_hex_edge_deg", ("postprocess.worst_hex_edge_deg",)),  # the input edge at the worst hex, 180: none
)

#: the Gregson-style table of RESULTS.md: header -> result column
GREGSON = (("#tets", "tets"), ("#charts", "charts"), ("#corners", "corners"), ("#steps", "steps_inserted"),
           ("#hex", "hexes"), ("min SJ", "min_sj"), ("avg SJ", "mean_sj"), ("#SJ<0.2", "hexes_sj_below_0_2"),
           ("Hausdorff", "hausdorff_rel"), ("dist p99", "distance_p99_rel"), ("t_total", "t_total"))

#: the label-repair table of RESULTS.md (repair-on runs): header -> result column
REPAIR = (("#tri", "triangles"), ("infeasible before", "infeasible_axes_before"),
          ("infeasible after", "infeasible_axes_after"), ("#steps", "steps_inserted"),
          ("#relabelled", "triangles_relabeled"), ("rounds", "repair_rounds"), ("LP s", "repair_lp_s"),
          ("t_repair", "t_repair"), ("fast-polycube flips", "quick_polycube_flipped"),
          ("valid", "labeling_valid"), ("converged", "repair_converged"), ("reverted", "repair_reverted"))

#: published figures (sources and caveats: benchmarks/REFERENCES.md)
REFERENCES = (
    ("Gregson, Sheffer, Zhang 2011 (SIGGRAPH), range over their models", "0.13 \u2013 0.27", "0.85 \u2013 0.95",
     "range as quoted in the benchmark issue; not yet checked against the paper's table"),
    ("Fu, Bai, Liu 2016 (PG), best models", "up to 0.43 \u2013 0.48", "0.93",
     "as quoted in the benchmark issue; not yet checked against the paper's table"),
    ("Fu, Bai, Liu 2016, Elephant (48k tets, 46 994 hexes)", "0.231", "0.887",
     "verified: project page, Figure 1"),
)


def flat_row(rec: dict) -> dict:
    """One results.csv row of a record: identity, the COLUMNS, per-stage times, memory, outcome."""
    s = rec.get("summary") or {}
    row = {"model": rec["model"], "mode": rec["mode"], "success": rec["success"],
           "failed_stage": rec["failed_stage"] or "", "failure": rec["failure"] or ""}
    for col, keys in COLUMNS:
        row[col] = next((s[k] for k in keys if k in s), None)
    times = {k[5:]: v for k, v in s.items() if k.startswith("time.")}
    for stage, t in times.items():
        row[f"t_{stage}"] = round(float(t), 3)
    row["t_total"] = round(sum(float(t) for t in times.values()), 3) if times else None
    row["tet_refinements"] = s.get("pipeline.tet_refinements", 0)
    row["finer_grid"] = s.get("finer_grid.kept", "")  # "finer" / "coarser": a grid mesh made again finer
    row["finer_tets"] = s.get("finer_tets.kept", "")  # "finer" / "coarser": tried again from finer tets
    for k in ("peak_rss_mb", "peak_rss_method", "wall_s", "stages_cached", "stages_computed", "run", "report"):
        row[k] = rec.get(k)
    return row


def write_results(out, records, meta) -> dict:
    """results.csv, results.json, RESULTS.md and the plots in ``out``; returns their paths."""
    import csv
    import io as _io

    from .files import write_text

    out = Path(out)
    rows = [flat_row(r) for r in records]
    longest = max(rows, key=len) if rows else {}
    times = [k for k in longest if k.startswith("t_") and k != "t_total"]
    times += [k for r in rows for k in r if k.startswith("t_") and k != "t_total" and k not in times]
    times = list(dict.fromkeys(times))
    base = [k for k in (rows[0] if rows else {}) if not (k.startswith("t_") and k != "t_total")]
    cut = base.index("t_total") if "t_total" in base else len(base)
    header = base[:cut] + times + base[cut:]
    buf = _io.StringIO()
    w = csv.DictWriter(buf, fieldnames=header, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r.get(k) is None else r.get(k) for k in header})
    files = {"csv": out / "results.csv", "json": out / "results.json", "md": out / "RESULTS.md"}
    write_text(files["csv"], buf.getvalue())
    runs = [dict(row, summary=rec.get("summary") or {}) for row, rec in zip(rows, records)]
    write_json(files["json"], {"meta": meta, "runs": runs})
    files.update(_plots(out, rows, meta["modes"]))
    write_text(files["md"], results_markdown(rows, meta, {k: v.name for k, v in files.items() if k.endswith("_png")}))
    return files


def _fmt(v, col=""):
    if v is None or v == "":
        return "\u2013"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, list):  # axes 0..2
        return "".join("XYZ"[int(d)] for d in v) or "none"
    if isinstance(v, float):
        if col.startswith("t_"):
            return f"{v:.1f}"
        return f"{v:.2e}" if (v != 0 and abs(v) < 1e-2) else f"{v:.3f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def results_markdown(rows, meta, plots) -> str:
    """RESULTS.md: a Gregson-style table per mode, the with/without-repair summary, plots, references."""
    modes = meta["modes"]
    title = {"on": "Repair on", "off": "Repair off", "single": "Runs"}
    lines = ["# hexcube benchmark results", ""]
    models = list(dict.fromkeys(r["model"] for r in rows))
    lines.append(f"{len(models)} model(s), {len(rows)} run(s); config `{meta.get('config') or 'defaults'}`"
                 + (f", overrides `{' '.join(meta['overrides'])}`" if meta.get("overrides") else "")
                 + (f", stopped after `{meta['until']}`" if meta.get("until") else "")
                 + f"; generated {meta.get('created', '')}"
                 + (f" from code `{meta['code']}`" if meta.get("code") else "") + ".")
    if meta.get("note"):
        lines += ["", f"**Note:** {meta['note']}"]
    methods = {r["peak_rss_method"] for r in rows if r.get("peak_rss_method")}
    measured = sorted({m.removesuffix(REMEMBERED_PEAK) for m in methods})
    memory = ", ".join(measured) or "not measured"
    if any(m.endswith(REMEMBERED_PEAK) for m in methods):
        memory += "; a run whose stages all came from the cache shows the peak of the run that computed them"
    lines += ["", "Times are the stages' compute wall times in seconds (a cached stage counts with its original "
              "time). Peak memory: " + memory + ". Hausdorff (the input surface sampled "
              "about a quarter of a hex edge apart) and dist p99 (all but 1 % of the input's area within it of "
              "the hex surface) are relative to the bounding-box diagonal. Each model name links to its run "
              "report."]
    for mode in modes:
        mrows = [r for r in rows if r["mode"] == mode]
        lines += ["", f"## {title[mode]}", "",
                  "| model | " + " | ".join(h for h, _ in GREGSON) + " | peak MB | outcome |",
                  "|---|" + "---:|" * (len(GREGSON) + 1) + "---|"]
        for r in mrows:
            outcome = _outcome(r)
            if r.get("finer_tets") == "finer":
                outcome += ", on a finer tet mesh for the targets"
            elif r.get("tet_refinements"):
                outcome += ", on a finer tet mesh"
            if r.get("finer_tets") == "coarser":
                outcome += " (a finer tet mesh did worse)"
            if r.get("finer_grid") == "finer":
                outcome += ", on a finer grid for the targets"
            outcome += _sharp_edge_note(r.get("worst_hex_edge_deg"))
            cells = [_fmt(r.get(col), col) for _, col in GREGSON]
            name = f"[{r['model']}]({r['report']})" if r.get("report") else r["model"]
            lines.append(f"| {name} | " + " | ".join(cells)
                         + f" | {_fmt(r.get('peak_rss_mb'), 't_')} | {outcome} |")
    if "on" in modes:
        lines += ["", "## Label repair", "", "Repair-on runs: infeasible axes of the per-axis LP before and "
                  "after the repair, steps and relabelled triangles, the fast polycube's folded faces, whether "
                  "the result is valid and every axis feasible (converged), and whether an unfinished repair "
                  "that improved nothing was reverted to the input labels.", "",
                  "| model | " + " | ".join(h for h, _ in REPAIR) + " |", "|---|" + "---:|" * len(REPAIR)]
        lines += [f"| {r['model']} | " + " | ".join(_fmt(r.get(col), col) for _, col in REPAIR) + " |"
                  for r in rows if r["mode"] == "on" and r.get("infeasible_axes_before") is not None]
    if set(modes) == {"on", "off"}:
        lines += ["", "## With and without repair", ""] + _comparison(rows)
    failed = [r for r in rows if not r["success"]]
    if failed:
        lines += ["", "## Failures", ""]
        lines += [f"- **{r['model']}** ({r['mode']}), stage `{r['failed_stage']}`: {r['failure']}" for r in failed]
    if plots:
        lines += ["", "## Plots", ""]
        captions = {"min_sj_png": "Min scaled Jacobian per model", "success_png": "Outcome per mode",
                    "stage_times_png": "Time per stage"}
        lines += [f"![{captions.get(k, k)}]({v})" for k, v in plots.items()]
    lines += ["", "## Published reference numbers", "",
              "Scaled Jacobian of the final hex meshes as published (sources: `benchmarks/REFERENCES.md`).", "",
              "| method | min SJ | avg SJ | note |", "|---|---|---|---|"]
    lines += [f"| {m} | {a} | {b} | {n} |" for m, a, b, n in REFERENCES]
    return "\n".join(lines) + "\n"


def _outcome(r) -> str:
    """The outcome cell of a run's row in RESULTS.md."""
    if not r["success"]:
        return f"**failed** at {r['failed_stage']}"
    other = r.get("runner_up_min_sj")
    if _grid_kept(r):
        return f"grid mesh, better than the polycube mesh (min SJ {_fmt(other)})"
    if r.get("fallback"):
        return f"grid fallback ({r['fallback']} failed)"
    if r.get("kept") == "polycube":
        return f"ok, better than the grid mesh (min SJ {_fmt(other)})" if other is not None else "ok (the grid route failed)"
    return "ok"


def _sharp_edge_note(degrees) -> str:
    """The outcome cell's note on the input edge a corner of the worst hex lies on, when it is sharp
    enough to bound the minimum (:func:`pipeline.targets.sharp_edge_bounds`)."""
    bounds = sharp_edge_bounds(degrees)
    if bounds is None:
        return ""
    alone, padded = bounds
    return f"; worst hex on a {degrees:.0f}\u00b0 input edge (at most {alone:.2f}, {padded:.2f} padded)"


def _grid_kept(r) -> bool:
    """The polycube route made a mesh, and the grid mesh beat it (``pipeline.compare_grid_below``)."""
    return r.get("fallback_type") == "GridMeshBetter"


def _through_polycube(r) -> bool:
    """The run meshed, and its mesh is the polycube mesh."""
    return bool(r["success"] and not r.get("fallback"))


def _polycube_route_ok(r) -> bool:
    """The run meshed, and the polycube route made a mesh (kept, or beaten by the grid mesh)."""
    return _through_polycube(r) or bool(r["success"] and _grid_kept(r))


def _comparison(rows) -> list[str]:
    by = {(r["model"], r["mode"]): r for r in rows}
    models = list(dict.fromkeys(r["model"] for r in rows))
    stats = {}
    for mode in ("on", "off"):
        rs = [by[(m, mode)] for m in models if (m, mode) in by]
        ok = [r for r in rs if r["success"]]
        polycube = [r for r in rs if _through_polycube(r)]
        beaten = [r for r in rs if r["success"] and _grid_kept(r)]
        sj = [r["mean_sj"] for r in ok if r.get("mean_sj") is not None]
        mins = [r["min_sj"] for r in ok if r.get("min_sj") is not None]
        inv = [r["inverted_hexes"] for r in ok if r.get("inverted_hexes") is not None]
        stats[mode] = [
            f"{len(polycube)}/{len(rs)} ({100.0 * len(polycube) / max(len(rs), 1):.0f} %)",
            f"{len(beaten)}/{len(rs)}",
            f"{len(ok) - len(polycube) - len(beaten)}/{len(rs)}",
            _fmt(sum(inv)) if inv else "\u2013",
            _fmt(sum(sj) / len(sj)) if sj else "\u2013",
            _fmt(min(mins)) if mins else "\u2013",
            _fmt(sum(float(r["t_total"] or 0.0) for r in rs), "t_"),
        ]
    labels = ["meshed through the polycube", "grid mesh kept over a poorer polycube mesh", "meshed by the grid fallback",
              "hexes with SJ \u2264 0 (sum)", "mean SJ (mean over models)", "min SJ (worst model)", "t_total (sum, s)"]
    out = ["| | repair on | repair off |", "|---|---:|---:|"]
    out += [f"| {lab} | {a} | {b} |" for lab, a, b in zip(labels, stats["on"], stats["off"])]
    changed, noise = [], []
    for m in models:
        a, b = by.get((m, "on")), by.get((m, "off"))
        if a is None or b is None:
            continue
        a_ok, b_ok = _polycube_route_ok(a), _polycube_route_ok(b)
        if a_ok != b_ok:
            win = "on" if a_ok else "off"
            loser = b if a_ok else a
            why = (f"failed at `{loser['failed_stage']}`: {loser['failure']}" if not loser["success"]
                   else f"`{loser['fallback']}` failed, meshed by the grid fallback")
            (noise if _labels_left_alone(a) else changed).append(
                f"- **{m}**: the polycube route succeeds only with repair {win} (repair {loser['mode']}: {why})")
        elif a["success"] and (a.get("inverted_hexes") or 0) > 0 and not (b.get("inverted_hexes") or 0) > 0 \
                or b["success"] and (b.get("inverted_hexes") or 0) > 0 and not (a.get("inverted_hexes") or 0) > 0:
            changed.append(f"- **{m}**: inverted hexes {_fmt(a.get('inverted_hexes'))} with repair, "
                           f"{_fmt(b.get('inverted_hexes'))} without")
    out += ["", "Models where repair changes the outcome:" + ("" if changed else " none.")] + changed
    if noise:
        out += ["", "Models whose outcome differs by mode although the repair left the input labels as they were "
                "(it changed nothing, or was reverted): not the repair's doing; the two modes did not mesh the same "
                "tets (their runs' tet refinement records differ) or a later stage is not deterministic:"] + noise
    return out


def _labels_left_alone(row) -> bool:
    """Whether a repair-on run meshed its input labels: the repair was reverted or inserted and relabelled
    nothing."""
    if row.get("repair_reverted") in (True, "True", "true", 1):
        return True
    counts = [row.get("steps_inserted"), row.get("triangles_relabeled")]
    return all(c not in (None, "") and float(c) == 0 for c in counts)


def _figure(w, h):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path):
    from .files import atomic_path

    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")


def _plots(out, rows, modes) -> dict:
    """min_sj.png, success.png, stage_times.png (matplotlib Agg, no pyplot state)."""
    import numpy as np

    colors = {"on": "#2f5d8a", "off": "#d9822b", "single": "#2f5d8a"}
    models = list(dict.fromkeys(r["model"] for r in rows))
    by = {(r["model"], r["mode"]): r for r in rows}
    files = {}

    fig = _figure(max(5.0, 0.9 * len(models) + 2.5), 3.6)
    ax = fig.add_subplot()
    x = np.arange(len(models))
    width = 0.8 / len(modes)
    ax.axhspan(0.13, 0.27, color="0.85", zorder=0, label="Gregson 2011 min SJ range")
    for i, mode in enumerate(modes):
        vals = [by.get((m, mode), {}).get("min_sj") for m in models]
        ys = [np.nan if v is None else v for v in vals]
        ax.bar(x + (i - (len(modes) - 1) / 2) * width, ys, width, color=colors[mode], label=f"repair {mode}"
               if mode != "single" else "min SJ", zorder=2)
        for xi, v in zip(x, vals):
            if v is None:
                ax.text(xi + (i - (len(modes) - 1) / 2) * width, 0.01, "\u00d7", ha="center", va="bottom",
                        color=colors[mode], fontsize=12)
    ax.set_xticks(x, models, rotation=30 if len(models) > 4 else 0, ha="right" if len(models) > 4 else "center")
    ax.set_ylabel("min scaled Jacobian")
    ax.set_ylim(min(0.0, *[r["min_sj"] for r in rows if r.get("min_sj") is not None] or [0.0]), 1.0)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_title("Min SJ per model (\u00d7 = no hex mesh)")
    ax.legend(fontsize=8, loc="upper right")
    files["min_sj_png"] = out / "min_sj.png"
    _save(fig, files["min_sj_png"])

    fig = _figure(4.5, 3.2)
    ax = fig.add_subplot()
    fail_stages = list(dict.fromkeys(r["failed_stage"] for r in rows if not r["success"]))
    ok = [sum(1 for r in rows if r["mode"] == mode and _through_polycube(r)) for mode in modes]
    grid = [sum(1 for r in rows if r["mode"] == mode and r["success"]) - n for mode, n in zip(modes, ok)]
    names = [f"repair {m}" if m != "single" else "runs" for m in modes]
    ax.bar(names, ok, color="#1b7f3b", label="polycube")
    ax.bar(names, grid, bottom=ok, color="#e0a800", label="grid mesh")
    bottom = np.array(ok, dtype=float) + np.array(grid, dtype=float)
    reds = ["#b3261e", "#e06055", "#f2a49c", "#7a1a14", "#c9504a"]
    for j, st in enumerate(fail_stages):
        n = [sum(1 for r in rows if r["mode"] == mode and not r["success"] and r["failed_stage"] == st)
             for mode in modes]
        ax.bar(names, n, bottom=bottom, color=reds[j % len(reds)], label=f"failed at {st}")
        bottom += n
    ax.set_ylabel("runs")
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_ylim(0, max(1.0, float(bottom.max())) * 1.4)     # room for the legend above the bars
    ax.set_title("Outcome per mode")
    ax.legend(fontsize=8)
    files["success_png"] = out / "success.png"
    _save(fig, files["success_png"])

    stages = list(dict.fromkeys(k[2:] for r in rows for k in r if k.startswith("t_") and k != "t_total"))
    labels = [f"{r['model']} ({r['mode']})" for r in rows]
    fig = _figure(7.5, max(3.0, 0.35 * len(rows) + 2.2))
    ax = fig.add_subplot()
    left = np.zeros(len(rows))
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    for j, st in enumerate(stages):
        v = np.array([float(r.get(f"t_{st}") or 0.0) for r in rows])
        ax.barh(labels, v, left=left, color=cmap(j % 10), label=st)
        left += v
    ax.invert_yaxis()
    ax.set_xlabel("wall time (s)")
    ax.set_title("Time per stage")
    if stages:  # below the axes, never over the bars
        ax.legend(fontsize=8, ncols=min(5, len(stages)), loc="upper center", bbox_to_anchor=(0.5, -0.22 - 0.6 / len(rows)),
                  frameon=False)
    files["stage_times_png"] = out / "stage_times.png"
    _save(fig, files["stage_times_png"])
    return files
