"""A finished run whose mesh misses a quality target, tried once more from a finer tet mesh.

The tet mesh is a draw (pytetwild is not deterministic, even on one thread) and the polycube route's
charts are as good as the tets they are made of: on one draw cinolib_bunny's polycube mesh came out at
min SJ 0.154 and its grid mesh at 0.201, on tets with edges 0.77 x as long at 0.358 / 0.938 / 0.84 %.
The second attempt runs as a run of its own in :data:`OTHER_TETS` inside the run folder, so the first
one's stage folders stay whole; the attempt nearer the targets (scored as the comparison of the
polycube and the grid mesh scores them) ends up in the run folder's stage folders, the other one in
:data:`OTHER_TETS`. A finer attempt that wins is remembered as a failure's refinement is
(``tet_refinement.json``), so a rerun starts from its tets; a coarser one that wins is simply the run's,
and a rerun compares again from the cache.
"""
from __future__ import annotations

import dataclasses
import os
import re
import tempfile
from pathlib import Path

from . import registry, targets
from .files import read_json
from stages.mesh.errors import HexcubeError

#: folder of a run folder that holds the other attempt (the finer tets' or, once they won, the coarser)
OTHER_TETS = "other_tets"

#: marks the rows of the attempt that was not kept
OTHER_STATUS = " (other tets)"

#: what a run folder's attempt consists of: its stage folders (twins included), remembered failures, and
#: the files that describe it
_ATTEMPT_ENTRY = re.compile(r"^\d\d_[a-z_]+(\.failed\.json)?$")
_ATTEMPT_FILES = ("summary.json", "report.html", "tet_refinement.json")


def wanted(summary: dict, rows: list, options: dict) -> str:
    """Why the finished run with this ``summary`` and these ``rows`` is tried again from finer tets, or ""
    when it is not: ``pipeline.tet_target_refinement`` off, no refinement left (``tet_refinements``), the
    tets already refined, a failed run, tets given with the input (nothing to refine), or every target
    met."""
    tets = [r for r in rows if r.name == registry.TET_STAGE]
    if (not options["tet_target_refinement"] or options["tet_refinements"] < 1 or not tets
            or "pipeline.tet_refinements" in summary or "failed.stage" in summary
            or summary.get("input.n_input_tets", 0)):
        return ""
    missed = targets.misses(summary, options)
    return f"the mesh's {' and '.join(missed.values())}" if missed else ""


def retry(out, config, summary, rows, attempt, hooks, input_key, route):
    """Run the attempt from finer tets when :func:`wanted` says so and keep the one nearer the targets.

    ``attempt(folder, memo)`` runs the whole pipeline into ``folder`` from the tet parameters of the
    refinement ``memo`` and returns its rows; ``rows`` and ``summary`` are the finished first attempt's;
    ``input_key`` its input stage's cache key and ``route`` its :func:`runner.route_signature`. Returns
    (the rows of both attempts, the kept one's last; the ``finer_tets.*`` summary entries; the refinement
    record to remember when the finer attempt is kept, else None), or None when nothing was tried.
    """
    options = config["pipeline"]
    reason = wanted(summary, rows, options)
    if not reason:
        return None
    tets = next(r for r in reversed(rows) if r.name == registry.TET_STAGE)
    finer = registry.refine_tets(config[registry.TET_STAGE], tets.metrics, options["refine_max_tets"])
    if finer is None:
        return None
    params, factor = finer
    last = rows[-1].name
    memo = {"input_key": input_key, "base": config[registry.TET_STAGE], "route": route, "params": params,
            "pipeline.tet_refinements": 1, "pipeline.tet_edge_factor": factor,
            "pipeline.refined_after": f"{last}: {reason}"}
    info = {"finer_tets.reason": reason, "finer_tets.other_folder": OTHER_TETS}
    getattr(hooks, "finer_tets", lambda *_: None)(dict(info, **memo))  # optional hook
    other = Path(out) / OTHER_TETS
    try:
        fine_rows = attempt(other, memo)
    except HexcubeError as exc:  # the first attempt stays the run's
        info.update({"finer_tets.kept": "coarser", "finer_tets.error": str(exc)})
        getattr(hooks, "finer_tets", lambda *_: None)(info)
        return rows, info, None
    fine = read_json(other / "summary.json") or {}
    finer_wins = "hex.min_scaled_jacobian" in fine and targets.closer(fine, summary, options)
    loser = summary if finer_wins else fine
    info["finer_tets.kept"] = "finer" if finer_wins else "coarser"
    info.update({f"finer_tets.other.{m}": loser[m] for m in targets.OTHER_MESH_METRICS if m in loser})
    remember = None
    if finer_wins:
        swap_attempts(out, other)
        kept_rows, other_rows = [_moved(r, other, out) for r in fine_rows], [_moved(r, out, other) for r in rows]
        remember = dict(memo, **info, attempts=[_record(r, out) for r in _as_other(other_rows)])
    else:
        kept_rows, other_rows = rows, fine_rows
    getattr(hooks, "finer_tets", lambda *_: None)(info)
    # the kept attempt last: the summary and the report take each stage's status and figures from it
    return _as_other(other_rows) + kept_rows[1:], info, remember


def _as_other(rows) -> list:
    """``rows`` of the attempt not kept: marked, their figures left out of the summary (times stay)."""
    return [dataclasses.replace(r, metrics={},
                                status=r.status if r.status.endswith(OTHER_STATUS) else r.status + OTHER_STATUS)
            for r in rows]


def _moved(row, old, new):
    """``row`` with its folder under ``new`` instead of ``old`` (the attempts were swapped)."""
    try:
        return dataclasses.replace(row, folder=Path(new) / Path(row.folder).relative_to(old))
    except ValueError:
        return row


def _record(row, out) -> dict:
    """``row``, of the attempt not kept, as the refinement record keeps it for a rerun, which shows it as
    cached (``runner._recorded_row`` reads it back)."""
    status = row.status.removesuffix(OTHER_STATUS)
    if "cached" not in status:
        status = "failed (cached)" if status.startswith("failed") else "cached"
    return {"name": row.name, "status": status + OTHER_STATUS, "wall_s": row.wall_s,
            "folder": str(Path(row.folder).relative_to(out)), "metrics": {}}


def swap_attempts(out, other):
    """Exchange the attempt in run folder ``out`` with the one in its ``other`` folder: every stage folder
    and remembered failure (:data:`_ATTEMPT_ENTRY`), the summary, report and refinement record. Each entry
    moves by a rename; an interrupted swap leaves attempts whose stage folders a later run verifies by
    their keys."""
    out, other = Path(out), Path(other)
    names = {p.name for d in (out, other) for p in d.iterdir()
             if _ATTEMPT_ENTRY.match(p.name) or p.name in _ATTEMPT_FILES}
    parking = Path(tempfile.mkdtemp(prefix=".attempt.swap.", dir=out))
    for name in sorted(names):
        a, b = out / name, other / name
        if a.exists():
            os.replace(a, parking / name)
        if b.exists():
            os.replace(b, a)
        if (parking / name).exists():
            os.replace(parking / name, b)
    parking.rmdir()


def forget(out):
    """Remove the other attempt of run folder ``out`` (``hexcube cache clear`` from the tets on)."""
    import shutil

    shutil.rmtree(Path(out) / OTHER_TETS, ignore_errors=True)

