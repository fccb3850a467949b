"""Usage: bench_update.py SIZE [VERIFY_PAIRS]
Graph updates without full rebuild:
 - numba CSR with 1 spare slot per node/direction: weight change O(1), edge insert O(deg) into spare slot.
 - ALT: weight increases keep potentials exact; decreases/inserts are checked against the landmark
   triangle inequalities; violated landmarks are zeroed (still exact, weaker) and recomputed (2 SSSP each).
 - compares with full CSR rebuild / landmark rebuild, rustworkx/igraph/scipy update costs.
Verifies modified-graph routes against scipy on a fresh CSR of the modified arc list."""
import sys, time
import numpy as np
from common import (load, pct, save, CSR, ALT, alt_violations, alt_invalidate, alt_recompute, _alt_fin_scale)

size = sys.argv[1]
nver = int(sys.argv[2]) if len(sys.argv) > 2 else 200
n, src, dst, w, kind, pairs = load(size)
R = {}
t0 = time.perf_counter(); C0 = CSR(n, src, dst, w, kind); R["csr_full_rebuild_ms"] = (time.perf_counter() - t0) * 1e3
t0 = time.perf_counter(); G = ALT(n, src, dst, w, kind, L=16, slack=1); R["alt_slack_build_ms"] = (time.perf_counter() - t0) * 1e3
R["landmark_prep_s"] = G.prep_s
A0 = ALT.__new__(ALT); A0.__dict__.update(ALT(n, src, dst, w, kind, L=16).__dict__)
# query overhead of spare slots
for lab, H in (("alt_noslack", A0), ("alt_slack1", G)):
    H.query(*pairs[0]); ts = []
    for s, t in pairs[:100]:
        t1 = time.perf_counter(); H.query(s, t); ts.append(time.perf_counter() - t1)
    R[lab + "_p50_ms"] = pct(ts)["p50_ms"]
del A0
rng = np.random.default_rng(5)
S, D, W, K = [src], [dst], [w.copy()], [kind]
Wmod = W[0]
# (1) weight increases on 200 random arcs
idx = rng.choice(src.size, 200, replace=False)
t0 = time.perf_counter()
for i in idx:
    nw = Wmod[i] * 1.5
    G.set_weight(int(src[i]), int(dst[i]), nw); Wmod[i] = nw
R["weight_increase_us_each"] = (time.perf_counter() - t0) / 200 * 1e6
# (2) weight decreases on 200 random arcs, with landmark checks
idx = rng.choice(src.size, 200, replace=False)
viol_total = 0; inval = set(); t0 = time.perf_counter()
for i in idx:
    nw = max(1.0, Wmod[i] * 0.5)
    u, v = int(src[i]), int(dst[i])
    bad = alt_violations(G, u, v, nw)
    for b in bad:
        if b not in inval:
            alt_invalidate(G, b); inval.add(int(b))
    viol_total += bad.size
    G.set_weight(u, v, nw); Wmod[i] = nw
R["weight_decrease_us_each_incl_check"] = (time.perf_counter() - t0) / 200 * 1e6
R["decreases_violating_some_landmark"] = int(viol_total)
# (3) insert 200 new arcs (shortcuts between nodes 2 hops apart, weight 1-10) into spare slots
added = 0; noslot = 0; t0 = time.perf_counter()
for _ in range(200):
    u = int(rng.integers(n))
    a, b = G.indptr[u], G.indptr[u + 1]
    nbrs = [G.indices[e] for e in range(a, b) if G.edge_ok[e]]
    if not nbrs:
        continue
    x = int(nbrs[0]); nb2 = [G.indices[e] for e in range(G.indptr[x], G.indptr[x + 1]) if G.edge_ok[e] and G.indices[e] != u]
    if not nb2:
        continue
    v = int(nb2[0])
    if G.find_edge(u, v) >= 0:
        continue
    nw = float(rng.uniform(1, 10))
    bad = alt_violations(G, u, v, nw)
    if G.add_edge(u, v, nw, 0):
        for bb in bad:
            if bb not in inval:
                alt_invalidate(G, bb); inval.add(int(bb))
        added += 1
        S.append(np.array([u], np.int32)); D.append(np.array([v], np.int32)); W.append(np.array([nw])); K.append(np.array([0], np.uint8))
    else:
        noslot += 1
R["insert_us_each_incl_check"] = (time.perf_counter() - t0) / 200 * 1e6
R["inserted"] = added; R["insert_no_spare_slot"] = noslot
R["landmarks_invalidated"] = len(inval)
G.scale = min(G.scale, _alt_fin_scale(G))
S = np.concatenate(S); D = np.concatenate(D); W = np.concatenate(W)
# verify exactness with invalidated landmarks (no recompute yet)
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
M = sp.csr_array((W, (S, D)), shape=(n, n))
vp = pairs[:nver]
refc = [float(dijkstra(M, directed=True, indices=s)[t]) for s, t in vp]
def check(H):
    ts, bad = [], 0
    for (s, t), r in zip(vp, refc):
        t1 = time.perf_counter(); c, p = H.query(s, t); ts.append(time.perf_counter() - t1)
        bad += not (abs(c - r) <= 1e-9 * r) or abs(float(H.w[p].sum()) - c) > 1e-9 * c
    return bad, pct(ts)["p50_ms"]
bad, p50 = check(G)
R["verify_after_updates"] = f"{len(vp) - bad}/{len(vp)} match scipy on modified graph"; R["p50_ms_with_invalidated_landmarks"] = p50
t0 = time.perf_counter()
for i in sorted(inval):
    alt_recompute(G, i)
R["recompute_invalidated_landmarks_s"] = time.perf_counter() - t0
bad, p50 = check(G)
R["verify_after_recompute"] = f"{len(vp) - bad}/{len(vp)}"; R["p50_ms_after_recompute"] = p50
# peers
import rustworkx as rx
g = rx.PyDiGraph(); g.add_nodes_from([None] * n); g.add_edges_from(list(zip(src.tolist(), dst.tolist(), w.tolist())))
t0 = time.perf_counter()
for i in range(200):
    g.update_edge_by_index(i, 2.0)
R["rx_update_weight_us"] = (time.perf_counter() - t0) / 200 * 1e6
t0 = time.perf_counter()
for i in range(200):
    g.add_edge(i, i + 2, 3.0)
R["rx_add_edge_us"] = (time.perf_counter() - t0) / 200 * 1e6
del g
import igraph as ig
h = ig.Graph(n=n, edges=np.column_stack([src, dst]).tolist(), directed=True); h.es["weight"] = w.tolist()
t0 = time.perf_counter()
for i in range(20):
    h.es[i]["weight"] = 2.0
R["igraph_update_weight_us"] = (time.perf_counter() - t0) / 20 * 1e6
t0 = time.perf_counter()
for i in range(20):
    h.add_edge(i, i + 2, weight=3.0)
R["igraph_add_edge_us"] = (time.perf_counter() - t0) / 20 * 1e6
del h
t0 = time.perf_counter(); sp.csr_array((W, (S, D)), shape=(n, n)); R["scipy_csr_rebuild_ms"] = (time.perf_counter() - t0) * 1e3
for k, v in R.items():
    print(f"{size} {k}: {v:.3f}" if isinstance(v, float) else f"{size} {k}: {v}")
save(f"update_{size}", R)
