"""The compiled search kernels: exact least-cost paths over the graph's flat arrays.

Why numba, and why these algorithms (measured in ``bench/spikes/route_search``):

* Pure-Python searches (networkx) spend microseconds per edge in the
  interpreter; at 10^5 nodes a single pair takes tens of milliseconds.
  Compiled libraries (scipy, igraph, rustworkx) are faster but only run
  one-to-all Dijkstra or cannot take per-request masks, so they stay within
  a small factor of networkx on one pair.  numba compiles these loops to
  machine code over the very arrays the graph keeps (no copy per request),
  and releases the GIL while it runs.
* The search is bidirectional A* with ALT potentials (landmarks and the
  triangle inequality, Goldberg and Harrelson 2005).  It stays *exact*: the
  potential is a lower bound that is consistent on every arc, and it stays
  consistent when arcs or nodes are masked out or weights rise, so the
  per-request constraints (step-free, kinds avoided, out-of-service nodes,
  Yen's bans) need no preprocessing.  Landmark tables are float32; their
  rounding is absorbed by a scale just under 1 (see ``landmarks``).
* A hop bound makes the problem resource-constrained; ``hop_limited`` is
  label-setting A* over (node, hops) states with dominance, pruned by a
  breadth-first lower bound on the hops left.

Arrays (``m`` arc slots, ``n`` nodes, see :class:`lom.routing.graph.Graph`):
``f_start, f_len`` (n,) int64/int32: each node's run of outgoing arc slots;
``f_src, f_dst`` (m,) int32, ``f_w`` (m,) float64, ``f_cls`` (m,) uint16:
an arc's ends, difficulty and class (kind and step-free bit);
``r_start, r_len`` (n,) and ``r_arc`` (m,) int32: each node's incoming arcs.
``node_ok`` (n,) uint8 and ``banned`` (classes,) uint8 are the masks.

Budgets: the searches take ``budget``, the most expansions (labels, for
``hop_limited``) they may make, and ``stop``, a (1,) uint8 flag another
thread sets to stop them (out of time, or the client gone), read every
``CHECK_EVERY`` expansions.  Over either, they return ``STOPPED``
as their status, and what they counted so far.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

INF = np.inf
DONE = 0
STOPPED = 1
"""Statuses: the search finished (found or not), or it was stopped by its budget or flag."""
CHECK_MASK = 255
"""Expansions between two reads of the stop flag, less one (lom.routing.budget.CHECK_EVERY)."""


@njit(cache=True, inline="always")
def _push(hk: Any, hv: Any, size: int, key: float, value: int) -> Any:
    if size == hk.size:
        nk = np.empty(2 * hk.size, np.float64)
        nv = np.empty(2 * hk.size, np.int64)
        nk[:size] = hk[:size]
        nv[:size] = hv[:size]
        hk = nk
        hv = nv
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= key:
            break
        hk[i] = hk[p]
        hv[i] = hv[p]
        i = p
    hk[i] = key
    hv[i] = value
    return hk, hv, size + 1


@njit(cache=True, inline="always")
def _pop(hk: Any, hv: Any, size: int) -> Any:
    k0 = hk[0]
    v0 = hv[0]
    size -= 1
    if size > 0:
        key = hk[size]
        value = hv[size]
        i = 0
        while True:
            c = 2 * i + 1
            if c >= size:
                break
            if c + 1 < size and hk[c + 1] < hk[c]:
                c += 1
            if hk[c] >= key:
                break
            hk[i] = hk[c]
            hv[i] = hv[c]
            i = c
        hk[i] = key
        hv[i] = value
    return k0, v0, size


@njit(cache=True, inline="always")
def _arc_banned(e: int, s: int, f_src: Any, ban_arcs: Any) -> bool:
    # Yen bans arcs leaving its spur node only, which is the search's source
    if ban_arcs.size == 0 or f_src[e] != s:
        return False
    for b in ban_arcs:  # noqa: SIM110 (numba compiles the loop, not a generator)
        if b == e:
            return True
    return False


@njit(cache=True, inline="always")
def _potential(v: int, s: int, t: int, lf: Any, lt: Any, scale: float) -> float:
    """Average ALT potential (pi_t(v) - pi_s(v)) / 2, consistent for both directions."""
    pt = 0.0
    ps = 0.0
    for i in range(lf.shape[1]):
        fv = np.float64(lf[v, i])
        tv = np.float64(lt[v, i])
        a = np.float64(lf[t, i]) - fv
        if a > pt:
            pt = a
        b = tv - np.float64(lt[t, i])
        if b > pt:
            pt = b
        c = fv - np.float64(lf[s, i])
        if c > ps:
            ps = c
        d = np.float64(lt[s, i]) - tv
        if d > ps:
            ps = d
    return scale * 0.5 * (pt - ps)


@njit(cache=True, nogil=True)
def bidirectional(
    s: int,
    t: int,
    f_start: Any,
    f_len: Any,
    f_src: Any,
    f_dst: Any,
    f_w: Any,
    f_cls: Any,
    r_start: Any,
    r_len: Any,
    r_arc: Any,
    node_ok: Any,
    banned: Any,
    ban_arcs: Any,
    lf: Any,
    lt: Any,
    scale: float,
    df: Any,
    dr: Any,
    pf: Any,
    pr: Any,
    sf: Any,
    sr: Any,
    pot: Any,
    ps: Any,
    ban_node: Any,
    gen: int,
    budget: int,
    stop: Any,
) -> Any:
    """Exact bidirectional A* (ALT) from ``s`` to ``t``: (cost, meeting node, expanded, status).

    The meeting node is -1 when ``t`` cannot be reached.  ``df, dr`` (n,)
    float64 and ``pf, pr`` (n,) int32 (the arc slot each node was reached by)
    are valid where the stamps ``sf, sr`` (n,) int32 equal ``gen``; nodes
    whose ``ban_node`` stamp equals ``gen`` are left out, as are the arcs in
    ``ban_arcs`` (which must leave ``s``).
    """
    if not node_ok[s] or not node_ok[t] or ban_node[s] == gen or ban_node[t] == gen:
        return INF, -1, 0, DONE
    if s == t:
        sf[s] = gen
        pf[s] = -1
        sr[s] = gen
        pr[s] = -1
        return 0.0, s, 0, DONE
    hkf = np.empty(256, np.float64)
    hvf = np.empty(256, np.int64)
    nf = 0
    hkr = np.empty(256, np.float64)
    hvr = np.empty(256, np.int64)
    nr = 0
    pot[s] = _potential(s, s, t, lf, lt, scale)
    ps[s] = gen
    pot[t] = _potential(t, s, t, lf, lt, scale)
    ps[t] = gen
    df[s] = 0.0
    sf[s] = gen
    pf[s] = -1
    dr[t] = 0.0
    sr[t] = gen
    pr[t] = -1
    hkf, hvf, nf = _push(hkf, hvf, nf, pot[s], s)
    hkr, hvr, nr = _push(hkr, hvr, nr, -pot[t], t)
    mu = INF
    meet = -1
    expanded = 0
    while nf > 0 and nr > 0:
        if hkf[0] + hkr[0] >= mu:
            break
        if expanded >= budget or ((expanded & CHECK_MASK) == 0 and stop[0] != 0):
            return INF, -1, expanded, STOPPED
        if hkf[0] <= hkr[0]:
            key, u, nf = _pop(hkf, hvf, nf)
            if key > df[u] + pot[u]:
                continue  # a stale heap entry
            expanded += 1
            d = df[u]
            for e in range(f_start[u], f_start[u] + f_len[u]):
                if banned[f_cls[e]] or _arc_banned(e, s, f_src, ban_arcs):
                    continue
                v = f_dst[e]
                if not node_ok[v] or ban_node[v] == gen:
                    continue
                nd = d + f_w[e]
                if sf[v] != gen or nd < df[v]:
                    if ps[v] != gen:
                        pot[v] = _potential(v, s, t, lf, lt, scale)
                        ps[v] = gen
                    df[v] = nd
                    sf[v] = gen
                    pf[v] = e
                    hkf, hvf, nf = _push(hkf, hvf, nf, nd + pot[v], v)
                    if sr[v] == gen and nd + dr[v] < mu:
                        mu = nd + dr[v]
                        meet = v
        else:
            key, u, nr = _pop(hkr, hvr, nr)
            if key > dr[u] - pot[u]:
                continue
            expanded += 1
            d = dr[u]
            for j in range(r_start[u], r_start[u] + r_len[u]):
                e = r_arc[j]
                if banned[f_cls[e]] or _arc_banned(e, s, f_src, ban_arcs):
                    continue
                v = f_src[e]
                if not node_ok[v] or ban_node[v] == gen:
                    continue
                nd = d + f_w[e]
                if sr[v] != gen or nd < dr[v]:
                    if ps[v] != gen:
                        pot[v] = _potential(v, s, t, lf, lt, scale)
                        ps[v] = gen
                    dr[v] = nd
                    sr[v] = gen
                    pr[v] = e
                    hkr, hvr, nr = _push(hkr, hvr, nr, nd - pot[v], v)
                    if sf[v] == gen and nd + df[v] < mu:
                        mu = nd + df[v]
                        meet = v
    return mu, meet, expanded, DONE


@njit(cache=True, nogil=True)
def join_path(s: int, t: int, meet: int, f_src: Any, f_dst: Any, pf: Any, pr: Any) -> Any:
    """The arcs of the path ``s -> meet -> t`` found by :func:`bidirectional`, (k,) int64."""
    left = 0
    v = meet
    while v != s:
        v = f_src[pf[v]]
        left += 1
    right = 0
    v = meet
    while v != t:
        v = f_dst[pr[v]]
        right += 1
    out = np.empty(left + right, np.int64)
    v = meet
    for i in range(left - 1, -1, -1):
        out[i] = pf[v]
        v = f_src[pf[v]]
    v = meet
    for i in range(left, left + right):
        out[i] = pr[v]
        v = f_dst[pr[v]]
    return out


@njit(cache=True, nogil=True)
def hops_to(
    t: int,
    max_hops: int,
    r_start: Any,
    r_len: Any,
    r_arc: Any,
    f_src: Any,
    f_cls: Any,
    node_ok: Any,
    banned: Any,
    ban_node: Any,
    gen: int,
    hops: Any,
    hs: Any,
) -> int:
    """Fewest hops from every node to ``t`` (breadth-first over incoming arcs), up to ``max_hops``.

    Writes ``hops`` (n,) int32 where the stamp ``hs`` equals ``gen``; other
    nodes are further than ``max_hops``.  Returns the nodes it reached (at
    most every node once: its work).
    """
    queue = np.empty(1024, np.int64)
    head = 0
    tail = 0
    hops[t] = 0
    hs[t] = gen
    queue[tail] = t
    tail += 1
    while head < tail:
        u = queue[head]
        head += 1
        if hops[u] >= max_hops:
            continue
        for j in range(r_start[u], r_start[u] + r_len[u]):
            e = r_arc[j]
            if banned[f_cls[e]]:
                continue
            v = f_src[e]
            if hs[v] == gen or not node_ok[v] or ban_node[v] == gen:
                continue
            hops[v] = hops[u] + 1
            hs[v] = gen
            if tail == queue.size:
                grown = np.empty(2 * queue.size, np.int64)
                grown[:tail] = queue[:tail]
                queue = grown
            queue[tail] = v
            tail += 1
    return tail


@njit(cache=True, nogil=True)
def hop_limited(
    s: int,
    t: int,
    max_hops: int,
    f_start: Any,
    f_len: Any,
    f_src: Any,
    f_dst: Any,
    f_w: Any,
    f_cls: Any,
    node_ok: Any,
    banned: Any,
    ban_arcs: Any,
    lf: Any,
    lt: Any,
    scale: float,
    ban_node: Any,
    gen: int,
    hops: Any,
    hs: Any,
    best_hops: Any,
    bs: Any,
    budget: int,
    stop: Any,
) -> Any:
    """Exact least-cost path from ``s`` to ``t`` of at most ``max_hops`` arcs.

    Returns (cost, arcs, labels popped, status).

    Label-setting A* over (node, hops): labels leave the heap in order of
    cost plus the forward landmark bound, which is the order of cost at any
    one node, so a label is dominated when its node already settled one
    with no more hops.  ``hops`` must hold :func:`hops_to` of ``t`` for
    ``gen``; a label that cannot reach ``t`` within the bound is dropped.
    Returns an empty arc array and ``inf`` when there is no such path.
    """
    empty = np.empty(0, np.int64)
    if hs[s] != gen or hops[s] > max_hops or ban_node[s] == gen or not node_ok[s]:
        return INF, empty, 0, DONE
    # labels: node, hops, cost, parent label, arc from the parent
    cap = 1024
    l_node = np.empty(cap, np.int64)
    l_hops = np.empty(cap, np.int64)
    l_cost = np.empty(cap, np.float64)
    l_parent = np.empty(cap, np.int64)
    l_arc = np.empty(cap, np.int64)
    count = 1
    l_node[0] = s
    l_hops[0] = 0
    l_cost[0] = 0.0
    l_parent[0] = -1
    l_arc[0] = -1
    hk = np.empty(256, np.float64)
    hv = np.empty(256, np.int64)
    nh = 0
    hk, hv, nh = _push(hk, hv, nh, 0.0, 0)
    popped = 0
    while nh > 0:
        if popped >= budget or ((popped & CHECK_MASK) == 0 and stop[0] != 0):
            return INF, empty, popped, STOPPED
        popped += 1
        _, label, nh = _pop(hk, hv, nh)
        u = l_node[label]
        h = l_hops[label]
        if bs[u] == gen and best_hops[u] <= h:
            continue  # dominated: cheaper or as cheap with no more hops
        bs[u] = gen
        best_hops[u] = h
        if u == t:
            found = l_cost[label]
            out = np.empty(h, np.int64)
            i = h - 1
            while l_parent[label] >= 0:
                out[i] = l_arc[label]
                label = l_parent[label]
                i -= 1
            return found, out, popped, DONE
        for e in range(f_start[u], f_start[u] + f_len[u]):
            if banned[f_cls[e]] or _arc_banned(e, s, f_src, ban_arcs):
                continue
            v = f_dst[e]
            if not node_ok[v] or ban_node[v] == gen or hs[v] != gen:
                continue
            if h + 1 + hops[v] > max_hops:
                continue
            if bs[v] == gen and best_hops[v] <= h + 1:
                continue
            if count == cap:
                cap *= 2
                l_node = _grow(l_node, cap)
                l_hops = _grow(l_hops, cap)
                l_cost = _growf(l_cost, cap)
                l_parent = _grow(l_parent, cap)
                l_arc = _grow(l_arc, cap)
            cost = l_cost[label] + f_w[e]
            l_node[count] = v
            l_hops[count] = h + 1
            l_cost[count] = cost
            l_parent[count] = label
            l_arc[count] = e
            key = cost + _forward_bound(v, t, lf, lt, scale)
            hk, hv, nh = _push(hk, hv, nh, key, count)
            count += 1
    return INF, empty, popped, DONE


@njit(cache=True, inline="always")
def _forward_bound(v: int, t: int, lf: Any, lt: Any, scale: float) -> float:
    best = 0.0
    for i in range(lf.shape[1]):
        a = np.float64(lf[t, i]) - np.float64(lf[v, i])
        if a > best:
            best = a
        b = np.float64(lt[v, i]) - np.float64(lt[t, i])
        if b > best:
            best = b
    return scale * best


@njit(cache=True, inline="always")
def _grow(a: Any, cap: int) -> Any:
    out = np.empty(cap, np.int64)
    out[: a.size] = a
    return out


@njit(cache=True, inline="always")
def _growf(a: Any, cap: int) -> Any:
    out = np.empty(cap, np.float64)
    out[: a.size] = a
    return out


@njit(cache=True, nogil=True)
def one_to_all(
    s: int,
    starts: Any,
    lens: Any,
    slots: Any,
    f_other: Any,
    f_w: Any,
    forward: bool,
) -> Any:
    """Plain Dijkstra from ``s`` over every live arc: (n,) float64 distances, inf where unreachable.

    ``forward`` walks outgoing arcs (``slots`` are arc slots, ``f_other``
    their heads); otherwise incoming arcs (``slots`` hold arc ids and
    ``f_other`` their tails), giving distances *to* ``s``.  No masks: the
    landmark tables it fills must bound the unmasked graph.
    """
    n = starts.size
    dist = np.full(n, INF)
    done = np.zeros(n, np.bool_)
    hk = np.empty(1024, np.float64)
    hv = np.empty(1024, np.int64)
    nh = 0
    dist[s] = 0.0
    hk, hv, nh = _push(hk, hv, nh, 0.0, s)
    while nh > 0:
        d, u, nh = _pop(hk, hv, nh)
        if done[u]:
            continue
        done[u] = True
        for j in range(starts[u], starts[u] + lens[u]):
            e = j if forward else slots[j]
            v = f_other[e]
            nd = d + f_w[e]
            if nd < dist[v]:
                dist[v] = nd
                hk, hv, nh = _push(hk, hv, nh, nd, v)
    return dist
