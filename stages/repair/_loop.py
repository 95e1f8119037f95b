"""Outer loop of the label repair (algorithm.md §4.7; Sokolov-Ray Algorithm 1) on a surface (V, F, L).

round: local cleanup (step bands are kept) -> opposite-label bands -> per-axis feasibility LP (merged chart
unknowns, the fast path) -> for every infeasible axis (infeasible axes first, rotated on a deadlock): slack
LP (on the conflicting region of the ascending loops first, §4.9), one step per horizontal chart -> repeat.
Every LP runs in the deformed input Y, with the label-implied rows of :func:`._axis_lp.wall_rows` on the
edited faces; the fast polycube is *not* the reference geometry (§4.2 says it should be, but its own
coordinates solve every LP on it: the feasibility decision would be void). Stops when every axis is
feasible, after ``max_rounds`` rounds, when a (charts, boundaries, corners, invalidity) signature repeats
(validity-first's guard against cycling), or when a round's steps do not lower the LP slack by
``min_progress``. At the end, invalid labels get one more cleanup that does not spare the step bands
(:func:`_tidy`); once every axis is feasible, strictly invalid corners are then split by one-ring relabels
that keep every axis feasible and do not collapse walls of the fast polycube (:mod:`._corners`). Last, +d
and -d charts that a plane class forces coplanar are cut apart (:func:`._opposite.separate_coplanar`),
when that makes no axis infeasible; only then, so that the rounds run as without them (cutting inside
the rounds changed the steps and lost a model that the rounds alone repair).

:func:`repair_labels` runs the loop a second time with ``strict_cuts`` when the first pass does not
converge on labels with at most one infeasible axis: every jump must cut its chart, and a cut at a
chart corner costs up to ``1 + STRICT_TIE_BREAK`` times one far from the corners. A screw thread
needs both: the slack LP's cheapest cut (one per helical chart, one turn above the thread start) is
LP-realisable only through one-face jumps at the start's core corner and puts the new walls in the
planes of the core's opposite faces; one cut per chart and turn, away from the core's edges, is.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..mesh import labels
from ..mesh.errors import StageFailedError
from ..mesh.label_cleanup import cleanup, invalidity_count
from ..mesh.labeling_graph import labeling_graph
from ..mesh.validity import check_labeling
from . import _axis_lp, _bands, _opposite
from ._corners import split_corners
from ._turning import remove_turning_points
from ._quick_polycube import quick_polycube
from ._surface import Surface
from ._witness import conflict_region


#: tie-break of the strict pass: a cut at a chart corner costs up to 4x one far from the corners, more
#: than the doubled total jump of one cut per turn that a screw thread needs instead of one at its start
STRICT_TIE_BREAK = 3.0


@dataclass(frozen=True)
class Options:
    """Knobs of the loop (the public function's keyword arguments, bundled)."""

    max_rounds: int = 6
    W: float = 1e4
    eta: float = 0.05
    beta: float = 1.0
    tau_rel: float = 1e-7
    tie_break: float = 0.1
    max_rings: int = 3
    max_chart_fraction: float = 0.3
    cleanup: bool = True
    split_corners: bool = True   # final one-ring fan relabels at strictly invalid corners (§4.5.6), counted as cleanup
    unturn: bool = True          # relabels at turning points of the kept labels (V4, :func:`unturn`), counted as cleanup
    lp_region_rings: int = 3     # slack LP on the loop region widened by this many vertex rings; < 0: whole surface
    strict_cuts: bool = False    # every jump must cut its chart (the LP solved again without the others)
    min_progress: float = 0.5    # stop when a round does not remove this fraction of the previous round's LP slack


@dataclass
class Outcome:
    """What the loop did (mutable while it runs)."""

    L: np.ndarray
    L_input: np.ndarray | None = None                # labels the loop started from (edits = L != L_input)
    steps: list = field(default_factory=list)      # (Step, faces, round)
    infeasible_before: list = field(default_factory=list)
    infeasible_after: list = field(default_factory=list)
    rounds: int = 0
    lp_s: float = 0.0
    lp_retries: int = 0
    lp_disagreements: int = 0
    opposite_bands: int = 0
    tube_collars: int = 0
    coplanar_cuts: int = 0
    cleanup_changed: int = 0
    turning_point_edits: int = 0
    stopped_by_guard: bool = False
    strict_cuts: bool = False      # the labels come from the strict-cuts pass


def repair_labels(surf: Surface, Y, L, opt: Options) -> Outcome:
    """:func:`run`; when that does not converge on labels with at most one infeasible axis, :func:`run`
    again with ``strict_cuts`` and a tie-break of at least ``STRICT_TIE_BREAK``, whose outcome is kept
    if it converges. The first pass is the paper's placement (near-corner cuts barely dearer), which the
    benchmark models were validated with; as a fallback the strict pass changes none of their labels."""
    out = run(surf, Y, L, opt)
    if opt.strict_cuts or len(out.infeasible_before) > 1 or _converged(Y, surf.F, out):
        return out  # two axes infeasible from the start: the pass costs as much as the first, or more
    strict_opt = dataclasses.replace(opt, strict_cuts=True, tie_break=max(opt.tie_break, STRICT_TIE_BREAK))
    strict = run(surf, Y, L, strict_opt)
    keep, other = (strict, out) if _converged(Y, surf.F, strict) else (out, strict)
    keep.lp_s += other.lp_s
    keep.lp_retries += other.lp_retries
    keep.strict_cuts = keep is strict
    return keep


def _converged(Y, F, out: Outcome) -> bool:
    return not out.infeasible_after and check_labeling(Y, F, out.L).valid


def infeasible_axes(G, F, L, opt: Options, out: Outcome):
    """Axes whose feasibility LP (merged horizontal-chart unknowns) is infeasible in G."""
    bad = []
    for d in range(3):
        sol = _axis_lp.feasibility(G, F, L, d, eta=opt.eta, beta=opt.beta, edited=_edited(L, out))
        out.lp_s += sol.seconds
        out.lp_retries += sol.retries
        if sol.status == 2:
            bad.append(d)
    return bad


def _edited(L, out: Outcome):
    """(nF,) bool faces relabelled since the loop started, or None."""
    return None if out.L_input is None else L != out.L_input


def run(surf: Surface, Y, L, opt: Options) -> Outcome:
    """Repair ``L`` on ``surf`` with the deformed positions ``Y`` (nV, 3) as first reference geometry."""
    F, TT = surf.F, surf.TT
    tau = opt.tau_rel * surf.diag * surf.ell

    def invalidity(Lx):
        return invalidity_count(Y, F, Lx, TT)[0]

    out = Outcome(L=L.copy(), L_input=L.copy())
    out.infeasible_before = infeasible_axes(Y, F, L, opt, out)
    seen = set()
    order_shift = 0
    last_slack = np.inf
    for rnd in range(opt.max_rounds):
        if opt.cleanup:
            Lc, _ = cleanup(Y, F, out.L, teeth=True, TT=TT)
            if out.steps:  # a narrow step band looks like an island to the cleanup: the steps stay
                on = np.concatenate([f for _, f, _ in out.steps])
                Lc[on] = out.L[on]
            if (Lc != out.L).any() and _breaks_an_axis(Y, F, Lc, out.L, rnd, opt, out):
                Lc = out.L  # e.g. an unspiked boundary that turns back along a wall's upward direction
            out.cleanup_changed += int((Lc != out.L).sum())
            out.L = Lc
        Lo, n_bands = _opposite.separate_opposite(Y, F, out.L, TT, invalidity)
        if n_bands:
            out.opposite_bands += n_bands
            out.L = Lo
        out.L = _untie(F, out.L, invalidity, out)
        untouched = rnd == 0 and np.array_equal(out.L, L)
        bad = list(out.infeasible_before) if untouched else infeasible_axes(Y, F, out.L, opt, out)
        out.rounds = rnd + 1
        if not bad:
            _finish(Y, F, TT, invalidity, opt, out, [])
            return out
        g = labeling_graph(Y, F, out.L, TT=TT)
        sig = (g.n_charts, g.n_boundaries, g.n_corners, invalidity(out.L), tuple(bad))
        if sig in seen:
            out.stopped_by_guard = True
            break
        seen.add(sig)
        bad = bad[order_shift % len(bad):] + bad[:order_shift % len(bad)]
        inserted, slack = 0, 0.0
        for d in bad:
            n, s = _step_axis(surf, Y, d, opt, tau, out, rnd, invalidity)
            inserted, slack = inserted + n, slack + s
        if inserted == 0:
            order_shift += 1  # deadlock: another axis first next round (Sokolov-Ray §10.3)
        elif slack >= last_slack * (1.0 - opt.min_progress):
            out.stopped_by_guard = True  # the steps of the last round did not lower the jumps needed
            break
        last_slack = slack if inserted else last_slack
    # the last round's steps may have made every axis feasible, and they may touch opposite charts
    _finish(Y, F, TT, invalidity, opt, out, infeasible_axes(Y, F, out.L, opt, out))
    return out


def _finish(Y, F, TT, invalidity, opt: Options, out: Outcome, axes):
    """The end of the loop, with ``axes`` still infeasible: the last cleanup (:func:`_tidy`), when no
    axis is infeasible the corner splits, then the coplanar cuts (:func:`_cut_coplanar`). Sets
    ``out.infeasible_after``.

    An unfinished repair is also tidied the other way round, the cuts first, and that order is kept when
    it leaves fewer +d and -d charts touching in one plane class: tidied first, hexme_i02o_m2's labels
    had one axis infeasible instead of two, and its cuts, held to that, were not kept (the polycube met a
    +Y and a -Y chart in one plane); cinolib_bunny's labels, tidied first, give a better polycube mesh
    (min SJ 0.468 against 0.358 on the same tets) and keep no touch."""
    if not axes:
        _tidy(Y, F, TT, invalidity, opt, out)
        if opt.split_corners:
            _split_corners(Y, F, TT, opt, out)
        _cut(Y, F, TT, invalidity, opt, out, [])
        return
    tidied_first = dataclasses.replace(out)
    _cut(Y, F, TT, invalidity, opt, tidied_first, _tidy(Y, F, TT, invalidity, opt, tidied_first, axes))
    kept, touches = tidied_first, _n_touches(Y, F, tidied_first.L)
    if touches:
        cut_first = dataclasses.replace(out)
        _cut(Y, F, TT, invalidity, opt, cut_first, axes)
        cut_first.infeasible_after = _tidy(Y, F, TT, invalidity, opt, cut_first, cut_first.infeasible_after)
        if _n_touches(Y, F, cut_first.L) < touches:
            kept = cut_first
    out.__dict__.update(kept.__dict__)


def _cut(Y, F, TT, invalidity, opt: Options, out: Outcome, axes):
    """:func:`_cut_coplanar` held to ``axes``; sets ``out.infeasible_after``."""
    cut_axes = _cut_coplanar(Y, F, TT, invalidity, out, guard=(opt, axes))
    out.infeasible_after = list(axes) if cut_axes is None else cut_axes


def _n_touches(Y, F, L) -> int:
    """Vertices where +d and -d charts touch in one plane class (:func:`._opposite.coplanar_opposite_touches`)."""
    return len(_opposite.coplanar_opposite_touches(F, L, len(Y))[0])


def _cut_coplanar(Y, F, TT, invalidity, out: Outcome, guard):
    """Separate +d and -d charts that share a plane class (:func:`._opposite.separate_coplanar`).

    ``guard = (opt, axes)``: the cuts are kept only if no axis outside ``axes`` (the infeasible ones)
    becomes infeasible (a fan relabel can tie a wall to a chart). Returns the infeasible axes of the
    cut labels when they are kept, else None (nothing cut, or the cuts were not kept)."""
    Lo, n_cuts = _opposite.separate_coplanar(Y, F, out.L, TT, invalidity)
    if not n_cuts:
        return None
    opt, axes = guard
    new = infeasible_axes(Y, F, Lo, opt, out)
    if not set(new) <= set(axes):
        return None
    out.coplanar_cuts += n_cuts
    out.L = Lo
    return new


def _step_axis(surf, Y, d, opt, tau, out: Outcome, rnd, invalidity) -> tuple[int, float]:
    """Slack LP of axis d (in Y), then one step per horizontal chart; returns (#steps, LP slack).

    With ``opt.strict_cuts``, the LP may not jump where no band cuts a chart (:func:`_without_dangling_jumps`)."""
    F = surf.F
    g = labeling_graph(Y, F, out.L, TT=surf.TT)
    eps = _bands.placement_tie_break(surf, g.facet2chart, g.corners, eps=opt.tie_break)
    lp = _slack_lp(surf, Y, d, opt, eps, tau, out)
    if opt.strict_cuts:
        lp = _without_dangling_jumps(surf, Y, d, opt, eps, tau, out, lp)
    if lp.feasible:
        out.lp_disagreements += 1  # the feasibility LP said infeasible: tolerance trouble
        return 0, 0.0
    steps = _bands.propose_steps(surf, Y, out.L, lp, max_rings=opt.max_rings,
                                 max_chart_fraction=opt.max_chart_fraction)
    if not steps:
        return 0, lp.slack
    out.L, placed = _bands.place_steps(out.L, steps, invalidity, F=F)
    out.steps.extend((s, f, rnd) for s, f in zip(steps, placed))
    return len(steps), lp.slack


def _without_dangling_jumps(surf, Y, d, opt, eps, tau, out: Outcome, lp, max_passes: int = 3):
    """The slack LP solved again with the horizontal faces around its dangling jumps
    (:func:`._bands.dangling_seeds`) kept flat, until it has none, up to ``max_passes`` times; the last
    LP that could still be solved (kept faces can leave no solution) and is not feasible."""
    F = surf.F
    hor = labels.axis(out.L) == d
    flat = np.zeros(len(F), dtype=bool)
    for _ in range(max_passes):
        if lp.feasible:
            break
        dangling = _bands.dangling_seeds(surf, out.L, lp)
        if not dangling.any():
            break
        near = np.zeros(surf.nV, dtype=bool)
        near[F[dangling].ravel()] = True
        flat |= hor & near[F].any(axis=1)
        try:
            trial = _slack_lp(surf, Y, d, opt, eps, tau, out, flat=flat)
        except StageFailedError:  # the kept faces leave no solution: the jumps must be there
            break
        if trial.feasible:
            break
        lp = trial
    return lp


def _slack_lp(surf, Y, d, opt, eps, tau, out: Outcome, flat=None):
    """Slack LP of axis d on the conflicting region (§4.9), or on the whole surface when the region is
    not found, is everything, or its (relaxed) LP shows no conflict. ``flat`` (nF,) bool: horizontal faces
    that must stay flat."""
    free = None if flat is None else ~flat
    kw = dict(W=opt.W, tie_break=eps, tau=tau, eta=opt.eta, beta=opt.beta, edited=_edited(out.L, out))
    part = conflict_region(surf, Y, out.L, d, rings=opt.lp_region_rings) if opt.lp_region_rings >= 0 else None
    if part is not None and not part[0].all():
        try:
            lp = _axis_lp.region_slack_lp(surf, Y, out.L, d, part[0],
                                             free=part[1] if free is None else part[1] & free, **kw)
        except StageFailedError:  # HiGHS trouble on the sub-surface: the whole surface decides
            lp = None
        if lp is not None:
            out.lp_s += lp.solve.seconds
            out.lp_retries += lp.solve.retries
            if not lp.feasible:
                return lp
    lp = _axis_lp.slack_lp(surf, Y, out.L, d, free=free, **kw)
    out.lp_s += lp.solve.seconds
    out.lp_retries += lp.solve.retries
    return lp


def _breaks_an_axis(Y, F, L_new, L_old, rnd, opt: Options, out: Outcome) -> bool:
    """True when some axis feasible for ``L_old`` is infeasible for ``L_new`` (a cleanup is not kept then)."""
    new = set(infeasible_axes(Y, F, L_new, opt, out))
    if not new:
        return False
    old = out.infeasible_before if rnd == 0 else infeasible_axes(Y, F, L_old, opt, out)
    return not new <= set(old)


def _untie(F, L, invalidity, out: Outcome, max_passes: int = 3):
    """Relabel the faces tied to one horizontal chart (:func:`._bands.tied_faces`) with that chart's label,
    when that does not raise the local invalidity (counted as cleanup)."""
    for _ in range(max_passes):
        changed = False
        for d in range(3):
            tied, lab = _bands.tied_faces(F, L, d)
            if not tied.any():
                continue
            trial = L.copy()
            trial[tied] = lab[tied]
            if invalidity(trial) <= invalidity(L):
                out.cleanup_changed += int(tied.sum())
                L, changed = trial, True
        if not changed:
            break
    return L


def _tidy(Y, F, TT, invalidity, opt: Options, out: Outcome, axes=()):
    """The cleanup without its teeth and without sparing the steps, after opposite-label bands or without
    them, whichever leaves the labels least invalid, when that is less invalid than before, leaves no
    more axes infeasible than ``axes`` (those of ``out.L``) and no more +d and -d charts touching in one
    plane class (the cleanup can merge a coplanar cut's fan back); returns the infeasible axes of the
    labels kept.

    The rounds spare the step bands from the cleanup, and the last round's steps can leave one- or
    two-face charts at a band's end or touch an opposite chart (hexme_i02o_m2: 3 such charts and one
    +Y|-Y boundary after its 3 steps). An unfinished repair is tidied too: a chart with two boundaries
    (a step band that ends inside its chart, meeting two charts at two corners on the same three
    planes) can never be a polycube face, whereas the LPs are only necessary conditions (hexme_i02o_m2
    stopped by the guard with one such chart and X infeasible; tidied, Y is infeasible instead and the
    polycube deforms without a fold, where the untidied labels fold 53 faces and tets around it)."""
    axes = list(axes)
    if not opt.cleanup or invalidity(out.L) == 0:
        return axes
    Lo, n_bands = _opposite.separate_opposite(Y, F, out.L, TT, invalidity)
    best = (invalidity(out.L), out.L, 0, axes)
    touches = _n_touches(Y, F, out.L)
    for start, bands in ((out.L, 0), (Lo, n_bands)):
        Lc, _ = cleanup(Y, F, start, teeth=False, TT=TT)
        score = invalidity(Lc)
        if score < best[0] and _n_touches(Y, F, Lc) <= touches:
            new = infeasible_axes(Y, F, Lc, opt, out)
            if len(new) <= len(axes):
                best = (score, Lc, bands, new)
    _, Lt, bands, kept_axes = best
    if Lt is not out.L:
        out.cleanup_changed += int((Lt != out.L).sum())
        out.opposite_bands += bands
        out.L = Lt
    return kept_axes


def unturn(Y, F, TT, opt: Options, out: Outcome):
    """Relabel faces at the turning points of ``out.L`` (:func:`._turning.remove_turning_points`); an
    edit is kept only if no more axes are infeasible than ``out.infeasible_after`` and the fast polycube
    of the labels gets at most two more flipped or degenerate faces per relabelled face (as for
    :func:`_split_corners`). Updates ``out.L`` and ``out.infeasible_after``.

    The repair runs it on the labels it keeps, repaired or not (:func:`stages.repair.repair`), because
    the fast polycube, which decides that, does not see turning points: it folds more faces with
    hexme_i03o_m3's 6 turning points gone (106 against 97), where the polycube stage folds fewer
    tets and faces (33 against 82)."""
    state = {"L": out.L, "flipped": None, "axes": list(out.infeasible_after)}

    def accept(Lx):
        if state["flipped"] is None:  # only when there is a turning point
            state["flipped"] = quick_polycube(Y, F, out.L).n_flipped
        n = quick_polycube(Y, F, Lx).n_flipped
        if n > state["flipped"] + 2 * int((Lx != state["L"]).sum()):
            return False
        new = infeasible_axes(Y, F, Lx, opt, out)
        if len(new) > len(state["axes"]):
            return False
        state.update(L=Lx, flipped=n, axes=new)
        return True

    Lt, n_edits = remove_turning_points(Y, F, out.L, TT, accept=accept)
    if n_edits:
        out.cleanup_changed += int((Lt != out.L).sum())
        out.turning_point_edits += n_edits
        out.L = Lt
        out.infeasible_after = state["axes"]


def _split_corners(Y, F, TT, opt: Options, out: Outcome):
    """Final pass: split strictly invalid corners. An edit is kept only if every axis stays feasible and
    the fast polycube of the labels gets at most two more flipped or degenerate faces per relabelled face
    (a split that ties a wall to a horizontal chart collapses the wall: a jump of the order of the wall's
    face count)."""
    state = {"L": out.L, "flipped": None}

    def accept(Lx, d):
        if state["flipped"] is None:  # only when some corner is invalid
            state["flipped"] = quick_polycube(Y, F, out.L).n_flipped
        n = quick_polycube(Y, F, Lx).n_flipped
        if n > state["flipped"] + 2 * int((Lx != state["L"]).sum()) or infeasible_axes(Y, F, Lx, opt, out):
            return False
        state.update(L=Lx, flipped=n)
        return True

    Lk, n_fans = split_corners(Y, F, out.L, TT, accept=accept)
    if n_fans:
        out.cleanup_changed += int((Lk != out.L).sum())
        out.L = Lk
