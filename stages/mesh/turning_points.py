"""Turning points of boundary chains (ordered (K+1, 3) polylines) by exact 2-state Viterbi (algorithm.md §5.3).

Every edge i of a boundary of axis c gets a state s_i ∈ {+, −} ("runs along +e_c" / "−e_c"). The energy

    Σ_i D_i(s_i) + Σ_i P_i [s_i ≠ s_{i+1}],
    D_i(wrong sign) = 100 (1 − exp(−½ (u_i·e_c / 0.9)²)),  D_i(right sign) = 0,
    P_i = 100 exp(−½ (u_i·u_{i+1} − 1)²)

(evocube / validity-first costs) is minimised exactly by dynamic programming along the chain. A closed
loop is solved twice, with s_0 fixed to each state, adding the wrap-around pair term. Turning points are
the vertices where the state changes.

All chains are processed together: they are sorted by length so that the chains still running at step i
are a prefix, and each step is one vectorised update (total work O(Σ K), Python steps = max K).
"""
from __future__ import annotations

import numpy as np

DATA_SCALE = 100.0
DATA_SIGMA = 0.9
PAIR_SCALE = 100.0
PAIR_SIGMA = 1.0


def pair_cost(cos):
    """Cost of a state change between two consecutive edges whose directions have cosine ``cos``."""
    return PAIR_SCALE * np.exp(-0.5 * ((np.asarray(cos) - 1.0) / PAIR_SIGMA) ** 2)


def data_cost(along):
    """(n, 2) cost of the states (+, −) of edges whose unit direction has component ``along`` on the axis."""
    wrong = DATA_SCALE * (1.0 - np.exp(-0.5 * (along / DATA_SIGMA) ** 2))
    return np.stack([np.where(along < 0, wrong, 0.0), np.where(along > 0, wrong, 0.0)], axis=1)


def turning_points(P, ptr, axis, closed):
    """Turning points of many boundary chains.

    Parameters
    ----------
    P : (nP, 3) float64
        Concatenated chain vertex positions; chain b is ``P[ptr[b]:ptr[b+1]]`` (K_b + 1 points; closed
        loops repeat their first point at the end).
    ptr : (nB + 1,) int
        CSR offsets.
    axis : (nB,) int
        Boundary axis 0..2; chains with axis -1 are skipped (they are invalid for another reason).
    closed : (nB,) bool
        Closed loops.

    Returns
    -------
    tp : (nTP,) int64
        Indices into P of the turning points (the chain vertex where the state changes), ascending.
    tp_chain : (nTP,) int64
        Chain of each turning point.
    states : (Σ K_b,) int8
        Optimal state of every edge, chain after chain (0 = along +e_axis, 1 = along −e_axis; 0 for
        skipped chains).

    Examples
    --------
    >>> P = np.array([[0, 0, 0], [0, 0, 1], [0, 0, 2], [1, 0, 2], [1, 0, 1], [1, 0, 0.]])  # up, over, down
    >>> turning_points(P, [0, 6], [2], [False])[0]
    array([2])
    """
    P = np.asarray(P, dtype=np.float64)
    ptr = np.asarray(ptr, dtype=np.int64)
    axis = np.asarray(axis, dtype=np.int64).reshape(-1)
    closed = np.asarray(closed, dtype=bool).reshape(-1)
    nB = len(ptr) - 1
    K = np.diff(ptr) - 1
    nE = int(K.sum()) if nB else 0
    empty = np.zeros(0, np.int64)
    if nE == 0:
        return empty, empty, np.zeros(0, np.int8)
    edge0 = ptr[:-1] - np.arange(nB)  # first edge of every chain
    chain_of_edge = np.repeat(np.arange(nB), K)
    start = np.arange(nE) + chain_of_edge  # start vertex of every edge in P
    d = P[start + 1] - P[start]
    n = np.linalg.norm(d, axis=1)
    U = np.divide(d, n[:, None], out=np.zeros_like(d), where=n[:, None] > 0)
    along = U[np.arange(nE), np.maximum(axis[chain_of_edge], 0)]
    D = data_cost(along)
    # the edge after e: e + 1 inside a chain, the first edge of the chain after its last one
    nxt = np.arange(1, nE + 1)
    last_e = edge0 + K - 1
    nxt[last_e[K > 0]] = edge0[K > 0]
    PC = pair_cost(np.einsum("ij,ij->i", U, U[nxt]))

    states = np.zeros(nE, dtype=np.int8)
    run_b = np.flatnonzero((axis >= 0) & (K >= 2))
    if run_b.size == 0:
        return empty, empty, states
    loop = closed[run_b]
    runs = np.concatenate([run_b, run_b[loop]])
    fixed = np.concatenate([np.where(loop, 0, -1), np.ones(int(loop.sum()), dtype=np.int64)])
    energy, run_states = _viterbi(D, PC, edge0[runs], K[runs], fixed, closed[runs])
    run_ptr = np.concatenate([[0], np.cumsum(K[runs])])
    # of the two runs of a loop keep the cheaper (the s_0 = + run on ties: deterministic)
    pick = np.arange(run_b.size)
    loop_idx = np.flatnonzero(loop)
    second = run_b.size + np.arange(loop_idx.size)
    better = energy[second] < energy[loop_idx]
    pick[loop_idx[better]] = second[better]
    states[_ranges(edge0[run_b], K[run_b])] = run_states[_ranges(run_ptr[pick], K[run_b])]

    e = np.arange(nE)
    solved = np.zeros(nB, dtype=bool)
    solved[run_b] = True
    inner = (nxt != edge0[chain_of_edge]) | closed[chain_of_edge]  # pairs (e, nxt) that exist
    change = solved[chain_of_edge] & inner & (states != states[nxt])
    # turning point = the start vertex of the next edge
    tp = start[nxt[change]]
    tp_chain = chain_of_edge[change]
    o = np.argsort(tp, kind="stable")
    return tp[o], tp_chain[o], states


def _ranges(starts, lens):
    """Concatenated ranges [s, s + n) for every (s, n)."""
    starts = np.asarray(starts, dtype=np.int64)
    lens = np.asarray(lens, dtype=np.int64)
    total = int(lens.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    offs = np.repeat(starts - np.concatenate([[0], np.cumsum(lens)[:-1]]), lens)
    return np.arange(total) + offs


def _viterbi(D, PC, first, K, fixed, closed):
    """Batched exact 2-state Viterbi.

    Run r covers the global edges first[r] .. first[r] + K[r] - 1; PC[e] is the cost of a change between
    edge e and its successor (for the last edge of a loop: the first edge). ``fixed`` is the forced state
    of the first edge (-1 = free); loops with a fixed start add the wrap-around term.

    Returns the minimal energy of every run and its states, run after run (input order).
    """
    nR = len(first)
    order = np.argsort(-K, kind="stable")  # runs still active at step i are a prefix of this order
    Ks, f0, fx = K[order], first[order], fixed[order]
    big = 1e30
    cost = D[f0].copy()
    cost[fx == 0, 1] = big
    cost[fx == 1, 0] = big
    back = []
    for i in range(1, int(Ks[0])):
        n = int(np.searchsorted(-Ks, -i, side="left"))  # number of runs with K > i
        e = f0[:n] + i
        pc = PC[e - 1]
        c = cost[:n]
        move0, move1 = c[:, 1] + pc, c[:, 0] + pc
        from0 = (move0 < c[:, 0]).astype(np.int8)  # previous state leading to state 0 (ties: stay)
        from1 = np.where(move1 < c[:, 1], 0, 1).astype(np.int8)  # 1 = stay, 0 = come from 0
        cost[:n, 0] = np.minimum(c[:, 0], move0) + D[e, 0]
        cost[:n, 1] = np.minimum(c[:, 1], move1) + D[e, 1]
        back.append(np.stack([from0, from1], axis=1))
    wrap = closed[order] & (fx >= 0)
    if wrap.any():
        w = np.flatnonzero(wrap)
        pw = PC[f0[w] + Ks[w] - 1]
        for s in (0, 1):
            cost[w, s] += np.where(fx[w] != s, pw, 0.0)
    s = np.argmin(cost, axis=1).astype(np.int8)  # ties -> state 0
    energy = cost[np.arange(nR), s]
    run_ptr = np.concatenate([[0], np.cumsum(Ks)])
    out = np.zeros(int(run_ptr[-1]), dtype=np.int8)
    out[run_ptr[1:] - 1] = s
    for i in range(int(Ks[0]) - 1, 0, -1):
        b = back[i - 1]  # rows: runs with K > i; s[:n] holds their state at edge i
        n = b.shape[0]
        s[:n] = b[np.arange(n), s[:n]]
        out[run_ptr[:n] + i - 1] = s[:n]
    energy_in = np.empty(nR)
    energy_in[order] = energy
    res_ptr = np.concatenate([[0], np.cumsum(K)])
    states = np.zeros(int(res_ptr[-1]), dtype=np.int8)
    states[_ranges(res_ptr[:-1][order], Ks)] = out[_ranges(run_ptr[:-1], Ks)]
    return energy_in, states
