"""Usage: bench_constraints.py SIZE [NPAIRS] [NX_PAIRS]
Per-request constraint: no 'stairs' edges + 1% of nodes out of service (never a pair endpoint).
numba: masks (no rebuild). scipy: per-request masked copy of CSR data (inf weights).
rustworkx / igraph: per-request filtered graph. networkx: weight function returning None.
Reports setup cost per request + query p50/p99, and checks all costs agree."""
import sys, time
import numpy as np
from common import load, pct, save, CSR, ALT, KINDS

size = sys.argv[1]
npairs = int(sys.argv[2]) if len(sys.argv) > 2 else 200
nxp = int(sys.argv[3]) if len(sys.argv) > 3 else 30
n, src, dst, w, kind, pairs = load(size)
pairs = pairs[:npairs]
rng = np.random.default_rng(99)
ends = {x for p in pairs for x in p}
cand = np.array([v for v in rng.choice(n, int(0.012 * n), replace=False) if v not in ends])[: n // 100]
banned_kind = KINDS["stairs"]
bits = 1 << banned_kind
out = {}
keep_arc = (kind != banned_kind)
nodebad = np.zeros(n, bool); nodebad[cand] = True
keep_arc &= ~nodebad[src] & ~nodebad[dst]


def run(name, setup, q, pp):
    t0 = time.perf_counter(); ctx = setup(); st = time.perf_counter() - t0
    q(ctx, *pp[0])
    ts, cs = [], []
    for s, t in pp:
        t1 = time.perf_counter(); c = q(ctx, s, t); ts.append(time.perf_counter() - t1); cs.append(c)
    out[name] = {"setup_ms": st * 1e3, **pct(ts), "costs": cs}
    print(f"{size} {name:14s} setup {st*1e3:9.2f}ms  query p50 {out[name]['p50_ms']:8.3f}ms p99 {out[name]['p99_ms']:8.3f}ms")
    return cs


# numba plain bidirectional with masks
G = CSR(n, src, dst, w, kind)
def setup_nb(G=G):
    G.node_ok[:] = True; G.node_ok[cand] = False; return G
ref = run("numba_bidij", setup_nb, lambda G, s, t: G.query(s, t, bits)[0], pairs)
GA = ALT(n, src, dst, w, kind, L=16)
def setup_alt():
    GA.node_ok[cand] = False; return GA
run("numba_alt", setup_alt, lambda G, s, t: G.query(s, t, bits)[0], pairs)
# unconstrained ALT for comparison on the same pairs
GA2 = ALT.__new__(ALT); GA2.__dict__.update(GA.__dict__); GA2.node_ok = np.ones(n, bool)
run("numba_alt_nocons", lambda: GA2, lambda G, s, t: G.query(s, t, 0)[0], pairs)

import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
A = sp.csr_array((G.w.copy(), G.indices, G.indptr), shape=(n, n))
row = np.repeat(np.arange(n), np.diff(G.indptr))
def setup_sp():
    bad = (G.kind == banned_kind) | nodebad[G.indices] | nodebad[row]
    return sp.csr_array((np.where(bad, np.inf, G.w), G.indices, G.indptr), shape=(n, n))
sp_pairs = pairs if n <= 100_000 else pairs[:10]
run("scipy_masked", setup_sp, lambda A2, s, t: float(dijkstra(A2, directed=True, indices=s)[t]), sp_pairs)

import rustworkx as rx
def setup_rx():
    g = rx.PyDiGraph(); g.add_nodes_from([None] * n)
    g.add_edges_from(list(zip(src[keep_arc].tolist(), dst[keep_arc].tolist(), w[keep_arc].tolist())))
    return g
def q_rx(g, s, t):
    r = rx.digraph_dijkstra_shortest_path_lengths(g, s, edge_cost_fn=float, goal=t)
    return r[t] if t in r else np.inf
run("rx_rebuild", setup_rx, q_rx, pairs if n <= 100_000 else pairs[:50])

import igraph as ig
g0 = ig.Graph(n=n, edges=np.column_stack([src, dst]).tolist(), directed=True); g0.es["weight"] = w.tolist()
keep_ids = np.nonzero(keep_arc)[0].tolist()
def setup_ig():
    return g0.subgraph_edges(keep_ids, delete_vertices=False)
def q_ig(g, s, t):
    ep = g.get_shortest_path(s, t, weights="weight", output="epath")
    return float(sum(g.es[ep]["weight"])) if ep else np.inf
run("igraph_subgraph", setup_ig, q_ig, pairs if n <= 100_000 else pairs[:50])

if nxp:
    import networkx as nx
    NX = nx.DiGraph(); NX.add_nodes_from(range(n))
    NX.add_edges_from((u, v, {"weight": x, "kind": k}) for u, v, x, k in
                      zip(src.tolist(), dst.tolist(), w.tolist(), kind.tolist()))
    badset = set(cand.tolist())
    def wf(u, v, d):
        if d["kind"] == banned_kind or v in badset or u in badset:
            return None
        return d["weight"]
    def q_nx(_, s, t):
        try:
            return nx.bidirectional_dijkstra(NX, s, t, weight=wf)[0]
        except nx.NetworkXNoPath:
            return np.inf
    run("nx_weightfn", lambda: None, q_nx, pairs[:nxp])

# exactness: every method vs numba_bidij (and nx on its subset)
chk = {}
for k, v in out.items():
    if k == "numba_alt_nocons":
        continue
    r = np.array(ref[:len(v["costs"])]); c = np.array(v["costs"])
    same = (np.isinf(r) & np.isinf(c)) | (np.abs(r - c) <= 1e-9 * np.maximum(1, np.where(np.isfinite(r), r, 1)))
    chk[k] = f"{int(same.sum())}/{len(c)}"
unreach = int(np.isinf(np.array(ref)).sum())
print("agreement with numba_bidij:", chk, "unreachable pairs under constraint:", unreach,
      "banned nodes:", cand.size, "arcs removed:", int((~keep_arc).sum()))
save(f"cons_{size}", {"results": {k: {kk: vv for kk, vv in v.items() if kk != "costs"} for k, v in out.items()},
                      "agreement": chk, "unreachable": unreach})
