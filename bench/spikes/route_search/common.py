"""Shared code for the routing spike: generator, CSR build, numba bidirectional Dijkstra, Yen.

Edge kinds: 0 corridor, 1 door, 2 stairs, 3 lift, 4 ramp.
Graph is stored as directed arcs (src, dst, w, kind); a two-way edge is two arcs.
"""
import os, sys, time, json, ctypes, gc
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DATA = os.path.join(HERE, "data")
RES = os.path.join(HERE, "results")
os.makedirs(DATA, exist_ok=True)
os.makedirs(RES, exist_ok=True)
KINDS = {"corridor": 0, "door": 1, "stairs": 2, "lift": 3, "ramp": 4}
SIZES = {"1e4": 10_000, "1e5": 100_000, "1e6": 1_000_000}
FLOORS = {"1e4": 4, "1e5": 10, "1e6": 25}


# ----------------------------------------------------------------- generator
def generate(size, seed=12345):
    n_target = SIZES[size]
    F = FLOORS[size]
    rng = np.random.default_rng(seed)
    per_floor = n_target // F
    n_lifts = max(3, n_target // 50_000)       # lift shafts
    n_stairs = 2 * n_lifts                     # stair cores
    n_corr = int(per_floor * 0.70)
    R = max(4, int(round(np.sqrt(n_corr / 2.0))))
    C = n_corr // R
    n_corr = R * C
    n_rooms = per_floor - n_corr - n_lifts
    lift_pos = rng.choice(n_corr, n_lifts, replace=False)
    stair_pos = rng.choice(n_corr, n_stairs, replace=False)
    U, V, K = [], [], []            # undirected edge list (u, v, kind)
    floor_base = []
    base = 0
    rr, cc = np.divmod(np.arange(n_corr), C)
    for f in range(F):
        floor_base.append(base)
        cid = base + np.arange(n_corr)
        # horizontal corridor edges (kept 95%), vertical (kept 55%, always at both ends)
        h = np.nonzero((cc < C - 1))[0]
        h = h[rng.random(h.size) < 0.95]
        v = np.nonzero(rr < R - 1)[0]
        keepv = (rng.random(v.size) < 0.55) | (cc[v] == 0) | (cc[v] == C - 1)
        v = v[keepv]
        U += [cid[h], cid[v]]; V += [cid[h + 1], cid[v + C]]
        K += [np.zeros(h.size, np.uint8), np.zeros(v.size, np.uint8)]
        # rooms: one door to an anchor corridor node, 10% a second door to a grid neighbour
        room = base + n_corr + np.arange(n_rooms)
        anchor = rng.integers(0, n_corr, n_rooms)
        U.append(room); V.append(cid[anchor]); K.append(np.full(n_rooms, 1, np.uint8))
        two = np.nonzero(rng.random(n_rooms) < 0.10)[0]
        a2 = anchor[two]
        nb = np.where(cc[a2] < C - 1, a2 + 1, a2 - 1)
        U.append(room[two]); V.append(cid[nb]); K.append(np.full(two.size, 1, np.uint8))
        # lift lobby nodes (door to corridor)
        lift_nodes = base + n_corr + n_rooms + np.arange(n_lifts)
        U.append(lift_nodes); V.append(cid[lift_pos]); K.append(np.full(n_lifts, 1, np.uint8))
        base += per_floor
    n = base
    fb = np.array(floor_base)
    for f in range(F - 1):
        lo, hi = fb[f], fb[f + 1]
        ln = n_corr + n_rooms + np.arange(n_lifts)
        U.append(lo + ln); V.append(hi + ln); K.append(np.full(n_lifts, 3, np.uint8))
        U.append(lo + stair_pos); V.append(hi + stair_pos); K.append(np.full(n_stairs, 2, np.uint8))
    U = np.concatenate(U).astype(np.int64); V = np.concatenate(V).astype(np.int64)
    K = np.concatenate(K)
    ne = U.size
    # ramps: 2% of corridor edges
    corr = np.nonzero(K == 0)[0]
    K[corr[rng.random(corr.size) < 0.02]] = 4
    W = rng.uniform(1.0, 10.0, ne)
    # one-way: ~5% of all undirected edges, chosen among corridor/ramp edges
    cand = np.nonzero((K == 0) | (K == 4))[0]
    oneway = np.zeros(ne, bool)
    oneway[rng.choice(cand, int(0.05 * ne), replace=False)] = True
    flip = rng.random(ne) < 0.5
    a = np.where(flip, V, U); b = np.where(flip, U, V)
    two = ~oneway
    src = np.concatenate([a, b[two]]); dst = np.concatenate([b, a[two]])
    w = np.concatenate([W, W[two]]); kind = np.concatenate([K, K[two]])
    key = src * n + dst
    assert np.unique(key).size == key.size, "duplicate arcs"
    assert not np.any(src == dst)
    return n, src.astype(np.int32), dst.astype(np.int32), w, kind


def make_pairs(n, src, dst, npairs=200, seed=777):
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components
    A = sp.csr_matrix((np.ones(src.size), (src, dst)), shape=(n, n))
    ncomp, lab = connected_components(A, directed=True, connection="strong")
    big = np.argmax(np.bincount(lab))
    nodes = np.nonzero(lab == big)[0]
    rng = np.random.default_rng(seed)
    pairs = []
    while len(pairs) < npairs:
        s, t = rng.choice(nodes, 2, replace=False)
        pairs.append((int(s), int(t)))
    return pairs, nodes.size, ncomp


def load(size):
    z = np.load(os.path.join(DATA, f"g{size}.npz"))
    pairs = [tuple(p) for p in z["pairs"].tolist()]
    return int(z["n"]), z["src"], z["dst"], z["w"], z["kind"], pairs


# ----------------------------------------------------------------- utilities
def rss():
    import psutil
    return psutil.Process().memory_info().rss


def trim():
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except Exception:
        pass


def pct(times):
    a = np.asarray(times) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean()), "n": int(a.size)}


def save(name, obj):
    with open(os.path.join(RES, name + ".json"), "w") as f:
        json.dump(obj, f, indent=1)


# ----------------------------------------------------------------- CSR
class CSR:
    """Forward CSR (indptr, indices, w, kind) + reverse CSR (rindptr, rindices, reid -> forward edge id).
    slack>0 reserves that many disabled spare slots per node in each direction for O(1) edge insertion."""

    def __init__(self, n, src, dst, w, kind, slack=0):
        self.n = n
        m = src.size
        if slack:
            sp_nodes = np.repeat(np.arange(n, dtype=np.int32), slack)
            src = np.concatenate([src, sp_nodes]); dst = np.concatenate([dst, sp_nodes])
            w = np.concatenate([w, np.full(sp_nodes.size, np.inf)])
            kind = np.concatenate([kind, np.zeros(sp_nodes.size, np.uint8)])
        M = src.size
        order = np.argsort(src, kind="stable")
        self.indptr = np.zeros(n + 1, np.int32)
        np.cumsum(np.bincount(src, minlength=n), out=self.indptr[1:])
        self.indices = dst[order].astype(np.int32)
        self.w = w[order].astype(np.float64)
        self.kind = kind[order].astype(np.uint8)
        self.orig_to_eid = np.empty(M, np.int64); self.orig_to_eid[order] = np.arange(M)
        rorder = np.argsort(dst, kind="stable")
        self.rindptr = np.zeros(n + 1, np.int32)
        np.cumsum(np.bincount(dst, minlength=n), out=self.rindptr[1:])
        self.rindices = src[rorder].astype(np.int32)
        self.reid = self.orig_to_eid[rorder].astype(np.int32)
        self.edge_ok = np.ones(M, np.bool_)
        self.node_ok = np.ones(n, np.bool_)
        if slack:
            spare = self.orig_to_eid[m:]
            self.edge_ok[spare] = False
            # free-slot bookkeeping (forward slot per src row, reverse slot per dst row)
            isspare = np.zeros(M, bool); isspare[spare] = True
            self.fspare = isspare  # forward eid is spare
            self.rspare = isspare[self.reid]  # reverse slot is spare
        self.ws = Workspace(n)

    def nbytes_graph(self):
        return sum(a.nbytes for a in (self.indptr, self.indices, self.w, self.kind,
                                      self.rindptr, self.rindices, self.reid, self.edge_ok, self.node_ok))

    def find_edge(self, u, v):
        for e in range(self.indptr[u], self.indptr[u + 1]):
            if self.indices[e] == v and self.edge_ok[e]:
                return e
        return -1

    def set_weight(self, u, v, wnew):
        e = self.find_edge(u, v)
        self.w[e] = wnew          # reverse CSR reads w via reid: nothing else to update
        return e

    def add_edge(self, u, v, wnew, kind=0):
        """O(deg) insertion into a spare slot; returns False if no slot (then rebuild)."""
        fs = [e for e in range(self.indptr[u], self.indptr[u + 1]) if self.fspare[e] and not self.edge_ok[e]]
        rs = [j for j in range(self.rindptr[v], self.rindptr[v + 1]) if self.rspare[j]]
        if not fs or not rs:
            return False
        e, j = fs[0], rs[0]
        self.indices[e] = v; self.w[e] = wnew; self.kind[e] = kind; self.edge_ok[e] = True
        self.rindices[j] = u; self.reid[j] = e; self.rspare[j] = False; self.fspare[e] = False
        return True

    def query(self, s, t, banned_kinds=0):
        ws = self.ws
        ws.gen += 1
        if ws.gen >= 2**31 - 2:
            ws.reset()
        cost, meet = bidij(s, t, self.indptr, self.indices, self.w, self.kind,
                           self.rindptr, self.rindices, self.reid, self.edge_ok, self.node_ok,
                           banned_kinds, ws.df, ws.dr, ws.pf, ws.pr, ws.sf, ws.sr, ws.xf, ws.xr, ws.gen)
        if meet < 0:
            return cost, None
        return cost, build_path(s, t, meet, self.indptr, self.indices, ws.pf, ws.pr)


class Workspace:
    def __init__(self, n):
        self.df = np.empty(n, np.float64); self.dr = np.empty(n, np.float64)
        self.pf = np.empty(n, np.int32); self.pr = np.empty(n, np.int32)
        self.reset()

    def reset(self):
        n = self.df.size
        self.sf = np.zeros(n, np.int32); self.sr = np.zeros(n, np.int32)   # "labelled" stamps
        self.xf = np.zeros(n, np.int32); self.xr = np.zeros(n, np.int32)   # "settled" stamps
        self.gen = 0


# ----------------------------------------------------------------- numba kernel
from numba import njit  # noqa: E402


@njit(cache=True, inline="always")
def _push(hk, hv, size, k, v):
    if size == hk.size:
        nk = np.empty(2 * hk.size, np.float64); nv = np.empty(2 * hk.size, np.int32)
        nk[:size] = hk[:size]; nv[:size] = hv[:size]
        hk = nk; hv = nv
    i = size
    while i > 0:
        p = (i - 1) >> 1
        if hk[p] <= k:
            break
        hk[i] = hk[p]; hv[i] = hv[p]
        i = p
    hk[i] = k; hv[i] = v
    return hk, hv, size + 1


@njit(cache=True, inline="always")
def _pop(hk, hv, size):
    k0 = hk[0]; v0 = hv[0]
    size -= 1
    if size > 0:
        k = hk[size]; v = hv[size]
        i = 0
        while True:
            c = 2 * i + 1
            if c >= size:
                break
            if c + 1 < size and hk[c + 1] < hk[c]:
                c += 1
            if hk[c] >= k:
                break
            hk[i] = hk[c]; hv[i] = hv[c]
            i = c
        hk[i] = k; hv[i] = v
    return k0, v0, size


@njit(cache=True)
def bidij(s, t, indptr, indices, w, kind, rindptr, rindices, reid, edge_ok, node_ok, banned,
          df, dr, pf, pr, sf, sr, xf, xr, gen):
    """Exact bidirectional Dijkstra. Returns (cost, meeting node) ; meet=-1 if unreachable.
    banned: bitmask over edge kinds; edge_ok/node_ok: boolean masks. pf/pr hold forward edge ids."""
    inf = np.inf
    if not node_ok[s] or not node_ok[t]:
        return inf, -1
    if s == t:
        sf[s] = gen; pf[s] = -1; sr[s] = gen; pr[s] = -1
        return 0.0, s
    hkf = np.empty(1024, np.float64); hvf = np.empty(1024, np.int32); nf = 0
    hkr = np.empty(1024, np.float64); hvr = np.empty(1024, np.int32); nr = 0
    df[s] = 0.0; sf[s] = gen; pf[s] = -1
    dr[t] = 0.0; sr[t] = gen; pr[t] = -1
    hkf, hvf, nf = _push(hkf, hvf, nf, 0.0, s)
    hkr, hvr, nr = _push(hkr, hvr, nr, 0.0, t)
    mu = inf; meet = -1
    while nf > 0 and nr > 0:
        if hkf[0] + hkr[0] >= mu:
            break
        if hkf[0] <= hkr[0]:
            d, u, nf = _pop(hkf, hvf, nf)
            if xf[u] == gen:
                continue
            xf[u] = gen
            for e in range(indptr[u], indptr[u + 1]):
                if not edge_ok[e] or (banned >> kind[e]) & 1:
                    continue
                v = indices[e]
                if not node_ok[v]:
                    continue
                nd = d + w[e]
                if sf[v] != gen or nd < df[v]:
                    df[v] = nd; sf[v] = gen; pf[v] = e
                    hkf, hvf, nf = _push(hkf, hvf, nf, nd, v)
                    if sr[v] == gen:
                        tot = nd + dr[v]
                        if tot < mu:
                            mu = tot; meet = v
        else:
            d, u, nr = _pop(hkr, hvr, nr)
            if xr[u] == gen:
                continue
            xr[u] = gen
            for j in range(rindptr[u], rindptr[u + 1]):
                e = reid[j]
                if not edge_ok[e] or (banned >> kind[e]) & 1:
                    continue
                v = rindices[j]
                if not node_ok[v]:
                    continue
                nd = d + w[e]
                if sr[v] != gen or nd < dr[v]:
                    dr[v] = nd; sr[v] = gen; pr[v] = e
                    hkr, hvr, nr = _push(hkr, hvr, nr, nd, v)
                    if sf[v] == gen:
                        tot = nd + df[v]
                        if tot < mu:
                            mu = tot; meet = v
    return mu, meet


@njit(cache=True)
def build_path(s, t, meet, indptr, indices, pf, pr):
    """Return forward edge ids of the s->t path through meet."""
    left = []
    v = meet
    while v != s:
        e = pf[v]
        left.append(e)
        v = np.searchsorted(indptr, e, side="right") - 1
    out = np.empty(len(left), np.int64)
    for i in range(len(left)):
        out[i] = left[len(left) - 1 - i]
    right = []
    v = meet
    while v != t:
        e = pr[v]
        right.append(e)
        v = indices[e]
    res = np.empty(out.size + len(right), np.int64)
    res[:out.size] = out
    for i in range(len(right)):
        res[out.size + i] = right[i]
    return res


def path_nodes(G, s, eids):
    return [s] + [int(G.indices[e]) for e in eids]


# ----------------------------------------------------------------- Yen on top of the masked kernel
def yen(G, s, t, K, banned_kinds=0):
    import heapq
    c, p = G.query(s, t, banned_kinds)
    if p is None:
        return []
    A = [(c, path_nodes(G, s, p), list(map(int, p)))]
    B = []; seen = {tuple(A[0][1])}
    for _ in range(1, K):
        _, nodesP, eP = A[-1]
        root_cost = 0.0
        for i in range(len(nodesP) - 1):
            spur = nodesP[i]
            root = nodesP[:i + 1]
            ban_e = [pe[i] for (_, pn, pe) in A if len(pn) > i and pn[:i + 1] == root]
            ban_n = root[:-1]
            G.edge_ok[ban_e] = False
            G.node_ok[ban_n] = False
            c2, sp = G.query(spur, t, banned_kinds)
            G.edge_ok[ban_e] = True
            G.node_ok[ban_n] = True
            if sp is not None:
                nodes = root[:-1] + path_nodes(G, spur, sp)
                tn = tuple(nodes)
                if tn not in seen:
                    seen.add(tn)
                    heapq.heappush(B, (root_cost + c2, nodes, eP[:i] + list(map(int, sp))))
            root_cost += G.w[eP[i]]
        if not B:
            break
        cst, nodes, es = heapq.heappop(B)
        A.append((float(G.w[es].sum()), nodes, es))
    return A


# ----------------------------------------------------------------- ALT (A*, landmarks, triangle inequality)
BIG = 2.0 ** 30   # stands in for +inf in landmark tables (exact in float32; keeps potentials feasible)


@njit(cache=True)
def sssp(indptr, indices, w, s):
    """plain one-to-all Dijkstra over a CSR (w aligned with indices) -> dist (inf = unreachable)."""
    n = indptr.size - 1
    dist = np.full(n, np.inf)
    done = np.zeros(n, np.bool_)
    hk = np.empty(1024, np.float64); hv = np.empty(1024, np.int32); nh = 0
    dist[s] = 0.0
    hk, hv, nh = _push(hk, hv, nh, 0.0, s)
    while nh > 0:
        d, u, nh = _pop(hk, hv, nh)
        if done[u]:
            continue
        done[u] = True
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            nd = d + w[e]
            if nd < dist[v]:
                dist[v] = nd
                hk, hv, nh = _push(hk, hv, nh, nd, v)
    return dist


def select_landmarks(G, L, dtype=np.float32, seed=1):
    """Farthest-point landmark selection. Returns (landmarks, LF[n,L]=d(l,v), LT[n,L]=d(v,l), scale).
    Tables are rounded to dtype; scale=(1-eps) shrinks potentials so that they stay feasible
    despite rounding (eps = 8*delta/w_min, delta = max rounding error)."""
    n = G.n
    wf = np.where(G.edge_ok, G.w, np.inf)
    wr = wf[G.reid]
    rng = np.random.default_rng(seed)
    d = sssp(G.indptr, G.indices, wf, int(rng.integers(n)))
    cur = int(np.argmax(np.where(np.isfinite(d), d, -1)))
    LF = np.empty((n, L), dtype); LT = np.empty((n, L), dtype)
    mind = np.full(n, np.inf)
    lms = []
    for i in range(L):
        lms.append(cur)
        dl = sssp(G.indptr, G.indices, wf, cur)
        LF[:, i] = np.where(np.isfinite(dl), dl, BIG)
        np.minimum(mind, dl, out=mind)
        cur = int(np.argmax(np.where(np.isfinite(mind), mind, -1)))
        dt = sssp(G.rindptr, G.rindices, wr, lms[-1])
        LT[:, i] = np.where(np.isfinite(dt), dt, BIG)
    scale = 1.0
    if np.dtype(dtype) != np.float64:
        fin = max(float(LF[LF < BIG].max()), float(LT[LT < BIG].max()))
        delta = fin * np.finfo(dtype).eps          # >= half-ulp bound, conservative
        wmin = float(G.w[G.edge_ok].min())
        scale = max(0.0, 1.0 - 8.0 * delta / wmin)
    return np.array(lms), LF, LT, scale


@njit(cache=True, inline="always")
def _pot(v, s, t, LF, LT, scale):
    """average potential p_f(v) = (pi_t(v) - pi_s(v)) / 2 (feasible for both directions)."""
    pt = 0.0; ps = 0.0
    for i in range(LF.shape[1]):
        fv = np.float64(LF[v, i]); tv = np.float64(LT[v, i])
        a = np.float64(LF[t, i]) - fv
        if a > pt: pt = a
        b = tv - np.float64(LT[t, i])
        if b > pt: pt = b
        c = fv - np.float64(LF[s, i])
        if c > ps: ps = c
        e = np.float64(LT[s, i]) - tv
        if e > ps: ps = e
    return scale * 0.5 * (pt - ps)


@njit(cache=True)
def bidij_alt(s, t, indptr, indices, w, kind, rindptr, rindices, reid, edge_ok, node_ok, banned,
              LF, LT, scale, df, dr, pf, pr, sf, sr, pot, ps, gen):
    """Exact bidirectional A* with ALT average potentials. Keys: fwd d_f+p, rev d_r-p; stop when
    top_f + top_r >= mu. Potentials stay feasible when edges/nodes are removed or weights increase.
    Returns (cost, meet, nodes_expanded)."""
    inf = np.inf
    if not node_ok[s] or not node_ok[t]:
        return inf, -1, 0
    if s == t:
        sf[s] = gen; pf[s] = -1; sr[s] = gen; pr[s] = -1
        return 0.0, s, 0
    hkf = np.empty(1024, np.float64); hvf = np.empty(1024, np.int32); nf = 0
    hkr = np.empty(1024, np.float64); hvr = np.empty(1024, np.int32); nr = 0
    pot[s] = _pot(s, s, t, LF, LT, scale); ps[s] = gen
    pot[t] = _pot(t, s, t, LF, LT, scale); ps[t] = gen
    df[s] = 0.0; sf[s] = gen; pf[s] = -1
    dr[t] = 0.0; sr[t] = gen; pr[t] = -1
    hkf, hvf, nf = _push(hkf, hvf, nf, pot[s], s)
    hkr, hvr, nr = _push(hkr, hvr, nr, -pot[t], t)
    mu = inf; meet = -1; nexp = 0
    while nf > 0 and nr > 0:
        if hkf[0] + hkr[0] >= mu:
            break
        if hkf[0] <= hkr[0]:
            k, u, nf = _pop(hkf, hvf, nf)
            if k > df[u] + pot[u]:
                continue
            nexp += 1
            d = df[u]
            for e in range(indptr[u], indptr[u + 1]):
                if not edge_ok[e] or (banned >> kind[e]) & 1:
                    continue
                v = indices[e]
                if not node_ok[v]:
                    continue
                nd = d + w[e]
                if sf[v] != gen or nd < df[v]:
                    if ps[v] != gen:
                        pot[v] = _pot(v, s, t, LF, LT, scale); ps[v] = gen
                    df[v] = nd; sf[v] = gen; pf[v] = e
                    hkf, hvf, nf = _push(hkf, hvf, nf, nd + pot[v], v)
                    if sr[v] == gen:
                        tot = nd + dr[v]
                        if tot < mu:
                            mu = tot; meet = v
        else:
            k, u, nr = _pop(hkr, hvr, nr)
            if k > dr[u] - pot[u]:
                continue
            nexp += 1
            d = dr[u]
            for j in range(rindptr[u], rindptr[u + 1]):
                e = reid[j]
                if not edge_ok[e] or (banned >> kind[e]) & 1:
                    continue
                v = rindices[j]
                if not node_ok[v]:
                    continue
                nd = d + w[e]
                if sr[v] != gen or nd < dr[v]:
                    if ps[v] != gen:
                        pot[v] = _pot(v, s, t, LF, LT, scale); ps[v] = gen
                    dr[v] = nd; sr[v] = gen; pr[v] = e
                    hkr, hvr, nr = _push(hkr, hvr, nr, nd - pot[v], v)
                    if sf[v] == gen:
                        tot = nd + df[v]
                        if tot < mu:
                            mu = tot; meet = v
    return mu, meet, nexp


class ALT(CSR):
    """CSR + landmark tables. query() is exact bidirectional ALT (falls back to plain bidij if use_alt=False)."""

    def __init__(self, n, src, dst, w, kind, L=16, dtype=np.float32, slack=0):
        super().__init__(n, src, dst, w, kind, slack=slack)
        t0 = time.perf_counter()
        self.lms, self.LF, self.LT, self.scale = select_landmarks(self, L, dtype)
        self.prep_s = time.perf_counter() - t0
        self.fin = max(float(self.LF[self.LF < BIG].max()), float(self.LT[self.LT < BIG].max()))
        self.pot = np.empty(n, np.float64); self.ps = np.zeros(n, np.int32)
        self.last_expanded = 0
        self.use_alt = True

    def nbytes_landmarks(self):
        return self.LF.nbytes + self.LT.nbytes

    def edge_keeps_potentials(self, u, v, wnew):
        """True if adding/decreasing edge (u,v) to wnew keeps every landmark potential feasible."""
        lf_ok = np.all(self.LF[v].astype(np.float64) <= self.LF[u].astype(np.float64) + wnew * self.scale)
        lt_ok = np.all(self.LT[u].astype(np.float64) <= self.LT[v].astype(np.float64) + wnew * self.scale)
        return bool(lf_ok and lt_ok)

    def query(self, s, t, banned_kinds=0):
        if not self.use_alt:
            return CSR.query(self, s, t, banned_kinds)
        ws = self.ws
        ws.gen += 1
        cost, meet, nexp = bidij_alt(s, t, self.indptr, self.indices, self.w, self.kind,
                                     self.rindptr, self.rindices, self.reid, self.edge_ok, self.node_ok,
                                     banned_kinds, self.LF, self.LT, self.scale, ws.df, ws.dr, ws.pf, ws.pr,
                                     ws.sf, ws.sr, self.pot, self.ps, ws.gen)
        self.last_expanded = nexp
        if meet < 0:
            return cost, None
        return cost, build_path(s, t, meet, self.indptr, self.indices, ws.pf, ws.pr)


# ----------------------------------------------------------------- ALT maintenance under updates
def _alt_fin_scale(G):
    if G.LF.dtype == np.float64:
        return 1.0
    fin = max(float(G.LF[G.LF < BIG].max()), float(G.LT[G.LT < BIG].max()))
    G.fin = max(G.fin, fin)
    delta = G.fin * np.finfo(G.LF.dtype).eps
    return max(0.0, 1.0 - 8.0 * delta / float(G.w[G.edge_ok].min()))


def alt_invalidate(G, i):
    """Make landmark i contribute nothing (all-zero column => potential term 0, always feasible)."""
    G.LF[:, i] = 0; G.LT[:, i] = 0


def alt_recompute(G, i):
    wf = np.where(G.edge_ok, G.w, np.inf)
    l = int(G.lms[i])
    d = sssp(G.indptr, G.indices, wf, l); G.LF[:, i] = np.where(np.isfinite(d), d, BIG)
    d = sssp(G.rindptr, G.rindices, wf[G.reid], l); G.LT[:, i] = np.where(np.isfinite(d), d, BIG)
    G.scale = min(G.scale, _alt_fin_scale(G))


def alt_violations(G, u, v, wnew):
    """landmarks whose potentials could become infeasible if edge (u,v) gets (smaller) weight wnew."""
    if G.LF.dtype != np.float64:
        slack = 2 * G.fin * np.finfo(G.LF.dtype).eps
    else:
        slack = 0.0
    lf = G.LF[v].astype(np.float64) > G.LF[u].astype(np.float64) + wnew - slack
    lt = G.LT[u].astype(np.float64) > G.LT[v].astype(np.float64) + wnew - slack
    return np.nonzero(lf | lt)[0]
